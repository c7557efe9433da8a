//! `sixdope eval` end to end: pose folders the tests write themselves, bad input, and (with
//! `SIXDOPE_DATA`) the real mustard0 poses scored against themselves.

// Test helpers outside `#[test]` functions unwrap freely too (clippy.toml only covers the latter).
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use sixdope_geom::{ObjectInCamera, Se3, TriMesh, Vec3, Vec6};
use sixdope_io::mesh::write_ply;
use sixdope_io::pose::write_pose;

fn sixdope(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sixdope"))
        .args(args)
        .output()
        .expect("run sixdope")
}

fn json(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "sixdope failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON object on stdout")
}

/// Asserts a failure with exactly one `error:` line on stderr containing every `needle`.
fn assert_one_line_error(out: &Output, needles: &[&str]) {
    assert!(!out.status.success(), "expected failure");
    let err = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<&str> = err.trim().lines().collect();
    assert_eq!(lines.len(), 1, "stderr: {err}");
    assert!(lines[0].starts_with("error: "), "{err}");
    for n in needles {
        assert!(lines[0].contains(n), "`{n}` missing from: {err}");
    }
    assert!(!err.contains("panicked"), "{err}");
}

fn gt_poses(n: usize) -> Vec<(String, ObjectInCamera)> {
    (0..n)
        .map(|i| {
            let f = i as f64 * 0.04;
            let xi = Vec6::new(0.1 * f.sin(), 0.05, 0.7 + 0.05 * f, f, -0.5 * f, 0.2);
            (format!("{i:06}"), ObjectInCamera::from_se3(Se3::exp(&xi)))
        })
        .collect()
}

fn write_dir(dir: &Path, poses: &[(String, ObjectInCamera)]) {
    std::fs::create_dir_all(dir).unwrap();
    for (s, p) in poses {
        write_pose(&dir.join(format!("{s}.txt")), p).unwrap();
    }
}

/// A 10 x 6 x 4 cm box's corners and face centres as `points.xyz`.
fn write_model(dir: &Path) -> PathBuf {
    let mut text = String::new();
    for x in [-0.05, 0.0, 0.05] {
        for y in [-0.03, 0.0, 0.03] {
            for z in [-0.02, 0.0, 0.02] {
                text.push_str(&format!("{x} {y} {z}\n"));
            }
        }
    }
    let p = dir.join("points.xyz");
    std::fs::write(&p, text).unwrap();
    p
}

struct Fixture {
    _tmp: tempfile::TempDir,
    gt: PathBuf,
    pred: PathBuf,
    model: PathBuf,
}

impl Fixture {
    fn new(pred: &[(String, ObjectInCamera)]) -> Self {
        let tmp = tempfile::tempdir().unwrap();
        let gt = tmp.path().join("gt");
        let pd = tmp.path().join("pred");
        write_dir(&gt, &gt_poses(100));
        write_dir(&pd, pred);
        let model = write_model(tmp.path());
        Self {
            _tmp: tmp,
            gt,
            pred: pd,
            model,
        }
    }

