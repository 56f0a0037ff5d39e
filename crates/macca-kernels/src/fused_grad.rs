//! The head of [`crate::fused`] on `K` actions per observation, reduced over the
//! `K` rows by a logsumexp, with its gradient: CQL's regulariser
//! `log Σ_r exp Q(o, ã_r)` over uniform actions, forward and backward in one pass
//! over the observations, each observation's rows held in L1 cache instead of
//! as whole-batch activations written to memory and read back by every op.
//!
//! With `q` as in [`crate::fused`] and upstream gradients `w[g, b] = ∂L/∂l[g, b]`:
//!   l[g, b]  = log Σ_r exp q[g, b K + r]
//!   p_r      = softmax_r q[g, b K + r],      dq_r = w[g, b] p_r
//!   dz2_r    = dq_r w3 ⊙ [h2_r > 0],         dz1_r = (dz2_r W2ᵀ) ⊙ [h1_r > 0]
//!   ∂b3 = Σ dq_r,  ∂w3 = Σ dq_r h2_r,  ∂b2 = Σ dz2_r,  ∂W2 = Σ h1_rᵀ dz2_r,
//!   ∂ho[g, b] = Σ_r dz1_r,  ∂Wa = Σ x_rᵀ dz1_r
//! (sums over the rows of every observation of the group; ReLU's gradient is 0
//! at 0, as in libtorch).

use crate::fused::KernelPath;
use crate::head::{HeadDims, HeadParams};

/// Gradients of `Σ w l` with respect to each input of [`head_logsumexp`], laid
/// out as the inputs are.
#[derive(Clone, Debug, PartialEq)]
pub struct HeadGrads {
    pub ho: Vec<f32>,
    pub wa: Vec<f32>,
    pub w2: Vec<f32>,
    pub b2: Vec<f32>,
    pub w3: Vec<f32>,
    pub b3: Vec<f32>,
}

impl HeadGrads {
    /// Zero gradients for inputs of shapes `d`.
    fn zeros(d: HeadDims) -> HeadGrads {
        let (g, b, a, h) = (d.groups, d.obs, d.act, d.hidden);
        HeadGrads {
            ho: vec![0f32; g * b * h],
            wa: vec![0f32; g * a * h],
            w2: vec![0f32; g * h * h],
            b2: vec![0f32; g * h],
            w3: vec![0f32; g * h],
            b3: vec![0f32; g],
        }
    }
}

/// The hidden widths [`head_logsumexp`] takes.
pub fn supports(hidden: usize) -> bool {
    hidden == 64
}

/// `l` `[G, B]` and the gradients of `Σ w l` for upstream gradients `w` `[G, B]`,
/// from `ho` `[G, B, H]` and `x` `[G, B K, A]` (see the module docs), on the
/// calling thread ([`head_logsumexp_beside`] splits it between threads). Only for
/// the widths of [`supports`]. Takes [`KernelPath::current`]. The AVX-512 path
/// sums its products in two interleaved chains, the others in one; the AVX2 and
/// AVX-512 paths use fused multiply-adds, the portable one does not: the paths
/// agree to rounding, not bit for bit (a run resumed on another processor or
/// path is not bit-identical).
pub(crate) fn head_logsumexp(d: HeadDims, ho: &[f32], x: &[f32], p: &HeadParams, w: &[f32]) -> (Vec<f32>, HeadGrads) {
    head_logsumexp_with(KernelPath::current(), d, ho, x, p, w)
}

