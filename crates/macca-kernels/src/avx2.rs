//! AVX2 + FMA building blocks of the fused heads ([`crate::fused`],
//! [`crate::fused_grad`]) for 64 hidden units: a row of units is 8 vectors of 8
//! lanes, ReLU's active units are a 64-bit mask, and the products over a
//! layer's inputs visit the mask's set bits only, as fused multiply-adds.
//!
//! Every function is `#[inline(always)]` and meant to be inlined into a
//! `#[target_feature(enable = "avx2,fma")]` kernel; callers must have checked
//! that the processor has AVX2 and FMA, and pass pointers to at least the
//! values each function reads or writes.

use std::arch::x86_64::*;

pub(crate) const H: usize = 64;
const V: usize = H / 8;

/// One row of 64 units.
pub(crate) type Row = [__m256; V];

#[inline(always)]
pub(crate) unsafe fn zero() -> Row {
    [_mm256_setzero_ps(); V]
}

#[inline(always)]
pub(crate) unsafe fn load(p: *const f32) -> Row {
    let mut v = zero();
    for (c, vc) in v.iter_mut().enumerate() {
        *vc = _mm256_loadu_ps(p.add(8 * c));
    }
    v
}

#[inline(always)]
pub(crate) unsafe fn store(p: *mut f32, v: &Row) {
    for (c, vc) in v.iter().enumerate() {
        _mm256_storeu_ps(p.add(8 * c), *vc);
    }
}

/// Replaces `v` by `max(v, 0)`; returns its units above zero as a mask.
#[inline(always)]
pub(crate) unsafe fn relu_mask(v: &mut Row) -> u64 {
    let z = _mm256_setzero_ps();
    let mut m = 0u64;
    for (c, vc) in v.iter_mut().enumerate() {
        let gt = _mm256_cmp_ps::<_CMP_GT_OQ>(*vc, z);
        m |= (_mm256_movemask_ps(gt) as u32 as u64) << (8 * c);
        *vc = _mm256_and_ps(*vc, gt);
    }
    m
}

/// `v` with the units outside `mask` set to zero.
#[inline(always)]
pub(crate) unsafe fn keep(v: &mut Row, mask: u64) {
    // Lane l of vector c is bit 8c + l: broadcast the byte, test each lane's bit.
    let lanes = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
    for (c, vc) in v.iter_mut().enumerate() {
        let byte = _mm256_set1_epi32(((mask >> (8 * c)) & 0xFF) as i32);
        let on = _mm256_cmpeq_epi32(_mm256_and_si256(byte, lanes), lanes);
        *vc = _mm256_and_ps(*vc, _mm256_castsi256_ps(on));
    }
}

/// `acc += s * row`.
#[inline(always)]
pub(crate) unsafe fn axpy(acc: &mut Row, s: f32, row: *const f32) {
    let s = _mm256_set1_ps(s);
    for (c, a) in acc.iter_mut().enumerate() {
        *a = _mm256_fmadd_ps(s, _mm256_loadu_ps(row.add(8 * c)), *a);
    }
}

/// `acc += Σ_{i in bits} s[i] * rows[i]` (`rows` 64 wide), in index order.
#[inline(always)]
pub(crate) unsafe fn axpy_bits(acc: &mut Row, mut bits: u64, s: *const f32, rows: *const f32) {
    while bits != 0 {
        let i = bits.trailing_zeros() as usize;
        bits &= bits - 1;
        axpy(acc, *s.add(i), rows.add(i * H));
    }
}

/// `Σ_l v[l]`.
#[inline(always)]
pub(crate) unsafe fn hsum(v: __m256) -> f32 {
    let s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
    let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
    let s = _mm_add_ss(s, _mm_movehdup_ps(s));
    _mm_cvtss_f32(s)
}

/// The head's parameters for one group (see [`crate::fused`]): `wa` `[A, H]`,
/// `w2` `[H, H]`, `b2`, `w3` `[H]`.
#[derive(Clone, Copy)]
pub(crate) struct Group {
    pub wa: *const f32,
    pub a: usize,
    pub w2: *const f32,
    pub b2: *const f32,
    pub w3: *const f32,
    pub b3: f32,
}

impl Group {
    /// Group `gi` of `p` (64 hidden units, `a` action features).
    pub(crate) fn of(p: &crate::head::HeadParams, gi: usize, a: usize) -> Group {
        let one = p.groups(gi, 1, a, H);
        Group {
            wa: one.wa.as_ptr(),
            a,
            w2: one.w2.as_ptr(),
            b2: one.b2.as_ptr(),
            w3: one.w3.as_ptr(),
            b3: one.b3[0],
        }
    }
}

/// One action row through the head: `h1 = relu(ho + x Wa)` and
/// `h2 = relu(b2 + h1 W2)` written to `h1` and `h2` (64 each); returns the value
/// `h2 · w3 + b3` and the active units of both layers.
#[inline(always)]
pub(crate) unsafe fn forward_row(
    p: &Group,
    ho: *const f32,
    x: *const f32,
    h1: *mut f32,
    h2: *mut f32,
) -> (f32, u64, u64) {
    let mut z = load(ho);
    for f in 0..p.a {
        axpy(&mut z, *x.add(f), p.wa.add(f * H));
    }
    let m1 = relu_mask(&mut z);
    store(h1, &z);
    let mut z2 = load(p.b2);
    axpy_bits(&mut z2, m1, h1, p.w2);
    let m2 = relu_mask(&mut z2);
    store(h2, &z2);
    let mut out = _mm256_setzero_ps();
    for (c, v) in z2.iter().enumerate() {
        out = _mm256_fmadd_ps(*v, _mm256_loadu_ps(p.w3.add(8 * c)), out);
    }
    (hsum(out) + p.b3, m1, m2)
}
