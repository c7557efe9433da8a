//! `sixdope synth` (not implemented yet).

/// Arguments of `sixdope synth`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `sixdope synth`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`sixdope synth` is not implemented yet")
}
