//! GeoPackage geometry blobs (OGC GeoPackage 1.3, §2.1.3 "GeoPackage Binary"): what a
//! feature table's geometry column holds.
//!
//! ```text
//! 'G' 'P'  version 0  flags  srs_id (int32)  envelope (0 or 4 doubles)  ISO WKB geometry
//! ```
//!
//! Everything is written little-endian, and the flags byte says so (bit 0). Polygons carry
//! the `[minx, maxx, miny, maxy]` envelope (envelope code 1, bits 1–3) so readers can skip
//! a feature without parsing it; points carry none (code 0), as the standard recommends,
//! since a point's envelope is the point. Only the two types haulm writes are here: 2-D
//! points and polygons.

/// Envelope code 1: `[minx, maxx, miny, maxy]`, shifted into flag bits 1–3.
const ENVELOPE_XY: u8 = 1 << 1;
/// Flag bit 0: header and WKB are little-endian.
const LITTLE_ENDIAN: u8 = 1;
/// WKB byte-order marker for little-endian.
const WKB_LE: u8 = 1;
/// WKB geometry type codes (ISO 13249-3 / OGC simple features).
const WKB_POINT: u32 = 1;
const WKB_POLYGON: u32 = 3;

/// A 2-D geometry, `[x, y]` in the layer's SRS (for EPSG:4326 `[lon, lat]`, degrees:
/// GeoPackage always stores x = longitude whatever the SRS's axis order).
#[derive(Debug, Clone, PartialEq)]
pub enum Geometry {
    /// One position.
    Point([f64; 2]),
    /// Closed rings, the exterior first, then holes.
    Polygon(Vec<Vec<[f64; 2]>>),
}

impl Geometry {
    /// The geometry type name for `gpkg_geometry_columns` and the column's declared type.
    pub fn type_name(&self) -> &'static str {
        match self {
            Geometry::Point(_) => "POINT",
            Geometry::Polygon(_) => "POLYGON",
        }
    }

    fn coords(&self) -> impl Iterator<Item = &[f64; 2]> {
        let (point, rings) = match self {
            Geometry::Point(p) => (Some(p), &[][..]),
            Geometry::Polygon(r) => (None, r.as_slice()),
        };
        point.into_iter().chain(rings.iter().flatten())
    }

    /// Whether the geometry can be written: finite coordinates, and for a polygon a
    /// non-empty exterior whose rings are each closed with at least four positions.
    pub fn is_valid(&self) -> bool {
        let rings_ok = match self {
            Geometry::Point(_) => true,
            Geometry::Polygon(rings) => {
                !rings.is_empty() && rings.iter().all(|r| r.len() >= 4 && r.first() == r.last())
            }
        };
        rings_ok && self.coords().all(|c| c[0].is_finite() && c[1].is_finite())
    }

    /// `[minx, maxx, miny, maxy]` (GeoPackage's envelope order), `None` without positions.
    pub fn envelope(&self) -> Option<[f64; 4]> {
        self.coords().fold(None, |env, c| {
            let [x0, x1, y0, y1] = env.unwrap_or([c[0], c[0], c[1], c[1]]);
            Some([x0.min(c[0]), x1.max(c[0]), y0.min(c[1]), y1.max(c[1])])
        })
    }

    /// The geometry as little-endian ISO WKB.
    pub fn wkb(&self) -> Vec<u8> {
        let mut out = vec![WKB_LE];
        let xy = |out: &mut Vec<u8>, c: &[f64; 2]| {
            out.extend_from_slice(&c[0].to_le_bytes());
            out.extend_from_slice(&c[1].to_le_bytes());
        };
        match self {
            Geometry::Point(p) => {
                out.extend_from_slice(&WKB_POINT.to_le_bytes());
                xy(&mut out, p);
            }
            Geometry::Polygon(rings) => {
                out.extend_from_slice(&WKB_POLYGON.to_le_bytes());
                out.extend_from_slice(&count(rings.len()).to_le_bytes());
                for r in rings {
                    out.extend_from_slice(&count(r.len()).to_le_bytes());
                    for c in r {
                        xy(&mut out, c);
                    }
                }
            }
        }
        out
    }

    /// The GeoPackage binary blob in SRS `srs_id`; `None` when the geometry is not valid
    /// ([`Self::is_valid`]), for the caller to store a NULL geometry instead.
    pub fn to_blob(&self, srs_id: i32) -> Option<Vec<u8>> {
        if !self.is_valid() {
            return None;
        }
        let envelope = match self {
            Geometry::Point(_) => None,
            Geometry::Polygon(_) => self.envelope(),
        };
        let flags = LITTLE_ENDIAN | if envelope.is_some() { ENVELOPE_XY } else { 0 };
        let mut out = vec![b'G', b'P', 0, flags];
        out.extend_from_slice(&srs_id.to_le_bytes());
        for v in envelope.iter().flatten() {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend(self.wkb());
        Some(out)
    }
}

