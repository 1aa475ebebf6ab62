//! The seeded test RNG: one type, three generators (the ones the tests were tuned with),
//! the same samplers on top.
//!
//! Std and nalgebra only, so that triangulate's unit tests can use it too (see the crate
//! docs).

use nalgebra::{Point3, Quaternion, Rotation3, UnitQuaternion, Vector3};

/// Which recurrence drives an [`Rng`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Generator {
    /// Marsaglia's xorshift64 (13, 7, 17); the output is the state.
    XorShift64,
    /// Vigna's xorshift64* (12, 25, 27, then × 0x2545F4914F6CDD1D).
    XorShift64Star,
    /// Knuth's MMIX linear congruential generator; the output is the state.
    Lcg,
}

/// A deterministic random stream for tests: a seed gives the same sequence on every
/// platform and run. Not for production (simulated sensors and RANSAC have their own).
///
/// Every sampler is built on [`Rng::next_u64`] the same way for each generator, so a test
/// keeps its stream by keeping its constructor and seed. The xorshift generators need a
/// non-zero seed (0 stays 0 for ever); the seed is used as given, not remapped.
#[derive(Debug, Clone)]
pub struct Rng {
    state: u64,
    generator: Generator,
}

impl Rng {
    /// xorshift64 (13, 7, 17) from `seed` (non-zero).
    pub fn xorshift64(seed: u64) -> Self {
        Self {
            state: seed,
            generator: Generator::XorShift64,
        }
    }

    /// xorshift64* (Vigna 2016) from `seed` (non-zero).
    pub fn xorshift64_star(seed: u64) -> Self {
        Self {
            state: seed,
            generator: Generator::XorShift64Star,
        }
    }

    /// The MMIX LCG (`s ← 6364136223846793005·s + 1442695040888963407`) from `seed`.
    pub fn lcg(seed: u64) -> Self {
        Self {
            state: seed,
            generator: Generator::Lcg,
        }
    }

    /// The next 64 bits.
    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.state;
        match self.generator {
            Generator::XorShift64 => {
                *s ^= *s << 13;
                *s ^= *s >> 7;
                *s ^= *s << 17;
                *s
            }
            Generator::XorShift64Star => {
                *s ^= *s >> 12;
                *s ^= *s << 25;
                *s ^= *s >> 27;
                s.wrapping_mul(0x2545_F491_4F6C_DD1D)
            }
            Generator::Lcg => {
                *s = s
                    .wrapping_mul(6_364_136_223_846_793_005)
                    .wrapping_add(1_442_695_040_888_963_407);
                *s
            }
        }
    }

    /// Uniform in `[0, 1)`: the top 53 bits of [`Rng::next_u64`].
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in `[lo, hi)`: `lo + (hi − lo)·u`.
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Uniform in `[−half, half)`: `half·(2u − 1)`.
    pub fn symmetric(&mut self, half: f64) -> f64 {
        half * (2.0 * self.uniform() - 1.0)
    }

    /// Uniform in `0..n` (from the high bits, so fine for the LCG too; 0 when `n == 0`).
    pub fn below(&mut self, n: usize) -> usize {
        ((self.uniform() * n as f64) as usize).min(n.saturating_sub(1))
    }

    /// A unit Gaussian sample (Box–Muller, cosine branch; two uniforms per sample).
    pub fn gauss(&mut self) -> f64 {
        let (a, b) = (self.uniform().max(1e-300), self.uniform());
        (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
    }

    /// A Gaussian sample of mean `mean` and standard deviation `sigma`.
    pub fn normal(&mut self, mean: f64, sigma: f64) -> f64 {
        mean + sigma * self.gauss()
    }

    /// Three independent Gaussian samples (x, y, z in turn) of standard deviation `sigma`.
    pub fn gauss_vector3(&mut self, sigma: f64) -> Vector3<f64> {
        Vector3::new(self.gauss(), self.gauss(), self.gauss()) * sigma
    }

    /// A uniformly distributed unit vector (a normalised Gaussian triple).
    pub fn unit_vector(&mut self) -> Vector3<f64> {
        loop {
            let v = Vector3::new(self.gauss(), self.gauss(), self.gauss());
            if v.norm() > 1e-6 {
                return v.normalize();
            }
        }
    }

    /// A rotation uniform on SO(3): a normalised Gaussian quaternion (w, i, j, k in turn).
    pub fn rotation(&mut self) -> Rotation3<f64> {
        let q = Quaternion::new(self.gauss(), self.gauss(), self.gauss(), self.gauss());
        UnitQuaternion::from_quaternion(q).to_rotation_matrix()
    }

    /// A point uniform in the cube `[−half, half)³` (x, y, z in turn).
    pub fn point_in_cube(&mut self, half: f64) -> Point3<f64> {
        Point3::new(
            self.symmetric(half),
            self.symmetric(half),
            self.symmetric(half),
        )
    }

    /// Fisher–Yates shuffle of `v` in place.
    pub fn shuffle<T>(&mut self, v: &mut [T]) {
        for i in (1..v.len()).rev() {
            let j = self.below(i + 1);
            v.swap(i, j);
        }
    }
}
