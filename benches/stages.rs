//! Per-function timings of the sample-pair pipeline: each public stage function run alone,
//! many times, on one thread and on all threads, on the full-resolution (544 × 1024)
//! simulated plant pair of `haulm bench`.
//!
//! ```text
//! cargo bench --bench stages                 # HAULM_BENCH_REPEAT=N for more runs
//! ```
//!
//! The minimum over the runs is printed beside the median: on a shared machine the minimum
//! is the stage's own cost, the median includes the neighbours'.
//!
//! `cargo bench --bench stages -- BEFORE.mcap AFTER.mcap` instead runs `haulm volume`'s
//! pipeline (`run_pair_timed`, frame 0 of each bag) many times in one process and prints
//! each stage's minimum and median: the real pair's stages without a process start each
//! run, so that a change to one stage can be timed in seconds.

use std::time::Instant;

// The binary's allocator (src/main.rs), so the stages see the same page faults.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use haulm::pipeline::synthetic::{Camera, Noise, plant_pair};
use haulm::pipeline::{self, AlignMask, PipelineParams, cloud, ground, resample, subtract};

/// Minor page faults of this process so far (field 10 of /proc/self/stat): fresh memory
/// touched, which costs microseconds a page on a virtual machine.
fn minor_faults() -> u64 {
    std::fs::read_to_string("/proc/self/stat")
        .ok()
        .and_then(|s| {
            let rest = s.rsplit_once(')')?.1.to_owned();
            rest.split_whitespace().nth(7)?.parse().ok()
        })
        .unwrap_or(0)
}

fn time(what: &str, reps: usize, f: &mut dyn FnMut()) {
    let f0 = minor_faults();
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let s = Instant::now();
            f();
            1e3 * s.elapsed().as_secs_f64()
        })
        .collect();
    let faults = (minor_faults() - f0) / reps as u64;
    t.sort_by(f64::total_cmp);
    println!(
        "  {what:<34} min {:7.2} ms   median {:7.2} ms   {faults:6} page faults",
        t[0],
        t[reps / 2]
    );
}

/// First frame of a bag, as `haulm volume --before-frame 0` reads it.
fn first_frame(path: &str) -> haulm::frame::Frame {
    let opts = haulm::bag::read::ReadOptions {
        require_gnss: false,
        ..Default::default()
    };
    let mut first = None;
    haulm::bag::read::for_each_frame(std::path::Path::new(path), &opts, |f| {
        first.get_or_insert(f);
        Ok(())
    })
    .expect("a readable bag");
    first.expect("a frame in the bag")
}

