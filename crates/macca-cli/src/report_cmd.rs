//! `macca table`, `macca record` and `macca figure`: the paper's tables, the
//! compact record of every run's curve, and learning-curve figures.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::Args;
use macca_learn::EvalRow;
use macca_report::Pick;

use crate::bad_input;

#[derive(Args)]
pub(crate) struct TableArgs {
    /// Run directories or folders holding them (searched recursively for
    /// summary.json), marl-eval JSON files written by `macca table --marl-eval`
    /// and curve records (`.json.gz`, from `macca record`); the last two for the
    /// layouts mpe and rewards.
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// mpe (the paper's Table 1 columns), rewards (every reward mode found), or an
    /// ablation: lambda1, lambda2 (scores over training with density rates), h,
    /// graph, schedule (TCB vs TCPA), sparse (cn-sparse returns); on SMAC runs
    /// credit-baselines (the paper's Table 3: win rates beside the paper's) and
    /// credit-baselines-returns (its mean returns).
    #[arg(long, default_value = "mpe")]
    pub layout: String,
    /// Only these rows, as ENV-TIER names (comma-separated, e.g. cn-expert,pp-expert).
    #[arg(long, value_delimiter = ',')]
    pub tasks: Option<Vec<String>>,
    /// Output path without extension: writes OUT.md and OUT.csv.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// With --out: also OUT.marl-eval.json (every seed's curve).
    #[arg(long)]
    pub marl_eval: bool,
    /// With --out: also OUT-curves/ with a learning-curve PNG per cell.
    #[arg(long)]
    pub curves: bool,
    /// Use each run's best evaluation instead of its final one.
    #[arg(long)]
    pub best: bool,
    /// Use the mean of each run's last K evaluations instead of its final one.
    #[arg(long, value_name = "K")]
    pub last: Option<usize>,
}

pub(crate) fn table(args: TableArgs) -> Result<ExitCode> {
    let runs = macca_report::read_inputs(&args.runs)?;
    let pick = Pick::new(args.best, args.last)?;
    let t = macca_report::build(&runs, &args.layout, pick, args.tasks.as_deref())?;
    say!("{}", t.markdown.trim_end_matches('\n'));
    if (args.marl_eval || args.curves) && args.out.is_none() {
        return Err(bad_input(
            "--marl-eval and --curves write next to --out, which is missing",
        ));
    }
    if let Some(o) = &args.out {
        if let Some(dir) = o.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", dir.display()))?;
        }
        let w = |ext: &str, text: &str| -> Result<()> {
            let p = PathBuf::from(format!("{}.{ext}", o.display()));
            macca_data::write_atomic(&p, text.as_bytes())?;
            say!("wrote {}", p.display());
            Ok(())
        };
        w("md", &t.markdown)?;
        w("csv", &t.csv)?;
        if args.marl_eval {
            w("marl-eval.json", &serde_json::to_string_pretty(&t.marl_eval)?)?;
        }
        if args.curves {
            let dir = PathBuf::from(format!("{}-curves", o.display()));
            let n = macca_report::plot::table_curves(&dir, &t)?;
            say!("wrote {n} figures in {}", dir.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(Args)]
pub(crate) struct RecordArgs {
    /// Run directories, marl-eval JSON files and earlier records to pack.
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// The record to write (gzip'd JSON, `.json.gz`); it may be one of the inputs.
    #[arg(long)]
    pub out: PathBuf,
}

pub(crate) fn record(args: RecordArgs) -> Result<ExitCode> {
    let runs = macca_report::read_inputs(&args.inputs)?;
    let n = macca_report::record::write(&args.out, &runs)?;
    let bytes = std::fs::metadata(&args.out).map(|m| m.len()).unwrap_or(0);
    say!(
        "wrote {}: {n} runs ({} read), {:.2} MB",
        args.out.display(),
        runs.len(),
        bytes as f64 / 1e6
    );
    Ok(ExitCode::SUCCESS)
}

#[derive(Args)]
pub(crate) struct FigureArgs {
    /// Run directories, marl-eval JSON files or curve records, as `macca table` takes them.
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// The table row, e.g. Exp(CN).
    #[arg(long)]
    pub row: String,
    /// The columns to draw side by side, comma-separated (e.g. OMAR,MACCA-OMAR,GT-OMAR).
    #[arg(long, value_delimiter = ',', required = true)]
    pub columns: Vec<String>,
    /// The PNG to write.
    #[arg(long)]
    pub out: PathBuf,
}

/// `macca figure`: the learning curves of some cells of one row, side by side.
pub(crate) fn figure(args: FigureArgs) -> Result<ExitCode> {
    let runs = macca_report::read_inputs(&args.runs)?;
    let mut panels: Vec<(String, Vec<&[EvalRow]>)> = Vec::new();
    for col in &args.columns {
        let curves: Vec<&[EvalRow]> = runs
            .iter()
            .filter(|r| {
                macca_report::cells::row_name(&r.summary.env, r.summary.tier) == args.row
                    && macca_report::runs::column_of(&r.summary, "rewards") == *col
            })
            .map(|r| r.curve.as_slice())
            .collect();
        if curves.is_empty() {
            return Err(bad_input(format!(
                "--columns: no run of {col} on {} in the inputs",
                args.row
            )));
        }
        let seeds = curves.len();
        panels.push((
            format!(
                "{col} on {} ({seeds} seed{})",
                args.row,
                if seeds == 1 { "" } else { "s" }
            ),
            curves,
        ));
    }
    let refs: Vec<(&str, &[&[EvalRow]])> = panels.iter().map(|(t, c)| (t.as_str(), c.as_slice())).collect();
    if let Some(dir) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", dir.display()))?;
    }
    macca_report::plot::side_by_side(&args.out, &refs)?;
    say!("wrote {}", args.out.display());
    Ok(ExitCode::SUCCESS)
}