    fn run(&self, extra: &[&str]) -> Output {
        let mut args = vec![
            "eval",
            "--gt",
            self.gt.to_str().unwrap(),
            "--pred",
            self.pred.to_str().unwrap(),
            "--model",
            self.model.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        sixdope(&args)
    }
}

#[test]
fn identical_poses_score_100_in_json_and_table() {
    let fx = Fixture::new(&gt_poses(100));
    let v = json(&fx.run(&["--json"]));
    assert_eq!(v["frames"], 100);
    assert_eq!(v["missing"], 0);
    assert!(v["add_auc"].as_f64().unwrap() > 99.9999, "{v}");
    assert!(v["adds_auc"].as_f64().unwrap() > 99.9999, "{v}");
    assert!(v["add_mean_m"].as_f64().unwrap() < 1e-9, "{v}");
    assert!(v.get("chamfer_cm").is_none());
    let out = fx.run(&[]);
    assert!(out.status.success());
    let table = String::from_utf8(out.stdout).unwrap();
    assert!(table.contains("ADD ") && table.contains("ADD-S"), "{table}");
    assert_eq!(table.matches("100.00").count(), 2, "{table}");
}

#[test]
fn constant_5cm_error_scores_about_50() {
    // Frame 0 exact, all later frames 5 cm off along the camera z axis.
    let shift = Se3::from_translation(Vec3::new(0.0, 0.0, 0.05));
    let pred: Vec<_> = gt_poses(100)
        .into_iter()
        .enumerate()
        .map(|(i, (s, p))| {
            let q = if i == 0 {
                p
            } else {
                ObjectInCamera::from_se3(shift * *p.se3())
            };
            (s, q)
        })
        .collect();
    let fx = Fixture::new(&pred);
    let v = json(&fx.run(&["--json"]));
    // 1 error of 0 and 99 of 5 cm: 50 + 100 / n with n = 100.
    let add = v["add_auc"].as_f64().unwrap();
    assert!((add - 51.0).abs() < 1e-6, "{v}");
    assert!(
        (v["add_mean_m"].as_f64().unwrap() - 0.0495).abs() < 1e-9,
        "{v}"
    );
}

#[test]
fn missing_predictions_count_as_failures() {
    let fx = Fixture::new(&gt_poses(100)[..60]);
    let v = json(&fx.run(&["--json"]));
    assert_eq!(v["frames"], 100);
    assert_eq!(v["missing"], 40);
    assert!((v["add_auc"].as_f64().unwrap() - 60.0).abs() < 1e-6, "{v}");
    assert!((v["adds_auc"].as_f64().unwrap() - 60.0).abs() < 1e-6, "{v}");
}

#[test]
fn model_frame_of_a_model_free_tracker_is_aligned_away() {
    // The tracker's object frame is the GT frame moved by X: pred_i = gt_i * X.
    let x = Se3::exp(&Vec6::new(0.02, -0.01, 0.03, 0.5, 1.0, -2.0));
    let pred: Vec<_> = gt_poses(100)
        .into_iter()
        .map(|(s, p)| (s, ObjectInCamera::from_se3(*p.se3() * x)))
        .collect();
    let fx = Fixture::new(&pred);
    let v = json(&fx.run(&["--json"]));
    assert!(v["add_auc"].as_f64().unwrap() > 99.9999, "{v}");
    assert_eq!(v["reference_stem"], "000000");
    let v = json(&fx.run(&["--json", "--no-align"]));
    assert!(v["add_auc"].as_f64().unwrap() < 50.0, "{v}");
}

#[test]
fn missing_folder_is_one_clear_error() {
    let fx = Fixture::new(&gt_poses(3));
    let nope = fx.gt.with_file_name("no_such_folder");
    let out = sixdope(&[
        "eval",
        "--gt",
        nope.to_str().unwrap(),
        "--pred",
        fx.pred.to_str().unwrap(),
        "--model",
        fx.model.to_str().unwrap(),
    ]);
    assert_one_line_error(&out, &["no_such_folder", "does not exist"]);
    let out = sixdope(&[
        "eval",
        "--gt",
        fx.gt.to_str().unwrap(),
        "--pred",
        fx.pred.to_str().unwrap(),
        "--model",
        nope.join("points.xyz").to_str().unwrap(),
    ]);
    assert_one_line_error(&out, &["points.xyz", "does not exist"]);
}

#[test]
fn prediction_stems_that_match_nothing_are_one_clear_error() {
    let renamed: Vec<_> = gt_poses(100)
        .into_iter()
        .map(|(s, p)| (format!("frame_{s}"), p))
        .collect();
    let fx = Fixture::new(&renamed);
    let out = fx.run(&["--json"]);
    assert_one_line_error(&out, &["frame_000000", "`000000`", "pred"]);
    // An empty prediction folder.
    let empty = fx.pred.with_file_name("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let out = sixdope(&[
        "eval",
        "--gt",
        fx.gt.to_str().unwrap(),
        "--pred",
        empty.to_str().unwrap(),
        "--model",
        fx.model.to_str().unwrap(),
    ]);
    assert_one_line_error(&out, &["no pose files", "empty"]);
}

