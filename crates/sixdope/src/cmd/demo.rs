//! `sixdope demo` (not implemented yet).

/// Arguments of `sixdope demo`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `sixdope demo`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`sixdope demo` is not implemented yet")
}
