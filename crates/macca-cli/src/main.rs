//! `macca`: the command-line tool. Thin: parsing, printing, exit codes.

/// `say!` that ignores a closed standard output (`macca ... | head`): what a
/// command prints is a report, and the files it writes must not stop half-way
/// because a reader went away.
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($arg)*);
    }};
}

mod behaviour_cmd;
mod bench;
mod causal_cmd;
mod config;
mod dataset_cmd;
mod env_cmd;
mod progress;
mod quickstart;
mod report_cmd;
mod signals;
mod sweep_cmd;
mod train_cmd;

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use macca_envs::ErrorKind;

/// Offline multi-agent reinforcement learning with causal credit assignment.
#[derive(Parser)]
#[command(name = "macca", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The main job on built-in defaults (see README).
    Quickstart(quickstart::QuickstartArgs),
    /// Particle environments: conformance check, replay, description.
    #[command(subcommand)]
    Env(env_cmd::EnvCommand),
    /// Behaviour policies (online MATD3) for the dataset tiers.
    #[command(subcommand)]
    Behaviour(behaviour_cmd::BehaviourCommand),
    /// Collects a dataset tier with the behaviour policies.
    Collect(behaviour_cmd::CollectArgs),
    /// Datasets: inspect, validate, import, export.
    #[command(subcommand)]
    Dataset(dataset_cmd::DatasetCommand),
    /// The MACCA causal model: fit, plot, synthetic ground truth, evaluation.
    #[command(subcommand)]
    Causal(causal_cmd::CausalCommand),
    /// Trains an offline learner (I-CQL, OMAR, MA-ICQ) on team, true or MACCA rewards.
    Train(train_cmd::TrainArgs),
    /// Trains a grid of runs (algorithms x reward modes x datasets x seeds), resumably.
    Sweep(sweep_cmd::SweepArgs),
    /// Tables of finished runs (the paper's Table 1 layout, and others).
    Table(report_cmd::TableArgs),
    /// Packs the curves of finished runs into one compact record (gzip'd JSON).
    Record(report_cmd::RecordArgs),
    /// Draws the learning curves of some cells of one table row side by side (PNG).
    Figure(report_cmd::FigureArgs),
    /// Benchmarks.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
}

/// An error caused by the user's input (exit code 2) that no library raised.
#[derive(Debug)]
pub(crate) struct BadInput(pub String);

impl std::fmt::Display for BadInput {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}
impl std::error::Error for BadInput {}

/// Marks an error as bad input.
pub(crate) fn bad_input(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow::Error::new(BadInput(e.to_string()))
}

/// A message of the given kind (a library error reworded for the command).
#[derive(Debug)]
pub(crate) struct Kinded(ErrorKind, String);
impl std::fmt::Display for Kinded {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.1)
    }
}
impl std::error::Error for Kinded {}

/// `msg` as an error of `kind`.
pub(crate) fn kinded(kind: ErrorKind, msg: impl std::fmt::Display) -> anyhow::Error {
    anyhow::Error::new(Kinded(kind, msg.to_string()))
}

/// An error's one line: its message, then each cause in its chain that the
/// message does not already say.
fn one_line(e: &anyhow::Error) -> String {
    let mut msg = String::new();
    for c in e.chain() {
        let part = c.to_string().replace('\n', " ");
        if msg.contains(part.trim()) {
            continue;
        }
        if !msg.is_empty() {
            msg.push_str(": ");
        }
        msg.push_str(&part);
    }
    msg
}

/// The kind of an error: the first error in its chain that knows its kind (every
/// macca library error does); anything else is a failure of the machine.
fn kind_of(e: &anyhow::Error) -> ErrorKind {
    e.chain()
        .find_map(|c| {
            if c.is::<BadInput>() {
                return Some(ErrorKind::BadInput);
            }
            if let Some(k) = c.downcast_ref::<Kinded>() {
                return Some(k.0);
            }
            macro_rules! kinds {
                ($($t:ty),*) => {$(
                    if let Some(x) = c.downcast_ref::<$t>() {
                        return Some(x.kind());
                    }
                )*};
            }
            kinds!(
                macca_envs::EnvError,
                macca_data::DataError,
                macca_behaviour::BehaviourError,
                macca_causal::CausalError,
                macca_learn::LearnError,
                macca_report::ReportError,
                macca_sweep::SweepError
            );
            None
        })
        .unwrap_or(ErrorKind::Internal)
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) if !e.use_stderr() => {
            // --help and --version.
            let _ = e.print();
            return ExitCode::SUCCESS;
        }
        Err(e) => {
            // One line: clap's first line, without the usage block.
            let text = e.render().to_string();
            let first = text.lines().next().unwrap_or("invalid arguments");
            eprintln!("{first} (see 'macca --help')");
            return ExitCode::from(2);
        }
    };
    // The fused kernels' path: a bad MACCA_KERNEL stops every command here.
    if let Err(e) = macca_kernels::fused::KernelPath::from_env() {
        eprintln!("error: {e}");
        return ExitCode::from(ErrorKind::BadInput.exit_code());
    }
    if matches!(cli.command, Command::Train(_) | Command::Sweep(_) | Command::Bench(_)) {
        macca_nn::strict_blas();
    }
    let result = match cli.command {
        Command::Quickstart(a) => quickstart::quickstart(a),
        Command::Env(c) => env_cmd::run(c),
        Command::Behaviour(c) => behaviour_cmd::run(c),
        Command::Collect(a) => behaviour_cmd::collect(a),
        Command::Dataset(c) => dataset_cmd::run(c),
        Command::Causal(c) => causal_cmd::run(c),
        Command::Train(a) => train_cmd::train(a),
        Command::Sweep(a) => sweep_cmd::sweep(a),
        Command::Table(a) => report_cmd::table(a),
        Command::Record(a) => report_cmd::record(a),
        Command::Figure(a) => report_cmd::figure(a),
        Command::Bench(c) => bench::run(c),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            let msg = one_line(&e);
            let kind = kind_of(&e);
            if kind == ErrorKind::Stopped {
                // Stopped at a checkpoint as asked: the message says how to resume.
                say!("{msg}");
            } else {
                eprintln!("error: {msg}");
            }
            ExitCode::from(kind.exit_code())
        }
    }
}
