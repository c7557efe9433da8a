//! `sixdope track` and `sixdope demo` end to end on small synthetic sequences (written by
//! `sixdope-synth` into a temporary folder), including bad input: an empty mask, an all-zero depth
//! image and an unreadable frame mid-sequence must each give a lost/skipped frame with a warning
//! while tracking goes on and every pose already written stays.

#![allow(clippy::unwrap_used)] // test helpers: a failure should panic with its message

use std::process::Command;

use sixdope_geom::Image;

mod common;
use common::{adds_auc, demo, exe, shared_data, stems, synth, track, track_mustard0};

#[test]
fn tracks_a_synthetic_box_and_writes_every_output() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("seq");
    synth(&seq, 30);
    let out = tmp.path().join("out");
    let r = track(
        &seq,
        &out,
        &["--eval", seq.join("points.xyz").to_str().unwrap()],
    );
    assert!(r.ok, "{}\n{}", r.stdout, r.stderr);
    let st = stems(&seq.join("rgb"));
    assert_eq!(r.log.len(), st.len());
    for (line, stem) in r.log.iter().zip(&st) {
        assert_eq!(line["stem"], stem.as_str());
        assert_eq!(line["status"], "ok", "{line}");
        assert!(line["reanchored"].is_boolean(), "{line}");
        assert!(out.join("poses").join(format!("{stem}.txt")).is_file());
    }
    assert_eq!(r.summary["frames"], 30);
    // Re-anchorings are counted (the per-frame flags summed).
    let flagged = r.log.iter().filter(|l| l["reanchored"] == true).count() as u64;
    assert_eq!(r.summary["reanchored"].as_u64(), Some(flagged));
    assert!(r.summary["keyframes"].as_u64().unwrap() >= 1);
    assert!(r.summary["mean_ms"].as_f64().unwrap() > 0.0);
    let auc = adds_auc(&r.stdout);
    assert!(auc > 90.0, "ADD-S AUC {auc}\n{}", r.stdout);
    assert!((r.summary["adds_auc"].as_f64().unwrap() - auc).abs() < 0.01);
    // The written poses are the ones scored: `sixdope eval` agrees.
    let e = Command::new(exe())
        .args(["eval", "--gt"])
        .arg(seq.join("annotated_poses"))
        .arg("--pred")
        .arg(out.join("poses"))
        .arg("--model")
        .arg(seq.join("points.xyz"))
        .arg("--json")
        .output()
        .unwrap();
    assert!(e.status.success(), "{}", String::from_utf8_lossy(&e.stderr));
    let j: serde_json::Value = serde_json::from_slice(&e.stdout).unwrap();
    assert!((j["adds_auc"].as_f64().unwrap() - auc).abs() < 0.01);
    // Frame range and stride.
    let out2 = tmp.path().join("out2");
    let r2 = track(
        &seq,
        &out2,
        &["--start", "4", "--end", "20", "--stride", "3"],
    );
    assert!(r2.ok, "{}", r2.stderr);
    let got: Vec<&str> = r2.log.iter().map(|l| l["stem"].as_str().unwrap()).collect();
    let want: Vec<&str> = [4, 7, 10, 13, 16, 19]
        .iter()
        .map(|&i| st[i].as_str())
        .collect();
    assert_eq!(got, want);
}

