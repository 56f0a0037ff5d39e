//! The experiments behind the defaults (see the crate documentation): fits a
//! synthetic task and scores it against its true parents.
//!
//! `cargo run --release -p macca-causal --example explore -- TASK TRANSITIONS [key=value ...]`
//! with configuration overrides as in `--set` (e.g. `mask_train=soft`,
//! `own_actions=false`); `THREADS` (default 2) and `NOISE` from the environment.
use macca_causal::*;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let task = SynthTask::from_name(&args[0]).unwrap();
    let t: usize = args[1].parse().unwrap();
    let threads: usize = std::env::var("THREADS").ok().and_then(|v| v.parse().ok()).unwrap_or(2);
    set_threads(threads);
    let noise: f64 = std::env::var("NOISE")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(SYNTH_NOISE);
    let ds = synth(task, t, 0, noise).unwrap();
    let mut v = serde_json::to_value(CausalConfig::for_tier(macca_data::Tier::Synthetic)).unwrap();
    for kv in &args[2..] {
        let (k, val) = kv.split_once('=').unwrap();
        let j = serde_json::from_str(val).unwrap_or(serde_json::Value::String(val.into()));
        v[k] = j;
    }
    let cfg: CausalConfig = serde_json::from_value(v).unwrap();
    let start = std::time::Instant::now();
    struct P;
    impl FitProgress for P {
        fn step(&mut self, m: &StepMetrics, _t: usize) {
            if m.step.is_multiple_of(1000) {
                eprintln!(
                    "step {} loss {:.5} mse {:.5} reg {:.5} ms {:.3} ma {:.3}",
                    m.step, m.loss, m.mse, m.reg, m.mask_state, m.mask_action
                );
            }
        }
    }
    let r = fit(&ds, &cfg, None, &mut P).unwrap();
    let fit_s = start.elapsed().as_secs_f64();
    for (i, row) in r.masks.state_to_reward.soft.iter().enumerate() {
        let s: Vec<String> = row.iter().map(|v| format!("{:.2}", v)).collect();
        let a: Vec<String> = r.masks.action_to_reward.soft[i]
            .iter()
            .map(|v| format!("{:.2}", v))
            .collect();
        eprintln!("agent {i}: s [{}] a [{}]", s.join(" "), a.join(" "));
    }
    let e = evaluate(
        &r.model,
        &r.masks,
        &macca_causal::DatasetTensors::of(&ds),
        ("mem", "synth"),
        &cfg,
        &mut NoProgress,
    )
    .unwrap();
    println!(
        "{} T={t} {:?}: F1 {:.3} (P {:.3} R {:.3}) mse {:.5} raw {:.5} ref {:.5} ratio {:.2} team {:.5} rho {:.3}/{:.3} ind {:?} fit {:.1}s total {:.1}s",
        task.name(), args[2..].join(" "), e.union.f1, e.union.precision, e.union.recall, e.per_agent_mse, e.per_agent_mse_raw,
        e.reference_mse, e.ratio, e.team_mse, r.masks.rho_sr, r.masks.rho_ar, e.permutation, fit_s, start.elapsed().as_secs_f64()
    );
}
