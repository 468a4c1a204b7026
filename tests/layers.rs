//! The library's layers read bottom-up: a module may use the layers below it, never one
//! above. This reads `src/` as text (code only: comments and `#[cfg(test)]` modules are
//! left out, tests may build fixtures from anywhere) and fails naming each upward import.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Each layer with the layers right below it, bottom to top; a layer may use those and,
/// through them, everything below (the closure is taken in [`allowed`], less
/// [`FORBIDDEN`]). `error` and the [`SHARED`] names are open to every layer. geo and frame
/// are shared vocabulary; bag reads and writes files; sim only writes bags; the pipeline is
/// pure (it never sees a bag, the archive or anything built on them); canopy measures
/// standing canopy against soil; archive is the store layer below calibration, season and
/// report, and knows none of them nor the pipeline; commands and cli sit on top and may use
/// anything.
const LAYERS: &[(&str, &[&str])] = &[
    ("geo", &[]),
    ("frame", &["geo"]),
    ("bag", &["frame"]),
    ("sim", &["bag"]),
    ("pipeline", &["frame"]),
    ("canopy", &["pipeline"]),
    ("archive", &["bag"]),
    ("calibration", &["archive", "canopy"]),
    ("season", &["calibration"]),
    ("report", &["season"]),
];

/// Layers a layer must not use although they lie below it: the report draws what the
/// estimate stored (the change map, the QA) and runs no algorithm, so it never names the
/// pipeline.
const FORBIDDEN: &[(&str, &[&str])] = &[("report", &["pipeline"])];

/// Top-level modules above every layer (they may use any), and the crate's roots.
const TOP: &[&str] = &["commands", "cli", "lib", "main"];

/// Each layer and every layer it may use: [`LAYERS`] closed under "uses".
fn allowed() -> BTreeMap<&'static str, BTreeSet<&'static str>> {
    let direct: BTreeMap<&str, &[&str]> = LAYERS.iter().copied().collect();
    let mut out = BTreeMap::new();
    for &(layer, _) in LAYERS {
        let mut seen = BTreeSet::new();
        let mut todo: Vec<&str> = direct[layer].to_vec();
        while let Some(l) = todo.pop() {
            if seen.insert(l) {
                todo.extend(direct[l].iter().copied());
            }
        }
        for &(l, no) in FORBIDDEN.iter().filter(|f| f.0 == layer) {
            assert!(
                no.iter().all(|n| seen.contains(n)),
                "{l}: forbid only what lies below"
            );
            seen.retain(|s| !no.contains(s));
        }
        out.insert(layer, seen);
    }
    out
}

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

/// The lines of a file before its tests: up to the first `#[cfg(test)]` item (test modules
/// and helpers sit at the end of their file by house style), passing over declarations of
/// test modules kept in files of their own (`#[cfg(test)] mod tests;`), which may stand
/// anywhere.
fn before_tests(text: &str) -> Vec<&str> {
    let mut out = Vec::new();
    let mut lines = text.lines().peekable();
    while let Some(line) = lines.next() {
        if line.trim_start().starts_with("#[cfg(test)]") {
            let declaration = lines.peek().is_some_and(|n| {
                let n = n.trim();
                n.starts_with("mod ") && n.ends_with(';')
            });
            if !declaration {
                break;
            }
            lines.next();
            continue;
        }
        out.push(line);
    }
    out
}

