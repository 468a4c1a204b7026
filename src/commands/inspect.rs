//! `haulm inspect`: a bag's topics, time span, and the frames haulm finds in it.
//!
//! The human form reads like `mcap info`; `--json` prints the [`BagInfo`] as one object
//! (`path`, `size_bytes`, `topics`, `start_ns`, `end_ns`, `frames`, `missing`, `warnings`).
//! A bag haulm cannot read frames from is an error (exit 1) naming the file and the reason;
//! if the file is readable MCAP its topic table is printed first, so a bag from another
//! driver shows which topics to pass with `--color-topic` and friends.

use std::fmt::Write as _;
use std::path::PathBuf;

use clap::Args;

use super::bag_opts::BagOptions;
use super::{Context, Outcome};
use crate::bag::{self, BagInfo, TopicInfo, Topics};
use crate::frame::{DepthEncoding, HeadingQuality};

/// Arguments of `haulm inspect`.
#[derive(Debug, Args)]
pub struct InspectArgs {
    /// The bag: an `.mcap` file, a rosbag2 folder (`metadata.yaml` + `*.db3`), or a `.db3`.
    #[arg(value_name = "BAG")]
    pub bag: PathBuf,
    /// Print JSON instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Topics and intrinsics source.
    #[command(flatten)]
    pub bag_options: BagOptions,
}

/// Run `haulm inspect`.
pub fn run(ctx: &Context, args: InspectArgs) -> crate::Result<Outcome> {
    let opts = args.bag_options.read_options(Topics::default());
    let info = match bag::inspect(&args.bag, &opts) {
        Ok(info) => info,
        Err(e) => {
            // Still show what the file holds when it is readable MCAP (say, a bag from
            // another driver): that is what the user needs to pick the right topics.
            if !args.json
                && let Ok(topics) = bag::read::list_topics(&args.bag)
            {
                print!("{}", render_topics(&topics));
            }
            return Err(e);
        }
    };
    if args.json {
        let s = serde_json::to_string_pretty(&info)
            .map_err(|e| crate::Error::Other(format!("cannot print JSON: {e}")))?;
        println!("{s}");
    } else {
        print!("{}", render(&info));
    }
    for w in &info.warnings {
        ctx.info(format!("warning: {}: {w}", info.path.display()));
    }
    Ok(Outcome::Success)
}

fn size(bytes: u64) -> String {
    match bytes {
        0..1_000 => format!("{bytes} B"),
        1_000..1_000_000 => format!("{:.1} kB", bytes as f64 / 1e3),
        1_000_000..1_000_000_000 => format!("{:.1} MB", bytes as f64 / 1e6),
        _ => format!("{:.2} GB", bytes as f64 / 1e9),
    }
}

fn time(ns: i64) -> String {
    chrono::DateTime::from_timestamp(
        ns.div_euclid(1_000_000_000),
        ns.rem_euclid(1_000_000_000) as u32,
    )
    .map(|t| t.format("%Y-%m-%d %H:%M:%S%.3f UTC").to_string())
    .unwrap_or_else(|| format!("{ns} ns"))
}

/// The human-readable table.
pub fn render(info: &BagInfo) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "bag:      {}", info.path.display());
    let _ = writeln!(s, "storage:  {}", info.storage);
    let _ = writeln!(s, "size:     {}", size(info.size_bytes));
    if let (Some(a), Some(b)) = (info.start_ns, info.end_ns) {
        let _ = writeln!(
            s,
            "span:     {} → {} ({:.3} s)",
            time(a),
            time(b),
            (b - a) as f64 / 1e9
        );
    }
    let total: u64 = info.topics.iter().map(|t| t.count).sum();
    let _ = writeln!(s, "messages: {total}");
    s.push_str(&render_topics(&info.topics));
    if let Some(c) = &info.color_topic {
        let lossy = if info.color_lossy {
            " (JPEG: lossy, colours carry compression artefacts)"
        } else {
            ""
        };
        let _ = writeln!(s, "colour:   {c}{lossy}");
    }
    if let Some(d) = &info.depth_topic {
        let _ = writeln!(s, "depth:    {d}");
    }
    let _ = writeln!(s, "frames:   {}", info.frames.len());
    if !info.frames.is_empty() {
        let _ = writeln!(
            s,
            "  {:>4}  {:<27}  {:>12}  {:>12}  {:>8}  {:<7}  {:<5}  {:>6}",
            "#", "stamp", "lat", "lon", "bearing", "quality", "depth", "valid"
        );
    }
    for f in &info.frames {
        let (lat, lon) = f.position.map_or(("-".to_string(), "-".to_string()), |p| {
            (format!("{:.7}", p.lat_deg), format!("{:.7}", p.lon_deg))
        });
        let (hdg, q) = match f.heading {
            Some(h) if h.yaw_rad.is_finite() => {
                // a compass bearing (clockwise from north) is what a person reads; the
                // JSON keeps yaw_rad, CCW from east
                let bearing = (90.0 - h.yaw_rad.to_degrees()).rem_euclid(360.0);
                (format!("{bearing:.1}°"), quality(h.quality))
            }
            Some(h) => ("-".into(), quality(h.quality)),
            None => ("-".into(), "-"),
        };
        let enc = match f.depth_encoding {
            DepthEncoding::Float32Metres => "32FC1",
            DepthEncoding::U16Millimetres => "16UC1",
        };
        let _ = writeln!(
            s,
            "  {:>4}  {:<27}  {:>12}  {:>12}  {:>8}  {:<7}  {:<5}  {:>5.1}%",
            f.index,
            time(f.stamp_ns),
            lat,
            lon,
            hdg,
            q,
            enc,
            100.0 * f.valid_depth_fraction
        );
    }
    if !info.missing.is_empty() {
        let _ = writeln!(s, "missing:");
        for m in &info.missing {
            let _ = writeln!(s, "  {m}");
        }
    }
    s
}

/// The topic table: name, count, type, encoding.
pub fn render_topics(topics: &[TopicInfo]) -> String {
    let mut s = String::from("topics:\n");
    let tw = topics.iter().map(|t| t.topic.len()).max().unwrap_or(0);
    let sw = topics.iter().map(|t| t.schema.len()).max().unwrap_or(0);
    for t in topics {
        let _ = writeln!(
            s,
            "  {:<tw$}  {:>7} msgs  {:<sw$}  [{}]",
            t.topic, t.count, t.schema, t.message_encoding
        );
    }
    s
}

fn quality(q: HeadingQuality) -> &'static str {
    match q {
        HeadingQuality::Good => "good",
        HeadingQuality::Poor => "poor",
        HeadingQuality::Unknown => "unknown",
    }
}
