//! The samples' change clouds kept in the archive between calibrate runs.
//!
//! # Method
//!
//! A sample's change cloud ([`super::measure::change_cloud`]) is the expensive part of a
//! calibrate and depends only on its two frames and the pipeline stages up to subtraction;
//! the search varies what comes after (segmentation, volume). So each change cloud, with
//! what the later steps read beside it (the unsegmented volume, the ICP RMSE, the before
//! scan's top view and the after frame's GNSS pose), is stored in `sample_change_cache`
//! under a key: the SHA-256 of both bags' content hashes, both frames' stamps, haulm's
//! version and the pipeline parameters *except* `segment` and `volume` (as JSON, keys
//! sorted). A re-run finds every sample it measured before and computes only the new ones;
//! a change of any parameter the change cloud depends on (or of haulm) changes every key,
//! and the rows of other parameter sets are deleted when the new ones are stored.
//!
//! Floats are stored as their bits (little-endian), so a cached cloud is the computed one
//! bit for bit; the blob is zstd-compressed. A row that does not decode (a truncated blob,
//! another encoding) is a miss: the cloud is computed again and the row replaced.

use sha2::{Digest, Sha256};

use super::measure::SampleCloud;
use crate::canopy::TopView;
use crate::frame::{GeoPosition, Heading, HeadingQuality};
use crate::pipeline::{ChangeCloud, PipelineParams};
use crate::{Error, Result};

/// The blob's encoding, first bytes of every blob.
const MAGIC: &[u8; 8] = b"hcc1-le\0";

mod store;
pub use store::{get, put};

/// The after frame's pose, for the footprint in the field frame.
pub type Pose = (Option<GeoPosition>, Option<Heading>);

/// A change cloud as cached.
#[derive(Debug, Clone, PartialEq)]
pub struct Cached {
    /// The cloud and its companions.
    pub cloud: SampleCloud,
    /// The after frame's GNSS position and heading.
    pub pose: Pose,
}

/// The SHA-256 (hex) of the pipeline parameters a change cloud depends on, with haulm's
/// version: every stage but `segment` and `volume`.
pub fn params_key(p: &PipelineParams) -> Result<String> {
    let mut v = serde_json::to_value(p)
        .map_err(|e| Error::Calibration(format!("cannot key the change-cloud cache: {e}")))?;
    if let Some(m) = v.as_object_mut() {
        m.remove("segment");
        m.remove("volume");
    }
    let text = serde_json::json!({ "haulm": crate::VERSION, "pipeline": v }).to_string();
    Ok(hex(&Sha256::digest(text.as_bytes())))
}

/// The key of one sample's change cloud.
pub fn key(params_key: &str, before: (&str, i64), after: (&str, i64)) -> String {
    let text = format!(
        "{params_key}\n{}\n{}\n{}\n{}",
        before.0, before.1, after.0, after.1
    );
    hex(&Sha256::digest(text.as_bytes()))
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

struct Writer(Vec<u8>);

impl Writer {
    fn f64(&mut self, v: f64) {
        self.0.extend_from_slice(&v.to_bits().to_le_bytes());
    }
    fn f32(&mut self, v: f32) {
        self.0.extend_from_slice(&v.to_bits().to_le_bytes());
    }
    fn i64(&mut self, v: i64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn u8(&mut self, v: u8) {
        self.0.push(v);
    }
}

struct Reader<'a>(&'a [u8]);

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> Option<[u8; N]> {
        let (h, t) = self.0.split_at_checked(N)?;
        self.0 = t;
        h.try_into().ok()
    }
    fn f64(&mut self) -> Option<f64> {
        self.take::<8>()
            .map(|b| f64::from_bits(u64::from_le_bytes(b)))
    }
    fn f32(&mut self) -> Option<f32> {
        self.take::<4>()
            .map(|b| f32::from_bits(u32::from_le_bytes(b)))
    }
    fn i64(&mut self) -> Option<i64> {
        self.take::<8>().map(i64::from_le_bytes)
    }
    fn u8(&mut self) -> Option<u8> {
        self.take::<1>().map(|b| b[0])
    }
    /// A count of items of `size` bytes each that the rest can hold.
    fn count(&mut self, size: usize) -> Option<usize> {
        let n = usize::try_from(self.i64()?).ok()?;
        (n.checked_mul(size)? <= self.0.len()).then_some(n)
    }
}

fn quality_code(q: HeadingQuality) -> u8 {
    match q {
        HeadingQuality::Good => 0,
        HeadingQuality::Poor => 1,
        HeadingQuality::Unknown => 2,
    }
}

fn encode(c: &Cached) -> Result<Vec<u8>> {
    let s = &c.cloud;
    let ch = &s.change;
    let mut w = Writer(Vec::with_capacity(64 + 56 * ch.len() + 28 * s.top.len()));
    w.0.extend_from_slice(MAGIC);
    w.f64(ch.delta_m);
    w.f64(s.unsegmented_l);
    w.f64(s.icp_rmse_m);
    w.i64(ch.len() as i64);
    for i in 0..ch.len() {
        w.f64(ch.xy[i][0]);
        w.f64(ch.xy[i][1]);
        w.f64(ch.dz[i]);
        w.f64(ch.dexgr[i]);
        for k in ch.cell[i] {
            w.i64(k);
        }
    }
    let cells = s.top.cells();
    w.i64(cells.len() as i64);
    for &((i, j), z, e) in cells {
        w.i64(i);
        w.i64(j);
        w.f64(z);
        w.f32(e);
    }
    match c.pose.0 {
        Some(p) => {
            w.u8(1);
            for v in [p.lat_deg, p.lon_deg, p.alt_m, p.horizontal_sigma_m] {
                w.f64(v);
            }
        }
        None => w.u8(0),
    }
    match c.pose.1 {
        Some(h) => {
            w.u8(1);
            w.f64(h.yaw_rad);
            w.f64(h.sigma_rad);
            w.u8(quality_code(h.quality));
        }
        None => w.u8(0),
    }
    zstd::bulk::compress(&w.0, 3)
        .map_err(|e| Error::Calibration(format!("cannot compress a change cloud: {e}")))
}

