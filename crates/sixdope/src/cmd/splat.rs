//! `sixdope splat ...` (not implemented yet).

/// Subcommands of `sixdope splat`.
#[derive(clap::Subcommand)]
pub enum Command {
    /// Render a Gaussian PLY from a camera.
    Render,
}

/// Runs a `sixdope splat` subcommand.
pub fn run(_cmd: Command) -> anyhow::Result<()> {
    anyhow::bail!("`sixdope splat render` is not implemented yet")
}
