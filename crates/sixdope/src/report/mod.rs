//! `OUT/report.html`: one self-contained page (images inline as base64 PNG, charts inline as SVG)
//! that shows what a tracking run did — frames with the estimated pose drawn, pose and error
//! curves, ADD / ADD-S accuracy–threshold curves, a timing histogram, the keyframes, and renders
//! of the final splat model (`gaussians.ply`) and mesh (`mesh.ply`) from six views.
//!
//! It reads what `sixdope track` wrote (`summary.json`, `track.jsonl`, `poses/`, and the object
//! field's `gaussians.ply` / `mesh.ply` when it ran), so it can be made again for any finished or
//! interrupted run.

mod draw;
pub mod svg;
pub mod views;

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use sixdope_eval::PoseReport;
use sixdope_geom::{ObjectInCamera, so3};
use sixdope_io::Sequence;

use svg::{LinePlot, Series};

/// What the report is made from, besides the files in the output folder.
pub struct ReportInputs<'a> {
    /// The run's output folder (holds `summary.json`, `track.jsonl`, `poses/`).
    pub out_dir: &'a Path,
    /// The tracked sequence, for the contact sheet (frames are decoded on demand).
    pub sequence: Option<&'a dyn Sequence>,
    /// Ground-truth poses `(stem, T_cam_obj)` in the GT object frame, for error curves.
    pub ground_truth: Option<&'a [(String, ObjectInCamera)]>,
    /// ADD / ADD-S scores of the run, for accuracy–threshold curves.
    pub evaluation: Option<&'a PoseReport>,
    /// Length of the drawn pose axes, metres.
    pub axis_length_m: f64,
    /// Frames on the contact sheet.
    pub thumbnails: usize,
}

/// One line of `track.jsonl`.
#[derive(Debug, Clone, serde::Deserialize)]
struct FrameRecord {
    stem: String,
    status: String,
    #[serde(default)]
    ms: f64,
    #[serde(default)]
    keyframe: bool,
}

fn read_records(path: &Path) -> anyhow::Result<Vec<FrameRecord>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        // An interrupted run can leave a torn last line: keep what parses.
        match serde_json::from_str::<FrameRecord>(line) {
            Ok(r) => out.push(r),
            Err(e) => eprintln!("warning: {} line {}: {e}; skipped", path.display(), i + 1),
        }
    }
    Ok(out)
}

fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// Writes `report.html` into `inputs.out_dir` and returns its path.
pub fn write_report(inputs: &ReportInputs<'_>) -> anyhow::Result<PathBuf> {
    let out = inputs.out_dir;
    let summary_path = out.join("summary.json");
    let summary: serde_json::Value = match std::fs::read_to_string(&summary_path) {
        Ok(t) => serde_json::from_str(&t)
            .with_context(|| format!("cannot parse {}", summary_path.display()))?,
        Err(_) => serde_json::Value::Object(Default::default()),
    };
    let records = read_records(&out.join("track.jsonl")).unwrap_or_default();
    let poses: HashMap<String, ObjectInCamera> =
        match sixdope_io::pose::read_pose_dir(&out.join("poses")) {
            Ok(v) => v.into_iter().collect(),
            Err(_) => HashMap::new(),
        };

    let title = summary
        .get("sequence")
        .and_then(|v| v.as_str())
        .map(str::to_string)
        .or_else(|| inputs.sequence.map(|s| s.name()))
        .unwrap_or_else(|| "sixdope run".into());

    let mut h = String::new();
    let _ = write!(
        h,
        "<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>sixdope report: {t}</title><style>\
         body{{font-family:sans-serif;margin:20px;color:#222}} table{{border-collapse:collapse}} \
         td,th{{border:1px solid #ccc;padding:3px 8px;text-align:left}} .sheet{{display:flex;flex-wrap:wrap;gap:6px}} \
         figure{{margin:0}} figcaption{{font-size:11px;color:#555}} .charts{{display:flex;flex-wrap:wrap;gap:10px}}\
         </style></head><body><h1>sixdope report: {t}</h1>",
        t = html_escape(&title)
    );

    // Summary.
    h.push_str("<h2>Summary</h2><table id=\"summary\">");
    if let Some(obj) = summary.as_object() {
        // Scalars, then one level of nested objects (e.g. the object field's) as `outer.inner`.
        let mut rows: Vec<(String, &serde_json::Value)> = Vec::new();
        for (k, v) in obj {
            match v {
                serde_json::Value::Object(inner) => {
                    for (ik, iv) in inner {
                        rows.push((format!("{k}.{ik}"), iv));
                    }
                }
                _ => rows.push((k.clone(), v)),
            }
        }
        for (k, v) in rows {
            let text = match v {
                serde_json::Value::Array(_) | serde_json::Value::Object(_) => continue,
                serde_json::Value::String(t) => t.clone(),
                serde_json::Value::Null => "–".to_string(),
                serde_json::Value::Number(n) if n.is_f64() => {
                    format!("{:.3}", n.as_f64().unwrap_or(f64::NAN))
                }
                _ => v.to_string(),
            };
            let _ = write!(
                h,
                "<tr><th>{}</th><td data-key=\"{}\">{}</td></tr>",
                html_escape(&k),
                html_escape(&k),
                html_escape(&text)
            );
        }
    }
    if let Some(e) = inputs.evaluation {
        for (k, v) in [
            ("ADD AUC (%)", format!("{:.2}", e.add_auc)),
            ("ADD-S AUC (%)", format!("{:.2}", e.adds_auc)),
            ("mean ADD (cm)", format!("{:.3}", e.add_mean_m * 100.0)),
            ("mean ADD-S (cm)", format!("{:.3}", e.adds_mean_m * 100.0)),
            ("GT frames", e.frames.to_string()),
            ("frames without prediction", e.missing.to_string()),
        ] {
            let _ = write!(h, "<tr><th>{k}</th><td class=\"metric\">{v}</td></tr>");
        }
    }
    h.push_str("</table>");

    // Contact sheet.
    if let Some(seq) = inputs.sequence {
        let n = seq.len();
        let want = inputs.thumbnails.max(1).min(n.max(1));
        let keyframes: std::collections::HashSet<&str> = records
            .iter()
            .filter(|r| r.keyframe)
            .map(|r| r.stem.as_str())
            .collect();
        let status: HashMap<&str, &str> = records
            .iter()
            .map(|r| (r.stem.as_str(), r.status.as_str()))
            .collect();
        h.push_str("<h2>Frames</h2><p>Mask tinted green, estimated pose drawn as axes (x red, y green, z blue).</p><div class=\"sheet\">");
        for k in 0..want {
            let i = if want == 1 {
                0
            } else {
                k * (n - 1) / (want - 1)
            };
            let Some(stem) = seq.stem(i).map(str::to_string) else {
                continue;
            };
            let frame = match seq.frame(i) {
                Ok(f) => f,
                Err(e) => {
                    let _ = write!(
                        h,
                        "<figure><figcaption>{}: {}</figcaption></figure>",
                        html_escape(&stem),
                        html_escape(&e.to_string())
                    );
                    continue;
                }
            };
            let png = draw::overlay_png(&frame, poses.get(&stem), inputs.axis_length_m, 2)?;
            let _ = write!(
                h,
                "<figure><img class=\"thumb\" src=\"data:image/png;base64,{}\"><figcaption>#{i} {} {}{}</figcaption></figure>",
                draw::base64(&png),
                html_escape(&stem),
                status.get(stem.as_str()).copied().unwrap_or("no record"),
                if keyframes.contains(stem.as_str()) {
                    " (keyframe)"
                } else {
                    ""
                },
            );
        }
        h.push_str("</div>");
    }

    // Pose curves.
    let ordered: Vec<(usize, &FrameRecord, Option<&ObjectInCamera>)> = records
        .iter()
        .enumerate()
        .map(|(i, r)| (i, r, poses.get(&r.stem)))
        .collect();
    h.push_str("<h2>Pose over time</h2><div class=\"charts\">");
    let comp = |f: &dyn Fn(&ObjectInCamera) -> f64| -> Vec<(f64, f64)> {
        ordered
            .iter()
            .map(|(i, _, p)| (*i as f64, p.map(f).unwrap_or(f64::NAN)))
            .collect()
    };
    let colors = ["#d62728", "#2ca02c", "#1f77b4"];
    let t_series = (0..3)
        .map(|a| Series {
            label: ["x", "y", "z"][a].into(),
            color: colors[a],
            points: comp(&|p| p.translation()[a] * 100.0),
        })
        .collect();
    h.push_str(
        &LinePlot {
            title: "Object translation in camera".into(),
            x_label: "frame".into(),
            y_label: "cm".into(),
            series: t_series,
            y_range: None,
        }
        .to_svg(),
    );
    let r_series = (0..3)
        .map(|a| Series {
            label: ["rx", "ry", "rz"][a].into(),
            color: colors[a],
            points: comp(&|p| so3::log(&p.se3().rotation)[a].to_degrees()),
        })
        .collect();
    h.push_str(
        &LinePlot {
            title: "Object rotation in camera (axis-angle)".into(),
            x_label: "frame".into(),
            y_label: "degrees".into(),
            series: r_series,
            y_range: None,
        }
        .to_svg(),
    );
    h.push_str("</div>");

    // Errors against ground truth (after the model-free alignment at the first common frame).
    if let Some(gt) = inputs.ground_truth {
        let gt_map: HashMap<&str, &ObjectInCamera> =
            gt.iter().map(|(s, p)| (s.as_str(), p)).collect();
        let reference = records
            .iter()
            .find_map(|r| Some((poses.get(&r.stem)?, *gt_map.get(r.stem.as_str())?)));
        if let Some((p0, g0)) = reference {
            let align = p0.inverse() * *g0;
            let mut te = Vec::new();
            let mut re = Vec::new();
            for (i, r) in records.iter().enumerate() {
                let (Some(p), Some(g)) = (poses.get(&r.stem), gt_map.get(r.stem.as_str())) else {
                    te.push((i as f64, f64::NAN));
                    re.push((i as f64, f64::NAN));
                    continue;
                };
                let a = *p * align;
                te.push((i as f64, (a.translation() - g.translation()).norm() * 100.0));
                re.push((
                    i as f64,
                    so3::angle_between(&a.se3().rotation, &g.se3().rotation).to_degrees(),
                ));
            }
            h.push_str("<h2>Errors against ground truth</h2><div class=\"charts\">");
            for (title, unit, pts, c) in [
                ("Translation error", "cm", te, "#d62728"),
                ("Rotation error", "degrees", re, "#1f77b4"),
            ] {
                h.push_str(
                    &LinePlot {
                        title: title.into(),
                        x_label: "frame".into(),
                        y_label: unit.into(),
                        series: vec![Series {
                            label: title.split(' ').next().unwrap_or(title).into(),
                            color: c,
                            points: pts,
                        }],
                        y_range: None,
                    }
                    .to_svg(),
                );
            }
            h.push_str("</div>");
        }
    }

    // Accuracy-threshold curves.
    if let Some(e) = inputs.evaluation {
        let curve = |f: &dyn Fn(&sixdope_eval::FrameError) -> Option<f64>| -> Vec<(f64, f64)> {
            let n = e.per_frame.len().max(1) as f64;
            (0..=100)
                .map(|mm| {
                    let t = mm as f64 / 1000.0;
                    let ok = e
                        .per_frame
                        .iter()
                        .filter(|fe| f(fe).is_some_and(|v| v < t))
                        .count();
                    (mm as f64 / 10.0, 100.0 * ok as f64 / n)
                })
                .collect()
        };
        h.push_str("<h2>Accuracy–threshold curves</h2><div class=\"charts\">");
        h.push_str(
            &LinePlot {
                title: format!(
                    "ADD (AUC {:.2}) and ADD-S (AUC {:.2})",
                    e.add_auc, e.adds_auc
                ),
                x_label: "threshold (cm)".into(),
                y_label: "frames under threshold (%)".into(),
                series: vec![
                    Series {
                        label: "ADD".into(),
                        color: "#d62728",
                        points: curve(&|fe| fe.add_m),
                    },
                    Series {
                        label: "ADD-S".into(),
                        color: "#1f77b4",
                        points: curve(&|fe| fe.adds_m),
                    },
                ],
                y_range: Some((0.0, 100.0)),
            }
            .to_svg(),
        );
        h.push_str("</div>");
    }

    // Timing.
    let ms: Vec<f64> = records.iter().map(|r| r.ms).collect();
    if !ms.is_empty() {
        h.push_str("<h2>Timing</h2><div class=\"charts\">");
        h.push_str(&svg::histogram_svg(
            "Processing time per frame",
            "milliseconds",
            &ms,
            30,
        ));
        h.push_str("</div>");
    }

    // Keyframes.
    let kfs: Vec<&str> = records
        .iter()
        .filter(|r| r.keyframe)
        .map(|r| r.stem.as_str())
        .collect();
    let _ = write!(
        h,
        "<h2>Keyframes</h2><p id=\"keyframes\">{} keyframes: {}</p>",
        kfs.len(),
        html_escape(&kfs.join(", "))
    );

    // `"field": null` in summary.json: this run had no field, so model files in the folder are
    // an earlier run's.
    let field_ran = !summary.get("field").is_some_and(|f| f.is_null());
    model_views(&mut h, out, field_ran);

    h.push_str("</body></html>\n");
    let path = out.join("report.html");
    std::fs::write(&path, h).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(path)
}

