//! The field: plot layout along potato beds, and the soil with its ridges and texture.
//!
//! # Method
//!
//! Potatoes grow on ridges (hills) 0.75 m apart with plants 0.33 m apart in the row (report
//! section 2.1). A *bed* is two adjacent rows; the robot drives along the bed centre so one
//! frame (≈ 3.1 m across the rows, ≈ 1.66 m along them at 1.7 m) holds the bed's two rows and
//! half of each neighbour. A *plot* is a few consecutive plants of both rows of a bed, with
//! guard plants between plots, so it fits inside one frame with margin. Beds on the field's
//! edges have a border bed of guard plants beside them, so every frame sees a full canopy.
//!
//! The soil is a height field: a ridge profile across the rows, a slow along-row variation of
//! ridge height, and clod roughness from fractal value noise. Its albedo is a brown with
//! brightness and hue variation and darker moist patches (which the stereo matcher later
//! fails on). Both are tabulated once on a fine grid and read bilinearly, which keeps the
//! per-pixel ray–height-field intersection cheap.
//!
//! # Frames and units
//!
//! The *field frame* is metric: `u` along the rows (the robot's outbound direction), `v` across
//! them (to the left of outbound travel), `z` up with `z = 0` the mean soil level. The field
//! frame's `u` axis points `row_azimuth_rad` counter-clockwise from ENU east; see
//! [`FieldLayout::field_to_en`].

use serde::{Deserialize, Serialize};

use super::rng::fbm;

/// Where the plots are. Every default is the report's field (section 2.1) or a typical trial.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FieldLayout {
    /// Distance between potato rows, metres (report §2.1: 0.75 m).
    pub row_spacing_m: f64,
    /// Distance between plants in a row, metres (report §2.1: 0.33 m).
    pub plant_spacing_m: f64,
    /// Plants per row in one plot (two rows per plot). Default 3: the plot is ~1 m along the
    /// row, leaving ~0.3 m margin each side in a 1.66 m frame footprint.
    pub plants_per_row: usize,
    /// Guard plants per row between consecutive plots and at each bed end. Default 1.
    pub guard_plants: usize,
    /// Plots in one bed before the robot turns into the next. Default 3.
    pub plots_per_bed: usize,
    /// Bare headland before the first plant and after the last, metres. Default 2.
    pub headland_m: f64,
    /// Direction of the rows (field `u`), radians counter-clockwise from east. Default 0.55
    /// (≈ 31.5°): rows deliberately not aligned with north or east.
    pub row_azimuth_rad: f64,
    /// Ridge height, crest to furrow, metres. Default 0.12.
    pub ridge_height_m: f64,
}

impl Default for FieldLayout {
    fn default() -> Self {
        FieldLayout {
            row_spacing_m: 0.75,
            plant_spacing_m: 0.33,
            plants_per_row: 3,
            guard_plants: 1,
            plots_per_bed: 3,
            headland_m: 2.0,
            row_azimuth_rad: 0.55,
            ridge_height_m: 0.12,
        }
    }
}

/// One plot: its place and its plants.
#[derive(Debug, Clone, PartialEq)]
pub struct PlotGeom {
    /// Index (0-based) of the plot.
    pub index: usize,
    /// The bed it lies in.
    pub bed: usize,
    /// Polygon corners in the field frame (u, v), counter-clockwise.
    pub corners_uv: [[f64; 2]; 4],
    /// Centre of the plot in the field frame.
    pub centre_uv: [f64; 2],
}

/// A plant position in the field.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantSite {
    /// Unique index of the plant in the field.
    pub id: u32,
    /// Along-row position, metres.
    pub u: f64,
    /// Across-row position, metres.
    pub v: f64,
    /// Bed index; border beds are −1 and `beds`.
    pub bed: i32,
    /// The plot it belongs to, if any (guard and border plants belong to none).
    pub plot: Option<usize>,
}

impl FieldLayout {
    /// The number of beds needed for `plots` plots.
    pub fn beds(&self, plots: usize) -> usize {
        plots.div_ceil(self.plots_per_bed.max(1)).max(1)
    }

    /// Plants per row of one bed, guards included.
    pub fn plants_per_bed_row(&self) -> usize {
        self.plots_per_bed * (self.plants_per_row + self.guard_plants) + self.guard_plants
    }

    /// The along-row length of a bed's rows from first to last plant site edge, metres.
    pub fn row_length_m(&self) -> f64 {
        self.plants_per_bed_row() as f64 * self.plant_spacing_m
    }

