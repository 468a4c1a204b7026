//! The technicians' sample sheet: weighed destructive samples, as CSV (any of the
//! separators spreadsheets write) or as an Excel (`.xlsx`, `.xls`) or OpenDocument
//! (`.ods`) workbook.
//!
//! ```text
//! sample_id,plot_id,date,fresh_weight_g,dry_weight_g,before_scan,after_scan[,split][,note][,plants]
//! S01,P03,2021-08-11,612.5,88.1,bags/S01_before.mcap,bags/S01_after.mcap,train,two plants,2
//! ```
//!
//! Columns are found by their header name, in any order; `split` (`train`/`test`, empty =
//! decided at calibrate time), `note` and `plants` (the number of plants cut, 1 when absent
//! or empty: the stand model relates the weight to the area those plants owned) are
//! optional; any other column is an error, so a
//! typo cannot silently drop data. Scan paths are relative to the sheet's directory; each
//! names an MCAP file, a rosbag2 sqlite3 `.db3` or a rosbag2 bag folder.
//!
//! # CSV
//!
//! Fields follow RFC 4180 (quotes, doubled quotes, separators and line breaks inside
//! quotes); a UTF-8 BOM and CRLF line ends are accepted. The separator is `,`, `;` or tab:
//! the one that splits the header into the most known column names (`,` on a tie). A `;`
//! sheet is what Excel writes where the comma is the decimal mark (Denmark, Germany, …), so
//! there weights may have decimal commas (`612,5`; a `.` is then a thousands separator,
//! `1.204,5`) and dates may also be day first (`11-08-2021`, `11.08.2021`, `11/08/2021`).
//!
//! # Workbooks
//!
//! The first worksheet is the sheet; its first non-empty row is the header. Numbers are
//! numbers and dates are read as the workbook stores them (Excel's serial day numbers, ODF's
//! ISO dates), so no locale is involved; a date typed as ISO text is accepted too. Errors
//! name the row and the column letter.
//!
//! # Failure modes
//!
//! Every problem is reported with its line and column — missing field, non-numeric or negative
//! weight, dry > fresh, bad date, unknown split, missing bag, the same sample id twice with
//! different values — and all of them are collected, so one pass over the sheet shows every
//! fix it needs. A sheet with any error yields no rows.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use chrono::NaiveDate;

use super::model::Role;
use crate::{Error, Result};

/// The columns every sheet must have, in the documented order.
pub const REQUIRED: [&str; 7] = [
    "sample_id",
    "plot_id",
    "date",
    "fresh_weight_g",
    "dry_weight_g",
    "before_scan",
    "after_scan",
];

/// The columns a sheet may have.
pub const OPTIONAL: [&str; 3] = ["split", "note", "plants"];

/// One validated row of the sheet.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleRow {
    /// The line the record starts on (1 = header).
    pub line: usize,
    /// The technician's id, unique in the archive.
    pub sample_id: String,
    /// The plot it was cut from (checked against the archive on import).
    pub plot_id: String,
    /// The sampling date.
    pub date: NaiveDate,
    /// Fresh weight, g.
    pub fresh_weight_g: f64,
    /// Oven-dry weight, g.
    pub dry_weight_g: f64,
    /// The bag before cutting, resolved against the CSV's directory.
    pub before_scan: PathBuf,
    /// The bag after cutting, resolved against the CSV's directory.
    pub after_scan: PathBuf,
    /// A fixed train/test assignment, if the sheet gives one.
    pub split: Option<Role>,
    /// Free text.
    pub note: Option<String>,
    /// Plants cut (the `plants` column; 1 when the sheet has none).
    pub plants: u32,
}

impl SampleRow {
    /// Whether two rows describe the same sample with the same values (line aside).
    pub fn same_values(&self, other: &SampleRow) -> bool {
        SampleRow {
            line: 0,
            ..self.clone()
        } == SampleRow {
            line: 0,
            ..other.clone()
        }
    }
}

/// One problem in a sheet.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RowError {
    /// 1-based line.
    pub line: usize,
    /// 1-based column and its name, when the problem is in one field.
    pub column: Option<(usize, String)>,
    /// What is wrong.
    pub reason: String,
}

impl std::fmt::Display for RowError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.column {
            Some((c, name)) => write!(
                f,
                "line {}, column {c} ({name}): {}",
                self.line, self.reason
            ),
            None => write!(f, "line {}: {}", self.line, self.reason),
        }
    }
}