/// Pixels of each six-view render (square).
const VIEW_SIZE: usize = 200;

/// The "Object model" section: `gaussians.ply` and `mesh.ply` from six views, both framed on the
/// splats' bounds (the mesh's when there are no splats), or a note saying why a render is absent.
fn model_views(h: &mut String, out: &Path, field_ran: bool) {
    h.push_str("<h2>Object model</h2>");
    if !field_ran {
        h.push_str(
            "<p class=\"note\" id=\"no-model\">No object model: the object field did not run \
             (tracker only, e.g. <code>--no-field</code>); model files left in the folder by an \
             earlier run are not shown.</p>",
        );
        return;
    }
    let splats_path = out.join("gaussians.ply");
    let mesh_path = out.join("mesh.ply");
    let splats = splats_path.is_file().then(|| {
        sixdope_io::gaussian_ply::read_gaussian_ply(&splats_path)
            .map(|d| crate::cmd::splat::model_from_ply(&d))
            .map_err(anyhow::Error::from)
            .and_then(|m| {
                m.validate()?;
                Ok(m)
            })
    });
    let mesh = mesh_path
        .is_file()
        .then(|| sixdope_io::mesh::read_mesh(&mesh_path).map_err(anyhow::Error::from));
    if splats.is_none() && mesh.is_none() {
        h.push_str(
            "<p class=\"note\" id=\"no-model\">No object model: the run wrote no <code>gaussians.ply</code> \
             or <code>mesh.ply</code> (tracker only, e.g. <code>--no-field</code>, or the field made no splats).</p>",
        );
        return;
    }
    let splat_model = match &splats {
        Some(Ok(m)) if !m.is_empty() => Some(m),
        _ => None,
    };
    let tri = match &mesh {
        Some(Ok(m)) if !m.vertices.is_empty() => Some(m),
        _ => None,
    };
    let pts: Vec<sixdope_geom::Vec3> = match (splat_model, tri) {
        (Some(m), _) => m
            .means
            .iter()
            .map(|p| sixdope_geom::Vec3::new(p[0], p[1], p[2]))
            .collect(),
        (None, Some(t)) => t.vertices.clone(),
        (None, None) => Vec::new(),
    };
    let framing = views::robust_bounds(&pts);
    let camera = views::view_camera(VIEW_SIZE);
    let (Some((centre, radius)), Ok(camera)) = (framing, camera) else {
        h.push_str("<p class=\"note\">The model files hold no usable points.</p>");
        return;
    };
    let six = views::six_views(&centre, views::view_distance(radius));
    let _ = write!(
        h,
        "<p>Object frame, views from the six axis directions at {:.0} cm from the centre \
         ({:.1} cm radius); image down is the object's +z in the side views.</p>",
        views::view_distance(radius) * 100.0,
        radius * 100.0
    );
    type RenderFn<'a> =
        Box<dyn Fn(&views::View) -> anyhow::Result<sixdope_geom::Image<[u8; 3]>> + 'a>;
    let rows: [(&str, &str, &Path, Option<anyhow::Result<RenderFn<'_>>>); 2] = [
        (
            "splats",
            "Splats (gaussians.ply)",
            &splats_path,
            splats.as_ref().map(|r| match r {
                Ok(m) => Ok(
                    Box::new(move |v: &views::View| views::render_splats(m, &camera, v))
                        as RenderFn<'_>,
                ),
                Err(e) => Err(anyhow::anyhow!("{e:#}")),
            }),
        ),
        (
            "mesh",
            "Mesh (mesh.ply)",
            &mesh_path,
            mesh.as_ref().map(|r| match r {
                Ok(m) => {
                    Ok(
                        Box::new(move |v: &views::View| Ok(views::render_mesh(m, &camera, v).rgb))
                            as RenderFn<'_>,
                    )
                }
                Err(e) => Err(anyhow::anyhow!("{e:#}")),
            }),
        ),
    ];
    for (id, title, path, render) in rows {
        let _ = write!(h, "<h3>{title}</h3>");
        let render = match render {
            None => {
                let _ = write!(
                    h,
                    "<p class=\"note\" id=\"no-{id}\">{} was not written by this run.</p>",
                    html_escape(&path.display().to_string())
                );
                continue;
            }
            Some(Err(e)) => {
                let _ = write!(
                    h,
                    "<p class=\"note\" id=\"no-{id}\">cannot read {}: {}</p>",
                    html_escape(&path.display().to_string()),
                    html_escape(&format!("{e:#}"))
                );
                continue;
            }
            Some(Ok(f)) => f,
        };
        let _ = write!(h, "<div class=\"sheet\" id=\"{id}-views\">");
        for v in &six {
            let img = render(v).and_then(|img| draw::png(&img));
            match img {
                Ok(png) => {
                    let _ = write!(
                        h,
                        "<figure><img class=\"view {id}\" src=\"data:image/png;base64,{}\"><figcaption>{id} from {}</figcaption></figure>",
                        draw::base64(&png),
                        v.name
                    );
                }
                Err(e) => {
                    let _ = write!(
                        h,
                        "<figure><figcaption>{id} from {}: {}</figcaption></figure>",
                        v.name,
                        html_escape(&format!("{e:#}"))
                    );
                }
            }
        }
        h.push_str("</div>");
    }
}
