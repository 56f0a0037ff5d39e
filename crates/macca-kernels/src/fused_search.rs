//! OMAR's zeroth-order search on the first heads of twin critics, fused.
//!
//! For agent `g`, observation `b` and iteration `t`, with `K` samples of `A`
//! action features:
//!   â_j = clip(ε_{t,j} σ + μ, ±1)                      (μ = μ0, σ = σ0 at first)
//!   q_j = Q_g(o_b, â_j)                                (the fused head)
//!   w = softmax_j q_j,  μ ← Σ_j w_j â_j,  σ ← sqrt(mean_j (â_j − μ)²)
//! The critic's input BatchNorm normalises the action features with the mean
//! and biased variance of all `B K` samples of the agent: that sum crosses
//! observations, so each iteration is one parallel pass over fixed chunks of
//! observations (values, softmax, the new μ and σ, the next samples and the
//! chunk's share of their statistics), and between passes the statistics fold
//! into the first layer's action weights,
//!   ((â − m) r γ + β) W_a = â (r γ ⊙ W_a) + (β − m r γ) W_a,  r = 1/sqrt(v + eps),
//! a handful of numbers per agent. The chunks do not depend on the thread
//! count, and their sums are added in order, so neither do the numbers.
//! Against the search in libtorch ops the numbers agree to rounding (the
//! statistics are summed in `f64`, the softmax's `exp` is the standard one).

use std::sync::Mutex;

use crate::fused::head_values;
use crate::head::{HeadDims, HeadParams};

/// Observations per chunk: fixed, so that the chunks (and the order in which
/// their statistics are added) are the same on any thread count.
const CHUNK: usize = 32;

/// The shapes of one search: `N` agents, `B` observations, `K` samples of `A`
/// action features, `H` hidden units, `iters` iterations.
#[derive(Clone, Copy, Debug)]
pub struct SearchDims {
    pub agents: usize,
    pub obs: usize,
    pub samples: usize,
    pub act: usize,
    pub hidden: usize,
    pub iters: usize,
}

/// The first heads' inputs, row-major: `ho` `[N, B, H]` (the observations'
/// half of the first layer, bias included), `wa` `[N, A, H]` (the first
/// layer's action weights), the action features' BatchNorm `gamma`, `beta`
/// `[N, A]` and `eps` (`None`: no input BatchNorm), and the hidden layers
/// (`w2` ... `b3` as in [`HeadParams`], `N` groups).
pub struct SearchParams<'a> {
    pub ho: &'a [f32],
    pub wa: &'a [f32],
    pub norm: Option<(&'a [f32], &'a [f32], f64)>,
    pub w2: &'a [f32],
    pub b2: &'a [f32],
    pub w3: &'a [f32],
    pub b3: &'a [f32],
}

/// What a search returns: the last iteration's samples `[N, B, K, A]` and
/// values `[N, B, K]`, and every iteration's BatchNorm statistics of its
/// samples, the mean and the biased variance `[N, A]` (for the running
/// statistics; empty without BatchNorm).
pub struct SearchOut {
    pub samples: Vec<f32>,
    pub values: Vec<f32>,
    pub stats: Vec<(Vec<f32>, Vec<f32>)>,
}

/// One chunk's slices of the search's buffers.
struct Chunk<'a> {
    agent: usize,
    b0: usize,
    len: usize,
    x: &'a mut [f32],
    q: &'a mut [f32],
    mu: &'a mut [f32],
    sigma: &'a mut [f32],
    ho: &'a mut [f32],
}

