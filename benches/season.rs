//! The season benchmark: 50 plots × 12 weeks × 2 frames = 1,200 scan–reference pairs
//! through the real estimate path — each plot's reference prepared once, its frames
//! in parallel (rayon), soil-only ICP from the GNSS guess, resample, subtract, segment,
//! polygon restriction, calibration — and the wall time, CPU time and peak memory.
//!
//! ```text
//! cargo bench --bench season                         # the full 1,200 pairs
//! HAULM_BENCH_PLOTS=5 cargo bench --bench season     # a quick look
//! HAULM_BENCH_BAGS=1 ...                             # every frame read from an MCAP bag
//! HAULM_BENCH_REGISTRATION=icp-gated ...             # the gated ICP with its GNSS fallback
//! ```
//!
//! Each plot goes through the season's two passes ([`FirstPass`]): the weeks GNSS placed
//! wait for the reference's correction the other weeks measure, then are estimated with
//! it. The bench counts the change clouds the engine computed (a frame whose registration
//! falls back to GNSS, or is registered again with the correction, must not compute one
//! twice) beside the pairs.
//!
//! Frames are full-resolution (1024 × 544) S21 renders of ridged soil with potato rows
//! (0.75 m × 0.33 m) growing week by week (`crate::pipeline::synthetic`); 25 distinct
//! renders are made once and served to every plot (decoding bags is not part of this
//! figure: `haulm bench` times bag reading). Run on an otherwise idle machine; the CPU time
//! is printed next to the wall time because the machine may be shared.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use haulm::canopy::engine::{PipelineEngine, PreparedFrame};
use haulm::canopy::estimate::{
    ChangeColumns, ChangeEngine, DmPrediction, DryMatterModel, EstimateContext, EstimateParams,
    FirstPass, Fixing, FrameJob, FrameOutcome, Located, PlotWork, Registration, reference_fix,
};
use haulm::frame::Frame;
use haulm::geo::LocalFrame;
use haulm::pipeline::PosePrior;
use haulm::pipeline::synthetic::{
    Camera, GREEN, Noise, Scene, Solid, Terrain, georeferenced, render,
};
use haulm::pipeline::{PipelineParams, PixelMask};

/// The production engine, counting the change clouds it computes.
struct Counting {
    inner: PipelineEngine,
    clouds: AtomicUsize,
}

impl Counting {
    fn count(&self, r: haulm::Result<ChangeColumns>) -> haulm::Result<ChangeColumns> {
        if r.is_ok() {
            self.clouds.fetch_add(1, Ordering::Relaxed);
        }
        r
    }
}

impl ChangeEngine for Counting {
    type Prepared = PreparedFrame;
    fn prepare(
        &self,
        frame: &Frame,
        not_field: Option<&PixelMask>,
    ) -> haulm::Result<PreparedFrame> {
        self.inner.prepare(frame, not_field)
    }
    fn prepare_or_like(
        &self,
        frame: &Frame,
        not_field: Option<&PixelMask>,
        like: &PreparedFrame,
    ) -> haulm::Result<(PreparedFrame, Option<haulm::Error>)> {
        self.inner.prepare_or_like(frame, not_field, like)
    }
    fn relevel_like(&self, prepared: &PreparedFrame, like: &PreparedFrame) -> PreparedFrame {
        self.inner.relevel_like(prepared, like)
    }
    fn change(
        &self,
        scan: &PreparedFrame,
        reference: &PreparedFrame,
        init: &nalgebra::Isometry3<f64>,
        refine: bool,
    ) -> haulm::Result<ChangeColumns> {
        self.count(self.inner.change(scan, reference, init, refine))
    }
    fn register(
        &self,
        scan: &PreparedFrame,
        reference: &PreparedFrame,
        init: &nalgebra::Isometry3<f64>,
        prior: &PosePrior,
    ) -> haulm::Result<ChangeColumns> {
        self.count(self.inner.register(scan, reference, init, prior))
    }
    fn locate(
        &self,
        scan: &PreparedFrame,
        reference: &PreparedFrame,
        init: &nalgebra::Isometry3<f64>,
        prior: &PosePrior,
    ) -> haulm::Result<Located> {
        self.inner.locate(scan, reference, init, prior)
    }
    fn change_at(
        &self,
        scan: &PreparedFrame,
        reference: &PreparedFrame,
        located: Located,
    ) -> haulm::Result<ChangeColumns> {
        self.count(self.inner.change_at(scan, reference, located))
    }
}

