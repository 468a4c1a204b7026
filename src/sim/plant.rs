//! Potato plants: growth of dry matter through the season, and the leaves that make a canopy.
//!
//! # Method
//!
//! - **Dry matter** of a plant follows a logistic curve in days after planting,
//!   `DM(d) = DM_max / (1 + exp(−(d − d₅₀)/s))`, with plant-to-plant variation of `DM_max`
//!   and `d₅₀`. From `d_sen` the haulm senesces: leaves yellow, then brown, and DM falls
//!   (leaves are shed) by up to [`GrowthParams::senescence_loss`]. A blighted plant grows at
//!   [`GrowthParams::blight_growth_factor`] of its healthy rate after onset, while an
//!   infected fraction `b(d) = 1 − exp(−(d − d_b)/τ_b)` of its leaves is affected according to
//!   the [`BlightKind`]: *browning* (lesions brown the leaves, a share `blight_loss·b²` of DM
//!   dies and drops: the demo's blight), *wilting* (leaves lose turgor and droop: the canopy
//!   lowers by up to [`GrowthParams::wilt_height_loss`], leaves hang steeper and dull, little
//!   DM is lost, `wilt_dm_loss·b²`), *defoliation* (leaves fall early, `defoliation_loss·b`
//!   of DM, in patches as whole compound leaves drop, while the canopy keeps its spread, so
//!   gaps open in it; few lesions).
//! - **Canopy shape** scales with DM as a dome: horizontal radius and height grow as
//!   `(DM/100 g)^(1/3)` from 0.275 m / 0.45 m at 100 g (so a 100 g plant is ≈ 0.55 m across
//!   along the row and 0.45 m tall, the size of a mid-season plant), wider across the rows (0.34 m: plants crowded
//!   in the row lean into the furrow), so the canopy closes over the 0.75 m rows from
//!   ~130 g a plant, mid-season.
//! - **Leaves** are small flat ellipses (leaflets 4–7 cm long); their number is proportional
//!   to DM (≈ 0.008 m² of leaf per g of haulm DM). Leaf `i` of a plant always draws the same
//!   random numbers, so a plant grows coherently from week to week rather than reshuffling.
//!
//! # Frames and units
//!
//! Leaves are in the field frame ([`super::field`]), metres; colours are linear RGB in 0..1.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::rng::{Rng, fbm};

/// Growth-curve parameters. Defaults give plants of 30–160 g DM in August, the range of the
/// report's samples (section 2.1, Figure 2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GrowthParams {
    /// Mean asymptotic haulm dry matter per plant, g. Default 150.
    pub dm_max_g: f64,
    /// Coefficient of variation of `DM_max` between plants. Default 0.22.
    pub dm_max_cv: f64,
    /// Mean day after planting of half the asymptote (`d₅₀`). Default 62.
    pub d50_days: f64,
    /// Standard deviation of `d₅₀` between plants, days. Default 3.
    pub d50_sd_days: f64,
    /// Logistic time scale `s`, days. Default 8.
    pub scale_days: f64,
    /// Start of senescence `d_sen`, days after planting. Default 95.
    pub senescence_day: f64,
    /// Days from `d_sen` until the haulm is fully senesced. Default 40.
    pub senescence_days: f64,
    /// Fraction of DM shed by full senescence. Default 0.4.
    pub senescence_loss: f64,
    /// Growth rate of a blighted plant relative to a healthy one after onset. Default 0.3.
    pub blight_growth_factor: f64,
    /// Blight spread time constant `τ_b`, days. Default 12.
    pub blight_tau_days: f64,
    /// Fraction of the infected leaves' DM lost (dead, dropped). Default 0.5.
    pub blight_loss: f64,
    /// Share of a wilting plant's canopy height lost at full infection. Default 0.45 (a
    /// wilted potato haulm slumps to about half its height; not from the report).
    pub wilt_height_loss: f64,
    /// Fraction of a wilting plant's DM lost at full infection (`·b²`). Default 0.15: wilting
    /// loses water, not much dry matter (not from the report).
    pub wilt_dm_loss: f64,
    /// Fraction of a defoliating plant's DM lost at full infection (`·b`, leaves drop as soon
    /// as they are hit). Default 0.7: leaves are ~60–70 % of haulm DM (not from the report).
    pub defoliation_loss: f64,
    /// Leaves per gram of DM. Default 7 (≈ 0.013 m² leaf area per g with 5–8 cm leaflets, a specific leaf area of ~0.02 m²/g on the ~60 % of haulm DM that is leaf).
    pub leaves_per_g: f64,
}

