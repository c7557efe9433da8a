//! `sixdope track SEQ --out OUT`: tracks the masked object through a sequence and writes
//! `OUT/poses/<stem>.txt` (4x4 `T_cam_obj`, written as soon as each frame is done),
//! `OUT/track.jsonl` (one line per frame, flushed per line) and `OUT/summary.json`. With
//! `--eval MODEL` (points `.xyz` or a mesh), or when the sequence has ground truth and a model is
//! found next to it, ADD / ADD-S AUCs are printed at the end.
//!
//! By default the Gaussian object field (`sixdope_track::field`) runs in its own thread beside the
//! tracker: it gets every new keyframe, and the keyframe poses it refines are handed back to the
//! tracker (held fixed in its pose graph); the tracker never waits for it (`--sync` makes it wait,
//! `--no-field` turns it off). At the end it writes `OUT/gaussians.ply` (splats, object frame),
//! `OUT/mesh.ply` (TSDF fusion of its rendered depth at the keyframes) and
//! `OUT/keyframe_poses/<stem>.txt` (the keyframe poses after its final round, in the format of
//! `OUT/poses/`). Every run ends with the self-contained `OUT/report.html` (`--no-report` skips
//! it). `--realtime FPS` releases the frames at a wall-clock rate and the tracker takes the
//! newest one, dropping the rest.
//!
//! Live use, first mask only (`--masks first`, `--first-mask-only`, or a mask folder holding a
//! single mask such as `masks_first_frame`): every later mask is propagated here, outside the
//! tracker, by `sixdope_track::mask::propagate_mask` at the constant-velocity prediction of the
//! frame's pose; the same mask goes to the tracker and, for keyframes, to the object field. The
//! masks are written to `OUT/masks/<stem>.png` (0/255) as frames are done; `track.jsonl` gets
//! each frame's mask quality and, against reference masks (`--mask-ref DIR`, else the
//! sequence's own), its IoU, summarised in `summary.json` (`masks`).
//!
//! `--box X0,Y0,X1,Y1` makes the first mask from a bounding-box prompt and the first frame's
//! depth (`sixdope_track::mask::mask_from_box`, written to `OUT/box_mask.png`) and propagates it.
//! `--camera realsense` (a build with `--features realsense`) tracks a live Intel RealSense
//! stream instead of SEQ, from a `--box` prompt, for `--end N` frames (default 300).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Instant;

use anyhow::Context;
use sixdope_geom::{Image, ObjectInCamera, Vec3};
use sixdope_io::sequence::{Format, OpenOptions, Sequence, open_sequence};
use sixdope_track::field::{FieldConfig, WorkerConfig};
use sixdope_track::mask::{
    BoxMaskConfig, ConstantVelocity, PropagationConfig, mask_from_box, propagate_mask,
};
use sixdope_track::{FrameInput, TrackStatus, Tracker, TrackerConfig};

mod field_run;
use field_run::FieldRun;

/// Arguments of `sixdope track`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Sequence folder (YCBInEOAT, YCB-V or a `sixdope synth` output); omitted with `--camera`.
    #[arg(default_value = "-", hide_default_value = true)]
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
    /// Mask folder instead of the layout's default (relative to SEQ or absolute), or `first`:
    /// the layout's masks, first frame only. With `first`, or a folder holding a single mask
    /// (e.g. `masks_first_frame`), later masks are propagated from the tracker's keyframes and
    /// written to `OUT/masks/`.
    #[arg(long)]
    pub masks: Option<PathBuf>,
    /// Reference masks for the propagated masks' IoU (relative to SEQ or absolute); default:
    /// the sequence's own masks when it has them, else `SEQ/masks/`.
    #[arg(long, value_name = "DIR")]
    pub mask_ref: Option<PathBuf>,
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
    /// Use only the first frame's mask (live use) and propagate it (as `--masks first`, or with
    /// `--masks DIR` only that folder's first mask).
    #[arg(long)]
    pub first_mask_only: bool,
    /// Also optimize non-fixed keyframes in every frame's pose graph.
    #[arg(long)]
    pub optimize_keyframes: bool,
    /// Do not write `OUT/report.html`.
    #[arg(long)]
    pub no_report: bool,
    #[command(flatten)]
    pub field: FieldArgs,
    /// Log the run to a rerun `.rrd` file (needs a build with `--features rerun`).
    #[arg(long, value_name = "FILE.rrd")]
    pub rerun: Option<PathBuf>,
    /// Stream the run to a running rerun viewer at HOST:PORT (needs `--features rerun`).
    #[arg(long, value_name = "HOST:PORT", conflicts_with = "rerun")]
    pub rerun_addr: Option<String>,
    /// Release the frames at FPS frames per wall-clock second as a camera would: the tracker
    /// always takes the newest frame and the others are dropped (figures in `summary.json`).
    #[arg(long, value_name = "FPS", value_parser = frame_rate, allow_negative_numbers = true)]
    pub realtime: Option<f64>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Bounding-box prompt `X0,Y0,X1,Y1` (pixels, exclusive ends) around the object in the first
    /// frame: the first mask is made from it and the depth (written to `OUT/box_mask.png`) and
    /// later masks are propagated, as with `--masks first`.
    #[arg(long = "box", value_name = "X0,Y0,X1,Y1", value_parser = parse_box)]
    pub bbox: Option<[u32; 4]>,
    /// Live camera instead of SEQ: `realsense` (needs a build with `--features realsense`).
    /// Tracks `--end N` frames (default 300) as they arrive; needs `--box`.
    #[arg(long, value_name = "KIND")]
    pub camera: Option<CameraKind>,
}

/// Live cameras of `--camera`.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum CameraKind {
    /// An Intel RealSense RGB-D camera (colour + depth aligned to colour, 640x480 at 30 fps).
    Realsense,
}

/// Parses `X0,Y0,X1,Y1` (pixels) for `--box`.
fn parse_box(s: &str) -> Result<[u32; 4], String> {
    let v: Vec<u32> = s
        .split(',')
        .map(|t| t.trim().parse::<u32>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("expected X0,Y0,X1,Y1 in pixels: {e}"))?;
    match v[..] {
        [x0, y0, x1, y1] if x1 > x0 && y1 > y0 => Ok([x0, y0, x1, y1]),
        [_, _, _, _] => Err("need X1 > X0 and Y1 > Y0".into()),
        _ => Err(format!("expected 4 numbers X0,Y0,X1,Y1, got {}", v.len())),
    }
}

/// Opens `--camera KIND` as a sequence of `n` live frames.
fn open_camera(kind: CameraKind, n: usize) -> anyhow::Result<Box<dyn Sequence>> {
    let CameraKind::Realsense = kind;
    #[cfg(feature = "realsense")]
    {
        use sixdope_io::source::{RealsenseOptions, RealsenseSource, SourceSequence};
        let opts = RealsenseOptions {
            max_frames: Some(n),
            ..RealsenseOptions::default()
        };
        let src = RealsenseSource::open(&opts)?;
        Ok(Box::new(SourceSequence::new("realsense", Box::new(src), n)))
    }
    #[cfg(not(feature = "realsense"))]
    {
        let _ = n;
        anyhow::bail!(
            "--camera realsense: this sixdope was built without RealSense support; rebuild with \
             `cargo build --release -p sixdope --features realsense` (librealsense2 must be found \
             by pkg-config: see .ci/realsense-lib.sh)"
        )
    }
}

