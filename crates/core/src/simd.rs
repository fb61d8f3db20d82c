//! Runtime dispatch to AVX2 for the auto-vectorised kernels.
//!
//! The default x86-64 target has only SSE2, so the compiler vectorises the row kernels four
//! floats wide. A kernel written with [`avx2_kernel!`](crate::avx2_kernel) is compiled twice,
//! as it is and for AVX2 (eight wide), and runs the AVX2 copy where the CPU has it. The body
//! is the same source either way, with the same operations in the same order on each element
//! (Rust never fuses a multiplication and an addition on its own), so the same values bit for
//! bit; the kernels' tests compare them against their plain versions on whichever path the
//! test machine takes.
//!
//! Call such a kernel inside a rayon task (per row or per chunk): code that the kernel calls
//! is compiled for AVX2 only where it is inlined into it (`#[inline(always)]` helpers and
//! nested functions; a closure is compiled apart unless the compiler inlines it).
//!
//! Wider is not always faster: each kernel was timed both ways (one thread, alternating;
//! docs/performance.md#kernels). TV's rows, the focus measure's, the resampler's, the lane
//! fit and the luma sums gained; the pyramid's halving gained nothing, so it stays as it is.
//! The aperture fold and the curve tracker's step got slower: the compiler made their
//! selects masked stores (`vmaskmovps`, `vpmaskmovd`), which are slow on AMD's cores. Both
//! now have intrinsics of their own (`fusion::fold_lanes_avx2`,
//! `peak::step_lanes_half2_avx2`), whose maxima are `vmaxps` and whose other selects blend a
//! value the compiler cannot see through (an empty `asm!`). A kernel's AVX2 copy should be
//! checked for masked stores (`objdump -d`); bit operations alone do not always avoid them.
//!
//! Public because [`avx2_kernel!`](crate::avx2_kernel) is exported (the CLI writes its
//! output kernels with it) and its expansion calls [`has_avx2`]; [`value_bits`] is for the
//! tests that compare the two copies. The intrinsics helpers are the crate's own.

#[cfg(test)]
thread_local! {
    /// Set by [`plain`]: kernels on this thread take their baseline copy.
    static PLAIN: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Runs `f` with every kernel it calls on this thread, and in a pool of one thread its
/// rayon tasks, taking the baseline (SSE2) copy: for tests that compare the two copies.
#[cfg(test)]
pub fn plain<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("a one-thread pool");
    pool.install(|| {
        PLAIN.with(|p| p.set(true));
        let r = f();
        PLAIN.with(|p| p.set(false));
        r
    })
}

/// Whether this CPU has AVX2 (the detection is cached by the standard library).
#[inline]
pub fn has_avx2() -> bool {
    #[cfg(test)]
    if PLAIN.with(|p| p.get()) {
        return false;
    }
    #[cfg(target_arch = "x86_64")]
    {
        is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// A comparison's eight 32-bit lane masks as eight 16-bit ones, in order (packing works per
/// 128-bit half, so the halves' results are brought together after). For intrinsics kernels
/// that select u16 or byte lanes on an f32 comparison.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
pub(crate) unsafe fn mask_to_i16(m: std::arch::x86_64::__m256) -> std::arch::x86_64::__m128i {
    use std::arch::x86_64::*;
    let p = _mm256_packs_epi32(_mm256_castps_si256(m), _mm256_castps_si256(m));
    _mm256_castsi256_si128(_mm256_permute4x64_epi64::<0b1000>(p))
}

/// `v` through an empty `asm!`: the compiler no longer knows the value, so a blend of it with
/// another that is stored back where it was loaded stays a blend and a store. (Seeing the
/// blend's other side is the loaded value, it would make a masked store of it, slow on AMD's
/// cores; see the module doc.)
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
pub(crate) unsafe fn opaque(v: std::arch::x86_64::__m256) -> std::arch::x86_64::__m256 {
    let mut v = v;
    std::arch::asm!("/* {0} */", inout(ymm_reg) v, options(pure, nomem, nostack, preserves_flags));
    v
}

/// The bits of `v`, every NaN as the same one: Rust leaves the sign and payload of a NaN
/// result unspecified, and the compiler's two copies of a kernel may differ there, so tests
/// of "the same values bit for bit" compare these.
pub fn value_bits(v: f32) -> u32 {
    if v.is_nan() {
        f32::NAN.to_bits()
    } else {
        v.to_bits()
    }
}

/// `avx2_kernel! { fn name(arg: Type, ...) -> Ret { body } }`: a function whose body is
/// compiled both as it is and for AVX2, and which runs the AVX2 copy where the CPU has it
/// (see the module doc). Generic parameters go in brackets, `fn name[const N: usize](...)`,
/// and must follow from the arguments' types. Arguments are plain identifiers (rebind them
/// `mut` in the body).
#[macro_export]
macro_rules! avx2_kernel {
    (
        $(#[$meta:meta])*
        $vis:vis fn $name:ident $([$($gen:tt)*])? ( $($arg:ident : $ty:ty),* $(,)? )
        $(-> $ret:ty)? $body:block
    ) => {
        $(#[$meta])*
        $vis fn $name $(<$($gen)*>)? ( $($arg: $ty),* ) $(-> $ret)? {
            #[inline(always)]
            #[allow(clippy::too_many_arguments)]
            fn body $(<$($gen)*>)? ( $($arg: $ty),* ) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            if $crate::simd::has_avx2() {
                #[target_feature(enable = "avx2")]
                #[allow(clippy::too_many_arguments)]
                unsafe fn avx2 $(<$($gen)*>)? ( $($arg: $ty),* ) $(-> $ret)? {
                    body($($arg),*)
                }
                // SAFETY: the CPU has AVX2 (checked just above).
                return unsafe { avx2($($arg),*) };
            }
            body($($arg),*)
        }
    };
}

#[cfg(test)]
mod tests {
    crate::avx2_kernel! {
        /// A reduction in eight lanes and a scaling, as the kernels do.
        fn scaled_sum(v: &mut [f32], k: f32) -> f32 {
            let mut lanes = [0f32; 8];
            for c in v.chunks_exact_mut(8) {
                for l in 0..8 {
                    c[l] *= k;
                    lanes[l] += c[l];
                }
            }
            lanes.iter().sum()
        }
    }

    #[test]
    fn plain_runs_the_baseline_copy_on_its_thread_only() {
        assert!(!super::plain(super::has_avx2));
        #[cfg(target_arch = "x86_64")]
        assert_eq!(super::has_avx2(), is_x86_feature_detected!("avx2"));
    }

    #[test]
    fn a_kernel_gives_the_values_of_its_plain_body() {
        let mut v: Vec<f32> = (0..800).map(|i| (i as f32 * 0.37).sin()).collect();
        let mut w = v.clone();
        let s = scaled_sum(&mut v, 1.7);
        let t = super::plain(|| scaled_sum(&mut w, 1.7));
        assert_eq!(s.to_bits(), t.to_bits());
        assert_eq!(v, w);
    }
}