/// A sheet as records, whatever file it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    /// Each record with its line (CSV) or row (workbook) number, 1-based.
    pub records: Vec<(usize, Vec<String>)>,
    /// Whether record numbers are workbook rows (errors say "row" and a column letter)
    /// rather than text lines.
    pub workbook: bool,
    /// Weights may use a decimal comma and dates may be day first (a `;` CSV).
    pub decimal_comma: bool,
}

/// The separator of a CSV: the one of `,`, `;`, tab whose split of the first line gives the
/// most known column names (`,` on a tie).
pub fn detect_separator(text: &str) -> char {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let first = text.lines().next().unwrap_or("");
    let known = |sep: char| {
        first
            .split(sep)
            .map(|f| f.trim().trim_matches('"'))
            .filter(|f| REQUIRED.contains(f) || OPTIONAL.contains(f))
            .count()
    };
    let mut best = (',', known(','));
    for sep in [';', '\t'] {
        let n = known(sep);
        if n > best.1 {
            best = (sep, n);
        }
    }
    best.0
}

/// A CSV's records, its separator detected (see the module docs).
pub fn table_from_text(text: &str) -> std::result::Result<Table, RowError> {
    let sep = detect_separator(text);
    Ok(Table {
        records: records(text, sep)?,
        workbook: false,
        decimal_comma: sep == ';',
    })
}

fn is_workbook(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| ["xlsx", "xlsm", "xls", "ods"].contains(&e.to_ascii_lowercase().as_str()))
}

/// A workbook cell as the text the row parser reads: numbers in Rust's shortest
/// round-trip form, dates as `YYYY-MM-DD`.
fn cell_text(c: &calamine::Data) -> String {
    use calamine::{Data, DataType};
    match c {
        Data::Empty => String::new(),
        Data::String(s) => s.clone(),
        Data::Int(i) => i.to_string(),
        Data::Float(f) => f.to_string(),
        Data::Bool(b) => b.to_string(),
        Data::DateTime(_) | Data::DateTimeIso(_) => c
            .as_date()
            .map(|d| d.format("%Y-%m-%d").to_string())
            .unwrap_or_else(|| c.to_string()),
        Data::DurationIso(s) => s.clone(),
        Data::Error(e) => format!("#{e:?}"),
    }
}

/// The first worksheet of a workbook as records (row numbers as the spreadsheet shows them).
fn table_from_workbook(path: &Path) -> Result<Table> {
    use calamine::Reader;
    let mut wb = calamine::open_workbook_auto(path)
        .map_err(|e| Error::input(path, format!("not a readable workbook: {e}")))?;
    let Some(name) = wb.sheet_names().first().cloned() else {
        return Err(Error::input(path, "the workbook has no worksheet"));
    };
    let range = wb
        .worksheet_range(&name)
        .map_err(|e| Error::input(path, format!("worksheet {name:?} unreadable: {e}")))?;
    let (row0, col0) = range.start().unwrap_or((0, 0));
    let mut records = Vec::new();
    for (i, row) in range.rows().enumerate() {
        // cells left of the used range are empty; keep the columns as the sheet shows them
        let mut rec: Vec<String> = vec![String::new(); col0 as usize];
        rec.extend(row.iter().map(cell_text));
        while rec.last().is_some_and(|c| c.trim().is_empty()) {
            rec.pop();
        }
        if rec.iter().all(|c| c.trim().is_empty()) {
            continue;
        }
        records.push((row0 as usize + i + 1, rec));
    }
    Ok(Table {
        records,
        workbook: true,
        decimal_comma: false,
    })
}

/// The sheet at `path` as records: a workbook by its extension, else CSV text.
pub fn load(path: &Path) -> Result<Table> {
    if is_workbook(path) {
        return table_from_workbook(path);
    }
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let text = String::from_utf8(bytes).map_err(|e| {
        Error::input(
            path,
            format!(
                "not UTF-8 text (byte {}); save the sheet as \"CSV UTF-8\", or as .xlsx",
                e.utf8_error().valid_up_to()
            ),
        )
    })?;
    table_from_text(&text).map_err(|e| Error::input(path, format_errors(&[e])))
}

