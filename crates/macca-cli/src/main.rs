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
mod learn_cmd;
mod progress;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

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
    Quickstart(env_cmd::QuickstartArgs),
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
    Train(learn_cmd::TrainArgs),
    /// Trains a grid of runs (algorithms x reward modes x datasets x seeds), resumably.
    Sweep(learn_cmd::SweepArgs),
    /// Tables of finished runs (the paper's Table 1 layout, and others).
    Table(learn_cmd::TableArgs),
    /// Benchmarks.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
}

/// An error caused by the user's input (exit code 2); anything else exits 1.
#[derive(Debug)]
pub struct BadInput(pub String);

impl std::fmt::Display for BadInput {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}
impl std::error::Error for BadInput {}

/// Marks an error as bad input.
pub fn bad_input(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow::Error::new(BadInput(e.to_string()))
}

/// Whether an error is the user's input (exit 2) rather than a failure of the machine (exit 1).
fn is_bad_input(e: &anyhow::Error) -> bool {
    use macca_nn::NnError;
    e.downcast_ref::<BadInput>().is_some()
        || e.downcast_ref::<macca_envs::EnvError>()
            .is_some_and(|e| !e.is_write_failure())
        || e.downcast_ref::<macca_data::DataError>()
            .is_some_and(|e| !e.is_write_failure())
        || match e.downcast_ref::<NnError>() {
            Some(NnError::BadInput(_)) => true,
            Some(NnError::Env(e)) => !e.is_write_failure(),
            _ => false,
        }
}

fn main() -> ExitCode {
    macca_nn::tune_allocator();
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
    let result = match cli.command {
        Command::Quickstart(a) => env_cmd::quickstart(a),
        Command::Env(c) => env_cmd::run(c),
        Command::Behaviour(c) => behaviour_cmd::run(c),
        Command::Collect(a) => behaviour_cmd::collect(a),
        Command::Dataset(c) => dataset_cmd::run(c),
        Command::Causal(c) => causal_cmd::run(c),
        Command::Train(a) => learn_cmd::train(a),
        Command::Sweep(a) => learn_cmd::sweep(a),
        Command::Table(a) => learn_cmd::table(a),
        Command::Bench(c) => bench::run(c),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            let msg = format!("{e:#}").replace('\n', " ");
            eprintln!("error: {msg}");
            if is_bad_input(&e) {
                ExitCode::from(2)
            } else {
                ExitCode::from(1)
            }
        }
    }
}