#[test]
fn malformed_pose_file_is_one_clear_error() {
    let fx = Fixture::new(&gt_poses(100));
    std::fs::write(
        fx.pred.join("000042.txt"),
        "1 0 0 0\n0 1 0 0\n0 0 1\n0 0 0 1\n",
    )
    .unwrap();
    let out = fx.run(&[]);
    assert_one_line_error(&out, &["000042.txt", "row 3"]);
    std::fs::write(fx.gt.join("000007.txt"), "1 0 0 nan\n").unwrap();
    let out = fx.run(&[]);
    assert_one_line_error(&out, &["000007.txt", "ground-truth"]);
}

/// The tracker's object frame in the mesh tests: GT object frame moved by `X`.
fn tracker_frame() -> Se3 {
    Se3::exp(&Vec6::new(0.02, -0.01, 0.03, 0.5, 1.0, -2.0))
}

/// A fixture whose predictions are `gt_i * X`, with a 20 x 20 x 0.4 cm plate as the GT mesh and
/// the plate moved by `shift` (GT object frame) and expressed in the tracker's frame as the
/// predicted mesh. Returns the fixture and the two mesh paths.
fn mesh_fixture(shift: Se3) -> (Fixture, PathBuf, PathBuf) {
    let x = tracker_frame();
    let pred: Vec<_> = gt_poses(100)
        .into_iter()
        .map(|(s, p)| (s, ObjectInCamera::from_se3(*p.se3() * x)))
        .collect();
    let fx = Fixture::new(&pred);
    let plate = TriMesh::cuboid(Vec3::new(0.2, 0.2, 0.004));
    let gt_mesh = fx.gt.with_file_name("gt_mesh.ply");
    write_ply(&gt_mesh, &plate).unwrap();
    let pred_mesh = fx.gt.with_file_name("pred_mesh.ply");
    write_ply(&pred_mesh, &plate.transformed(&(x.inverse() * shift))).unwrap();
    (fx, gt_mesh, pred_mesh)
}

#[test]
fn chamfer_distance_from_mesh_files() {
    let run = |shift: Se3, extra: &[&str]| {
        let (fx, g, p) = mesh_fixture(shift);
        let mut args = vec![
            "--json",
            "--gt-mesh",
            g.to_str().unwrap(),
            "--pred-mesh",
            p.to_str().unwrap(),
            "--mesh-samples",
            "20000",
        ];
        args.extend_from_slice(extra);
        json(&fx.run(&args))
    };
    // The same plate in the tracker's frame: moved back by gt_0^-1 * pred_0 = X, CD ~ 0 (the PLY
    // stores f32 coordinates).
    let v = run(Se3::identity(), &[]);
    assert!(v["chamfer_cm"].as_f64().unwrap() < 1e-3, "{v}");
    assert!(v["add_auc"].as_f64().unwrap() > 99.9999, "{v}");
    // Shifted 1 mm along the plate normal: about 0.1 cm without ICP, ~0 with it.
    let shift = Se3::from_translation(Vec3::new(0.0, 0.0, 0.001));
    let v = run(shift, &[]);
    let cd = v["chamfer_cm"].as_f64().unwrap();
    assert!(cd > 0.09 && cd < 0.1001, "{v}");
    let v = run(shift, &["--icp"]);
    assert!(v["chamfer_cm"].as_f64().unwrap() < 0.005, "{v}");
}