#[test]
fn bad_frames_are_reported_and_tracking_goes_on() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("seq");
    synth(&seq, 24);
    let st = stems(&seq.join("rgb"));
    // Frame 6: empty mask. Frame 11: all-zero depth. Frame 16: corrupt colour file.
    sixdope_io::image_io::write_mask_png(
        &seq.join("masks").join(format!("{}.png", st[6])),
        &Image::filled(320, 240, false),
    )
    .unwrap();
    sixdope_io::image_io::write_depth_png_mm(
        &seq.join("depth").join(format!("{}.png", st[11])),
        &Image::filled(320, 240, 0.0f32),
    )
    .unwrap();
    std::fs::write(
        seq.join("rgb").join(format!("{}.png", st[16])),
        b"not a png",
    )
    .unwrap();
    let out = tmp.path().join("out");
    let r = track(
        &seq,
        &out,
        &["--eval", seq.join("points.xyz").to_str().unwrap()],
    );
    assert!(r.ok, "{}\n{}", r.stdout, r.stderr);
    assert_eq!(r.log.len(), 24, "{}", r.stderr);
    let status = |i: usize| r.log[i]["status"].as_str().unwrap().to_string();
    assert_eq!(status(6), "lost");
    assert!(r.log[6]["reason"].as_str().unwrap().contains("empty mask"));
    assert_eq!(status(11), "lost");
    assert_eq!(status(16), "skipped");
    assert!(
        r.stderr.contains(&st[6]) && r.stderr.contains("empty mask"),
        "{}",
        r.stderr
    );
    assert!(r.stderr.contains(&st[11]), "{}", r.stderr);
    assert!(
        r.stderr.contains(&format!("skipping frame {}", st[16])),
        "{}",
        r.stderr
    );
    // The frame after each bad one is tracked again; the others are fine.
    for i in [7, 12, 17] {
        assert_eq!(status(i), "relocalized", "frame {i}: {}", r.log[i]);
    }
    for i in (0..24).filter(|i| ![6, 7, 11, 12, 16, 17].contains(i)) {
        assert_eq!(status(i), "ok", "frame {i}: {}", r.log[i]);
    }
    // Every frame has a pose file (bad frames carry the last good pose).
    for s in &st {
        assert!(out.join("poses").join(format!("{s}.txt")).is_file(), "{s}");
    }
    let lost: Vec<&str> = r.summary["lost_frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert_eq!(lost, vec![st[6].as_str(), st[11].as_str()]);
    assert_eq!(r.summary["skipped_frames"][0], st[16].as_str());
    assert!(adds_auc(&r.stdout) > 85.0, "{}", r.stdout);
}

#[test]
fn missing_depth_file_skips_that_frame_with_a_warning() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("seq");
    synth(&seq, 12);
    let st = stems(&seq.join("rgb"));
    std::fs::remove_file(seq.join("depth").join(format!("{}.png", st[5]))).unwrap();
    std::fs::remove_file(seq.join("annotated_poses").join(format!("{}.txt", st[5]))).unwrap();
    let out = tmp.path().join("out");
    let r = track(&seq, &out, &[]);
    assert!(r.ok, "{}\n{}", r.stdout, r.stderr);
    assert!(
        r.stderr.contains(&st[5]),
        "no warning naming {}: {}",
        st[5],
        r.stderr
    );
    assert_eq!(r.log.len(), 11);
    assert!(r.log.iter().all(|l| l["status"] == "ok"), "{:?}", r.log);
    assert!(!out.join("poses").join(format!("{}.txt", st[5])).exists());
}

#[test]
fn bad_arguments_give_clear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let r = track(&tmp.path().join("nope"), &out, &[]);
    assert!(!r.ok);
    assert!(r.stderr.contains("nope"), "{}", r.stderr);
    let seq = tmp.path().join("seq");
    synth(&seq, 3);
    let r = track(&seq, &out, &["--start", "5"]);
    assert!(!r.ok);
    assert!(r.stderr.contains("empty frame range"), "{}", r.stderr);
    let r = track(&seq, &out, &["--format", "weird"]);
    assert!(!r.ok);
    assert!(r.stderr.contains("unknown format"), "{}", r.stderr);
}

#[test]
fn demo_runs_with_no_files() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("demo");
    let o = demo(&out, &["--quiet", "--frames", "20", "--width", "320"]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(adds_auc(&stdout) > 85.0, "{stdout}");
    assert!(stdout.contains(&out.display().to_string()));
    assert_eq!(std::fs::read_dir(out.join("poses")).unwrap().count(), 20);
    assert!(out.join("summary.json").is_file() && out.join("gt_poses").is_dir());
    if cfg!(target_os = "linux") {
        assert!(stdout.contains("peak memory (resident)"), "{stdout}");
    }
}