impl Default for GrowthParams {
    fn default() -> Self {
        GrowthParams {
            dm_max_g: 150.0,
            dm_max_cv: 0.22,
            d50_days: 62.0,
            d50_sd_days: 3.0,
            scale_days: 8.0,
            senescence_day: 95.0,
            senescence_days: 40.0,
            senescence_loss: 0.4,
            blight_growth_factor: 0.3,
            blight_tau_days: 12.0,
            blight_loss: 0.5,
            wilt_height_loss: 0.45,
            wilt_dm_loss: 0.15,
            defoliation_loss: 0.7,
            leaves_per_g: 7.0,
        }
    }
}

/// One plant's own growth constants (drawn once per plant).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantTraits {
    /// Asymptotic DM, g.
    pub dm_max_g: f64,
    /// Day of half the asymptote.
    pub d50_days: f64,
    /// Leaf-stream seed.
    pub seed: u64,
}

impl PlantTraits {
    /// Draw the traits of plant `id` for a season `seed`.
    pub fn draw(p: &GrowthParams, seed: u64, id: u32) -> Self {
        let mut r = Rng::fork(seed, &[0x9147, id as u64]);
        let dm_max_g = (p.dm_max_g * (1.0 + p.dm_max_cv * r.normal())).max(0.3 * p.dm_max_g);
        let d50_days = p.d50_days + p.d50_sd_days * r.normal();
        PlantTraits {
            dm_max_g,
            d50_days,
            seed: r.next_u64(),
        }
    }
}

/// How blight shows on a plant (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BlightKind {
    /// Lesions brown the leaves; part of the DM dies and drops (the demo's blight).
    #[default]
    Browning,
    /// Leaves droop: the canopy lowers, colour dulls, little DM is lost.
    Wilting,
    /// Leaves fall: gaps open in the canopy, DM drops fast.
    Defoliation,
}

impl BlightKind {
    /// The name used in configuration and truth files.
    pub fn as_str(self) -> &'static str {
        match self {
            BlightKind::Browning => "browning",
            BlightKind::Wilting => "wilting",
            BlightKind::Defoliation => "defoliation",
        }
    }
}

/// What a plant is like on a given day.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantState {
    /// Current haulm dry matter, g.
    pub dm_g: f64,
    /// DM that sets the canopy's extent (its peak so far: a senescing plant loses leaves
    /// before it loses its spread), g.
    pub extent_dm_g: f64,
    /// Senescence progress 0..1 (share of leaves yellow or brown).
    pub senescence: f64,
    /// Blight infection 0..1 (share of leaves affected).
    pub blight: f64,
    /// How the infection shows (irrelevant while `blight` is 0).
    pub blight_kind: BlightKind,
}

impl PlantState {
    /// A healthy plant of `dm_g` grams, mid-season.
    pub fn healthy(dm_g: f64) -> Self {
        PlantState {
            dm_g,
            extent_dm_g: dm_g,
            senescence: 0.0,
            blight: 0.0,
            blight_kind: BlightKind::Browning,
        }
    }

    /// The state on `day` (after planting), blighted (browning) from `blight_day` if given.
    pub fn on_day(p: &GrowthParams, t: &PlantTraits, day: f64, blight_day: Option<f64>) -> Self {
        Self::on_day_with(p, t, day, blight_day, BlightKind::Browning)
    }

