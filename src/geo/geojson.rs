//! Plot polygons from a GeoJSON FeatureCollection (RFC 7946: WGS84, positions `[lon, lat]`).
//!
//! Each feature must be a `Polygon` without holes and carry its plot id in a property
//! (`plot_id` by default; a string or an integer). `name` (default: the id) and `role`
//! (default `"plot"`) are optional string properties. Validation that needs metres (closure,
//! self-intersection, area) happens after projection, in [`crate::archive`]; this module checks
//! the structure, the lon/lat ranges and the uniqueness of ids, naming the feature in every
//! error.

use std::collections::BTreeSet;
use std::path::Path;

use serde_json::Value;

use crate::geo::polygon::{self, Point};
use crate::{Error, Result};

/// One plot as read from the file, before projection.
#[derive(Debug, Clone, PartialEq)]
pub struct PlotFeature {
    /// The plot id (the id property's value, verbatim).
    pub id: String,
    /// The `name` property, or the id.
    pub name: String,
    /// The `role` property, or `"plot"`.
    pub role: String,
    /// The exterior ring, `[lon, lat]` degrees, closed, consecutive duplicates removed.
    pub ring_lon_lat: Vec<Point>,
}

/// The default name of the property that holds a plot's id.
pub const DEFAULT_ID_PROPERTY: &str = "plot_id";

/// Parse `text` (the contents of `path`) as a FeatureCollection of plot polygons.
pub fn parse_plots(path: &Path, text: &str, id_property: &str) -> Result<Vec<PlotFeature>> {
    let bad = |reason: String| Error::input(path, reason);
    let root: Value = serde_json::from_str(text).map_err(|e| {
        bad(format!(
            "not JSON (line {}, column {}): {e}",
            e.line(),
            e.column()
        ))
    })?;
    if root.get("type").and_then(Value::as_str) != Some("FeatureCollection") {
        return Err(bad("not a GeoJSON FeatureCollection (\"type\" must be \
                        \"FeatureCollection\")"
            .into()));
    }
    if let Some(crs) = root.get("crs") {
        // RFC 7946 dropped "crs"; old GDAL writes it. Only WGS84 names are accepted.
        let name = crs
            .pointer("/properties/name")
            .and_then(Value::as_str)
            .unwrap_or("");
        let wgs84 = ["CRS84", "4326"].iter().any(|k| name.contains(k));
        if !wgs84 {
            return Err(bad(format!(
                "coordinates are in CRS {name:?}, not WGS84; export as EPSG:4326"
            )));
        }
    }
    let features = root
        .get("features")
        .and_then(Value::as_array)
        .ok_or_else(|| bad("the FeatureCollection has no \"features\" array".into()))?;
    if features.is_empty() {
        return Err(bad("the FeatureCollection has no features".into()));
    }
    let mut seen = BTreeSet::new();
    let mut out = Vec::with_capacity(features.len());
    for (i, f) in features.iter().enumerate() {
        let where_ = |msg: String| bad(format!("feature {i}: {msg}"));
        let props = f.get("properties").and_then(Value::as_object);
        let id = match props.and_then(|p| p.get(id_property)) {
            Some(Value::String(s)) if !s.trim().is_empty() => s.clone(),
            Some(Value::Number(n)) if n.is_i64() || n.is_u64() => n.to_string(),
            Some(other) => {
                return Err(where_(format!(
                    "property {id_property:?} must be a non-empty string or an integer, is {other}"
                )));
            }
            None => {
                return Err(where_(format!(
                    "has no {id_property:?} property (choose another with --id-property)"
                )));
            }
        };
        let where_ = |msg: String| bad(format!("feature {i} (plot {id:?}): {msg}"));
        if !seen.insert(id.clone()) {
            return Err(where_("the plot id appears more than once".into()));
        }
        let text_prop = |key: &str| -> Result<Option<String>> {
            match props.and_then(|p| p.get(key)) {
                None | Some(Value::Null) => Ok(None),
                Some(Value::String(s)) => Ok(Some(s.clone())),
                Some(other) => Err(where_(format!(
                    "property {key:?} must be a string, is {other}"
                ))),
            }
        };
        let name = text_prop("name")?.unwrap_or_else(|| id.clone());
        let role = text_prop("role")?.unwrap_or_else(|| "plot".to_string());
        let geom = f
            .get("geometry")
            .filter(|g| !g.is_null())
            .ok_or_else(|| where_("has no geometry".into()))?;
        let coords = geom.get("coordinates").and_then(Value::as_array);
        // QGIS and ogr2ogr write plots as MultiPolygons of one part: that part is the plot.
        let rings = match geom.get("type").and_then(Value::as_str) {
            Some("Polygon") => {
                coords.ok_or_else(|| where_("Polygon has no \"coordinates\" array".into()))?
            }
            Some("MultiPolygon") => {
                let parts = coords
                    .ok_or_else(|| where_("MultiPolygon has no \"coordinates\" array".into()))?;
                match parts.as_slice() {
                    [one] => one.as_array().ok_or_else(|| {
                        where_("the MultiPolygon's part is not an array of rings".into())
                    })?,
                    _ => {
                        return Err(where_(format!(
                            "geometry is a MultiPolygon of {} parts; a plot must be one area \
                             (split it into one feature per part, or dissolve the parts)",
                            parts.len()
                        )));
                    }
                }
            }
            Some(t) => {
                return Err(where_(format!(
                    "geometry is a {t}; each plot must be one Polygon (or a MultiPolygon of one part)"
                )));
            }
            None => return Err(where_("geometry has no \"type\"".into())),
        };
        match rings.len() {
            0 => return Err(where_("Polygon has no ring".into())),
            1 => {}
            n => {
                return Err(where_(format!(
                    "Polygon has {} holes; plots with holes are not supported",
                    n - 1
                )));
            }
        }
        let ring = rings[0]
            .as_array()
            .ok_or_else(|| where_("the ring is not an array of positions".into()))?;
        let mut pts = Vec::with_capacity(ring.len());
        for (j, pos) in ring.iter().enumerate() {
            let xy = pos
                .as_array()
                .filter(|a| a.len() == 2 || a.len() == 3)
                .and_then(|a| Some([a[0].as_f64()?, a[1].as_f64()?]))
                .ok_or_else(|| where_(format!("position {j} is not [lon, lat] numbers")))?;
            pts.push(xy);
        }
        polygon::check_lon_lat(&pts).map_err(&where_)?;
        let pts = polygon::dedup_ring(&pts);
        if pts.len() >= 2 && pts.first() != pts.last() {
            return Err(where_(
                "the ring is not closed (its last position differs from its first)".into(),
            ));
        }
        out.push(PlotFeature {
            id,
            name,
            role,
            ring_lon_lat: pts,
        });
    }
    Ok(out)
}

