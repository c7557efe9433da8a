//! `sixdope track` with the first mask only (live use): the masks of later frames are
//! propagated from the tracker's keyframes, written to `OUT/masks/`, and scored per frame
//! against the sequence's real masks. Synthetic sequences written by `sixdope-synth` into a
//! temporary folder; the real-data run needs `SIXDOPE_DATA` and `--ignored`.

#![allow(clippy::unwrap_used)] // test helpers: a failure should panic with its message

use std::path::Path;

use sixdope_geom::Image;
use sixdope_synth::{ModelSpec, SynthConfig};

mod common;
use common::{Run, adds_auc, demo, stems, synth, track_mustard0};

/// A folder holding only the first frame's mask of `seq` (as `masks_first_frame` on mustard0).
fn first_mask_dir(seq: &Path, dir: &Path) -> String {
    std::fs::create_dir_all(dir).unwrap();
    let first = &stems(&seq.join("masks"))[0];
    std::fs::copy(
        seq.join("masks").join(format!("{first}.png")),
        dir.join(format!("{first}.png")),
    )
    .unwrap();
    dir.to_str().unwrap().to_string()
}

/// `sixdope track SEQ --out OUT --quiet --no-report --no-field EXTRA...`.
fn track(seq: &Path, out: &Path, extra: &[&str]) -> Run {
    let args: Vec<&str> = ["--no-report", "--no-field"]
        .into_iter()
        .chain(extra.iter().copied())
        .collect();
    common::track(seq, out, &args)
}

/// Measured on this sequence: mean IoU 0.972, lowest 0.924 (29 propagated frames); the
/// thresholds leave a margin.
#[test]
fn a_single_mask_folder_propagates_writes_and_scores_every_mask() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("seq");
    synth(&seq, 30);
    let first = first_mask_dir(&seq, &tmp.path().join("masks_first"));
    let out = tmp.path().join("out");
    let r = track(&seq, &out, &["--masks", &first]);
    assert!(r.ok, "{}\n{}", r.stdout, r.stderr);
    // One mask file per tracked frame, named by the frame's stem, the same size as the frame.
    let st = stems(&seq.join("rgb"));
    assert_eq!(stems(&out.join("masks")), st);
    let m =
        sixdope_io::image_io::read_mask(&out.join("masks").join(format!("{}.png", st[7]))).unwrap();
    assert_eq!(m.size(), (320, 240));
    // The first is the given mask, the others propagated, each with quality and IoU.
    assert_eq!(r.log.len(), 30);
    assert_eq!(r.log[0]["mask"], "given");
    let mut ious = Vec::new();
    for (i, line) in r.log.iter().enumerate().skip(1) {
        assert_eq!(line["mask"], "propagated", "frame {i}: {line}");
        assert_eq!(line["status"], "ok", "frame {i}: {line}");
        let q = line["mask_quality"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&q), "frame {i}: {line}");
        let iou = line["mask_iou"].as_f64().unwrap();
        assert!(iou > 0.8, "frame {i}: {line}");
        // The written file is the mask that was scored.
        let written =
            sixdope_io::image_io::read_mask(&out.join("masks").join(format!("{}.png", st[i])))
                .unwrap();
        assert_eq!(written.count() as u64, line["mask_px"].as_u64().unwrap());
        let truth =
            sixdope_io::image_io::read_mask(&seq.join("masks").join(format!("{}.png", st[i])))
                .unwrap();
        assert!((written.iou(&truth) - iou).abs() < 1e-3, "frame {i}");
        ious.push(iou);
    }
    let mean = ious.iter().sum::<f64>() / ious.len() as f64;
    let min = ious.iter().copied().fold(1.0, f64::min);
    eprintln!("propagated masks: mean IoU {mean:.3}, lowest {min:.3}");
    assert!(mean > 0.9, "mean IoU {mean}");
    let s = &r.summary["masks"];
    assert_eq!(s["propagated"], 29, "{s}");
    assert_eq!(s["written"], 30, "{s}");
    assert_eq!(s["iou_frames"], 29, "{s}");
    assert!((s["mean_iou"].as_f64().unwrap() - mean).abs() < 2e-3, "{s}");
    assert!(s["min_iou"].as_f64().unwrap() > 0.8, "{s}");
    assert!(
        r.stdout.contains("mask IoU vs") && r.stdout.contains("masks:"),
        "{}",
        r.stdout
    );
    assert!(adds_auc(&r.stdout) > 90.0, "{}", r.stdout);
}