/// Split RFC 4180 text into records, each with the line it starts on.
fn records(text: &str, sep: char) -> std::result::Result<Vec<(usize, Vec<String>)>, RowError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut out = Vec::new();
    let mut fields: Vec<String> = Vec::new();
    let mut field = String::new();
    let (mut line, mut start_line) = (1usize, 1usize);
    let mut in_quotes = false;
    let mut was_quoted = false;
    let mut chars = text.chars().peekable();
    let end_record = |fields: &mut Vec<String>,
                      field: &mut String,
                      out: &mut Vec<(usize, Vec<String>)>,
                      start: usize| {
        fields.push(std::mem::take(field));
        let rec = std::mem::take(fields);
        // A blank line is not a record.
        if !(rec.len() == 1 && rec[0].trim().is_empty()) {
            out.push((start, rec));
        }
    };
    while let Some(c) = chars.next() {
        if in_quotes {
            match c {
                '"' if chars.peek() == Some(&'"') => {
                    chars.next();
                    field.push('"');
                }
                '"' => in_quotes = false,
                '\n' => {
                    line += 1;
                    field.push('\n');
                }
                _ => field.push(c),
            }
            continue;
        }
        match c {
            '"' if field.trim().is_empty() && !was_quoted => {
                field.clear();
                in_quotes = true;
                was_quoted = true;
            }
            '"' => {
                return Err(RowError {
                    line,
                    column: None,
                    reason: "a quote inside an unquoted field (quote the whole field and double \
                             the quote)"
                        .into(),
                });
            }
            c if c == sep => {
                fields.push(std::mem::take(&mut field));
                was_quoted = false;
            }
            '\r' if chars.peek() == Some(&'\n') => {}
            '\n' => {
                end_record(&mut fields, &mut field, &mut out, start_line);
                was_quoted = false;
                line += 1;
                start_line = line;
            }
            _ if was_quoted && !c.is_whitespace() => {
                return Err(RowError {
                    line,
                    column: None,
                    reason: "text after a closing quote".into(),
                });
            }
            _ if was_quoted => {}
            _ => field.push(c),
        }
    }
    if in_quotes {
        return Err(RowError {
            line: start_line,
            column: None,
            reason: "a quoted field is not closed before the end of the file".into(),
        });
    }
    if !field.is_empty() || !fields.is_empty() {
        end_record(&mut fields, &mut field, &mut out, start_line);
    }
    Ok(out)
}

/// Parse and validate a sheet. `base` is the directory scan paths are relative to.
/// File existence is not checked here (see [`read`]).
///
/// # Errors
/// Every problem found, in line order.
pub fn parse(text: &str, base: &Path) -> std::result::Result<Vec<SampleRow>, Vec<RowError>> {
    let table = table_from_text(text).map_err(|e| vec![e])?;
    let (rows, errors) = parse_all(&table, base);
    if errors.is_empty() {
        Ok(rows)
    } else {
        Err(errors)
    }
}

/// The rows that are valid and every problem found (so the caller can check more, such as
/// bag files, on the valid rows and report everything at once).
fn parse_all(table: &Table, base: &Path) -> (Vec<SampleRow>, Vec<RowError>) {
    match parse_records(table, base) {
        Ok(x) => x,
        Err(e) => (Vec::new(), e),
    }
}

