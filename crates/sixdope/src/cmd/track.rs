//! `sixdope track SEQ --out OUT`: tracks the masked object through a sequence and writes
//! `OUT/poses/<stem>.txt` (4x4 `T_cam_obj`, written as soon as each frame is done),
//! `OUT/track.jsonl` (one line per frame, flushed per line) and `OUT/summary.json`. With
//! `--eval MODEL` (points `.xyz` or a mesh), or when the sequence has ground truth and a model is
//! found next to it, ADD / ADD-S AUCs are printed at the end.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Instant;

use anyhow::Context;
use sixdope_geom::{ObjectInCamera, Vec3};
use sixdope_io::sequence::{Format, OpenOptions, Sequence, open_sequence};
use sixdope_track::{FrameInput, TrackStatus, Tracker, TrackerConfig};

/// Arguments of `sixdope track`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Sequence folder (YCBInEOAT, YCB-V or a `sixdope synth` output).
    pub seq: PathBuf,
    /// Output folder (created; existing files of the same names are replaced).
    #[arg(long)]
    pub out: PathBuf,
    /// Dataset layout (ycbineoat, ycbv, ho3d, bop); detected when omitted.
    #[arg(long)]
    pub format: Option<String>,
    /// Object to track in multi-object layouts (e.g. a YCB-V object name).
    #[arg(long)]
    pub object: Option<String>,
    /// Mask folder instead of the layout's default (relative to SEQ or absolute).
    #[arg(long)]
    pub masks: Option<PathBuf>,
    /// Ground-truth pose folder instead of the layout's default (relative to SEQ or absolute).
    #[arg(long)]
    pub poses: Option<PathBuf>,
    /// First frame (index into the sorted frames).
    #[arg(long, default_value_t = 0)]
    pub start: usize,
    /// One past the last frame (default: all).
    #[arg(long)]
    pub end: Option<usize>,
    /// Take every S-th frame.
    #[arg(long, default_value_t = 1)]
    pub stride: usize,
    /// Model for ADD / ADD-S: a points file (`.xyz`) or a mesh (`.obj`, `.ply`, `.stl`).
    #[arg(long)]
    pub eval: Option<PathBuf>,
    /// Use only the first frame's mask (live use); later masks are predicted by the tracker.
    #[arg(long)]
    pub first_mask_only: bool,
    /// Also optimize non-fixed keyframes in every frame's pose graph.
    #[arg(long)]
    pub optimize_keyframes: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// What a tracking run did, as written to `summary.json`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Summary {
    /// Sequence name.
    pub sequence: String,
    /// Frames processed (including lost and skipped ones).
    pub frames: usize,
    /// Frames tracked normally.
    pub ok: usize,
    /// Frames re-localized after being lost.
    pub relocalized: usize,
    /// Stems of the lost frames.
    pub lost_frames: Vec<String>,
    /// Stems of frames whose files could not be read.
    pub skipped_frames: Vec<String>,
    /// Keyframes in the pool at the end.
    pub keyframes: usize,
    /// Mean tracker time per frame (decoded frame in, pose out), milliseconds.
    pub mean_ms: f64,
    /// Median tracker time per frame, milliseconds.
    pub median_ms: f64,
    /// Mean wall time per frame including decoding (overlapped with tracking), milliseconds.
    pub mean_wall_ms: f64,
    /// ADD AUC (percent) when evaluated.
    pub add_auc: Option<f64>,
    /// ADD-S AUC (percent) when evaluated.
    pub adds_auc: Option<f64>,
}

/// Opens the sequence named by `args`.
pub fn open(args: &Args) -> anyhow::Result<Box<dyn Sequence>> {
    let format = match &args.format {
        Some(f) => Some(f.parse::<Format>().map_err(|e| anyhow::anyhow!(e))?),
        None => None,
    };
    let opts = OpenOptions {
        format,
        object: args.object.clone(),
        masks_dir: args.masks.clone(),
        poses_dir: args.poses.clone(),
    };
    open_sequence(&args.seq, &opts).with_context(|| format!("opening {}", args.seq.display()))
}

/// Loads model points for ADD / ADD-S from a `.xyz` points file or a mesh.
pub fn load_model_points(path: &Path) -> anyhow::Result<Vec<Vec3>> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    if ext == "xyz" || ext == "txt" {
        Ok(sixdope_io::mesh::read_points_xyz(path)?)
    } else {
        let mesh = sixdope_io::mesh::read_mesh(path)?;
        let pts = mesh
            .sample_surface(4000, 7)
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        Ok(pts.into_iter().map(|(p, _)| p).collect())
    }
}

/// The model of a sequence with GT: `SEQ/points.xyz` (what `sixdope synth` writes), else
/// `models/<object>/points.xyz` in the sequence folder's ancestors.
fn find_model(seq: &Path, object: Option<&str>) -> Option<PathBuf> {
    let own = seq.join("points.xyz");
    if own.is_file() {
        return Some(own);
    }
    let obj = object?;
    let mut dir = std::fs::canonicalize(seq).ok()?;
    for _ in 0..4 {
        let p = dir.join("models").join(obj).join("points.xyz");
        if p.is_file() {
            return Some(p);
        }
        dir = dir.parent()?.to_path_buf();
    }
    None
}