fn decode(blob: &[u8]) -> Option<Cached> {
    // A blob is never larger than its cloud's raw encoding, which is bounded by the frames.
    let raw = zstd::bulk::decompress(blob, 1 << 30).ok()?;
    let (magic, rest) = raw.split_at_checked(MAGIC.len())?;
    if magic != MAGIC {
        return None;
    }
    let mut r = Reader(rest);
    let delta_m = r.f64()?;
    let unsegmented_l = r.f64()?;
    let icp_rmse_m = r.f64()?;
    let n = r.count(7 * 8)?;
    let mut ch = ChangeCloud {
        delta_m,
        xy: Vec::with_capacity(n),
        dz: Vec::with_capacity(n),
        dexgr: Vec::with_capacity(n),
        cell: Vec::with_capacity(n),
    };
    for _ in 0..n {
        ch.xy.push([r.f64()?, r.f64()?]);
        ch.dz.push(r.f64()?);
        ch.dexgr.push(r.f64()?);
        ch.cell.push([r.i64()?, r.i64()?, r.i64()?]);
    }
    let m = r.count(28)?;
    let mut cells = Vec::with_capacity(m);
    for _ in 0..m {
        cells.push(((r.i64()?, r.i64()?), r.f64()?, r.f32()?));
    }
    let position = match r.u8()? {
        0 => None,
        1 => Some(GeoPosition {
            lat_deg: r.f64()?,
            lon_deg: r.f64()?,
            alt_m: r.f64()?,
            horizontal_sigma_m: r.f64()?,
        }),
        _ => return None,
    };
    let heading = match r.u8()? {
        0 => None,
        1 => Some(Heading {
            yaw_rad: r.f64()?,
            sigma_rad: r.f64()?,
            quality: match r.u8()? {
                0 => HeadingQuality::Good,
                1 => HeadingQuality::Poor,
                2 => HeadingQuality::Unknown,
                _ => return None,
            },
        }),
        _ => return None,
    };
    if !r.0.is_empty() {
        return None;
    }
    Some(Cached {
        cloud: SampleCloud {
            change: ch,
            unsegmented_l,
            icp_rmse_m,
            top: TopView::from_cells(cells),
        },
        pose: (position, heading),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Cached {
        let n = 5;
        Cached {
            cloud: SampleCloud {
                change: ChangeCloud {
                    delta_m: 0.003,
                    xy: (0..n)
                        .map(|i| [0.1 * i as f64, -0.2 / (i + 1) as f64])
                        .collect(),
                    dz: (0..n).map(|i| 1.0 / 3.0 + i as f64).collect(),
                    dexgr: (0..n).map(|i| -0.1 * i as f64).collect(),
                    cell: (0..n).map(|i| [i as i64, -(i as i64), 7]).collect(),
                },
                unsegmented_l: 0.123_456_789,
                icp_rmse_m: f64::NAN,
                top: TopView::from_cells(vec![((-1, 2), 0.25, -0.5), ((3, 4), 0.5, 0.125)]),
            },
            pose: (
                Some(GeoPosition {
                    lat_deg: 55.3264,
                    lon_deg: 11.3916,
                    alt_m: 40.0,
                    horizontal_sigma_m: f64::NAN,
                }),
                Some(Heading {
                    yaw_rad: 1.0,
                    sigma_rad: 0.01,
                    quality: HeadingQuality::Poor,
                }),
            ),
        }
    }

    #[test]
    fn a_cloud_decodes_to_its_bits_and_damage_is_a_miss() {
        let c = sample();
        let blob = encode(&c).unwrap();
        let back = decode(&blob).unwrap();
        // Bit for bit, NaN included (PartialEq cannot say so of NaN).
        assert_eq!(format!("{back:?}"), format!("{c:?}"));
        assert_eq!(back.cloud.change, c.cloud.change);
        assert_eq!(back.cloud.top, c.cloud.top);
        assert!(decode(&blob[..blob.len() - 3]).is_none());
        let mut raw = zstd::bulk::decompress(&blob, 1 << 20).unwrap();
        raw.push(0);
        assert!(decode(&zstd::bulk::compress(&raw, 1).unwrap()).is_none());
        raw[0] = b'x';
        assert!(decode(&zstd::bulk::compress(&raw, 1).unwrap()).is_none());
    }

    #[test]
    fn the_key_ignores_segmentation_and_volume_only() {
        let p = PipelineParams::default();
        let k = params_key(&p).unwrap();
        let mut q = p.clone();
        q.segment.c_th = 10;
        q.segment.dexgr_th = 0.3;
        q.volume.convex_hull = false;
        assert_eq!(params_key(&q).unwrap(), k);
        let mut r = p.clone();
        r.resample.delta_m = 0.004;
        assert_ne!(params_key(&r).unwrap(), k);
        let mut g = p;
        g.ground.seed = 1;
        assert_ne!(params_key(&g).unwrap(), k);
        let a = key(&k, ("b", 1), ("a", 2));
        assert_ne!(a, key(&k, ("b", 1), ("a", 3)));
        assert_ne!(a, key(&k, ("a", 2), ("b", 1)));
    }
}
