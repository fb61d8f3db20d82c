//! The unit tests' reproducible pseudo-random numbers (Knuth's MMIX LCG), one definition.

/// `Lcg(seed).next()`: the state advanced, then its top 24 bits as a value in [0, 1).
pub struct Lcg(pub u64);

impl Lcg {
    #[allow(clippy::should_implement_trait)]
    pub fn next(&mut self) -> f32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }
}
