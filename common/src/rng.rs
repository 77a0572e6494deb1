//! Seeded, per-cycle random streams: the only source of randomness in imsl.
//!
//! Every stage that draws random numbers at cycle `k` builds its generator with
//! [`stream_rng`]`(seed, stream, k)`. A generator is therefore a pure function of the run's seed,
//! the stage and the cycle, so a restarted process reproduces exactly what the process it
//! replaces would have drawn, without saving RNG state.

use rand::SeedableRng;
pub use rand::rngs::ChaCha8Rng;
use rand::{Rng, RngExt};

/// The independent random streams of a run, one per consumer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u64)]
pub enum Stream {
    /// Actuation noise of the simulated actuator.
    Actuator = 1,
    /// Sensor noise and lighting of the simulated camera.
    Camera = 2,
    /// The learner's action sampling.
    Learner = 3,
    /// World construction (distractor layout and similar per-run randomness).
    World = 4,
    /// Monte Carlo estimation of ground truth (evaluation only).
    Truth = 5,
}

/// SplitMix64 finalizer: a bijective 64-bit mixer.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The generator of `stream` at cycle `k` of a run seeded with `seed`.
pub fn stream_rng(seed: u64, stream: Stream, k: u64) -> ChaCha8Rng {
    let s = mix(mix(mix(seed) ^ stream as u64) ^ k);
    ChaCha8Rng::seed_from_u64(s)
}

/// A standard normal draw (Box-Muller), so no distribution crate is needed.
pub fn standard_normal<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    // 1 - u keeps the logarithm's argument in (0, 1].
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    (-2.0 * crate::math::ln(u1)).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a = stream_rng(7, Stream::Camera, 3).next_u64();
        assert_eq!(a, stream_rng(7, Stream::Camera, 3).next_u64());
        assert_ne!(a, stream_rng(7, Stream::Camera, 4).next_u64());
        assert_ne!(a, stream_rng(7, Stream::Actuator, 3).next_u64());
        assert_ne!(a, stream_rng(8, Stream::Camera, 3).next_u64());
    }

    #[test]
    fn standard_normal_has_unit_moments() {
        let mut rng = stream_rng(1, Stream::Truth, 0);
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| standard_normal(&mut rng)).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.02, "variance {var}");
    }
}
