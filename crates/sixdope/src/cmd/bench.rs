//! `sixdope bench` (not implemented yet).

/// Arguments of `sixdope bench`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `sixdope bench`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`sixdope bench` is not implemented yet")
}
