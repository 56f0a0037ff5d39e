//! Speed of one causal-model training step and one `assign` call on
//! CN-shaped data (3 agents, `D_s = 54`, `D_a = 6`).

use std::time::Instant;

use serde::Serialize;
use tch::{Device, Kind, Tensor};

use crate::config::{CausalConfig, Graph};
use crate::data::ModelDims;
use crate::model::CausalModel;
use crate::CausalError;

/// Timings of [`bench`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BenchReport {
    pub threads: usize,
    pub batch: usize,
    pub graph: String,
    /// Milliseconds per training step (forward, backward, Adam), mean over the timed steps.
    pub step_ms: f64,
    /// Milliseconds per `assign` call on a batch of the same size.
    pub assign_ms: f64,
    /// Timed steps and calls.
    pub iterations: usize,
    /// Approximate floating-point operations of one training step.
    pub step_gflop: f64,
}

impl BenchReport {
    pub fn line(&self) -> String {
        format!(
            "bench causal: cn shape (3 agents, D_s 54, D_a 6), graph {}, batch {}, {} thread(s): {:.2} ms per training step \
             ({:.1} GFLOP/s on ~{:.2} GFLOP), {:.2} ms per assign call ({} iterations)",
            self.graph,
            self.batch,
            self.threads,
            self.step_ms,
            self.step_gflop / (self.step_ms / 1e3),
            self.step_gflop,
            self.assign_ms,
            self.iterations
        )
    }
}

/// Times `iterations` training steps and `assign` calls (after a warm-up) of
/// a model with `cfg`'s sizes on random CN-shaped batches of `cfg.batch_size`,
/// with `threads` libtorch threads.
pub fn bench(cfg: &CausalConfig, threads: usize, iterations: usize) -> Result<BenchReport, CausalError> {
    if threads == 0 || iterations == 0 {
        return Err(CausalError::BadInput(
            "bench causal: --threads and --iterations must be at least 1".into(),
        ));
    }
    macca_nn::set_threads(threads);
    let dims = ModelDims {
        n_agents: 3,
        state_dim: 54,
        action_dim: 6,
        agent_action_dim: 2,
        discrete: false,
    };
    let names = |p: &str, n: usize| (0..n).map(|k| format!("{p}{k}")).collect::<Vec<_>>();
    let mut model = CausalModel::new(dims, cfg, names("s", 54), names("a", 6))?;
    let b = cfg.batch_size as i64;
    let opts = (Kind::Float, Device::Cpu);
    let batches: Vec<(Tensor, Tensor, Tensor)> = (0..4)
        .map(|_| {
            let s = Tensor::randn([b, 54], opts);
            let a = Tensor::rand([b, 6], opts) * 2.0 - 1.0;
            let r = Tensor::randn([b], opts);
            (s, a, r)
        })
        .collect();
    for (s, a, r) in &batches {
        model.train_step(s, a, r)?;
        let _ = model.assign(s, a);
    }
    let start = Instant::now();
    for k in 0..iterations {
        let (s, a, r) = &batches[k % batches.len()];
        model.train_step(s, a, r)?;
    }
    let step_ms = start.elapsed().as_secs_f64() * 1e3 / iterations as f64;
    let start = Instant::now();
    for k in 0..iterations {
        let (s, a, _) = &batches[k % batches.len()];
        let r = model.assign(s, a);
        let _ = r.sum(Kind::Float).double_value(&[]);
    }
    let assign_ms = start.elapsed().as_secs_f64() * 1e3 / iterations as f64;
    // Forward FLOPs per row (2 per multiply-add), training ~3x forward.
    let (d, n) = (60.0, 3.0);
    let h = cfg.hidden as f64;
    let mh = cfg.mask_hidden as f64;
    let reward = 2.0 * ((d + n) * h + 2.0 * h * h + h);
    let mask = if cfg.graph == Graph::Dynamic {
        2.0 * ((d + n) * mh + mh * mh + mh * d)
    } else {
        0.0
    };
    let step_gflop = 3.0 * (reward + mask) * (b as f64) * n / 1e9;
    Ok(BenchReport {
        threads,
        batch: cfg.batch_size,
        graph: cfg.graph.name().into(),
        step_ms,
        assign_ms,
        iterations,
        step_gflop,
    })
}
