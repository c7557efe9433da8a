//! `sixdope synth` end to end: a small sequence with its preview, and bad input (zero frames, a
//! negative speed, unreadable models, a missing texture) giving clear errors, never a panic.

use std::path::Path;
use std::process::{Command, Output};

fn synth(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sixdope"))
        .arg("synth")
        .args(args)
        .output()
        .expect("run sixdope")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn assert_clean_failure(o: &Output, needle: &str) {
    let e = stderr(o);
    assert!(!o.status.success(), "should fail: {e}");
    assert!(!e.contains("panicked"), "panic: {e}");
    assert!(e.contains(needle), "expected `{needle}` in: {e}");
}

#[test]
fn writes_a_small_sequence_with_preview() {
    let dir = tempfile::tempdir().expect("tmp");
    let out = dir.path().join("seq");
    let o_str = out.to_str().expect("utf-8 path");
    let o = synth(&[
        "--model",
        "builtin:can",
        "--out",
        o_str,
        "--frames",
        "4",
        "--width",
        "160",
        "--height",
        "120",
        "--occluders",
        "1",
        "--noise",
        "low",
        "--motion",
        "pause-jerk",
        "--preview",
        "--seed",
        "3",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("wrote 4 frames"), "{stdout}");
    for f in [
        "rgb/000000.png",
        "rgb/000003.png",
        "depth/000003.png",
        "masks/000002.png",
        "annotated_poses/000003.txt",
        "cam_K.txt",
        "model.ply",
        "points.xyz",
        "meta.json",
        "preview.png",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    assert!(!out.join("rgb/000004.png").exists());
    let poses = sixdope_io::pose::read_pose_dir(&out.join("annotated_poses")).expect("poses");
    assert_eq!(poses.len(), 4);
    // `sixdope eval` of the ground truth against itself scores 100 / 100.
    let gt = out.join("annotated_poses");
    let e = Command::new(env!("CARGO_BIN_EXE_sixdope"))
        .args([
            "eval",
            "--json",
            "--gt",
            gt.to_str().expect("utf-8"),
            "--pred",
            gt.to_str().expect("utf-8"),
        ])
        .args(["--model", out.join("points.xyz").to_str().expect("utf-8")])
        .output()
        .expect("run eval");
    assert!(e.status.success(), "{}", stderr(&e));
    let j: serde_json::Value = serde_json::from_slice(&e.stdout).expect("eval json");
    for k in ["add_auc", "adds_auc"] {
        let v = j[k].as_f64().expect("number");
        assert!((v - 100.0).abs() < 1e-9, "{k} = {v}");
    }
    // A second run into the same folder is refused, unless --force.
    let again = [
        "--out", o_str, "--frames", "2", "--width", "160", "--height", "120",
    ];
    assert_clean_failure(&synth(&again), "already holds");
    let mut forced = again.to_vec();
    forced.push("--force");
    let o = synth(&forced);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        sixdope_io::pose::read_pose_dir(&out.join("annotated_poses"))
            .expect("poses")
            .len(),
        2
    );
    assert!(
        !out.join("preview.png").exists(),
        "--force removes the old preview"
    );
}

#[test]
fn bad_arguments_are_clear_errors() {
    let dir = tempfile::tempdir().expect("tmp");
    let o = dir.path().join("x");
    let o = o.to_str().expect("utf-8 path");
    assert_clean_failure(&synth(&["--out", o, "--frames", "0"]), "frames");
    assert_clean_failure(&synth(&["--out", o, "--speed", "-2"]), "speed");
    assert_clean_failure(&synth(&["--out", o, "--speed", "fast"]), "speed");
    assert_clean_failure(&synth(&["--out", o, "--noise", "loud"]), "noise");
    assert_clean_failure(
        &synth(&["--out", o, "--model", "builtin:cat"]),
        "builtin:box",
    );
    assert_clean_failure(
        &synth(&["--out", o, "--model", "/nonexistent/model.obj"]),
        "/nonexistent/model.obj",
    );
    assert_clean_failure(
        &synth(&["--out", o, "--frames", "10", "--full-occlusion", "5:20"]),
        "full-occlusion",
    );
    assert_clean_failure(&synth(&["--out", o, "--full-occlusion", "7:3"]), "empty");
    assert!(
        !Path::new(o).join("rgb").exists(),
        "nothing written on bad input"
    );
}

#[test]
fn unreadable_models_and_missing_textures() {
    let dir = tempfile::tempdir().expect("tmp");
    let out = dir.path().join("o");
    let out = out.to_str().expect("utf-8 path");
    let small = [
        "--frames", "2", "--width", "64", "--height", "48", "--out", out,
    ];
    // Garbage instead of an OBJ.
    let bad = dir.path().join("bad.obj");
    std::fs::write(&bad, "v 0 0 zero\n").expect("write");
    let mut a = small.to_vec();
    a.extend(["--model", bad.to_str().expect("utf-8")]);
    assert_clean_failure(&synth(&a), "bad.obj");
    // A valid OBJ whose material names a texture that is not there.
    let obj = dir.path().join("tri.obj");
    std::fs::write(
        &obj,
        "mtllib tri.mtl\nv -0.05 -0.05 0\nv 0.05 -0.05 0\nv 0 0.05 0.02\nvt 0 0\nvt 1 0\nvt 0.5 1\nf 1/1 2/2 3/3\n",
    )
    .expect("write");
    std::fs::write(dir.path().join("tri.mtl"), "newmtl m\nmap_Kd gone.png\n").expect("write");
    let mut a = small.to_vec();
    a.extend(["--model", obj.to_str().expect("utf-8")]);
    assert_clean_failure(&synth(&a), "gone.png");
    assert_clean_failure(&synth(&a), "--untextured");
    a.push("--untextured");
    let o = synth(&a);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("warning") && stderr(&o).contains("untextured"),
        "{}",
        stderr(&o)
    );
}