/// Real data (skipped without `SIXDOPE_DATA`): the YCB-Video clip 0001, cracker box, 20 frames.
#[test]
fn ycbv_0001_cracker_box_is_tracked_accurately() {
    let Some(data) = shared_data() else {
        return;
    };
    let seq = data.join("ycbv/0001");
    if !seq.is_dir() {
        eprintln!("skipping: {} is missing", seq.display());
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let r = track(&seq, tmp.path(), &["--object", "003_cracker_box"]);
    assert!(r.ok, "{}\n{}", r.stdout, r.stderr);
    assert!(adds_auc(&r.stdout) >= 95.0, "{}", r.stdout);
}

/// The headline real-data run (about a minute on an idle 2-core machine): mustard0 with its
/// rendered masks against FoundationPose's poses. Run with `--ignored`.
#[test]
#[ignore]
fn mustard0_meets_the_accuracy_targets() {
    let tmp = tempfile::tempdir().unwrap();
    let Some(r) = track_mustard0(track, tmp.path(), &[]) else {
        return;
    };
    assert!(r.ok, "{}\n{}", r.stdout, r.stderr);
    let add_line = r
        .stdout
        .lines()
        .find(|l| l.starts_with("ADD-S AUC"))
        .unwrap();
    let add: f64 = add_line.split_whitespace().nth(5).unwrap().parse().unwrap();
    assert!(adds_auc(&r.stdout) >= 95.0 && add >= 90.0, "{}", r.stdout);
}

#[test]
fn the_object_field_writes_splats_and_a_mesh_and_no_field_writes_neither() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("seq");
    synth(&seq, 24);
    let out = tmp.path().join("field");
    // 24 frames see part of the box: the mesh must close the rest (the default).
    let r = track(&seq, &out, &["--save-every-round"]);
    assert!(r.ok, "{}\n{}", r.stdout, r.stderr);
    let f = &r.summary["field"];
    assert!(f["rounds"].as_u64().unwrap() >= 1, "{f}");
    let splats = f["splats"].as_u64().unwrap();
    assert!(splats > 0, "{f}");
    assert!(f["mesh_vertices"].as_u64().unwrap() > 0, "{f}");
    // The tracked frames' masks carved the free space of the closure.
    assert!(f["mesh_silhouettes"].as_u64().unwrap() >= 1, "{f}");
    // The sequence has ground truth: the keyframe poses are scored as tracked and as refined.
    let k = &f["keyframe_add"];
    assert!(k["keyframes"].as_u64().unwrap() >= 1, "{k}");
    for key in ["tracked_mm", "refined_mm"] {
        let v = k[key].as_f64().unwrap();
        assert!(v.is_finite() && (0.0..50.0).contains(&v), "{k}");
    }
    assert!(r.stdout.contains("keyframe poses vs GT"), "{}", r.stdout);
    // The refined keyframe poses are written beside the tracked ones, one file per keyframe,
    // frame 0 (held fixed by the field) equal to its tracked pose.
    let kf_dir = out.join("keyframe_poses");
    let n_kf = kf_dir.read_dir().unwrap().count();
    assert!(
        n_kf as u64 > k["keyframes"].as_u64().unwrap(),
        "{n_kf} files, {k}"
    );
    let first = sixdope_io::pose::read_pose(&kf_dir.join("000000.txt")).unwrap();
    let tracked = sixdope_io::pose::read_pose(&out.join("poses/000000.txt")).unwrap();
    let d = (first.to_matrix() - tracked.to_matrix()).abs().max();
    assert!(d < 1e-9, "{d}");
    let ply = sixdope_io::gaussian_ply::read_gaussian_ply(&out.join("gaussians.ply")).unwrap();
    assert_eq!(ply.positions.len() as u64, splats);
    let mesh = sixdope_io::mesh::read_mesh(&out.join("mesh.ply")).unwrap();
    assert!(!mesh.faces.is_empty());
    let mut uses = std::collections::HashMap::new();
    for f in &mesh.faces {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            *uses.entry((a.min(b), a.max(b))).or_insert(0usize) += 1;
        }
    }
    let open = uses.values().filter(|&&n| n != 2).count();
    assert_eq!(
        open,
        0,
        "{open} of {} edges not shared by two faces",
        uses.len()
    );
    assert!(out.join("rounds").read_dir().unwrap().count() >= 1);

    let out2 = tmp.path().join("nofield");
    let r2 = track(&seq, &out2, &["--no-field"]);
    assert!(r2.ok, "{}\n{}", r2.stdout, r2.stderr);
    assert!(r2.summary["field"].is_null());
    assert!(!out2.join("gaussians.ply").exists());
    assert!(!out2.join("mesh.ply").exists());
    // The run's peak memory (Linux reports it): the field's keyframes, splats and mesh fusion
    // come on top of the tracker's.
    if cfg!(target_os = "linux") {
        let peak = |s: &serde_json::Value| s["peak_rss_mib"].as_f64().unwrap();
        let (with, without) = (peak(&r.summary), peak(&r2.summary));
        assert!(
            (10.0..4096.0).contains(&without) && with > without,
            "peak MiB with the field {with}, without {without}"
        );
        assert!(r.stdout.contains("peak memory (resident)"), "{}", r.stdout);
    }
}