    /// The centre line `v` of bed `b` (may be negative for the border bed).
    pub fn bed_centre_v(&self, b: i32) -> f64 {
        self.row_spacing_m * (1.0 + 2.0 * b as f64)
    }

    /// Along-row position of plant slot `j` of any row.
    pub fn slot_u(&self, j: usize) -> f64 {
        self.headland_m + self.plant_spacing_m * (j as f64 + 0.5)
    }

    /// Field extent (u_min, u_max, v_min, v_max) including border beds and headlands.
    pub fn extent(&self, plots: usize) -> [f64; 4] {
        let beds = self.beds(plots) as i32;
        [
            -0.5,
            2.0 * self.headland_m + self.row_length_m() + 0.5,
            self.bed_centre_v(-1) - 2.0 * self.row_spacing_m,
            self.bed_centre_v(beds) + 2.0 * self.row_spacing_m,
        ]
    }

    /// The plots of a field of `plots` plots, in order (bed by bed, along the bed).
    pub fn plots(&self, plots: usize) -> Vec<PlotGeom> {
        (0..plots)
            .map(|i| {
                let bed = i / self.plots_per_bed;
                let k = i % self.plots_per_bed;
                let first = self.guard_plants + k * (self.plants_per_row + self.guard_plants);
                let half = 0.5 * self.plant_spacing_m;
                let u0 = self.slot_u(first) - half;
                let u1 = self.slot_u(first + self.plants_per_row - 1) + half;
                let vc = self.bed_centre_v(bed as i32);
                let (v0, v1) = (vc - self.row_spacing_m, vc + self.row_spacing_m);
                PlotGeom {
                    index: i,
                    bed,
                    corners_uv: [[u0, v0], [u1, v0], [u1, v1], [u0, v1]],
                    centre_uv: [0.5 * (u0 + u1), vc],
                }
            })
            .collect()
    }

    /// Every plant site of the field: plot plants, guards, and the border beds.
    pub fn plants(&self, plots: usize) -> Vec<PlantSite> {
        let beds = self.beds(plots) as i32;
        let per_row = self.plants_per_bed_row();
        let mut out = Vec::new();
        for bed in -1..=beds {
            let vc = self.bed_centre_v(bed);
            for row in 0..2 {
                let v = vc + (row as f64 - 0.5) * self.row_spacing_m;
                for j in 0..per_row {
                    let plot = if bed >= 0 && bed < beds {
                        let jj = j as isize - self.guard_plants as isize;
                        let pitch = (self.plants_per_row + self.guard_plants) as isize;
                        let k = jj.div_euclid(pitch);
                        let within = jj.rem_euclid(pitch);
                        let idx = bed as isize * self.plots_per_bed as isize + k;
                        (jj >= 0
                            && k < self.plots_per_bed as isize
                            && within < self.plants_per_row as isize
                            && (idx as usize) < plots)
                            .then_some(idx as usize)
                    } else {
                        None
                    };
                    out.push(PlantSite {
                        id: out.len() as u32,
                        u: self.slot_u(j),
                        v,
                        bed,
                        plot,
                    });
                }
            }
        }
        out
    }

    /// Field frame (u, v) → ENU (east, north) offsets from the field origin.
    pub fn field_to_en(&self, u: f64, v: f64) -> [f64; 2] {
        let (s, c) = self.row_azimuth_rad.sin_cos();
        [u * c - v * s, u * s + v * c]
    }

    /// A direction in the field frame (angle from +u, CCW) → ENU yaw (CCW from east).
    pub fn field_yaw_to_enu(&self, yaw: f64) -> f64 {
        wrap_angle(yaw + self.row_azimuth_rad)
    }
}

pub use crate::geo::wrap_angle;

/// The soil: tabulated height (m) and albedo (linear RGB in 0..1) on a regular grid.
#[derive(Debug, Clone)]
pub struct Soil {
    u0: f64,
    v0: f64,
    cell: f64,
    nu: usize,
    nv: usize,
    height: Vec<f32>,
    albedo: Vec<[f32; 3]>,
    /// The seed its texture was drawn from (also used for per-texel detail).
    pub seed: u64,
}

/// Soil grid spacing, metres: finer than a pixel footprint at 1.7 m (3.06 mm) would buy
/// nothing visible; 4 mm keeps a field of ~50 m² at ~3 M cells.
const SOIL_CELL_M: f64 = 0.004;

