//! The production [`ChangeEngine`]: the report's pipeline (`crate::pipeline`) as the season
//! uses it.
//!
//! # Method
//!
//! - prepare: sections 3.1–3.1.1 ([`pipeline::prepare`]), once per frame; a plot's
//!   reference is prepared once and shared by all its weekly frames, and so is its side
//!   of the alignment and resampling ([`pipeline::FixedFrame`], built on first use).
//! - change: section 3.2 ([`pipeline::change_between`]) with moving = weekly scan, fixed =
//!   reference, ICP on **soil points only** ([`AlignMask::SoilOnly`]) from the GNSS guess;
//!   without refinement the same call runs with no ICP iterations and no coarse search, so
//!   the change cloud is computed at the GNSS transform exactly.
//! - segmentation: section 3.3 ([`pipeline::segment`]) with the parameters the current
//!   calibration was fitted with (the caller puts them in `params.segment`), so the season's
//!   volumes mean what the calibration's volumes meant.
//! - soil columns: not segmented and |ΔExGR| below ΔExGR_th — soil in both clouds — for the
//!   estimate's soil-level check.
//!
//! # Failure modes
//!
//! Pipeline errors (no ground plane, too few soil voxels for the ICP) come back as
//! [`crate::Error::Pipeline`]; the estimate turns them into rejections or the GNSS fallback.

use std::sync::OnceLock;

use nalgebra::Isometry3;

use super::estimate::{ChangeColumns, ChangeEngine, IcpQa, Located};
use crate::frame::Frame;
use crate::pipeline::{self, AlignMask, PipelineParams, PixelMask, PosePrior};

/// A frame prepared by the pipeline; when it serves as a reference, its side of the
/// soil-only alignment and its grid keys ([`pipeline::FixedFrame`]) are built on first use
/// and shared by every scan compared with it.
pub struct PreparedFrame {
    /// The prepared frame.
    pub frame: pipeline::Prepared,
    fixed: OnceLock<pipeline::FixedFrame>,
}

/// The pipeline with one parameter set.
#[derive(Debug, Clone, PartialEq)]
pub struct PipelineEngine {
    /// Pipeline parameters (segmentation from the calibration in force).
    pub params: PipelineParams,
}

impl ChangeEngine for PipelineEngine {
    type Prepared = PreparedFrame;

    fn prepare(
        &self,
        frame: &Frame,
        not_field: Option<&PixelMask>,
    ) -> crate::Result<PreparedFrame> {
        Ok(PreparedFrame {
            frame: pipeline::prepare_masked(frame, not_field, &self.params)?,
            fixed: OnceLock::new(),
        })
    }

    fn prepare_or_like(
        &self,
        frame: &Frame,
        not_field: Option<&PixelMask>,
        like: &PreparedFrame,
    ) -> crate::Result<(PreparedFrame, Option<crate::Error>)> {
        let (frame, failed) =
            pipeline::prepare_levelled_or_as(frame, not_field, &like.frame.ground, &self.params)?;
        let prepared = PreparedFrame {
            frame,
            fixed: OnceLock::new(),
        };
        Ok((prepared, failed))
    }

    fn relevel_like(&self, prepared: &PreparedFrame, like: &PreparedFrame) -> PreparedFrame {
        PreparedFrame {
            frame: prepared.frame.levelled_as(&like.frame.ground),
            fixed: OnceLock::new(),
        }
    }

    fn change(
        &self,
        scan: &PreparedFrame,
        reference: &PreparedFrame,
        init: &Isometry3<f64>,
        refine: bool,
    ) -> crate::Result<ChangeColumns> {
        if refine {
            self.register(scan, reference, init, &PosePrior::none())
        } else {
            self.at_init(scan, reference, init)
        }
    }

    fn register(
        &self,
        scan: &PreparedFrame,
        reference: &PreparedFrame,
        init: &Isometry3<f64>,
        prior: &PosePrior,
    ) -> crate::Result<ChangeColumns> {
        let located = self.locate(scan, reference, init, prior)?;
        self.change_at(scan, reference, located)
    }

    fn ready_reference(&self, reference: &PreparedFrame) {
        self.fixed(reference)
            .ready_texture(&reference.frame, &self.params);
    }

    fn locate(
        &self,
        scan: &PreparedFrame,
        reference: &PreparedFrame,
        init: &Isometry3<f64>,
        prior: &PosePrior,
    ) -> crate::Result<Located> {
        let fixed = self.fixed(reference);
        let guess = self.guess(init, prior);
        let (icp, texture) =
            pipeline::locate_against(&scan.frame, &reference.frame, fixed, &guess, &self.params)?;
        let mut found = Self::columns(None, &icp, true, [&scan.frame, &reference.frame]);
        found.texture = texture;
        Ok(Located {
            found,
            pose: Some(icp),
        })
    }

