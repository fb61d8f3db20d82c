//! Property test: any valid stack (random size, focus steps, apertures and pixel data,
//! including flat and saturated frames) gives finite maps of the right size from both
//! methods, with a credibility that is finite and non-negative.

use dualbracket_core::testing::TestStack;
use dualbracket_core::{estimate_depth, DepthParams, NoProgress};
use proptest::prelude::*;

/// A stack of random frames (seeded): noise, flat, saturated or black by `kind`.
fn random(
    (w, h, n, m): (usize, usize, usize, usize),
    seed: u64,
    kind: u8,
) -> TestStack<impl Fn(usize, usize) -> Vec<f32> + Sync> {
    TestStack::new(w, h, n, m, move |k, a| {
        let mut s = seed ^ ((k as u64) << 32) ^ ((a as u64) << 48);
        (0..w * h)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let r = (s >> 40) as f32 / (1u64 << 24) as f32;
                match kind {
                    0 => r,   // noise
                    1 => 0.5, // flat
                    2 => {
                        if r > 0.5 {
                            1.0
                        } else {
                            0.0
                        }
                    } // saturated
                    _ => 0.0, // black
                }
            })
            .collect()
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn outputs_are_finite_and_sized(w in 2usize..40, h in 2usize..30, n in 2usize..7, m in 1usize..4, seed in any::<u64>(), kind in 0u8..4, thesis in any::<bool>()) {
        let src = random((w, h, n, m), seed, kind);
        let params = if thesis { DepthParams::thesis() } else { DepthParams::default() };
        let r = estimate_depth(&src, &params, &NoProgress).unwrap();
        for (name, p) in [("initial", &r.initial), ("inpainted", &r.inpainted), ("final", &r.focus_index), ("credibility", &r.credibility)] {
            prop_assert_eq!((p.width, p.height), (w, h), "{}", name);
            prop_assert!(p.data.iter().all(|v| v.is_finite()), "{} has a non-finite value", name);
        }
        prop_assert!(r.credibility.data.iter().all(|&c| c >= 0.0));
        prop_assert_eq!(r.unreliable.len(), w * h);
        prop_assert_eq!((r.all_in_focus.width, r.all_in_focus.height), (w, h));
        prop_assert_eq!(r.range.len(), w * h);
        prop_assert!(r.range.iter().all(|&c| c <= 2));
        prop_assert_eq!(r.source_frame.len(), w * h);
        prop_assert!(r.source_frame.iter().all(|&f| (f as usize) < n * m));
        prop_assert_eq!(r.samples.values.len(), r.samples.len() * n * m);
        prop_assert!(r.samples.values.iter().all(|v| v.is_finite()));
    }
}
