//! Errors of the synthesizer: bad parameters, unreadable models and failed writes, each naming
//! the parameter or file at fault.

use std::path::PathBuf;

/// What can go wrong while preparing or writing a synthetic sequence.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// A parameter out of range (zero frames, negative speed, bad window...).
    #[error("invalid synth parameter: {0}")]
    Config(String),
    /// A model file that cannot be used (missing, malformed, no texture...).
    #[error("model {}: {reason}", path.display())]
    Model {
        /// The file at fault (the OBJ, its MTL or its texture image).
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// A file that could not be written or read.
    #[error(transparent)]
    Io(#[from] sixdope_io::IoError),
    /// An image that could not be encoded or decoded.
    #[error("image {}: {reason}", path.display())]
    Image {
        /// The image file.
        path: PathBuf,
        /// The codec's message.
        reason: String,
    },
}

impl SynthError {
    /// A model error for `path`.
    pub fn model(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Self::Model {
            path: path.into(),
            reason: reason.into(),
        }
    }
}