/// A sequence whose first tracked frame gets its mask from a `--box` prompt
/// ([`mask_from_box`] on that frame's depth); other frames pass through.
struct BoxPrompt {
    inner: Box<dyn Sequence>,
    first: usize,
    bbox: (usize, usize, usize, usize),
    png: PathBuf,
}

impl Sequence for BoxPrompt {
    fn name(&self) -> String {
        self.inner.name()
    }
    fn len(&self) -> usize {
        self.inner.len()
    }
    fn stem(&self, i: usize) -> Option<&str> {
        self.inner.stem(i)
    }
    fn camera(&self) -> sixdope_geom::PinholeCamera {
        self.inner.camera()
    }
    fn gt_pose(&self, i: usize) -> Option<ObjectInCamera> {
        self.inner.gt_pose(i)
    }
    fn frame(&self, i: usize) -> Result<sixdope_io::Frame, sixdope_io::IoError> {
        let mut f = self.inner.frame(i)?;
        if i == self.first {
            let m = mask_from_box(&f.depth, &f.camera, self.bbox, &BoxMaskConfig::default())
                .map_err(|e| sixdope_io::IoError::Invalid(format!("--box: frame {i}: {e}")))?;
            match &f.mask {
                Some(given) if given.size() == m.size() => eprintln!(
                    "box mask: {} px, IoU {:.4} with the frame's own mask ({} px)",
                    m.count(),
                    m.iou(given),
                    given.count()
                ),
                _ => eprintln!("box mask: {} px", m.count()),
            }
            if let Some(dir) = self.png.parent() {
                std::fs::create_dir_all(dir).map_err(|e| sixdope_io::IoError::Os {
                    path: dir.to_path_buf(),
                    source: e,
                })?;
            }
            sixdope_io::image_io::write_mask_png(&self.png, &m)?;
            f.mask = Some(m);
        }
        Ok(f)
    }
}

/// Object-field switches shared by `track` and `demo`.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct FieldArgs {
    /// No Gaussian object field (tracker only; no `gaussians.ply` / `mesh.ply`).
    #[arg(long)]
    pub no_field: bool,
    /// Synchronous field (the paper's mode): the tracker waits for a round after every batch of
    /// new keyframes. Its rounds use finer crops (160 / 320 pixels) and the opacity-entropy
    /// term, which raised its ADD on the synthetic suites for about 1.7x the wall time.
    #[arg(long)]
    pub sync: bool,
    /// Ablation: train the field on every keyframe instead of the dynamic selection.
    #[arg(long)]
    pub no_kf_selection: bool,
    /// Ablation: prune by an absolute opacity threshold instead of the opacity percentile.
    #[arg(long)]
    pub vanilla_pruning: bool,
    /// Also write the splats after every round, `OUT/rounds/gaussians_<k>.ply`.
    #[arg(long)]
    pub save_every_round: bool,
    /// Largest share of wall-clock time the field spends in rounds while tracking, in (0, 1]
    /// (default 1: rounds back to back while keyframes come, at idle CPU priority): lower
    /// leaves more CPU to the tracker where a busy field slows it, for fewer rounds.
    #[arg(long, value_name = "SHARE", value_parser = parse_duty)]
    pub field_duty: Option<f64>,
    /// Leave `OUT/mesh.ply` open where no depth saw the object (its back, its underside)
    /// instead of closing it there along the visual hull of the tracked frames' masks (the
    /// default: a closed, watertight mesh, uncoloured where it was bridged). The open mesh is
    /// only the surface the field rendered.
    #[arg(long)]
    pub open_mesh: bool,
    /// Degree of the splats' spherical-harmonic colour, 0 or 1 (default 0). Degree 1 lets each
    /// splat's colour change with the viewing direction (shading under a light that moves with
    /// the camera); `gaussians.ply` then carries `f_rest_0..8`.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u8).range(0..=1))]
    pub sh_degree: Option<u8>,
    /// Learn no light with the field: each splat keeps one colour in every view. By default the
    /// field learns a distant light fixed to the camera (Lambert shading of the splats' albedo),
    /// so that a surface may brighten or darken as the object turns before a static camera and
    /// its lights; `gaussians.ply` holds the albedo either way.
    #[arg(long)]
    pub no_light: bool,
    /// Weight of an opacity-entropy term in the field's training (default 0, off; with `--sync`
    /// 0.001): it pushes each splat's opacity towards 0 or 1, so that the model's front surface
    /// is opaque and its rendered depth lies less far behind the object's surface. It raised
    /// the ADD of `--sync` runs on both synthetic suites; the asynchronous default gained
    /// nothing from it (see the figures in the docs of `FieldConfig::opacity_entropy` and
    /// `FieldConfig::synchronous`).
    #[arg(long, value_name = "W", value_parser = parse_weight)]
    pub opacity_entropy: Option<f64>,
}

/// `--opacity-entropy`: a finite number >= 0.
fn parse_weight(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("`{s}` is not a number"))?;
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(format!("{v} is not a finite number >= 0"))
    }
}

/// `--field-duty`: a number in (0, 1].
fn parse_duty(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("`{s}` is not a number"))?;
    if v > 0.0 && v <= 1.0 {
        Ok(v)
    } else {
        Err(format!("{v} is not in (0, 1]"))
    }
}

impl FieldArgs {
    /// The field settings these switches ask for (`None` with `--no-field`).
    pub fn options(&self) -> Option<FieldOptions> {
        if self.no_field {
            return None;
        }
        // `--sync`: the synchronous mode's own settings (entropy, finer crops).
        let base = if self.sync {
            FieldConfig::synchronous()
        } else {
            FieldConfig::default()
        };
        Some(FieldOptions {
            config: FieldConfig {
                keyframe_selection: !self.no_kf_selection,
                vanilla_pruning: self.vanilla_pruning,
                sh_degree: self.sh_degree.unwrap_or(base.sh_degree),
                lr_light: if self.no_light { 0.0 } else { base.lr_light },
                opacity_entropy: self.opacity_entropy.unwrap_or(base.opacity_entropy),
                ..base
            },
            worker: WorkerConfig {
                manual: self.sync,
                duty: self.field_duty.unwrap_or(WorkerConfig::default().duty),
                ..WorkerConfig::default()
            },
            save_every_round: self.save_every_round,
            closed_mesh: !self.open_mesh,
        })
    }
}

/// How the object field runs beside the tracker.
#[derive(Debug, Clone)]
pub struct FieldOptions {
    /// Field settings.
    pub config: FieldConfig,
    /// When rounds start; `manual` is the synchronous mode (a round after every
    /// `round_every_keyframes` new keyframes, the tracker waiting for it).
    pub worker: WorkerConfig,
    /// Write `OUT/rounds/gaussians_<k>.ply` after every round.
    pub save_every_round: bool,
    /// Close the mesh where no depth saw the surface, along the visual hull of the tracked
    /// frames' masks (`--open-mesh` turns it off).
    pub closed_mesh: bool,
}

