//! Integer grid keys and a fast, deterministic hash map for them.
//!
//! Cells are addressed by 64-bit signed indices per axis, computed relative to the grid's
//! own origin, so no cloud extent overflows them (a 32-bit index at 3 mm overflows at
//! ±6 400 km, and peers that pack three axes into one 32- or 64-bit word overflow at a few
//! metres to kilometres). The hasher is a fixed multiply-mix (no random state): iteration
//! order is the same on every run, and outputs are sorted anyway.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

/// A multiply-xorshift hasher for small integer keys (FxHash-like, fixed seed).
#[derive(Debug, Default, Clone, Copy)]
pub struct KeyHasher(u64);

impl Hasher for KeyHasher {
    fn finish(&self) -> u64 {
        let mut z = self.0;
        z = (z ^ (z >> 31)).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        z ^ (z >> 29)
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(u64::from(b));
        }
    }
    fn write_u64(&mut self, i: u64) {
        self.0 = (self.0.rotate_left(5) ^ i).wrapping_mul(0x517C_C1B7_2722_0A95);
    }
    fn write_i64(&mut self, i: i64) {
        self.write_u64(i as u64);
    }
}

/// A hash map keyed by grid cells.
pub type KeyMap<K, V> = HashMap<K, V, BuildHasherDefault<KeyHasher>>;

/// A new empty [`KeyMap`] with room for `n` entries.
pub fn key_map<K, V>(n: usize) -> KeyMap<K, V> {
    HashMap::with_capacity_and_hasher(n, BuildHasherDefault::default())
}

/// The cell index `⌊(v − origin) / step⌋` as i64, saturating for non-finite or absurd values
/// (a cloud that far out is rejected before it gets here).
#[inline]
pub fn cell(v: f64, origin: f64, step: f64) -> i64 {
    floor_i64((v - origin) / step)
}

/// `x.floor() as i64`, without the libm `floor` call the x86-64 baseline target makes
/// (no SSE4.1 `roundsd`; it was ~4 % of a pair's time, once per coordinate of every
/// point). Truncate, then step down where that rounded up; the same result for every
/// input, NaN (→ 0) and saturation included.
#[inline]
pub fn floor_i64(x: f64) -> i64 {
    let t = x as i64;
    t.saturating_sub(i64::from(x < t as f64))
}

/// `x.round()` (half away from zero), without the libm `round` call of the x86-64
/// baseline target: the truncation and the fraction it leaves are exact, so the result is
/// the same for every input except the sign of a zero result (`-0.3` gives `+0`), which
/// no caller can see after `as i64` or a comparison.
#[inline]
pub fn round_f64(x: f64) -> f64 {
    // NaN, infinities and anything at or beyond 2⁵² are integral (or NaN) already.
    if x.is_nan() || x.abs() >= 4_503_599_627_370_496.0 {
        return x;
    }
    let t = x as i64 as f64;
    let f = x - t;
    if f >= 0.5 {
        t + 1.0
    } else if f <= -0.5 {
        t - 1.0
    } else {
        t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floor_i64_equals_floor_as_i64_everywhere() {
        let mut v = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            -1.0 - f64::EPSILON,
            3.0 - 4.0 * f64::EPSILON,
            -3.0 + 4.0 * f64::EPSILON,
            4.5e15,
            -4.5e15 - 0.5,
            9.3e18,
            -9.3e18,
            i64::MIN as f64,
            1e300,
            -1e300,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
        ];
        // And a sweep of fractions around integers.
        let mut rng = crate::pipeline::rng::SplitMix64::new(0x2545_F491_4F6C_DD1D);
        for _ in 0..10_000 {
            v.push((rng.next_u64() as i64 as f64) * 1e-12);
        }
        for x in v {
            assert_eq!(floor_i64(x), x.floor() as i64, "{x:e}");
        }
    }

    #[test]
    fn round_f64_equals_round_everywhere() {
        let mut v = vec![
            0.5,
            -0.5,
            1.5,
            -1.5,
            2.5,
            0.49999999999999994,
            -0.49999999999999994,
            4_503_599_627_370_495.5,
            -4_503_599_627_370_495.5,
            4_503_599_627_370_496.0,
            9.3e18,
            1e300,
            -1e300,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::MIN_POSITIVE,
        ];
        let mut rng = crate::pipeline::rng::SplitMix64::new(0x9E37_79B9_7F4A_7C15);
        for _ in 0..20_000 {
            let s = rng.next_u64();
            v.push((s as i64 as f64) * 1e-15);
            v.push(f64::from((s >> 40) as u32) * 0.5 - 4e6);
        }
        for x in v {
            let (r, want) = (round_f64(x), x.round());
            // Equal as numbers (a zero's sign aside), and the same integer.
            assert!(r == want, "{x:e}: {r:e} vs {want:e}");
            assert_eq!(r as i64, want as i64, "{x:e}");
        }
        assert!(round_f64(f64::NAN).is_nan());
    }

    #[test]
    fn cells_far_from_the_origin_do_not_wrap() {
        // 3 mm cells 5 000 km out: index 1.67e9 fits i32 barely; 50 000 km does not.
        let far = 5.0e7;
        let i = cell(far, 0.0, 0.003);
        assert_eq!(i, (far / 0.003).floor() as i64);
        assert!(i > i64::from(i32::MAX));
        assert_eq!(cell(far + 0.003, 0.0, 0.003) - i, 1);
        assert_eq!(cell(-far, 0.0, 0.003), -(far / 0.003).ceil() as i64);
        let mut m: KeyMap<(i64, i64), u32> = key_map(4);
        m.insert((i, -i), 1);
        m.insert((i + 1, -i), 2);
        assert_eq!(m[&(i, -i)], 1);
        assert_eq!(m[&(i + 1, -i)], 2);
    }
}