/// A frame's stamp in the bench's bag: 10 s apart, so each indexed read finds one frame.
fn bag_stamp(id: i64) -> i64 {
    1_600_000_000_000_000_000 + id * 10_000_000_000
}

const WEEKS: usize = 12;
const VIEWS: usize = 2;

struct Linear;
impl DryMatterModel for Linear {
    fn version(&self) -> String {
        "bench".into()
    }
    fn predict(&self, volume_l: f64, plants: f64) -> haulm::Result<DmPrediction> {
        // The report's order of magnitude: ~1 g per 10 mL plus a little per plant.
        let dm = 0.1 * volume_l * 1e3 / 10.0 + 2.0 * plants;
        Ok(DmPrediction {
            dm_g: dm,
            low_g: 0.85 * dm,
            high_g: 1.15 * dm,
            extrapolated: false,
        })
    }
}

/// Potato rows along y at x = ±0.375, ±1.125 m, plants every 0.33 m, at growth stage
/// `s` ∈ (0, 1]: dome radius and height grow with it.
fn canopy(s: f64) -> Vec<Solid> {
    let mut v = Vec::new();
    for row in [-1.125, -0.375, 0.375, 1.125] {
        for k in -3..=3 {
            v.push(Solid::Dome {
                centre: [row, k as f64 * 0.33],
                z0: -0.03,
                r: 0.06 + 0.3 * s,
                h: 0.05 + 0.45 * s,
                rgb: GREEN,
            });
        }
    }
    v
}

fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kib| kib / 1024.0)
}

fn cpu_seconds() -> f64 {
    // utime + stime, clock ticks (fields 14 and 15 of /proc/self/stat).
    std::fs::read_to_string("/proc/self/stat")
        .ok()
        .and_then(|s| {
            let rest = s.rsplit_once(')')?.1;
            let f: Vec<&str> = rest.split_whitespace().collect();
            Some((f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?) / 100.0)
        })
        .unwrap_or(f64::NAN)
}

