//! Which instruction set the per-frame stages run with.
//!
//! The detector's stages are plain Rust that the compiler vectorises. Built for the x86_64
//! baseline (SSE2), that is 16 bytes per instruction; on a CPU with AVX2 (x86-64-v3: every
//! x86_64 desktop CPU since 2013–2015) the same code compiled for it does twice as much. So each
//! stage's entry point is compiled twice with [`multiversion!`] and picks one at run time
//! (`std::arch::is_x86_feature_detected!`). On aarch64 (the Raspberry Pi) NEON is the baseline
//! and nothing is dispatched.
//!
//! Both versions give the same results, bit for bit: the code has no floating-point
//! contraction (Rust never fuses `a * b + c` on its own) and integer SIMD is exact. This is
//! tested by running the detector with `MARKERLOC_SIMD=baseline`, which forces the baseline
//! version (read once, at the first call).
//!
//! Written by hand rather than with the `multiversion` crate: one `macro_rules!` of a dozen
//! lines over std's `#[target_feature]` does what is needed here, without a proc-macro
//! dependency.

/// True when the x86-64-v3 versions may run: the CPU has AVX2, BMI1/2, FMA, LZCNT and POPCNT,
/// and `MARKERLOC_SIMD` is not `baseline`. Cached after the first call (which reads the
/// environment); afterwards one atomic load.
#[cfg(target_arch = "x86_64")]
pub fn x86_64_v3() -> bool {
    use std::sync::atomic::{AtomicU8, Ordering};
    static STATE: AtomicU8 = AtomicU8::new(0);
    match STATE.load(Ordering::Relaxed) {
        1 => false,
        2 => true,
        _ => {
            let forced_baseline =
                std::env::var_os("MARKERLOC_SIMD").is_some_and(|v| v == "baseline");
            let has = std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("bmi1")
                && std::arch::is_x86_feature_detected!("bmi2")
                && std::arch::is_x86_feature_detected!("fma")
                && std::arch::is_x86_feature_detected!("lzcnt")
                && std::arch::is_x86_feature_detected!("popcnt");
            let on = has && !forced_baseline;
            STATE.store(if on { 2 } else { 1 }, Ordering::Relaxed);
            on
        }
    }
}

/// Name of the instruction set the stages run with (for `bench` output).
pub fn simd_level() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        if x86_64_v3() {
            return "x86-64-v3 (AVX2)";
        }
        "x86-64 (SSE2)"
    }
    #[cfg(target_arch = "aarch64")]
    {
        "aarch64 (NEON)"
    }
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    {
        "baseline"
    }
}

/// `multiversion! { fn name(args) -> Ret { body } }` defines `name`, which runs `body` compiled
/// for x86-64-v3 when [`x86_64_v3`] says so and for the baseline otherwise. Everything `body`
/// calls must be `#[inline(always)]` (or generic and inlined) to be compiled for v3 as well;
/// what is not inlined runs at baseline. No generic parameters (lifetimes may be elided).
macro_rules! multiversion {
    ($(#[$meta:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        $(#[$meta])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            #[allow(clippy::too_many_arguments)]
            fn imp($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2,bmi1,bmi2,fma,lzcnt,popcnt")]
                #[allow(clippy::too_many_arguments)]
                fn v3($($arg: $ty),*) $(-> $ret)? {
                    imp($($arg),*)
                }
                if $crate::cpu::x86_64_v3() {
                    // SAFETY: the CPU has every feature `v3` is compiled for.
                    return unsafe { v3($($arg),*) };
                }
            }
            imp($($arg),*)
        }
    };
}
pub(crate) use multiversion;
