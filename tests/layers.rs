//! The library's layers read bottom-up: a module may use the layers below it, never one
//! above. This reads `src/` as text (code only: comments and `#[cfg(test)]` modules are
//! left out, tests may build fixtures from anywhere) and fails naming each upward import.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Each top-level module and the modules it may use (besides `error`, which every layer
/// returns). Bottom to top: geo and frame are shared vocabulary; bag reads and writes
/// files; the pipeline is pure (it never sees the archive or anything built on it); canopy
/// measures standing canopy against soil; archive is the store layer below calibration,
/// season and report, and knows none of them; sim only writes bags; commands and cli sit on
/// top.
const ALLOWED: &[(&str, &[&str])] = &[
    ("geo", &[]),
    ("frame", &["geo"]),
    ("bag", &["frame", "geo"]),
    ("sim", &["bag", "frame", "geo"]),
    ("pipeline", &["frame", "geo"]),
    ("canopy", &["pipeline", "frame", "geo"]),
    ("archive", &["bag", "frame", "geo"]),
    (
        "calibration",
        &["archive", "canopy", "pipeline", "bag", "frame", "geo"],
    ),
    (
        "season",
        &[
            "calibration",
            "archive",
            "canopy",
            "pipeline",
            "bag",
            "frame",
            "geo",
        ],
    ),
    (
        "report",
        &[
            "season",
            "calibration",
            "archive",
            "canopy",
            "pipeline",
            "bag",
            "frame",
            "geo",
        ],
    ),
];

/// Modules every layer may use.
const SHARED: &[&str] = &["error", "stats", "Error", "Result", "VERSION"];

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).expect("read src") {
        let p = e.expect("entry").path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The code of a file: line comments (`//`, `///`, `//!`) removed, and everything from a
/// `#[cfg(test)]` item on (test modules sit at the end of their file by house style).
fn code(text: &str) -> String {
    let mut out = String::new();
    for line in text.lines() {
        let t = line.trim_start();
        if t.starts_with("#[cfg(test)]") {
            break;
        }
        if t.starts_with("//") {
            continue;
        }
        // A trailing comment (outside strings well enough for `use` lines).
        let line = match line.find("// ") {
            Some(i) if !line[..i].contains('"') => &line[..i],
            _ => line,
        };
        out.push_str(line);
        out.push('\n');
    }
    out
}

/// The top-level modules `code` names through `crate::`: `crate::a::…` and each first
/// segment inside `crate::{a::…, b, …}`.
fn crate_uses(code: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = code;
    while let Some(i) = rest.find("crate::") {
        rest = &rest[i + "crate::".len()..];
        if let Some(inner) = rest.strip_prefix('{') {
            // Top-level names of the group: split on commas at brace depth 0.
            let (mut depth, mut start, mut end) = (0usize, 0usize, inner.len());
            let mut names = Vec::new();
            for (k, c) in inner.char_indices() {
                match c {
                    '{' => depth += 1,
                    '}' if depth == 0 => {
                        end = k;
                        break;
                    }
                    '}' => depth -= 1,
                    ',' if depth == 0 => {
                        names.push(&inner[start..k]);
                        start = k + 1;
                    }
                    _ => {}
                }
            }
            names.push(&inner[start..end]);
            for n in names {
                let head: String = n
                    .trim()
                    .chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect();
                if !head.is_empty() {
                    out.push(head);
                }
            }
        } else {
            let head: String = rest
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .collect();
            out.push(head);
        }
    }
    out
}

#[test]
fn no_module_imports_a_layer_above_it() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let allowed: BTreeMap<&str, &[&str]> = ALLOWED.iter().copied().collect();
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    files.sort();
    let mut violations = Vec::new();
    let mut checked = 0;
    for f in &files {
        let rel = f.strip_prefix(&src).expect("under src");
        let top = rel
            .components()
            .next()
            .and_then(|c| c.as_os_str().to_str())
            .unwrap_or_default()
            .trim_end_matches(".rs");
        let Some(may) = allowed.get(top) else {
            continue; // lib.rs, main.rs, cli, commands: the top
        };
        checked += 1;
        let text = std::fs::read_to_string(f).expect("read");
        for used in crate_uses(&code(&text)) {
            if used != top && !may.contains(&used.as_str()) && !SHARED.contains(&used.as_str()) {
                violations.push(format!("{} uses crate::{used}", rel.display()));
            }
        }
    }
    assert!(
        checked > 50,
        "read only {checked} files under {}",
        src.display()
    );
    violations.dedup();
    assert!(
        violations.is_empty(),
        "upward imports:\n{}",
        violations.join("\n")
    );
}

#[test]
fn the_reader_sees_grouped_and_plain_paths() {
    let c = code(
        "use crate::archive::{A, B};\n// crate::report in a comment\nuse crate::{season::X, \
         geo::{self, polygon}, Error};\nlet x = crate::calibration::f(); // crate::sim\n",
    );
    assert_eq!(
        crate_uses(&c),
        ["archive", "season", "geo", "Error", "calibration"]
    );
}
