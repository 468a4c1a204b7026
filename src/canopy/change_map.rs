//! The Δz raster an accepted estimate measured, kept with the estimate so that a report
//! draws what the estimate used rather than running the pipeline again.
//!
//! # Method
//!
//! The change-cloud columns (reference ground frame) are placed in the field's ENU frame
//! through the reference's GNSS pose and binned at [`CELL_M`] over the plot polygon's
//! bounding box plus 5 % of its larger side; a cell's Δz is the mean of its columns less
//! the soil level the estimate subtracted (the height the volume summed), rounded to whole
//! millimetres. Stored as `i16` mm (±32 m, far beyond any canopy), [`NO_DATA`] for an empty
//! cell, zstd-compressed: a 1.5 m × 3 m plot is ~45 k cells, a few tens of kB per frame.
//!
//! # Failure modes
//!
//! [`DzRaster::decode`] refuses a blob whose length or encoding does not match its
//! geometry (a damaged or foreign row) with [`crate::Error::Other`]; nothing panics.

use crate::geo::GroundPose;

/// Cell of the stored raster, metres: the pipeline's 3 mm columns averaged, fine enough to
/// see single plants, coarse enough to store with every accepted frame.
pub const CELL_M: f64 = 0.01;

/// The `i16` that marks a cell without any column.
pub const NO_DATA: i16 = i16::MIN;

/// How [`DzRaster::encode`] lays out the bytes (the `encoding` column).
pub const ENCODING: &str = "zstd-i16le-mm";

/// Largest raster stored, cells: a degenerate polygon (a field-sized plot at 1 cm) is not
/// worth megabytes per frame.
const MAX_CELLS: usize = 4_000_000;

/// A top-down Δz grid in the field's ENU frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DzRaster {
    /// West edge (ENU east), millimetres (whole mm keep the struct `Eq` and exact).
    pub x0_mm: i64,
    /// South edge (ENU north), millimetres.
    pub y0_mm: i64,
    /// Cell size, millimetres.
    pub cell_mm: i64,
    /// Cells west → east.
    pub nx: usize,
    /// Cells south → north.
    pub ny: usize,
    /// Δz in mm, row-major from the south-west cell (`iy * nx + ix`); [`NO_DATA`] = empty.
    pub dz_mm: Vec<i16>,
}

