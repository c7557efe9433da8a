//! `OUT/report.html` after a short synthetic `sixdope demo` run: the page must hold the contact
//! sheet (inline PNG thumbnails), the SVG charts, the same metrics as `summary.json`, and six
//! renders each of the final splats and mesh when the object field ran (a note when it did not).

#![allow(clippy::unwrap_used)] // test helpers: a failure should panic with its message

mod common;
use common::demo;

/// The text of the `<td>` right after the `<th>` named `header`.
fn cell_after<'a>(html: &'a str, header: &str) -> &'a str {
    let th = format!("<th>{header}</th>");
    let at = html
        .find(&th)
        .unwrap_or_else(|| panic!("no {th} in the report"))
        + th.len();
    let rest = &html[at..];
    let open = rest.find('>').unwrap() + 1;
    let close = rest.find("</td>").unwrap();
    &rest[open..close]
}

#[test]
fn demo_report_shows_thumbnails_charts_and_the_summary_metrics() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let o = demo(&out, &["--frames", "20", "--width", "320", "--quiet"]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "demo failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let report = out.join("report.html");
    assert!(
        stdout.contains(&report.display().to_string()),
        "the report path is not printed:\n{stdout}"
    );
    let html = std::fs::read_to_string(&report).unwrap();
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();

    let thumbs = html.matches("class=\"thumb\"").count();
    assert!(thumbs > 0, "no thumbnails");
    // The field ran (default): six views of each model file.
    assert!(out.join("gaussians.ply").is_file() && out.join("mesh.ply").is_file());
    assert_eq!(html.matches("class=\"view splats\"").count(), 6);
    assert_eq!(html.matches("class=\"view mesh\"").count(), 6);
    assert!(!html.contains("id=\"no-model\""));
    assert_eq!(
        html.matches("data:image/png;base64,").count(),
        thumbs + 12,
        "every thumbnail and view is an inline PNG"
    );
    for v in ["+x", "-x", "+y", "-y", "+z", "-z"] {
        assert!(
            html.contains(&format!("splats from {v}")),
            "no splat view {v}"
        );
        assert!(html.contains(&format!("mesh from {v}")), "no mesh view {v}");
    }
    assert_views_show_an_object(&html);
    // Pose curves (2), GT error curves (2), accuracy-threshold curves (1), timing histogram (1).
    let svgs = html.matches("<svg").count();
    assert!(svgs >= 6, "{svgs} SVG charts");
    assert!(html.contains("Accuracy–threshold curves"));
    assert!(html.contains("Errors against ground truth"));

    let add = summary["add_auc"].as_f64().unwrap();
    let adds = summary["adds_auc"].as_f64().unwrap();
    assert_eq!(cell_after(&html, "ADD AUC (%)"), format!("{add:.2}"));
    assert_eq!(cell_after(&html, "ADD-S AUC (%)"), format!("{adds:.2}"));
    let frames = summary["frames"].as_u64().unwrap();
    assert_eq!(frames, 20);
    assert_eq!(cell_after(&html, "frames"), frames.to_string());
    assert_eq!(cell_after(&html, "GT frames"), "20");
    let keyframes = summary["keyframes"].as_u64().unwrap();
    assert!(
        html.contains(&format!("<p id=\"keyframes\">{keyframes} keyframes")),
        "keyframe count differs from summary.json ({keyframes})"
    );
}

/// Each view PNG decodes to a square image with both background and object pixels.
fn assert_views_show_an_object(html: &str) {
    let bg = [235u8, 235, 235];
    for part in html.split("class=\"view ").skip(1) {
        let b64 = part
            .split("base64,")
            .nth(1)
            .and_then(|r| r.split('"').next())
            .unwrap();
        let bytes = decode_base64(b64);
        let img = image::load_from_memory(&bytes).unwrap().to_rgb8();
        assert_eq!(img.width(), img.height());
        let n = img.pixels().filter(|p| p.0 != bg).count();
        let total = (img.width() * img.height()) as usize;
        assert!(
            n > total / 100 && n < total * 9 / 10,
            "{n} of {total} object pixels in a view"
        );
    }
}

fn decode_base64(s: &str) -> Vec<u8> {
    use base64::Engine as _;
    base64::engine::general_purpose::STANDARD.decode(s).unwrap()
}

#[test]
fn no_field_report_notes_the_missing_model() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    // A model left by an earlier run into the same folder is not this run's.
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("mesh.ply"), "stale").unwrap();
    let o = demo(
        &out,
        &["--frames", "5", "--width", "240", "--quiet", "--no-field"],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!out.join("gaussians.ply").exists());
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(
        html.contains("id=\"no-model\""),
        "no note on the missing model"
    );
    assert_eq!(html.matches("class=\"view ").count(), 0);
}

#[test]
fn no_report_flag_writes_no_report() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let o = demo(
        &out,
        &["--frames", "5", "--width", "240", "--quiet", "--no-report"],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.join("summary.json").is_file());
    assert!(!out.join("report.html").exists());
}
