//! A fused evaluation of a two-hidden-layer value head on `K` actions per
//! observation, without gradient: each observation's `K` rows go through both
//! hidden layers while they sit in the core's registers and L1 cache, instead of
//! as whole-batch tensors written to and read from memory between every op.
//! OMAR's zeroth-order search evaluates its critic this way (3 iterations of 10
//! samples for each of the batch's observations and agents).
//!
//! For group `g`, observation `b` and action row `r` (`K` per observation):
//!   h1 = relu(ho[g, b] + x[g, b K + r] Wa[g])
//!   h2 = relu(h1 W2[g] + b2[g])
//!   q[g, b K + r] = h2 · w3[g] + b3[g]
//! with `ho` the observation part of the first layer (its bias included) and `x`
//! the action features (any input normalisation already folded into `Wa`).

use crate::head::{HeadDims, HeadParams};

/// The code path of the fused kernels: the best the processor has, or the one
/// the environment variable `MACCA_KERNEL` names (`avx512`, `avx2` or
/// `portable`), read once per process.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum KernelPath {
    /// Plain Rust that the compiler vectorises for the build's target.
    Portable,
    /// AVX2 and FMA.
    Avx2,
    /// AVX-512F.
    Avx512,
}

impl KernelPath {
    pub const ALL: [KernelPath; 3] = [KernelPath::Avx512, KernelPath::Avx2, KernelPath::Portable];

    pub fn name(self) -> &'static str {
        match self {
            KernelPath::Portable => "portable",
            KernelPath::Avx2 => "avx2",
            KernelPath::Avx512 => "avx512",
        }
    }

    /// Whether this processor can run the path.
    pub(crate) fn available(self) -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            match self {
                KernelPath::Portable => true,
                KernelPath::Avx2 => {
                    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
                }
                KernelPath::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            self == KernelPath::Portable
        }
    }

    /// The fastest path this processor can run.
    pub(crate) fn best() -> KernelPath {
        KernelPath::ALL
            .into_iter()
            .find(|p| p.available())
            .unwrap_or(KernelPath::Portable)
    }

    /// The path `MACCA_KERNEL` asks for (unset or empty: the best one), or a
    /// one-line error naming the variable, its value and what is expected.
    pub fn from_env() -> Result<KernelPath, String> {
        KernelPath::parse(&std::env::var("MACCA_KERNEL").unwrap_or_default())
    }

    /// [`KernelPath::from_env`] for the value `v`.
    pub(crate) fn parse(v: &str) -> Result<KernelPath, String> {
        if v.is_empty() {
            return Ok(KernelPath::best());
        }
        let p = KernelPath::ALL
            .into_iter()
            .find(|p| p.name() == v)
            .ok_or_else(|| format!("MACCA_KERNEL={v}: expected one of avx512, avx2, portable (or unset)"))?;
        if !p.available() {
            let have: Vec<_> = KernelPath::ALL
                .iter()
                .filter(|p| p.available())
                .map(|p| p.name())
                .collect();
            return Err(format!(
                "MACCA_KERNEL={v}: this processor cannot run it (expected one of: {})",
                have.join(", ")
            ));
        }
        Ok(p)
    }

    /// The path the kernels take in this process: [`KernelPath::from_env`], or
    /// the best one where that is an error (the `macca` CLI refuses to start
    /// on that error; a library caller can check [`KernelPath::from_env`]).
    pub fn current() -> KernelPath {
        static PATH: std::sync::OnceLock<KernelPath> = std::sync::OnceLock::new();
        *PATH.get_or_init(|| KernelPath::from_env().unwrap_or_else(|_| KernelPath::best()))
    }
}

/// `q` `[G, B K]` from `ho` `[G, B, H]` and `x` `[G, B K, A]` (see the module
/// docs), on the calling thread ([`head_values_on`] splits it). Takes
/// [`KernelPath::current`]; the paths agree to rounding (they differ in fused
/// multiply-adds and in how the output's dot product is split into lanes).
pub(crate) fn head_values(d: HeadDims, ho: &[f32], x: &[f32], p: &HeadParams, q: &mut [f32]) {
    head_values_with(KernelPath::current(), d, ho, x, p, q)
}

/// [`head_values`] with the observations split between `threads` threads
/// ([`crate::pool`]); every row is computed alone, so the numbers do not depend
/// on the split.
#[cfg(test)]
pub(crate) fn head_values_on(d: HeadDims, ho: &[f32], x: &[f32], p: &HeadParams, q: &mut [f32], threads: usize) {
    head_values_beside(d, ho, x, p, q, threads, || ())
}

