//! Exports for spreadsheets and GIS.
//!
//! - **CSV, long format** (one row per plot-week and trait), RFC 4180 quoting, UTF-8
//!   without BOM, `\r\n` line ends, `.` as decimal separator, empty cells for unknowns:
//!   `plot_id,date,days_after_reference,trait,value,lower,upper,unit,method,
//!   calibration_version,flag,qa`. Traits: `dry_matter` (g/m2), `growth_rate`
//!   (g/m2/day), `growth_delta` (g/m2/day, the change of the growth rate from the previous
//!   week), `canopy_volume` (L) and `canopy_cover` (the share of the plot the canopy
//!   covers, 0–1, no interval).
//! - **GeoJSON** (RFC 7946): a FeatureCollection of the plot polygons in WGS84 `[lon, lat]`,
//!   exterior rings counter-clockwise and closed, with the latest week's values and flag as
//!   properties, so QGIS can style the field by `flag`.

use std::fmt::Write as _;

use serde_json::{Map, Value, json};

use super::model::{Interval, PlotView, ReportModel, WeekView};

/// The CSV header, in order.
pub const CSV_HEADER: [&str; 12] = [
    "plot_id",
    "date",
    "days_after_reference",
    "trait",
    "value",
    "lower",
    "upper",
    "unit",
    "method",
    "calibration_version",
    "flag",
    "qa",
];

/// Quote a CSV field when it holds a comma, quote, CR or LF (RFC 4180).
pub fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\r', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn num(v: Option<f64>) -> String {
    match v {
        // Shortest round-trip form: no precision is lost for R or Python.
        Some(x) if x.is_finite() => format!("{x}"),
        _ => String::new(),
    }
}

fn traits(w: &WeekView) -> [(&'static str, &'static str, Option<Interval>); 5] {
    [
        ("dry_matter", "g/m2", w.dm_g_m2),
        ("growth_rate", "g/m2/day", w.growth_rate),
        ("growth_delta", "g/m2/day", w.growth_delta),
        ("canopy_volume", "L", w.volume_l),
        ("canopy_cover", "1", w.canopy_cover.map(Interval::bare)),
    ]
}

/// The long-format CSV of every plot-week and trait with a value.
pub fn csv(model: &ReportModel) -> String {
    let mut s = CSV_HEADER.join(",");
    s.push_str("\r\n");
    for p in &model.plots {
        for w in &p.weeks {
            for (name, unit, v) in traits(w) {
                let Some(v) = v else { continue };
                let row = [
                    csv_field(&p.id),
                    w.date.format("%Y-%m-%d").to_string(),
                    w.days_after_reference
                        .map(|d| d.to_string())
                        .unwrap_or_default(),
                    name.to_string(),
                    num(Some(v.value)),
                    num(v.lower),
                    num(v.upper),
                    unit.to_string(),
                    csv_field(&w.method),
                    w.calibration_version
                        .map(|c| c.to_string())
                        .unwrap_or_default(),
                    w.flag.as_str().to_string(),
                    w.qa.badge().as_str().to_string(),
                ];
                let _ = write!(s, "{}\r\n", row.join(","));
            }
        }
    }
    s
}