/// [`head_logsumexp`] with the groups split between `threads` threads and
/// `side` run beside them as one more task ([`crate::pool::parallel_map_beside`]);
/// returns its result too. The numbers do not depend on the split, as every
/// group is computed alone.
pub fn head_logsumexp_beside<S: Send>(
    d: HeadDims,
    ho: &[f32],
    x: &[f32],
    p: &HeadParams,
    w: &[f32],
    threads: usize,
    side: impl FnOnce() -> S + Send,
) -> (Vec<f32>, HeadGrads, S) {
    let t = threads.clamp(1, d.groups.max(1) + 1);
    if t == 1 {
        let s = side();
        let (l, gr) = head_logsumexp(d, ho, x, p, w);
        return (l, gr, s);
    }
    let (b, k, a, h) = (d.obs, d.rows_per_obs, d.act, d.hidden);
    // One group per chunk: a thread that is late to start takes fewer.
    let (s, parts) = crate::pool::parallel_map_beside(d.groups, t, side, |g0| {
        let dd = HeadDims { groups: 1, ..d };
        let pp = p.groups(g0, 1, a, h);
        head_logsumexp(
            dd,
            &ho[g0 * b * h..(g0 + 1) * b * h],
            &x[g0 * b * k * a..(g0 + 1) * b * k * a],
            &pp,
            &w[g0 * b..(g0 + 1) * b],
        )
    });
    let mut l = Vec::with_capacity(d.groups * b);
    let mut gr = HeadGrads::zeros(HeadDims { groups: 0, ..d });
    for (pl, pg) in parts {
        l.extend(pl);
        gr.ho.extend(pg.ho);
        gr.wa.extend(pg.wa);
        gr.w2.extend(pg.w2);
        gr.b2.extend(pg.b2);
        gr.w3.extend(pg.w3);
        gr.b3.extend(pg.b3);
    }
    (l, gr, s)
}