#[test]
fn realtime_mode_counts_processed_and_dropped_frames() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("seq");
    synth(&seq, 12);
    // Far faster than the tracker: most frames are dropped, every released one is accounted for.
    let out = tmp.path().join("fast");
    let r = track(&seq, &out, &["--no-field", "--realtime", "2000"]);
    assert!(r.ok, "{}\n{}", r.stdout, r.stderr);
    let rt = &r.summary["realtime"];
    let processed = rt["processed"].as_u64().unwrap();
    let dropped = rt["dropped"].as_u64().unwrap();
    assert_eq!(processed + dropped, 12, "{rt}");
    assert!(dropped > 0, "{rt}");
    assert_eq!(r.log.len() as u64, processed);
    assert_eq!(r.summary["frames"].as_u64().unwrap(), processed);
    assert!(rt["mean_latency_ms"].as_f64().unwrap() > 0.0);
    // Slow enough for the tracker: every frame is processed.
    let out2 = tmp.path().join("slow");
    let r2 = track(
        &seq,
        &out2,
        &["--no-field", "--realtime", "4", "--end", "6"],
    );
    assert!(r2.ok, "{}\n{}", r2.stdout, r2.stderr);
    let rt2 = &r2.summary["realtime"];
    assert_eq!(rt2["processed"], 6, "{rt2}");
    assert_eq!(rt2["dropped"], 0, "{rt2}");
    let hz = rt2["effective_hz"].as_f64().unwrap();
    assert!(hz > 2.0 && hz < 6.0, "{rt2}");
    // A rate too low for a frame period (it overflowed a Duration and panicked the frame thread)
    // is refused at parsing, before anything is written.
    let out3 = tmp.path().join("too_slow");
    let r3 = track(&seq, &out3, &["--no-field", "--realtime", "1e-300"]);
    assert!(!r3.ok, "{}", r3.stdout);
    assert!(
        r3.stderr.contains("--realtime") && r3.stderr.contains("too low"),
        "{}",
        r3.stderr
    );
    assert!(!r3.stderr.contains("panicked"), "{}", r3.stderr);
    assert!(!out3.exists());
}

#[cfg(not(feature = "rerun"))]
#[test]
fn rerun_flags_say_the_feature_is_missing() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("seq");
    synth(&seq, 2);
    let out = tmp.path().join("out");
    let rrd = tmp.path().join("run.rrd");
    let r = track(
        &seq,
        &out,
        &["--no-field", "--rerun", rrd.to_str().unwrap()],
    );
    assert!(!r.ok);
    assert!(
        r.stderr.contains("built without the rerun feature"),
        "{}",
        r.stderr
    );
}