fn parse_records(
    table: &Table,
    base: &Path,
) -> std::result::Result<(Vec<SampleRow>, Vec<RowError>), Vec<RowError>> {
    let recs = &table.records;
    let Some(((header_line, header), body)) = recs.split_first() else {
        return Err(vec![RowError {
            line: 1,
            column: None,
            reason: format!("empty file; the header must be {}", REQUIRED.join(",")),
        }]);
    };
    let mut errors = Vec::new();
    let mut col: HashMap<&str, usize> = HashMap::new();
    for (i, name) in header.iter().enumerate() {
        let name = name.trim();
        if !(REQUIRED.contains(&name) || OPTIONAL.contains(&name)) {
            errors.push(RowError {
                line: *header_line,
                column: Some((i + 1, name.to_string())),
                reason: format!(
                    "unknown column; the columns are {} and optionally {}",
                    REQUIRED.join(","),
                    OPTIONAL.join(",")
                ),
            });
        } else if col.insert(name, i).is_some() {
            errors.push(RowError {
                line: *header_line,
                column: Some((i + 1, name.to_string())),
                reason: "column appears twice".into(),
            });
        }
    }
    for name in REQUIRED {
        if !col.contains_key(name) {
            errors.push(RowError {
                line: *header_line,
                column: None,
                reason: format!("missing column {name}"),
            });
        }
    }
    if !errors.is_empty() {
        return Err(errors);
    }

    let mut rows: Vec<SampleRow> = Vec::new();
    let mut first_seen: HashMap<String, usize> = HashMap::new();
    for (line, rec) in body {
        let line = *line;
        // a workbook row's trailing empty cells are not written: pad them back
        let padded;
        let rec = if table.workbook && rec.len() < header.len() {
            let mut r = rec.clone();
            r.resize(header.len(), String::new());
            padded = r;
            &padded
        } else {
            rec
        };
        if rec.len() != header.len() {
            errors.push(RowError {
                line,
                column: None,
                reason: format!("{} fields, the header has {}", rec.len(), header.len()),
            });
            continue;
        }
        let mut row_errors = Vec::new();
        let mut err = |name: &str, reason: String| {
            row_errors.push(RowError {
                line,
                column: Some((col[name] + 1, name.to_string())),
                reason,
            });
        };
        let get = |name: &str| -> Option<&str> { col.get(name).map(|&i| rec[i].trim()) };
        let mut text = |name: &str| -> String {
            let v = get(name).unwrap_or_default();
            if v.is_empty() {
                err(name, "missing value".into());
            }
            v.to_string()
        };
        let sample_id = text("sample_id");
        let plot_id = text("plot_id");
        let date_s = text("date");
        let fresh_s = text("fresh_weight_g");
        let dry_s = text("dry_weight_g");
        let before = text("before_scan");
        let after = text("after_scan");
        let date = if date_s.is_empty() {
            None
        } else {
            let day_first: &[&str] = if table.decimal_comma {
                &["%d-%m-%Y", "%d.%m.%Y", "%d/%m/%Y"]
            } else {
                &[]
            };
            let d = std::iter::once("%Y-%m-%d")
                .chain(day_first.iter().copied())
                .find_map(|f| NaiveDate::parse_from_str(&date_s, f).ok());
            if d.is_none() {
                let forms = if table.decimal_comma {
                    "YYYY-MM-DD or DD-MM-YYYY"
                } else {
                    "YYYY-MM-DD"
                };
                err("date", format!("{date_s:?} is not a date {forms}"));
            }
            d
        };
        let mut weight = |name: &str, s: &str| -> Option<f64> {
            if s.is_empty() {
                return None;
            }
            let dotted;
            let s = if table.decimal_comma && s.contains(',') {
                dotted = s.replace('.', "").replace(',', ".");
                dotted.as_str()
            } else {
                s
            };
            match s.parse::<f64>() {
                Ok(v) if v.is_finite() && v >= 0.0 => Some(v),
                Ok(v) if v.is_finite() => {
                    err(name, format!("{s} g is negative"));
                    None
                }
                _ => {
                    err(name, format!("{s:?} is not a number of grams"));
                    None
                }
            }
        };
        let fresh = weight("fresh_weight_g", &fresh_s);
        let dry = weight("dry_weight_g", &dry_s);
        if let (Some(f), Some(d)) = (fresh, dry)
            && d > f
        {
            err(
                "dry_weight_g",
                format!("dry weight {d} g exceeds fresh weight {f} g"),
            );
        }
        let split = match get("split").unwrap_or_default() {
            "" => None,
            "train" => Some(Role::Train),
            "test" => Some(Role::Test),
            other => {
                err("split", format!("{other:?} is neither train nor test"));
                None
            }
        };
        let note = get("note").filter(|s| !s.is_empty()).map(str::to_string);
        let plants = match get("plants").unwrap_or_default() {
            "" => 1,
            s => match s.parse::<u32>() {
                Ok(n) if n >= 1 => n,
                _ => {
                    err(
                        "plants",
                        format!("{s:?} is not a count of plants cut (1 or more)"),
                    );
                    1
                }
            },
        };
        let (Some(date), Some(fresh_weight_g), Some(dry_weight_g), true) =
            (date, fresh, dry, row_errors.is_empty())
        else {
            errors.append(&mut row_errors);
            continue;
        };
        let row = SampleRow {
            line,
            sample_id,
            plot_id,
            date,
            fresh_weight_g,
            dry_weight_g,
            before_scan: base.join(before),
            after_scan: base.join(after),
            split,
            note,
            plants,
        };
        match first_seen.get(&row.sample_id) {
            Some(&k) if rows[k].same_values(&row) => {} // a repeated identical row is harmless
            Some(&k) => errors.push(RowError {
                line,
                column: Some((col["sample_id"] + 1, "sample_id".into())),
                reason: format!(
                    "sample {} already appears on line {} with different values",
                    row.sample_id, rows[k].line
                ),
            }),
            None => {
                first_seen.insert(row.sample_id.clone(), rows.len());
                rows.push(row);
            }
        }
    }
    if body.is_empty() {
        errors.push(RowError {
            line: 2,
            column: None,
            reason: "no samples after the header".into(),
        });
    }
    errors.sort_by_key(|e| e.line);
    Ok((rows, errors))
}

