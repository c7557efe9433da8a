//! Helpers shared by the CLI tests (`track_cli.rs`, `live_masks_cli.rs`, `report_cli.rs`): the
//! binary, a small synthetic sequence, folder stems, `demo` and `track` runs (the latter with its
//! log and summary read back), and the shared-data mustard0 run.

#![allow(clippy::unwrap_used, dead_code)] // test helpers; not every test file uses every one

use std::path::{Path, PathBuf};
use std::process::Command;

use sixdope_synth::{ModelSpec, NoiseLevel, SynthConfig};

/// The `sixdope` binary under test.
pub fn exe() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_sixdope"))
}

/// `sixdope demo ARGS... --out OUT`, its output captured.
pub fn demo(out: &Path, args: &[&str]) -> std::process::Output {
    Command::new(exe())
        .arg("demo")
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

/// A small 320x240 textured box sequence with ground truth, masks and `points.xyz`.
pub fn synth(dir: &Path, frames: usize) {
    let cfg = SynthConfig {
        model: "builtin:box".parse::<ModelSpec>().unwrap(),
        frames,
        seed: 3,
        speed_deg: 2.0,
        occluders: 0,
        noise: NoiseLevel::Realsense,
        width: 320,
        height: 240,
        distance: 0.5,
        ..SynthConfig::default()
    };
    sixdope_synth::generate(&cfg, dir, &mut |_, _| {}).unwrap();
}

/// Sorted file stems of a folder.
pub fn stems(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            e.unwrap()
                .path()
                .file_stem()
                .unwrap()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    v.sort();
    v
}

/// What a `sixdope track` run printed and wrote.
pub struct Run {
    /// Exit status was success.
    pub ok: bool,
    /// Standard output.
    pub stdout: String,
    /// Standard error.
    pub stderr: String,
    /// `OUT/track.jsonl`, one value per line (empty when absent).
    pub log: Vec<serde_json::Value>,
    /// `OUT/summary.json` (`Null` when absent).
    pub summary: serde_json::Value,
}

/// `sixdope track SEQ --out OUT --quiet EXTRA...`.
pub fn track(seq: &Path, out: &Path, extra: &[&str]) -> Run {
    let o = Command::new(exe())
        .arg("track")
        .arg(seq)
        .arg("--out")
        .arg(out)
        .arg("--quiet")
        .args(extra)
        .output()
        .unwrap();
    let log = std::fs::read_to_string(out.join("track.jsonl"))
        .map(|t| {
            t.lines()
                .map(|l| serde_json::from_str(l).unwrap())
                .collect()
        })
        .unwrap_or_default();
    let summary = std::fs::read_to_string(out.join("summary.json"))
        .map(|t| serde_json::from_str(&t).unwrap())
        .unwrap_or(serde_json::Value::Null);
    Run {
        ok: o.status.success(),
        stdout: String::from_utf8_lossy(&o.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
        log,
        summary,
    }
}

/// The shared data folder (`SIXDOPE_DATA`), or `None` after printing why the calling test skips.
pub fn shared_data() -> Option<PathBuf> {
    match std::env::var_os("SIXDOPE_DATA") {
        Some(d) => Some(PathBuf::from(d)),
        None => {
            eprintln!("skipping: SIXDOPE_DATA is not set");
            None
        }
    }
}

/// `run(mustard0, out, --poses poses_foundationpose --eval <mustard model> EXTRA...)`: the
/// real-data run scored against FoundationPose's poses; `None` (skipped) without
/// `SIXDOPE_DATA`. `run` is the test file's way of calling `sixdope track` (e.g. [`track`]).
pub fn track_mustard0(
    run: impl Fn(&Path, &Path, &[&str]) -> Run,
    out: &Path,
    extra: &[&str],
) -> Option<Run> {
    let d = shared_data()?;
    let model = d.join("models/006_mustard_bottle/points.xyz");
    let mut args = vec![
        "--poses",
        "poses_foundationpose",
        "--eval",
        model.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    Some(run(&d.join("mustard0"), out, &args))
}

/// The ADD-S AUC of the `ADD-S AUC ...` line a run printed.
pub fn adds_auc(stdout: &str) -> f64 {
    let l = stdout
        .lines()
        .find(|l| l.starts_with("ADD-S AUC"))
        .unwrap_or_else(|| panic!("no ADD-S line in {stdout}"));
    l.split_whitespace().nth(2).unwrap().parse().unwrap()
}