/// The per-stage minimum and median of `run_pair_timed` on a real pair.
fn real_pair(before: &str, after: &str, reps: usize) {
    let (b, a) = (first_frame(before), first_frame(after));
    let p = PipelineParams::default();
    let mut runs: Vec<pipeline::StageTimes> = Vec::new();
    let f0 = minor_faults();
    for _ in 0..reps {
        let mut t = pipeline::StageTimes::new();
        std::hint::black_box(pipeline::run_pair_timed(&b, &a, &p, &mut t).ok());
        runs.push(t);
    }
    let faults = (minor_faults() - f0) / reps as u64;
    println!("{reps} runs of run_pair_timed, {faults} page faults a run:");
    for (name, _) in runs[0].iter() {
        let mut v: Vec<f64> = runs.iter().map(|t| t.get(name).unwrap_or(0.0)).collect();
        v.sort_by(f64::total_cmp);
        println!(
            "  {name:<30} min {:7.2} ms   median {:7.2} ms",
            v[0],
            v[reps / 2]
        );
    }
}

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    let reps: usize = std::env::var("HAULM_BENCH_REPEAT")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(9);
    if let [before, after] = &args[..] {
        real_pair(before, after, reps);
        return;
    }
    let noise = Noise {
        depth_sigma_m: 0.003,
        missing: 0.03,
        seed: 1,
    };
    let (before, after, _) = plant_pair(&noise, &Camera::s21());
    let p = PipelineParams::default();
    let all = rayon::current_num_threads();
    let mut settings = vec![1usize];
    if all > 1 {
        settings.push(all);
    }
    for threads in settings {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("a thread pool");
        println!("{threads} thread(s), {reps} runs each:");
        pool.install(|| {
            time("cloud::back_project", reps, &mut || {
                std::hint::black_box(cloud::back_project(&before, &p.cloud).ok());
            });
            let (raw, _) = cloud::back_project(&before, &p.cloud).expect("cloud");
            time("ground::fit_ground", reps, &mut || {
                std::hint::black_box(ground::fit_ground(&raw, &p.ground).ok());
            });
            let g = ground::fit_ground(&raw, &p.ground).expect("ground");
            time("Cloud::transform (level)", reps, &mut || {
                let mut c = raw.clone();
                c.transform(&g.isometry());
                std::hint::black_box(c);
            });
            let b = pipeline::prepare(&before, &p).expect("before");
            let a = pipeline::prepare(&after, &p).expect("after");
            let mask = AlignMask::ExcludeCentre {
                radius_m: p.align.sample_centre_radius_m,
            };
            time("align::voxel_average (one cloud)", reps, &mut || {
                std::hint::black_box(pipeline::align::voxel_average(
                    &b.cloud,
                    mask,
                    p.align.voxel_m,
                ));
            });
            let id = nalgebra::Isometry3::identity();
            let none = pipeline::PosePrior::none();
            time("align::align", reps, &mut || {
                std::hint::black_box(
                    pipeline::align::align(&b.cloud, &a.cloud, &id, &none, mask, &p.align).ok(),
                );
            });
            let icp = pipeline::align::align(&b.cloud, &a.cloud, &id, &none, mask, &p.align)
                .expect("align");
            let m = icp.isometry().to_homogeneous();
            let d = p.resample.delta_m;
            time("resample::key_cloud (one cloud)", reps, &mut || {
                std::hint::black_box(resample::key_cloud(&b.cloud, Some(&m), d));
            });
            let kb = resample::key_cloud(&b.cloud, Some(&m), d).expect("keys");
            let ka = resample::key_cloud(&a.cloud, None, d).expect("keys");
            // A season pair's eyes: no visibility tests, so no parallax.
            let (eye_b, eye_a) = (Some(b.eye(&icp.isometry(), 0.0)), Some(a.eye(&id, 0.0)));
            time("resample::column_grid (one cloud)", reps, &mut || {
                std::hint::black_box(resample::column_grid(
                    &b.cloud,
                    &kb,
                    ka.xy_bounds(),
                    &p.resample,
                    eye_b,
                ));
            });
            // The way of the rule `every` and of extents too large for the column arrays
            // (a column index, no gap filling), timed on the same frame.
            time(
                "grid_keys + resample_keys, no filling (one)",
                reps,
                &mut || {
                    let k = resample::grid_keys(&b.cloud, Some(&m), d);
                    std::hint::black_box(resample::resample_keys(
                        &b.cloud,
                        &k,
                        ka.xy_bounds(),
                        &p.resample,
                    ));
                },
            );
            let cb = resample::column_grid(&b.cloud, &kb, ka.xy_bounds(), &p.resample, eye_b)
                .expect("dense");
            let ca = resample::column_grid(&a.cloud, &ka, kb.xy_bounds(), &p.resample, eye_a)
                .expect("dense");
            time("subtract::subtract_columns", reps, &mut || {
                std::hint::black_box(subtract::subtract_columns(&cb, &ca, &p.subtract));
            });
            let (gb, ga) = (cb.to_grid_cloud(), ca.to_grid_cloud());
            time("subtract::subtract (grid clouds)", reps, &mut || {
                std::hint::black_box(subtract::subtract(&gb, &ga, &p.subtract));
            });
            let change = subtract::subtract(&gb, &ga, &p.subtract);
            time("segment", reps, &mut || {
                std::hint::black_box(pipeline::segment(&change, &p.segment));
            });
            let seg = pipeline::segment(&change, &p.segment);
            time("volumes", reps, &mut || {
                std::hint::black_box(pipeline::volumes(&change, &seg, &p.volume));
            });
            time("run_pair (whole pipeline)", reps, &mut || {
                std::hint::black_box(pipeline::run_pair(&before, &after, &p).ok());
            });
        });
    }
}