#[test]
fn masks_first_and_first_mask_only_use_the_sequences_masks_as_reference() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("seq");
    synth(&seq, 12);
    let a = track(&seq, &tmp.path().join("a"), &["--masks", "first"]);
    assert!(a.ok, "{}\n{}", a.stdout, a.stderr);
    let b = track(&seq, &tmp.path().join("b"), &["--first-mask-only"]);
    assert!(b.ok, "{}\n{}", b.stdout, b.stderr);
    for r in [&a, &b] {
        assert_eq!(r.summary["masks"]["propagated"], 11, "{}", r.summary);
        assert_eq!(r.summary["masks"]["iou_frames"], 11, "{}", r.summary);
        assert!(r.summary["masks"]["mean_iou"].as_f64().unwrap() > 0.85);
    }
    // The alias is the same run.
    assert_eq!(
        a.summary["masks"]["mean_iou"],
        b.summary["masks"]["mean_iou"]
    );
    // Without the flag no mask is propagated and no mask fields are logged.
    let c = track(&seq, &tmp.path().join("c"), &["--end", "3"]);
    assert!(c.ok, "{}", c.stderr);
    assert!(c.summary["masks"].is_null());
    assert!(c.log[1].get("mask_iou").is_none());
    assert!(!tmp.path().join("c").join("masks").exists());
}

#[test]
fn an_empty_or_missing_first_mask_and_a_bad_reference_give_clear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("seq");
    synth(&seq, 4);
    let dir = tmp.path().join("empty_first");
    let first = first_mask_dir(&seq, &dir);
    let st = stems(&dir);
    sixdope_io::image_io::write_mask_png(
        &dir.join(format!("{}.png", st[0])),
        &Image::filled(320, 240, false),
    )
    .unwrap();
    let r = track(&seq, &tmp.path().join("out"), &["--masks", &first]);
    assert!(!r.ok, "{}", r.stdout);
    assert!(
        r.stderr.contains("empty first mask") && r.stderr.contains(&st[0]),
        "{}",
        r.stderr
    );
    assert!(!r.stderr.contains("panicked"), "{}", r.stderr);
    // Starting after the frame with the mask: no mask for the first tracked frame.
    let good = first_mask_dir(&seq, &tmp.path().join("good_first"));
    let r = track(
        &seq,
        &tmp.path().join("out2"),
        &["--masks", &good, "--start", "1"],
    );
    assert!(!r.ok);
    assert!(r.stderr.contains("no first mask"), "{}", r.stderr);
    assert!(!r.stderr.contains("panicked"), "{}", r.stderr);
    let r = track(
        &seq,
        &tmp.path().join("out3"),
        &["--masks", &good, "--mask-ref", "no_such_dir"],
    );
    assert!(!r.ok);
    assert!(
        r.stderr.contains("--mask-ref") && r.stderr.contains("no_such_dir"),
        "{}",
        r.stderr
    );
    // A corrupt reference mask is a warning naming the file; tracking goes on.
    let refs = tmp.path().join("refs");
    std::fs::create_dir_all(&refs).unwrap();
    for s in stems(&seq.join("masks")) {
        std::fs::copy(
            seq.join("masks").join(format!("{s}.png")),
            refs.join(format!("{s}.png")),
        )
        .unwrap();
    }
    let all = stems(&refs);
    std::fs::write(refs.join(format!("{}.png", all[2])), b"not a png").unwrap();
    let r = track(
        &seq,
        &tmp.path().join("out4"),
        &["--masks", &good, "--mask-ref", refs.to_str().unwrap()],
    );
    assert!(r.ok, "{}", r.stderr);
    assert!(
        r.stderr.contains(&format!("{}.png", all[2])),
        "{}",
        r.stderr
    );
    assert_eq!(r.summary["masks"]["iou_frames"], 2, "{}", r.summary);
    assert!(r.log[2]["mask_iou"].is_null());
}

