//! The errors of the simulators, and the error kinds every macca crate shares.

/// What kind of failure an error is: the one classification that decides a
/// command's exit code. Every macca library error reports its kind.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ErrorKind {
    /// The user's input is wrong: an argument, a file, a configuration (exit 2).
    BadInput,
    /// Two inputs disagree: a checkpoint and a configuration, a model and a dataset (exit 2).
    Mismatch,
    /// A job stopped at a checkpoint as asked (`--stop-after`, Ctrl-C, TERM);
    /// it resumes from there ([`STOPPED_EXIT`]).
    Stopped,
    /// Training produced a non-finite number (exit 1).
    Diverged,
    /// An output could not be written: disk full, no permission (exit 1).
    Write,
    /// A failure inside a library (libtorch, plotting) or of the machine (exit 1).
    Internal,
    /// Another job is writing the same output: it holds the output's lock
    /// ([`BUSY_EXIT`]).
    Busy,
}

/// The exit code of every long command that stopped at a checkpoint and
/// resumes with the same command: 75, `EX_TEMPFAIL` of sysexits.h ("a
/// temporary failure; the user is invited to retry"), so that `a && b` does
/// not go on to `b` with a job half done, and a wrapper can tell it from a
/// failure (1, 2) and from death by a signal (128 + N).
pub const STOPPED_EXIT: u8 = 75;

/// The exit code of a command refused because another job holds its output:
/// 73, `EX_CANTCREAT` of sysexits.h ("a (user specified) output file cannot
/// be created"), so that a sweep can tell a run that is another's from one
/// that failed.
pub const BUSY_EXIT: u8 = 73;

impl ErrorKind {
    /// The exit code of a command that failed with this kind.
    pub fn exit_code(self) -> u8 {
        match self {
            ErrorKind::BadInput | ErrorKind::Mismatch => 2,
            ErrorKind::Stopped => STOPPED_EXIT,
            ErrorKind::Busy => BUSY_EXIT,
            ErrorKind::Diverged | ErrorKind::Write | ErrorKind::Internal => 1,
        }
    }
}

/// Errors of the environments; every one is a user-facing, one-line message.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// A name that is neither a particle scenario nor a SMAC map.
    #[error("{}", crate::catalog::unknown_scenario(.0))]
    UnknownScenario(String),
    /// A particle scenario where a SMAC map is wanted, or the other way round.
    #[error("'{name}': expected {want}")]
    WrongKind { name: String, want: String },
    #[error("actions: expected {expected} values ([{envs} envs, {agents} agents, 2]), got {got}")]
    ActionShape {
        expected: usize,
        envs: usize,
        agents: usize,
        got: usize,
    },
    #[error("actions: value at index {0} is not finite ({1})")]
    NonFiniteAction(usize, f32),
    #[error("{0}")]
    Invalid(String),
    #[error("{path}: {msg}")]
    Reference { path: String, msg: String },
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
}

impl EnvError {
    /// `name` is a known scenario of the other kind than `want` describes
    /// ([`crate::catalog::particle_list`], [`crate::catalog::smac_list`]); else unknown.
    pub(crate) fn not_of_kind(name: &str, want: String) -> EnvError {
        if crate::catalog::all_scenario_names().iter().any(|n| n == name) {
            EnvError::WrongKind {
                name: name.to_string(),
                want,
            }
        } else {
            EnvError::UnknownScenario(name.to_string())
        }
    }

    /// Every error of a simulator is the caller's input.
    pub fn kind(&self) -> ErrorKind {
        ErrorKind::BadInput
    }
}
