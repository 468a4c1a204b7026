//! A small seeded random number generator: SplitMix64 for seeding, xoshiro256** for streams.
//!
//! The simulator must give identical bytes for a seed whatever the thread count, so every
//! independent piece of the scene (a plant, a frame, a drive) draws from its own stream,
//! derived from the season seed and a tag with [`Rng::fork`]; no stream is shared between
//! rayon tasks.

/// SplitMix64 step (Steele, Lea & Flood 2014): a good 64-bit mixer for seeding.
#[inline]
pub fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A stateless hash of a few integers to 64 bits (for value noise and per-texel detail).
#[inline]
pub fn hash64(a: u64, b: u64, c: u64) -> u64 {
    let mut s = a ^ b.rotate_left(21) ^ c.rotate_left(42);
    splitmix64(&mut s) ^ splitmix64(&mut s).rotate_left(17)
}

/// Uniform in [0, 1) from a hash.
#[inline]
pub fn hash_unit(a: u64, b: u64, c: u64) -> f64 {
    (hash64(a, b, c) >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// xoshiro256** (Blackman & Vigna 2018), seeded through SplitMix64.
#[derive(Debug, Clone)]
pub struct Rng {
    s: [u64; 4],
}

impl Rng {
    /// A generator for `seed`.
    pub fn new(seed: u64) -> Self {
        let mut sm = seed;
        let s = [
            splitmix64(&mut sm),
            splitmix64(&mut sm),
            splitmix64(&mut sm),
            splitmix64(&mut sm),
        ];
        Rng { s }
    }

    /// An independent stream for `(seed, tag)`: the same pair always gives the same stream.
    pub fn fork(seed: u64, tag: &[u64]) -> Self {
        let mut h = seed ^ 0x005E_ED0F_4A07_u64;
        for &t in tag {
            h = hash64(h, t, 0xA5A5_5A5A);
        }
        Rng::new(h)
    }

    /// The next 64 random bits.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        let result = self.s[1].wrapping_mul(5).rotate_left(7).wrapping_mul(9);
        let t = self.s[1] << 17;
        self.s[2] ^= self.s[0];
        self.s[3] ^= self.s[1];
        self.s[1] ^= self.s[2];
        self.s[0] ^= self.s[3];
        self.s[2] ^= t;
        self.s[3] = self.s[3].rotate_left(45);
        result
    }

    /// Uniform in [0, 1).
    #[inline]
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    #[inline]
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    /// Uniform integer in [0, n); `n` must be positive.
    #[inline]
    pub fn below(&mut self, n: usize) -> usize {
        (((self.next_u64() >> 32) * n as u64) >> 32) as usize
    }

    /// Standard normal (Box–Muller; one value per call keeps streams simple).
    #[inline]
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.unit(); // (0, 1]: ln is finite
        let u2 = self.unit();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// Approximately standard normal, cheaply: the Irwin–Hall sum of four 16-bit uniforms
    /// from one draw, scaled to unit variance (tails end at ±3.46 σ). For per-pixel sensor
    /// noise, where Box–Muller's logarithm and cosine would dominate the render time.
    #[inline]
    pub fn normal_fast(&mut self) -> f64 {
        let x = self.next_u64();
        let s = (x & 0xFFFF) + ((x >> 16) & 0xFFFF) + ((x >> 32) & 0xFFFF) + (x >> 48);
        // Mean of the sum 4 · 32767.5, variance 4 · (65536² − 1)/12.
        (s as f64 - 131_070.0) * (3.0f64.sqrt() / 65_536.0)
    }

    /// Normal with mean `mu` and standard deviation `sigma`.
    #[inline]
    pub fn gauss(&mut self, mu: f64, sigma: f64) -> f64 {
        mu + sigma * self.normal()
    }
}

/// 2-D value noise with smooth (quintic) interpolation, in [0, 1), on a lattice of `scale`
/// metres; `layer` selects an independent pattern.
pub fn value_noise(seed: u64, layer: u64, x: f64, y: f64, scale: f64) -> f64 {
    let (fx, fy) = (x / scale, y / scale);
    let (ix, iy) = (fx.floor(), fy.floor());
    let (tx, ty) = (fx - ix, fy - iy);
    let fade = |t: f64| t * t * t * (t * (t * 6.0 - 15.0) + 10.0);
    let (sx, sy) = (fade(tx), fade(ty));
    let (i, j) = (ix as i64 as u64, iy as i64 as u64);
    let key = seed ^ layer.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    let v00 = hash_unit(key, i, j);
    let v10 = hash_unit(key, i.wrapping_add(1), j);
    let v01 = hash_unit(key, i, j.wrapping_add(1));
    let v11 = hash_unit(key, i.wrapping_add(1), j.wrapping_add(1));
    let a = v00 + (v10 - v00) * sx;
    let b = v01 + (v11 - v01) * sx;
    a + (b - a) * sy
}

/// Fractal value noise: `octaves` layers, each half the scale and half the amplitude,
/// normalised to [0, 1).
pub fn fbm(seed: u64, layer: u64, x: f64, y: f64, scale: f64, octaves: u32) -> f64 {
    let (mut sum, mut norm, mut amp, mut s) = (0.0, 0.0, 1.0, scale);
    for o in 0..octaves {
        sum += amp * value_noise(seed, layer * 16 + o as u64, x, y, s);
        norm += amp;
        amp *= 0.5;
        s *= 0.5;
    }
    sum / norm
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_stream_and_forks_differ() {
        let mut a = Rng::new(7);
        let mut b = Rng::new(7);
        for _ in 0..100 {
            assert_eq!(a.next_u64(), b.next_u64());
        }
        let x = Rng::fork(7, &[1, 2]).next_u64();
        let y = Rng::fork(7, &[2, 1]).next_u64();
        assert_ne!(x, y);
        assert_eq!(x, Rng::fork(7, &[1, 2]).next_u64());
    }

    #[test]
    fn moments_of_uniform_and_normal() {
        let mut r = Rng::new(42);
        let n = 200_000;
        let (mut su, mut sn, mut sn2) = (0.0, 0.0, 0.0);
        for _ in 0..n {
            su += r.unit();
            let z = r.normal();
            sn += z;
            sn2 += z * z;
        }
        let n = n as f64;
        // Standard errors: uniform mean 0.29/√n ≈ 6.5e-4, normal mean 2.2e-3, variance 3.2e-3.
        assert!((su / n - 0.5).abs() < 4e-3, "uniform mean {}", su / n);
        assert!((sn / n).abs() < 1.2e-2, "normal mean {}", sn / n);
        assert!(
            (sn2 / n - 1.0).abs() < 1.6e-2,
            "normal variance {}",
            sn2 / n
        );
    }

    #[test]
    fn fast_normal_has_unit_moments() {
        let mut r = Rng::new(8);
        let n = 200_000;
        let (mut s, mut s2) = (0.0, 0.0);
        for _ in 0..n {
            let z = r.normal_fast();
            s += z;
            s2 += z * z;
        }
        let n = n as f64;
        assert!((s / n).abs() < 1.2e-2, "mean {}", s / n);
        assert!((s2 / n - 1.0).abs() < 1.6e-2, "variance {}", s2 / n);
    }

    #[test]
    fn below_stays_in_range_and_covers_it() {
        let mut r = Rng::new(3);
        let mut seen = [0usize; 5];
        for _ in 0..5000 {
            seen[r.below(5)] += 1;
        }
        assert!(seen.iter().all(|&c| c > 800), "{seen:?}");
    }

    #[test]
    fn value_noise_is_continuous_and_bounded() {
        for k in 0..1000 {
            let x = k as f64 * 0.0137 - 3.0;
            let v = fbm(9, 1, x, 0.5 * x, 0.05, 3);
            assert!((0.0..1.0).contains(&v));
            let w = fbm(9, 1, x + 1e-6, 0.5 * x, 0.05, 3);
            assert!((v - w).abs() < 1e-3);
        }
    }
}
