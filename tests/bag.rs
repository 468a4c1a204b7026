//! Integration tests: bag — writing and reading S21 bags, interop with the official
//! Python MCAP tools, foreign bags from `../shared/testdata`, and bad input.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use haulm::bag::raw::{self, RawMessage};
use haulm::bag::ros::{self, CameraInfo, Image, NavSatFix};
use haulm::bag::{
    self, BagWriter, ColorEncoding, Fix, IntrinsicsSource, ReadOptions, Topics, for_each_frame,
    read_frames_at,
};
use haulm::frame::{ColorImage, DepthEncoding, DepthImage, Frame, HeadingQuality, Intrinsics};
use haulm::geo::LocalFrame;
use serde_json::Value;
use sha2::{Digest, Sha256};

use crate::common::{self, assert_close};

const S: i64 = 1_000_000_000;
const T0: i64 = 1_750_000_000 * S;
/// Direction of the simulated drive, CCW from east.
const YAW: f64 = 0.61; // ~35°, so that nothing lines up with an axis

fn origin() -> LocalFrame {
    LocalFrame::new(55.3264, 11.3916, 40.0)
}

/// Frame `k`: a colour ramp and a depth ramp with holes, exact in both depth encodings.
fn frame(k: usize, w: u32, h: u32, enc: DepthEncoding) -> Frame {
    let n = (w * h) as usize;
    let rgb = (0..n * 3)
        .map(|i| ((i * 31 + k * 17) % 251) as u8)
        .collect();
    let metres = (0..n)
        .map(|i| {
            if (i + k).is_multiple_of(13) {
                f32::NAN
            } else {
                let mm = 1200 + ((i * 7 + k) % 900) as u16;
                match enc {
                    DepthEncoding::U16Millimetres => bag::mm_to_metres(mm),
                    DepthEncoding::Float32Metres => mm as f32 / 1000.0 + 1e-4 * (i % 7) as f32,
                }
            }
        })
        .collect();
    Frame {
        stamp_ns: stamp(k),
        color: ColorImage {
            width: w,
            height: h,
            rgb,
        },
        depth: DepthImage {
            width: w,
            height: h,
            metres,
        },
        intrinsics: Intrinsics {
            fx: 556.0,
            fy: 556.5,
            cx: w as f64 / 2.0 - 0.5,
            cy: h as f64 / 2.0 + 0.25,
            width: w,
            height: h,
            baseline_m: Some(0.21),
        },
        depth_encoding: enc,
        position: None,
        heading: None,
    }
}

/// Frame k is taken 6 s into a 10 s cycle: drive 3 m at 1 m/s, stop 7 s.
fn stamp(k: usize) -> i64 {
    T0 + (10 * k as i64 + 6) * S
}

/// Metres along the drive at `t` seconds after T0.
fn along(t: f64) -> f64 {
    let k = (t / 10.0).floor().max(0.0);
    3.0 * k + (t - 10.0 * k).min(3.0)
}

fn fixes(n_frames: usize) -> Vec<(i64, Fix)> {
    let o = origin();
    let (c, s) = (YAW.cos(), YAW.sin());
    (0..=(10 * n_frames as i64 + 3) * 5)
        .map(|i| {
            let t = i as f64 / 5.0;
            let d = along(t);
            let (lat, lon, alt) = o.to_wgs84(d * c, d * s, 0.0);
            let fix = Fix {
                lat_deg: lat,
                lon_deg: lon,
                alt_m: alt,
                status: 0,
                covariance: [4e-4, 0.0, 0.0, 0.0, 4e-4, 0.0, 0.0, 0.0, 1e-3],
                covariance_type: 2,
            };
            (T0 + i * S / 5, fix)
        })
        .collect()
}

/// Write `n` frames and their drive; GNSS messages interleave by time, as on the robot.
fn write_s21(
    path: &Path,
    n: usize,
    w: u32,
    h: u32,
    ce: ColorEncoding,
    de: DepthEncoding,
) -> Vec<Frame> {
    let frames: Vec<Frame> = (0..n).map(|k| frame(k, w, h, de)).collect();
    let mut bw = BagWriter::create(path, &Topics::default()).unwrap();
    let mut next = 0;
    for (t, fix) in fixes(n) {
        while next < n && frames[next].stamp_ns <= t {
            bw.write_frame(&frames[next], ce).unwrap();
            next += 1;
        }
        bw.write_fix(t, &fix).unwrap();
    }
    bw.finish().unwrap();
    frames
}

fn read_all(path: &Path, opts: &ReadOptions) -> haulm::Result<(Vec<Frame>, bag::BagInfo)> {
    let mut v = Vec::new();
    let info = for_each_frame(path, opts, |f| {
        v.push(f);
        Ok(())
    })?;
    Ok((v, info))
}

#[track_caller]
fn assert_same_pixels(got: &Frame, want: &Frame) {
    assert_eq!(got.stamp_ns, want.stamp_ns);
    assert_eq!(
        got.color, want.color,
        "colour of frame at {}",
        want.stamp_ns
    );
    assert_eq!(got.depth.width, want.depth.width);
    assert_eq!(got.depth.height, want.depth.height);
    for (i, (a, b)) in got.depth.metres.iter().zip(&want.depth.metres).enumerate() {
        assert!(
            a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()),
            "depth pixel {i}: {a} vs {b}"
        );
    }
    assert_eq!(got.depth_encoding, want.depth_encoding);
}

#[test]
fn round_trip_is_bit_exact_with_poses() {
    let dir = common::tempdir();
    for (ce, de) in [
        (ColorEncoding::Bgr8, DepthEncoding::Float32Metres),
        (ColorEncoding::Rgb8, DepthEncoding::U16Millimetres),
        (ColorEncoding::Rgb8, DepthEncoding::Float32Metres),
        (ColorEncoding::Bgr8, DepthEncoding::U16Millimetres),
    ] {
        let path = dir.path().join(format!("{ce:?}-{de:?}.mcap"));
        let want = write_s21(&path, 3, 40, 24, ce, de);
        let (got, info) = read_all(&path, &ReadOptions::default()).unwrap();
        assert_eq!(got.len(), 3, "{ce:?} {de:?}");
        assert_eq!(info.frames.len(), 3);
        assert!(info.missing.is_empty(), "{:?}", info.missing);
        assert!(info.warnings.is_empty(), "{:?}", info.warnings);
        let o = origin();
        for (k, (g, w)) in got.iter().zip(&want).enumerate() {
            assert_same_pixels(g, w);
            let mut ki = g.intrinsics;
            assert_close(ki.baseline_m.unwrap(), 0.21, 1e-12, "baseline");
            ki.baseline_m = w.intrinsics.baseline_m;
            assert_eq!(ki, w.intrinsics);
            // frame k stands 3k + 3 m along the drive; the fixes there do not move
            let p = g.position.unwrap();
            let en = o.to_en(p.lat_deg, p.lon_deg);
            let d = 3.0 * k as f64 + 3.0;
            assert_close(en[0], d * YAW.cos(), 1e-6, "east");
            assert_close(en[1], d * YAW.sin(), 1e-6, "north");
            assert_close(p.horizontal_sigma_m, 0.02, 1e-12, "σ");
            let h = g.heading.unwrap();
            assert_eq!(h.quality, HeadingQuality::Good, "frame {k}: {h:?}");
            assert_close(h.yaw_rad, YAW, 1e-6, "yaw");
            // A and B ~2 m either side, σ = √2·2 cm / 4 m ≈ 0.4°
            assert!(
                h.sigma_rad > 0.006 && h.sigma_rad < 0.008,
                "{}",
                h.sigma_rad
            );
            assert_eq!(info.frames[k].stamp_ns, w.stamp_ns);
            assert_close(
                info.frames[k].valid_depth_fraction,
                w.depth.valid_fraction(),
                1e-12,
                "valid fraction",
            );
        }
    }
}

#[test]
fn frames_at_stamps_come_through_the_index_in_the_order_asked() {
    let dir = common::tempdir();
    let path = dir.path().join("b.mcap");
    let want = write_s21(
        &path,
        4,
        32,
        16,
        ColorEncoding::Bgr8,
        DepthEncoding::Float32Metres,
    );
    let got = read_frames_at(&path, &ReadOptions::default(), &[stamp(2), stamp(0)]).unwrap();
    assert_eq!(got.len(), 2);
    assert_same_pixels(&got[0], &want[2]);
    assert_same_pixels(&got[1], &want[0]);
    assert_eq!(got[0].heading.unwrap().quality, HeadingQuality::Good);
    // Stamps far apart are read in windows of their own (frames 0 and 1 are 10 s apart, 3
    // another 20 s on): the same frames as one window would give.
    let got = read_frames_at(
        &path,
        &ReadOptions::default(),
        &[stamp(3), stamp(0), stamp(1)],
    )
    .unwrap();
    for (g, k) in got.iter().zip([3, 0, 1]) {
        assert_same_pixels(g, &want[k]);
        assert_eq!(g.intrinsics, want[k].intrinsics);
    }
    let err = read_frames_at(&path, &ReadOptions::default(), &[stamp(1) + 1]).unwrap_err();
    let msg = err.to_string();
    assert!(msg.contains("b.mcap") && msg.contains("no frame"), "{msg}");
}

