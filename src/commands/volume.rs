//! `haulm volume BEFORE.mcap AFTER.mcap`: the report's pipeline on two bags.
//!
//! Without frame options every frame of BEFORE runs against every frame of AFTER (a moving
//! robot gives several viewpoints, as on the report's 16 August) and the result is the
//! median of each volume, with every pair listed. `--dump DIR` writes the intermediate clouds
//! of each pair as binary PLY (`pair-I-J-{before,after,aligned,change,segmented}.ply`).

use std::path::{Path, PathBuf};

use clap::Args;
use serde_json::json;

use super::bench::read_params;
use super::{Context, Outcome};
use crate::bag::read::{ReadOptions, for_each_frame};
use crate::frame::Frame;
use crate::pipeline::ply::{change_ply, cloud_ply};
use crate::pipeline::{self, PairResult, PipelineParams, Prepared, StageTimes};
use crate::{Error, Result};

/// Arguments of `haulm volume`.
#[derive(Debug, Args)]
pub struct VolumeArgs {
    /// The bag before the plants were removed.
    pub before: PathBuf,
    /// The bag after.
    pub after: PathBuf,
    /// Use only this frame (from 0) of BEFORE.
    #[arg(long)]
    pub before_frame: Option<usize>,
    /// Use only this frame (from 0) of AFTER.
    #[arg(long)]
    pub after_frame: Option<usize>,
    /// Pipeline parameters (TOML); any subset, an unknown key is an error.
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
    /// Write the intermediate clouds of every pair as binary PLY into this directory.
    #[arg(long)]
    pub dump: Option<PathBuf>,
}

/// The frames of `path` (only `only`, if given), with their indices.
fn frames(path: &Path, only: Option<usize>) -> Result<Vec<(usize, Frame)>> {
    let opts = ReadOptions {
        require_gnss: false,
        ..ReadOptions::default()
    };
    let mut out = Vec::new();
    let mut i = 0;
    for_each_frame(path, &opts, |f| {
        if only.is_none_or(|o| o == i) {
            out.push((i, f));
        }
        i += 1;
        Ok(())
    })?;
    if let Some(o) = only
        && out.is_empty()
    {
        return Err(Error::bag(
            path,
            format!("no frame {o} (the bag has {i} frames)"),
        ));
    }
    if out.is_empty() {
        return Err(Error::bag(
            path,
            "no complete frame (colour + depth + camera_info)",
        ));
    }
    Ok(out)
}

fn write(path: &Path, bytes: Result<Vec<u8>>) -> Result<()> {
    std::fs::write(path, bytes?).map_err(|e| Error::io(path, e))
}

fn dump(dir: &Path, i: usize, j: usize, r: &PairResult, b: &Prepared, a: &Prepared) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let name = |s: &str| dir.join(format!("pair-{i}-{j}-{s}.ply"));
    write(
        &name("before"),
        cloud_ply(&b.cloud)
            .comment("haulm: before, its ground frame")
            .encode(),
    )?;
    write(
        &name("after"),
        cloud_ply(&a.cloud)
            .comment("haulm: after, its ground frame")
            .encode(),
    )?;
    let mut aligned = b.cloud.clone();
    aligned.transform(&r.icp.isometry());
    write(
        &name("aligned"),
        cloud_ply(&aligned)
            .comment("haulm: before aligned onto after")
            .encode(),
    )?;
    let all: Vec<usize> = (0..r.change.len()).collect();
    write(
        &name("change"),
        change_ply(&r.change, &all, None)
            .comment("haulm: change cloud, z = dz")
            .encode(),
    )?;
    write(
        &name("segmented"),
        change_ply(&r.change, &r.segmentation.selected, Some(&r.segmentation))
            .comment("haulm: segmented plant, cluster id")
            .encode(),
    )
}

fn stages_json(t: &StageTimes) -> serde_json::Value {
    serde_json::Value::Object(t.iter().map(|(k, v)| (k.to_string(), json!(v))).collect())
}

