//! The three page kinds, each a function of the report model to HTML: the field
//! ([`index`]), one plot ([`plot`]), the calibration ([`calibration`]); and what they share.

pub(crate) mod calibration;
pub(crate) mod index;
pub(crate) mod plot;

use chrono::NaiveDate;

pub(crate) fn centroid(ring: &[[f64; 2]]) -> Option<[f64; 2]> {
    if ring.is_empty() {
        return None;
    }
    let n = ring.len() as f64;
    let (x, y) = ring
        .iter()
        .fold((0.0, 0.0), |a, p| (a.0 + p[0], a.1 + p[1]));
    Some([x / n, y / n])
}

/// A date for people; non-breaking spaces keep it on one line in narrow table columns.
pub(crate) fn date(d: NaiveDate) -> String {
    d.format("%-d\u{a0}%b\u{a0}%Y").to_string()
}