/// [`head_values_on`] with `side` run beside the chunks as one more task
/// ([`crate::pool::parallel_map_beside`]; on one thread, first); returns its result.
pub fn head_values_beside<S: Send>(
    d: HeadDims,
    ho: &[f32],
    x: &[f32],
    p: &HeadParams,
    q: &mut [f32],
    threads: usize,
    side: impl FnOnce() -> S + Send,
) -> S {
    let (b, k, a, h) = (d.obs, d.rows_per_obs, d.act, d.hidden);
    d.check(ho, x, p, "head_values");
    assert_eq!(q.len(), d.groups * b * k, "head_values: q");
    if threads <= 1 || d.groups * b < 2 {
        let s = side();
        head_values(d, ho, x, p, q);
        return s;
    }
    // Many chunks per thread (a thread that is late to start, or slowed,
    // takes fewer), none across groups; each writes its own rows of `q`.
    let per = b.div_ceil((16 * threads).div_ceil(d.groups)).max(1);
    let chunks: Vec<(usize, usize, usize)> = (0..d.groups)
        .flat_map(|gi| (0..b).step_by(per).map(move |b0| (gi, b0, per.min(b - b0))))
        .collect();
    let mut rest = q;
    let mut outs = Vec::with_capacity(chunks.len());
    for &(_, _, n) in &chunks {
        let (mine, tail) = std::mem::take(&mut rest).split_at_mut(n * k);
        outs.push(std::sync::Mutex::new(mine));
        rest = tail;
    }
    let (s, _) = crate::pool::parallel_map_beside(chunks.len(), threads, side, |c| {
        let (gi, b0, n) = chunks[c];
        let o = gi * b + b0;
        let pp = p.groups(gi, 1, a, h);
        let dd = HeadDims { groups: 1, obs: n, ..d };
        let mut qc = outs[c].lock().unwrap_or_else(|e| e.into_inner());
        head_values(
            dd,
            &ho[o * h..(o + n) * h],
            &x[o * k * a..(o + n) * k * a],
            &pp,
            &mut qc,
        );
    });
    s
}

