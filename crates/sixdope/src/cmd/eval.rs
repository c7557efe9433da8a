//! `sixdope eval`: scores a folder of predicted poses against a folder of ground-truth poses
//! (ADD / ADD-S AUC over [0, 0.1] m, as the BundleSDF benchmark computes them), and optionally a
//! reconstructed mesh against the ground-truth mesh (Chamfer distance, cm).

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use sixdope_eval::{ChamferOptions, PoseEvaluation, PoseReport, reference_frame};
use sixdope_geom::{TriMesh, Vec3};
use sixdope_io::pose::read_pose_dir;

/// Arguments of `sixdope eval`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Folder of ground-truth pose files (`<stem>.txt`, 4x4 object-in-camera, metres).
    #[arg(long, value_name = "DIR")]
    pub gt: PathBuf,
    /// Folder of predicted pose files, matched to the ground truth by file stem.
    #[arg(long, value_name = "DIR")]
    pub pred: PathBuf,
    /// Model points for ADD / ADD-S: `points.xyz`, or a mesh (OBJ/PLY/STL) to sample.
    #[arg(long, value_name = "FILE")]
    pub model: PathBuf,
    /// Ground-truth mesh (GT object frame) for the Chamfer distance.
    #[arg(long, value_name = "FILE", requires = "pred_mesh")]
    pub gt_mesh: Option<PathBuf>,
    /// Reconstructed mesh (the tracker's object frame) for the Chamfer distance.
    #[arg(long, value_name = "FILE", requires = "gt_mesh")]
    pub pred_mesh: Option<PathBuf>,
    /// Refine the reconstructed mesh onto the GT mesh with point-to-point ICP (2 cm threshold)
    /// before the Chamfer distance.
    #[arg(long)]
    pub icp: bool,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Score the predictions as they are, without the first-frame alignment
    /// `pred_i * pred_0^-1 * gt_0` (for methods that predict in the GT object frame).
    #[arg(long)]
    pub no_align: bool,
    /// Points sampled on `--model` when it is a mesh.
    #[arg(long, default_value_t = 10_000, value_name = "N")]
    pub model_samples: usize,
    /// Points sampled on each mesh for the Chamfer distance.
    #[arg(long, default_value_t = 100_000, value_name = "N")]
    pub mesh_samples: usize,
    /// Seed of the surface sampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Also score the mesh with completeness over only the part of the GT surface this sequence
    /// observed (the GT samples that face the camera and agree with its depth within 1 cm in
    /// some frame, at the `--gt` poses; accuracy still against all of it), as BundleSDF scores
    /// HO3D against its visible mesh.
    #[arg(long, value_name = "SEQ", requires = "gt_mesh")]
    pub visible_from: Option<PathBuf>,
    /// Object of a multi-object sequence (YCB-V) for `--visible-from`.
    #[arg(long, value_name = "NAME", requires = "visible_from")]
    pub object: Option<String>,
    /// Use every N-th frame of `--visible-from`.
    #[arg(long, default_value_t = 5, value_name = "N")]
    pub visible_stride: usize,
}

/// What `--json` prints: the pose summary, plus the Chamfer distance and its two directions when
/// meshes were given.
#[derive(serde::Serialize)]
struct JsonOut<'a> {
    frames: usize,
    missing: usize,
    unmatched_predictions: usize,
    reference_stem: Option<&'a str>,
    add_auc: f64,
    adds_auc: f64,
    add_mean_m: f64,
    adds_mean_m: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    chamfer_cm: Option<f64>,
    /// Mean distance from GT surface samples to the reconstruction (completeness), cm.
    #[serde(skip_serializing_if = "Option::is_none")]
    chamfer_gt_to_pred_cm: Option<f64>,
    /// Mean distance from reconstruction samples to the GT surface (accuracy), cm.
    #[serde(skip_serializing_if = "Option::is_none")]
    chamfer_pred_to_gt_cm: Option<f64>,
    /// Chamfer distance with completeness over the observed part of the GT surface
    /// (`--visible-from`), cm.
    #[serde(skip_serializing_if = "Option::is_none")]
    chamfer_visible_cm: Option<f64>,
    /// Share of the GT surface the sequence observed (`--visible-from`).
    #[serde(skip_serializing_if = "Option::is_none")]
    visible_fraction: Option<f64>,
    /// Mean |measured depth - GT surface depth| of the observed samples in the alignment frame
    /// (`--visible-from`), mm: how far the reference itself is from the depth.
    #[serde(skip_serializing_if = "Option::is_none")]
    depth_residual_reference_mm: Option<f64>,
    /// The same, median over the frames used (`--visible-from`), mm.
    #[serde(skip_serializing_if = "Option::is_none")]
    depth_residual_median_mm: Option<f64>,
}

