//! `macca quickstart`: the whole pipeline on built-in defaults, ending with
//! what MACCA does. It checks the simulator against the committed reference
//! trajectories, rolls out every scenario, collects a CN-Expert dataset with the
//! shipped behaviour policy, fits the causal model on it (with its heatmaps),
//! then trains OMAR on the team reward, MACCA-OMAR on the rewards the fitted
//! model assigns, and GT-OMAR on the true individual rewards (the oracle), and
//! prints their scores beside the full runs' (results/rewards.csv), with one
//! figure of the three learning curves side by side.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Result;
use clap::Args;
use macca_causal::fit_run::fit_run_dir;
use macca_causal::{CausalConfig, DatasetTensors, NoProgress};
use macca_data::{Dataset, EnvId, Tier};
use macca_envs::Scenario;
use macca_learn::records::read_curve;
use macca_learn::RunSummary;

use crate::config::Options;
use crate::env_cmd::{check_report, default_reference, random_returns};
use crate::train_cmd::{train_run, TrainArgs};

#[derive(Args)]
pub(crate) struct QuickstartArgs {
    /// Reference trajectories to check against (default: the repository's copy).
    #[arg(long, default_value_os_t = default_reference())]
    reference: PathBuf,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Where the quickstart writes its dataset, runs and figures.
    #[arg(long, default_value = "runs/quickstart")]
    out: PathBuf,
    /// Transitions of the CN-Expert dataset.
    #[arg(long, default_value_t = 1_000_000)]
    transitions: usize,
    /// Training steps of the causal model (the default fit's 8,000; fewer keep
    /// its warm-up and ramp in proportion).
    #[arg(long, default_value_t = 8_000)]
    fit_steps: usize,
    /// Update rounds of each learner run (the full runs are 2,001).
    #[arg(long, default_value_t = 400)]
    rounds: usize,
    /// Leave out the oracle run (GT-OMAR, on the true individual rewards).
    #[arg(long)]
    no_oracle: bool,
    /// libtorch threads.
    #[arg(long, default_value_t = 2, value_parser = crate::config::threads_arg)]
    threads: usize,
}

/// The committed record of the full runs' curves: `results/curves.json.gz` of the checkout.
fn full_runs() -> Option<Vec<macca_report::Run>> {
    let rel = Path::new("results/curves.json.gz");
    let p = if rel.exists() {
        rel.to_path_buf()
    } else {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../results/curves.json.gz")
    };
    macca_report::record::read(&p).ok()
}

/// The full runs' final scores of `column` on CN-Expert: `mean ± std (k seeds)`.
fn full_cell(runs: &[macca_report::Run], column: &str) -> Option<String> {
    let v: Vec<f64> = runs
        .iter()
        .filter(|r| r.summary.env == "cn" && r.summary.tier == Tier::Expert)
        .filter(|r| macca_report::runs::column_of(&r.summary, "rewards") == column)
        .filter_map(|r| r.summary.final_score)
        .collect();
    (!v.is_empty()).then(|| format!("{} ({} seeds)", macca_report::cells::mean_pm_std(&v, 1), v.len()))
}

