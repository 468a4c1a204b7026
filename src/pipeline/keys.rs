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
    ((v - origin) / step).floor() as i64
}

#[cfg(test)]
mod tests {
    use super::*;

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