/// A season reads a drive frame by frame: one reader makes the bag's GNSS pass once and
/// gives every frame, pose included, as a fresh read does.
#[test]
fn one_reader_reads_a_drives_gnss_once_for_all_its_frames() {
    let dir = common::tempdir();
    let path = dir.path().join("b.mcap");
    write_s21(
        &path,
        4,
        32,
        16,
        ColorEncoding::Rgb8,
        DepthEncoding::Float32Metres,
    );
    let reader = haulm::bag::read::BagReader::default();
    let opts = ReadOptions::default();
    for k in [2, 0, 3, 1] {
        let got = reader.read_frames_at(&path, &opts, &[stamp(k)]).unwrap();
        let want = read_frames_at(&path, &opts, &[stamp(k)]).unwrap();
        assert_same_pixels(&got[0], &want[0]);
        assert_eq!(got[0].position, want[0].position);
        assert_eq!(got[0].heading, want[0].heading);
        assert_eq!(got[0].intrinsics, want[0].intrinsics);
    }
    assert_eq!(reader.gnss_passes(), 1);
    // Other options (another GNSS topic) make a pass of their own.
    let mut other = ReadOptions {
        require_gnss: false,
        ..ReadOptions::default()
    };
    other.topics.gnss = "/other/fix".into();
    let got = reader.read_frames_at(&path, &other, &[stamp(1)]).unwrap();
    assert!(got[0].position.is_none());
    assert_eq!(reader.gnss_passes(), 2);
}

/// Where a drive's camera_info is logged beside its frame's images.
#[derive(Clone, Copy, PartialEq)]
enum Info {
    BeforeImages,
    AfterImages,
}

/// A drive of `frames` (rgb8) with the GNSS fixes of [`fixes`] between them; camera_info
/// with the first frame only when `once`, else with every frame, placed as `info` says.
fn write_drive(path: &Path, frames: &[Frame], once: bool, info: Info) {
    let n = frames.len();
    let mut bw = BagWriter::create(path, &Topics::default()).unwrap();
    let mut next = 0;
    for (ts, fix) in fixes(n) {
        while next < n && frames[next].stamp_ns <= ts {
            let f = &frames[next];
            let with_info = !once || next == 0;
            if with_info && info == Info::BeforeImages {
                bw.write_camera_info(f.stamp_ns, &f.intrinsics).unwrap();
            }
            bw.write_color(f.stamp_ns, &f.color, ColorEncoding::Rgb8)
                .unwrap();
            bw.write_depth(f.stamp_ns, &f.depth, f.depth_encoding)
                .unwrap();
            if with_info && info == Info::AfterImages {
                bw.write_camera_info(f.stamp_ns, &f.intrinsics).unwrap();
            }
            next += 1;
        }
        bw.write_fix(ts, &fix).unwrap();
    }
    bw.finish().unwrap();
}

/// A driver may log camera_info just after the images (in the next chunk, at full size):
/// once at the start of the drive, or with every frame and changing. Each frame read alone
/// still gets the camera_info in force at its stamp.
#[test]
fn a_camera_info_logged_after_its_images_is_still_found() {
    let dir = common::tempdir();
    for once in [true, false] {
        let path = dir.path().join(format!("after-{once}.mcap"));
        let n = 3;
        let want: Vec<Frame> = (0..n)
            .map(|k| {
                let mut f = frame(k, 1024, 544, DepthEncoding::Float32Metres);
                if !once {
                    f.intrinsics.fx += k as f64;
                }
                f
            })
            .collect();
        write_drive(&path, &want, once, Info::AfterImages);
        for k in [0, 2, 1] {
            let got = read_frames_at(&path, &ReadOptions::default(), &[stamp(k)]).unwrap();
            assert_same_pixels(&got[0], &want[k]);
            let fx = if once {
                want[0].intrinsics.fx
            } else {
                want[k].intrinsics.fx
            };
            assert_eq!(
                got[0].intrinsics.fx, fx,
                "frame {k}, camera_info once: {once}"
            );
        }
    }
}

/// The chunks of `path` that hold a message on `topic` logged at `t` (the writer logs at
/// the stamp), and those that hold GNSS fixes.
fn chunks_at(path: &Path, topics: &[&str], t: Option<i64>) -> Vec<(u64, u64)> {
    let mut f = File::open(path).unwrap();
    let size = f.metadata().unwrap().len();
    let summary = raw::read_summary(&mut f, size).unwrap().unwrap();
    let ids: Vec<u16> = summary
        .channels
        .values()
        .filter(|c| topics.contains(&c.topic.as_str()))
        .map(|c| c.id)
        .collect();
    summary
        .chunk_indexes
        .iter()
        .filter(|c| {
            ids.iter()
                .any(|id| c.message_index_offsets.contains_key(id))
        })
        .filter(|c| {
            t.is_none_or(|t| c.message_start_time <= t as u64 && t as u64 <= c.message_end_time)
        })
        .map(|c| (c.chunk_start_offset, c.uncompressed_size))
        .collect()
}

/// Reading one frame of a drive decompresses its own chunks and the GNSS pass's, not the
/// next frames' in the window nor (a camera_info with every frame) any chunk twice; a
/// camera_info sent once at the start of the drive is walked back to, and is the one in
/// force. The count is of chunks decompressed, not of time.
#[test]
fn one_frame_is_read_from_its_own_chunks() {
    let dir = common::tempdir();
    let t = Topics::default();
    let images = [t.color.as_str(), t.depth.as_str()];
    // two reader threads, as on the machines haulm runs on: the first batch is one chunk each
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    for once in [false, true] {
        let path = dir.path().join(format!("once-{once}.mcap"));
        let n = 4;
        let want: Vec<Frame> = (0..n)
            // full size: colour and depth each fill a chunk of the writer's
            .map(|k| frame(k, 1024, 544, DepthEncoding::Float32Metres))
            .collect();
        write_drive(&path, &want, once, Info::BeforeImages);
        let gnss = chunks_at(&path, &[t.gnss.as_str()], None);
        for k in [2, 1] {
            let reader = haulm::bag::read::BagReader::default();
            let got = pool
                .install(|| reader.read_frames_at(&path, &ReadOptions::default(), &[stamp(k)]))
                .unwrap();
            assert_same_pixels(&got[0], &want[k]);
            assert_eq!(got[0].intrinsics, want[k].intrinsics, "once {once}");
            let mut need = gnss.clone();
            need.extend(chunks_at(&path, &images, Some(stamp(k))));
            if once {
                // frame 0's colour chunk, for the camera_info
                need.extend(chunks_at(&path, &[t.color.as_str()], Some(stamp(0))));
            }
            let bytes: u64 = need.iter().map(|c| c.1).sum();
            let d = reader.decompressed();
            assert_eq!(
                (d.chunks, d.bytes),
                (need.len() as u64, bytes),
                "frame {k}, camera_info once: {once}"
            );
        }
    }
}

#[test]
fn report_intrinsics_only_on_request() {
    let dir = common::tempdir();
    let path = dir.path().join("r.mcap");
    let f = frame(0, 1024, 544, DepthEncoding::U16Millimetres);
    let mut bw = BagWriter::create(&path, &Topics::default()).unwrap();
    for (t, fix) in fixes(1) {
        bw.write_fix(t, &fix).unwrap();
    }
    bw.write_color(f.stamp_ns, &f.color, ColorEncoding::Bgr8)
        .unwrap();
    bw.write_depth(f.stamp_ns, &f.depth, f.depth_encoding)
        .unwrap();
    bw.finish().unwrap();
    let err = read_all(&path, &ReadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("no camera_info") && err.contains("--intrinsics report"),
        "{err}"
    );
    let opts = ReadOptions {
        intrinsics: IntrinsicsSource::Report,
        ..ReadOptions::default()
    };
    let (frames, _) = read_all(&path, &opts).unwrap();
    assert_eq!(frames[0].intrinsics, Intrinsics::report_s21());
    assert_same_pixels(&frames[0], &f);
}

// ---------------------------------------------------------------- haulm inspect