fn pair_json(i: usize, j: usize, r: &PairResult, t: &StageTimes) -> serde_json::Value {
    json!({
        "before_frame": i,
        "after_frame": j,
        "sum_of_columns_l": r.volumes.sum_of_columns_l,
        "convex_hull_l": r.volumes.convex_hull_l,
        "unsegmented_sum_of_columns_l": r.volumes.unsegmented_sum_of_columns_l,
        "icp": r.icp,
        "texture": r.texture,
        "static_mask_px": r.static_mask_px,
        "initial_transform": r.guess_note,
        "ground_before": r.ground_before,
        "ground_after": r.ground_after,
        "counts": r.counts,
        "segmentation": {
            "thresholded": r.segmentation.thresholded,
            "clusters": r.segmentation.clusters,
            "large_clusters": r.segmentation.large_clusters,
            "small_added": r.segmentation.small_added,
        },
        "stages_ms": stages_json(t),
    })
}

/// The glibc tunable that backs malloc's large blocks with transparent huge pages.
const HUGE_PAGES: &str = "glibc.malloc.hugetlb=1";

/// Start this process again with malloc's large blocks on transparent huge pages, unless
/// they already are (or the restart cannot be made: then go on as it is).
///
/// A pair touches about 80 MB of fresh memory (two frames, two clouds, their keys and
/// column arrays). In 4 KiB pages that is ~21,000 page faults, microseconds each on a
/// virtual machine: 40–50 ms of a ~250 ms pair, more than any stage but three. In 2 MiB
/// pages (where the kernel grants them on request, `enabled = madvise`, the default of
/// most distributions) it is a few thousand. Only the allocator's page size changes:
/// every result is the same. The tunable is read once, at process start, so it can only
/// be set by starting again; glibc before 2.35 ignores it.
fn restart_on_huge_pages() {
    use std::os::unix::process::CommandExt;
    let tunables = std::env::var("GLIBC_TUNABLES").unwrap_or_default();
    if tunables.contains("glibc.malloc.hugetlb") || std::env::var_os("HAULM_NO_RESTART").is_some() {
        return;
    }
    let Ok(exe) = std::env::current_exe() else {
        return;
    };
    let value = if tunables.is_empty() {
        HUGE_PAGES.to_string()
    } else {
        format!("{tunables}:{HUGE_PAGES}")
    };
    // `exec` returns only when it failed; then this process goes on.
    let _ = std::process::Command::new(exe)
        .args(std::env::args_os().skip(1))
        .env("GLIBC_TUNABLES", value)
        .env("HAULM_NO_RESTART", "1")
        .exec();
}