/// The code of a file before its tests ([`before_tests`]), line comments (`//`, `///`,
/// `//!`) removed.
fn code(text: &str) -> String {
    let mut out = String::new();
    for line in before_tests(text) {
        let t = line.trim_start();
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

/// `src/`, and its Rust files with their text, less the files that are test modules of
/// their parent (declared `#[cfg(test)] mod name;`): tests may build fixtures from anywhere.
fn library_files() -> (PathBuf, Vec<(PathBuf, String)>) {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    files.sort();
    let texts: Vec<(PathBuf, String)> = files
        .into_iter()
        .map(|f| {
            let t = std::fs::read_to_string(&f).expect("read");
            (f, t)
        })
        .collect();
    let mut test_only = BTreeSet::new();
    for (f, text) in &texts {
        // A module's children live beside it (`a.rs` → `a/`, `a/mod.rs` → `a/`).
        let dir = match f.file_name().and_then(|n| n.to_str()) {
            Some("mod.rs" | "lib.rs" | "main.rs") => f.parent().expect("dir").to_path_buf(),
            _ => f.with_extension(""),
        };
        let mut lines = text.lines().map(str::trim);
        while let Some(l) = lines.next() {
            if l == "#[cfg(test)]"
                && let Some(m) = lines.next().and_then(|n| n.strip_prefix("mod "))
                && let Some(name) = m.strip_suffix(';')
            {
                test_only.insert(dir.join(format!("{name}.rs")));
                test_only.insert(dir.join(name).join("mod.rs"));
            }
        }
    }
    let texts = texts
        .into_iter()
        .filter(|(f, _)| !test_only.contains(f))
        .collect();
    (src, texts)
}

/// The top-level module a file under `src` belongs to (`lib`, `main` for the roots).
fn top_module(src: &Path, f: &Path) -> String {
    f.strip_prefix(src)
        .expect("under src")
        .components()
        .next()
        .and_then(|c| c.as_os_str().to_str())
        .unwrap_or_default()
        .trim_end_matches(".rs")
        .to_string()
}

#[test]
fn no_module_imports_a_layer_above_it() {
    let allowed = allowed();
    let (src, files) = library_files();
    let mut violations = Vec::new();
    let mut checked = 0;
    for (f, text) in &files {
        let top = top_module(&src, f);
        let Some(may) = allowed.get(top.as_str()) else {
            assert!(
                TOP.contains(&top.as_str()) || SHARED.contains(&top.as_str()),
                "src/{top} is in no layer: add it to LAYERS or TOP"
            );
            continue;
        };
        checked += 1;
        for used in crate_uses(&code(text)) {
            if used != top && !may.contains(used.as_str()) && !SHARED.contains(&used.as_str()) {
                let rel = f.strip_prefix(&src).expect("under src");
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

/// How many lines a file may hold before its tests: a file longer than that holds more
/// than one job.
const MAX_LINES: usize = 900;

#[test]
fn no_file_holds_more_than_900_lines_before_its_tests() {
    let (src, files) = library_files();
    let long: Vec<String> = files
        .iter()
        .map(|(f, text)| (f, before_tests(text).len()))
        .filter(|(_, n)| *n > MAX_LINES)
        .map(|(f, n)| {
            format!(
                "{}: {n} lines",
                f.strip_prefix(&src).expect("src").display()
            )
        })
        .collect();
    assert!(
        long.is_empty(),
        "over {MAX_LINES} lines before the tests:\n{}",
        long.join("\n")
    );
}

/// Where `rusqlite` may appear: the archive and the layers' stores, the error type, and
/// the two file formats that are SQLite databases (rosbag2 bags, GeoPackage exports).
fn may_see_sqlite(rel: &Path) -> bool {
    let r = rel.to_string_lossy().replace('\\', "/");
    r.starts_with("archive/")
        || r.ends_with("/store.rs")
        || ["error.rs", "bag/rosbag2.rs", "report/gpkg.rs"].contains(&r.as_str())
}

#[test]
fn sql_stays_in_the_stores() {
    let (src, files) = library_files();
    let outside: Vec<String> = files
        .iter()
        .filter(|(_, text)| code(text).contains("rusqlite"))
        .map(|(f, _)| f.strip_prefix(&src).expect("src").to_path_buf())
        .filter(|rel| !may_see_sqlite(rel))
        .map(|rel| rel.display().to_string())
        .collect();
    assert!(
        outside.is_empty(),
        "rusqlite outside the stores:\n{}",
        outside.join("\n")
    );
}

#[test]
fn the_front_page_names_every_top_level_module_once() {
    let (src, files) = library_files();
    let lib = &files
        .iter()
        .find(|(f, _)| f.ends_with("lib.rs"))
        .expect("lib.rs")
        .1;
    let mut modules: BTreeSet<String> = files
        .iter()
        .map(|(f, _)| top_module(&src, f))
        .filter(|m| m != "lib" && m != "main")
        .collect();
    // The table's first column: one or more [`module`] links per row.
    let mut listed = Vec::new();
    for row in lib.lines().filter_map(|l| l.strip_prefix("//! | ")) {
        let first = row.split(" | ").next().unwrap_or_default();
        let mut rest = first;
        while let Some(i) = rest.find("[`") {
            let name = &rest[i + 2..];
            let end = name.find("`]").unwrap_or(name.len());
            listed.push(name[..end].to_string());
            rest = &name[end..];
        }
    }
    for m in &listed {
        assert!(
            modules.remove(m),
            "lib.rs lists {m} twice or it is no module"
        );
    }
    assert!(
        modules.is_empty(),
        "lib.rs's table of layers leaves out {modules:?}"
    );
    // And in the order of LAYERS, bottom to top.
    let order: Vec<&str> = LAYERS.iter().map(|l| l.0).collect();
    let pos: Vec<usize> = listed
        .iter()
        .filter_map(|m| order.iter().position(|o| o == m))
        .collect();
    assert!(
        pos.windows(2).all(|w| w[0] < w[1]),
        "lib.rs lists {listed:?}"
    );
}

#[test]
fn test_module_declarations_do_not_end_the_code() {
    let text = "use a;\n#[cfg(test)]\nmod oracle;\nfn f() {}\n#[cfg(test)]\nmod tests {\n}\n";
    assert_eq!(before_tests(text), ["use a;", "fn f() {}"]);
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

/// The modules `layer`'s code re-exports from another layer (`pub use crate::canopy::{engine,
/// …};` in `season/mod.rs`): `(layer, name)` → the module's home.
fn re_exports(layer: &str, code: &str, out: &mut BTreeMap<(String, String), String>) {
    for l in code.lines() {
        let Some(rest) = l.trim().strip_prefix("pub use crate::") else {
            continue;
        };
        let (home, names) = rest.split_once("::").unwrap_or((rest, ""));
        let names = names.trim_end_matches(';');
        let names = names.trim_start_matches('{').trim_end_matches('}');
        for n in names.split(',').map(str::trim) {
            // Modules are lower case; re-exported types and functions are not.
            if !n.is_empty() && n.chars().all(|c| c.is_ascii_lowercase() || c == '_') {
                out.insert((layer.to_string(), n.to_string()), home.to_string());
            }
        }
    }
}

#[test]
fn the_re_export_reader_sees_modules_not_items() {
    let mut out = BTreeMap::new();
    re_exports(
        "season",
        "pub use crate::canopy::{change_map, engine};\npub use flags::{Flag, FlagParams};\n\
         pub use crate::canopy::estimate::Rejection;\npub use crate::stats;\n",
        &mut out,
    );
    let got: Vec<(&str, &str, &str)> = out
        .iter()
        .map(|((l, n), h)| (l.as_str(), n.as_str(), h.as_str()))
        .collect();
    assert_eq!(
        got,
        [
            ("season", "change_map", "canopy"),
            ("season", "engine", "canopy")
        ]
    );
}

#[test]
fn benches_name_each_module_from_its_own_layer() {
    let (src, files) = library_files();
    let mut re = BTreeMap::new();
    for (f, text) in files.iter().filter(|(f, _)| f.ends_with("mod.rs")) {
        re_exports(&top_module(&src, f), &code(text), &mut re);
    }
    let benches = Path::new(env!("CARGO_MANIFEST_DIR")).join("benches");
    let mut bench_files = Vec::new();
    rust_files(&benches, &mut bench_files);
    assert!(bench_files.len() >= 5, "{bench_files:?}");
    let mut wrong = Vec::new();
    for f in &bench_files {
        let text = std::fs::read_to_string(f).expect("read");
        let text = code(&text);
        let mut rest = text.as_str();
        while let Some(i) = rest.find("haulm::") {
            rest = &rest[i + "haulm::".len()..];
            let path: Vec<&str> = rest
                .split(|c: char| !(c.is_alphanumeric() || c == '_' || c == ':'))
                .next()
                .unwrap_or_default()
                .split("::")
                .collect();
            if let [layer, name, ..] = path[..]
                && let Some(home) = re.get(&(layer.to_string(), name.to_string()))
            {
                wrong.push(format!(
                    "{}: haulm::{layer}::{name} lives in haulm::{home}::{name}",
                    f.strip_prefix(&benches).expect("benches").display()
                ));
            }
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
}