    /// [`Self::on_day`] with blight of `kind`.
    pub fn on_day_with(
        p: &GrowthParams,
        t: &PlantTraits,
        day: f64,
        blight_day: Option<f64>,
        kind: BlightKind,
    ) -> Self {
        let loss = |b: f64| match kind {
            BlightKind::Browning => p.blight_loss * b * b,
            BlightKind::Wilting => p.wilt_dm_loss * b * b,
            BlightKind::Defoliation => p.defoliation_loss * b,
        };
        let logistic = |d: f64| t.dm_max_g / (1.0 + (-(d - t.d50_days) / p.scale_days).exp());
        let sen = |d: f64| ((d - p.senescence_day) / p.senescence_days).clamp(0.0, 1.0);
        let dm_at = |d: f64| {
            let mut dm = logistic(d);
            let mut b = 0.0;
            if let Some(db) = blight_day.filter(|&db| d > db) {
                let base = logistic(db);
                dm = base + (dm - base) * p.blight_growth_factor;
                b = 1.0 - (-(d - db) / p.blight_tau_days).exp();
                dm *= 1.0 - loss(b);
            }
            dm *= 1.0 - p.senescence_loss * sen(d);
            (dm.max(0.0), b)
        };
        let (dm_g, blight) = dm_at(day);
        // Peak so far, on a daily grid (the curve is smooth; a day is plenty).
        let mut peak = dm_g;
        let mut d = 0.0;
        while d < day {
            peak = peak.max(dm_at(d).0);
            d += 1.0;
        }
        PlantState {
            dm_g,
            extent_dm_g: peak,
            senescence: sen(day).powf(1.3),
            blight,
            blight_kind: kind,
        }
    }
}

/// One leaf: a flat ellipse in the field frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Leaf {
    /// Centre, metres.
    pub centre: Vector3<f64>,
    /// Unit vector along the leaf's length.
    pub e1: Vector3<f64>,
    /// Unit vector across the leaf.
    pub e2: Vector3<f64>,
    /// Unit normal (`e1 × e2`), pointing up (n_z > 0).
    pub normal: Vector3<f64>,
    /// Semi-length, metres.
    pub a: f64,
    /// Semi-width, metres.
    pub b: f64,
    /// Linear RGB albedo.
    pub albedo: [f32; 3],
    /// Shading from within the canopy: 1 on top, darker below (ambient occlusion).
    pub exposure: f32,
    /// The plant it belongs to.
    pub plant: u32,
    /// Texture seed.
    pub tex: u32,
}

impl Leaf {
    /// Whether the leaf can be seen from above at all (not edge-on).
    #[inline]
    pub fn faces_up(&self) -> bool {
        self.normal.z > 0.05
    }

    /// Height of the leaf over the point (x, y), if the vertical line through it meets the
    /// leaf.
    #[inline]
    pub fn height_at(&self, x: f64, y: f64) -> Option<f64> {
        let n = &self.normal;
        let z = self.centre.z - (n.x * (x - self.centre.x) + n.y * (y - self.centre.y)) / n.z;
        let q = Vector3::new(x, y, z) - self.centre;
        let s1 = q.dot(&self.e1) / self.a;
        let s2 = q.dot(&self.e2) / self.b;
        (s1 * s1 + s2 * s2 <= 1.0).then_some(z)
    }
}

/// Leaf colours, linear RGB: fresh green, senesced yellow, blighted/dead brown.
const GREEN: [f32; 3] = [0.13, 0.30, 0.07];
const YELLOW: [f32; 3] = [0.46, 0.42, 0.12];
const BROWN: [f32; 3] = [0.26, 0.18, 0.10];
/// Wilted leaves: a dull, darker olive (turgor lost, leaf surface turned away from the sun).
const WILTED: [f32; 3] = [0.14, 0.19, 0.07];

