//! `sixdope eval` (not implemented yet).

/// Arguments of `sixdope eval`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `sixdope eval`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`sixdope eval` is not implemented yet")
}
