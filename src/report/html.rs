//! HTML building blocks: escaping, the page shell, tables and number formatting.
//!
//! Every string that comes from a user file (plot ids and names, sample ids, reasons) goes
//! through [`esc`] before it reaches a page; file names derived from ids go through
//! [`file_stem`]. Pages are self-contained: inline CSS, no script, no network.

use std::fmt::Write as _;

use super::model::{Badge, Flag, Interval, Meta};

/// Escape text for HTML element content and double-quoted attribute values.
pub fn esc(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            _ => out.push(c),
        }
    }
    out
}

/// A file-name stem safe on every file system and in a URL, derived from a user id:
/// ASCII letters, digits, `-` and `_` are kept, everything else becomes `_`, and a short
/// hash of the original keeps two ids that map to the same stem apart.
pub fn file_stem(id: &str) -> String {
    let clean: String = id
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .take(64)
        .collect();
    if clean == id && !clean.is_empty() {
        return clean;
    }
    // FNV-1a: stable across runs and platforms, unlike std's hasher.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in id.bytes() {
        h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
    }
    format!("{clean}-{:08x}", h as u32)
}

/// The house style, inline so a page opens from disk with nothing else.
const CSS: &str = r#"
:root { --ink:#1d2125; --muted:#5f6b76; --line:#d9dee3; --bg:#fbfbf9;
        --none:#2e7d32; --watch:#e0a100; --alert:#c62828; }
* { box-sizing: border-box; }
body { font-family: "DejaVu Sans", system-ui, sans-serif; color: var(--ink);
       background: var(--bg); margin: 0 auto; max-width: 1180px; padding: 1.2rem 1.6rem 3rem; line-height: 1.45; }
header { border-bottom: 2px solid var(--ink); margin-bottom: 1rem; }
header h1 { margin: 0 0 .2rem; font-size: 1.6rem; }
header .meta { color: var(--muted); font-size: .85rem; margin-bottom: .5rem; }
nav { font-size: .9rem; margin: .3rem 0 .6rem; }
nav a { margin-right: 1rem; }
h2 { font-size: 1.2rem; margin-top: 1.8rem; border-bottom: 1px solid var(--line); }
a { color: #1f5fa8; }
table { border-collapse: collapse; font-size: .86rem; margin: .5rem 0; }
th, td { border-bottom: 1px solid var(--line); padding: .28rem .55rem; text-align: left; vertical-align: top; }
th { background: #eef1f3; font-weight: 600; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
.flag { display: inline-block; padding: 0 .45rem; border-radius: .6rem; font-size: .8rem; font-weight: 600; color: #fff; }
.flag-none { background: var(--none); } .flag-watch { background: var(--watch); color: #222; } .flag-alert { background: var(--alert); }
.badge { display: inline-block; padding: 0 .4rem; border-radius: .25rem; font-size: .78rem; border: 1px solid var(--line); }
.badge-good { background: #e7f4e8; } .badge-fair { background: #fff4d6; } .badge-poor { background: #fde3e3; } .badge-weak { background: #fff4d6; border: 1px dashed #b08900; }
.stress { border-left: 4px solid var(--alert); background: #fff; padding: .6rem 1rem; margin: .6rem 0; }
.stress.watch { border-left-color: var(--watch); }
.stress h3 { margin: 0 0 .3rem; font-size: 1rem; }
.calm { border-left: 4px solid var(--none); background: #fff; padding: .6rem 1rem; }
figure { margin: .8rem 0; }
figure img { max-width: 100%; height: auto; border: 1px solid var(--line); background: #fff; }
figcaption { color: var(--muted); font-size: .82rem; }
.row { display: flex; flex-wrap: wrap; gap: 1.2rem; align-items: flex-start; }
.note { color: var(--muted); font-size: .85rem; }
footer { margin-top: 2.5rem; color: var(--muted); font-size: .8rem; border-top: 1px solid var(--line); padding-top: .5rem; }
"#;

/// A whole page: `title` is escaped here, `body` is trusted HTML built with [`esc`].
/// `root` is the relative path back to the report root ("" or "../").
pub fn page(meta: &Meta, title: &str, root: &str, body: &str) -> String {
    let calib = meta
        .calibration_version
        .map(|v| format!("calibration v{v}"))
        .unwrap_or_else(|| "no calibration yet".into());
    format!(
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n\
         <title>{title} — haulm</title>\n<style>{CSS}</style>\n</head>\n<body>\n\
         <header>\n<h1>{title}</h1>\n\
         <div class=\"meta\">{field} · haulm {ver} · {calib} · rendered {when}</div>\n\
         <nav><a href=\"{root}index.html\">Field</a><a href=\"{root}calibration.html\">Calibration</a></nav>\n\
         </header>\n<main>\n{body}\n</main>\n\
         <footer>haulm {ver} · {calib} · rendered {when}. Charts use DejaVu Sans \
         (<a href=\"{root}fonts-LICENSE.txt\">licence</a>).</footer>\n</body>\n</html>\n",
        title = esc(title),
        field = esc(&meta.field_name),
        ver = esc(&meta.haulm_version),
        calib = esc(&calib),
        when = esc(&meta.rendered_at),
    )
}

/// A table from a header row and rows of trusted cell HTML; a cell starting with `\u{1}`
/// is right-aligned as a number (the marker is stripped).
pub fn table(head: &[&str], rows: &[Vec<String>]) -> String {
    let mut s = String::from("<table>\n<thead><tr>");
    for h in head {
        let _ = write!(s, "<th>{}</th>", esc(h));
    }
    s.push_str("</tr></thead>\n<tbody>\n");
    for r in rows {
        s.push_str("<tr>");
        for c in r {
            match c.strip_prefix(NUM) {
                Some(n) => {
                    let _ = write!(s, "<td class=\"num\">{n}</td>");
                }
                None => {
                    let _ = write!(s, "<td>{c}</td>");
                }
            }
        }
        s.push_str("</tr>\n");
    }
    s.push_str("</tbody>\n</table>\n");
    s
}

/// The marker [`table`] reads as "right-align this cell".
pub const NUM: char = '\u{1}';

/// A numeric cell for [`table`].
pub fn num(s: impl AsRef<str>) -> String {
    format!("{NUM}{}", s.as_ref())
}

/// A flag pill.
pub fn flag_pill(f: Flag) -> String {
    format!("<span class=\"flag flag-{0}\">{0}</span>", f.as_str())
}

/// A QA badge.
pub fn badge(b: Badge) -> String {
    format!("<span class=\"badge badge-{0}\">{0}</span>", b.as_str())
}

/// `v` with `dp` decimals, or an en dash when unknown.
pub fn fmt_opt(v: Option<f64>, dp: usize) -> String {
    match v {
        Some(x) if x.is_finite() => format!("{x:.dp$}"),
        _ => "–".into(),
    }
}

/// `value [lower, upper]` with `dp` decimals; the bracket is left out when unknown.
pub fn fmt_interval(i: Option<Interval>, dp: usize) -> String {
    match i {
        None => "–".into(),
        Some(i) => match (i.lower, i.upper) {
            (Some(l), Some(u)) => format!("{:.dp$} [{l:.dp$}, {u:.dp$}]", i.value),
            _ => format!("{:.dp$}", i.value),
        },
    }
}

/// An `<img>` in a figure with an escaped caption; `src` is a relative path we made.
pub fn figure(src: &str, alt: &str, caption: &str, width_px: u32) -> String {
    format!(
        "<figure style=\"max-width:{width_px}px\"><img src=\"{}\" alt=\"{}\" width=\"{width_px}\"><figcaption>{}</figcaption></figure>\n",
        esc(src),
        esc(alt),
        esc(caption)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escapes_script_and_attributes() {
        assert_eq!(
            esc("<script>alert(1)</script>"),
            "&lt;script&gt;alert(1)&lt;/script&gt;"
        );
        assert_eq!(esc(r#"a"b'c&d"#), "a&quot;b&#39;c&amp;d");
        assert_eq!(esc("Kartoffel Ø"), "Kartoffel Ø");
    }

    #[test]
    fn file_stems_are_safe_and_distinct() {
        assert_eq!(file_stem("P-01_a"), "P-01_a");
        let a = file_stem("../etc/passwd");
        assert!(a.starts_with("___etc_passwd-"), "{a}");
        assert!(!a.contains('/') && !a.contains('.'));
        assert_ne!(file_stem("a/b"), file_stem("a?b"));
        assert_ne!(file_stem(""), "");
        assert_eq!(file_stem("x y"), file_stem("x y"), "stable");
    }

    #[test]
    fn intervals_and_tables() {
        assert_eq!(
            fmt_interval(Some(Interval::new(12.345, 10.0, 14.5)), 1),
            "12.3 [10.0, 14.5]"
        );
        assert_eq!(fmt_interval(Some(Interval::bare(3.0)), 0), "3");
        assert_eq!(fmt_interval(None, 1), "–");
        assert_eq!(fmt_opt(Some(f64::NAN), 2), "–");
        let t = table(&["a<b"], &[vec![num("1.0")], vec!["x".into()]]);
        assert!(t.contains("<th>a&lt;b</th>"));
        assert!(t.contains("<td class=\"num\">1.0</td>"));
        assert!(t.contains("<td>x</td>"));
    }
}
