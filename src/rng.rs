//! One seeded PRNG for everything that must be reproducible from a seed (synthetic scenes,
//! custom dictionaries).

/// SplitMix64 (Steele, Lea, Flood 2014): a tiny, fast, well-mixed PRNG whose stream is fixed forever (unlike `rand`'s,
/// which may change between versions), so a seed names the same scene in every build.
#[derive(Clone, Debug)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.f64()
    }
    /// Uniform integer in [0, n) (n > 0; returns 0 for n == 0).
    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            return 0;
        }
        ((self.next_u64() as u128 * n as u128) >> 64) as usize
    }
    /// Uniform in 0..n (n > 0) by rejection, so there is no modulo bias; a different stream
    /// from [`SplitMix64::below`] (custom dictionaries were generated with this one).
    pub fn below_unbiased(&mut self, n: u64) -> u64 {
        let zone = u64::MAX - (u64::MAX % n);
        loop {
            let v = self.next_u64();
            if v < zone {
                return v % n;
            }
        }
    }
    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.f64();
        let u2 = self.f64();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
    /// A seed for a sub-stream (scene k of a run, the noise of a scene, ...).
    pub fn derive(seed: u64, k: u64) -> u64 {
        SplitMix64::new(seed ^ k.wrapping_mul(0xD1B5_4A32_D192_ED03)).next_u64()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_reference_values_and_samplers_stay_in_range() {
        // First outputs of splitmix64 seeded with 0 (from the reference C implementation).
        let mut r = SplitMix64::new(0);
        assert_eq!(r.next_u64(), 0xE220_A839_7B1D_CDAF);
        assert_eq!(r.next_u64(), 0x6E78_9E6A_A1B9_65F4);
        for n in [1u64, 2, 3, 7, 1000] {
            assert!((0..200).all(|_| r.below_unbiased(n) < n));
            assert!((0..200).all(|_| r.below(n as usize) < n as usize));
        }
    }
}
