//! Errors. Input errors name the key, the value and the reason; run-time errors name the
//! limit that was broken and where (particle, position, step).

use std::fmt;

/// Everything that stops granflow, split by who has to act.
#[derive(Debug, Clone, PartialEq)]
pub enum Error {
    /// A case file or command-line value is wrong: the user must change it (exit code 2).
    Input {
        key: String,
        value: String,
        reason: String,
    },
    /// A simulation left its limits (NaN, escape, overlap, stability): exit code 3.
    Unstable { limit: String, detail: String },
    /// Reading or writing a file failed.
    Io { path: String, reason: String },
}

pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// An input error for `key` holding `value`, rejected because of `reason`.
    pub fn input(
        key: impl Into<String>,
        value: impl fmt::Display,
        reason: impl Into<String>,
    ) -> Self {
        Error::Input {
            key: key.into(),
            value: value.to_string(),
            reason: reason.into(),
        }
    }

    /// A run that had to stop because `limit` was broken; `detail` says where.
    pub fn unstable(limit: impl Into<String>, detail: impl Into<String>) -> Self {
        Error::Unstable {
            limit: limit.into(),
            detail: detail.into(),
        }
    }

    pub fn io(path: impl fmt::Display, reason: impl fmt::Display) -> Self {
        Error::Io {
            path: path.to_string(),
            reason: reason.to_string(),
        }
    }

    /// The process exit code for this error: 2 for bad input, 3 for an unstable run, 4 for I/O.
    pub fn exit_code(&self) -> i32 {
        match self {
            Error::Input { .. } => 2,
            Error::Unstable { .. } => 3,
            Error::Io { .. } => 4,
        }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Input { key, value, reason } => {
                write!(f, "invalid input: `{key}` = {value}: {reason}")
            }
            Error::Unstable { limit, detail } => write!(f, "run stopped: {limit}: {detail}"),
            Error::Io { path, reason } => write!(f, "{path}: {reason}"),
        }
    }
}

impl std::error::Error for Error {}