fn main() {
    let plots: usize = std::env::var("HAULM_BENCH_PLOTS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(50);
    let field = LocalFrame::new(55.3264, 11.3916, 40.0);
    let noise = Noise {
        depth_sigma_m: 0.003,
        missing: 0.03,
        seed: 1,
    };
    let t = Instant::now();
    let ref_cam = Camera::s21();
    let bare = Scene {
        terrain: Terrain::RIDGED,
        solids: vec![],
    };
    let mut frames: BTreeMap<i64, Frame> = BTreeMap::new();
    frames.insert(
        0,
        georeferenced(render(&bare, &ref_cam, &noise), &ref_cam, &field, 0),
    );
    for w in 0..WEEKS {
        let scene = Scene {
            terrain: Terrain::RIDGED,
            solids: canopy((w + 1) as f64 / WEEKS as f64),
        };
        for v in 0..VIEWS {
            let cam = Camera {
                x: 0.03 * v as f64,
                y: -0.12 + 0.24 * v as f64,
                yaw: 0.01 * (v as f64 - 0.5),
                ..Camera::s21()
            };
            let id = (1 + w * VIEWS + v) as i64;
            let seed = Noise {
                seed: 100 + id as u64,
                ..noise
            };
            frames.insert(
                id,
                georeferenced(render(&scene, &cam, &seed), &cam, &field, id),
            );
        }
    }
    eprintln!(
        "rendered {} frames in {:.1} s",
        frames.len(),
        t.elapsed().as_secs_f64()
    );

    let polygon = vec![
        [-1.4, -0.7],
        [1.4, -0.7],
        [1.4, 0.7],
        [-1.4, 0.7],
        [-1.4, -0.7],
    ];
    let per_plot = (WEEKS * VIEWS) as i64;
    let work: Vec<PlotWork> = (0..plots)
        .map(|p| PlotWork {
            plot_id: format!("P{p:02}"),
            polygon_en: polygon.clone(),
            reference: Some(FrameJob {
                frame_id: 0,
                stamp_ns: 0,
                bag_path: "reference.mcap".into(),
                valid_depth_fraction: None,
            }),
            frames: (1..=per_plot)
                .map(|i| FrameJob {
                    frame_id: p as i64 * 1000 + i,
                    stamp_ns: i,
                    bag_path: "weekly.mcap".into(),
                    valid_depth_fraction: None,
                })
                .collect(),
            sampled: vec![],
            row_axis: None,
            reference_fix: None,
        })
        .collect();
    // With HAULM_BENCH_BAGS, every load reads its frame's pixels from one MCAP bag holding
    // the 25 frames, as the season reads the archive's bags (positions from the render).
    let bag = std::env::var_os("HAULM_BENCH_BAGS").map(|_| {
        let dir = std::env::temp_dir().join(format!("haulm-season-bench-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("a temporary directory");
        let path = dir.join("season.mcap");
        let mut w = haulm::bag::write::BagWriter::create(&path, &haulm::bag::Topics::default())
            .expect("a bag");
        for (&id, f) in &frames {
            let mut f = f.clone();
            f.stamp_ns = bag_stamp(id);
            w.write_frame(&f, haulm::bag::write::ColorEncoding::Bgr8)
                .expect("a frame written");
        }
        w.finish().expect("the bag finished");
        eprintln!("frames read from {}", path.display());
        path
    });
    let read_opts = haulm::bag::read::ReadOptions {
        require_gnss: false,
        ..Default::default()
    };
    // As the season reads the archive: one GNSS pass per bag for all its reads.
    let reader = haulm::bag::read::BagReader::default();
    let load = |j: &FrameJob| -> haulm::Result<Frame> {
        let f = frames
            .get(&j.stamp_ns)
            .ok_or_else(|| haulm::Error::Other("no such frame".into()))?;
        let Some(path) = &bag else {
            return Ok(f.clone());
        };
        let mut read = reader
            .read_frames_at(path, &read_opts, &[bag_stamp(j.stamp_ns)])?
            .pop()
            .ok_or_else(|| haulm::Error::Other("no frame in the bag".into()))?;
        read.stamp_ns = f.stamp_ns;
        read.position = f.position;
        read.heading = f.heading;
        Ok(read)
    };
    let done = AtomicUsize::new(0);
    let tick = || {
        done.fetch_add(1, Ordering::Relaxed);
    };
    let engine = Counting {
        inner: PipelineEngine {
            params: PipelineParams::default(),
        },
        clouds: AtomicUsize::new(0),
    };
    let params = EstimateParams {
        registration: match std::env::var("HAULM_BENCH_REGISTRATION").as_deref() {
            Ok("icp-gated") => Registration::IcpGated,
            _ => Registration::Fused,
        },
        ..EstimateParams::default()
    };
    let cx = EstimateContext {
        engine: &engine,
        model: &Linear,
        params: &params,
        field: &field,
        load: &load,
        not_field: &std::collections::BTreeMap::<std::path::PathBuf, PixelMask>::new(),
        tick: &tick,
    };
    // The season's path: a plot's weeks GNSS placed wait for the reference's correction
    // that the other weeks measure (the archive's weeks done before are none here).
    let (cpu0, t) = (cpu_seconds(), Instant::now());
    let (mut held, mut corrected) = (0, 0);
    let out: Vec<Vec<FrameOutcome>> = work
        .iter()
        .map(|plot| {
            let first = FirstPass::of(plot, &cx);
            let residuals: Vec<_> = plot
                .frames
                .iter()
                .zip(first.seen())
                .filter_map(|(j, o)| match o {
                    Some(FrameOutcome::Accepted(e)) => e
                        .alignment
                        .gnss_residual
                        .map(|r| (reference_fix::drive_of(j.stamp_ns), r)),
                    _ => None,
                })
                .collect();
            let fixing = Fixing {
                fix: reference_fix::estimate(&residuals),
                again: Vec::new(),
            };
            corrected += usize::from(fixing.fix.is_some());
            let done = first.finish(fixing, &cx);
            held += done.held.iter().filter(|&&h| h).count();
            done.outcomes
        })
        .collect();
    let wall = t.elapsed().as_secs_f64();
    let cpu = cpu_seconds() - cpu0;
    let pairs: usize = out.iter().map(Vec::len).sum();
    let accepted = out
        .iter()
        .flatten()
        .filter(|o| matches!(o, FrameOutcome::Accepted(_)))
        .count();
    let gnss = out
        .iter()
        .flatten()
        .filter(|o| matches!(o, FrameOutcome::Accepted(e) if e.alignment.method == "gnss"))
        .count();
    let first = &out[0];
    let vols: Vec<String> = first
        .iter()
        .step_by(VIEWS)
        .map(|o| match o {
            FrameOutcome::Accepted(e) => format!("{:.1}", e.dm_g_m2()),
            FrameOutcome::Rejected(r) => format!("rejected ({})", r.reason()),
        })
        .collect();
    println!(
        "season bench: {plots} plots × {WEEKS} weeks × {VIEWS} frames = {pairs} pairs \
         ({accepted} accepted) in {wall:.1} s wall, {cpu:.1} s CPU ({:.0} ms wall/pair) on {} \
         threads; peak RSS {:.0} MiB",
        1e3 * wall / pairs as f64,
        rayon::current_num_threads(),
        peak_rss_mib()
    );
    println!(
        "aligned by registration: {}, on GNSS alone: {gnss}; GNSS placed and held for the \
         reference's correction: {held} (plots with a correction: {corrected}); change clouds \
         computed: {} for {pairs} pairs ({:?} registration, frames from {})",
        accepted - gnss,
        engine.clouds.load(Ordering::Relaxed),
        params.registration,
        if bag.is_some() {
            "an MCAP bag"
        } else {
            "memory"
        }
    );
    println!("plot P00 weekly g/m² (first view): {}", vols.join(", "));

    // Where one pair's time goes (the last week: the densest canopy), on the bench's
    // threads, the reference indexed once per plot. Aligned from the identity without the
    // GNSS prior, so without the texture step the season's fused registration runs: the
    // run above includes it, this breakdown does not.
    println!("one pair (ICP from the identity: no GNSS prior, so no texture step):");
    let (r, s) = (&frames[&0], &frames[&per_plot]);
    let p = &engine.inner.params;
    let time = |what: &str, f: &mut dyn FnMut()| {
        let t = Instant::now();
        f();
        println!("  {what:<28} {:7.1} ms", 1e3 * t.elapsed().as_secs_f64());
    };
    let (mut rp, mut sp) = (None, None);
    time("prepare reference", &mut || {
        rp = haulm::pipeline::prepare(r, p).ok()
    });
    let mut scan_times = haulm::pipeline::StageTimes::new();
    time("prepare scan", &mut || {
        sp = haulm::pipeline::prepare_timed(s, None, p, &mut scan_times).ok()
    });
    let (rp, sp) = (rp.expect("reference prepares"), sp.expect("scan prepares"));
    for (k, v) in scan_times.iter() {
        println!("    {k:<26} {v:7.1} ms");
    }
    let init = nalgebra::Isometry3::identity();
    let mask = haulm::pipeline::AlignMask::SoilOnly;
    let mut fixed = None;
    time("index reference (once a plot)", &mut || {
        fixed = Some(haulm::pipeline::FixedFrame::new(&rp, mask, p))
    });
    let fixed = fixed.expect("fixed");
    let mut change = None;
    let mut change_times = haulm::pipeline::StageTimes::new();
    time("change (align+resample+sub)", &mut || {
        change = haulm::pipeline::change_against_timed(
            &sp,
            &rp,
            &fixed,
            &haulm::pipeline::Guess::at(init),
            p,
            &mut change_times,
        )
        .ok()
    });
    let (change, _, _) = change.expect("change");
    for (k, v) in change_times.iter() {
        println!("    {k:<26} {v:7.1} ms");
    }
    let mut clusters = None;
    time("segment: cluster", &mut || {
        clusters = Some(haulm::pipeline::cluster(
            &change,
            p.segment.dexgr_th,
            p.segment.cluster_radius_cells,
        ))
    });
    let clusters = clusters.expect("clusters");
    time("segment: select", &mut || {
        let _ = haulm::pipeline::segment_clusters(&change, &clusters, &p.segment);
    });
    println!("  change cloud: {} points", change.len());
    assert_eq!(done.load(Ordering::Relaxed), pairs);
    if let Some(path) = &bag {
        let _ = std::fs::remove_dir_all(path.parent().expect("the bag's directory"));
    }
}