/// Runs the search from `mu0`, `sigma0` with `noise[t]` `[N, B, K, A]` the
/// standard normal draws of iteration `t`, the chunks spread over `threads`
/// threads; `side` runs beside the first iteration's pass as one more task
/// ([`crate::pool::parallel_map_beside`]; on one thread, first).
pub fn search<S: Send>(
    d: SearchDims,
    p: &SearchParams,
    noise: &[&[f32]],
    mu0: f32,
    sigma0: f32,
    threads: usize,
    side: impl FnOnce() -> S + Send,
) -> (SearchOut, S) {
    let (n, b, k, a, h) = (d.agents, d.obs, d.samples, d.act, d.hidden);
    assert!(
        d.iters >= 1 && noise.len() == d.iters,
        "search: one noise draw per iteration"
    );
    for e in noise {
        assert_eq!(e.len(), n * b * k * a, "search: noise");
    }
    assert_eq!(p.ho.len(), n * b * h, "search: ho");
    assert_eq!(p.wa.len(), n * a * h, "search: wa");
    assert_eq!((p.w2.len(), p.b2.len()), (n * h * h, n * h), "search: w2, b2");
    assert_eq!((p.w3.len(), p.b3.len()), (n * h, n), "search: w3, b3");
    if let Some((g, bt, _)) = p.norm {
        assert_eq!((g.len(), bt.len()), (n * a, n * a), "search: gamma, beta");
    }
    let mut x = vec![0f32; n * b * k * a];
    let mut q = vec![0f32; n * b * k];
    let mut mu = vec![mu0; n * b * a];
    let mut sigma = vec![sigma0; n * b * a];
    let mut ho = vec![0f32; n * b * h];
    let chunks = split(d, &mut x, &mut q, &mut mu, &mut sigma, &mut ho);
    let threads = threads.max(1);
    // The first samples and their sums.
    let mut sums = crate::pool::parallel_map(chunks.len(), threads, |c| {
        let mut ch = chunks[c].lock().unwrap_or_else(|e| e.into_inner());
        next_samples(&mut ch, d, noise[0])
    });
    let mut stats = Vec::with_capacity(d.iters);
    let mut side = Some(side);
    let mut side_out = None;
    for t in 0..d.iters {
        let (mean, var) = combine(d, &sums);
        let (wa, shift) = fold(d, p, &mean, &var);
        if p.norm.is_some() {
            stats.push((mean, var));
        }
        let pass = |c: usize| {
            let mut ch = chunks[c].lock().unwrap_or_else(|e| e.into_inner());
            values_and_update(&mut ch, d, p, &wa, &shift, noise.get(t + 1).copied())
        };
        sums = match side.take() {
            Some(f) => {
                let (s, sums) = crate::pool::parallel_map_beside(chunks.len(), threads, f, pass);
                side_out = Some(s);
                sums
            }
            None => crate::pool::parallel_map(chunks.len(), threads, pass),
        };
    }
    drop(chunks);
    let out = SearchOut {
        samples: x,
        values: q,
        stats,
    };
    (out, side_out.expect("the first iteration ran the side"))
}

/// The buffers cut into chunks of [`CHUNK`] observations, agent by agent.
fn split<'a>(
    d: SearchDims,
    x: &'a mut [f32],
    q: &'a mut [f32],
    mu: &'a mut [f32],
    sigma: &'a mut [f32],
    ho: &'a mut [f32],
) -> Vec<Mutex<Chunk<'a>>> {
    let (b, k, a, h) = (d.obs, d.samples, d.act, d.hidden);
    let (mut x, mut q, mut mu, mut sigma, mut ho) = (x, q, mu, sigma, ho);
    let mut out = Vec::new();
    for agent in 0..d.agents {
        for b0 in (0..b).step_by(CHUNK) {
            let len = CHUNK.min(b - b0);
            let (xc, xr) = std::mem::take(&mut x).split_at_mut(len * k * a);
            let (qc, qr) = std::mem::take(&mut q).split_at_mut(len * k);
            let (mc, mr) = std::mem::take(&mut mu).split_at_mut(len * a);
            let (sc, sr) = std::mem::take(&mut sigma).split_at_mut(len * a);
            let (hc, hr) = std::mem::take(&mut ho).split_at_mut(len * h);
            (x, q, mu, sigma, ho) = (xr, qr, mr, sr, hr);
            out.push(Mutex::new(Chunk {
                agent,
                b0,
                len,
                x: xc,
                q: qc,
                mu: mc,
                sigma: sc,
                ho: hc,
            }));
        }
    }
    out
}

/// The chunk's samples `clip(ε σ + μ, ±1)` from its `μ`, `σ` and the noise
/// `eps` `[N, B, K, A]`; returns their per-feature sum and sum of squares.
fn next_samples(ch: &mut Chunk, d: SearchDims, eps: &[f32]) -> [Vec<f64>; 2] {
    let (b, k, a) = (d.obs, d.samples, d.act);
    let mut s1 = vec![0f64; a];
    let mut s2 = vec![0f64; a];
    for i in 0..ch.len {
        let o = (ch.agent * b + ch.b0 + i) * k * a;
        for r in 0..k {
            for f in 0..a {
                // Two roundings, as libtorch's `eps * sigma + mu` (no fused multiply-add).
                let prod = eps[o + r * a + f] * ch.sigma[i * a + f];
                let v = (prod + ch.mu[i * a + f]).clamp(-1.0, 1.0);
                ch.x[(i * k + r) * a + f] = v;
                s1[f] += v as f64;
                s2[f] += (v as f64) * (v as f64);
            }
        }
    }
    [s1, s2]
}