/// A ring or part count as WKB's uint32 (saturating: no ring comes near 4 billion
/// positions, and a wrong count is refused by readers rather than misread).
fn count(n: usize) -> u32 {
    u32::try_from(n).unwrap_or(u32::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn le(v: f64) -> [u8; 8] {
        v.to_le_bytes()
    }

    #[test]
    fn point_blob_is_header_without_envelope_then_wkb() {
        let b = Geometry::Point([1.0, 2.0]).to_blob(4326).expect("valid");
        // 'GP', version 0, flags: little-endian, no envelope; srs 4326 = 0x10E6.
        assert_eq!(&b[..8], &[0x47, 0x50, 0x00, 0x01, 0xE6, 0x10, 0x00, 0x00]);
        let wkb: Vec<u8> = [
            &[0x01, 0x01, 0x00, 0x00, 0x00][..],
            &[0, 0, 0, 0, 0, 0, 0xF0, 0x3F],
            &[0, 0, 0, 0, 0, 0, 0x00, 0x40],
        ]
        .concat();
        assert_eq!(&b[8..], wkb.as_slice());
        assert_eq!(b.len(), 8 + 21);
    }

    #[test]
    fn polygon_blob_has_its_envelope_and_rings() {
        let ring = vec![[10.0, 50.0], [11.5, 50.0], [11.5, 52.0], [10.0, 50.0]];
        let g = Geometry::Polygon(vec![ring.clone()]);
        assert_eq!(g.envelope(), Some([10.0, 11.5, 50.0, 52.0]));
        let b = g.to_blob(4326).expect("valid");
        // flags 0x03: little-endian, envelope code 1 (minx, maxx, miny, maxy).
        assert_eq!(&b[..8], &[0x47, 0x50, 0x00, 0x03, 0xE6, 0x10, 0x00, 0x00]);
        let env: Vec<u8> = [le(10.0), le(11.5), le(50.0), le(52.0)].concat();
        assert_eq!(&b[8..40], env.as_slice());
        // WKB: LE, type 3, one ring of four positions.
        assert_eq!(
            &b[40..53],
            &[0x01, 0x03, 0, 0, 0, 0x01, 0, 0, 0, 0x04, 0, 0, 0]
        );
        let pts: Vec<u8> = ring
            .iter()
            .flat_map(|c| [le(c[0]), le(c[1])])
            .flatten()
            .collect();
        assert_eq!(&b[53..], pts.as_slice());
        assert_eq!(b.len(), 40 + 13 + 4 * 16);
        assert_eq!(&b[40..], g.wkb().as_slice());
    }

    #[test]
    fn the_undefined_srs_ids_encode_as_signed() {
        let b = Geometry::Point([0.0, 0.0]).to_blob(-1).expect("valid");
        assert_eq!(&b[4..8], &[0xFF, 0xFF, 0xFF, 0xFF]);
    }

    #[test]
    fn invalid_geometries_give_no_blob() {
        assert_eq!(Geometry::Point([f64::NAN, 1.0]).to_blob(4326), None);
        let open = vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        assert_eq!(Geometry::Polygon(vec![open]).to_blob(4326), None);
        let short = vec![[0.0, 0.0], [1.0, 0.0], [0.0, 0.0]];
        assert_eq!(Geometry::Polygon(vec![short]).to_blob(4326), None);
        assert_eq!(Geometry::Polygon(vec![]).to_blob(4326), None);
        let inf = vec![[0.0, 0.0], [f64::INFINITY, 0.0], [1.0, 1.0], [0.0, 0.0]];
        assert_eq!(Geometry::Polygon(vec![inf]).to_blob(4326), None);
    }
}