/// What the object field did, as written to `summary.json` (absent with `--no-field`).
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct FieldSummary {
    /// Training rounds finished (including the final one at the end of the run).
    pub rounds: usize,
    /// Rounds dropped (NaN / divergence / not ready) while tracking.
    pub rounds_dropped: usize,
    /// Splats in the final model.
    pub splats: usize,
    /// Keyframes handed to the field.
    pub keyframes_sent: usize,
    /// Refined keyframe poses handed back to the tracker while tracking.
    pub poses_applied: usize,
    /// Keyframes added while a round ran, which the tracker moved by that round's correction
    /// when it landed (`Tracker::apply_refined_keyframes`), counted once per round.
    pub poses_carried: usize,
    /// Views that kept their tracked pose at registration in the rounds finished while
    /// tracking, because they already agreed with the splats so far (`FieldConfig::
    /// register_skip_below`); the others were registered against them.
    pub kept_at_registration: usize,
    /// Registrations in those rounds that failed (the view's render spilled further out of
    /// its mask, `FieldConfig::register_max_spill_growth`); such a view is tried again after
    /// the others and, failing again, left out of the round.
    pub registration_failures: usize,
    /// Duration of the first round finished while tracking (not the final one), seconds.
    pub first_round_s: Option<f64>,
    /// When the first round's result reached the tracker, seconds after the run started.
    pub first_round_done_at_s: Option<f64>,
    /// Every round whose result reached the tracker while it tracked, in order.
    pub rounds_landed: Vec<RoundLanded>,
    /// Time of the end-of-run work (final round, exports, mesh fusion), seconds.
    pub finish_s: f64,
    /// Of `finish_s`, the final round on the keyframes no round has seen yet, seconds.
    pub final_round_s: f64,
    /// Of `finish_s`, rendering the keyframe depths and the TSDF fusion of `mesh.ply`, seconds.
    pub mesh_s: f64,
    /// Vertices of `mesh.ply` (0 when none was written).
    pub mesh_vertices: usize,
    /// Measured silhouettes (tracked frames from distinct viewpoints) that carved the free
    /// space of the closed mesh.
    pub mesh_silhouettes: usize,
    /// Warnings of the field (it never fails the run).
    pub warnings: Vec<String>,
    /// With ground truth: the keyframe poses as tracked against the same keyframes' poses
    /// after the field's refinement (what the field did to the poses the pose graph holds).
    pub keyframe_add: Option<KeyframeAdd>,
    /// The field's final keyframe poses `T_cam_obj` by frame stem (in `OUT/keyframe_poses/`, not
    /// in `summary.json`; scored into `keyframe_add`).
    #[serde(skip)]
    pub keyframe_poses: Vec<(String, sixdope_geom::Se3)>,
}

/// A round of the object field whose result reached the tracker while it tracked.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RoundLanded {
    /// Round number (1 = first).
    pub round: usize,
    /// Keyframes the round held (each got its refined pose).
    pub keyframes: usize,
    /// Keyframes added while it ran, moved by its correction when it landed.
    pub carried: usize,
    /// How long the round ran, seconds.
    pub seconds: f64,
    /// When the tracker took its poses, seconds after the run started.
    pub landed_at_s: f64,
    /// Index of the frame the tracker had just processed then.
    pub frame: usize,
}

/// ADD of the keyframe poses before and after the object field refined them, against ground
/// truth (aligned at the first keyframe, which the field never moves and which is left out).
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct KeyframeAdd {
    /// Keyframes scored (those with a ground-truth pose, but the first).
    pub keyframes: usize,
    /// Mean ADD of the poses the tracker estimated when each keyframe was made, millimetres.
    pub tracked_mm: f64,
    /// Mean ADD of the field's final poses of the same keyframes, millimetres.
    pub refined_mm: f64,
    /// Keyframes whose ADD the refinement lowered.
    pub improved: usize,
}

/// Fills `summary.field.keyframe_add` (when the field ran and kept keyframe poses) and returns
/// it: the keyframe poses as tracked (`poses`) and as refined, scored against `gt` with the
/// model `points`.
pub fn score_keyframes(
    summary: &mut Summary,
    points: &[Vec3],
    gt: &[(String, ObjectInCamera)],
    poses: &[(String, ObjectInCamera)],
) -> anyhow::Result<Option<KeyframeAdd>> {
    let Some(f) = summary.field.as_mut() else {
        return Ok(None);
    };
    if f.keyframe_poses.is_empty() {
        return Ok(None);
    }
    f.keyframe_add = keyframe_add(points.to_vec(), gt, poses, &f.keyframe_poses)?;
    Ok(f.keyframe_add.clone())
}

/// Scores the field's keyframe poses against the tracked ones (see [`KeyframeAdd`]).
fn keyframe_add(
    points: Vec<Vec3>,
    gt: &[(String, ObjectInCamera)],
    tracked: &[(String, ObjectInCamera)],
    refined: &[(String, sixdope_geom::Se3)],
) -> anyhow::Result<Option<KeyframeAdd>> {
    let stems: std::collections::HashSet<&str> = refined.iter().map(|(s, _)| s.as_str()).collect();
    let pick = |v: &[(String, ObjectInCamera)]| -> Vec<(String, ObjectInCamera)> {
        v.iter()
            .filter(|(s, _)| stems.contains(s.as_str()))
            .cloned()
            .collect()
    };
    let (gt, tracked) = (pick(gt), pick(tracked));
    if gt.is_empty() || tracked.is_empty() {
        return Ok(None);
    }
    let refined: Vec<(String, ObjectInCamera)> = refined
        .iter()
        .map(|(s, p)| (s.clone(), ObjectInCamera::from_se3(*p)))
        .collect();
    let ev = sixdope_eval::PoseEvaluation::new(points)?;
    let (a, b) = (ev.evaluate(&gt, &tracked)?, ev.evaluate(&gt, &refined)?);
    // Both align at the first keyframe (the field never moves it), which then scores 0: it is
    // left out of the means.
    let pairs: Vec<(f64, f64)> = a
        .per_frame
        .iter()
        .zip(&b.per_frame)
        .filter(|(x, y)| x.stem == y.stem && Some(&x.stem) != a.reference_stem.as_ref())
        .filter_map(|(x, y)| Some((x.add_m?, y.add_m?)))
        .collect();
    if pairs.is_empty() {
        return Ok(None);
    }
    let n = pairs.len() as f64;
    Ok(Some(KeyframeAdd {
        keyframes: pairs.len(),
        tracked_mm: pairs.iter().map(|p| p.0).sum::<f64>() / n * 1e3,
        refined_mm: pairs.iter().map(|p| p.1).sum::<f64>() / n * 1e3,
        improved: pairs.iter().filter(|p| p.1 < p.0).count(),
    }))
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
    /// Tracked frames whose frame-to-frame estimate a keyframe overruled (re-anchoring, see
    /// `TrackerConfig::reanchor_below_inliers`; `"reanchored"` in `track.jsonl`).
    pub reanchored: usize,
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
    /// The object field's work, when it ran.
    pub field: Option<FieldSummary>,
    /// Real-time figures of a `--realtime FPS` run.
    pub realtime: Option<RealtimeSummary>,
    /// What the mask propagation did, when it ran.
    pub masks: Option<MaskSummary>,
    /// Peak resident memory of the process during the run (`VmHWM`, Linux only; `None`
    /// elsewhere), MiB, read when the run (the field's final round and mesh included) is done.
    /// The keyframe pool (`KeyframeConfig::max_keyframes`) and the splat cap
    /// (`FieldConfig::max_splats`) bound it, not the sequence's length. The peak is reset when
    /// the run starts (`/proc/self/clear_refs`), so that each of `sixdope bench`'s sequences,
    /// run in one process, reports its own; where the reset is refused it is the process's.
    pub peak_rss_mib: Option<f64>,
}