    fn change_at(
        &self,
        scan: &PreparedFrame,
        reference: &PreparedFrame,
        located: Located,
    ) -> crate::Result<ChangeColumns> {
        let Some(icp) = located.pose else {
            return Ok(located.found);
        };
        let change = pipeline::change_at_located(
            &scan.frame,
            &reference.frame,
            self.fixed(reference),
            &icp,
            &self.params,
        );
        let mut columns = self.columns_of(change, &icp, true, [&scan.frame, &reference.frame]);
        columns.texture = located.found.texture;
        Ok(columns)
    }
}

impl PipelineEngine {
    /// The reference's side of the soil-only alignment and its grid keys, built once for
    /// all its scans (the same result).
    fn fixed<'a>(&self, reference: &'a PreparedFrame) -> &'a pipeline::FixedFrame {
        reference.fixed.get_or_init(|| {
            pipeline::FixedFrame::new(&reference.frame, AlignMask::SoilOnly, &self.params)
        })
    }

    fn guess(&self, init: &Isometry3<f64>, prior: &PosePrior) -> pipeline::Guess {
        pipeline::Guess {
            init: *init,
            prior: *prior,
            // The earlier ICP-alone method (no prior) stays as it was: no texture.
            texture: self.params.texture.season && !prior.is_none(),
        }
    }

    /// The change cloud at `init` itself. No ICP step and no coarse search: the alignment
    /// returns `init` as is. Every point takes part only in the (ignored) fitness figures,
    /// so a canopy without visible soil cannot make this path fail.
    fn at_init(
        &self,
        scan: &PreparedFrame,
        reference: &PreparedFrame,
        init: &Isometry3<f64>,
    ) -> crate::Result<ChangeColumns> {
        let mut p = self.params.clone();
        p.align.max_iterations = 0;
        p.align.coarse = false;
        let (change, icp, _) =
            pipeline::change_between(&scan.frame, &reference.frame, init, AlignMask::All, &p)?;
        Ok(self.columns_of(change, &icp, false, [&scan.frame, &reference.frame]))
    }

    /// The season's columns of a change cloud: segmented (section 3.3) and its soil marked.
    fn columns_of(
        &self,
        change: pipeline::ChangeCloud,
        icp: &pipeline::IcpReport,
        refined: bool,
        frames: [&pipeline::Prepared; 2],
    ) -> ChangeColumns {
        let seg = pipeline::segment(&change, &self.params.segment);
        let mut plant = vec![false; change.len()];
        for &i in &seg.selected {
            plant[i] = true;
        }
        // Soil in both clouds: ΔExGR near zero (a plant over soil has a large positive one).
        let th = self.params.segment.dexgr_th;
        let soil: Vec<bool> = change
            .dexgr
            .iter()
            .zip(&plant)
            .map(|(&d, &p)| !p && d.abs() < th)
            .collect();
        ChangeColumns {
            xy: change.xy,
            dz: change.dz,
            plant,
            soil,
            ..Self::columns(Some(change.delta_m), icp, refined, frames)
        }
    }

    /// The registration's part of the columns, the change arrays empty.
    fn columns(
        cell_m: Option<f64>,
        icp: &pipeline::IcpReport,
        refined: bool,
        [scan, reference]: [&pipeline::Prepared; 2],
    ) -> ChangeColumns {
        ChangeColumns {
            cell_m: cell_m.unwrap_or(f64::NAN),
            reference_from_scan: icp.isometry(),
            icp: refined.then_some(IcpQa {
                fitness: icp.fitness,
                inlier_rmse_m: icp.inlier_rmse_m,
                points_used: icp.points_used,
                converged: icp.converged,
            }),
            observability: if refined {
                icp.observability.clone()
            } else {
                None
            },
            grounds: Some([scan.ground.transform, reference.ground.transform]),
            texture: None,
            xy: Vec::new(),
            dz: Vec::new(),
            plant: Vec::new(),
            soil: Vec::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::canopy::estimate::{
        DmPrediction, DryMatterModel, EstimateParams, FrameOutcome, PlotWork, estimate_prepared,
    };
    use crate::geo::LocalFrame;
    use crate::pipeline::synthetic::{
        Camera, GREEN, Noise, Scene, Solid, Terrain, georeferenced, render,
    };

    /// The S21 at 1.7 m, cropped to the central 512 × 272 pixels: the same 3 mm pixel
    /// footprint (what the 3 mm grid and the segmentation need), a quarter of the work.
    fn small_s21() -> Camera {
        let mut c = Camera::s21();
        c.intrinsics.width = 512;
        c.intrinsics.height = 272;
        c.intrinsics.cx -= 256.0;
        c.intrinsics.cy -= 136.0;
        c
    }

    struct Litres;
    impl DryMatterModel for Litres {
        fn version(&self) -> String {
            "litres".into()
        }
        fn predict(&self, volume_l: f64, _plants: f64) -> crate::Result<DmPrediction> {
            // 1 g per litre: dm_g is the plot's volume.
            Ok(DmPrediction {
                dm_g: volume_l,
                low_g: volume_l,
                high_g: volume_l,
                extrapolated: false,
            })
        }
    }

    #[test]
    fn weekly_scan_against_bare_soil_recovers_the_plants_in_the_plot() {
        let field = LocalFrame::new(55.3264, 11.3916, 40.0);
        let inside = (
            [0.15, -0.1],
            Solid::Dome {
                centre: [0.15, -0.1],
                z0: -0.02,
                r: 0.2,
                h: 0.3,
                rgb: GREEN,
            },
        );
        // A second plant outside the plot polygon (x > 0.6): in view, but not counted.
        let outside = Solid::Dome {
            centre: [0.7, 0.1],
            z0: -0.02,
            r: 0.07,
            h: 0.2,
            rgb: GREEN,
        };
        let bare = Scene {
            terrain: Terrain::RIDGED,
            solids: vec![],
        };
        let grown = Scene {
            terrain: Terrain::RIDGED,
            solids: vec![inside.1, outside],
        };
        let ref_cam = small_s21();
        let scan_cam = Camera {
            x: 0.08,
            y: -0.05,
            yaw: 0.02,
            ..small_s21()
        };
        let noise = Noise {
            depth_sigma_m: 0.002,
            missing: 0.02,
            seed: 7,
        };
        let reference = georeferenced(render(&bare, &ref_cam, &noise), &ref_cam, &field, 1);
        let scan = georeferenced(
            render(&grown, &scan_cam, &Noise { seed: 8, ..noise }),
            &scan_cam,
            &field,
            2,
        );
        let engine = PipelineEngine {
            params: PipelineParams::default(),
        };
        let (rp, sp) = (
            engine.prepare(&reference, None).unwrap(),
            engine.prepare(&scan, None).unwrap(),
        );
        let plot = PlotWork {
            plot_id: "P".into(),
            polygon_en: vec![[-0.6, -0.35], [0.6, -0.35], [0.6, 0.35], [-0.6, 0.35]],
            reference: None,
            frames: vec![],
            sampled: vec![],
            row_axis: None,
            reference_fix: None,
        };
        let e = match estimate_prepared(
            &engine,
            &Litres,
            &EstimateParams::default(),
            &field,
            &plot,
            &scan,
            &sp,
            &reference,
            &rp,
        ) {
            FrameOutcome::Accepted(e) => e,
            FrameOutcome::Rejected(r) => panic!("{}", r.reason()),
        };
        let want = crate::pipeline::synthetic::dome_above_ridged_soil_l(inside.0, -0.02, 0.2, 0.3);
        // In this partial view the scan's ground-plane fit is ~6 cm off (ridges, a dome over
        // the centre); the soil seen in both clouds measures and removes what registration
        // leaves of it.
        assert!(
            e.alignment.soil_offset_m.abs() < 0.1 && e.alignment.soil_columns >= 5000,
            "{:?}",
            e.alignment
        );
        // The plot is 1.2 m × 0.7 m = 0.84 m², all inside both views; the 5 cm occupancy
        // grid counts it to within its edge cells.
        assert!(
            (e.observed_area_m2 - 0.84).abs() < 0.06,
            "{}",
            e.observed_area_m2
        );
        // The 3 mm grid is only partly filled at 1.7 m: linked columns are not an area.
        let fill = e.linked_area_m2 / 0.84;
        assert!(fill > 0.4 && fill < 0.97, "fill {fill}");
        // The sum of columns sees the dome's top surface with the grid's gaps, as the
        // calibration's sample volumes do: 70–100 % of the analytic volume.
        let ratio = e.volume_l / want;
        assert!(
            ratio > 0.7 && ratio < 1.0,
            "raw {} L vs {want} L",
            e.volume_l
        );
        // The plot is the observed area: scaling changes nothing but edge cells.
        assert!((e.plot_volume_l / e.volume_l - 1.0).abs() < 0.07);

        // Without refinement the transform is the GNSS guess itself.
        let init = Isometry3::translation(0.01, -0.02, 0.0);
        let c = engine.change(&sp, &rp, &init, false).unwrap();
        assert!(
            (c.reference_from_scan.translation.vector - init.translation.vector).norm() < 1e-12
        );
        assert!(c.icp.is_none());

        // Registered in two steps (the season's deferral), the change cloud of the
        // pipeline's one-step call bit for bit; the first step made no change cloud.
        let prior = PosePrior::levelled().with_xy(0.02, crate::pipeline::Source::Gnss);
        let params = &engine.params;
        let fixed = crate::pipeline::FixedFrame::new(&rp.frame, AlignMask::SoilOnly, params);
        let guess = crate::pipeline::Guess {
            init,
            prior,
            texture: params.texture.season,
        };
        let (whole, icp, detail) =
            pipeline::change_against_guided(&sp.frame, &rp.frame, &fixed, &guess, params).unwrap();
        let located = engine.locate(&sp, &rp, &init, &prior).unwrap();
        assert!(located.found.xy.is_empty() && located.pose.is_some());
        assert_eq!(located.found.reference_from_scan, icp.isometry());
        assert_eq!(located.found.observability, icp.observability);
        let split = engine.change_at(&sp, &rp, located).unwrap();
        assert_eq!((&split.xy, &split.dz), (&whole.xy, &whole.dz));
        assert_eq!(split.texture, detail.texture);
        assert!(!split.xy.is_empty());
        assert_eq!(split, engine.register(&sp, &rp, &init, &prior).unwrap());
    }

    #[test]
    fn estimates_are_identical_with_one_and_two_threads() {
        use crate::canopy::estimate::{EstimateContext, FrameJob, estimate_plots};
        let field = LocalFrame::new(55.3264, 11.3916, 40.0);
        let noise = Noise {
            depth_sigma_m: 0.003,
            missing: 0.03,
            seed: 3,
        };
        let bare = Scene {
            terrain: Terrain::RIDGED,
            solids: vec![],
        };
        let ref_cam = small_s21();
        let mut frames = vec![georeferenced(
            render(&bare, &ref_cam, &noise),
            &ref_cam,
            &field,
            0,
        )];
        for k in 1..=3 {
            let scene = Scene {
                terrain: Terrain::RIDGED,
                solids: (0..4)
                    .map(|i| Solid::Dome {
                        centre: [-0.45 + 0.3 * i as f64, 0.05 * k as f64 - 0.1],
                        z0: -0.02,
                        r: 0.1 + 0.03 * k as f64,
                        h: 0.2,
                        rgb: GREEN,
                    })
                    .collect(),
            };
            let cam = Camera {
                x: 0.02 * k as f64,
                y: -0.03 * k as f64,
                ..small_s21()
            };
            let seed = Noise {
                seed: 10 + k as u64,
                ..noise
            };
            frames.push(georeferenced(render(&scene, &cam, &seed), &cam, &field, k));
        }
        let job = |i: i64| FrameJob {
            frame_id: i,
            stamp_ns: i,
            bag_path: "x.mcap".into(),
            valid_depth_fraction: None,
        };
        let work = [PlotWork {
            plot_id: "P".into(),
            polygon_en: vec![[-0.6, -0.3], [0.6, -0.3], [0.6, 0.3], [-0.6, 0.3]],
            reference: Some(job(0)),
            frames: (1..=3).map(job).collect(),
            sampled: vec![],
            row_axis: None,
            reference_fix: None,
        }];
        let engine = PipelineEngine {
            params: PipelineParams::default(),
        };
        let params = EstimateParams::default();
        let load = |j: &FrameJob| Ok(frames[j.stamp_ns as usize].clone());
        let tick = || {};
        let cx = EstimateContext {
            engine: &engine,
            model: &Litres,
            params: &params,
            field: &field,
            load: &load,
            not_field: &std::collections::BTreeMap::<std::path::PathBuf, PixelMask>::new(),
            tick: &tick,
        };
        let run = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| estimate_plots(&work, &cx))
        };
        let (one, two) = (run(1), run(2));
        assert!(
            one[0]
                .iter()
                .all(|o| matches!(o, FrameOutcome::Accepted(_))),
            "{one:?}"
        );
        // Bit for bit: every float of every estimate.
        assert_eq!(format!("{one:?}"), format!("{two:?}"));
        assert_eq!(one, two);
    }
}
