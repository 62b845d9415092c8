//! SplitMix64 (Steele, Lea, Flood 2014), the designer's one pseudo-random generator.
//!
//! Uses: nothing of this crate. Used by: `generate` (random microgrids),
//! `synthesis::certified` (restart points).
//!
//! State `s ← s + 0x9E3779B97F4A7C15 (mod 2⁶⁴)`, output
//! `z = s; z = (z ⊕ z≫30)·0xBF58476D1CE4E5B9; z = (z ⊕ z≫27)·0x94D049BB133111EB; z ⊕ z≫31`.
//! Written out here so that the same seed gives the same numbers on every machine and with
//! every version of every dependency.

/// The generator and its 64-bit state.
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator whose state is `seed`.
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1) with 53 random bits.
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The first outputs for seed 0 of the published reference implementation
    /// (Vigna's `splitmix64.c`).
    #[test]
    fn matches_the_reference_sequence() {
        let mut r = SplitMix64::new(0);
        assert_eq!(r.next_u64(), 0xE220_A839_7B1D_CDAF);
        assert_eq!(r.next_u64(), 0x6E78_9E6A_A1B9_65F4);
        assert_eq!(r.next_u64(), 0x06C4_5D18_8009_454F);
        let u = SplitMix64::new(0).unit();
        assert_eq!(u, (0xE220_A839_7B1D_CDAF_u64 >> 11) as f64 / 2f64.powi(53));
    }
}