/// Read, parse and validate the sheet at `path`, and check that every named bag exists.
///
/// # Errors
/// [`Error::Input`] naming the file and listing every problem with its line and column.
pub fn read(path: &Path) -> Result<Vec<SampleRow>> {
    let table = load(path)?;
    let base = path.parent().unwrap_or(Path::new(""));
    let (rows, mut errors) = parse_all(&table, base);
    let header = table_header(&table);
    let (bcol, acol) = (
        column_in(&header, "before_scan"),
        column_in(&header, "after_scan"),
    );
    for r in &rows {
        for (p, name, c) in [
            (&r.before_scan, "before_scan", bcol),
            (&r.after_scan, "after_scan", acol),
        ] {
            // a rosbag2 sqlite3 bag may be a folder
            if !(p.is_file() || crate::bag::rosbag2::is_bag_folder(p)) {
                errors.push(RowError {
                    line: r.line,
                    column: Some((c, name.into())),
                    reason: format!("bag {} not found", p.display()),
                });
            }
        }
    }
    if errors.is_empty() {
        return Ok(rows);
    }
    errors.sort_by_key(|e| e.line);
    let msg = if table.workbook {
        format_workbook_errors(&errors)
    } else {
        format_errors(&errors)
    };
    Err(Error::input(path, msg))
}

fn table_header(t: &Table) -> Vec<String> {
    t.records
        .first()
        .map(|(_, h)| h.clone())
        .unwrap_or_default()
}

/// The header of the sheet at `path` (CSV or workbook).
pub fn header(path: &Path) -> Result<Vec<String>> {
    Ok(table_header(&load(path)?))
}

/// The 1-based column of `name` in a header (0 if absent).
pub fn column_in(header: &[String], name: &str) -> usize {
    header
        .iter()
        .position(|c| c.trim() == name)
        .map_or(0, |i| i + 1)
}

/// The 1-based column of `name` in a CSV sheet's header (0 if absent).
pub fn column_of(text: &str, name: &str) -> usize {
    table_from_text(text).map_or(0, |t| column_in(&table_header(&t), name))
}

/// A 1-based column number as a spreadsheet's letters (1 → A, 27 → AA).
pub fn column_letters(mut n: usize) -> String {
    let mut s = Vec::new();
    while n > 0 {
        let r = (n - 1) % 26;
        s.push(b'A' + r as u8);
        n = (n - 1) / 26;
    }
    s.reverse();
    String::from_utf8(s).unwrap_or_default()
}

/// [`format_errors`] for a workbook: rows and column letters, as the spreadsheet shows them.
pub fn format_workbook_errors(errors: &[RowError]) -> String {
    let mut s = format!(
        "{} problem{}, nothing imported:",
        errors.len(),
        if errors.len() == 1 { "" } else { "s" }
    );
    for e in errors {
        s.push_str("\n  ");
        match &e.column {
            Some((c, name)) => s.push_str(&format!(
                "row {}, column {} ({name}): {}",
                e.line,
                column_letters(*c),
                e.reason
            )),
            None => s.push_str(&format!("row {}: {}", e.line, e.reason)),
        }
    }
    s
}