/// [`head_values`] on the given path (panics if the processor cannot run it).
pub(crate) fn head_values_with(path: KernelPath, d: HeadDims, ho: &[f32], x: &[f32], p: &HeadParams, q: &mut [f32]) {
    let (h, k) = (d.hidden, d.rows_per_obs);
    d.check(ho, x, p, "head_values");
    assert_eq!(q.len(), d.groups * d.obs * k, "head_values: q");
    assert!(
        path.available(),
        "head_values: this processor cannot run the {} path",
        path.name()
    );
    if h != 64 {
        return values_any(d, ho, x, p, q);
    }
    match path {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the processor has AVX-512F (asserted above).
        KernelPath::Avx512 => unsafe { avx512::values64(d, ho, x, p, q) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the processor has AVX2 and FMA (asserted above).
        KernelPath::Avx2 => unsafe { values_avx2(d, ho, x, p, q) },
        _ => values::<64>(d, ho, x, p, q),
    }
}

/// The AVX-512 kernel for 64 hidden units: the second layer runs on blocks of
/// 5 rows of one observation, their 5 x 4 vector accumulators held in registers
/// while each row of `W2` is loaded once per block (inactive units multiply zeros).
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::{HeadDims, HeadParams};
    use std::arch::x86_64::*;

    const H: usize = 64;
    const V: usize = H / 16;

    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn values64(d: HeadDims, ho: &[f32], x: &[f32], p: &HeadParams, q: &mut [f32]) {
        let (b, k, a) = (d.obs, d.rows_per_obs, d.act);
        let mut h1 = vec![0f32; k * H];
        for o in 0..d.groups * b {
            let gi = o / b;
            let wa = &p.wa[gi * a * H..(gi + 1) * a * H];
            let w2 = &p.w2[gi * H * H..(gi + 1) * H * H];
            let b2 = &p.b2[gi * H..(gi + 1) * H];
            let w3 = &p.w3[gi * H..(gi + 1) * H];
            {
                let hob = &ho[o * H..(o + 1) * H];
                // First layer for the observation's k rows, ReLU.
                for r in 0..k {
                    let row = o * k + r;
                    let mut acc = [_mm512_setzero_ps(); V];
                    for c in 0..V {
                        acc[c] = _mm512_loadu_ps(hob.as_ptr().add(16 * c));
                    }
                    for f in 0..a {
                        let xf = _mm512_set1_ps(x[row * a + f]);
                        for c in 0..V {
                            let w = _mm512_loadu_ps(wa.as_ptr().add(f * H + 16 * c));
                            acc[c] = _mm512_fmadd_ps(xf, w, acc[c]);
                        }
                    }
                    for c in 0..V {
                        let v = _mm512_max_ps(acc[c], _mm512_setzero_ps());
                        _mm512_storeu_ps(h1.as_mut_ptr().add(r * H + 16 * c), v);
                    }
                }
                let mut r = 0;
                while r + 5 <= k {
                    block::<5>(&h1[r * H..], w2, b2, w3, p.b3[gi], &mut q[o * k + r..]);
                    r += 5;
                }
                while r < k {
                    block::<1>(&h1[r * H..], w2, b2, w3, p.b3[gi], &mut q[o * k + r..]);
                    r += 1;
                }
            }
        }
    }

    /// Rows `0..R` of `h1` (each `H` wide) through the second layer and the output.
    #[inline(always)]
    unsafe fn block<const R: usize>(h1: &[f32], w2: &[f32], b2: &[f32], w3: &[f32], b3: f32, q: &mut [f32]) {
        debug_assert!(h1.len() >= R * H && q.len() >= R && w2.len() == H * H);
        let mut acc = [[_mm512_setzero_ps(); V]; R];
        for c in 0..V {
            let bias = _mm512_loadu_ps(b2.as_ptr().add(16 * c));
            for row in acc.iter_mut() {
                row[c] = bias;
            }
        }
        for i in 0..H {
            let mut w = [_mm512_setzero_ps(); V];
            for c in 0..V {
                w[c] = _mm512_loadu_ps(w2.as_ptr().add(i * H + 16 * c));
            }
            for rr in 0..R {
                let s = _mm512_set1_ps(*h1.get_unchecked(rr * H + i));
                for c in 0..V {
                    acc[rr][c] = _mm512_fmadd_ps(s, w[c], acc[rr][c]);
                }
            }
        }
        for rr in 0..R {
            let mut out = _mm512_setzero_ps();
            for c in 0..V {
                let v = _mm512_max_ps(acc[rr][c], _mm512_setzero_ps());
                out = _mm512_fmadd_ps(v, _mm512_loadu_ps(w3.as_ptr().add(16 * c)), out);
            }
            q[rr] = _mm512_reduce_add_ps(out) + b3;
        }
    }
}

/// The AVX2 + FMA kernel for 64 hidden units, row by row ([`crate::avx2`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn values_avx2(d: HeadDims, ho: &[f32], x: &[f32], p: &HeadParams, q: &mut [f32]) {
    use crate::avx2::{forward_row, Group, H};
    let (b, k, a) = (d.obs, d.rows_per_obs, d.act);
    let (mut h1, mut h2) = ([0f32; H], [0f32; H]);
    for gi in 0..d.groups {
        let grp = Group::of(p, gi, a);
        for o in gi * b..(gi + 1) * b {
            for r in 0..k {
                let row = o * k + r;
                let (v, _, _) = forward_row(
                    &grp,
                    ho.as_ptr().add(o * H),
                    x.as_ptr().add(row * a),
                    h1.as_mut_ptr(),
                    h2.as_mut_ptr(),
                );
                q[row] = v;
            }
        }
    }
}