impl Soil {
    /// Tabulate the soil of `layout` over `extent` (u_min, u_max, v_min, v_max).
    pub fn new(layout: &FieldLayout, extent: [f64; 4], seed: u64) -> Soil {
        use rayon::prelude::*;
        let cell = SOIL_CELL_M;
        let nu = ((extent[1] - extent[0]) / cell).ceil() as usize + 2;
        let nv = ((extent[3] - extent[2]) / cell).ceil() as usize + 2;
        let (u0, v0) = (extent[0], extent[2]);
        let amp = 0.5 * layout.ridge_height_m;
        let spacing = layout.row_spacing_m;
        let rows: Vec<(Vec<f32>, Vec<[f32; 3]>)> = (0..nv)
            .into_par_iter()
            .map(|j| {
                let v = v0 + j as f64 * cell;
                let mut hs = Vec::with_capacity(nu);
                let mut al = Vec::with_capacity(nu);
                // Ridge crests on the rows (v = spacing/2 + k·spacing); a flattened cosine,
                // as a ridger leaves them.
                let phase = std::f64::consts::TAU * (v - 0.5 * spacing) / spacing;
                let c = phase.cos();
                let ridge = c + 0.12 * (2.0 * phase).cos() - 0.12;
                for i in 0..nu {
                    let u = u0 + i as f64 * cell;
                    let crest = 1.0 + 0.25 * (fbm(seed, 1, u, v, 0.8, 2) - 0.5);
                    let clods = 0.010 * (fbm(seed, 2, u, v, 0.06, 3) - 0.5)
                        + 0.004 * (fbm(seed, 3, u, v, 0.018, 2) - 0.5);
                    hs.push((amp * crest * ridge + clods) as f32);
                    // Brightness and hue variation; moist dark patches, more in furrows.
                    let bright = 0.72 + 0.45 * fbm(seed, 4, u, v, 0.09, 3);
                    let moist = fbm(seed, 5, u, v, 0.35, 2) + 0.10 * (0.5 - 0.5 * c);
                    let dark = if moist > 0.70 {
                        0.35 + 0.65 * ((0.76 - moist) / 0.06).clamp(0.0, 1.0)
                    } else {
                        1.0
                    };
                    let hue = fbm(seed, 6, u, v, 0.25, 2) - 0.5;
                    let k = (bright * dark) as f32;
                    al.push([
                        k * (0.33 + 0.04 * hue as f32),
                        k * (0.245 + 0.015 * hue as f32),
                        k * (0.17 - 0.03 * hue as f32),
                    ]);
                }
                (hs, al)
            })
            .collect();
        let mut height = Vec::with_capacity(nu * nv);
        let mut albedo = Vec::with_capacity(nu * nv);
        for (h, a) in rows {
            height.extend(h);
            albedo.extend(a);
        }
        Soil {
            u0,
            v0,
            cell,
            nu,
            nv,
            height,
            albedo,
            seed,
        }
    }

    #[inline]
    fn locate(&self, u: f64, v: f64) -> (usize, f32, f32) {
        let fu = ((u - self.u0) / self.cell).clamp(0.0, (self.nu - 2) as f64);
        let fv = ((v - self.v0) / self.cell).clamp(0.0, (self.nv - 2) as f64);
        let (i, j) = (fu as usize, fv as usize);
        (
            j * self.nu + i,
            (fu - i as f64) as f32,
            (fv - j as f64) as f32,
        )
    }

    /// Soil height at (u, v), metres (clamped to the grid's edge outside it).
    #[inline]
    pub fn height(&self, u: f64, v: f64) -> f64 {
        let (k, a, b) = self.locate(u, v);
        let h = &self.height;
        let top = h[k] + (h[k + 1] - h[k]) * a;
        let bot = h[k + self.nu] + (h[k + self.nu + 1] - h[k + self.nu]) * a;
        (top + (bot - top) * b) as f64
    }

    /// Soil surface gradient (∂h/∂u, ∂h/∂v) at (u, v), by central differences.
    #[inline]
    pub fn gradient(&self, u: f64, v: f64) -> [f64; 2] {
        let d = self.cell;
        [
            (self.height(u + d, v) - self.height(u - d, v)) / (2.0 * d),
            (self.height(u, v + d) - self.height(u, v - d)) / (2.0 * d),
        ]
    }

    /// Soil albedo (linear RGB) at (u, v).
    #[inline]
    pub fn albedo(&self, u: f64, v: f64) -> [f32; 3] {
        let (k, a, b) = self.locate(u, v);
        let al = &self.albedo;
        let mut out = [0.0f32; 3];
        for (c, o) in out.iter_mut().enumerate() {
            let top = al[k][c] + (al[k + 1][c] - al[k][c]) * a;
            let bot = al[k + self.nu][c] + (al[k + self.nu + 1][c] - al[k + self.nu][c]) * a;
            *o = top + (bot - top) * b;
        }
        out
    }