fn mix(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

/// Wind: a per-frame displacement of leaves (metres and radians, one sigma at the canopy
/// top; less further down). `None` for a still scene.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wind {
    /// Frame-specific seed.
    pub seed: u64,
    /// Horizontal displacement sigma at the top of the canopy, metres.
    pub sigma_m: f64,
    /// Rotation sigma of a leaf, radians.
    pub sigma_rad: f64,
}

/// The leaves of a plant standing at `base` (on the soil) in `state`; `across` is the unit
/// vector across the rows (field `v`).
pub fn leaves(
    p: &GrowthParams,
    traits: &PlantTraits,
    plant: u32,
    state: &PlantState,
    base: Vector3<f64>,
    wind: Option<&Wind>,
    out: &mut Vec<Leaf>,
) {
    let grow = (state.extent_dm_g.max(0.0) / 100.0).cbrt();
    let r_along = 0.275 * grow;
    let r_across = 0.34 * grow;
    let wilt = if state.blight_kind == BlightKind::Wilting {
        state.blight.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let height = (0.45 * grow).min(0.60) * (1.0 - p.wilt_height_loss * wilt);
    // Leaves present: proportional to DM; extra leaves exist while the canopy has its peak
    // extent but some have been shed (dead leaves dropped).
    let n_alive = (p.leaves_per_g * state.dm_g).round() as usize;
    let n_total = (p.leaves_per_g * state.extent_dm_g).round() as usize;
    let leaf_scale = 0.75 + 0.25 * grow.min(1.3);
    // Defoliation drops whole compound leaves, so the gaps come in patches: a leaf falls
    // when a value-noise field (~12 cm) over the plant is low there, and exactly the
    // leaves DM accounts for stay (the `n_alive` with the highest field).
    let patch = |i: usize| {
        let mut r = Rng::fork(traits.seed, &[i as u64]);
        let rho = r.unit().powf(0.45);
        let phi = r.uniform(0.0, std::f64::consts::TAU);
        fbm(
            traits.seed,
            7,
            rho * phi.cos() * r_along,
            rho * phi.sin() * r_across,
            0.12,
            2,
        ) + 1e-9 * i as f64
    };
    let fall_below = if state.blight_kind == BlightKind::Defoliation && n_alive < n_total {
        let mut v: Vec<f64> = (0..n_total).map(patch).collect();
        let k = n_total - n_alive;
        let (_, t, _) = v.select_nth_unstable_by(k, f64::total_cmp);
        Some(*t)
    } else {
        None
    };
    for i in 0..n_total {
        let mut r = Rng::fork(traits.seed, &[i as u64]);
        // Draw every number for leaf i in a fixed order so growth is coherent.
        let rho = r.unit().powf(0.45);
        let phi = r.uniform(0.0, std::f64::consts::TAU);
        let depth = r.unit().powf(1.6);
        let tilt = r.unit().powf(0.8) * 0.95;
        let tilt_az = phi + r.gauss(0.0, 0.8);
        let spin = r.gauss(0.0, 0.9);
        let a = leaf_scale * r.uniform(0.025, 0.038);
        let b = a * r.uniform(0.52, 0.70);
        let green_var = r.uniform(-1.0, 1.0) as f32;
        let sen_key = r.unit();
        let blight_key = r.unit();
        let shed_key = r.unit();
        let shell_key = r.unit();
        let tex = r.next_u64() as u32;
        let (w1, w2, w3, w4) = (r.normal(), r.normal(), r.normal(), r.normal());
        // Shedding: of the leaves beyond n_alive, drop the most senesced/blighted first.
        match fall_below {
            Some(t) => {
                if patch(i) < t {
                    continue;
                }
            }
            None => {
                if i >= n_alive && shed_key < 0.9 {
                    continue;
                }
            }
        }
        // Most leaves shingle the canopy envelope (a dome), lying roughly along it; a quarter
        // fill the inside. A shingled top is what a real closed potato canopy looks like,
        // and what keeps its top surface nearly the same seen from 1.7 m or from straight
        // above.
        let shell = shell_key < 0.85;
        let rho_e = rho.min(0.999);
        let top = height * (1.0 - rho_e * rho_e).powf(0.8);
        let z = if shell {
            top - 0.06 * height * depth
        } else {
            top * (1.0 - 0.8 * depth)
        }
        .max(0.02 + 0.05 * rho * height);
        let mut centre = Vector3::new(
            base.x + rho * phi.cos() * r_along,
            base.y + rho * phi.sin() * r_across,
            base.z + z,
        );
        // Envelope slope at this leaf, clamped to 60°.
        let dz_drho = if height > 0.0 {
            (height * 0.8 * 2.0 * rho_e * (1.0 - rho_e * rho_e).powf(-0.2)).min(1.73 * r_across)
        } else {
            0.0
        };
        let grad = nalgebra::Vector2::new(
            phi.cos() * dz_drho / r_along.max(1e-3),
            phi.sin() * dz_drho / r_across.max(1e-3),
        );
        let env_tilt = grad.norm().atan().min(1.05);
        let (tilt, tilt_az) = if shell {
            (
                (env_tilt + 0.25 * (tilt - 0.45)).clamp(0.0, 1.2),
                grad.y.atan2(grad.x) + 0.3 * (tilt_az - phi),
            )
        } else {
            (tilt, tilt_az)
        };
        let frac_height = if height > 0.0 {
            (z / height).min(1.0)
        } else {
            1.0
        };
        // Wilting leaves lose turgor and hang steeper.
        let tilt = (tilt + 0.5 * wilt).min(1.25);
        let (mut tilt, mut tilt_az, mut spin) = (tilt, tilt_az, spin);
        if let Some(w) = wind {
            let mut wr = Rng::fork(w.seed, &[plant as u64, i as u64]);
            let k = frac_height.max(0.2);
            centre.x += k * w.sigma_m * (w1 * 0.3 + wr.normal());
            centre.y += k * w.sigma_m * (w2 * 0.3 + wr.normal());
            centre.z += 0.3 * k * w.sigma_m * (w3 * 0.3 + wr.normal());
            tilt = (tilt + k * w.sigma_rad * (w4 * 0.3 + wr.normal())).clamp(0.0, 1.3);
            tilt_az += k * w.sigma_rad * wr.normal();
            spin += k * w.sigma_rad * wr.normal();
        }
        // Normal tilted outward from vertical; leaf length pointing roughly outward.
        let (st, ct) = tilt.sin_cos();
        let normal = Vector3::new(st * tilt_az.cos(), st * tilt_az.sin(), ct);
        let radial = Vector3::new(phi.cos(), phi.sin(), 0.0);
        let mut e1 = radial - normal * radial.dot(&normal);
        if e1.norm() < 1e-6 {
            e1 = Vector3::new(1.0, 0.0, 0.0) - normal * normal.x;
        }
        let e1 = e1.normalize();
        let e2 = normal.cross(&e1);
        let (ss, cs) = spin.sin_cos();
        let (e1, e2) = (e1 * cs + e2 * ss, e2 * cs - e1 * ss);
        // Colour: older (lower) leaves senesce first; blight lesions at random.
        let mut albedo = [
            GREEN[0] * (1.0 + 0.15 * green_var),
            GREEN[1] * (1.0 + 0.12 * green_var),
            GREEN[2] * (1.0 + 0.2 * green_var),
        ];
        let age = 0.65 * (1.0 - frac_height) + 0.35 * sen_key;
        if state.senescence > 0.0 {
            let s = ((state.senescence * 1.4 - (1.0 - age)) * 4.0).clamp(0.0, 2.0) as f32;
            albedo = if s <= 1.0 {
                mix(albedo, YELLOW, s)
            } else {
                mix(YELLOW, BROWN, s - 1.0)
            };
        }
        match state.blight_kind {
            BlightKind::Browning => {
                if blight_key < state.blight {
                    let s = ((state.blight - blight_key) * 6.0).clamp(0.3, 1.0) as f32;
                    albedo = mix(albedo, BROWN, s);
                }
            }
            BlightKind::Wilting => albedo = mix(albedo, WILTED, 0.6 * wilt as f32),
            BlightKind::Defoliation => {
                // The leaves that are left carry a few lesions.
                let b = 0.3 * state.blight;
                if blight_key < b {
                    let s = ((b - blight_key) * 6.0).clamp(0.3, 1.0) as f32;
                    albedo = mix(albedo, BROWN, s);
                }
            }
        }
        let exposure = (0.35 + 0.65 * frac_height.powf(0.6)) as f32;
        out.push(Leaf {
            centre,
            e1,
            e2,
            normal: e1.cross(&e2),
            a,
            b,
            albedo,
            exposure,
            plant,
            tex,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_100_g_plant_is_about_055_m_across_and_045_m_tall() {
        let p = GrowthParams::default();
        let t = PlantTraits::draw(&p, 1, 0);
        let mut ls = Vec::new();
        leaves(
            &p,
            &t,
            0,
            &PlantState::healthy(100.0),
            Vector3::zeros(),
            None,
            &mut ls,
        );
        assert_eq!(ls.len(), 700);
        let zmax = ls.iter().map(|l| l.centre.z + l.a).fold(0.0, f64::max);
        let xmax = ls
            .iter()
            .map(|l| l.centre.x.abs() + l.a)
            .fold(0.0, f64::max);
        let ymax = ls
            .iter()
            .map(|l| l.centre.y.abs() + l.a)
            .fold(0.0, f64::max);
        assert!((0.38..0.52).contains(&zmax), "height {zmax}");
        assert!((0.25..0.34).contains(&xmax), "half-width along {xmax}");
        assert!((0.31..0.41).contains(&ymax), "half-width across {ymax}");
        assert!(
            ls.iter()
                .all(|l| l.normal.z > 0.0 && (l.normal.norm() - 1.0).abs() < 1e-9)
        );
    }

    #[test]
    fn growth_is_logistic_and_blight_slows_it() {
        let p = GrowthParams::default();
        let t = PlantTraits {
            dm_max_g: 150.0,
            d50_days: 62.0,
            seed: 3,
        };
        let at = |d: f64, b: Option<f64>| PlantState::on_day(&p, &t, d, b);
        assert!((at(62.0, None).dm_g - 75.0).abs() < 1e-9);
        assert!(at(40.0, None).dm_g < 10.0);
        assert!(at(90.0, None).dm_g > 140.0);
        // Senescence: late-season DM below its peak, extent kept.
        let late = at(125.0, None);
        assert!(late.dm_g < 0.85 * late.extent_dm_g && late.senescence > 0.5);
        // Blight from day 60: a week later growth is clearly behind.
        let healthy = at(74.0, None);
        let sick = at(74.0, Some(60.0));
        assert!(
            sick.dm_g < 0.75 * healthy.dm_g,
            "{} vs {}",
            sick.dm_g,
            healthy.dm_g
        );
        assert!(sick.blight > 0.6);
    }

    #[test]
    fn leaves_are_coherent_between_weeks() {
        let p = GrowthParams::default();
        let t = PlantTraits::draw(&p, 9, 4);
        let (mut a, mut b) = (Vec::new(), Vec::new());
        leaves(
            &p,
            &t,
            4,
            &PlantState::healthy(60.0),
            Vector3::zeros(),
            None,
            &mut a,
        );
        leaves(
            &p,
            &t,
            4,
            &PlantState::healthy(61.0),
            Vector3::zeros(),
            None,
            &mut b,
        );
        // The first leaves barely move when DM grows by 1/60.
        for (x, y) in a.iter().zip(&b).take(100) {
            assert!((x.centre - y.centre).norm() < 0.005);
        }
    }
}
