//! The project's one random generator, SplitMix64 (Steele, Lea & Flood 2014): one 64-bit
//! state, full period, deterministic on every platform and independent of any crate's
//! version, so a seed gives the same packing and the same bootstrap everywhere.
//!
//! ```text
//!   state ← state + γ (γ = 0x9E37_79B9_7F4A_7C15),   output = mix64(state)
//! ```

/// The golden-ratio increment of SplitMix64.
const GOLDEN_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// SplitMix64: one 64-bit state, full period, good enough for resampling indices.
#[derive(Clone, Debug)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    /// The generator whose state starts at `seed`.
    pub fn new(seed: u64) -> Self {
        SplitMix64 { state: seed }
    }

    /// The generator of the beds: the state starts at `seed` XOR the golden-ratio increment,
    /// so that seed 0 does not start at state 0 (and every bed ever settled keeps its grains).
    pub fn salted(seed: u64) -> Self {
        SplitMix64::new(seed ^ GOLDEN_GAMMA)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GOLDEN_GAMMA);
        mix64(self.state)
    }

    /// Uniform in [0, 1) with 53 random bits.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform integer in [0, n); 0 when n = 0. The modulo bias (< n / 2⁶⁴) is negligible.
    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next_u64() % n as u64) as usize
        }
    }

    /// Standard normal deviate (Box–Muller), for synthetic test data.
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.next_f64(); // (0, 1]
        let u2 = self.next_f64();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

/// The SplitMix64 output function (a bijective 64-bit mixer).
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_reference_sequence_and_the_beds_salt() {
        // SplitMix64's published first output for seed 0
        assert_eq!(SplitMix64::new(0).next_u64(), 0xE220_A839_7B1D_CDAF);
        let (mut a, mut b) = (SplitMix64::salted(5), SplitMix64::new(5 ^ GOLDEN_GAMMA));
        assert!((0..100).all(|_| a.next_u64() == b.next_u64()));
        let mut r = SplitMix64::new(3);
        assert!((0..1000).all(|_| r.below(7) < 7) && r.below(0) == 0);
    }
}