    /// Where the ray `origin + t·dir` (dir pointing down, `dir[2] < 0`) meets the soil.
    ///
    /// The soil's slopes are below 1/tan of the widest view angle, so along any camera ray
    /// `z − h(x, y)` is monotonic and the fixed-point iteration `z ← h(ray(z))` converges to
    /// the single intersection (contraction factor ≤ slope · tan θ ≈ 0.5).
    pub fn intersect(&self, origin: [f64; 3], dir: [f64; 3]) -> Option<f64> {
        self.intersect_from(origin, dir, 0.0)
    }

    /// [`Self::intersect`], starting the iteration at height `z0` (a neighbour's hit).
    pub fn intersect_from(&self, origin: [f64; 3], dir: [f64; 3], z0: f64) -> Option<f64> {
        if dir[2] >= -1e-6 {
            return None;
        }
        let mut z = z0;
        for _ in 0..40 {
            let t = (z - origin[2]) / dir[2];
            let h = self.height(origin[0] + t * dir[0], origin[1] + t * dir[1]);
            if (h - z).abs() < 2e-5 {
                z = h;
                break;
            }
            z = h;
        }
        let t_final = (z - origin[2]) / dir[2];
        (t_final > 0.0 && t_final.is_finite()).then_some(t_final)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plots_have_two_rows_of_plants_and_fit_a_frame() {
        let l = FieldLayout::default();
        let plots = l.plots(5);
        assert_eq!(plots.len(), 5);
        let plants = l.plants(5);
        for p in &plots {
            let mine: Vec<_> = plants.iter().filter(|s| s.plot == Some(p.index)).collect();
            assert_eq!(mine.len(), 2 * l.plants_per_row, "plot {}", p.index);
            let [u0, v0] = p.corners_uv[0];
            let [u1, v1] = p.corners_uv[2];
            for s in mine {
                assert!(s.u > u0 && s.u < u1 && s.v > v0 && s.v < v1);
            }
            // Along-row length must fit the 1.66 m footprint with > 0.25 m margin each side.
            assert!(u1 - u0 < 1.66 - 0.5, "plot length {}", u1 - u0);
            assert!((v1 - v0 - 1.5).abs() < 1e-12);
        }
        // Rows in a plot are 0.75 m apart, plants 0.33 m apart.
        let p0: Vec<_> = plants.iter().filter(|s| s.plot == Some(0)).collect();
        let mut vs: Vec<f64> = p0.iter().map(|s| s.v).collect();
        vs.dedup();
        vs.sort_by(f64::total_cmp);
        vs.dedup();
        assert_eq!(vs.len(), 2);
        assert!((vs[1] - vs[0] - 0.75).abs() < 1e-12);
    }

    #[test]
    fn ridges_crest_on_rows_and_intersection_lies_on_the_surface() {
        let l = FieldLayout::default();
        let soil = Soil::new(&l, [0.0, 2.0, -1.0, 1.0], 5);
        // Crest (row at v = 0.375) is ~ridge_height above the furrow (v = 0.75), give or take
        // the clods and along-row variation.
        let crest: f64 = (0..50)
            .map(|i| soil.height(0.5 + 0.02 * i as f64, 0.375))
            .sum::<f64>()
            / 50.0;
        let furrow: f64 = (0..50)
            .map(|i| soil.height(0.5 + 0.02 * i as f64, 0.75))
            .sum::<f64>()
            / 50.0;
        assert!((crest - furrow - 0.12).abs() < 0.03, "{crest} {furrow}");
        let o = [1.0, 0.0, 1.7];
        let d = [0.3, -0.2, -1.0];
        let t = soil.intersect(o, d).expect("hit");
        let p = [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
        assert!((p[2] - soil.height(p[0], p[1])).abs() < 1e-4);
    }

    #[test]
    fn soil_albedo_is_brown() {
        let l = FieldLayout::default();
        let soil = Soil::new(&l, [0.0, 1.0, 0.0, 1.0], 11);
        for i in 0..100 {
            let a = soil.albedo(0.01 * i as f64, 0.3 + 0.005 * i as f64);
            let s = a[0] + a[1] + a[2];
            let exgr = (2.0 * a[1] - a[0] - a[2]) / s - (1.4 * a[0] - a[1]) / s;
            assert!(exgr < -0.15, "ExGR {exgr}");
        }
    }
}
