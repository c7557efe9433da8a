//! The one error type of `sixdope-io`: every variant names the file it is about, so a user sees
//! one clear line such as `cannot read pose file poses/000012.txt: line 3 has 2 numbers, expected 4`.

use std::path::{Path, PathBuf};

/// Errors reading or writing sixdope's files.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    /// The OS failed to open, read or write a path.
    #[error("{}: {source}", path.display())]
    Os {
        /// The path involved.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A required file or folder does not exist.
    #[error("{} does not exist{hint}", path.display())]
    Missing {
        /// The missing path.
        path: PathBuf,
        /// Extra help, starting with a separator (may be empty).
        hint: String,
    },
    /// A file exists but its content is malformed.
    #[error("cannot read {}: {reason}", path.display())]
    Malformed {
        /// The offending file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// An image could not be decoded, or has an unexpected size or pixel type.
    #[error("cannot read image {}: {reason}", path.display())]
    Image {
        /// The offending image.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// Files that must correspond do not (e.g. pose count vs frame count).
    #[error("{0}")]
    Mismatch(String),
    /// A request that the data cannot satisfy (unknown object, frame index out of range, ...).
    #[error("{0}")]
    Invalid(String),
}

impl IoError {
    /// Wraps an OS error with its path.
    pub fn os(path: &Path, source: std::io::Error) -> Self {
        if source.kind() == std::io::ErrorKind::NotFound {
            return IoError::Missing {
                path: path.to_path_buf(),
                hint: String::new(),
            };
        }
        IoError::Os {
            path: path.to_path_buf(),
            source,
        }
    }

    /// A malformed-content error.
    pub fn malformed(path: &Path, reason: impl Into<String>) -> Self {
        IoError::Malformed {
            path: path.to_path_buf(),
            reason: reason.into(),
        }
    }
}

/// Reads a whole file as UTF-8 text, with the path in any error.
pub fn read_text(path: &Path) -> Result<String, IoError> {
    let bytes = std::fs::read(path).map_err(|e| IoError::os(path, e))?;
    String::from_utf8(bytes).map_err(|_| IoError::malformed(path, "not UTF-8 text"))
}

/// Parses whitespace-separated floats of a text file into rows (blank lines and `#` comments
/// skipped). Every number must be finite.
pub fn read_float_rows(path: &Path) -> Result<Vec<Vec<f64>>, IoError> {
    let text = read_text(path)?;
    let mut rows = Vec::new();
    for (ln, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let mut row = Vec::new();
        for tok in line
            .split(|c: char| c.is_whitespace() || c == ',')
            .filter(|t| !t.is_empty())
        {
            let v: f64 = tok.parse().map_err(|_| {
                IoError::malformed(path, format!("line {}: `{tok}` is not a number", ln + 1))
            })?;
            if !v.is_finite() {
                return Err(IoError::malformed(
                    path,
                    format!("line {}: non-finite value `{tok}`", ln + 1),
                ));
            }
            row.push(v);
        }
        rows.push(row);
    }
    Ok(rows)
}