/// [`head_logsumexp`] on the given path (panics if the processor cannot run it).
pub(crate) fn head_logsumexp_with(
    path: KernelPath,
    d: HeadDims,
    ho: &[f32],
    x: &[f32],
    p: &HeadParams,
    w: &[f32],
) -> (Vec<f32>, HeadGrads) {
    assert!(supports(d.hidden), "head_logsumexp: hidden width {}", d.hidden);
    assert!(d.rows_per_obs > 0, "head_logsumexp: no rows per observation");
    d.check(ho, x, p, "head_logsumexp");
    assert_eq!(w.len(), d.groups * d.obs, "head_logsumexp: w");
    assert!(
        path.available(),
        "head_logsumexp: this processor cannot run the {} path",
        path.name()
    );
    match path {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the processor has AVX-512F (asserted above).
        KernelPath::Avx512 => unsafe { avx512::lse64(d, ho, x, p, w) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the processor has AVX2 and FMA (asserted above).
        KernelPath::Avx2 => unsafe { lse_avx2(d, ho, x, p, w) },
        _ => lse::<64>(d, ho, x, p, w),
    }
}

/// The buffers of the bitmask kernels (AVX-512, AVX2) for one observation's
/// `K` rows of 64 units: both layers' activations and active units, the second
/// layer's gradients, the values, and `W2` transposed.
#[cfg(target_arch = "x86_64")]
struct MaskScratch {
    h1: Vec<f32>,
    h2: Vec<f32>,
    m1: Vec<u64>,
    m2: Vec<u64>,
    dz2s: Vec<f32>,
    q: Vec<f32>,
    w2t: Vec<f32>,
}

#[cfg(target_arch = "x86_64")]
impl MaskScratch {
    fn new(k: usize) -> MaskScratch {
        const H: usize = 64;
        MaskScratch {
            h1: vec![0f32; k * H],
            h2: vec![0f32; k * H],
            m1: vec![0u64; k],
            m2: vec![0u64; k],
            dz2s: vec![0f32; k * H],
            q: vec![0f32; k],
            w2t: vec![0f32; H * H],
        }
    }
}

/// `t = wᵀ` for 64 x 64 row-major matrices.
#[cfg(target_arch = "x86_64")]
fn transpose64(t: &mut [f32], w: &[f32]) {
    const H: usize = 64;
    for i in 0..H {
        for j in 0..H {
            t[j * H + i] = w[i * H + j];
        }
    }
}

/// The AVX-512 kernel for 64 hidden units: a row's 64 values are 4 vectors,
/// ReLU's active units are bit masks, and the products over a layer's inputs
/// visit the set bits only.
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::{transpose64, HeadDims, HeadGrads, HeadParams, MaskScratch};
    use std::arch::x86_64::*;

    const H: usize = 64;
    const V: usize = H / 16;

    #[inline(always)]
    unsafe fn load(p: *const f32) -> [__m512; V] {
        let mut v = [_mm512_setzero_ps(); V];
        for (c, vc) in v.iter_mut().enumerate() {
            *vc = _mm512_loadu_ps(p.add(16 * c));
        }
        v
    }

    #[inline(always)]
    unsafe fn store(p: *mut f32, v: &[__m512; V]) {
        for (c, vc) in v.iter().enumerate() {
            _mm512_storeu_ps(p.add(16 * c), *vc);
        }
    }

    /// The units of `v` above zero, as a 64-bit mask.
    #[inline(always)]
    unsafe fn positive(v: &[__m512; V]) -> u64 {
        let mut m = 0u64;
        for (c, vc) in v.iter().enumerate() {
            m |= (_mm512_cmp_ps_mask::<_CMP_GT_OQ>(*vc, _mm512_setzero_ps()) as u64) << (16 * c);
        }
        m
    }

    /// `acc += s * row` for 4 vectors.
    #[inline(always)]
    unsafe fn axpy(acc: &mut [__m512; V], s: f32, row: *const f32) {
        let s = _mm512_set1_ps(s);
        for (c, a) in acc.iter_mut().enumerate() {
            *a = _mm512_fmadd_ps(s, _mm512_loadu_ps(row.add(16 * c)), *a);
        }
    }

    /// `acc += Σ_{i in bits} s[i] * rows[i]`, in two independent chains of
    /// multiply-adds (one chain waits on each multiply-add's latency).
    #[inline(always)]
    unsafe fn axpy_bits(acc: &mut [__m512; V], mut bits: u64, s: *const f32, rows: *const f32) {
        let mut odd = [_mm512_setzero_ps(); V];
        while bits != 0 {
            let i = bits.trailing_zeros() as usize;
            bits &= bits - 1;
            axpy(acc, *s.add(i), rows.add(i * H));
            if bits == 0 {
                break;
            }
            let j = bits.trailing_zeros() as usize;
            bits &= bits - 1;
            axpy(&mut odd, *s.add(j), rows.add(j * H));
        }
        for c in 0..V {
            acc[c] = _mm512_add_ps(acc[c], odd[c]);
        }
    }

    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn lse64(d: HeadDims, ho: &[f32], x: &[f32], p: &HeadParams, w: &[f32]) -> (Vec<f32>, HeadGrads) {
        let (g, b, k, a) = (d.groups, d.obs, d.rows_per_obs, d.act);
        let mut l = vec![0f32; g * b];
        let mut gr = HeadGrads::zeros(d);
        let MaskScratch {
            mut h1,
            mut h2,
            mut m1,
            mut m2,
            mut dz2s,
            mut q,
            mut w2t,
        } = MaskScratch::new(k);
        let zero = _mm512_setzero_ps();
        for gi in 0..g {
            let wa = p.wa.as_ptr().add(gi * a * H);
            let w2 = p.w2.as_ptr().add(gi * H * H);
            let b2 = load(p.b2.as_ptr().add(gi * H));
            let w3 = load(p.w3.as_ptr().add(gi * H));
            let b3 = p.b3[gi];
            transpose64(&mut w2t, &p.w2[gi * H * H..(gi + 1) * H * H]);
            let gwa = gr.wa.as_mut_ptr().add(gi * a * H);
            let gw2 = gr.w2.as_mut_ptr().add(gi * H * H);
            let mut gb2 = [zero; V];
            let mut gw3 = [zero; V];
            let mut gb3 = 0f32;
            for bi in 0..b {
                let o = gi * b + bi;
                let xo = x.as_ptr().add(o * k * a);
                // Forward: both hidden layers and the value of every row.
                for r in 0..k {
                    let mut z = load(ho.as_ptr().add(o * H));
                    for f in 0..a {
                        axpy(&mut z, *xo.add(r * a + f), wa.add(f * H));
                    }
                    for v in z.iter_mut() {
                        *v = _mm512_max_ps(*v, zero);
                    }
                    store(h1.as_mut_ptr().add(r * H), &z);
                    m1[r] = positive(&z);
                    let mut z2 = b2;
                    axpy_bits(&mut z2, m1[r], h1.as_ptr().add(r * H), w2);
                    let mut out = zero;
                    for c in 0..V {
                        z2[c] = _mm512_max_ps(z2[c], zero);
                        out = _mm512_fmadd_ps(z2[c], w3[c], out);
                    }
                    m2[r] = positive(&z2);
                    store(h2.as_mut_ptr().add(r * H), &z2);
                    q[r] = _mm512_reduce_add_ps(out) + b3;
                }
                // logsumexp and the softmax weights of the rows.
                let s;
                (l[o], s) = super::exp_shifted(&mut q);
                let wo = w[o] / s;
                // Backward, row by row.
                let mut gho = [zero; V];
                for r in 0..k {
                    let dq = wo * q[r];
                    gb3 += dq;
                    let h2r = load(h2.as_ptr().add(r * H));
                    let dqv = _mm512_set1_ps(dq);
                    let mut dz2 = [zero; V];
                    for c in 0..V {
                        gw3[c] = _mm512_fmadd_ps(dqv, h2r[c], gw3[c]);
                        let mc = (m2[r] >> (16 * c)) as u16;
                        dz2[c] = _mm512_maskz_mul_ps(mc, dqv, w3[c]);
                        gb2[c] = _mm512_add_ps(gb2[c], dz2[c]);
                    }
                    // (∂W2 takes the observation's rows at once, below.)
                    store(dz2s.as_mut_ptr().add(r * H), &dz2);
                    // dh1 = dz2 W2ᵀ over the active units of the second layer.
                    let mut dh1 = [zero; V];
                    axpy_bits(&mut dh1, m2[r], dz2s.as_ptr().add(r * H), w2t.as_ptr());
                    for c in 0..V {
                        let mc = (m1[r] >> (16 * c)) as u16;
                        dh1[c] = _mm512_maskz_mov_ps(mc, dh1[c]);
                        gho[c] = _mm512_add_ps(gho[c], dh1[c]);
                    }
                    for f in 0..a {
                        let row = gwa.add(f * H);
                        let mut acc = load(row);
                        let s = _mm512_set1_ps(*xo.add(r * a + f));
                        for c in 0..V {
                            acc[c] = _mm512_fmadd_ps(s, dh1[c], acc[c]);
                        }
                        store(row, &acc);
                    }
                }
                store(gr.ho.as_mut_ptr().add(o * H), &gho);
                // ∂W2 += h1ᵀ dz2 over the observation's rows: each row of ∂W2 is
                // loaded and stored once (h1 is 0 at inactive units).
                let any = m1[..k].iter().fold(0u64, |u, m| u | m);
                let mut bits = any;
                while bits != 0 {
                    let i = bits.trailing_zeros() as usize;
                    bits &= bits - 1;
                    let row = gw2.add(i * H);
                    let mut acc = load(row);
                    let mut acc2 = [zero; V];
                    let mut r = 0;
                    while r + 1 < k {
                        axpy(&mut acc, h1[r * H + i], dz2s.as_ptr().add(r * H));
                        axpy(&mut acc2, h1[(r + 1) * H + i], dz2s.as_ptr().add((r + 1) * H));
                        r += 2;
                    }
                    if r < k {
                        axpy(&mut acc, h1[r * H + i], dz2s.as_ptr().add(r * H));
                    }
                    for c in 0..V {
                        acc[c] = _mm512_add_ps(acc[c], acc2[c]);
                    }
                    store(row, &acc);
                }
            }
            store(gr.b2.as_mut_ptr().add(gi * H), &gb2);
            store(gr.w3.as_mut_ptr().add(gi * H), &gw3);
            gr.b3[gi] = gb3;
        }
        (l, gr)
    }
}