/// The kernel for a hidden width known at compile time: the compiler keeps a
/// row's `H` accumulators in vector registers. The portable path, vectorised
/// for the build's target (without fused multiply-adds: Rust does not contract
/// `a * b + c`).
#[inline(always)]
fn values<const H: usize>(d: HeadDims, ho: &[f32], x: &[f32], p: &HeadParams, q: &mut [f32]) {
    const { assert!(H <= 256, "unit indices are bytes") };
    let (b, k, a) = (d.obs, d.rows_per_obs, d.act);
    let mut h1 = [0f32; H];
    for gi in 0..d.groups {
        let wa = &p.wa[gi * a * H..(gi + 1) * a * H];
        let w2 = &p.w2[gi * H * H..(gi + 1) * H * H];
        let b2: &[f32; H] = p.b2[gi * H..(gi + 1) * H].try_into().expect("b2 row");
        let w3: &[f32; H] = p.w3[gi * H..(gi + 1) * H].try_into().expect("w3 row");
        let b3 = p.b3[gi];
        for bi in 0..b {
            let o = gi * b + bi;
            let hob: &[f32; H] = ho[o * H..(o + 1) * H].try_into().expect("ho row");
            for r in 0..k {
                let row = o * k + r;
                let xr = &x[row * a..(row + 1) * a];
                // First layer: the observation part plus the action part, ReLU.
                h1.copy_from_slice(hob);
                for (f, &xf) in xr.iter().enumerate() {
                    let wf: &[f32; H] = wa[f * H..(f + 1) * H].try_into().expect("wa row");
                    for j in 0..H {
                        h1[j] += xf * wf[j];
                    }
                }
                // Second layer: b2 + h1 W2 over the active (positive) units only,
                // listed first without branches, then ReLU and the output.
                let mut active = [0u8; H];
                let mut n = 0;
                for (i, &hi) in h1.iter().enumerate() {
                    active[n] = i as u8;
                    n += (hi > 0.0) as usize;
                }
                let mut h2 = *b2;
                for &i in &active[..n] {
                    let i = i as usize;
                    let hi = h1[i];
                    let wi: &[f32; H] = w2[i * H..(i + 1) * H].try_into().expect("w2 row");
                    for j in 0..H {
                        h2[j] += hi * wi[j];
                    }
                }
                let mut out = 0f32;
                for j in 0..H {
                    out += h2[j].max(0.0) * w3[j];
                }
                q[row] = out + b3;
            }
        }
    }
}