/// Resets the process's peak resident set size to the current one (Linux: `5` written to
/// `/proc/self/clear_refs`); does nothing where that is not possible.
pub fn reset_peak_rss() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

/// The process's peak resident set size (`VmHWM` in `/proc/self/status`), MiB; `None` where
/// the system does not report it.
pub fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line
        .trim_start_matches("VmHWM:")
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()?;
    Some(kib / 1024.0)
}

/// Mask propagation of a run (first mask only), as written to `summary.json`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct MaskSummary {
    /// Where the masks were written (`OUT/masks/<stem>.png`, 0/255).
    pub dir: String,
    /// Frames whose mask was propagated (all but the first).
    pub propagated: usize,
    /// Mask files written (including the given first mask).
    pub written: usize,
    /// Mean quality (share of the projected support confirmed by depth, 0..1).
    pub mean_quality: f64,
    /// Lowest quality of a frame.
    pub min_quality: f64,
    /// Mean propagation time per frame, milliseconds.
    pub mean_ms: f64,
    /// What the IoU is measured against (a folder, or the sequence's own masks).
    pub reference: Option<String>,
    /// Propagated frames with a reference mask.
    pub iou_frames: usize,
    /// Mean IoU of the propagated masks with the reference.
    pub mean_iou: Option<f64>,
    /// Lowest IoU of a frame.
    pub min_iou: Option<f64>,
    /// Share of the frames with IoU >= 0.85.
    pub share_iou_085: Option<f64>,
    /// Problems met (unreadable reference masks, unwritable files), at most 50.
    pub warnings: Vec<String>,
}

/// How masks are propagated when only the first is used (`RunOptions::first_mask_only`).
#[derive(Debug, Clone, Default)]
pub struct MaskOptions {
    /// Propagation settings.
    pub config: PropagationConfig,
    /// Folder of reference masks (`<stem>.png`) for the IoU; without it the frames' own masks
    /// (hidden from the tracker) are the reference where the sequence has them.
    pub reference: Option<PathBuf>,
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
        masks_dir: masks_folder(args),
        poses_dir: args.poses.clone(),
    };
    open_sequence(&args.seq, &opts).with_context(|| format!("opening {}", args.seq.display()))
}

/// `true` when `--masks` names the keyword `first` (and no folder of that name exists).
fn masks_first(args: &Args) -> bool {
    args.masks
        .as_deref()
        .is_some_and(|p| p == Path::new("first") && !p.exists() && !args.seq.join(p).exists())
}

/// The mask folder asked for by `--masks` (`None` for the layout's default or `first`).
fn masks_folder(args: &Args) -> Option<PathBuf> {
    if masks_first(args) {
        None
    } else {
        args.masks.clone()
    }
}

/// A folder given on the command line: as given when it exists, else inside the sequence.
fn resolve_dir(seq: &Path, p: &Path) -> PathBuf {
    if p.exists() || p.is_absolute() {
        p.to_path_buf()
    } else {
        seq.join(p)
    }
}

/// Number of mask images (`.png`, `.jpg`, `.jpeg`) in a folder (0 when it cannot be read).
fn count_mask_files(dir: &Path) -> usize {
    std::fs::read_dir(dir).map_or(0, |rd| {
        rd.filter_map(Result::ok)
            .filter(|e| {
                let p = e.path();
                p.is_file()
                    && p.extension().and_then(|x| x.to_str()).is_some_and(|x| {
                        matches!(x.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg")
                    })
            })
            .count()
    })
}

/// Whether a run propagates masks (`--first-mask-only`, `--masks first`, or a mask folder
/// holding a single mask) and, when it does, the reference folder for the IoU.
fn mask_mode(args: &Args) -> (bool, Option<PathBuf>) {
    let single = match masks_folder(args) {
        Some(p) => count_mask_files(&resolve_dir(&args.seq, &p)) == 1,
        None => {
            let d = args.seq.join("masks");
            args.object.is_none() && d.is_dir() && count_mask_files(&d) == 1
        }
    };
    let propagate = args.first_mask_only || masks_first(args) || single;
    let reference = match &args.mask_ref {
        Some(p) => Some(resolve_dir(&args.seq, p)),
        // A single-mask folder hides the other frames' masks: default to the sequence's own.
        None if propagate && single => {
            let own = match &args.object {
                Some(o) => args.seq.join("masks").join(o),
                None => args.seq.join("masks"),
            };
            (own.is_dir() && count_mask_files(&own) > 1).then_some(own)
        }
        None => None,
    };
    (propagate, reference)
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
    /// Feed the tracker only the first frame's mask: later masks are propagated from its
    /// keyframes ([`MaskOptions`], see [`track_sequence_with_masks`]), written to `OUT/masks/`
    /// and scored against the frames' own masks where the sequence has them.
    pub first_mask_only: bool,
    /// Show a progress bar.
    pub progress: bool,
    /// The object field beside the tracker (`None`: tracker only).
    pub field: Option<FieldOptions>,
    /// Where to log the run for the rerun viewer (`None`: nowhere).
    pub rerun: Option<RerunTarget>,
    /// Release frames at this rate (frames per second) as a camera would; the tracker takes the
    /// newest and the rest are dropped (`None`: every frame, as fast as it goes).
    pub realtime: Option<f64>,
}

/// Parses `--realtime FPS`: frames per second, a rate [`sixdope_io::source::frame_period`]
/// accepts (finite, above zero, not so low that a frame period overflows).
pub(crate) fn frame_rate(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("`{s}` is not a number"))?;
    sixdope_io::source::frame_period(v).map_err(|e| e.to_string())?;
    Ok(v)
}

/// What a `--realtime FPS` run kept up with, as written to `summary.json`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RealtimeSummary {
    /// Release rate asked for, frames per second.
    pub fps: f64,
    /// Frames released by the simulated camera.
    pub released: usize,
    /// Frames the tracker processed.
    pub processed: usize,
    /// Frames dropped because newer ones had arrived.
    pub dropped: usize,
    /// Frames processed per wall-clock second.
    pub effective_hz: f64,
    /// Mean time from a frame's release to its pose, milliseconds.
    pub mean_latency_ms: f64,
    /// Median of the same, milliseconds.
    pub median_latency_ms: f64,
}

/// Where `--rerun` / `--rerun-addr` send the run.
#[derive(Debug, Clone)]
pub enum RerunTarget {
    /// An `.rrd` file.
    File(PathBuf),
    /// A running viewer, `HOST:PORT` or a URL.
    Addr(String),
}

/// The rerun logger of a run; every method is a no-op without the `rerun` feature or target,
/// and a logging failure is a warning (once) that turns logging off.
struct RerunSink {
    #[cfg(feature = "rerun")]
    log: Option<crate::rerun_log::RerunLogger>,
}

