//! How much arithmetic the processor's cores give together: a loop of
//! independent fused multiply-adds (the fused kernels' inner operation), timed on
//! one thread and then on several at once.
//!
//! Two threads that each reach the one-thread rate mean two cores with their own
//! vector units; a combined rate well under twice the one-thread rate means the
//! threads share units (virtual CPUs on the two hyper-threads of one physical
//! core, say), and it bounds the two-thread speed-up of any kernel whose time is
//! arithmetic. `macca bench train` prints it beside the learners' speed-up.

use std::time::Instant;

/// Independent accumulators per thread: more than a fused multiply-add's latency
/// times its issue rate, so that the loop is bound by throughput.
const CHAINS: usize = 12;
/// Lanes of one AVX2 vector of `f32`.
const LANES: usize = 8;

/// The accumulators after `iters` steps of `x ← x · m + c` from `x0` (every lane
/// of every chain), a multiply and an add per step, as the portable kernels.
fn chains_portable(iters: usize, x0: f32, m: f32, c: f32) -> [[f32; LANES]; CHAINS] {
    let mut acc = [[x0; LANES]; CHAINS];
    for _ in 0..iters {
        for chain in acc.iter_mut() {
            for x in chain.iter_mut() {
                *x = *x * m + c;
            }
        }
    }
    acc
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn chains_avx2(iters: usize, x0: f32, m: f32, c: f32) -> [[f32; LANES]; CHAINS] {
    use std::arch::x86_64::*;
    let (vm, vc) = (_mm256_set1_ps(m), _mm256_set1_ps(c));
    let mut acc = [_mm256_set1_ps(x0); CHAINS];
    for _ in 0..iters {
        for a in acc.iter_mut() {
            *a = _mm256_fmadd_ps(*a, vm, vc);
        }
    }
    let mut out = [[0f32; LANES]; CHAINS];
    for (o, a) in out.iter_mut().zip(acc) {
        _mm256_storeu_ps(o.as_mut_ptr(), a);
    }
    out
}

/// Whether this processor runs the vector loop (AVX2 and FMA: the fused kernels'
/// AVX2 path); otherwise the probe times the portable loop, which the compiler
/// vectorises for its baseline.
pub fn vector_loop() -> bool {
    crate::fused::KernelPath::Avx2.available()
}

/// [`chains_portable`] on the vector loop where the processor has one.
fn chains(iters: usize, x0: f32, m: f32, c: f32) -> [[f32; LANES]; CHAINS] {
    #[cfg(target_arch = "x86_64")]
    if vector_loop() {
        // SAFETY: the processor has AVX2 and FMA (checked just above).
        return unsafe { chains_avx2(iters, x0, m, c) };
    }
    chains_portable(iters, x0, m, c)
}

/// Floating-point operations of `iters` steps (a multiply and an add per lane).
fn flops(iters: usize) -> f64 {
    (2 * CHAINS * LANES * iters) as f64
}

/// The combined rate, in GFLOP/s, of `threads` threads each running `iters`
/// steps at the same time (the slowest thread's time).
pub fn gflops(threads: usize, iters: usize) -> f64 {
    let threads = threads.max(1);
    let start = Instant::now();
    let sink: f32 = std::thread::scope(|s| {
        let hs: Vec<_> = (0..threads)
            .map(|k| s.spawn(move || std::hint::black_box(chains(iters, 1.0 + k as f32, 0.999_999, 1e-6))[0][0]))
            .collect();
        hs.into_iter().map(|h| h.join().expect("probe thread")).sum()
    });
    let secs = start.elapsed().as_secs_f64();
    // The accumulators stay finite: x → 1 under x · 0.999999 + 1e-6.
    assert!(sink.is_finite());
    flops(iters) * threads as f64 / secs / 1e9
}

/// Steps that take about `seconds` on one thread (from a short trial).
pub fn iters_for(seconds: f64) -> usize {
    let trial = 1 << 20;
    let start = Instant::now();
    use std::hint::black_box as bb;
    bb(chains(bb(trial), bb(1.0), bb(0.999_999), bb(1e-6)));
    let per = start.elapsed().as_secs_f64() / trial as f64;
    ((seconds / per.max(1e-12)) as usize).clamp(trial, 1 << 34)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_lane_computes_the_recurrence() {
        // The vector loop rounds once per step (a fused multiply-add), the
        // portable one twice: each equals its scalar recurrence to the bit.
        let (iters, x0, m, c) = (10_000, 3.0f32, 0.9995f32, 0.25f32);
        let fused = vector_loop();
        let mut s = x0;
        for _ in 0..iters {
            s = if fused { s.mul_add(m, c) } else { s * m + c };
        }
        // The recurrence moved towards its fixed point c / (1 − m) = 500.
        assert!(s > 3.0 && s < 500.0, "{s}");
        for chain in chains(iters, x0, m, c) {
            assert_eq!(chain, [s; LANES]);
        }
        let mut p = x0;
        for _ in 0..iters {
            p = p * m + c;
        }
        assert_eq!(chains_portable(iters, x0, m, c), [[p; LANES]; CHAINS]);
    }

    #[test]
    fn the_rates_are_positive_and_finite() {
        for t in [1, 2] {
            let r = gflops(t, 1 << 16);
            assert!(r.is_finite() && r > 0.0, "{t} threads: {r}");
        }
        assert!(iters_for(0.001) >= 1 << 20);
    }
}