/// The GeoJSON text of a Polygon geometry for a `[lon, lat]` ring.
pub fn polygon_geometry(ring_lon_lat: &[Point]) -> String {
    serde_json::json!({ "type": "Polygon", "coordinates": [ring_lon_lat] }).to_string()
}

/// Read back [`polygon_geometry`]'s ring.
pub fn ring_of_geometry(geometry: &str) -> Option<Vec<Point>> {
    let v: Value = serde_json::from_str(geometry).ok()?;
    let ring = v.pointer("/coordinates/0")?.as_array()?;
    ring.iter()
        .map(|p| Some([p.get(0)?.as_f64()?, p.get(1)?.as_f64()?]))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fc(features: &str) -> String {
        format!(r#"{{"type":"FeatureCollection","features":[{features}]}}"#)
    }
    const SQ: &str = "[[[11.0,55.0],[11.001,55.0],[11.001,55.001],[11.0,55.001],[11.0,55.0]]]";

    fn feat(props: &str, coords: &str) -> String {
        format!(
            r#"{{"type":"Feature","properties":{props},"geometry":{{"type":"Polygon","coordinates":{coords}}}}}"#
        )
    }

    #[test]
    fn reads_ids_names_roles_and_integer_ids() {
        let text = fc(&format!(
            "{},{}",
            feat(
                r#"{"plot_id":"A1","name":"North <b>\"x\"</b>","role":"trial"}"#,
                SQ
            ),
            feat(r#"{"plot_id":7}"#, SQ)
        ));
        let p = parse_plots(Path::new("p.geojson"), &text, "plot_id").unwrap();
        assert_eq!(p.len(), 2);
        assert_eq!(p[0].id, "A1");
        assert_eq!(p[0].name, "North <b>\"x\"</b>");
        assert_eq!(p[0].role, "trial");
        assert_eq!(p[1].id, "7");
        assert_eq!(p[1].name, "7");
        assert_eq!(p[1].role, "plot");
        assert_eq!(p[0].ring_lon_lat.len(), 5);
        let g = polygon_geometry(&p[0].ring_lon_lat);
        assert_eq!(ring_of_geometry(&g).unwrap(), p[0].ring_lon_lat);
    }

    fn err(text: &str) -> String {
        parse_plots(Path::new("plots.geojson"), text, "plot_id")
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn structural_errors_name_the_file_and_feature() {
        let e = err("{nope");
        assert!(e.starts_with("plots.geojson: not JSON"), "{e}");
        assert!(err(r#"{"type":"Feature"}"#).contains("FeatureCollection"));
        let e = err(&fc(&feat(r#"{"id":"A"}"#, SQ)));
        assert!(
            e.contains("feature 0") && e.contains("--id-property"),
            "{e}"
        );
        let e = err(&fc(&format!(
            "{},{}",
            feat(r#"{"plot_id":"A"}"#, SQ),
            feat(r#"{"plot_id":"A"}"#, SQ)
        )));
        assert!(
            e.contains("feature 1") && e.contains("more than once"),
            "{e}"
        );
        let e = err(&fc(
            r#"{"type":"Feature","properties":{"plot_id":"P"},"geometry":{"type":"Point","coordinates":[11,55]}}"#,
        ));
        assert!(e.contains("Point") && e.contains("\"P\""), "{e}");
        let holes = "[[[11.0,55.0],[11.01,55.0],[11.01,55.01],[11.0,55.0]],[[11.001,55.001],[11.002,55.001],[11.002,55.002],[11.001,55.001]]]";
        assert!(err(&fc(&feat(r#"{"plot_id":"H"}"#, holes))).contains("holes"));
        let open = "[[[11.0,55.0],[11.001,55.0],[11.001,55.001],[11.0,55.001]]]";
        assert!(err(&fc(&feat(r#"{"plot_id":"O"}"#, open))).contains("not closed"));
        assert!(err(&fc("")).contains("no features"));
    }

    #[test]
    fn projected_and_foreign_crs_are_refused() {
        let utm = "[[[650000,6130000],[650010,6130000],[650010,6130010],[650000,6130000]]]";
        assert!(err(&fc(&feat(r#"{"plot_id":"U"}"#, utm))).contains("projected"));
        let text = format!(
            r#"{{"type":"FeatureCollection","crs":{{"type":"name","properties":{{"name":"urn:ogc:def:crs:EPSG::25832"}}}},"features":[{}]}}"#,
            feat(r#"{"plot_id":"A"}"#, SQ)
        );
        assert!(err(&text).contains("25832"));
    }

    #[test]
    fn a_custom_id_property_is_used() {
        let text = fc(&feat(r#"{"fid":"Z9"}"#, SQ));
        let p = parse_plots(Path::new("p"), &text, "fid").unwrap();
        assert_eq!(p[0].id, "Z9");
    }

    #[test]
    fn a_one_part_multipolygon_is_its_polygon_and_more_parts_are_refused() {
        let multi = |parts: &str| {
            fc(&format!(
                r#"{{"type":"Feature","properties":{{"plot_id":"Q7"}},"geometry":{{"type":"MultiPolygon","coordinates":[{parts}]}}}}"#
            ))
        };
        let one = parse_plots(Path::new("p.geojson"), &multi(SQ), "plot_id").unwrap();
        let plain = parse_plots(
            Path::new("p.geojson"),
            &fc(&feat(r#"{"plot_id":"Q7"}"#, SQ)),
            "plot_id",
        )
        .unwrap();
        assert_eq!(one, plain);
        let e = err(&multi(&format!("{SQ},{SQ},{SQ}")));
        assert!(
            e.contains("plot \"Q7\"") && e.contains("MultiPolygon of 3 parts"),
            "{e}"
        );
    }
}
