//! Deterministic randomness for the synthetic camera: a SplitMix64 generator for set-up
//! (background texture, distractors) and counter-based Gaussian sensor noise for frames.
//!
//! **Sensor noise is counter-based**: the noise of byte `i` of the frame stamped `t_ns` is
//! `table[mix64(key(seed, t_ns) + ⌊i/4⌋·γ) >> 16·(i mod 4)]`, where `mix64` is the
//! SplitMix64 output function, `γ` its odd increment and `table` holds `round(σ·Φ⁻¹(p))` at
//! the 65 536 mid-quantiles `p = (k + ½)/65 536`. So one 64-bit hash gives four samples,
//! every byte's noise can be recomputed on its own (the marker pass redraws a few pixels
//! without storing the noise), and a frame is a pure function of seed and stamp. The
//! table's tails are cut at ±4.3 σ; rounding to integer grey levels adds the usual 1/12
//! to the variance, so an unclipped flat region has a sample std of `√(σ² + 1/12)`.

/// SplitMix64's increment (the golden ratio in 64-bit fixed point).
const GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// SplitMix64's output function: a bijective 64-bit mixer.
#[inline]
pub(crate) fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// FNV-1a of a string: a stable (Rust-version independent) hash of the camera name, so
/// that cameras sharing a seed still get different noise and texture.
pub(crate) fn fnv1a64(s: &str) -> u64 {
    let mut h: u64 = 0xCBF2_9CE4_8422_2325;
    for b in s.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01B3);
    }
    h
}

/// The SplitMix64 generator (Steele, Lea & Flood 2014): tiny, fast, seedable, good enough
/// for scene set-up. Not for cryptography.
#[derive(Debug, Clone)]
pub(crate) struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    /// A generator seeded with `seed`.
    pub(crate) fn new(seed: u64) -> Self {
        SplitMix64 { state: seed }
    }

    /// The next 64 random bits.
    #[inline]
    pub(crate) fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GAMMA);
        mix64(self.state)
    }

    /// Uniform in `[0, 1)` with 53 random bits.
    #[inline]
    pub(crate) fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in `[lo, hi)`.
    #[inline]
    pub(crate) fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next_f64()
    }
}

/// Number of entries in the Gaussian table (16 index bits per sample).
const TABLE_LEN: usize = 1 << 16;

/// Counter-based Gaussian sensor noise (see the module docs).
#[derive(Debug, Clone)]
pub(crate) struct GaussianNoise {
    table: Box<[i16; TABLE_LEN]>,
    seed: u64,
    enabled: bool,
}

impl GaussianNoise {
    /// Noise with standard deviation `sigma` grey levels (`0 ≤ sigma ≤` the validated
    /// maximum), keyed by `seed`.
    pub(crate) fn new(sigma: f64, seed: u64) -> Self {
        let mut table = Box::new([0i16; TABLE_LEN]);
        for (k, entry) in table.iter_mut().enumerate() {
            let p = (k as f64 + 0.5) / TABLE_LEN as f64;
            *entry = (sigma * inverse_normal_cdf(p)).round() as i16;
        }
        GaussianNoise {
            table,
            seed,
            enabled: sigma > 0.0,
        }
    }

    /// The key of the frame stamped `t_ns`.
    #[inline]
    pub(crate) fn frame_key(&self, t_ns: u64) -> u64 {
        mix64(self.seed ^ mix64(t_ns.wrapping_add(GAMMA)))
    }

    /// The noise of byte `i` of the frame with key `key`, in grey levels.
    #[inline]
    pub(crate) fn at(&self, key: u64, i: usize) -> i32 {
        if !self.enabled {
            return 0;
        }
        let h = mix64(key.wrapping_add(((i >> 2) as u64).wrapping_mul(GAMMA)));
        i32::from(self.table[usize::from((h >> (16 * (i & 3))) as u16)])
    }

    /// Writes `clip(background + noise)` for every byte of the frame (`out` and
    /// `background` have the same length).
    pub(crate) fn apply(&self, key: u64, background: &[u8], out: &mut [u8]) {
        if !self.enabled {
            out.copy_from_slice(background);
            return;
        }
        let mut out_chunks = out.chunks_exact_mut(4);
        let mut bg_chunks = background.chunks_exact(4);
        for (block, (o, b)) in (&mut out_chunks).zip(&mut bg_chunks).enumerate() {
            let h = mix64(key.wrapping_add((block as u64).wrapping_mul(GAMMA)));
            for (j, (o, &b)) in o.iter_mut().zip(b).enumerate() {
                let z = i32::from(self.table[usize::from((h >> (16 * j)) as u16)]);
                *o = (i32::from(b) + z).clamp(0, 255) as u8;
            }
        }
        let base = background.len() - bg_chunks.remainder().len();
        for (j, (o, &b)) in out_chunks
            .into_remainder()
            .iter_mut()
            .zip(bg_chunks.remainder())
            .enumerate()
        {
            *o = (i32::from(b) + self.at(key, base + j)).clamp(0, 255) as u8;
        }
    }
}

/// The standard normal quantile function Φ⁻¹(p), `0 < p < 1` (Acklam's rational
/// approximation, relative error below 1.2·10⁻⁹: far below one grey level).
pub(crate) fn inverse_normal_cdf(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    const P_LOW: f64 = 0.02425;
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < P_LOW {
        tail((-2.0 * p.ln()).sqrt())
    } else if p <= 1.0 - P_LOW {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_are_hand_checkable() {
        assert!(inverse_normal_cdf(0.5).abs() < 1e-12);
        assert!((inverse_normal_cdf(0.975) - 1.959_963_985).abs() < 1e-8);
        assert!((inverse_normal_cdf(0.001) + 3.090_232_306).abs() < 1e-8);
    }

    #[test]
    fn apply_matches_at_for_every_byte() {
        let noise = GaussianNoise::new(3.0, 42);
        let key = noise.frame_key(123_456_789);
        let bg = vec![100u8; 4099];
        let mut out = vec![0u8; bg.len()];
        noise.apply(key, &bg, &mut out);
        for (i, &o) in out.iter().enumerate() {
            assert_eq!(i32::from(o), 100 + noise.at(key, i), "byte {i}");
        }
    }
}