/// The AVX2 + FMA kernel for 64 hidden units ([`crate::avx2`]), structured as
/// the AVX-512 one with one chain of multiply-adds: forward row by row, the
/// backward pass row by row over the active units, and `∂W2` over the
/// observation's rows at once.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn lse_avx2(d: HeadDims, ho: &[f32], x: &[f32], p: &HeadParams, w: &[f32]) -> (Vec<f32>, HeadGrads) {
    use crate::avx2::{axpy, axpy_bits, forward_row, keep, load, store, zero, Group, H};
    use std::arch::x86_64::*;
    let (g, b, k, a) = (d.groups, d.obs, d.rows_per_obs, d.act);
    let mut l = vec![0f32; g * b];
    let mut gr = HeadGrads::zeros(d);
    let MaskScratch {
        mut h1,
        mut h2,
        mut m1,
        mut m2,
        mut dz2s,
        mut q,
        mut w2t,
    } = MaskScratch::new(k);
    let zv = _mm256_setzero_ps();
    for gi in 0..g {
        let grp = Group::of(p, gi, a);
        transpose64(&mut w2t, &p.w2[gi * H * H..(gi + 1) * H * H]);
        let gwa = gr.wa.as_mut_ptr().add(gi * a * H);
        let gw2 = gr.w2.as_mut_ptr().add(gi * H * H);
        let (mut gb2, mut gw3) = ([0f32; H], [0f32; H]);
        let mut gb3 = 0f32;
        for bi in 0..b {
            let o = gi * b + bi;
            let xo = x.as_ptr().add(o * k * a);
            // Forward: both hidden layers and the value of every row.
            for r in 0..k {
                (q[r], m1[r], m2[r]) = forward_row(
                    &grp,
                    ho.as_ptr().add(o * H),
                    xo.add(r * a),
                    h1.as_mut_ptr().add(r * H),
                    h2.as_mut_ptr().add(r * H),
                );
            }
            // logsumexp and the softmax weights of the rows.
            let s;
            (l[o], s) = exp_shifted(&mut q);
            let wo = w[o] / s;
            // Backward, row by row.
            let mut gho = zero();
            for r in 0..k {
                let dq = wo * q[r];
                gb3 += dq;
                let dqv = _mm256_set1_ps(dq);
                let h2r = load(h2.as_ptr().add(r * H));
                let mut acc3 = load(gw3.as_ptr());
                let mut accb = load(gb2.as_ptr());
                let mut dz2 = zero();
                for c in 0..dz2.len() {
                    acc3[c] = _mm256_fmadd_ps(dqv, h2r[c], acc3[c]);
                    let on = _mm256_cmp_ps::<_CMP_GT_OQ>(h2r[c], zv);
                    dz2[c] = _mm256_and_ps(_mm256_mul_ps(dqv, _mm256_loadu_ps(grp.w3.add(8 * c))), on);
                    accb[c] = _mm256_add_ps(accb[c], dz2[c]);
                }
                store(gw3.as_mut_ptr(), &acc3);
                store(gb2.as_mut_ptr(), &accb);
                // (∂W2 takes the observation's rows at once, below.)
                store(dz2s.as_mut_ptr().add(r * H), &dz2);
                // dh1 = dz2 W2ᵀ over the active units of the second layer.
                let mut dh1 = zero();
                axpy_bits(&mut dh1, m2[r], dz2s.as_ptr().add(r * H), w2t.as_ptr());
                keep(&mut dh1, m1[r]);
                for c in 0..gho.len() {
                    gho[c] = _mm256_add_ps(gho[c], dh1[c]);
                }
                for f in 0..a {
                    let row = gwa.add(f * H);
                    let mut acc = load(row);
                    let xs = _mm256_set1_ps(*xo.add(r * a + f));
                    for c in 0..acc.len() {
                        acc[c] = _mm256_fmadd_ps(xs, dh1[c], acc[c]);
                    }
                    store(row, &acc);
                }
            }
            store(gr.ho.as_mut_ptr().add(o * H), &gho);
            // ∂W2 += h1ᵀ dz2 over the observation's rows: each row of ∂W2 is
            // loaded and stored once (h1 is 0 at inactive units, and 0 times
            // a finite dz2 adds nothing; a non-finite loss stops the run anyway).
            let mut bits = m1[..k].iter().fold(0u64, |u, m| u | m);
            while bits != 0 {
                let i = bits.trailing_zeros() as usize;
                bits &= bits - 1;
                let row = gw2.add(i * H);
                let mut acc = load(row);
                for r in 0..k {
                    axpy(&mut acc, h1[r * H + i], dz2s.as_ptr().add(r * H));
                }
                store(row, &acc);
            }
        }
        gr.b2[gi * H..(gi + 1) * H].copy_from_slice(&gb2);
        gr.w3[gi * H..(gi + 1) * H].copy_from_slice(&gw3);
        gr.b3[gi] = gb3;
    }
    (l, gr)
}