impl DzRaster {
    /// The raster of a plot: `xy_ground` (reference ground frame, metres) placed in ENU by
    /// `reference_pose`, `dz` metres less `level`, over `polygon_en`'s padded bounding box.
    /// `None` when the polygon is degenerate or the grid would be unreasonably large.
    pub fn of_plot(
        polygon_en: &[[f64; 2]],
        reference_pose: &GroundPose,
        xy_ground: &[[f64; 2]],
        dz: &[f64],
        level: f64,
    ) -> Option<DzRaster> {
        let (mut x0, mut x1, mut y0, mut y1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for q in polygon_en {
            (x0, x1, y0, y1) = (x0.min(q[0]), x1.max(q[0]), y0.min(q[1]), y1.max(q[1]));
        }
        let pad = 0.05 * (x1 - x0).max(y1 - y0);
        let en: Vec<[f64; 2]> = xy_ground
            .iter()
            .map(|p| reference_pose.to_en(p[0], p[1]))
            .collect();
        let dz: Vec<f64> = dz.iter().map(|d| d - level).collect();
        Self::from_columns(&en, &dz, CELL_M, [x0 - pad, x1 + pad, y0 - pad, y1 + pad])
    }

    /// Bin columns (ENU `xy`, metres, with their `dz`, metres) into cells of `cell_m`
    /// covering `bounds` = `[x0, x1, y0, y1]` (snapped outwards to whole mm); a cell's Δz is
    /// the mean of its columns. Columns outside or not finite are skipped.
    pub fn from_columns(
        xy: &[[f64; 2]],
        dz: &[f64],
        cell_m: f64,
        bounds: [f64; 4],
    ) -> Option<DzRaster> {
        let [x0, x1, y0, y1] = bounds;
        // Written so NaN bounds fail too.
        let ok = cell_m >= 0.001 && x1 > x0 && y1 > y0 && x0.abs() < 1e9 && y0.abs() < 1e9;
        if !ok {
            return None;
        }
        let cell_mm = (cell_m * 1e3).round() as i64;
        let (x0_mm, y0_mm) = ((x0 * 1e3).floor() as i64, (y0 * 1e3).floor() as i64);
        let cell = cell_mm as f64 * 1e-3;
        let (gx0, gy0) = (x0_mm as f64 * 1e-3, y0_mm as f64 * 1e-3);
        let nx = ((x1 - gx0) / cell).ceil() as usize;
        let ny = ((y1 - gy0) / cell).ceil() as usize;
        if nx == 0 || ny == 0 || nx.saturating_mul(ny) > MAX_CELLS {
            return None;
        }
        let mut sum = vec![0f64; nx * ny];
        let mut cnt = vec![0u32; nx * ny];
        for (p, &z) in xy.iter().zip(dz) {
            if !(p[0].is_finite() && p[1].is_finite() && z.is_finite()) {
                continue;
            }
            let (fx, fy) = ((p[0] - gx0) / cell, (p[1] - gy0) / cell);
            if fx < 0.0 || fy < 0.0 {
                continue;
            }
            let (ix, iy) = (fx as usize, fy as usize);
            if ix < nx && iy < ny {
                sum[iy * nx + ix] += z;
                cnt[iy * nx + ix] += 1;
            }
        }
        let dz_mm = sum
            .iter()
            .zip(&cnt)
            .map(|(s, &n)| {
                if n == 0 {
                    return NO_DATA;
                }
                let mm = (1e3 * s / f64::from(n)).round();
                // NO_DATA is i16::MIN: clamp one above it.
                mm.clamp(f64::from(i16::MIN + 1), f64::from(i16::MAX)) as i16
            })
            .collect();
        Some(DzRaster {
            x0_mm,
            y0_mm,
            cell_mm,
            nx,
            ny,
            dz_mm,
        })
    }

    /// Δz of cell (ix, iy) in metres, or `None` when empty or out of range.
    pub fn get_m(&self, ix: usize, iy: usize) -> Option<f64> {
        if ix >= self.nx || iy >= self.ny {
            return None;
        }
        self.dz_mm
            .get(iy * self.nx + ix)
            .filter(|&&v| v != NO_DATA)
            .map(|&v| f64::from(v) / 1e3)
    }

    /// The cells as [`ENCODING`] bytes.
    ///
    /// # Errors
    /// When zstd fails (it does not on in-memory input).
    pub fn encode(&self) -> crate::Result<Vec<u8>> {
        let raw: Vec<u8> = self.dz_mm.iter().flat_map(|v| v.to_le_bytes()).collect();
        zstd::stream::encode_all(raw.as_slice(), 3)
            .map_err(|e| crate::Error::Other(format!("change map: cannot compress: {e}")))
    }

    /// A raster of the given geometry from [`ENCODING`] bytes.
    ///
    /// # Errors
    /// An unknown encoding, an unreadable blob, or one whose size does not match `nx·ny`.
    pub fn decode(
        [x0_mm, y0_mm, cell_mm]: [i64; 3],
        nx: usize,
        ny: usize,
        encoding: &str,
        blob: &[u8],
    ) -> crate::Result<DzRaster> {
        let bad = |why: String| crate::Error::Other(format!("change map: {why}"));
        if encoding != ENCODING {
            return Err(bad(format!("unknown encoding {encoding:?}")));
        }
        if cell_mm <= 0 || nx == 0 || ny == 0 || nx.saturating_mul(ny) > MAX_CELLS {
            return Err(bad(format!("bad geometry {nx}×{ny} at {cell_mm} mm")));
        }
        // Bounded: a blob cannot inflate past the grid it claims to be.
        let mut raw = Vec::new();
        let want = 2 * nx * ny;
        let mut dec = zstd::stream::Decoder::new(blob).map_err(|e| bad(e.to_string()))?;
        std::io::Read::read_to_end(
            &mut std::io::Read::take(&mut dec, want as u64 + 1),
            &mut raw,
        )
        .map_err(|e| bad(e.to_string()))?;
        if raw.len() != want {
            return Err(bad(format!(
                "{} bytes for a {nx}×{ny} grid (needs {want})",
                raw.len()
            )));
        }
        let dz_mm = raw
            .chunks_exact(2)
            .map(|c| i16::from_le_bytes([c[0], c[1]]))
            .collect();
        Ok(DzRaster {
            x0_mm,
            y0_mm,
            cell_mm,
            nx,
            ny,
            dz_mm,
        })
    }
}

/// Which quarter of an `nx` × `ny` Δz grid (`get`: metres, `None` for an empty cell)
/// changed least, in words: the quarter with the lowest mean Δz among those holding at
/// least 5 % of the cells (fewer is a footprint's edge and says nothing). `None` without
/// data.
pub fn weakest_quarter(
    nx: usize,
    ny: usize,
    get: impl Fn(usize, usize) -> Option<f64>,
) -> Option<&'static str> {
    let mut sum = [0f64; 4];
    let mut cnt = [0u32; 4];
    for iy in 0..ny {
        for ix in 0..nx {
            if let Some(v) = get(ix, iy) {
                let q = usize::from(ix * 2 >= nx) + 2 * usize::from(iy * 2 >= ny);
                sum[q] += v;
                cnt[q] += 1;
            }
        }
    }
    let total: u32 = cnt.iter().sum();
    let (q, _) = (0..4)
        .filter(|&q| cnt[q] > 0 && f64::from(cnt[q]) >= 0.05 * f64::from(total))
        .map(|q| (q, sum[q] / f64::from(cnt[q])))
        .min_by(|a, b| a.1.total_cmp(&b.1))?;
    Some(match q {
        0 => "south-west quarter",
        1 => "south-east quarter",
        2 => "north-west quarter",
        _ => "north-east quarter",
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn columns_are_averaged_into_cells() {
        let xy = [
            [0.005, 0.005],
            [0.006, 0.004],
            [0.025, 0.015],
            [f64::NAN, 0.0],
        ];
        let dz = [0.10, 0.20, 0.05, 1.0];
        let r = DzRaster::from_columns(&xy, &dz, 0.01, [0.0, 0.03, 0.0, 0.02]).expect("grid");
        assert_eq!((r.nx, r.ny), (3, 2));
        assert_eq!(r.get_m(0, 0), Some(0.15));
        assert_eq!(r.get_m(2, 1), Some(0.05));
        assert_eq!(r.get_m(1, 0), None);
        assert_eq!(r.get_m(9, 9), None);
        assert!(DzRaster::from_columns(&xy, &dz, 0.0, [0.0, 1.0, 0.0, 1.0]).is_none());
        assert!(DzRaster::from_columns(&xy, &dz, 0.001, [0.0, 1e4, 0.0, 1e4]).is_none());
        assert!(DzRaster::from_columns(&xy, &dz, 0.01, [f64::NAN, 1.0, 0.0, 1.0]).is_none());
    }

    #[test]
    fn encoding_round_trips_and_refuses_damage() {
        let xy: Vec<[f64; 2]> = (0..500)
            .map(|i| [0.003 * f64::from(i % 50), 0.004 * f64::from(i / 50)])
            .collect();
        let dz: Vec<f64> = (0..500).map(|i| 0.001 * f64::from(i % 37) - 0.01).collect();
        let r = DzRaster::from_columns(&xy, &dz, 0.01, [-0.01, 0.2, -0.01, 0.05]).expect("grid");
        let blob = r.encode().expect("encode");
        let geom = [r.x0_mm, r.y0_mm, r.cell_mm];
        assert_eq!(
            DzRaster::decode(geom, r.nx, r.ny, ENCODING, &blob).expect("decode"),
            r
        );
        assert!(DzRaster::decode(geom, r.nx + 1, r.ny, ENCODING, &blob).is_err());
        assert!(DzRaster::decode(geom, r.nx, r.ny, "raw", &blob).is_err());
        assert!(DzRaster::decode(geom, r.nx, r.ny, ENCODING, &blob[..blob.len() / 2]).is_err());
        assert!(DzRaster::decode(geom, r.nx, r.ny, ENCODING, b"not zstd").is_err());
    }

    #[test]
    fn heights_saturate_instead_of_wrapping() {
        let r = DzRaster::from_columns(
            &[[0.0, 0.0], [0.015, 0.0]],
            &[-1e3, 1e3],
            0.01,
            [0.0, 0.02, 0.0, 0.01],
        )
        .expect("grid");
        assert_eq!(r.dz_mm, vec![i16::MIN + 1, i16::MAX]);
    }
}