/// Any hidden width (no vector specialisation).
fn values_any(d: HeadDims, ho: &[f32], x: &[f32], p: &HeadParams, q: &mut [f32]) {
    let (b, k, a, h) = (d.obs, d.rows_per_obs, d.act, d.hidden);
    let mut h1 = vec![0f32; h];
    let mut h2 = vec![0f32; h];
    for gi in 0..d.groups {
        for bi in 0..b {
            let o = gi * b + bi;
            for r in 0..k {
                let row = o * k + r;
                h1.copy_from_slice(&ho[o * h..(o + 1) * h]);
                for f in 0..a {
                    let xf = x[row * a + f];
                    let wf = &p.wa[(gi * a + f) * h..(gi * a + f + 1) * h];
                    for j in 0..h {
                        h1[j] += xf * wf[j];
                    }
                }
                h2.copy_from_slice(&p.b2[gi * h..(gi + 1) * h]);
                for i in 0..h {
                    if h1[i] > 0.0 {
                        let wi = &p.w2[(gi * h + i) * h..(gi * h + i + 1) * h];
                        for j in 0..h {
                            h2[j] += h1[i] * wi[j];
                        }
                    }
                }
                let w3 = &p.w3[gi * h..(gi + 1) * h];
                q[row] = h2.iter().zip(w3).map(|(v, w)| v.max(0.0) * w).sum::<f32>() + p.b3[gi];
            }
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// The head computed naively in f64.
    fn reference(d: HeadDims, ho: &[f32], x: &[f32], p: &HeadParams) -> Vec<f64> {
        let (g, b, k, a, h) = (d.groups, d.obs, d.rows_per_obs, d.act, d.hidden);
        let mut q = vec![0f64; g * b * k];
        for gi in 0..g {
            for bi in 0..b {
                for r in 0..k {
                    let row = (gi * b + bi) * k + r;
                    let h1: Vec<f64> = (0..h)
                        .map(|j| {
                            let mut v = ho[(gi * b + bi) * h + j] as f64;
                            for f in 0..a {
                                v += x[row * a + f] as f64 * p.wa[(gi * a + f) * h + j] as f64;
                            }
                            v.max(0.0)
                        })
                        .collect();
                    let mut out = p.b3[gi] as f64;
                    for j in 0..h {
                        let mut v = p.b2[gi * h + j] as f64;
                        for i in 0..h {
                            v += h1[i] * p.w2[(gi * h + i) * h + j] as f64;
                        }
                        out += v.max(0.0) * p.w3[gi * h + j] as f64;
                    }
                    q[row] = out;
                }
            }
        }
        q
    }

    type Kernel = fn(HeadDims, &[f32], &[f32], &HeadParams, &mut [f32]);

    fn check(h: usize) {
        check_with(h, head_values);
    }

    /// Inputs `[ho, x, wa, w2, b2, w3, b3]` of shapes `d`, uniform in ± the
    /// scales `[1, 1, 0.5, w2_scale, 0.1, w3_scale, 0.1]`, from `seed`.
    pub(crate) fn random_head(d: HeadDims, seed: u64, w2_scale: f32, w3_scale: f32) -> [Vec<f32>; 7] {
        let (g, b, k, a, h) = (d.groups, d.obs, d.rows_per_obs, d.act, d.hidden);
        let mut s = seed;
        let mut draw = |n: usize, scale: f32| -> Vec<f32> {
            (0..n)
                .map(|_| {
                    s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    ((s >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 2.0 * scale
                })
                .collect()
        };
        [
            draw(g * b * h, 1.0),
            draw(g * b * k * a, 1.0),
            draw(g * a * h, 0.5),
            draw(g * h * h, w2_scale),
            draw(g * h, 0.1),
            draw(g * h, w3_scale),
            draw(g, 0.1),
        ]
    }

    /// The parameters among [`random_head`]'s inputs.
    pub(crate) fn params_of(v: &[Vec<f32>; 7]) -> HeadParams<'_> {
        HeadParams {
            wa: &v[2],
            w2: &v[3],
            b2: &v[4],
            w3: &v[5],
            b3: &v[6],
        }
    }

    /// The kernel's values, checked against the f64 reference.
    fn check_with(h: usize, kernel: Kernel) -> Vec<f32> {
        let d = HeadDims {
            groups: 3,
            obs: 7,
            rows_per_obs: 7,
            act: 4,
            hidden: h,
        };
        let v = random_head(d, 12345, 0.2, 0.3);
        let (ho, x, p) = (&v[0], &v[1], params_of(&v));
        let mut q = vec![0f32; d.groups * d.obs * d.rows_per_obs];
        kernel(d, ho, x, &p, &mut q);
        let want = reference(d, ho, x, &p);
        let mut spread = 0f64;
        for (i, (&got, &w)) in q.iter().zip(&want).enumerate() {
            assert!((got as f64 - w).abs() < 1e-4 * (1.0 + w.abs()), "row {i}: {got} vs {w}");
            spread = spread.max((w - want[0]).abs());
        }
        assert!(spread > 1e-2, "the rows differ");
        q
    }

    #[test]
    fn vector_width_matches_the_f64_reference() {
        check(64);
    }

    /// Every path this processor can run, forced, on the same inputs; the paths
    /// agree with each other to rounding.
    #[test]
    fn every_kernel_path_matches_the_f64_reference() {
        check_with(64, values_any);
        let mut runs = Vec::new();
        for path in KernelPath::ALL.into_iter().filter(|p| p.available()) {
            let kernel: Kernel = match path {
                KernelPath::Avx512 => |d, ho, x, p, q| head_values_with(KernelPath::Avx512, d, ho, x, p, q),
                KernelPath::Avx2 => |d, ho, x, p, q| head_values_with(KernelPath::Avx2, d, ho, x, p, q),
                KernelPath::Portable => |d, ho, x, p, q| head_values_with(KernelPath::Portable, d, ho, x, p, q),
            };
            runs.push((path, check_with(64, kernel)));
        }
        assert!(runs.iter().any(|(p, _)| *p == KernelPath::Portable));
        let (_, base) = &runs[0];
        for (path, q) in &runs {
            for (a, b) in q.iter().zip(base) {
                assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "{}: {a} vs {b}", path.name());
            }
        }
    }

    #[test]
    fn kernel_path_names_parse_or_name_the_variable() {
        let e = KernelPath::parse("bogus").unwrap_err();
        assert!(e.contains("MACCA_KERNEL=bogus") && e.contains("portable"), "{e}");
        assert_eq!(KernelPath::parse("portable"), Ok(KernelPath::Portable));
        assert_eq!(KernelPath::parse(""), Ok(KernelPath::best()));
        assert!(KernelPath::best().available());
        for p in KernelPath::ALL {
            match KernelPath::parse(p.name()) {
                Ok(q) => assert!(q == p && p.available()),
                Err(e) => assert!(!p.available() && e.contains("cannot run"), "{e}"),
            }
        }
    }

    /// Split between threads, every value is the one the single thread gives.
    #[test]
    fn threads_give_the_same_values() {
        let one = check_with(64, head_values);
        let split: [Kernel; 3] = [
            |d, ho, x, p, q| head_values_on(d, ho, x, p, q, 2),
            |d, ho, x, p, q| head_values_on(d, ho, x, p, q, 3),
            |d, ho, x, p, q| head_values_on(d, ho, x, p, q, 8),
        ];
        for (t, kernel) in split.into_iter().enumerate() {
            assert_eq!(check_with(64, kernel), one, "split {t}");
        }
    }

    #[test]
    fn any_width_matches_the_f64_reference() {
        check(24);
    }
}