/// A closed ring, counter-clockwise (RFC 7946 §3.1.6 right-hand rule).
pub(crate) fn ccw_closed(ring: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let mut r: Vec<[f64; 2]> = ring.to_vec();
    if r.len() > 1 && r.first() == r.last() {
        r.pop();
    }
    let area2: f64 = (0..r.len())
        .map(|i| {
            let (a, b) = (r[i], r[(i + 1) % r.len()]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum();
    if area2 < 0.0 {
        r.reverse();
    }
    if let Some(&f) = r.first() {
        r.push(f);
    }
    r
}

fn opt(v: Option<f64>) -> Value {
    match v {
        Some(x) if x.is_finite() => json!(x),
        _ => Value::Null,
    }
}

/// A plot's GeoJSON properties (also the GeoPackage `plots` layer's attributes).
pub(crate) fn properties(model: &ReportModel, p: &PlotView) -> Map<String, Value> {
    let mut m = Map::new();
    m.insert("plot_id".into(), json!(p.id));
    m.insert("name".into(), json!(p.name));
    m.insert("role".into(), json!(p.role));
    m.insert("area_m2".into(), opt(Some(p.area_m2)));
    let last = p.weeks.last();
    let latest = p.latest();
    m.insert("flag".into(), json!(p.flag().as_str()));
    m.insert(
        "flag_since".into(),
        p.flagged_since()
            .map(|d| json!(d.format("%Y-%m-%d").to_string()))
            .unwrap_or(Value::Null),
    );
    m.insert(
        "reason".into(),
        json!(last.map(|w| w.reason.as_str()).unwrap_or("")),
    );
    m.insert(
        "date".into(),
        latest
            .map(|w| json!(w.date.format("%Y-%m-%d").to_string()))
            .unwrap_or(Value::Null),
    );
    m.insert(
        "days_after_reference".into(),
        latest
            .and_then(|w| w.days_after_reference)
            .map(|d| json!(d))
            .unwrap_or(Value::Null),
    );
    let dm = latest.and_then(|w| w.dm_g_m2);
    m.insert("dm_g_m2".into(), opt(dm.map(|i| i.value)));
    m.insert("dm_low_g_m2".into(), opt(dm.and_then(|i| i.lower)));
    m.insert("dm_high_g_m2".into(), opt(dm.and_then(|i| i.upper)));
    m.insert(
        "growth_rate_g_m2_day".into(),
        opt(latest.and_then(|w| w.growth_rate).map(|i| i.value)),
    );
    m.insert(
        "growth_delta_g_m2_day".into(),
        opt(latest.and_then(|w| w.growth_delta).map(|i| i.value)),
    );
    m.insert(
        "canopy_volume_l".into(),
        opt(latest.and_then(|w| w.volume_l).map(|i| i.value)),
    );
    m.insert(
        "qa".into(),
        latest
            .map(|w| json!(w.qa.badge().as_str()))
            .unwrap_or(Value::Null),
    );
    m.insert(
        "calibration_version".into(),
        latest
            .and_then(|w| w.calibration_version)
            .or(model.meta.calibration_version)
            .map(|v| json!(v))
            .unwrap_or(Value::Null),
    );
    m
}

/// The GeoJSON FeatureCollection of the plots with their latest values.
pub fn geojson(model: &ReportModel) -> Value {
    let features: Vec<Value> = model
        .plots
        .iter()
        .filter(|p| p.polygon_wgs84.len() >= 3)
        .map(|p| {
            json!({
                "type": "Feature",
                "id": p.id,
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [ccw_closed(&p.polygon_wgs84)],
                },
                "properties": properties(model, p),
            })
        })
        .collect();
    json!({
        "type": "FeatureCollection",
        "name": model.meta.field_name,
        "features": features,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_quoting() {
        assert_eq!(csv_field("P1"), "P1");
        assert_eq!(csv_field("a,b"), "\"a,b\"");
        assert_eq!(csv_field("say \"hi\""), "\"say \"\"hi\"\"\"");
        assert_eq!(csv_field("two\nlines"), "\"two\nlines\"");
    }

    #[test]
    fn rings_are_closed_and_counter_clockwise() {
        let cw = [[0.0, 0.0], [0.0, 1.0], [1.0, 1.0], [1.0, 0.0]];
        let r = ccw_closed(&cw);
        assert_eq!(r.len(), 5);
        assert_eq!(r.first(), r.last());
        let a2: f64 = r
            .windows(2)
            .map(|w| w[0][0] * w[1][1] - w[1][0] * w[0][1])
            .sum();
        assert!((a2 - 2.0).abs() < 1e-12, "twice the area, positive: {a2}");
        // An already closed CCW ring stays as is.
        let ccw = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 0.0]];
        assert_eq!(ccw_closed(&ccw), ccw.to_vec());
    }

    #[test]
    fn csv_rows_per_trait_and_geojson_latest() {
        let m = crate::report::tests::model();
        let text = csv(&m);
        let lines: Vec<&str> = text.split("\r\n").filter(|l| !l.is_empty()).collect();
        assert_eq!(lines[0], CSV_HEADER.join(","));
        // Every week of every fixture plot has dm + volume + cover; all but the first growth
        // + delta.
        let weeks: usize = m.plots.iter().map(|p| p.weeks.len()).sum();
        let with_growth: usize = m
            .plots
            .iter()
            .flat_map(|p| &p.weeks)
            .filter(|w| w.growth_rate.is_some())
            .count();
        let with_delta: usize = m
            .plots
            .iter()
            .flat_map(|p| &p.weeks)
            .filter(|w| w.growth_delta.is_some())
            .count();
        assert_eq!(lines.len() - 1, 3 * weeks + with_growth + with_delta);
        let cover = lines.iter().find(|l| l.contains(",canopy_cover,")).unwrap();
        assert!(cover.contains(",0.4,,,1,"), "{cover}");
        let g = geojson(&m);
        let f = &g["features"][0];
        assert_eq!(f["geometry"]["type"], "Polygon");
        let last = m.plots[0].latest().expect("latest");
        let dm = last.dm_g_m2.expect("dm").value;
        assert_eq!(f["properties"]["dm_g_m2"].as_f64(), Some(dm));
        assert_eq!(f["properties"]["flag"], m.plots[0].flag().as_str());
    }
}
