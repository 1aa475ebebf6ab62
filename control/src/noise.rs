//! Seeded Gaussian noise for simulated sensors and disturbances.
//!
//! A xorshift generator (`rand_xorshift`, a fixed, documented algorithm) with the
//! Box–Muller transform: the same seed gives the same sequence on every platform and
//! every run, which the determinism tests rely on.

use nalgebra::Vector3;
use rand::{RngExt, SeedableRng};
use rand_xorshift::XorShiftRng;

/// Standard-normal sample source.
#[derive(Debug, Clone)]
pub struct GaussianNoise {
    rng: XorShiftRng,
    spare: Option<f64>,
}

impl GaussianNoise {
    /// A generator seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        Self {
            rng: XorShiftRng::seed_from_u64(seed),
            spare: None,
        }
    }

    /// A uniform sample in `[0, 1)`.
    pub fn uniform(&mut self) -> f64 {
        self.rng.random::<f64>()
    }

    /// A zero-mean sample with standard deviation `sigma`.
    pub fn sample(&mut self, sigma: f64) -> f64 {
        if let Some(z) = self.spare.take() {
            return sigma * z;
        }
        // Box–Muller; u1 in (0, 1] so the log is finite.
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (std::f64::consts::TAU * u2).sin_cos();
        self.spare = Some(r * s);
        sigma * r * c
    }

    /// Three independent samples with standard deviation `sigma`.
    pub fn vector3(&mut self, sigma: f64) -> Vector3<f64> {
        Vector3::new(self.sample(sigma), self.sample(sigma), self.sample(sigma))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_sequence_and_unit_variance() {
        let mut a = GaussianNoise::new(42);
        let mut b = GaussianNoise::new(42);
        let n = 20_000;
        let (mut sum, mut sum2) = (0.0, 0.0);
        for _ in 0..n {
            let x = a.sample(1.0);
            assert_eq!(x.to_bits(), b.sample(1.0).to_bits());
            sum += x;
            sum2 += x * x;
        }
        let mean = sum / f64::from(n);
        let var = sum2 / f64::from(n) - mean * mean;
        assert!(mean.abs() < 0.03, "mean {mean}");
        assert!((var - 1.0).abs() < 0.05, "var {var}");
        let mut c = GaussianNoise::new(43);
        assert_ne!(
            c.sample(1.0).to_bits(),
            GaussianNoise::new(42).sample(1.0).to_bits()
        );
    }
}