/// Runs `sixdope eval`.
pub fn run(args: Args) -> anyhow::Result<()> {
    if args.model_samples == 0 || args.mesh_samples == 0 {
        bail!("--model-samples and --mesh-samples must be positive");
    }
    let gt = read_pose_dir(&args.gt).context("reading ground-truth poses")?;
    if gt.is_empty() {
        bail!(
            "no pose files (*.txt) in ground-truth folder {}",
            args.gt.display()
        );
    }
    let pred = read_pose_dir(&args.pred).context("reading predicted poses")?;
    if pred.is_empty() {
        bail!(
            "no pose files (*.txt) in prediction folder {}",
            args.pred.display()
        );
    }
    let points = load_model_points(&args.model, args.model_samples, args.seed)?;
    let n_points = points.len();
    let report = PoseEvaluation::new(points)
        .with_context(|| format!("model {}", args.model.display()))?
        .with_alignment(!args.no_align)
        .evaluate(&gt, &pred)
        .with_context(|| {
            format!(
                "scoring {} against {}",
                args.pred.display(),
                args.gt.display()
            )
        })?;

    let (chamfer, visible) = match (&args.gt_mesh, &args.pred_mesh) {
        (Some(g), Some(p)) => {
            let gt_mesh = load_mesh(g)?;
            let pred_mesh = load_mesh(p)?;
            let (_, t_gt0, t_pred0) = reference_frame(&gt, &pred)
                .context("no frame has both a ground-truth and a predicted pose")?;
            let opts = ChamferOptions {
                icp: args.icp,
                n_samples: args.mesh_samples,
                seed: args.seed,
                ..ChamferOptions::default()
            };
            let what = || format!("Chamfer distance of {} to {}", p.display(), g.display());
            let full = sixdope_eval::chamfer(&gt_mesh, &pred_mesh, &t_gt0, &t_pred0, &opts)
                .with_context(what)?;
            let visible = match &args.visible_from {
                Some(dir) => {
                    let vis = observed_surface(&args, dir, &gt_mesh, &gt)?;
                    let r = sixdope_eval::chamfer_observed(
                        &gt_mesh,
                        &vis.visible_points(),
                        &pred_mesh,
                        &t_gt0,
                        &t_pred0,
                        &opts,
                    )
                    .with_context(what)?;
                    let res = vis.depth_residuals();
                    let all: Vec<f64> = res.iter().map(|r| r.1).collect();
                    let median = (!all.is_empty()).then(|| super::track::median(&all));
                    let reference = report
                        .reference_stem
                        .as_deref()
                        .and_then(|st| res.iter().find(|r| r.0 == st))
                        .map(|r| r.1);
                    Some((r, vis.fraction(), reference, median))
                }
                None => None,
            };
            (Some(full), visible)
        }
        _ => (None, None),
    };

    if args.json {
        let out = JsonOut {
            frames: report.frames,
            missing: report.missing,
            unmatched_predictions: report.unmatched_predictions,
            reference_stem: report.reference_stem.as_deref(),
            add_auc: report.add_auc,
            adds_auc: report.adds_auc,
            add_mean_m: report.add_mean_m,
            adds_mean_m: report.adds_mean_m,
            chamfer_cm: chamfer.as_ref().map(|c| c.chamfer_cm),
            chamfer_gt_to_pred_cm: chamfer.as_ref().map(|c| c.gt_to_pred_m * 100.0),
            chamfer_pred_to_gt_cm: chamfer.as_ref().map(|c| c.pred_to_gt_m * 100.0),
            chamfer_visible_cm: visible.as_ref().map(|v| v.0.chamfer_cm),
            visible_fraction: visible.as_ref().map(|v| v.1),
            depth_residual_reference_mm: visible.as_ref().and_then(|v| v.2).map(|r| r * 1e3),
            depth_residual_median_mm: visible.as_ref().and_then(|v| v.3).map(|r| r * 1e3),
        };
        println!("{}", serde_json::to_string(&out)?);
    } else {
        print_table(&args, &report, n_points, chamfer.as_ref());
        if let Some((c, fraction, reference, median)) = &visible {
            println!(
                "Chamfer distance {:.3} cm with completeness over the observed {:.1} % of the GT \
                 surface ({:.3} cm; accuracy {:.3} cm, against all of it)",
                c.chamfer_cm,
                fraction * 100.0,
                c.gt_to_pred_m * 100.0,
                c.pred_to_gt_m * 100.0
            );
            if let (Some(r), Some(m)) = (reference, median) {
                println!(
                    "GT model vs measured depth at the GT poses: {:.2} mm in the alignment frame, \
                     {:.2} mm median over the frames used (mean |depth - GT surface| of the \
                     observed samples; a mesh aligned by that frame is off by about as much)",
                    r * 1e3,
                    m * 1e3
                );
            }
        }
    }
    Ok(())
}

