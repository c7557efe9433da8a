//! `sixdope track` (not implemented yet).

/// Arguments of `sixdope track`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `sixdope track`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`sixdope track` is not implemented yet")
}