/// Run `haulm volume`.
pub fn run(ctx: &Context, args: VolumeArgs) -> Result<Outcome> {
    restart_on_huge_pages();
    let p: PipelineParams = read_params(args.params.as_ref())?;
    // Bag decoding and frame assembly, outside the pipeline's `total` (the peer's `load`):
    // the two bags at once, each decoding its chunks on the pool too.
    let t = std::time::Instant::now();
    let (before, after) = rayon::join(
        || frames(&args.before, args.before_frame),
        || frames(&args.after, args.after_frame),
    );
    let (before, after) = (before?, after?);
    let read_ms = t.elapsed().as_secs_f64() * 1e3;
    ctx.info(format!(
        "{} before × {} after frames",
        before.len(),
        after.len()
    ));
    let bar = ctx.progress((before.len() * after.len()) as u64, "pairs");
    let mut done: Vec<(usize, usize, PairResult, StageTimes)> = Vec::new();
    // Stage times summed over every pair run (failed ones too: they were waited for).
    let mut stages = StageTimes::new();
    let mut failed = 0;
    for (i, fb) in &before {
        for (j, fa) in &after {
            let mut times = StageTimes::new();
            let r = pipeline::run_pair_timed(fb, fa, &p, &mut times);
            stages.absorb(&times);
            match r {
                // A degenerate problem's answer (often the identity) is no registration: say
                // which axes nothing fixed instead of reporting a volume.
                Ok((r, _, _))
                    if r.icp
                        .observability
                        .as_ref()
                        .is_some_and(|o| !o.is_constrained()) =>
                {
                    failed += 1;
                    let o = r
                        .icp
                        .observability
                        .as_ref()
                        .map(|o| (o.unconstrained.join(", "), o.summary()));
                    let (axes, summary) = o.unwrap_or_default();
                    eprintln!(
                        "error: {} frame {i} × {} frame {j}: not registered: no source fixed \
                         {axes} ({summary}; {}; texture: {}). GNSS fixes in the bags, soil \
                         texture in view, or `align.coarse` with a plant in view would",
                        args.before.display(),
                        args.after.display(),
                        r.guess_note,
                        r.texture
                            .as_ref()
                            .map_or("not run".to_string(), |t| if t.accepted {
                                "used".to_string()
                            } else {
                                t.note.clone()
                            }),
                    );
                }
                Ok((r, b, a)) => {
                    if let Some(dir) = &args.dump {
                        dump(dir, *i, *j, &r, &b, &a)?;
                    }
                    done.push((*i, *j, r, times));
                }
                Err(e) => {
                    failed += 1;
                    eprintln!(
                        "error: {} frame {i} × {} frame {j}: {e}",
                        args.before.display(),
                        args.after.display()
                    );
                }
            }
            bar.inc(1);
        }
    }
    bar.finish_and_clear();
    if done.is_empty() {
        return Err(Error::Pipeline(format!(
            "no pair of {} and {} could be processed",
            args.before.display(),
            args.after.display()
        )));
    }
    let med = |f: fn(&PairResult) -> f64| {
        crate::stats::median(&done.iter().map(|d| f(&d.2)).collect::<Vec<_>>())
    };
    let soc = med(|r| r.volumes.sum_of_columns_l);
    let hull = med(|r| r.volumes.convex_hull_l);
    let unseg = med(|r| r.volumes.unsegmented_sum_of_columns_l);
    if args.json {
        let out = json!({
            "before": args.before,
            "after": args.after,
            "sum_of_columns_l": soc,
            "convex_hull_l": hull,
            "unsegmented_sum_of_columns_l": unseg,
            "pairs": done.iter().map(|(i, j, r, t)| pair_json(*i, *j, r, t)).collect::<Vec<_>>(),
            "failed_pairs": failed,
            "read_ms": read_ms,
            "params": p,
            "stages_ms": stages_json(&stages),
        });
        println!(
            "{}",
            serde_json::to_string_pretty(&out).map_err(|e| Error::Other(e.to_string()))?
        );
    } else {
        println!(
            "{:>6} {:>6} {:>12} {:>12} {:>12} {:>8} {:>9}",
            "before", "after", "columns_L", "hull_L", "unseg_L", "icp_fit", "icp_mm"
        );
        for (i, j, r, _) in &done {
            println!(
                "{:>6} {:>6} {:>12.3} {:>12.3} {:>12.3} {:>8.3} {:>9.2}",
                i,
                j,
                r.volumes.sum_of_columns_l,
                r.volumes.convex_hull_l,
                r.volumes.unsegmented_sum_of_columns_l,
                r.icp.fitness,
                1e3 * r.icp.inlier_rmse_m
            );
            if let Some(o) = &r.icp.observability {
                let t = r.icp.isometry().translation.vector;
                ctx.info(format!(
                    "       moved ({:+.3}, {:+.3}) m; fixed by {}",
                    t.x,
                    t.y,
                    o.summary()
                ));
            }
        }
        println!(
            "median of {} pair{}: sum of columns {soc:.3} L, convex hull {hull:.3} L, unsegmented {unseg:.3} L",
            done.len(),
            if done.len() == 1 { "" } else { "s" }
        );
    }
    Ok(if failed > 0 {
        Outcome::SomeFailed
    } else {
        Outcome::Success
    })
}