/// Options of [`track_sequence`] beyond the sequence.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Frame indices to process, in order.
    pub indices: Vec<usize>,
    /// Tracker settings.
    pub config: TrackerConfig,
    /// Feed the tracker only the first frame's mask.
    pub first_mask_only: bool,
    /// Show a progress bar.
    pub progress: bool,
}

/// Tracked poses and GT collected by a run.
pub struct RunOutput {
    /// The summary (also written to `summary.json`).
    pub summary: Summary,
    /// `(stem, T_cam_obj)` of every frame with a pose.
    pub poses: Vec<(String, ObjectInCamera)>,
    /// `(stem, GT T_cam_obj)` where the sequence has it.
    pub gt: Vec<(String, ObjectInCamera)>,
}

fn median(v: &[f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    s[s.len() / 2]
}

/// Tracks `seq` over `opts.indices`, writing poses, the per-frame log and the summary into `out`.
/// Frames that cannot be read are skipped with a warning; tracking goes on.
pub fn track_sequence(
    seq: Box<dyn Sequence>,
    opts: &RunOptions,
    out: &Path,
) -> anyhow::Result<RunOutput> {
    let poses_dir = out.join("poses");
    std::fs::create_dir_all(&poses_dir)
        .with_context(|| format!("creating {}", poses_dir.display()))?;
    let log_path = out.join("track.jsonl");
    let mut log = std::io::BufWriter::new(
        std::fs::File::create(&log_path)
            .with_context(|| format!("creating {}", log_path.display()))?,
    );
    let name = seq.name();
    let stems: Vec<String> = opts
        .indices
        .iter()
        .map(|&i| seq.stem(i).unwrap_or("?").to_string())
        .collect();
    let bar = if opts.progress {
        let b = indicatif::ProgressBar::new(opts.indices.len() as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{bar:40} {pos}/{len} frames  {per_sec}  eta {eta}  {msg}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b
    } else {
        indicatif::ProgressBar::hidden()
    };
    let mut tracker = Tracker::new(opts.config);
    let mut summary = Summary {
        sequence: name,
        frames: 0,
        ok: 0,
        relocalized: 0,
        lost_frames: Vec::new(),
        skipped_frames: Vec::new(),
        keyframes: 0,
        mean_ms: 0.0,
        median_ms: 0.0,
        mean_wall_ms: 0.0,
        add_auc: None,
        adds_auc: None,
    };
    let mut times = Vec::new();
    let mut poses = Vec::new();
    let mut gt = Vec::new();
    let wall = Instant::now();
    // Decode ahead on a second thread while the tracker works.
    let (tx, rx) = mpsc::sync_channel(3);
    let indices = opts.indices.clone();
    let result: anyhow::Result<()> = std::thread::scope(|s| {
        s.spawn(move || {
            for (k, &i) in indices.iter().enumerate() {
                if tx.send((k, seq.frame(i))).is_err() {
                    break;
                }
            }
        });
        let mut first = true;
        for (k, frame) in rx {
            let stem = stems[k].clone();
            let (res, status_str) = match frame {
                Ok(f) => {
                    if let Some(g) = f.gt_pose {
                        gt.push((stem.clone(), g));
                    }
                    let mask = if opts.first_mask_only && !first {
                        None
                    } else {
                        f.mask.as_ref()
                    };
                    if first && mask.is_none() {
                        bar.suspend(|| {
                            eprintln!(
                                "warning: frame {stem} has no mask: the object is not defined yet"
                            )
                        });
                    }
                    let r = tracker.process(&FrameInput {
                        index: opts.indices[k],
                        rgb: &f.rgb,
                        depth: &f.depth,
                        mask,
                        camera: &f.camera,
                    });
                    if tracker.keyframes().is_empty() {
                        // Not initialised: no pose to report yet.
                    } else {
                        first = false;
                    }
                    let s = r.status.as_str();
                    (r, s)
                }
                Err(e) => {
                    bar.suspend(|| eprintln!("warning: skipping frame {stem}: {e}"));
                    summary.skipped_frames.push(stem.clone());
                    (tracker.skip(&e.to_string()), "skipped")
                }
            };
            summary.frames += 1;
            match (status_str, res.status) {
                ("skipped", _) => {}
                (_, TrackStatus::Ok) => summary.ok += 1,
                (_, TrackStatus::Relocalized) => summary.relocalized += 1,
                (_, TrackStatus::Lost) => {
                    summary.lost_frames.push(stem.clone());
                    if let Some(r) = &res.reason {
                        bar.suspend(|| eprintln!("warning: frame {stem} lost: {r}"));
                    }
                }
            }
            if status_str != "skipped" {
                times.push(res.ms);
            }
            let has_pose = !tracker.keyframes().is_empty();
            if has_pose {
                let path = poses_dir.join(format!("{stem}.txt"));
                sixdope_io::pose::write_pose(&path, &res.pose)?;
                poses.push((stem.clone(), res.pose));
            }
            let line = serde_json::json!({
                "stem": stem,
                "index": opts.indices[k],
                "status": status_str,
                "inliers": res.inliers,
                "features": res.features,
                "support": (res.support * 1000.0).round() / 1000.0,
                "keyframe": res.keyframe,
                "keyframes_used": res.keyframes_used,
                "ms": (res.ms * 100.0).round() / 100.0,
                "ms_observe": (res.ms_observe * 100.0).round() / 100.0,
                "ms_match": (res.ms_match * 100.0).round() / 100.0,
                "ms_graph": (res.ms_graph * 100.0).round() / 100.0,
                "reason": res.reason,
            });
            writeln!(log, "{line}").with_context(|| format!("writing {}", log_path.display()))?;
            log.flush()
                .with_context(|| format!("writing {}", log_path.display()))?;
            bar.set_message(format!(
                "{} keyframes, {:.1} ms/frame",
                tracker.keyframes().len(),
                times.iter().sum::<f64>() / times.len().max(1) as f64
            ));
            bar.inc(1);
        }
        Ok(())
    });
    result?;
    bar.finish_and_clear();
    summary.keyframes = tracker.keyframes().len();
    summary.mean_ms = times.iter().sum::<f64>() / times.len().max(1) as f64;
    summary.median_ms = median(&times);
    summary.mean_wall_ms = wall.elapsed().as_secs_f64() * 1e3 / summary.frames.max(1) as f64;
    Ok(RunOutput { summary, poses, gt })
}

/// Writes `summary.json` into `out`.
pub fn write_summary(out: &Path, summary: &Summary) -> anyhow::Result<()> {
    let p = out.join("summary.json");
    let text = serde_json::to_string_pretty(summary)?;
    std::fs::write(&p, text + "\n").with_context(|| format!("writing {}", p.display()))
}

/// Scores poses against GT with model points; prints and returns `(ADD AUC, ADD-S AUC)`.
pub fn evaluate(
    points: Vec<Vec3>,
    gt: &[(String, ObjectInCamera)],
    pred: &[(String, ObjectInCamera)],
) -> anyhow::Result<(f64, f64)> {
    let ev = sixdope_eval::PoseEvaluation::new(points)?;
    let rep = ev.evaluate(gt, pred)?;
    println!(
        "ADD-S AUC {:.2}   ADD AUC {:.2}   (mean ADD-S {:.1} mm, mean ADD {:.1} mm, {} GT frames, {} without a pose)",
        rep.adds_auc,
        rep.add_auc,
        rep.adds_mean_m * 1e3,
        rep.add_mean_m * 1e3,
        rep.frames,
        rep.missing
    );
    Ok((rep.add_auc, rep.adds_auc))
}

/// Runs `sixdope track`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let seq = open(&args)?;
    let n = seq.len();
    let end = args.end.unwrap_or(n).min(n);
    if args.start >= end {
        anyhow::bail!(
            "{}: empty frame range {}..{} (the sequence has {n} frames)",
            args.seq.display(),
            args.start,
            end
        );
    }
    let indices: Vec<usize> = (args.start..end).step_by(args.stride.max(1)).collect();
    let config = TrackerConfig {
        optimize_keyframes: args.optimize_keyframes,
        ..TrackerConfig::default()
    };
    let opts = RunOptions {
        indices,
        config,
        first_mask_only: args.first_mask_only,
        progress: !args.quiet,
    };
    let model = match &args.eval {
        Some(p) => Some(load_model_points(p)?),
        None => None,
    };
    let mut out = track_sequence(seq, &opts, &args.out)?;
    let s = &mut out.summary;
    println!(
        "{}: {} frames, {} ok, {} relocalized, {} lost, {} skipped, {} keyframes, {:.1} ms/frame mean ({:.1} median, {:.1} wall incl. decoding)",
        s.sequence,
        s.frames,
        s.ok,
        s.relocalized,
        s.lost_frames.len(),
        s.skipped_frames.len(),
        s.keyframes,
        s.mean_ms,
        s.median_ms,
        s.mean_wall_ms
    );
    let model = match model {
        Some(m) => Some(m),
        None if !out.gt.is_empty() => match find_model(&args.seq, args.object.as_deref()) {
            Some(p) => {
                println!("scoring with the model points {}", p.display());
                Some(load_model_points(&p)?)
            }
            None => {
                println!("the sequence has ground truth: pass --eval MODEL to score ADD / ADD-S");
                None
            }
        },
        None => None,
    };
    if let Some(points) = model {
        if out.gt.is_empty() {
            println!("no ground-truth poses in the sequence: nothing to score (see --poses)");
        } else {
            let (add, adds) = evaluate(points, &out.gt, &out.poses)?;
            s.add_auc = Some(add);
            s.adds_auc = Some(adds);
        }
    }
    write_summary(&args.out, s)?;
    println!("poses in {}", args.out.join("poses").display());
    Ok(())
}
