//! Runtime selection of AVX-512 or AVX2 builds of hot loops, shared by the blob filters here
//! and the renderer of `imsl-sim`.
//!
//! [`dispatch!`] defines a function that calls its portable body compiled with AVX-512F or AVX2
//! enabled when the CPU has them. The bodies apply the same IEEE operations to every element
//! whatever the vector width (no fused multiply-add: Rust never contracts `a * b + c`), so the
//! results are bit-identical on every CPU.

/// `dispatch!(vis fn name / body(args))`: `name(args)` runs `body(args)` with the best
/// instruction set available; `body` should be `#[inline(always)]`. Used through
/// [`crate::simd::dispatch`]; the exported name is an implementation detail.
#[doc(hidden)]
#[macro_export]
macro_rules! __simd_dispatch {
    ($(#[$meta:meta])* $vis:vis fn $name:ident / $body:ident ( $($arg:ident : $ty:ty),* $(,)? )) => {
        $(#[$meta])*
        $vis fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f")]
                fn avx512($($arg: $ty),*) {
                    $body($($arg),*)
                }
                #[target_feature(enable = "avx2")]
                fn avx2($($arg: $ty),*) {
                    $body($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the CPU supports AVX-512F, checked just above.
                    return unsafe { avx512($($arg),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: the CPU supports AVX2, checked just above.
                    return unsafe { avx2($($arg),*) };
                }
            }
            $body($($arg),*)
        }
    };
}

#[doc(inline)]
pub use crate::__simd_dispatch as dispatch;