/// Replaces `q` by `exp(q - max q)`; returns `log Σ exp q` and the sum of the new `q`.
#[inline(always)]
fn exp_shifted(q: &mut [f32]) -> (f32, f32) {
    let m = q.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut s = 0f32;
    for v in q.iter_mut() {
        *v = (*v - m).exp();
        s += *v;
    }
    (m + s.ln(), s)
}

fn row<const H: usize>(s: &[f32], i: usize) -> &[f32; H] {
    s[i * H..(i + 1) * H].try_into().expect("a row of H")
}

fn row_mut<const H: usize>(s: &mut [f32], i: usize) -> &mut [f32; H] {
    (&mut s[i * H..(i + 1) * H]).try_into().expect("a row of H")
}

/// The kernel for a hidden width known at compile time (the compiler keeps a
/// row's `H` values in vector registers): the portable path. Each layer's
/// matrix products run over the active (positive) units only, listed without
/// branches.
fn lse<const H: usize>(d: HeadDims, ho: &[f32], x: &[f32], p: &HeadParams, w: &[f32]) -> (Vec<f32>, HeadGrads) {
    const { assert!(H <= 256, "unit indices are bytes") };
    let (g, b, k, a) = (d.groups, d.obs, d.rows_per_obs, d.act);
    let mut l = vec![0f32; g * b];
    let mut gr = HeadGrads::zeros(d);
    // One observation's rows: hidden activations, their active units, values.
    let mut h1 = vec![0f32; k * H];
    let mut h2 = vec![0f32; k * H];
    let mut act1 = vec![0u8; k * H];
    let mut n1 = vec![0usize; k];
    let mut q = vec![0f32; k];
    let mut w2t = vec![0f32; H * H];
    for gi in 0..g {
        let wa = &p.wa[gi * a * H..(gi + 1) * a * H];
        let w2 = &p.w2[gi * H * H..(gi + 1) * H * H];
        let b2: &[f32; H] = row(p.b2, gi);
        let w3: &[f32; H] = row(p.w3, gi);
        let b3 = p.b3[gi];
        for i in 0..H {
            for j in 0..H {
                w2t[j * H + i] = w2[i * H + j];
            }
        }
        let gwa = &mut gr.wa[gi * a * H..(gi + 1) * a * H];
        let gw2 = &mut gr.w2[gi * H * H..(gi + 1) * H * H];
        let mut gb2 = [0f32; H];
        let mut gw3 = [0f32; H];
        let mut gb3 = 0f32;
        for bi in 0..b {
            let o = gi * b + bi;
            let hob: &[f32; H] = row(ho, o);
            // Forward: both hidden layers and the value of every row.
            for r in 0..k {
                let xr = &x[(o * k + r) * a..(o * k + r + 1) * a];
                let z1 = row_mut::<H>(&mut h1, r);
                z1.copy_from_slice(hob);
                for (f, &xf) in xr.iter().enumerate() {
                    let wf: &[f32; H] = row(wa, f);
                    for j in 0..H {
                        z1[j] += xf * wf[j];
                    }
                }
                let mut n = 0;
                let list = &mut act1[r * H..(r + 1) * H];
                for j in 0..H {
                    z1[j] = z1[j].max(0.0);
                    list[n] = j as u8;
                    n += (z1[j] > 0.0) as usize;
                }
                n1[r] = n;
                let h1r: &[f32; H] = row(&h1, r);
                let mut z2 = *b2;
                for &i in &list[..n] {
                    let i = i as usize;
                    let hi = h1r[i];
                    let wi: &[f32; H] = row(w2, i);
                    for j in 0..H {
                        z2[j] += hi * wi[j];
                    }
                }
                let mut out = 0f32;
                for j in 0..H {
                    z2[j] = z2[j].max(0.0);
                    out += z2[j] * w3[j];
                }
                row_mut::<H>(&mut h2, r).copy_from_slice(&z2);
                q[r] = out + b3;
            }
            // logsumexp and the softmax weights of the rows.
            let s;
            (l[o], s) = exp_shifted(&mut q);
            let wo = w[o] / s;
            // Backward, row by row.
            let gho = row_mut::<H>(&mut gr.ho, o);
            for r in 0..k {
                let dq = wo * q[r];
                gb3 += dq;
                let h2r: &[f32; H] = row(&h2, r);
                let mut dz2 = [0f32; H];
                for j in 0..H {
                    gw3[j] += dq * h2r[j];
                    dz2[j] = if h2r[j] > 0.0 { dq * w3[j] } else { 0.0 };
                    gb2[j] += dz2[j];
                }
                let h1r: &[f32; H] = row(&h1, r);
                let list = &act1[r * H..r * H + n1[r]];
                for &i in list {
                    let i = i as usize;
                    let hi = h1r[i];
                    let gi2 = row_mut::<H>(gw2, i);
                    for j in 0..H {
                        gi2[j] += hi * dz2[j];
                    }
                }
                // dh1 = dz2 W2ᵀ over the active units of the second layer.
                let mut act2 = [0u8; H];
                let mut n2 = 0;
                for j in 0..H {
                    act2[n2] = j as u8;
                    n2 += (h2r[j] > 0.0) as usize;
                }
                let mut dh1 = [0f32; H];
                for &j in &act2[..n2] {
                    let j = j as usize;
                    let dj = dz2[j];
                    let wj: &[f32; H] = row(&w2t, j);
                    for i in 0..H {
                        dh1[i] += dj * wj[i];
                    }
                }
                for i in 0..H {
                    if h1r[i] <= 0.0 {
                        dh1[i] = 0.0;
                    }
                    gho[i] += dh1[i];
                }
                let xr = &x[(o * k + r) * a..(o * k + r + 1) * a];
                for (f, &xf) in xr.iter().enumerate() {
                    let gf = row_mut::<H>(gwa, f);
                    for i in 0..H {
                        gf[i] += xf * dh1[i];
                    }
                }
            }
        }
        row_mut::<H>(&mut gr.b2, gi).copy_from_slice(&gb2);
        row_mut::<H>(&mut gr.w3, gi).copy_from_slice(&gw3);
        gr.b3[gi] = gb3;
    }
    (l, gr)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `l` and the gradients computed naively in f64 (the gradients by central
    /// differences would be too coarse in f32; this is the chain rule by hand).
    fn reference(d: HeadDims, ho: &[f32], x: &[f32], p: &HeadParams, w: &[f32]) -> (Vec<f64>, Vec<Vec<f64>>) {
        let (g, b, k, a, h) = (d.groups, d.obs, d.rows_per_obs, d.act, d.hidden);
        let f = |v: &[f32]| v.iter().map(|&t| t as f64).collect::<Vec<f64>>();
        let (mut gho, mut gwa, mut gw2) = (vec![0f64; ho.len()], vec![0f64; p.wa.len()], vec![0f64; p.w2.len()]);
        let (mut gb2, mut gw3, mut gb3) = (vec![0f64; p.b2.len()], vec![0f64; p.w3.len()], vec![0f64; g]);
        let (wa, w2, b2, w3) = (f(p.wa), f(p.w2), f(p.b2), f(p.w3));
        let mut l = vec![0f64; g * b];
        for gi in 0..g {
            for bi in 0..b {
                let o = gi * b + bi;
                let mut rows = Vec::new();
                for r in 0..k {
                    let xr: Vec<f64> = (0..a).map(|c| x[(o * k + r) * a + c] as f64).collect();
                    let z1: Vec<f64> = (0..h)
                        .map(|j| ho[o * h + j] as f64 + (0..a).map(|c| xr[c] * wa[(gi * a + c) * h + j]).sum::<f64>())
                        .collect();
                    let h1: Vec<f64> = z1.iter().map(|v| v.max(0.0)).collect();
                    let z2: Vec<f64> = (0..h)
                        .map(|j| b2[gi * h + j] + (0..h).map(|i| h1[i] * w2[(gi * h + i) * h + j]).sum::<f64>())
                        .collect();
                    let h2: Vec<f64> = z2.iter().map(|v| v.max(0.0)).collect();
                    let q = p.b3[gi] as f64 + (0..h).map(|j| h2[j] * w3[gi * h + j]).sum::<f64>();
                    rows.push((xr, h1, h2, q));
                }
                let m = rows.iter().map(|r| r.3).fold(f64::NEG_INFINITY, f64::max);
                let s: f64 = rows.iter().map(|r| (r.3 - m).exp()).sum();
                l[o] = m + s.ln();
                for (xr, h1, h2, q) in &rows {
                    let dq = w[o] as f64 * (q - m).exp() / s;
                    gb3[gi] += dq;
                    let dz2: Vec<f64> = (0..h)
                        .map(|j| if h2[j] > 0.0 { dq * w3[gi * h + j] } else { 0.0 })
                        .collect();
                    for j in 0..h {
                        gw3[gi * h + j] += dq * h2[j];
                        gb2[gi * h + j] += dz2[j];
                        for i in 0..h {
                            gw2[(gi * h + i) * h + j] += h1[i] * dz2[j];
                        }
                    }
                    for i in 0..h {
                        if h1[i] > 0.0 {
                            let dh: f64 = (0..h).map(|j| dz2[j] * w2[(gi * h + i) * h + j]).sum();
                            gho[o * h + i] += dh;
                            for c in 0..a {
                                gwa[(gi * a + c) * h + i] += xr[c] * dh;
                            }
                        }
                    }
                }
            }
        }
        (l, vec![gho, gwa, gw2, gb2, gw3, gb3])
    }

    type Kernel = fn(HeadDims, &[f32], &[f32], &HeadParams, &[f32]) -> (Vec<f32>, HeadGrads);

    fn check_with(kernel: Kernel) {
        let d = HeadDims {
            groups: 3,
            obs: 5,
            rows_per_obs: 7,
            act: 2,
            hidden: 64,
        };
        let v = crate::fused::tests::random_head(d, 987, 0.3, 1.0);
        let (ho, x, p) = (&v[0], &v[1], crate::fused::tests::params_of(&v));
        // Upstream gradients of both signs.
        let w: Vec<f32> = (0..d.groups * d.obs).map(|i| (i as f32 * 0.77).sin()).collect();
        let (l, gr) = kernel(d, ho, x, &p, &w);
        let (want_l, want) = reference(d, ho, x, &p, &w);
        let close = |got: &[f32], want: &[f64], what: &str| {
            assert_eq!(got.len(), want.len(), "{what}");
            let scale = want.iter().fold(0f64, |m, v| m.max(v.abs()));
            assert!(scale > 1e-3, "{what}: the reference is all but zero");
            for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
                assert!((g as f64 - w).abs() < 1e-4 * (1.0 + scale), "{what}[{i}]: {g} vs {w}");
            }
        };
        close(&l, &want_l, "l");
        for (got, (want, what)) in [&gr.ho, &gr.wa, &gr.w2, &gr.b2, &gr.w3, &gr.b3]
            .into_iter()
            .zip(want.iter().zip(["ho", "wa", "w2", "b2", "w3", "b3"]))
        {
            close(got, want, what);
        }
    }

    #[test]
    fn matches_the_f64_chain_rule() {
        check_with(head_logsumexp);
    }

    /// Split between threads, every number is the one the single thread gives.
    #[test]
    fn threads_give_the_same_numbers() {
        check_with(|d, ho, x, p, w| {
            let one = head_logsumexp(d, ho, x, p, w);
            for t in [2, 3, 8] {
                let (l, gr, ()) = head_logsumexp_beside(d, ho, x, p, w, t, || ());
                assert_eq!((l, gr), one, "{t} threads");
            }
            for t in [1, 2, 3] {
                let (l, gr, s) = head_logsumexp_beside(d, ho, x, p, w, t, || t * 10);
                assert_eq!(((l, gr), s), (one.clone(), t * 10), "{t} threads, a task beside");
            }
            one
        });
    }

    /// Every path this processor can run, forced, on the same inputs.
    #[test]
    fn every_kernel_path_matches_the_f64_chain_rule() {
        let mut ran = 0;
        for path in KernelPath::ALL.into_iter().filter(|p| p.available()) {
            let kernel: Kernel = match path {
                KernelPath::Avx512 => |d, ho, x, p, w| head_logsumexp_with(KernelPath::Avx512, d, ho, x, p, w),
                KernelPath::Avx2 => |d, ho, x, p, w| head_logsumexp_with(KernelPath::Avx2, d, ho, x, p, w),
                KernelPath::Portable => |d, ho, x, p, w| head_logsumexp_with(KernelPath::Portable, d, ho, x, p, w),
            };
            check_with(kernel);
            ran += 1;
        }
        assert!(ran >= 1);
    }
}
