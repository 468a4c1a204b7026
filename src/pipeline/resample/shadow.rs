//! The shadow rule of gap filling ([`ResampleParams::fill_shadows`], module docs of
//! [`super`]): which runs of empty columns the camera's rays could have left unseen.

use super::ResampleParams;

/// Where a cloud was seen from, for the shadow rule of gap filling: the camera's optical
/// centre in the grid's frame (metres) and its stereo baseline (0 for one viewpoint, as a
/// time-of-flight camera).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Eye {
    /// Optical centre, grid frame, metres.
    pub centre: [f64; 3],
    /// Stereo baseline, metres.
    pub baseline_m: f64,
    /// How far the other frame's camera is where that frame holds the same standing canopy
    /// (a sample pair's); 0 against a bare-soil reference, which casts no canopy shadows.
    pub parallax_m: f64,
}

/// Which runs of empty columns are filled: up to `cells`, and with an [`Eye`] a longer run
/// its camera could not have seen, behind the higher of its two ends.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Bridge {
    cells: usize,
    eye: Option<Eye>,
    delta_m: f64,
}

impl Bridge {
    pub(crate) fn new(p: &ResampleParams, eye: Option<Eye>) -> Bridge {
        Bridge {
            cells: p.fill_gap_cells as usize,
            eye: eye.filter(|_| p.fill_shadows && p.fill_gap_cells > 0),
            delta_m: p.delta_m,
        }
    }

    pub(super) fn any(&self) -> bool {
        self.cells > 0
    }

    /// Whether the `n` empty columns between the occupied ones `a` and `b` are filled.
    #[cfg(test)]
    pub(super) fn bridges(&self, n: usize, a: [i64; 3], b: [i64; 3]) -> bool {
        self.span(n, a, b) != Span::Open
    }

    /// How the `n` empty columns between the occupied ones `a` and `b` (x, y, z keys) are
    /// bridged. A ray from the camera grazing the higher end at height `z_h`, `r` from the
    /// nadir, meets the lower end's height `Δz` further down `Δz·r/(H − z_h)` beyond it;
    /// the right camera, `B` along the row, adds `Δz·B/(H − z_h)`: a run no longer than that
    /// may be the step's shadow, whose top the grazing ray — the interpolation — bounds.
    #[inline]
    pub(super) fn span(&self, n: usize, a: [i64; 3], b: [i64; 3]) -> Span {
        if n <= self.cells {
            return Span::Gap;
        }
        let Some(e) = self.eye else {
            return Span::Open;
        };
        let d = self.delta_m;
        let hi = if a[2] >= b[2] { a } else { b };
        let dz = (a[2] - b[2]).abs() as f64 * d;
        let range = e.centre[2] - hi[2] as f64 * d;
        if range <= 0.0 {
            return Span::Open;
        }
        let r = (hi[0] as f64 * d - e.centre[0]).hypot(hi[1] as f64 * d - e.centre[1]);
        // Seen from the other camera the shadow's outline moves by `Δz·parallax/range`:
        // beyond a column the other view measures (or bridges) other columns.
        if n as f64 * d <= dz * (r + e.baseline_m) / range
            && dz * e.parallax_m <= self.cells as f64 * d * range
        {
            Span::Shadow([hi[0], hi[1]])
        } else {
            Span::Open
        }
    }
}

/// What [`Bridge::span`] makes of a run of empty columns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Span {
    /// Left empty.
    Open,
    /// A short gap (`fill_gap_cells`), interpolated as the report's resampling does.
    Gap,
    /// The shadow of the occluder whose column has these x, y keys.
    Shadow([i64; 2]),
}