#[test]
fn inspect_prints_topics_and_frames() {
    let dir = common::tempdir();
    let path = dir.path().join("i.mcap");
    write_s21(
        &path,
        2,
        24,
        16,
        ColorEncoding::Bgr8,
        DepthEncoding::Float32Metres,
    );
    let out = common::run(&["inspect", path.to_str().unwrap(), "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let topics: BTreeMap<&str, u64> = v["topics"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| (t["topic"].as_str().unwrap(), t["count"].as_u64().unwrap()))
        .collect();
    let t = Topics::default();
    assert_eq!(topics[t.color.as_str()], 2);
    assert_eq!(topics[t.depth.as_str()], 2);
    assert_eq!(topics[t.camera_info.as_str()], 2);
    assert_eq!(topics[t.gnss.as_str()], fixes(2).len() as u64);
    let frames = v["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 2);
    assert_eq!(frames[1]["stamp_ns"].as_i64(), Some(stamp(1)));
    assert_eq!(frames[1]["heading"]["quality"], "good");
    assert_eq!(frames[1]["depth_encoding"], "32FC1");
    assert_close(
        frames[1]["heading"]["yaw_rad"].as_f64().unwrap(),
        YAW,
        1e-6,
        "yaw",
    );

    let out = common::run(&["inspect", path.to_str().unwrap()]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("sensor_msgs/msg/NavSatFix"), "{text}");
    assert!(text.contains("frames:   2"), "{text}");
    // a bearing of 55.05° (0.61 rad CCW from east) and a good heading
    assert!(text.contains("55.0°") && text.contains("good"), "{text}");
}

#[test]
fn topic_flags_reach_the_reader() {
    let dir = common::tempdir();
    let path = dir.path().join("t.mcap");
    let topics = Topics {
        gnss: "/gps/fix".into(),
        ..Topics::default()
    };
    let f = frame(0, 8, 4, DepthEncoding::Float32Metres);
    let mut bw = BagWriter::create(&path, &topics).unwrap();
    for (t, fix) in fixes(1) {
        bw.write_fix(t, &fix).unwrap();
    }
    bw.write_frame(&f, ColorEncoding::Rgb8).unwrap();
    bw.finish().unwrap();
    let p = path.to_str().unwrap();
    let out = common::run(&["inspect", p]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("no GNSS fixes on /fix") && err.contains("/gps/fix"),
        "{err}"
    );
    // the topic table is still shown, so the user sees which topic to pass
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(
        table.contains("/gps/fix") && table.contains("sensor_msgs/msg/NavSatFix"),
        "{table}"
    );
    let out = common::run(&["inspect", p, "--gnss-topic", "/gps/fix", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

// ---------------------------------------------------------------- bad input

/// Write a bag with `f`, then expect `haulm inspect` to fail naming the file and `reason`.
fn refused(name: &str, reason: &str, f: impl FnOnce(&mut BagWriter<BufWriter<File>>)) {
    let dir = common::tempdir();
    let path = dir.path().join(name);
    let mut bw = BagWriter::create(&path, &Topics::default()).unwrap();
    f(&mut bw);
    bw.finish().unwrap();
    refused_file(&path, reason);
}

#[track_caller]
fn refused_file(path: &Path, reason: &str) {
    let out = common::run(&["inspect", path.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{}: {err}", path.display());
    assert!(
        err.contains(&path.display().to_string()),
        "names the file: {err}"
    );
    assert!(err.contains(reason), "want {reason:?} in: {err}");
    assert!(!err.contains("panicked"), "{err}");
    // the library says the same without a process around it
    let lib = read_all(path, &ReadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(lib.contains(reason), "{lib}");
}

fn with_fixes(bw: &mut BagWriter<BufWriter<File>>) {
    for (t, fix) in fixes(1) {
        bw.write_fix(t, &fix).unwrap();
    }
}

fn image_msg(stamp_ns: i64, w: u32, h: u32, enc: &str, step: u32, data: Vec<u8>) -> Vec<u8> {
    Image {
        header: ros::Header::new(stamp_ns, "left"),
        height: h,
        width: w,
        encoding: enc.into(),
        is_bigendian: 0,
        step,
        data,
    }
    .encode()
    .unwrap()
}

#[test]
fn unreadable_files_are_refused_by_name() {
    let dir = common::tempdir();
    let empty = dir.path().join("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    refused_file(&empty, "empty file");
    let text = dir.path().join("notes.mcap");
    std::fs::write(&text, b"field notes, week 23\n").unwrap();
    refused_file(&text, "not an MCAP file");
    let tiny = dir.path().join("tiny.mcap");
    std::fs::write(&tiny, [0x89, b'M']).unwrap();
    refused_file(&tiny, "not an MCAP file");

    let good = dir.path().join("good.mcap");
    write_s21(
        &good,
        2,
        64,
        32,
        ColorEncoding::Bgr8,
        DepthEncoding::Float32Metres,
    );
    let bytes = std::fs::read(&good).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    refused_file(&cut, "truncated or corrupt");
}

#[test]
fn broken_bags_are_refused_with_the_reason() {
    let t = Topics::default();
    let f = frame(0, 8, 4, DepthEncoding::Float32Metres);
    let s = f.stamp_ns;
    refused("no_camera_info.mcap", "no camera_info", |bw| {
        with_fixes(bw);
        bw.write_color(s, &f.color, ColorEncoding::Bgr8).unwrap();
        bw.write_depth(s, &f.depth, f.depth_encoding).unwrap();
    });
    refused("zero_k.mcap", "K is all zero", |bw| {
        with_fixes(bw);
        let ci = CameraInfo {
            header: ros::Header::new(s, "left"),
            width: 8,
            height: 4,
            ..CameraInfo::default()
        };
        let cdr = ci.encode().unwrap();
        bw.write_raw(
            &t.camera_info,
            ros::CAMERA_INFO_SCHEMA,
            ros::CAMERA_INFO_MSGDEF,
            s,
            &cdr,
        )
        .unwrap();
        bw.write_color(s, &f.color, ColorEncoding::Bgr8).unwrap();
        bw.write_depth(s, &f.depth, f.depth_encoding).unwrap();
    });
    refused("short.mcap", "shorter than height × step", |bw| {
        with_fixes(bw);
        bw.write_camera_info(s, &f.intrinsics).unwrap();
        let msg = image_msg(s, 8, 4, "bgr8", 24, vec![7; 24 * 4 - 1]);
        bw.write_raw(&t.color, ros::IMAGE_SCHEMA, ros::IMAGE_MSGDEF, s, &msg)
            .unwrap();
        bw.write_depth(s, &f.depth, f.depth_encoding).unwrap();
    });
    refused("yuv.mcap", "unknown colour encoding \"yuv422\"", |bw| {
        with_fixes(bw);
        bw.write_camera_info(s, &f.intrinsics).unwrap();
        let msg = image_msg(s, 8, 4, "yuv422", 16, vec![7; 16 * 4]);
        bw.write_raw(&t.color, ros::IMAGE_SCHEMA, ros::IMAGE_MSGDEF, s, &msg)
            .unwrap();
        bw.write_depth(s, &f.depth, f.depth_encoding).unwrap();
    });
    refused("sizes.mcap", "colour is 16×4 but depth is 8×4", |bw| {
        with_fixes(bw);
        bw.write_camera_info(s, &f.intrinsics).unwrap();
        let wide = frame(0, 16, 4, DepthEncoding::Float32Metres);
        bw.write_color(s, &wide.color, ColorEncoding::Bgr8).unwrap();
        bw.write_depth(s, &f.depth, f.depth_encoding).unwrap();
    });
    refused("no_gnss.mcap", "no GNSS fixes on /fix", |bw| {
        bw.write_frame(&f, ColorEncoding::Bgr8).unwrap();
    });
    refused("no_fix.mcap", "no usable GNSS fix", |bw| {
        for (t, mut fix) in fixes(1) {
            fix.status = -1;
            bw.write_fix(t, &fix).unwrap();
        }
        // and the 0°, 0° some receivers publish before their first fix
        let zero = Fix {
            lat_deg: 0.0,
            lon_deg: 0.0,
            alt_m: 0.0,
            status: 0,
            covariance: [0.0; 9],
            covariance_type: 0,
        };
        bw.write_fix(s, &zero).unwrap();
        bw.write_frame(&f, ColorEncoding::Bgr8).unwrap();
    });
    refused(
        "realsense.mcap",
        "expected colour on /multisense/left/image_rect_color",
        |bw| {
            let msg = image_msg(s, 8, 4, "rgb8", 24, vec![7; 24 * 4]);
            bw.write_raw(
                "/camera/color/image_raw",
                ros::IMAGE_SCHEMA,
                ros::IMAGE_MSGDEF,
                s,
                &msg,
            )
            .unwrap();
        },
    );
    // and the list of what was found
    refused(
        "zed.mcap",
        "found /zed/left/image_rect_color (sensor_msgs/msg/Image)",
        |bw| {
            let msg = image_msg(s, 8, 4, "rgb8", 24, vec![7; 24 * 4]);
            bw.write_raw(
                "/zed/left/image_rect_color",
                ros::IMAGE_SCHEMA,
                ros::IMAGE_MSGDEF,
                s,
                &msg,
            )
            .unwrap();
        },
    );
}

#[test]
fn gnss_can_be_optional_but_never_places_a_frame_at_zero() {
    let dir = common::tempdir();
    let path = dir.path().join("nogps.mcap");
    let f = frame(0, 8, 4, DepthEncoding::Float32Metres);
    let mut bw = BagWriter::create(&path, &Topics::default()).unwrap();
    bw.write_frame(&f, ColorEncoding::Bgr8).unwrap();
    bw.finish().unwrap();
    let opts = ReadOptions {
        require_gnss: false,
        ..ReadOptions::default()
    };
    let (frames, info) = read_all(&path, &opts).unwrap();
    assert_eq!(frames.len(), 1);
    assert!(frames[0].position.is_none() && frames[0].heading.is_none());
    assert!(
        info.missing.iter().any(|m| m.contains("GNSS")),
        "{:?}",
        info.missing
    );
}

#[test]
fn camera_info_after_the_images_is_used_with_a_warning() {
    let dir = common::tempdir();
    let path = dir.path().join("late.mcap");
    let f = frame(0, 8, 4, DepthEncoding::Float32Metres);
    let mut bw = BagWriter::create(&path, &Topics::default()).unwrap();
    with_fixes(&mut bw);
    bw.write_color(f.stamp_ns, &f.color, ColorEncoding::Bgr8)
        .unwrap();
    bw.write_depth(f.stamp_ns, &f.depth, f.depth_encoding)
        .unwrap();
    bw.write_camera_info(f.stamp_ns + S, &f.intrinsics).unwrap();
    bw.finish().unwrap();
    let (frames, info) = read_all(&path, &ReadOptions::default()).unwrap();
    assert_eq!(frames.len(), 1);
    assert_eq!(frames[0].intrinsics.fx, 556.0);
    assert!(
        info.warnings.iter().any(|w| w.contains("comes after")),
        "{:?}",
        info.warnings
    );
}

// ---------------------------------------------------------------- property tests

mod fuzz {
    use super::*;
    use proptest::prelude::*;

    fn small_bag() -> Vec<u8> {
        let dir = common::tempdir();
        let path = dir.path().join("s.mcap");
        write_s21(
            &path,
            2,
            6,
            4,
            ColorEncoding::Bgr8,
            DepthEncoding::U16Millimetres,
        );
        std::fs::read(&path).unwrap()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        #[test]
        fn cdr_decoders_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
            let _ = Image::decode(&bytes);
            let _ = CameraInfo::decode(&bytes);
            let _ = NavSatFix::decode(&bytes);
            // with a valid header the fields themselves get exercised
            let mut b = vec![0, 1, 0, 0];
            b.extend_from_slice(&bytes);
            let _ = Image::decode(&b);
            let _ = CameraInfo::decode(&b);
            let _ = NavSatFix::decode(&b);
            b[1] = 0;
            let _ = ros::ImageView::decode(&b);
        }

        #[test]
        fn mutated_images_never_panic(
            cut in 0usize..200,
            flips in proptest::collection::vec((0usize..200, any::<u8>()), 0..6),
        ) {
            let mut b = image_msg(5, 4, 3, "bgr8", 12, (0..36).collect());
            for (i, v) in flips {
                let n = b.len();
                b[i % n] = v;
            }
            b.truncate(b.len().saturating_sub(cut % 40));
            if let Ok(v) = ros::ImageView::decode(&b) {
                let _ = bag::read::color_from_image(&v);
                let _ = bag::read::depth_from_image(&v);
            }
        }
    }

    /// The messages of a small valid bag, to mutate one at a time.
    fn small_messages() -> Vec<RawMessage> {
        let dir = common::tempdir();
        let path = dir.path().join("s.mcap");
        write_s21(
            &path,
            2,
            6,
            4,
            ColorEncoding::Bgr8,
            DepthEncoding::Float32Metres,
        );
        raw::read_messages(&path).unwrap()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        /// Valid containers around one mutated CDR payload: this reaches the frame
        /// assembler's decoding and pairing, which corrupt chunks never get to.
        #[test]
        fn the_frame_assembler_survives_mutated_messages(
            which in any::<prop::sample::Index>(),
            flips in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..6),
            cut in 0usize..64,
        ) {
            let msgs = small_messages();
            let victim = which.index(msgs.len());
            let dir = common::tempdir();
            let path = dir.path().join("m.mcap");
            let mut bw = BagWriter::create(&path, &Topics::default()).unwrap();
            for (i, m) in msgs.iter().enumerate() {
                let mut data = m.data.clone();
                if i == victim {
                    for (at, v) in &flips {
                        let n = data.len();
                        data[at.index(n)] = *v;
                    }
                    data.truncate(data.len().saturating_sub(cut));
                }
                let def = match m.schema_name.as_str() {
                    ros::IMAGE_SCHEMA => ros::IMAGE_MSGDEF,
                    ros::CAMERA_INFO_SCHEMA => ros::CAMERA_INFO_MSGDEF,
                    _ => ros::NAVSATFIX_MSGDEF,
                };
                bw.write_raw(&m.topic, &m.schema_name, def, m.log_time as i64, &data).unwrap();
            }
            bw.finish().unwrap();
            match read_all(&path, &ReadOptions::default()) {
                Ok((frames, _)) => prop_assert!(frames.len() <= 2),
                Err(e) => prop_assert!(e.to_string().contains("m.mcap"), "{}", e),
            }
            let _ = read_frames_at(&path, &ReadOptions::default(), &[stamp(0), stamp(1)]);
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        #[test]
        fn the_frame_assembler_survives_mutated_bags(
            flips in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
            cut in any::<prop::sample::Index>(),
            truncate in any::<bool>(),
        ) {
            let mut b = small_bag();
            for (i, v) in flips {
                let at = i.index(b.len());
                b[at] = v;
            }
            if truncate {
                b.truncate(cut.index(b.len()));
            }
            let dir = common::tempdir();
            let path = dir.path().join("m.mcap");
            std::fs::write(&path, &b).unwrap();
            if let Err(e) = read_all(&path, &ReadOptions::default()) {
                prop_assert!(e.to_string().contains("m.mcap"), "{}", e);
            }
            let _ = read_frames_at(&path, &ReadOptions::default(), &[stamp(1)]);
            let _ = raw::read_records(&path);
        }
    }
}

// ---------------------------------------------------------------- interop with Python

fn run_python(py: &Path, script: &str, args: &[&str]) -> Vec<u8> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/interop")
        .join(script);
    let out = std::process::Command::new(py)
        .arg(&script)
        .args(args)
        .output()
        .expect("spawn python");
    assert!(
        out.status.success(),
        "{} failed: {}",
        script.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout
}

/// A float that decode.py printed as a string (its repr, exact).
fn num(v: &Value) -> f64 {
    v.as_str()
        .unwrap_or_else(|| panic!("{v} is not a float string"))
        .parse()
        .unwrap()
}

fn nums(v: &Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(num).collect()
}

fn sha256_hex(b: &[u8]) -> String {
    Sha256::digest(b)
        .iter()
        .map(|x| format!("{x:02x}"))
        .collect()
}

#[test]
fn python_mcap_ros2_decodes_haulm_bags() {
    let Some(py) = common::python() else { return };
    let dir = common::tempdir();
    let path = dir.path().join("h.mcap");
    let frames = write_s21(
        &path,
        2,
        20,
        10,
        ColorEncoding::Bgr8,
        DepthEncoding::Float32Metres,
    );
    let p16 = dir.path().join("h16.mcap");
    let frames16 = write_s21(
        &p16,
        1,
        20,
        10,
        ColorEncoding::Rgb8,
        DepthEncoding::U16Millimetres,
    );
    for (path, frames, ce) in [(&path, &frames, "bgr8"), (&p16, &frames16, "rgb8")] {
        let v: Value =
            serde_json::from_slice(&run_python(&py, "decode.py", &[path.to_str().unwrap()]))
                .unwrap();
        assert_eq!(v["profile"], "ros2");
        let msgs = v["messages"].as_array().unwrap();
        let t = Topics::default();
        let fx = fixes(frames.len());
        let on =
            |topic: &str| -> Vec<&Value> { msgs.iter().filter(|m| m["topic"] == topic).collect() };
        assert_eq!(msgs.len(), fx.len() + 4 * frames.len());
        for m in msgs {
            assert_eq!(m["message_encoding"], "cdr");
            assert_eq!(m["schema_encoding"], "ros2msg");
        }
        // every fix, field for field (floats print exactly in Python's JSON)
        for (m, (t_ns, f)) in on(&t.gnss).iter().zip(&fx) {
            let g = &m["fields"];
            assert_eq!(m["log_time"].as_i64(), Some(*t_ns));
            assert_eq!(g["header"]["sec"].as_i64(), Some(t_ns / S));
            assert_eq!(g["header"]["nanosec"].as_i64(), Some(t_ns % S));
            assert_eq!(num(&g["latitude"]), f.lat_deg);
            assert_eq!(num(&g["longitude"]), f.lon_deg);
            assert_eq!(num(&g["altitude"]), f.alt_m);
            assert_eq!(g["status"].as_i64(), Some(0));
            assert_eq!(nums(&g["position_covariance"]), f.covariance.to_vec());
            assert_eq!(g["position_covariance_type"].as_u64(), Some(2));
        }
        for (k, fr) in frames.iter().enumerate() {
            let c = &on(&t.color)[k]["fields"];
            assert_eq!(c["encoding"], ce);
            assert_eq!(c["width"].as_u64(), Some(20));
            assert_eq!(c["step"].as_u64(), Some(60));
            let wire: Vec<u8> = if ce == "bgr8" {
                fr.color
                    .rgb
                    .chunks(3)
                    .flat_map(|p| [p[2], p[1], p[0]])
                    .collect()
            } else {
                fr.color.rgb.clone()
            };
            assert_eq!(c["data_sha256"].as_str().unwrap(), sha256_hex(&wire));
            let (dt, enc, bytes): (&str, &str, Vec<u8>) = match fr.depth_encoding {
                DepthEncoding::Float32Metres => (
                    &t.depth,
                    "32FC1",
                    fr.depth
                        .metres
                        .iter()
                        .flat_map(|d| d.to_le_bytes())
                        .collect(),
                ),
                DepthEncoding::U16Millimetres => (
                    &t.depth16,
                    "16UC1",
                    fr.depth
                        .metres
                        .iter()
                        .flat_map(|&d| bag::metres_to_mm(d).to_le_bytes())
                        .collect(),
                ),
            };
            let d = &on(dt)[k]["fields"];
            assert_eq!(d["encoding"], enc);
            assert_eq!(d["is_bigendian"].as_u64(), Some(0));
            assert_eq!(d["data_sha256"].as_str().unwrap(), sha256_hex(&bytes));
            assert_eq!(d["header"]["sec"].as_i64(), Some(fr.stamp_ns / S));
            let ci = &on(&t.camera_info)[k]["fields"];
            let kk = nums(&ci["k"]);
            let i = &fr.intrinsics;
            assert_eq!(kk, vec![i.fx, 0.0, i.cx, 0.0, i.fy, i.cy, 0.0, 0.0, 1.0]);
            assert_eq!(ci["distortion_model"], "plumb_bob");
            let right = &on(&t.right_camera_info)[k]["fields"];
            assert_eq!(num(&right["p"][3]), -i.fx * 0.21);
        }
    }
}

#[test]
fn haulm_reads_bags_written_by_python_mcap_ros2() {
    let Some(py) = common::python() else { return };
    let dir = common::tempdir();
    for (comp, depth) in [("zstd", "d16"), ("lz4", "d32"), ("none", "d16")] {
        let path = dir.path().join(format!("py-{comp}-{depth}.mcap"));
        run_python(&py, "write.py", &[path.to_str().unwrap(), comp, depth]);
        let (frames, info) = read_all(&path, &ReadOptions::default()).unwrap();
        assert_eq!(frames.len(), 3, "{comp} {depth}");
        assert!(
            info.warnings
                .iter()
                .any(|w| w.contains("1 of 167 GNSS fixes unusable")),
            "{:?}",
            info.warnings
        );
        let lat0 = 55.3f64;
        let m_per_deg_lon = 111320.0 * lat0.to_radians().cos();
        for (k, f) in frames.iter().enumerate() {
            assert_eq!(
                f.stamp_ns,
                1_700_000_000 * S + (10 * k as i64) * S + 6_500_000_000
            );
            assert_eq!((f.color.width, f.color.height), (16, 8));
            for r in 0..8u32 {
                for c in 0..16u32 {
                    let want = [
                        ((7 * c + 3 * r + k as u32) % 256) as u8,
                        ((5 * c) % 256) as u8,
                        ((11 * r) % 256) as u8,
                    ];
                    assert_eq!(f.color.pixel(c, r), want, "frame {k} pixel ({c}, {r})");
                    let d = f.depth.metres[(r * 16 + c) as usize];
                    if (c, r) == (0, 0) || (depth == "d32" && (c, r) == (1, 0)) {
                        assert!(d.is_nan(), "no data at ({c}, {r}): {d}");
                    } else {
                        let mm = 1000 + c + 10 * r + k as u32;
                        let want = if depth == "d16" {
                            bag::mm_to_metres(mm as u16)
                        } else {
                            (mm as f64 / 1000.0) as f32
                        };
                        assert_eq!(d, want, "depth ({c}, {r})");
                    }
                }
            }
            let want_enc = if depth == "d16" {
                DepthEncoding::U16Millimetres
            } else {
                DepthEncoding::Float32Metres
            };
            assert_eq!(f.depth_encoding, want_enc);
            let i = f.intrinsics;
            assert_eq!(
                (i.fx, i.fy, i.cx, i.cy, i.width, i.height),
                (556.0, 556.0, 8.0, 4.0, 16, 8)
            );
            assert_close(i.baseline_m.unwrap(), 0.21, 1e-12, "baseline");
            let p = f.position.unwrap();
            assert_close(p.lat_deg, lat0, 1e-12, "lat");
            assert_close(
                (p.lon_deg - 11.4) * m_per_deg_lon,
                3.0 * k as f64 + 3.0,
                1e-6,
                "east",
            );
            let h = f.heading.unwrap();
            assert_eq!(h.quality, HeadingQuality::Good);
            // the Python track is a plate carrée approximation: east within 0.01°
            assert_close(h.yaw_rad, 0.0, 2e-4, "yaw east");
        }
    }
}

// ---------------------------------------------------------------- foreign bags

/// `../shared/testdata/<sub>` (see [`common::testdata`]), or `$HAULM_TESTDATA/<sub>` when
/// that is set — for running these tests from a worktree that has no `../shared` beside it.
fn testdata(sub: &str) -> Option<PathBuf> {
    if let Some(dir) = std::env::var_os("HAULM_TESTDATA") {
        let p = Path::new(&dir).join(sub);
        if p.exists() {
            return Some(p);
        }
    }
    common::testdata(sub)
}

/// The records of a file in the conformance JSON's form.
fn record_json(r: &mcap::records::Record) -> Value {
    use mcap::records::Record as R;
    use serde_json::json;
    let s = |v: u64| Value::String(v.to_string());
    let bytes = |b: &[u8]| Value::Array(b.iter().map(|x| Value::String(x.to_string())).collect());
    let smap = |m: &BTreeMap<String, String>| json!(m);
    let imap = |m: &BTreeMap<u16, u64>| {
        Value::Object(m.iter().map(|(k, v)| (k.to_string(), s(*v))).collect())
    };
    let (ty, fields): (&str, Vec<(&str, Value)>) = match r {
        R::Header(h) => (
            "Header",
            vec![("library", json!(h.library)), ("profile", json!(h.profile))],
        ),
        R::Footer(f) => (
            "Footer",
            vec![
                ("summary_crc", s(f.summary_crc as u64)),
                ("summary_offset_start", s(f.summary_offset_start)),
                ("summary_start", s(f.summary_start)),
            ],
        ),
        R::Schema { header, data } => (
            "Schema",
            vec![
                ("data", bytes(data)),
                ("encoding", json!(header.encoding)),
                ("id", s(header.id as u64)),
                ("name", json!(header.name)),
            ],
        ),
        R::Channel(c) => (
            "Channel",
            vec![
                ("id", s(c.id as u64)),
                ("message_encoding", json!(c.message_encoding)),
                ("metadata", smap(&c.metadata)),
                ("schema_id", s(c.schema_id as u64)),
                ("topic", json!(c.topic)),
            ],
        ),
        R::Message { header, data } => (
            "Message",
            vec![
                ("channel_id", s(header.channel_id as u64)),
                ("data", bytes(data)),
                ("log_time", s(header.log_time)),
                ("publish_time", s(header.publish_time)),
                ("sequence", s(header.sequence as u64)),
            ],
        ),
        R::ChunkIndex(c) => (
            "ChunkIndex",
            vec![
                ("chunk_length", s(c.chunk_length)),
                ("chunk_start_offset", s(c.chunk_start_offset)),
                ("compressed_size", s(c.compressed_size)),
                ("compression", json!(c.compression)),
                ("message_end_time", s(c.message_end_time)),
                ("message_index_length", s(c.message_index_length)),
                ("message_index_offsets", imap(&c.message_index_offsets)),
                ("message_start_time", s(c.message_start_time)),
                ("uncompressed_size", s(c.uncompressed_size)),
            ],
        ),
        R::Attachment { header, data, .. } => (
            "Attachment",
            vec![
                ("create_time", s(header.create_time)),
                ("data", bytes(data)),
                ("log_time", s(header.log_time)),
                ("media_type", json!(header.media_type)),
                ("name", json!(header.name)),
            ],
        ),
        R::AttachmentIndex(a) => (
            "AttachmentIndex",
            vec![
                ("create_time", s(a.create_time)),
                ("data_size", s(a.data_size)),
                ("length", s(a.length)),
                ("log_time", s(a.log_time)),
                ("media_type", json!(a.media_type)),
                ("name", json!(a.name)),
                ("offset", s(a.offset)),
            ],
        ),
        R::Statistics(st) => (
            "Statistics",
            vec![
                ("attachment_count", s(st.attachment_count as u64)),
                ("channel_count", s(st.channel_count as u64)),
                ("channel_message_counts", imap(&st.channel_message_counts)),
                ("chunk_count", s(st.chunk_count as u64)),
                ("message_count", s(st.message_count)),
                ("message_end_time", s(st.message_end_time)),
                ("message_start_time", s(st.message_start_time)),
                ("metadata_count", s(st.metadata_count as u64)),
                ("schema_count", s(st.schema_count as u64)),
            ],
        ),
        R::Metadata(m) => (
            "Metadata",
            vec![("metadata", smap(&m.metadata)), ("name", json!(m.name))],
        ),
        R::MetadataIndex(m) => (
            "MetadataIndex",
            vec![
                ("length", s(m.length)),
                ("name", json!(m.name)),
                ("offset", s(m.offset)),
            ],
        ),
        R::SummaryOffset(o) => (
            "SummaryOffset",
            vec![
                ("group_length", s(o.group_length)),
                ("group_opcode", s(o.group_opcode as u64)),
                ("group_start", s(o.group_start)),
            ],
        ),
        R::DataEnd(d) => (
            "DataEnd",
            vec![("data_section_crc", s(d.data_section_crc as u64))],
        ),
        other => ("Unexpected", vec![("debug", json!(format!("{other:?}")))]),
    };
    json!({
        "type": ty,
        "fields": fields.into_iter().map(|(k, v)| json!([k, v])).collect::<Vec<_>>(),
    })
}

fn mcap_files(dir: &Path) -> Vec<PathBuf> {
    let mut v = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            v.extend(mcap_files(&p));
        } else if p.extension().is_some_and(|x| x == "mcap") {
            v.push(p);
        }
    }
    v.sort();
    v
}

#[test]
fn foxglove_conformance_files_give_exactly_their_records() {
    let Some(dir) = testdata("foxglove-mcap-conformance") else {
        return;
    };
    let files = mcap_files(&dir);
    assert_eq!(files.len(), 342, "171 current + 171 pad-2022 files");
    for path in &files {
        let want: Value =
            serde_json::from_slice(&std::fs::read(path.with_extension("json")).unwrap()).unwrap();
        let got: Vec<Value> = raw::read_records(path)
            .unwrap_or_else(|e| panic!("{e}"))
            .iter()
            .map(record_json)
            .collect();
        assert_eq!(Value::Array(got), want["records"], "{}", path.display());
    }
}

#[test]
fn foxglove_conformance_messages_match_the_indexed_expectation() {
    // Upstream rule: on variants with ch, chx, rch and rsh and a message, an indexed reader
    // yields the Message records stably sorted by log_time. Without an index haulm scans,
    // which must give the same messages in file order.
    let Some(dir) = testdata("foxglove-mcap-conformance") else {
        return;
    };
    let mut indexed = 0;
    for path in mcap_files(&dir) {
        let want: Value =
            serde_json::from_slice(&std::fs::read(path.with_extension("json")).unwrap()).unwrap();
        let stem = path.file_stem().unwrap().to_str().unwrap().to_string();
        let features: Vec<&str> = stem.split('-').skip(1).collect();
        let file_order: Vec<(u64, u64, u64)> = want["records"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|r| r["type"] == "Message")
            .map(|r| {
                let f: BTreeMap<&str, &Value> = r["fields"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|kv| (kv[0].as_str().unwrap(), &kv[1]))
                    .collect();
                let n = |k: &str| f[k].as_str().unwrap().parse::<u64>().unwrap();
                (n("channel_id"), n("log_time"), n("sequence"))
            })
            .collect();
        let key = |m: &RawMessage| (m.channel_id as u64, m.log_time, m.sequence as u64);
        let scanned: Vec<_> = raw::read_messages(&path).unwrap().iter().map(key).collect();
        assert_eq!(scanned, file_order, "{}", path.display());
        let full_index = ["ch", "chx", "rch", "rsh"]
            .iter()
            .all(|f| features.contains(f));
        match raw::read_messages_indexed(&path).unwrap() {
            Some(msgs) => {
                let mut sorted = file_order.clone();
                sorted.sort_by_key(|m| m.1);
                let got: Vec<_> = msgs.iter().map(key).collect();
                assert_eq!(got, sorted, "{}", path.display());
                assert!(msgs.iter().all(|m| m.data == [1, 2, 3]));
                if full_index && !file_order.is_empty() {
                    indexed += 1;
                }
            }
            // no index, or a summary that needs the data section's channels or schemas
            None => assert!(!full_index, "{} has a usable chunk index", path.display()),
        }
    }
    assert!(
        indexed >= 8,
        "only {indexed} fully indexed variants with messages"
    );
}

#[test]
fn every_prefix_of_a_conformance_file_is_an_error_not_a_panic() {
    let Some(dir) = testdata("foxglove-mcap-conformance/current") else {
        return;
    };
    let tmp = common::tempdir();
    for name in [
        "OneMessage/OneMessage-ch-chx-mx-rch-rsh-st-sum.mcap",
        "TenMessages/TenMessages-ch-chx-mx-st-sum.mcap",
        "OneAttachment/OneAttachment-ax-st-sum.mcap",
    ] {
        let bytes = std::fs::read(dir.join(name)).unwrap();
        for n in 0..bytes.len() {
            // a fresh file each time: truncating one in place makes ext4 flush it to disk
            let cut = tmp.path().join(format!("cut{n}.mcap"));
            std::fs::write(&cut, &bytes[..n]).unwrap();
            assert!(raw::read_records(&cut).is_err(), "{name} cut at {n}");
            // and the frame reader's open, summary and scan paths
            let e = bag::inspect(&cut, &ReadOptions::default()).unwrap_err();
            assert!(e.to_string().contains(&format!("cut{n}.mcap")), "{e}");
            std::fs::remove_file(&cut).unwrap();
        }
    }
}

/// (topic → count) of a file's messages through haulm's message reader.
fn counts(msgs: &[RawMessage]) -> BTreeMap<String, (u64, String, u64, u64)> {
    let mut m: BTreeMap<String, (u64, String, u64, u64)> = BTreeMap::new();
    for x in msgs {
        let e = m
            .entry(x.topic.clone())
            .or_insert((0, x.schema_name.clone(), u64::MAX, 0));
        e.0 += 1;
        e.2 = e.2.min(x.log_time);
        e.3 = e.3.max(x.log_time);
    }
    m
}

#[track_caller]
fn check_summary(path: &Path, want: &Value) {
    let msgs = raw::read_messages(path).unwrap_or_else(|e| panic!("{e}"));
    let got = counts(&msgs);
    let topics = want["topics"].as_object().unwrap();
    let with_msgs: Vec<&String> = topics
        .iter()
        .filter(|(_, t)| t["count"].as_u64() != Some(0))
        .map(|(k, _)| k)
        .collect();
    assert_eq!(
        got.len(),
        with_msgs.len(),
        "{}: {:?}",
        path.display(),
        got.keys()
    );
    for (topic, t) in topics {
        let n = t["count"].as_u64().unwrap();
        if n == 0 {
            continue;
        }
        let g = &got[topic];
        assert_eq!(g.0, n, "{} {topic}", path.display());
        assert_eq!(g.1, t["schema"].as_str().unwrap());
        assert_eq!(g.2, t["first_log_time"].as_u64().unwrap());
        assert_eq!(g.3, t["last_log_time"].as_u64().unwrap());
    }
    assert_eq!(
        msgs.len() as u64,
        want["statistics"]["message_count"]
            .as_u64()
            .unwrap_or(msgs.len() as u64)
    );
}

#[test]
fn mcap_crate_fixtures_read_with_their_counts() {
    let Some(dir) = testdata("mcap-crate-fixtures") else {
        return;
    };
    let summary: Vec<Value> =
        serde_json::from_slice(&std::fs::read(dir.join("expected_summary.json")).unwrap()).unwrap();
    for s in &summary {
        let name = s["file"].as_str().unwrap();
        let path = dir.join(name);
        match name {
            "chunk_not_closed.mcap" => {
                let e = raw::read_records(&path).unwrap_err().to_string();
                assert!(e.contains(name), "{e}");
                assert!(raw::read_messages(&path).is_err());
                assert!(bag::inspect(&path, &ReadOptions::default()).is_err());
            }
            "zstd_chunk_with_padding.mcap" => {
                // records: 12 messages; messages: refused, channel 0 has no Channel record
                let n = raw::read_records(&path)
                    .unwrap()
                    .iter()
                    .filter(|r| matches!(r, mcap::records::Record::Message { .. }))
                    .count();
                assert_eq!(n, 12);
                let e = raw::read_messages(&path).unwrap_err().to_string();
                assert!(e.contains(name), "{e}");
            }
            _ => check_summary(&path, s),
        }
    }
    // the two robot logs carry the same messages
    let a = raw::read_messages(&dir.join("compressed.mcap")).unwrap();
    let b = raw::read_messages(&dir.join("uncompressed.mcap")).unwrap();
    assert_eq!(a, b);
    // and haulm says plainly that a ROS 1 robot log is not an S21 bag
    let e = bag::inspect(&dir.join("compressed.mcap"), &ReadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("not a MultiSense S21 bag") && e.contains("/tf (tf2_msgs/TFMessage)"),
        "{e}"
    );
}

#[test]
fn rosbag2_bags_read_with_their_counts() {
    let Some(dir) = testdata("rosbag2-test-bags") else {
        return;
    };
    let summary: Vec<Value> =
        serde_json::from_slice(&std::fs::read(dir.join("expected_summary.json")).unwrap()).unwrap();
    assert_eq!(
        summary.len(),
        mcap_files(&dir).len(),
        "every bag has its summary"
    );
    for s in &summary {
        check_summary(&dir.join(s["file"].as_str().unwrap()), s);
    }
    // talker: nested CDR decodes with haulm's cursor (std_msgs/String = one string)
    let msgs = raw::read_messages(&dir.join("talker/talker.mcap")).unwrap();
    let strings: Vec<String> = msgs
        .iter()
        .filter(|m| m.topic == "/topic")
        .map(|m| {
            bag::cdr::CdrReader::new(&m.data)
                .unwrap()
                .string("data")
                .unwrap()
        })
        .collect();
    assert_eq!(strings.len(), 10);
    assert_eq!(strings[0], "Hello, world! 0");
    assert_eq!(strings[9], "Hello, world! 9");
}

#[test]
fn rerun_bag_decodes_image_camera_info_and_navsatfix() {
    let Some(dir) = testdata("rerun-mcap") else {
        return;
    };
    let path = dir.join("supported_ros2_messages.mcap");
    let want: Value = serde_json::from_slice(
        &std::fs::read(dir.join("supported_ros2_messages.expected_decoded.json")).unwrap(),
    )
    .unwrap();
    let msgs = raw::read_messages(&path).unwrap();
    let mut checked = 0;
    for w in want["messages"].as_array().unwrap() {
        let schema = w["schema"].as_str().unwrap();
        let d = &w["decoded"];
        let Some(m) = msgs
            .iter()
            .find(|m| m.topic == w["topic"] && m.log_time == w["log_time"].as_u64().unwrap())
        else {
            panic!("{} at {} not found", w["topic"], w["log_time"]);
        };
        assert_eq!(m.schema_name, schema);
        let stamp = |h: &Value| {
            h["stamp"]["sec"].as_i64().unwrap() * S + h["stamp"]["nanosec"].as_i64().unwrap()
        };
        let f64s = |v: &Value| -> Vec<f64> {
            v.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect()
        };
        match schema {
            "sensor_msgs/msg/Image" => {
                let img = Image::decode(&m.data).unwrap();
                assert_eq!(img.header.stamp.to_ns(), stamp(&d["header"]));
                assert_eq!(
                    img.header.frame_id,
                    d["header"]["frame_id"].as_str().unwrap()
                );
                assert_eq!((img.height, img.width), (480, 640));
                assert_eq!(
                    (img.encoding.as_str(), img.step, img.is_bigendian),
                    ("rgb8", 1920, 0)
                );
                assert_eq!(
                    sha256_hex(&img.data),
                    "2187dbe3a066678d438037678d4aa6384be4eb4ae7b2f5985610f8408833d4ae"
                );
                let v = ros::ImageView::decode(&m.data).unwrap();
                let c = bag::read::color_from_image(&v).unwrap();
                assert_eq!(&c.rgb[..], &img.data[..]);
                checked += 1;
            }
            "sensor_msgs/msg/CameraInfo" => {
                let ci = CameraInfo::decode(&m.data).unwrap();
                assert_eq!(ci.header.stamp.to_ns(), stamp(&d["header"]));
                assert_eq!((ci.height, ci.width), (480, 640));
                assert_eq!(ci.distortion_model, "plumb_bob");
                assert_eq!(ci.d, f64s(&d["d"]));
                assert_eq!(ci.k.to_vec(), f64s(&d["k"]));
                assert_eq!(ci.r.to_vec(), f64s(&d["r"]));
                assert_eq!(ci.p.to_vec(), f64s(&d["p"]));
                let k = bag::read::intrinsics_from(&ci).unwrap();
                assert_eq!((k.fx, k.fy, k.cx, k.cy), (500.0, 500.0, 320.0, 240.0));
                checked += 1;
            }
            "sensor_msgs/msg/NavSatFix" => {
                let f = NavSatFix::decode(&m.data).unwrap();
                assert_eq!(f.header.stamp.to_ns(), stamp(&d["header"]));
                assert_eq!(
                    f.status.status as i64,
                    d["status"]["status"].as_i64().unwrap()
                );
                assert_eq!(
                    f.status.service as u64,
                    d["status"]["service"].as_u64().unwrap()
                );
                assert_eq!(f.latitude, d["latitude"].as_f64().unwrap());
                assert_eq!(f.longitude, d["longitude"].as_f64().unwrap());
                assert_eq!(f.altitude, d["altitude"].as_f64().unwrap());
                assert_eq!(
                    f.position_covariance.to_vec(),
                    f64s(&d["position_covariance"])
                );
                assert_eq!(
                    f.position_covariance_type as u64,
                    d["position_covariance_type"].as_u64().unwrap()
                );
                checked += 1;
            }
            _ => {}
        }
    }
    assert_eq!(checked, 6, "1 Image, 1 CameraInfo, 4 NavSatFix");
    // not an S21 bag: the reader lists what it found
    let e = bag::inspect(&path, &ReadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("found") && e.contains("/image (sensor_msgs/msg/Image)"),
        "{e}"
    );
}

#[test]
fn non_ros_bags_are_refused_plainly() {
    let Some(dir) = testdata("rerun-mcap") else {
        return;
    };
    for name in [
        "foxglove_log.mcap",
        "simple-protobuf.mcap",
        "simple_protobuf_vec3.mcap",
    ] {
        let e = bag::inspect(&dir.join(name), &ReadOptions::default())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(name) && e.contains("not a MultiSense S21 bag"),
            "{e}"
        );
    }
    let Some(dir) = testdata("rosbag2-test-bags") else {
        return;
    };
    // CDR payloads on a channel that claims another encoding: found, and not decoded
    let path = dir.join("wrong_rmw_test/wrong_rmw_test_0.mcap");
    let msgs = raw::read_messages(&path).unwrap();
    assert!(msgs.iter().all(|m| m.message_encoding == "wrong_format"));
}

/// Copy a bag's messages into a new file with `opts` (other chunking, compression, no index).
fn rewrite(from: &Path, to: &Path, opts: mcap::WriteOptions) {
    let msgs = raw::read_messages(from).unwrap();
    let mut w = opts
        .create(BufWriter::new(File::create(to).unwrap()))
        .unwrap();
    let mut chans = BTreeMap::new();
    for m in &msgs {
        let id = *chans.entry(m.topic.clone()).or_insert_with(|| {
            let def = match m.schema_name.as_str() {
                ros::IMAGE_SCHEMA => ros::IMAGE_MSGDEF,
                ros::CAMERA_INFO_SCHEMA => ros::CAMERA_INFO_MSGDEF,
                _ => ros::NAVSATFIX_MSGDEF,
            };
            let s = w
                .add_schema(&m.schema_name, "ros2msg", def.as_bytes())
                .unwrap();
            w.add_channel(s, &m.topic, "cdr", &BTreeMap::new()).unwrap()
        });
        let h = mcap::records::MessageHeader {
            channel_id: id,
            sequence: m.sequence,
            log_time: m.log_time,
            publish_time: m.publish_time,
        };
        w.write_to_known_channel(&h, &m.data).unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn unchunked_lz4_and_unindexed_bags_give_the_same_frames() {
    let dir = common::tempdir();
    let src = dir.path().join("src.mcap");
    let want = write_s21(
        &src,
        3,
        16,
        8,
        ColorEncoding::Bgr8,
        DepthEncoding::U16Millimetres,
    );
    let variants = [
        ("unchunked", mcap::WriteOptions::new().use_chunks(false)),
        (
            "lz4",
            mcap::WriteOptions::new().compression(Some(mcap::Compression::Lz4)),
        ),
        (
            "no-summary",
            mcap::WriteOptions::new()
                .emit_summary_records(false)
                .emit_chunk_indexes(false)
                .emit_summary_offsets(false)
                .emit_statistics(false),
        ),
    ];
    for (name, opts) in variants {
        let path = dir.path().join(format!("{name}.mcap"));
        rewrite(&src, &path, opts);
        let (got, info) = read_all(&path, &ReadOptions::default()).unwrap();
        assert_eq!(got.len(), 3, "{name}");
        for (g, w) in got.iter().zip(&want) {
            assert_same_pixels(g, w);
            assert_eq!(g.heading.unwrap().quality, HeadingQuality::Good, "{name}");
        }
        assert_eq!(info.topics.len(), 5, "{name}");
        // random access falls back to a scan where there is no chunk index
        let at = read_frames_at(&path, &ReadOptions::default(), &[stamp(1)]).unwrap();
        assert_same_pixels(&at[0], &want[1]);
    }
}

/// Writes a large S21 bag for the throughput measurement of `haulm inspect` (see the
/// bag report): `HAULM_LARGE_BAG=/tmp/large.mcap cargo test --release --test integration
/// -- --ignored large_bag`, then `/usr/bin/time -v target/release/haulm inspect /tmp/large.mcap`.
#[test]
#[ignore]
fn large_bag_for_throughput() {
    let path =
        PathBuf::from(std::env::var("HAULM_LARGE_BAG").unwrap_or("/tmp/haulm-large.mcap".into()));
    let n: usize = std::env::var("HAULM_LARGE_FRAMES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(300);
    let (w, h) = (1024u32, 544u32);
    let mut bw = BagWriter::create(&path, &Topics::default()).unwrap();
    // a smooth field with sensor-like noise: compresses about as badly as real images
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut noise = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 40) as u32
    };
    let fx = fixes(n);
    let mut next = 0;
    for (t, fix) in fx {
        while next < n && stamp(next) <= t {
            let mut f = frame(0, 8, 8, DepthEncoding::Float32Metres);
            f.stamp_ns = stamp(next);
            f.color = ColorImage {
                width: w,
                height: h,
                rgb: (0..w * h * 3)
                    .map(|i| ((i / 97) % 200 + noise() % 40) as u8)
                    .collect(),
            };
            f.depth = DepthImage {
                width: w,
                height: h,
                metres: (0..w * h)
                    .map(|i| {
                        if noise() % 10 == 0 {
                            f32::NAN
                        } else {
                            1.7 + (i % w) as f32 * 1e-4 + (noise() % 1000) as f32 * 1e-5
                        }
                    })
                    .collect(),
            };
            f.intrinsics = Intrinsics {
                width: w,
                height: h,
                ..Intrinsics::report_s21()
            };
            f.intrinsics.baseline_m = Some(0.21);
            bw.write_frame(&f, ColorEncoding::Bgr8).unwrap();
            next += 1;
        }
        bw.write_fix(t, &fix).unwrap();
    }
    bw.finish().unwrap();
    eprintln!(
        "{}: {} bytes, {n} frames",
        path.display(),
        std::fs::metadata(&path).unwrap().len()
    );
}

/// ENU position at `t` along a polyline of timed waypoints (t s, e m, n m).
fn at(path: &[(f64, f64, f64)], t: f64) -> (f64, f64) {
    let i = path.iter().position(|p| p.0 > t).unwrap_or(path.len());
    if i == 0 {
        return (path[0].1, path[0].2);
    }
    if i == path.len() {
        let p = path[i - 1];
        return (p.1, p.2);
    }
    let (a, b) = (path[i - 1], path[i]);
    let w = (t - a.0) / (b.0 - a.0);
    (a.1 + w * (b.1 - a.1), a.2 + w * (b.2 - a.2))
}

#[test]
fn a_serpentine_drive_flips_the_heading_and_flags_the_turn() {
    // up bed 1 (north) stopping at n = 3 and 6, turn east 1.5 m at the headland, down
    // bed 2 (south) stopping at n = 3; each stop 6 s, frames in the middle of each stop
    let path = [
        (0.0, 0.0, 0.0),
        (3.0, 0.0, 3.0),
        (9.0, 0.0, 3.0),
        (12.0, 0.0, 6.0),
        (18.0, 0.0, 6.0),
        (19.5, 1.5, 6.0),
        (22.5, 1.5, 3.0),
        (28.5, 1.5, 3.0),
        (31.5, 1.5, 0.0),
    ];
    let frame_t = [6.0, 15.0, 25.5];
    let dir = common::tempdir();
    let p = dir.path().join("serpentine.mcap");
    let o = origin();
    let mut bw = BagWriter::create(&p, &Topics::default()).unwrap();
    for (k, &t) in frame_t.iter().enumerate() {
        let mut f = frame(k, 8, 4, DepthEncoding::Float32Metres);
        f.stamp_ns = T0 + (t * 1e9) as i64;
        bw.write_frame(&f, ColorEncoding::Bgr8).unwrap();
    }
    for i in 0..=(31.5f64 * 5.0) as i64 {
        let (e, n) = at(&path, i as f64 / 5.0);
        let (lat, lon, alt) = o.to_wgs84(e, n, 0.0);
        let fix = Fix {
            lat_deg: lat,
            lon_deg: lon,
            alt_m: alt,
            status: 0,
            covariance: [4e-4, 0.0, 0.0, 0.0, 4e-4, 0.0, 0.0, 0.0, 1e-3],
            covariance_type: 2,
        };
        bw.write_fix(T0 + i * S / 5, &fix).unwrap();
    }
    bw.finish().unwrap();
    let (frames, _) = read_all(&p, &ReadOptions::default()).unwrap();
    let h: Vec<_> = frames.iter().map(|f| f.heading.unwrap()).collect();
    use std::f64::consts::FRAC_PI_2;
    // mid-bed: straight through
    assert_eq!(h[0].quality, HeadingQuality::Good, "{:?}", h[0]);
    assert_close(h[0].yaw_rad, FRAC_PI_2, 1e-6, "bed 1 north");
    // at the headland: arrived going north, leaves going east → poor, arrival kept
    assert_eq!(h[1].quality, HeadingQuality::Poor, "{:?}", h[1]);
    assert_close(h[1].yaw_rad, FRAC_PI_2, 1e-6, "arrival direction");
    assert!(
        h[1].sigma_rad > 0.3,
        "σ covers the turn: {}",
        h[1].sigma_rad
    );
    // bed 2: south, arrived over 2 m of straight track and leaves straight
    assert_eq!(h[2].quality, HeadingQuality::Good, "{:?}", h[2]);
    assert_close(h[2].yaw_rad, -FRAC_PI_2, 1e-6, "bed 2 south");
}

#[test]
fn with_both_depth_topics_the_float_one_is_used() {
    let dir = common::tempdir();
    let p = dir.path().join("both.mcap");
    let f32f = frame(0, 8, 4, DepthEncoding::Float32Metres);
    let f16 = frame(0, 8, 4, DepthEncoding::U16Millimetres);
    let mut bw = BagWriter::create(&p, &Topics::default()).unwrap();
    with_fixes(&mut bw);
    bw.write_camera_info(f32f.stamp_ns, &f32f.intrinsics)
        .unwrap();
    bw.write_color(f32f.stamp_ns, &f32f.color, ColorEncoding::Bgr8)
        .unwrap();
    bw.write_depth(f16.stamp_ns, &f16.depth, f16.depth_encoding)
        .unwrap();
    bw.write_depth(f32f.stamp_ns, &f32f.depth, f32f.depth_encoding)
        .unwrap();
    bw.finish().unwrap();
    let (frames, info) = read_all(&p, &ReadOptions::default()).unwrap();
    assert_eq!(frames.len(), 1);
    assert_same_pixels(&frames[0], &f32f);
    assert!(info.warnings.is_empty(), "{:?}", info.warnings);
}

/// Random access into the large bag of [`large_bag_for_throughput`]: prints how long one
/// frame in the middle takes through the chunk index (no assertion on time).
#[test]
#[ignore]
fn large_bag_random_access() {
    let path =
        PathBuf::from(std::env::var("HAULM_LARGE_BAG").unwrap_or("/tmp/haulm-large.mcap".into()));
    let t = std::time::Instant::now();
    let f = read_frames_at(&path, &ReadOptions::default(), &[stamp(200)]).unwrap();
    assert_eq!(f[0].stamp_ns, stamp(200));
    assert_eq!(f[0].heading.unwrap().quality, HeadingQuality::Good);
    eprintln!(
        "frame 200 of {}: {:.3} s",
        path.display(),
        t.elapsed().as_secs_f64()
    );
}
