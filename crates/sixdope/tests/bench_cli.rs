//! `sixdope bench` on a tiny synthetic suite: the tables hold one row per run with the metrics
//! the run's own `summary.json` has, the Chamfer distance wherever the field wrote a mesh, and
//! (with `--ablation`) every configuration of the paper's Table 3 plus their means.

#![allow(clippy::unwrap_used)] // test helpers: a failure should panic with its message

use std::path::{Path, PathBuf};
use std::process::Command;

fn exe() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_sixdope"))
}

fn write_suite(dir: &Path, frames: usize) -> PathBuf {
    let p = dir.join("suite.toml");
    std::fs::write(
        &p,
        format!(
            "name = \"tiny\"\n[[sequence]]\nname = \"box\"\n\
             synth = {{ model = \"builtin:box\", frames = {frames}, seed = 5, speed_deg = 3.0, width = 200 }}\n"
        ),
    )
    .unwrap();
    p
}

fn bench(args: &[&str], suite: &Path, out: &Path) -> (String, serde_json::Value) {
    let o = Command::new(exe())
        .arg("bench")
        .arg(suite)
        .arg("--out")
        .arg(out)
        .args(args)
        .arg("--quiet")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(
        o.status.success(),
        "bench failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let md = std::fs::read_to_string(out.join("bench.md")).unwrap();
    assert!(
        stdout.contains(md.lines().next().unwrap()),
        "the table is printed"
    );
    let json =
        serde_json::from_str(&std::fs::read_to_string(out.join("bench.json")).unwrap()).unwrap();
    (md, json)
}

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

#[test]
fn ablation_runs_every_configuration_and_averages_them() {
    let dir = tempfile::tempdir().unwrap();
    let suite = write_suite(dir.path(), 12);
    let out = dir.path().join("out");
    let (md, json) = bench(&["--ablation", "--no-report"], &suite, &out);
    let rows = json["rows"].as_array().unwrap();
    let configs: Vec<&str> = rows.iter().map(|r| r["config"].as_str().unwrap()).collect();
    assert_eq!(
        configs,
        [
            "tracker_only",
            "basic",
            "no_kf_selection",
            "no_pruning",
            "full"
        ]
    );
    for r in rows {
        let c = r["config"].as_str().unwrap();
        assert!(r["error"].is_null(), "{c}: {}", r["error"]);
        let run_dir = out.join("box").join(c);
        let s = summary(&run_dir);
        assert_eq!(r["frames"], 12);
        assert_eq!(r["adds_auc"], s["adds_auc"], "{c}");
        assert_eq!(r["add_auc"], s["add_auc"], "{c}");
        assert_eq!(r["mean_ms"], s["mean_ms"], "{c}");
        let has_mesh = run_dir.join("mesh.ply").is_file();
        assert_eq!(has_mesh, c != "tracker_only", "{c}: mesh.ply");
        assert_eq!(r["chamfer_cm"].is_number(), has_mesh, "{c}: CD iff a mesh");
        if let Some(cd) = r["chamfer_cm"].as_f64() {
            // A mesh fused from 12 frames of a 16 x 21 x 7 cm box: within a few cm of it.
            assert!(cd > 0.0 && cd < 5.0, "{c}: CD {cd} cm");
        }
        assert!(!run_dir.join("report.html").exists(), "--no-report");
        // With the field, the keyframe poses as tracked and as refined, as in summary.json.
        let kf = &s["field"]["keyframe_add"];
        assert_eq!(r["keyframe_add_mm"].is_array(), c != "tracker_only", "{c}");
        if let Some(a) = r["keyframe_add_mm"].as_array() {
            assert_eq!(a[0], kf["tracked_mm"], "{c}");
            assert_eq!(a[1], kf["refined_mm"], "{c}");
        }
        // ... and how many refined poses reached the tracker while it tracked.
        if c == "tracker_only" {
            assert!(r["field_poses_to_tracker"].is_null(), "{c}");
        } else {
            assert_eq!(
                r["field_poses_to_tracker"], s["field"]["poses_applied"],
                "{c}"
            );
        }
    }
    let means = json["means"].as_array().unwrap();
    assert_eq!(means.len(), 5);
    for (m, r) in means.iter().zip(rows) {
        assert_eq!(m["config"], r["config"]);
        assert_eq!(m["sequences"], 1);
        assert_eq!(
            m["adds_auc"], r["adds_auc"],
            "mean of one sequence is its row"
        );
    }
    assert!(md.contains("| box | w/o KF selection | 12 |"), "{md}");
    assert!(md.contains("### Mean over sequences"), "{md}");
    assert!(md.contains("| tracker only (no field) | 1 |"), "{md}");
}

#[test]
fn no_field_gives_a_tracker_only_table_and_a_report() {
    let dir = tempfile::tempdir().unwrap();
    let suite = write_suite(dir.path(), 6);
    let out = dir.path().join("out");
    // A model left by an earlier run into the same folder is not this run's.
    std::fs::create_dir_all(out.join("box")).unwrap();
    std::fs::write(out.join("box").join("mesh.ply"), "stale").unwrap();
    let (md, json) = bench(&["--no-field"], &suite, &out);
    assert!(
        !out.join("box").join("mesh.ply").exists(),
        "stale mesh.ply kept"
    );
    let rows = json["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 1);
    assert_eq!(rows[0]["config"], "tracker_only");
    assert!(rows[0]["chamfer_cm"].is_null());
    assert_eq!(json["field_mode"], "no field");
    assert!(md.contains("| box | 6 |"), "{md}");
    assert!(md.contains("| **mean** |"), "{md}");
    assert!(out.join("box").join("report.html").is_file());
    assert_eq!(rows[0]["adds_auc"], summary(&out.join("box"))["adds_auc"]);
}

#[test]
fn a_failing_entry_is_a_row_and_the_suite_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let suite = dir.path().join("suite.toml");
    std::fs::write(
        &suite,
        "[[sequence]]\nname = \"missing\"\npath = \"no/such/folder\"\nmodel = \"m.xyz\"\n\
         [[sequence]]\nname = \"box\"\nsynth = { model = \"builtin:box\", frames = 4, width = 160 }\n",
    )
    .unwrap();
    let out = dir.path().join("out");
    let (md, json) = bench(&["--no-field", "--no-report"], &suite, &out);
    let rows = json["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    assert!(
        rows[0]["error"]
            .as_str()
            .unwrap()
            .contains("no/such/folder")
    );
    assert!(rows[1]["error"].is_null());
    assert!(md.contains("| missing | failed:"), "{md}");
}

/// `--realtime FPS`: each sequence is replayed at camera rate, and the table and `bench.json`
/// carry what the tracker kept up with, the same figures as the run's own `summary.json`.
#[test]
fn realtime_runs_report_dropped_frames_and_latency() {
    let dir = tempfile::tempdir().unwrap();
    let suite = write_suite(dir.path(), 8);
    let out = dir.path().join("out");
    let (md, json) = bench(
        &["--no-field", "--no-report", "--realtime", "30"],
        &suite,
        &out,
    );
    let rows = json["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 1);
    assert_eq!(json["realtime_fps"], 30.0);
    let rt = &summary(&out.join("box"))["realtime"];
    assert_eq!(rows[0]["dropped"], rt["dropped"]);
    assert_eq!(rows[0]["latency_ms"], rt["mean_latency_ms"]);
    assert!(rows[0]["latency_ms"].as_f64().unwrap() > 0.0);
    assert!(md.contains("| dropped | latency ms |"), "{md}");
    assert!(
        md.contains("Live use: frames released at 30 per second"),
        "{md}"
    );
    // A rate that is no rate is refused before anything runs.
    let o = Command::new(exe())
        .arg("bench")
        .arg(&suite)
        .arg("--out")
        .arg(dir.path().join("bad"))
        .args(["--no-field", "--realtime", "0", "--quiet"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("--realtime"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(!dir.path().join("bad").exists());
}