#[test]
fn model_given_as_a_mesh_is_sampled() {
    let (fx, g, _) = mesh_fixture(Se3::identity());
    let out = sixdope(&[
        "eval",
        "--gt",
        fx.gt.to_str().unwrap(),
        "--pred",
        fx.pred.to_str().unwrap(),
        "--model",
        g.to_str().unwrap(),
        "--model-samples",
        "2000",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let table = String::from_utf8(out.stdout).unwrap();
    assert!(table.contains("(2000 points)"), "{table}");
    assert_eq!(table.matches("100.00").count(), 2, "{table}");
}

#[test]
fn bad_mesh_files_are_one_clear_error() {
    let (fx, g, _) = mesh_fixture(Se3::identity());
    let bad = g.with_file_name("broken.ply");
    std::fs::write(&bad, "ply\nformat nonsense 1.0\nend_header\n").unwrap();
    let out = fx.run(&[
        "--gt-mesh",
        g.to_str().unwrap(),
        "--pred-mesh",
        bad.to_str().unwrap(),
    ]);
    assert_one_line_error(&out, &["broken.ply"]);
    let out = sixdope(&[
        "eval",
        "--gt",
        fx.gt.to_str().unwrap(),
        "--pred",
        fx.pred.to_str().unwrap(),
        "--model",
        bad.with_file_name("model.abc").to_str().unwrap(),
    ]);
    assert_one_line_error(&out, &["model.abc"]);
    // --gt-mesh needs --pred-mesh.
    let out = fx.run(&["--gt-mesh", g.to_str().unwrap()]);
    assert!(!out.status.success());
}

#[test]
fn mustard0_against_itself_scores_100() {
    let Some(data) = std::env::var_os("SIXDOPE_DATA") else {
        eprintln!("skipped: SIXDOPE_DATA is not set (needs mustard0 and models/)");
        return;
    };
    let d = PathBuf::from(data);
    let poses = d.join("mustard0/poses_foundationpose");
    let model = d.join("models/006_mustard_bottle/points.xyz");
    let p = poses.to_str().unwrap();
    let out = sixdope(&[
        "eval",
        "--gt",
        p,
        "--pred",
        p,
        "--model",
        model.to_str().unwrap(),
        "--json",
    ]);
    let v = json(&out);
    assert_eq!(v["frames"], 737);
    assert_eq!(v["missing"], 0);
    assert!(v["add_auc"].as_f64().unwrap() > 99.9999, "{v}");
    assert!(v["adds_auc"].as_f64().unwrap() > 99.9999, "{v}");
    // And its YCB mesh against itself through the same poses: Chamfer distance 0.
    let mesh = d.join("models/006_mustard_bottle/geometry.obj");
    let m = mesh.to_str().unwrap();
    let out = sixdope(&[
        "eval",
        "--gt",
        p,
        "--pred",
        p,
        "--model",
        model.to_str().unwrap(),
        "--gt-mesh",
        m,
        "--pred-mesh",
        m,
        "--mesh-samples",
        "20000",
        "--json",
    ]);
    let v = json(&out);
    assert!(v["chamfer_cm"].as_f64().unwrap() < 1e-6, "{v}");
}

#[test]
fn chamfer_against_the_observed_surface_of_a_synthetic_sequence() {
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("seq");
    let s = seq.to_str().unwrap();
    let out = sixdope(&[
        "synth", "--out", s, "--frames", "12", "--width", "160", "--height", "120",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let poses = seq.join("annotated_poses");
    let model = seq.join("model.ply");
    let (p, m) = (poses.to_str().unwrap(), model.to_str().unwrap());
    let base = [
        "eval",
        "--json",
        "--gt",
        p,
        "--pred",
        p,
        "--model",
        m,
        "--gt-mesh",
        m,
        "--pred-mesh",
        m,
        "--mesh-samples",
        "20000",
    ];
    let mut args = base.to_vec();
    args.extend_from_slice(&["--visible-from", s, "--visible-stride", "2"]);
    let v = json(&sixdope(&args));
    // The GT mesh against itself: 0 both ways; 12 frames of a slow spiral see only part of it.
    assert!(v["chamfer_cm"].as_f64().unwrap() < 1e-6, "{v}");
    assert!(v["chamfer_visible_cm"].as_f64().unwrap() < 1e-6, "{v}");
    let f = v["visible_fraction"].as_f64().unwrap();
    assert!(f > 0.1 && f < 0.9, "{v}");
    // The synthetic depth at its GT poses: within the sensor noise of the GT surface.
    for key in ["depth_residual_reference_mm", "depth_residual_median_mm"] {
        let r = v[key].as_f64().unwrap_or(f64::NAN);
        assert!((0.0..5.0).contains(&r), "{key}: {v}");
    }
    // Without --visible-from, no such keys.
    let v = json(&sixdope(&base));
    assert!(v.get("chamfer_visible_cm").is_none() && v.get("visible_fraction").is_none());
    // A folder that is no sequence is one clear error.
    let mut args = base.to_vec();
    let missing = dir.path().join("nowhere");
    args.extend_from_slice(&["--visible-from", missing.to_str().unwrap()]);
    assert_one_line_error(&sixdope(&args), &["nowhere"]);
}
