//! `sixdope`: online, model-free 6D object pose tracking and reconstruction from one RGB-D camera.
//!
//! Each subcommand lives in its own module under `cmd/`; this file only parses arguments,
//! dispatches, and turns errors into one clear line and a non-zero exit code.

use clap::{Parser, Subcommand};

mod cmd;
mod report;

/// mimalloc instead of glibc's malloc: glibc returns the rasterizer's large per-render buffers to
/// the kernel and page-faults them back in on the next render (measured with the splat crate's
/// `raster_timing` example: 20k-splat forward + backward 33.9-35.2 -> 29.6-29.9 ms mean of 40).
#[global_allocator]
static ALLOC: mimalloc::MiMalloc = mimalloc::MiMalloc;
#[cfg(feature = "rerun")]
mod rerun_log;

/// Online, model-free 6D object pose tracking and reconstruction from one RGB-D camera.
#[derive(Parser)]
#[command(name = "sixdope", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Track an object through an RGB-D sequence and write its pose in every frame.
    Track(cmd::track::Args),
    /// Score predicted poses (ADD / ADD-S AUC) and meshes (Chamfer distance) against ground truth.
    Eval(cmd::eval::Args),
    /// Write a synthetic RGB-D sequence with exact ground truth.
    Synth(cmd::synth::Args),
    /// Synthesize a built-in sequence, track it and print the metrics (no files needed).
    Demo(cmd::demo::Args),
    /// Run a suite of sequences and write a paper-style results table.
    Bench(cmd::bench::Args),
    /// 2D Gaussian splat tools.
    #[command(subcommand)]
    Splat(cmd::splat::Command),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Track(a) => cmd::track::run(a),
        Command::Eval(a) => cmd::eval::run(a),
        Command::Synth(a) => cmd::synth::run(a),
        Command::Demo(a) => cmd::demo::run(a),
        Command::Bench(a) => cmd::bench::run(a),
        Command::Splat(c) => cmd::splat::run(c),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
