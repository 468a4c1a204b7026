//! The static robot parts each drive shows, left out of the season's pairs.
//!
//! A robot part in view (a wheel, a beam) sits at the same pixels in a scan and in its
//! plot's reference, so it matches itself wherever the cameras stood: it pulls the
//! registration toward the two cameras' poses being equal. A season pair comes from two
//! drives and cannot show what stays put, but each drive's frames over other plots do
//! ([`mask::static_pixels`] on the frames [`mask::drive_stamps`] picks, metres apart). So
//! every bag gets its own mask, found on first use and shared by all its frames; it depends
//! on the bag alone, so a run that estimates one week finds what a full run finds.
//!
//! # Failure modes
//!
//! A bag whose frames cannot be read gets no mask: its frame's own read then fails with the
//! file and the reason, as without the mask.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use rayon::prelude::*;

use crate::Result;
use crate::archive::{Archive, BagKind, FrameFilter};
use crate::bag::read::{BagReader, ReadOptions};
use crate::canopy::estimate::NotField;
use crate::pipeline::mask::{self, MaskParams, PixelMask};

/// One bag's drive: the frames its mask is found in, and the mask once found.
struct Drive {
    stamps: Option<Vec<i64>>,
    opts: ReadOptions,
    mask: OnceLock<Option<PixelMask>>,
}

/// The static robot parts of every weekly and reference bag of an archive, by bag path.
pub struct DriveMasks {
    params: MaskParams,
    bags: BTreeMap<PathBuf, Drive>,
}

impl DriveMasks {
    /// The drives of `archive`'s weekly and reference bags (no bag is read yet).
    ///
    /// # Errors
    /// Archive errors.
    pub fn of_archive(archive: &Archive, params: &MaskParams) -> Result<Self> {
        let mut bags = BTreeMap::new();
        for kind in [BagKind::Weekly, BagKind::Reference] {
            let filter = FrameFilter {
                kind: Some(kind),
                ..FrameFilter::default()
            };
            for f in archive.frames(&filter)? {
                if bags.contains_key(&f.bag_path) {
                    continue;
                }
                let positions = archive.bag_frame_positions(&f.bag_sha256)?;
                let drive = Drive {
                    stamps: mask::drive_stamps(&positions, params),
                    opts: ReadOptions {
                        topics: archive.bag_topics(&f.bag_sha256)?,
                        ..ReadOptions::default()
                    },
                    mask: OnceLock::new(),
                };
                bags.insert(f.bag_path, drive);
            }
        }
        Ok(DriveMasks {
            params: MaskParams {
                detect_static: Some(true),
                ..params.clone()
            },
            bags,
        })
    }

    /// Find the masks of `bags` not found yet (each read once, the first time it is asked
    /// for), the bags in parallel. Call it before the frames of those bags are estimated,
    /// outside the parallel estimate ([`NotField::get`] only looks up).
    pub fn find<'a>(&self, bags: impl IntoIterator<Item = &'a Path>, reader: &BagReader) {
        // Each drive once: a bag initialised by two tasks would block one on the other.
        let due: BTreeMap<&Path, &Drive> = bags
            .into_iter()
            .filter_map(|b| self.bags.get_key_value(b))
            .filter(|(_, d)| d.mask.get().is_none())
            .map(|(b, d)| (b.as_path(), d))
            .collect();
        due.into_par_iter().for_each(|(bag, drive)| {
            drive.mask.get_or_init(|| {
                let stamps = drive.stamps.as_ref()?;
                let frames = reader.read_frames_at(bag, &drive.opts, stamps).ok()?;
                let refs: Vec<_> = frames.iter().collect();
                (refs.len() == stamps.len())
                    .then(|| mask::static_pixels(&refs, &self.params))
                    .flatten()
            });
        });
    }

    /// Bags whose mask was found and is not empty, and the pixels it leaves out.
    pub fn found(&self) -> impl Iterator<Item = (&Path, usize)> {
        self.bags.iter().filter_map(|(p, d)| {
            d.mask
                .get()
                .and_then(Option::as_ref)
                .map(|m| (p.as_path(), m.count()))
        })
    }
}

impl NotField for DriveMasks {
    /// The mask [`DriveMasks::find`] found for `bag`. It never reads a bag: frames are
    /// estimated in parallel, and a mask found inside that would block the workers on one
    /// another.
    fn get(&self, bag: &Path) -> Option<&PixelMask> {
        self.bags.get(bag)?.mask.get()?.as_ref()
    }
}