/// Mean distance (metres) between the model points under the tracked pose of frame `i`
/// (brought into the GT object frame by frame 0, as `sixdope eval` does) and under its GT pose.
fn add_error(seq: &Path, out: &Path, st: &[String], i: usize) -> f64 {
    let read = |d: &Path, s: &str| {
        sixdope_io::pose::read_pose(&d.join(format!("{s}.txt")))
            .unwrap()
            .se3()
            .to_owned()
    };
    let (gt, pred) = (seq.join("annotated_poses"), out.join("poses"));
    let align = read(&pred, &st[0]).inverse() * read(&gt, &st[0]);
    let p = read(&pred, &st[i]) * align;
    let g = read(&gt, &st[i]);
    let pts = sixdope_io::mesh::read_points_xyz(&seq.join("points.xyz")).unwrap();
    pts.iter()
        .map(|x| (p.transform_point(x) - g.transform_point(x)).norm())
        .sum::<f64>()
        / pts.len() as f64
}

/// Live use through a full occlusion (a hand hides the object in frames 20..40): the
/// propagated masks find nothing on the hand, so the frames are lost rather than tracked onto
/// the hand, and within 5 frames of the object's return the pose is back under 1 cm.
/// Measured: frames 19-41 lost, 42 re-localized at 4.5 mm ADD.
#[test]
fn first_mask_only_survives_a_full_occlusion() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("seq");
    let cfg = SynthConfig {
        model: "builtin:box".parse::<ModelSpec>().unwrap(),
        frames: 60,
        seed: 3,
        width: 320,
        height: 240,
        full_occlusion: Some((20, 40)),
        ..SynthConfig::default()
    };
    sixdope_synth::generate(&cfg, &seq, &mut |_, _| {}).unwrap();
    let out = tmp.path().join("out");
    let r = track(&seq, &out, &["--masks", "first"]);
    assert!(r.ok, "{}\n{}", r.stdout, r.stderr);
    let status = |i: usize| r.log[i]["status"].as_str().unwrap().to_string();
    for i in 20..40 {
        assert_eq!(status(i), "lost", "frame {i}: {}", r.log[i]);
    }
    let st = stems(&seq.join("rgb"));
    let back = (40..45)
        .find(|&i| status(i) != "lost" && add_error(&seq, &out, &st, i) < 0.01)
        .unwrap_or_else(|| panic!("not back under 1 cm within 5 frames: {:?}", &r.log[40..45]));
    for i in back..60 {
        assert_ne!(status(i), "lost", "frame {i}: {}", r.log[i]);
        assert!(add_error(&seq, &out, &st, i) < 0.01, "frame {i}");
    }
    assert!(out.join("masks").join(format!("{}.png", st[59])).is_file());
}

/// The headline live-use run (about a minute on an idle 2-core machine): mustard0 with only
/// `masks_first_frame/`, without the object field. Measured: ADD-S 95.63, ADD 92.08, mean mask
/// IoU 0.907 against `masks/` (lowest 0.868). Run with `--ignored`.
#[test]
#[ignore]
fn mustard0_first_mask_only_meets_the_live_targets() {
    let tmp = tempfile::tempdir().unwrap();
    let Some(r) = track_mustard0(track, tmp.path(), &["--masks", "masks_first_frame"]) else {
        return;
    };
    assert!(r.ok, "{}\n{}", r.stdout, r.stderr);
    let adds = r.summary["adds_auc"].as_f64().unwrap();
    let add = r.summary["add_auc"].as_f64().unwrap();
    let iou = r.summary["masks"]["mean_iou"].as_f64().unwrap();
    assert!(adds >= 93.0 && add >= 85.0 && iou >= 0.85, "{}", r.stdout);
    assert_eq!(r.summary["masks"]["iou_frames"], 736, "{}", r.summary);
}

/// Measured: 40 frames with an occluder crossing, mean IoU 0.976 (lowest 0.931); 20 frames here.
#[test]
fn demo_first_mask_only_scores_against_the_exact_masks() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("demo");
    let o = demo(
        &out,
        &[
            "--quiet",
            "--no-field",
            "--no-report",
            "--first-mask-only",
            "--frames",
            "20",
            "--width",
            "320",
        ],
    );
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        stdout.contains("mask IoU vs the sequence's masks"),
        "{stdout}"
    );
    assert_eq!(std::fs::read_dir(out.join("masks")).unwrap().count(), 20);
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["masks"]["iou_frames"], 19, "{s}");
    assert!(s["masks"]["mean_iou"].as_f64().unwrap() > 0.9, "{s}");
}