/// The mean and biased variance `[N, A]` of every agent's `B K` samples, from
/// the chunks' sums (agent by agent, as [`split`] cuts them) added in chunk order.
fn combine(d: SearchDims, parts: &[[Vec<f64>; 2]]) -> (Vec<f32>, Vec<f32>) {
    let (n, a) = (d.agents, d.act);
    let m = (d.obs * d.samples) as f64;
    let mut s1 = vec![0f64; n * a];
    let mut s2 = vec![0f64; n * a];
    for (c, part) in parts.iter().enumerate() {
        let g = c / d.obs.div_ceil(CHUNK);
        for f in 0..a {
            s1[g * a + f] += part[0][f];
            s2[g * a + f] += part[1][f];
        }
    }
    let mean: Vec<f64> = s1.iter().map(|s| s / m).collect();
    let var: Vec<f32> = s2
        .iter()
        .zip(&mean)
        .map(|(s, mu)| (s / m - mu * mu).max(0.0) as f32)
        .collect();
    (mean.into_iter().map(|v| v as f32).collect(), var)
}

/// The action weights with the BatchNorm folded in, `r γ ⊙ W_a` `[N, A, H]`,
/// and the shift `(β − m r γ) W_a` `[N, H]` the observations' half takes.
fn fold(d: SearchDims, p: &SearchParams, mean: &[f32], var: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let (n, a, h) = (d.agents, d.act, d.hidden);
    let Some((gamma, beta, eps)) = p.norm else {
        return (p.wa.to_vec(), vec![0f32; n * h]);
    };
    let mut wa = vec![0f32; n * a * h];
    let mut shift = vec![0f64; n * h];
    for g in 0..n {
        for f in 0..a {
            let j = g * a + f;
            let r = 1.0 / (var[j] as f64 + eps).sqrt();
            let scale = r * gamma[j] as f64;
            let off = beta[j] as f64 - mean[j] as f64 * scale;
            for u in 0..h {
                let w = p.wa[j * h + u] as f64;
                wa[j * h + u] = (w * scale) as f32;
                shift[g * h + u] += off * w;
            }
        }
    }
    (wa, shift.into_iter().map(|v| v as f32).collect())
}

