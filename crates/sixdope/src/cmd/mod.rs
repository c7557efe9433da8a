//! One module per subcommand: each has an `Args` (or `Command`) type parsed by clap and a `run`.

pub mod bench;
pub mod demo;
pub mod eval;
pub mod splat;
pub mod synth;
pub mod track;