impl RerunSink {
    fn open(target: Option<&RerunTarget>) -> anyhow::Result<Self> {
        #[cfg(feature = "rerun")]
        {
            use crate::rerun_log::RerunLogger;
            let log = match target {
                None => None,
                Some(RerunTarget::File(p)) => Some(RerunLogger::to_file(p)?),
                Some(RerunTarget::Addr(a)) => Some(RerunLogger::connect(a)?),
            };
            Ok(Self { log })
        }
        #[cfg(not(feature = "rerun"))]
        match target {
            None => Ok(Self {}),
            Some(RerunTarget::File(p)) => anyhow::bail!(
                "--rerun {}: this sixdope was built without the rerun feature \
                 (rebuild with `cargo build --release -p sixdope --features rerun`)",
                p.display()
            ),
            Some(RerunTarget::Addr(a)) => anyhow::bail!(
                "--rerun-addr {a}: this sixdope was built without the rerun feature \
                 (rebuild with `cargo build --release -p sixdope --features rerun`)"
            ),
        }
    }

    #[cfg(feature = "rerun")]
    fn check(&mut self, r: anyhow::Result<()>, bar: &indicatif::ProgressBar) {
        if let Err(e) = r {
            bar.suspend(|| eprintln!("warning: rerun logging stopped: {e:#}"));
            self.log = None;
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn frame(
        &mut self,
        index: usize,
        stem: &str,
        f: &sixdope_io::sequence::Frame,
        mask: Option<&sixdope_geom::Image<bool>>,
        pose: Option<&ObjectInCamera>,
        status: &str,
        ms: f64,
        bar: &indicatif::ProgressBar,
    ) {
        #[cfg(feature = "rerun")]
        if let Some(l) = &self.log {
            let r = l.log_frame(
                index, stem, &f.camera, &f.rgb, &f.depth, mask, pose, status, ms,
            );
            self.check(r, bar);
        }
        #[cfg(not(feature = "rerun"))]
        let _ = (index, stem, f, mask, pose, status, ms, bar);
    }

    fn keyframes(
        &mut self,
        index: usize,
        tracker: &Tracker,
        camera: &sixdope_geom::PinholeCamera,
        bar: &indicatif::ProgressBar,
    ) {
        #[cfg(feature = "rerun")]
        if let Some(l) = &self.log {
            let kfs: Vec<(usize, sixdope_geom::CameraInObject)> = tracker
                .keyframes()
                .iter()
                .map(|k| (k.id, sixdope_geom::CameraInObject::from_se3(k.pose)))
                .collect();
            let r = l.log_keyframes(index, &kfs, camera);
            self.check(r, bar);
        }
        #[cfg(not(feature = "rerun"))]
        let _ = (index, tracker, camera, bar);
    }

    /// A new field model: its splat centres, and its render at the current frame's pose.
    fn round(
        &mut self,
        index: usize,
        model: &sixdope_splat::SplatModel,
        camera: &sixdope_geom::PinholeCamera,
        pose: &ObjectInCamera,
        bar: &indicatif::ProgressBar,
    ) {
        #[cfg(feature = "rerun")]
        if let Some(l) = &self.log {
            let pts: Vec<Vec3> = model
                .means
                .iter()
                .map(|m| Vec3::new(m[0], m[1], m[2]))
                .collect();
            let mut r = l.log_points(index, "splats", &pts, None);
            if r.is_ok() {
                r = sixdope_track::field::render_model(model, camera, pose.se3(), None)
                    .map_err(anyhow::Error::from)
                    .and_then(|out| {
                        let rgb = out
                            .color
                            .map(|c| c.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8));
                        l.log_render(index, &rgb)
                    });
            }
            self.check(r, bar);
        }
        #[cfg(not(feature = "rerun"))]
        let _ = (index, model, camera, pose, bar);
    }
}

/// Tracked poses and GT collected by a run.
pub struct RunOutput {
    /// The summary (also written to `summary.json`).
    pub summary: Summary,
    /// `(stem, T_cam_obj)` of every frame with a pose.
    pub poses: Vec<(String, ObjectInCamera)>,
    /// `(stem, GT T_cam_obj)` where the sequence has it.
    pub gt: Vec<(String, ObjectInCamera)>,
    /// The sequence, handed back for the report's contact sheet (`None` in real-time mode, where
    /// the source kept it).
    pub seq: Option<Box<dyn Sequence>>,
}

/// The upper median of `v` (0 when empty).
pub(crate) fn median(v: &[f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    s[s.len() / 2]
}

/// Tracks `seq` over `opts.indices`, writing poses, the per-frame log and the summary into `out`.
/// Frames that cannot be read are skipped with a warning; tracking goes on. With
/// `opts.first_mask_only`, masks are propagated with the default [`MaskOptions`].
pub fn track_sequence(
    seq: Box<dyn Sequence>,
    opts: &RunOptions,
    out: &Path,
) -> anyhow::Result<RunOutput> {
    track_sequence_with_masks(seq, opts, &MaskOptions::default(), out)
}

/// A mask read from a reference folder: `None` when the frame has none, an error message when
/// the file cannot be read.
type RefMask = Option<Result<Image<bool>, String>>;

/// `DIR/<stem>.png` (or `.jpg`, `.jpeg`) as a mask.
fn read_ref_mask(dir: &Path, stem: &str) -> RefMask {
    ["png", "jpg", "jpeg"].iter().find_map(|ext| {
        let p = dir.join(format!("{stem}.{ext}"));
        p.is_file().then(|| {
            sixdope_io::image_io::read_mask(&p).map_err(|e| format!("{}: {e}", p.display()))
        })
    })
}

/// Per-run bookkeeping of the propagated masks.
#[derive(Default)]
struct MaskStats {
    quality: Vec<f64>,
    iou: Vec<f64>,
    ms: Vec<f64>,
    written: usize,
    warnings: Vec<String>,
}

impl MaskStats {
    fn warn(&mut self, bar: &indicatif::ProgressBar, msg: String) {
        bar.suspend(|| eprintln!("warning: masks: {msg}"));
        if self.warnings.len() < 50 {
            self.warnings.push(msg);
        }
    }

    fn summary(self, dir: &Path, reference: Option<String>) -> MaskSummary {
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
        let r3 = |x: f64| (x * 1000.0).round() / 1000.0;
        let has_iou = !self.iou.is_empty();
        MaskSummary {
            dir: dir.display().to_string(),
            propagated: self.quality.len(),
            written: self.written,
            mean_quality: r3(mean(&self.quality)),
            min_quality: if self.quality.is_empty() {
                0.0
            } else {
                r3(min(&self.quality))
            },
            mean_ms: (mean(&self.ms) * 100.0).round() / 100.0,
            reference,
            iou_frames: self.iou.len(),
            mean_iou: has_iou.then(|| r3(mean(&self.iou))),
            min_iou: has_iou.then(|| r3(min(&self.iou))),
            share_iou_085: has_iou.then(|| {
                r3(self.iou.iter().filter(|&&x| x >= 0.85).count() as f64 / self.iou.len() as f64)
            }),
            warnings: self.warnings,
        }
    }
}

/// [`track_sequence`] with explicit mask-propagation settings (used when `opts.first_mask_only`).
pub fn track_sequence_with_masks(
    seq: Box<dyn Sequence>,
    opts: &RunOptions,
    mopts: &MaskOptions,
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
    let propagate = opts.first_mask_only;
    let masks_dir = out.join("masks");
    if propagate {
        std::fs::create_dir_all(&masks_dir)
            .with_context(|| format!("creating {}", masks_dir.display()))?;
    }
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
    reset_peak_rss();
    let mut tracker = Tracker::new(opts.config);
    let mut summary = Summary {
        sequence: name,
        frames: 0,
        ok: 0,
        relocalized: 0,
        reanchored: 0,
        lost_frames: Vec::new(),
        skipped_frames: Vec::new(),
        keyframes: 0,
        mean_ms: 0.0,
        median_ms: 0.0,
        mean_wall_ms: 0.0,
        add_auc: None,
        adds_auc: None,
        field: None,
        realtime: None,
        masks: None,
        peak_rss_mib: None,
    };
    let mut rerun = RerunSink::open(opts.rerun.as_ref())?;
    let mut field = opts
        .field
        .as_ref()
        .map(|f| FieldRun::new(f.clone(), out, Instant::now()));
    let mut times = Vec::new();
    let mut poses = Vec::new();
    let mut gt = Vec::new();
    let mut mstats = MaskStats::default();
    let mut velocity = ConstantVelocity::new();
    let wall = Instant::now();
    // Decode ahead on a second thread while the tracker works; in real-time mode the thread
    // takes the newest released frame only when the tracker asks for one. It also reads the
    // reference masks. A third thread writes the propagated masks.
    let (tx, rx) = mpsc::sync_channel(3);
    let (req_tx, req_rx) = mpsc::channel::<()>();
    let (mask_tx, mask_rx) = mpsc::channel::<(PathBuf, Image<bool>)>();
    let indices = opts.indices.clone();
    let realtime = opts.realtime;
    let mut rt_source_counts = (0usize, 0usize);
    let mut latencies = Vec::new();
    let ref_dir = if propagate {
        mopts.reference.clone()
    } else {
        None
    };
    let ref_stems = stems.clone();
    let result: anyhow::Result<Option<Box<dyn Sequence>>> = std::thread::scope(|s| {
        let rx = rx;
        let reference = move |k: usize| -> RefMask {
            let dir = ref_dir.as_deref()?;
            read_ref_mask(dir, ref_stems.get(k)?)
        };
        let decoder = s.spawn(move || -> anyhow::Result<Option<Box<dyn Sequence>>> {
            let Some(fps) = realtime else {
                for (k, &i) in indices.iter().enumerate() {
                    if tx.send((k, seq.frame(i), None, reference(k))).is_err() {
                        break;
                    }
                }
                return Ok(Some(seq));
            };
            let n_frames = indices.len();
            let pos: std::collections::HashMap<usize, usize> =
                indices.iter().enumerate().map(|(k, &i)| (i, k)).collect();
            let mut src = sixdope_io::source::RealtimeSource::new(seq, indices, fps)?;
            use sixdope_io::source::Source as _;
            let mut last_k = 0usize;
            for () in req_rx {
                let Some(r) = src.next_frame() else { break };
                let item = match r {
                    Ok(sf) => {
                        let k = pos.get(&sf.frame.index).copied().unwrap_or(last_k);
                        last_k = k + 1;
                        (
                            k,
                            Ok(sf.frame),
                            Some((sf.captured, src.released(), src.dropped())),
                            reference(k),
                        )
                    }
                    Err(e) => (last_k.min(n_frames.saturating_sub(1)), Err(e), None, None),
                };
                if tx.send(item).is_err() {
                    break;
                }
            }
            Ok(None)
        });
        let writer = s.spawn(move || -> Vec<String> {
            let mut errors = Vec::new();
            for (path, mask) in mask_rx {
                if let Err(e) = sixdope_io::image_io::write_mask_png(&path, &mask) {
                    errors.push(format!("cannot write {}: {e}", path.display()));
                }
            }
            errors
        });
        let mut first = true;
        let mut main_loop = || -> anyhow::Result<()> {
            loop {
                let _ = req_tx.send(());
                let Ok((k, frame, rt, ref_mask)) = rx.recv() else {
                    break;
                };
                if let Some((_, released, dropped)) = rt {
                    rt_source_counts = (released, dropped);
                }
                let stem = stems[k].clone();
                let index = opts.indices[k];
                let mut mask_fields = None;
                let (res, status_str) = match frame {
                    Ok(f) => {
                        if let Some(g) = f.gt_pose {
                            gt.push((stem.clone(), g));
                        }
                        // The mask handed to the tracker: the given one, or (propagating, after
                        // the first frame) the one predicted from the keyframes.
                        let t_mask = Instant::now();
                        let propagated = if propagate && !first {
                            velocity.predict(index).map(|p| {
                                propagate_mask(
                                    tracker.keyframes(),
                                    &p,
                                    &f.depth,
                                    Some(&f.rgb),
                                    &f.camera,
                                    &mopts.config,
                                )
                            })
                        } else {
                            None
                        };
                        let ms_mask = t_mask.elapsed().as_secs_f64() * 1e3;
                        let mask = if propagate && !first {
                            propagated.as_ref().map(|p| &p.mask)
                        } else {
                            f.mask.as_ref()
                        };
                        if propagate && first && mask.is_none_or(|m| m.count() == 0) {
                            anyhow::bail!(
                                "frame {stem}: {} first mask: nothing to track (mask propagation \
                                 needs the object's mask in the first frame tracked)",
                                if mask.is_none() { "no" } else { "an empty" }
                            );
                        }
                        if first && mask.is_none() {
                            bar.suspend(|| {
                                eprintln!(
                                    "warning: frame {stem} has no mask: the object is not defined yet"
                                )
                            });
                        }
                        let r = tracker.process(&FrameInput {
                            index,
                            rgb: &f.rgb,
                            depth: &f.depth,
                            mask,
                            camera: &f.camera,
                        });
                        if propagate {
                            // Reference: the folder's mask, else the sequence's own (hidden
                            // from the tracker).
                            let reference = match ref_mask {
                                Some(Ok(m)) => Some(m),
                                Some(Err(e)) => {
                                    mstats.warn(&bar, e);
                                    None
                                }
                                None if !first => f.mask.clone(),
                                None => None,
                            };
                            let iou = match (mask, &reference) {
                                (Some(m), Some(r)) if m.size() == r.size() => Some(m.iou(r)),
                                (Some(_), Some(r)) => {
                                    mstats.warn(
                                        &bar,
                                        format!(
                                            "frame {stem}: reference mask is {}x{}, the frame {}x{}",
                                            r.width(),
                                            r.height(),
                                            f.depth.width(),
                                            f.depth.height()
                                        ),
                                    );
                                    None
                                }
                                _ => None,
                            };
                            if let Some(p) = &propagated {
                                mstats.quality.push(p.quality);
                                mstats.ms.push(ms_mask);
                                if let Some(i) = iou {
                                    mstats.iou.push(i);
                                }
                            }
                            if let Some(m) = mask {
                                let path = masks_dir.join(format!("{stem}.png"));
                                if mask_tx.send((path, m.clone())).is_ok() {
                                    mstats.written += 1;
                                }
                            }
                            mask_fields = Some(serde_json::json!({
                                "mask": if propagated.is_some() { "propagated" } else if mask.is_some() { "given" } else { "none" },
                                "mask_px": mask.map_or(0, |m| m.count()),
                                "mask_quality": propagated.as_ref().map(|p| (p.quality * 1000.0).round() / 1000.0),
                                "mask_support_iou": propagated.as_ref().map(|p| (p.support_iou * 1000.0).round() / 1000.0),
                                "mask_iou": iou.map(|i| (i * 1000.0).round() / 1000.0),
                                "ms_mask": (ms_mask * 100.0).round() / 100.0,
                            }));
                        }
                        let tracked = !tracker.keyframes().is_empty();
                        rerun.frame(
                            index,
                            &stem,
                            &f,
                            mask,
                            tracked.then_some(&r.pose),
                            r.status.as_str(),
                            r.ms,
                            &bar,
                        );
                        if r.keyframe {
                            rerun.keyframes(index, &tracker, &f.camera, &bar);
                        }
                        if let Some(fr) = field.as_mut() {
                            if r.keyframe {
                                fr.send_keyframe(&tracker, index, &f, mask, &r.pose);
                            }
                            if r.status == TrackStatus::Ok {
                                fr.note_silhouette(&f, mask, &r.pose);
                            }
                            if let Some(model) = fr.update(&mut tracker, index, &bar) {
                                rerun.round(index, &model, &f.camera, &r.pose, &bar);
                            }
                        }
                        match r.status {
                            TrackStatus::Ok => velocity.push(index, *r.pose.inverse().se3()),
                            TrackStatus::Relocalized => {
                                // No velocity across a loss.
                                velocity.push(index, *r.pose.inverse().se3());
                                velocity.reset_velocity();
                            }
                            TrackStatus::Lost => {}
                        }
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
                summary.reanchored += usize::from(res.reanchored);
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
                if status_str == "skipped"
                    && let Some(fr) = field.as_mut()
                {
                    let _ = fr.update(&mut tracker, index, &bar);
                }
                let has_pose = !tracker.keyframes().is_empty();
                if has_pose {
                    let path = poses_dir.join(format!("{stem}.txt"));
                    sixdope_io::pose::write_pose(&path, &res.pose)?;
                    poses.push((stem.clone(), res.pose));
                }
                let mut line = serde_json::json!({
                    "stem": stem,
                    "index": index,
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
                    "reanchored": res.reanchored,
                });
                if let (Some(serde_json::Value::Object(m)), Some(l)) =
                    (mask_fields, line.as_object_mut())
                {
                    l.extend(m);
                }
                writeln!(log, "{line}")
                    .with_context(|| format!("writing {}", log_path.display()))?;
                log.flush()
                    .with_context(|| format!("writing {}", log_path.display()))?;
                bar.set_message(format!(
                    "{} keyframes, {:.1} ms/frame",
                    tracker.keyframes().len(),
                    times.iter().sum::<f64>() / times.len().max(1) as f64
                ));
                if let Some((captured, _, _)) = rt {
                    latencies.push(captured.elapsed().as_secs_f64() * 1e3);
                }
                bar.inc(1);
            }
            Ok(())
        };
        let looped = main_loop();
        // Unblock and join the helper threads whether or not the loop failed.
        drop(req_tx);
        drop(rx);
        drop(mask_tx);
        let decoded = decoder
            .join()
            .map_err(|_| anyhow::anyhow!("the frame decoding thread panicked"))?;
        let write_errors = writer
            .join()
            .map_err(|_| anyhow::anyhow!("the mask writing thread panicked"))?;
        for e in write_errors {
            mstats.warn(&bar, e);
        }
        looped?;
        decoded
    });
    let seq = result?;
    bar.finish_and_clear();
    summary.keyframes = tracker.keyframes().len();
    summary.mean_ms = times.iter().sum::<f64>() / times.len().max(1) as f64;
    summary.median_ms = median(&times);
    summary.mean_wall_ms = wall.elapsed().as_secs_f64() * 1e3 / summary.frames.max(1) as f64;
    if propagate {
        let reference = mopts
            .reference
            .as_ref()
            .map(|p| p.display().to_string())
            .or_else(|| (!mstats.iou.is_empty()).then(|| "the sequence's masks".to_string()));
        summary.masks = Some(mstats.summary(&masks_dir, reference));
    }
    if let Some(fps) = opts.realtime {
        let secs = wall.elapsed().as_secs_f64();
        let processed = latencies.len();
        summary.realtime = Some(RealtimeSummary {
            fps,
            released: rt_source_counts.0,
            processed,
            dropped: rt_source_counts.1,
            effective_hz: processed as f64 / secs.max(1e-9),
            mean_latency_ms: latencies.iter().sum::<f64>() / processed.max(1) as f64,
            median_latency_ms: median(&latencies),
        });
    }
    // After the per-frame wall time: the end-of-run field work is timed on its own.
    if let Some(fr) = field {
        summary.field = Some(fr.finish(opts.progress));
    }
    summary.peak_rss_mib = peak_rss_mib();
    Ok(RunOutput {
        summary,
        poses,
        gt,
        seq,
    })
}

/// Prints the run's peak resident memory ([`Summary::peak_rss_mib`]; nothing where the system
/// does not report it).
pub fn print_peak_memory(peak_rss_mib: Option<f64>) {
    if let Some(m) = peak_rss_mib {
        println!("peak memory (resident): {m:.0} MiB");
    }
}

/// Prints what the mask propagation did (nothing when it was off).
pub fn print_masks(m: Option<&MaskSummary>) {
    let Some(m) = m else { return };
    println!(
        "masks: {} propagated, {} written to {}, quality {:.3} mean ({:.3} min), {:.1} ms/frame",
        m.propagated, m.written, m.dir, m.mean_quality, m.min_quality, m.mean_ms
    );
    match (m.mean_iou, m.min_iou, m.share_iou_085) {
        (Some(mean), Some(min), Some(share)) => println!(
            "mask IoU vs {}: mean {mean:.3}, min {min:.3}, {:.1}% of {} frames >= 0.85",
            m.reference.as_deref().unwrap_or("reference"),
            share * 100.0,
            m.iou_frames
        ),
        _ => println!("mask IoU: no reference masks (see --mask-ref)"),
    }
}

/// Prints what the object field did and where its outputs are.
pub fn print_field(f: Option<&FieldSummary>, out: &Path) {
    let Some(f) = f else { return };
    let while_tracking = match (f.first_round_s, f.first_round_done_at_s) {
        (Some(took), Some(at)) => format!(
            "{} refined poses applied while tracking ({} newer keyframes carried along), the first round {took:.1} s long and in the track {at:.1} s after the start",
            f.poses_applied, f.poses_carried
        ),
        // The rounds of a short run may all end after its last frame: only the final round's
        // poses are then in the outputs, none in the track.
        _ => "no round finished while tracking (the track is the tracker's alone)".into(),
    };
    println!(
        "object field: {} rounds ({} dropped), {} splats, {} keyframes, {while_tracking}, {:.1} s at the end",
        f.rounds, f.rounds_dropped, f.splats, f.keyframes_sent, f.finish_s
    );
    if !f.rounds_landed.is_empty() {
        let list: Vec<String> = f
            .rounds_landed
            .iter()
            .map(|r| {
                format!(
                    "{} at frame {} ({:.1} s, {} keyframes, {} carried)",
                    r.round, r.frame, r.seconds, r.keyframes, r.carried
                )
            })
            .collect();
        println!("  rounds reaching the tracker: {}", list.join("; "));
    }
    if f.splats > 0 {
        println!("  splats: {}", out.join("gaussians.ply").display());
    }
    if f.mesh_vertices > 0 {
        println!("  mesh:   {}", out.join("mesh.ply").display());
    }
    if !f.keyframe_poses.is_empty() && out.join("keyframe_poses").is_dir() {
        println!(
            "  refined keyframe poses: {}",
            out.join("keyframe_poses").display()
        );
    }
}

/// Writes `summary.json` into `out`.
pub fn write_summary(out: &Path, summary: &Summary) -> anyhow::Result<()> {
    let p = out.join("summary.json");
    let text = serde_json::to_string_pretty(summary)?;
    std::fs::write(&p, text + "\n").with_context(|| format!("writing {}", p.display()))
}

/// Scores poses against GT with model points; prints the AUCs and returns the full report.
pub fn evaluate(
    points: Vec<Vec3>,
    gt: &[(String, ObjectInCamera)],
    pred: &[(String, ObjectInCamera)],
) -> anyhow::Result<sixdope_eval::PoseReport> {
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
    Ok(rep)
}

/// Writes `OUT/report.html` for a finished run and prints its path; a failure is a warning (the
/// run's own outputs are already written).
pub fn report(out: &Path, run: &RunOutput, evaluation: Option<&sixdope_eval::PoseReport>) {
    let inputs = crate::report::ReportInputs {
        out_dir: out,
        sequence: run.seq.as_deref(),
        ground_truth: if run.gt.is_empty() {
            None
        } else {
            Some(&run.gt)
        },
        evaluation,
        axis_length_m: 0.08,
        thumbnails: 12,
    };
    match crate::report::write_report(&inputs) {
        Ok(p) => println!("report: {}", p.display()),
        Err(e) => eprintln!("warning: no report: {e:#}"),
    }
}

/// Runs `sixdope track`.
pub fn run(mut args: Args) -> anyhow::Result<()> {
    if args.bbox.is_some() {
        args.first_mask_only = true;
    }
    let seq = match &args.camera {
        Some(kind) => {
            if args.bbox.is_none() {
                anyhow::bail!("--camera needs a first-mask prompt: --box X0,Y0,X1,Y1");
            }
            open_camera(*kind, args.end.unwrap_or(300))?
        }
        None if args.seq == Path::new("-") => {
            anyhow::bail!("missing SEQ (a sequence folder), or --camera realsense")
        }
        None => open(&args)?,
    };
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
    let seq: Box<dyn Sequence> = match args.bbox {
        Some([x0, y0, x1, y1]) => Box::new(BoxPrompt {
            inner: seq,
            first: indices[0],
            bbox: (x0 as usize, y0 as usize, x1 as usize, y1 as usize),
            png: args.out.join("box_mask.png"),
        }),
        None => seq,
    };
    let config = TrackerConfig {
        optimize_keyframes: args.optimize_keyframes,
        ..TrackerConfig::default()
    };
    let (propagate, mask_ref) = mask_mode(&args);
    if let Some(r) = &mask_ref
        && !r.is_dir()
    {
        anyhow::bail!("--mask-ref {}: no such folder", r.display());
    }
    if propagate && !args.quiet {
        eprintln!(
            "first mask only: later masks are propagated into {}{}",
            args.out.join("masks").display(),
            mask_ref
                .as_ref()
                .map_or(String::new(), |r| format!(" (IoU against {})", r.display()))
        );
    }
    let mopts = MaskOptions {
        reference: mask_ref,
        ..MaskOptions::default()
    };
    let opts = RunOptions {
        indices,
        config,
        first_mask_only: propagate,
        progress: !args.quiet,
        field: args.field.options(),
        rerun: match (&args.rerun, &args.rerun_addr) {
            (Some(p), _) => Some(RerunTarget::File(p.clone())),
            (None, Some(a)) => Some(RerunTarget::Addr(a.clone())),
            (None, None) => None,
        },
        realtime: args.realtime,
    };
    let model = match &args.eval {
        Some(p) => Some(load_model_points(p)?),
        None => None,
    };
    let mut out = track_sequence_with_masks(seq, &opts, &mopts, &args.out)?;
    let mut evaluation = None;
    let s = &mut out.summary;
    println!(
        "{}: {} frames, {} ok, {} relocalized, {} re-anchored, {} lost, {} skipped, {} keyframes, {:.1} ms/frame mean ({:.1} median, {:.1} wall incl. decoding)",
        s.sequence,
        s.frames,
        s.ok,
        s.relocalized,
        s.reanchored,
        s.lost_frames.len(),
        s.skipped_frames.len(),
        s.keyframes,
        s.mean_ms,
        s.median_ms,
        s.mean_wall_ms
    );
    print_peak_memory(s.peak_rss_mib);
    print_field(s.field.as_ref(), &args.out);
    print_masks(s.masks.as_ref());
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
            if let Some(k) = score_keyframes(s, &points, &out.gt, &out.poses)? {
                println!(
                    "keyframe poses vs GT: ADD {:.2} mm as tracked, {:.2} mm after the field's \
                     refinement ({} of {} keyframes closer)",
                    k.tracked_mm, k.refined_mm, k.improved, k.keyframes
                );
            }
            let rep = evaluate(points, &out.gt, &out.poses)?;
            s.add_auc = Some(rep.add_auc);
            s.adds_auc = Some(rep.adds_auc);
            evaluation = Some(rep);
        }
    }
    write_summary(&args.out, s)?;
    println!("poses in {}", args.out.join("poses").display());
    if let Some(r) = &s.realtime {
        println!(
            "realtime {} fps: {} of {} released frames processed ({} dropped), {:.1} Hz effective, latency {:.0} ms mean ({:.0} median)",
            r.fps,
            r.processed,
            r.released,
            r.dropped,
            r.effective_hz,
            r.mean_latency_ms,
            r.median_latency_ms
        );
    }
    if !args.no_report {
        if out.seq.is_none() {
            out.seq = open(&args).ok();
        }
        report(&args.out, &out, evaluation.as_ref());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_field_switches_take_only_valid_numbers() {
        assert_eq!(parse_weight("0.001"), Ok(0.001));
        assert_eq!(parse_weight("0"), Ok(0.0));
        for bad in ["-1", "nan", "inf", "x"] {
            assert!(parse_weight(bad).is_err(), "{bad}");
        }
        assert_eq!(parse_duty("0.5"), Ok(0.5));
        for bad in ["0", "1.5", "-0.1", "x"] {
            assert!(parse_duty(bad).is_err(), "{bad}");
        }
        let a = FieldArgs {
            opacity_entropy: Some(0.002),
            ..FieldArgs::default()
        };
        let o = a.options().expect("the field is on");
        assert_eq!(o.config.opacity_entropy, 0.002);
        let d = FieldArgs::default().options().expect("the field is on");
        assert_eq!(
            d.config.opacity_entropy,
            FieldConfig::default().opacity_entropy
        );
        // `--sync` takes the synchronous mode's settings; the flag still sets the weight.
        let sync = FieldArgs {
            sync: true,
            ..FieldArgs::default()
        };
        let s = sync.options().expect("the field is on");
        assert_eq!(s.config, FieldConfig::synchronous());
        assert_ne!(s.config.opacity_entropy, d.config.opacity_entropy);
        assert_ne!(s.config.max_crop, d.config.max_crop);
        let off = FieldArgs {
            opacity_entropy: Some(0.0),
            ..sync
        };
        assert_eq!(off.options().expect("on").config.opacity_entropy, 0.0);
    }
}