/// The chunk's values with the folded weights; then, unless this is the last
/// iteration (`eps` `None`), the softmax weights, the new `μ`, `σ`, the next
/// samples, and their sums (empty on the last).
fn values_and_update(
    ch: &mut Chunk,
    d: SearchDims,
    p: &SearchParams,
    wa: &[f32],
    shift: &[f32],
    eps: Option<&[f32]>,
) -> [Vec<f64>; 2] {
    let (b, k, a, h) = (d.obs, d.samples, d.act, d.hidden);
    let g = ch.agent;
    let src = &p.ho[(g * b + ch.b0) * h..(g * b + ch.b0 + ch.len) * h];
    for (i, row) in ch.ho.chunks_exact_mut(h).enumerate() {
        for u in 0..h {
            row[u] = src[i * h + u] + shift[g * h + u];
        }
    }
    let hp = HeadParams {
        wa: &wa[g * a * h..(g + 1) * a * h],
        w2: &p.w2[g * h * h..(g + 1) * h * h],
        b2: &p.b2[g * h..(g + 1) * h],
        w3: &p.w3[g * h..(g + 1) * h],
        b3: &p.b3[g..g + 1],
    };
    let hd = HeadDims {
        groups: 1,
        obs: ch.len,
        rows_per_obs: k,
        act: a,
        hidden: h,
    };
    head_values(hd, ch.ho, ch.x, &hp, ch.q);
    let Some(eps) = eps else {
        return [Vec::new(), Vec::new()];
    };
    let mut w = vec![0f32; k];
    for i in 0..ch.len {
        let qi = &ch.q[i * k..(i + 1) * k];
        let top = qi.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let mut sum = 0f32;
        for (wj, &qj) in w.iter_mut().zip(qi) {
            *wj = (qj - top).exp();
            sum += *wj;
        }
        for wj in &mut w {
            *wj /= sum;
        }
        let xi = &ch.x[i * k * a..(i + 1) * k * a];
        for f in 0..a {
            let m: f32 = (0..k).map(|r| w[r] * xi[r * a + f]).sum();
            let v: f32 = (0..k).map(|r| (xi[r * a + f] - m).powi(2)).sum::<f32>() / k as f32;
            ch.mu[i * a + f] = m;
            ch.sigma[i * a + f] = v.sqrt();
        }
    }
    next_samples(ch, d, eps)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Random inputs of a search (a fixed LCG; values of the size the critics see).
    fn inputs(d: SearchDims, seed: u64) -> (Vec<Vec<f32>>, Vec<Vec<f32>>) {
        let mut s = seed;
        let mut next = move || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        };
        let (n, b, k, a, h) = (d.agents, d.obs, d.samples, d.act, d.hidden);
        let mut v = |len: usize, scale: f32| (0..len).map(|_| next() * scale).collect::<Vec<f32>>();
        let params = vec![
            v(n * b * h, 1.0),
            v(n * a * h, 0.5),
            v(n * a, 0.3).into_iter().map(|x| 1.0 + x).collect(),
            v(n * a, 0.2),
            v(n * h * h, 0.2),
            v(n * h, 0.1),
            v(n * h, 0.3),
            v(n, 0.1),
        ];
        let noise = (0..d.iters).map(|_| v(n * b * k * a, 1.7)).collect();
        (params, noise)
    }

    fn run(d: SearchDims, norm: bool, threads: usize) -> (SearchOut, usize) {
        let (pv, noise) = inputs(d, 11);
        let p = SearchParams {
            ho: &pv[0],
            wa: &pv[1],
            norm: norm.then(|| (&pv[2][..], &pv[3][..], 1e-5)),
            w2: &pv[4],
            b2: &pv[5],
            w3: &pv[6],
            b3: &pv[7],
        };
        let eps: Vec<&[f32]> = noise.iter().map(|e| &e[..]).collect();
        search(d, &p, &eps, 0.0, 2.0, threads, || 7usize)
    }

    /// The numbers do not depend on the thread count (the chunks and the order
    /// their sums are added in are fixed), with and without BatchNorm, for the
    /// vector kernel's width and another, and a batch that is not a multiple
    /// of the chunk; the side runs once and its result comes back.
    #[test]
    fn threads_give_the_same_numbers() {
        for (h, norm) in [(64, true), (64, false), (24, true)] {
            let d = SearchDims {
                agents: 2,
                obs: 70,
                samples: 10,
                act: 3,
                hidden: h,
                iters: 3,
            };
            let (one, s1) = run(d, norm, 1);
            assert_eq!(s1, 7);
            assert_eq!(one.stats.len(), if norm { 3 } else { 0 });
            for t in [2, 3] {
                let (more, st) = run(d, norm, t);
                assert_eq!(st, 7);
                assert_eq!(one.samples, more.samples, "samples, {t} threads");
                assert_eq!(one.values, more.values, "values, {t} threads");
                assert_eq!(one.stats, more.stats, "statistics, {t} threads");
            }
            // The search moved: the last samples are not the first ones' clip of the noise
            // alone, and lie in the box.
            assert!(one.samples.iter().all(|x| (-1.0..=1.0).contains(x)));
            assert!(one.values.iter().any(|&v| v != one.values[0]));
        }
    }

    /// The statistics are those of the samples each iteration drew: the last
    /// iteration's equal the mean and biased variance of the samples returned.
    #[test]
    fn the_last_statistics_are_the_returned_samples() {
        let d = SearchDims {
            agents: 3,
            obs: 40,
            samples: 6,
            act: 2,
            hidden: 64,
            iters: 2,
        };
        let (out, _) = run(d, true, 2);
        let (mean, var) = out.stats.last().unwrap();
        let m = (d.obs * d.samples) as f64;
        for g in 0..d.agents {
            for f in 0..d.act {
                let xs: Vec<f64> = (0..d.obs * d.samples)
                    .map(|r| out.samples[(g * d.obs * d.samples + r) * d.act + f] as f64)
                    .collect();
                let mu = xs.iter().sum::<f64>() / m;
                let v = xs.iter().map(|x| (x - mu).powi(2)).sum::<f64>() / m;
                assert!((mean[g * d.act + f] as f64 - mu).abs() < 1e-6);
                assert!((var[g * d.act + f] as f64 - v).abs() < 1e-6);
            }
        }
    }
}
