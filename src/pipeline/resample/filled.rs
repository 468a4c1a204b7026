//! The columns gap filling adds: their colour, ExGR and, for a shadow's, the occluder.

use super::Cloud;

/// Interpolated points' colour and ExGR, payloads numbered after the `n` original points.
pub(super) struct Filled {
    n: usize,
    pub(super) rgb: Vec<[u8; 3]>,
    exgr: Vec<f32>,
    /// Per filled column: the dense slot (`row·nx + col`) of the occluder whose shadow it
    /// is, or [`NO_OCCLUDER`] (4 bytes a fill: a frame fills ~10⁵ columns).
    pub(super) occluder: Vec<u32>,
}

/// [`Filled::occluder`]'s "none".
pub(super) const NO_OCCLUDER: u32 = u32::MAX;

impl Filled {
    pub(super) fn new(n: usize) -> Filled {
        Filled {
            n,
            rgb: Vec::new(),
            exgr: Vec::new(),
            occluder: Vec::new(),
        }
    }

    /// A filled column's payload, for colour `c` and ExGR `e`, in the shadow of the
    /// occluder at dense slot `occluder` ([`NO_OCCLUDER`] for none).
    pub(super) fn push(&mut self, c: [u8; 3], e: f32, occluder: u32) -> u32 {
        let id = (self.n + self.rgb.len()) as u32;
        self.rgb.push(c);
        self.exgr.push(e);
        self.occluder.push(occluder);
        id
    }

    /// The occluder's dense slot of the column with payload `v`: none for a measured or a
    /// gap-filled one.
    #[inline]
    pub(super) fn occluder(&self, v: u32) -> Option<u32> {
        let i = v as usize;
        (i >= self.n)
            .then(|| self.occluder[i - self.n])
            .filter(|&s| s != NO_OCCLUDER)
    }

    #[inline]
    pub(super) fn colour(&self, cloud: &Cloud, v: u32) -> ([u8; 3], f32) {
        let i = v as usize;
        if i < self.n {
            (cloud.rgb[i], cloud.exgr[i])
        } else {
            (self.rgb[i - self.n], self.exgr[i - self.n])
        }
    }
}