pub(crate) fn quickstart(a: QuickstartArgs) -> Result<ExitCode> {
    let start = Instant::now();
    say!("== conformance against the Python fork ({})", a.reference.display());
    let conforms = check_report(&a.reference, 1e-6, None)?;
    say!("== random-policy episodes (1,000 per scenario, seed {})", a.seed);
    for id in EnvId::names() {
        let (mean, std) = random_returns(Scenario::from_id(id)?, 1000, a.seed)?;
        say!("{id:>9}: evaluation-metric return {mean:8.2} ± {std:.2}");
    }
    say!("== environment speed (1 thread)");
    crate::bench::bench_env("cn", 4096, 1, 1.0)?;
    say!(
        "== a CN-Expert dataset of {} transitions from the shipped behaviour policy",
        a.transitions
    );
    let ds_dir = a.out.join("cn-expert");
    crate::behaviour_cmd::collect_into(EnvId::Cn, Tier::Expert, a.transitions, a.seed, &ds_dir)?;
    say!("== the causal model on it ({} steps), with its heatmaps", a.fit_steps);
    let options = |sets: Vec<String>| Options {
        config: None,
        sets,
        threads: a.threads,
    };
    options(vec![]).set_threads()?;
    let causal = a.out.join("causal");
    let mut cfg = CausalConfig::for_tier(Tier::Expert).with_steps(a.fit_steps);
    cfg.seed = a.seed;
    cfg.checkpoint_every = a.fit_steps.max(1);
    let data = DatasetTensors::new(Dataset::load(&ds_dir)?);
    let fit_start = Instant::now();
    let fit = fit_run_dir(&data, &cfg, &causal, true, &mut NoProgress)?;
    drop(data);
    let masks = fit.masks();
    say!(
        "fitted in {:.0} s: team-reward MSE {:.3}, per-agent MSE against the true rewards {}, rho_sr {:.2}, rho_ar {:.2}",
        fit_start.elapsed().as_secs_f64(),
        masks.team_mse,
        masks
            .individual_mse
            .as_ref()
            .map(|v| v.iter().map(|x| format!("{x:.3}")).collect::<Vec<_>>().join("/"))
            .unwrap_or_else(|| "n/a".into()),
        masks.rho_sr,
        masks.rho_ar
    );
    let plots = macca_causal::plot::plot_run(&causal, &causal.join("plots"))?;
    for f in &plots.files {
        say!("heatmap: {}", f.display());
    }
    say!(
        "== OMAR on the team reward, MACCA-OMAR on the rewards of that model{}: {} update rounds each",
        if a.no_oracle {
            ""
        } else {
            ", GT-OMAR on the true rewards"
        },
        a.rounds
    );
    let mut runs: Vec<(&str, String, Option<PathBuf>, Vec<String>)> = vec![
        ("team", "omar-team".into(), None, vec![]),
        (
            "macca",
            "omar-macca".into(),
            Some(causal.clone()),
            vec!["schedule=\"tcb\"".into()],
        ),
    ];
    if !a.no_oracle {
        runs.push(("individual", "omar-individual".into(), None, vec![]));
    }
    let mut done: Vec<(RunSummary, PathBuf)> = Vec::new();
    for (reward, dir, init, extra) in runs {
        let mut sets = vec![format!("rounds={}", a.rounds), "eval_every=20".into()];
        sets.extend(extra);
        let args = TrainArgs {
            algo: Some("omar".into()),
            reward: Some(reward.into()),
            dataset: ds_dir.clone(),
            seed: Some(a.seed),
            out: a.out.join(dir),
            causal: init,
            options: options(sets),
            fresh: true,
            quiet: true,
            stop_after: None,
        };
        let (s, _) = train_run(&args)?;
        say!(
            "{:>10}: final normalised score {:6.1} (return {:.1}), best {:6.1}, {:.0} s",
            s.column,
            s.final_score.unwrap_or(f64::NAN),
            s.final_return,
            s.best_score.unwrap_or(f64::NAN),
            s.seconds
        );
        done.push((s, args.out));
    }
    let curves: Vec<(String, Vec<macca_learn::EvalRow>)> = done
        .iter()
        .map(|(s, d)| Ok((s.column.clone(), read_curve(d)?)))
        .collect::<Result<_>>()?;
    let panels: Vec<(&str, Vec<&[macca_learn::EvalRow]>)> =
        curves.iter().map(|(c, v)| (c.as_str(), vec![v.as_slice()])).collect();
    let refs: Vec<(&str, &[&[macca_learn::EvalRow]])> = panels.iter().map(|(c, v)| (*c, v.as_slice())).collect();
    let figure = a.out.join("learning-curves.png");
    macca_report::plot::side_by_side(&figure, &refs)?;
    say!("== what MACCA does here");
    let score = |col: &str| {
        done.iter()
            .find(|(s, _)| s.column == col)
            .and_then(|(s, _)| s.final_score)
    };
    let full = full_runs();
    for col in ["OMAR", "MACCA-OMAR", "GT-OMAR"] {
        if let Some(v) = score(col) {
            let f = full
                .as_deref()
                .and_then(|runs| full_cell(runs, col))
                .map(|c| format!("; the full runs (2,001 rounds, TCPA, results/): {c}"))
                .unwrap_or_default();
            say!("{col:>10}: {v:6.1} after {} rounds, seed {}{f}", a.rounds, a.seed);
        }
    }
    if let (Some(m), Some(o)) = (score("MACCA-OMAR"), score("OMAR")) {
        if m > o + 20.0 {
            say!(
                "MACCA-OMAR is {:.1} points above OMAR: the individual rewards the causal model assigns let each \
                 agent learn its own part of the team reward, as in the full runs.",
                m - o
            );
        } else {
            say!(
                "these short runs do not show MACCA's effect (MACCA-OMAR {m:.1}, OMAR {o:.1}); the full runs above \
                 do, over 5 seeds."
            );
        }
    }
    say!("learning curves: {}", figure.display());
    say!(
        "runs in {} (metrics.jsonl, summary.json, curve.png); the causal model and heatmaps in {}; {:.0} s in all",
        a.out.display(),
        causal.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(if conforms { ExitCode::SUCCESS } else { ExitCode::from(1) })
}