fn print_table(
    args: &Args,
    r: &PoseReport,
    n_points: usize,
    chamfer: Option<&sixdope_eval::ChamferReport>,
) {
    println!("ground truth  {} ({} frames)", args.gt.display(), r.frames);
    println!(
        "predictions   {} ({} GT frames without a prediction, {} predictions without GT)",
        args.pred.display(),
        r.missing,
        r.unmatched_predictions
    );
    println!("model         {} ({n_points} points)", args.model.display());
    match &r.reference_stem {
        Some(s) => println!("aligned at    frame {s} (pred_i * pred_0^-1 * gt_0)"),
        None => println!("aligned at    - (no alignment)"),
    }
    println!();
    println!("metric   AUC [0, 0.1 m] (%)   mean (cm)");
    println!(
        "ADD      {:>17.2}   {:>9.3}",
        r.add_auc,
        r.add_mean_m * 100.0
    );
    println!(
        "ADD-S    {:>17.2}   {:>9.3}",
        r.adds_auc,
        r.adds_mean_m * 100.0
    );
    if let Some(c) = chamfer {
        println!();
        println!(
            "Chamfer distance {:.3} cm ({}; {} of {} predicted faces inside the GT box + 0.3 m)",
            c.chamfer_cm,
            match c.icp_fitness {
                Some(f) => format!("after ICP, fitness {f:.3}"),
                None => "no ICP".to_string(),
            },
            c.pred_faces_kept,
            c.pred_faces_total
        );
        println!(
            "  GT -> reconstruction {:.3} cm (completeness), reconstruction -> GT {:.3} cm (accuracy)",
            c.gt_to_pred_m * 100.0,
            c.pred_to_gt_m * 100.0
        );
    }
}

/// The part of the GT surface that the sequence `dir` observed at the `--gt` poses.
fn observed_surface(
    args: &Args,
    dir: &Path,
    gt_mesh: &TriMesh,
    gt: &[(String, sixdope_geom::ObjectInCamera)],
) -> anyhow::Result<sixdope_eval::VisibleSurface> {
    let opts = sixdope_io::OpenOptions {
        object: args.object.clone(),
        ..Default::default()
    };
    let seq = sixdope_io::open_sequence(dir, &opts)
        .with_context(|| format!("opening {}", dir.display()))?;
    let obs = ObservedOptions {
        stride: args.visible_stride,
        samples: args.mesh_samples,
        seed: args.seed,
        progress: !args.json,
    };
    observed_surface_of(seq.as_ref(), gt, gt_mesh, &obs)
        .with_context(|| format!("visible surface from {}", dir.display()))
}

/// How [`observed_surface_of`] samples and reads the sequence.
pub(crate) struct ObservedOptions {
    /// Every `stride`-th frame is used.
    pub stride: usize,
    /// GT surface samples.
    pub samples: usize,
    /// Sampling seed.
    pub seed: u64,
    /// Show a progress bar.
    pub progress: bool,
}

/// The part of `gt_mesh` (GT object frame) that `seq` observed at the poses `gt` (matched by
/// stem), for [`sixdope_eval::chamfer_observed`]. Skipped frames are counted in a warning; no
/// usable frame at all is an error.
pub(crate) fn observed_surface_of(
    seq: &dyn sixdope_io::Sequence,
    gt: &[(String, sixdope_geom::ObjectInCamera)],
    gt_mesh: &TriMesh,
    opts: &ObservedOptions,
) -> anyhow::Result<sixdope_eval::VisibleSurface> {
    let by_stem: std::collections::HashMap<&str, &sixdope_geom::ObjectInCamera> =
        gt.iter().map(|(s, p)| (s.as_str(), p)).collect();
    let mut vis = sixdope_eval::VisibleSurface::from_mesh(gt_mesh, opts.samples, opts.seed)
        .context("sampling the GT mesh")?;
    let bar = if opts.progress {
        indicatif::ProgressBar::new(0).with_message("visible surface")
    } else {
        indicatif::ProgressBar::hidden()
    };
    let skipped = vis.observe_sequence(
        seq,
        opts.stride,
        |_, stem| by_stem.get(stem).map(|p| **p),
        |done, of| {
            bar.set_length(of as u64);
            bar.set_position(done as u64);
        },
    );
    bar.finish_and_clear();
    if vis.views() == 0 {
        bail!(
            "no frame could be used ({skipped} skipped: no ground-truth pose by stem, or \
             unreadable images)"
        );
    }
    if skipped > 0 {
        eprintln!(
            "warning: visible surface: {skipped} of {} frames skipped (no pose or unreadable)",
            skipped + vis.views()
        );
    }
    Ok(vis)
}

/// Model points: `*.xyz` as points, anything else as a mesh sampled uniformly by area.
fn load_model_points(path: &Path, samples: usize, seed: u64) -> anyhow::Result<Vec<Vec3>> {
    let is_xyz = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("xyz"));
    if is_xyz {
        return Ok(sixdope_io::mesh::read_points_xyz(path)?);
    }
    let mesh = load_mesh(path)?;
    let pts = mesh
        .sample_surface(samples, seed)
        .with_context(|| format!("sampling model mesh {}", path.display()))?;
    Ok(pts.into_iter().map(|(p, _)| p).collect())
}

/// Reads a mesh file (OBJ, PLY or STL, by extension); errors name the file.
fn load_mesh(path: &Path) -> anyhow::Result<TriMesh> {
    Ok(sixdope_io::mesh::read_mesh(path)?)
}