/// Every error on its own line, after a count.
pub fn format_errors(errors: &[RowError]) -> String {
    let mut s = format!(
        "{} problem{}, nothing imported:",
        errors.len(),
        if errors.len() == 1 { "" } else { "s" }
    );
    for e in errors {
        s.push_str("\n  ");
        s.push_str(&e.to_string());
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEADER: &str =
        "sample_id,plot_id,date,fresh_weight_g,dry_weight_g,before_scan,after_scan";

    fn one(errors: &[RowError]) -> &RowError {
        assert_eq!(errors.len(), 1, "{errors:?}");
        &errors[0]
    }

    #[test]
    fn plants_cut_default_to_one_and_must_be_a_positive_count() {
        let text = format!(
            "{HEADER},plants\nS1,P1,2021-08-11,600,80,b.mcap,a.mcap,2\nS2,P1,2021-08-11,600,80,\
             b.mcap,a.mcap,\n"
        );
        let rows = parse(&text, Path::new("/x")).unwrap();
        assert_eq!((rows[0].plants, rows[1].plants), (2, 1));
        let rows = parse(
            &format!("{HEADER}\nS1,P1,2021-08-11,600,80,b.mcap,a.mcap\n"),
            Path::new("/x"),
        )
        .unwrap();
        assert_eq!(rows[0].plants, 1);
        for bad in ["0", "1.5", "two", "-1"] {
            let text = format!("{HEADER},plants\nS1,P1,2021-08-11,600,80,b.mcap,a.mcap,{bad}\n");
            let errors = parse(&text, Path::new("/x")).unwrap_err();
            let e = one(&errors);
            assert_eq!(
                (e.line, e.column.clone()),
                (2, Some((8, "plants".into()))),
                "{bad}"
            );
            assert!(e.reason.contains("count of plants"), "{}", e.reason);
        }
    }

    #[test]
    fn parses_a_good_sheet_with_optional_columns_in_any_order() {
        let text = "\u{feff}note,sample_id,plot_id,date,fresh_weight_g,dry_weight_g,\
                    before_scan,after_scan,split\r\n\
                    \"two plants, \"\"big\"\"\",S1,P1,2021-08-11,600,80.5,b/1.mcap,a/1.mcap,train\r\n\
                    \r\n\
                    ,S2,P1,2021-08-16,300,41,b/2.mcap,a/2.mcap,\r\n";
        let rows = parse(text, Path::new("/x")).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0].note.as_deref(), Some("two plants, \"big\""));
        assert_eq!(rows[0].split, Some(Role::Train));
        assert_eq!(rows[0].before_scan, PathBuf::from("/x/b/1.mcap"));
        assert_eq!(rows[0].dry_weight_g, 80.5);
        assert_eq!(
            (rows[1].line, rows[1].split, rows[1].note.clone()),
            (4, None, None)
        );
    }

    #[test]
    fn every_bad_field_is_named_by_line_and_column() {
        let text = format!(
            "{HEADER}\n\
             S1,P1,2021-08-11,abc,5,b,a\n\
             S2,P1,2021-08-11,10,-1,b,a\n\
             S3,P1,2021-08-11,10,20,b,a\n\
             S4,,2021-13-01,10,5,b,a\n\
             S5,P1,2021-08-11,10,5,b\n"
        );
        let e = parse(&text, Path::new(".")).unwrap_err();
        let shown: Vec<String> = e.iter().map(|e| e.to_string()).collect();
        assert_eq!(
            shown,
            vec![
                "line 2, column 4 (fresh_weight_g): \"abc\" is not a number of grams",
                "line 3, column 5 (dry_weight_g): -1 g is negative",
                "line 4, column 5 (dry_weight_g): dry weight 20 g exceeds fresh weight 10 g",
                "line 5, column 2 (plot_id): missing value",
                "line 5, column 3 (date): \"2021-13-01\" is not a date YYYY-MM-DD",
                "line 6: 6 fields, the header has 7",
            ]
        );
    }

    #[test]
    fn duplicates_are_fine_when_identical_and_errors_when_not() {
        let same = format!("{HEADER}\nS1,P1,2021-08-11,10,5,b,a\nS1,P1,2021-08-11,10,5,b,a\n");
        assert_eq!(parse(&same, Path::new(".")).unwrap().len(), 1);
        let diff = format!("{HEADER}\nS1,P1,2021-08-11,10,5,b,a\nS1,P1,2021-08-11,10,6,b,a\n");
        let e = parse(&diff, Path::new(".")).unwrap_err();
        assert_eq!(
            one(&e).to_string(),
            "line 3, column 1 (sample_id): sample S1 already appears on line 2 with different values"
        );
    }

    #[test]
    fn header_problems_are_reported_before_rows() {
        let e = parse("sample_id,plot,date\nS1,P1,2021-08-11\n", Path::new(".")).unwrap_err();
        assert!(
            e[0].to_string()
                .starts_with("line 1, column 2 (plot): unknown column")
        );
        assert!(e.iter().any(|e| e.reason == "missing column dry_weight_g"));
        assert!(parse("", Path::new(".")).is_err());
        let e = parse(&format!("{HEADER}\n"), Path::new(".")).unwrap_err();
        assert_eq!(one(&e).reason, "no samples after the header");
    }

    #[test]
    fn broken_quoting_is_an_error_with_its_line() {
        let e = parse(
            &format!("{HEADER}\nS1,\"P1,2021-08-11,10,5,b,a\n"),
            Path::new("."),
        )
        .unwrap_err();
        assert_eq!(one(&e).line, 2);
        assert!(one(&e).reason.contains("not closed"));
        let e = parse(
            &format!("{HEADER}\nS1,P\"1,2021-08-11,10,5,b,a\n"),
            Path::new("."),
        )
        .unwrap_err();
        assert!(one(&e).reason.contains("quote"));
        // A quoted field spanning lines keeps later line numbers right.
        let text =
            format!("{HEADER},note\nS1,P1,2021-08-11,10,5,b,a,\"x\ny\"\nS2,P1,bad,10,5,b,a,\n");
        let e = parse(&text, Path::new(".")).unwrap_err();
        assert_eq!(one(&e).line, 4);
    }

    #[test]
    fn read_reports_missing_bags_and_the_file() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("b.mcap"), b"x").unwrap();
        let csv = dir.path().join("s.csv");
        std::fs::write(
            &csv,
            format!("{HEADER}\nS1,P1,2021-08-11,10,5,b.mcap,gone.mcap\n"),
        )
        .unwrap();
        let e = read(&csv).unwrap_err().to_string();
        assert!(e.starts_with(&csv.display().to_string()), "{e}");
        assert!(e.contains("line 2, column 7 (after_scan): bag"), "{e}");
        assert!(e.contains("gone.mcap not found"), "{e}");
        std::fs::write(dir.path().join("gone.mcap"), b"x").unwrap();
        assert_eq!(read(&csv).unwrap().len(), 1);
        std::fs::write(&csv, [0xff, 0xfe, 0x00]).unwrap();
        assert!(read(&csv).unwrap_err().to_string().contains("UTF-8"));
    }

    #[test]
    fn a_danish_excel_csv_semicolons_decimal_commas_bom_day_first_dates() {
        let text = "\u{feff}sample_id;plot_id;date;fresh_weight_g;dry_weight_g;before_scan;\
                    after_scan;note\r\n\
                    S1;P1;11-08-2021;1.204,5;88,25;b.mcap;a.mcap;\"to planter; én række\"\r\n\
                    S2;P1;2021-08-12;600;80;b.mcap;a.mcap;\r\n";
        assert_eq!(detect_separator(text), ';');
        let rows = parse(text, Path::new(".")).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0].fresh_weight_g, 1204.5);
        assert_eq!(rows[0].dry_weight_g, 88.25);
        assert_eq!(rows[0].date, NaiveDate::from_ymd_opt(2021, 8, 11).unwrap());
        assert_eq!(rows[0].note.as_deref(), Some("to planter; én række"));
        assert_eq!(rows[1].date, NaiveDate::from_ymd_opt(2021, 8, 12).unwrap());
        // a comma sheet keeps ISO dates only, and a decimal comma there is no number
        let e = parse(
            &format!("{HEADER}\nS1,P1,11-08-2021,\"612,5\",80,b,a\n"),
            Path::new("."),
        )
        .unwrap_err();
        let msg = format_errors(&e);
        assert!(msg.contains("line 2, column 3 (date)"), "{msg}");
        assert!(
            msg.contains("line 2, column 4 (fresh_weight_g): \"612,5\" is not a number"),
            "{msg}"
        );
        // tabs are found too
        let tsv = HEADER.replace(',', "\t") + "\nS1\tP1\t2021-08-11\t10\t5\tb\ta\n";
        assert_eq!(parse(&tsv, Path::new(".")).unwrap().len(), 1);
        assert_eq!(column_letters(1), "A");
        assert_eq!(column_letters(4), "D");
        assert_eq!(column_letters(28), "AB");
    }
}
