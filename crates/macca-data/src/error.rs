//! The errors of this crate. Every one's `Display` is one line that names the
//! file (and the array or card field) and what was expected.

use macca_envs::{EnvError, ErrorKind};

/// Formats a shape or an index as `[a, b, c]`.
pub(crate) fn fmt_dims(d: &[u64]) -> String {
    let parts: Vec<String> = d.iter().map(|v| v.to_string()).collect();
    format!("[{}]", parts.join(", "))
}

/// Everything that can go wrong reading, checking, writing or converting a dataset.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// An operating-system error on a file or directory.
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    /// Writing an output failed (disk full, no permission): not the input's fault.
    #[error("{path}: cannot write: {source}")]
    Write {
        path: String,
        #[source]
        source: std::io::Error,
    },
    /// A file the format requires is absent.
    #[error("{path}: missing ({what})")]
    MissingFile { path: String, what: String },
    /// The output exists and may not be replaced.
    #[error("{path}: already exists and is not empty (pass overwrite to replace it)")]
    Exists { path: String },
    /// A path that is not usable as an output directory (a file, or no name).
    #[error("{path}: {msg}")]
    BadOutput { path: String, msg: String },
    /// `card.json` is not JSON, or not an object.
    #[error("{path}: not a valid dataset card: {msg}")]
    CardParse { path: String, msg: String },
    /// A card field is missing, of the wrong type, or has a value the format forbids.
    #[error("{path}: field '{field}': {msg}")]
    CardField { path: String, field: String, msg: String },
    /// The zip container cannot be read.
    #[error("{path}: not a valid npz (zip) archive, truncated or corrupt: {msg}")]
    Archive { path: String, msg: String },
    /// An array's bytes cannot be read (bad `.npy` header, truncated data, CRC mismatch).
    #[error("{path}: array '{array}': {msg}")]
    CorruptArray { path: String, array: String, msg: String },
    /// A required array is absent.
    #[error("{path}: array '{array}' is missing ({why})")]
    MissingArray { path: String, array: String, why: String },
    /// An array the format does not define.
    #[error("{path}: unexpected array '{array}' (a dataset holds only: {expected})")]
    UnexpectedArray {
        path: String,
        array: String,
        expected: String,
    },
    /// An array of the wrong element type.
    #[error("{path}: array '{array}': expected dtype {expected}, got {got}")]
    Dtype {
        path: String,
        array: String,
        expected: String,
        got: String,
    },
    /// An array whose shape disagrees with the card or with the other arrays.
    #[error("{path}: array '{array}': expected shape {} ({origin}), got {}", fmt_dims(.expected), fmt_dims(.got))]
    Shape {
        path: String,
        array: String,
        expected: Vec<u64>,
        got: Vec<u64>,
        origin: String,
    },
    /// An in-memory array of the wrong length.
    #[error("{path}: array '{array}': expected {expected_len} values (shape {} from card.json), got {got_len}", fmt_dims(.expected))]
    Length {
        path: String,
        array: String,
        expected: Vec<u64>,
        expected_len: u64,
        got_len: u64,
    },
    /// A NaN or infinite value.
    #[error("{path}: array '{array}': value at {} is {value} (first non-finite value; expected finite numbers)", fmt_dims(.index))]
    NonFinite {
        path: String,
        array: String,
        index: Vec<u64>,
        value: f64,
    },
    /// A flag that is neither 0 nor 1.
    #[error("{path}: array '{array}': value at {} is {value}, expected 0 or 1", fmt_dims(.index))]
    NotBinary {
        path: String,
        array: String,
        index: Vec<u64>,
        value: f64,
    },
    /// A non-zero value in the zero padding beyond an agent's observation size.
    #[error("{path}: array '{array}': value at {} is {value}, expected 0 (padding beyond agent {agent}'s observation size {size})", fmt_dims(.index))]
    Padding {
        path: String,
        array: String,
        index: Vec<u64>,
        value: f32,
        agent: usize,
        size: usize,
    },
    /// A value the format forbids (an unavailable action, a won episode that
    /// timed out, ...).
    #[error("{path}: array '{array}': {msg}")]
    ArrayValue { path: String, array: String, msg: String },
    /// Episode boundaries that break the format's rules.
    #[error("{path}: {msg}")]
    Episodes { path: String, msg: String },
    /// A bad argument (collection settings, import options, a configuration).
    #[error("{0}")]
    Invalid(String),
    /// A run directory holds another run than the one asked for.
    #[error("{path}: {msg}")]
    Mismatch { path: String, msg: String },
    /// Another job holds the output's lock ([`crate::lock::DirLock`]).
    #[error("{path}: in use by {holder}; wait for it to end, or write elsewhere")]
    Busy { path: String, holder: String },
    /// An error of the simulator.
    #[error(transparent)]
    Env(#[from] EnvError),
}

impl DataError {
    pub(crate) fn io(path: impl std::fmt::Display, source: std::io::Error) -> Self {
        DataError::Io {
            path: path.to_string(),
            source,
        }
    }

    pub fn write(path: impl std::fmt::Display, source: std::io::Error) -> Self {
        DataError::Write {
            path: path.to_string(),
            source,
        }
    }

    /// What kind of failure this is: a failure to write an output, or else bad input.
    pub fn kind(&self) -> ErrorKind {
        match self {
            DataError::Write { .. } => ErrorKind::Write,
            DataError::Env(e) => e.kind(),
            DataError::Mismatch { .. } => ErrorKind::Mismatch,
            DataError::Busy { .. } => ErrorKind::Busy,
            _ => ErrorKind::BadInput,
        }
    }

    pub(crate) fn field(path: &str, field: impl Into<String>, msg: impl Into<String>) -> Self {
        DataError::CardField {
            path: path.to_string(),
            field: field.into(),
            msg: msg.into(),
        }
    }
}
