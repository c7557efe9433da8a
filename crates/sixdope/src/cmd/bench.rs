//! `sixdope bench SUITE.toml`: tracks every sequence of a suite and writes a paper-style table
//! (ADD-S, ADD, Chamfer distance, time per frame; per sequence and averaged) as markdown and JSON.
//!
//! A suite file lists sequences; paths are relative to the suite file and `$VAR` / `${VAR}` are
//! expanded from the environment (e.g. `$SIXDOPE_DATA`). A sequence is either a folder on disk
//! (any layout `sixdope track` reads) or a synthetic one generated in-process:
//!
//! ```toml
//! name = "shared data"
//! [[sequence]]
//! name = "mustard0"
//! path = "$SIXDOPE_DATA/mustard0"
//! masks = "masks"                     # optional, relative to the sequence folder
//! poses = "poses_foundationpose"      # optional ground-truth folder
//! model = "$SIXDOPE_DATA/models/006_mustard_bottle/points.xyz"
//! gt_mesh = "$SIXDOPE_DATA/models/006_mustard_bottle/geometry.obj"   # optional, for Chamfer
//!
//! [[sequence]]
//! name = "synthetic box"
//! synth = { model = "builtin:box", frames = 300, seed = 1, speed_deg = 3.0, occluders = 1, noise = "realsense" }
//! ```
//!
//! (`synth` also takes `motion`, `full_occlusion = [A, B]`, `width` and `height`; `mesh` is
//! another name of `gt_mesh`; a synthetic entry's GT mesh is the generator's model unless given.)
//!
//! By default every sequence runs with the full system (tracker and object field, so that the
//! fused `mesh.ply` gives a Chamfer distance); `--no-field` gives a quick tracker-only table and
//! `--ablation` runs each sequence in every configuration of the paper's Table 3 (plus tracker
//! only), writing `OUT/<sequence>/<configuration>/`. `--repeat N` runs each of them N times
//! (into `.../run<k>/`) and adds the spread over the runs: the object field runs beside the
//! tracker without a fixed schedule, so when its refined poses reach the tracker, and with them
//! the ADD, varies from run to run. The tables are rewritten after every run.

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::{Deserialize, Serialize};
use sixdope_geom::{TriMesh, Vec3};
use sixdope_io::{OpenOptions, Sequence};
use sixdope_track::TrackerConfig;

use super::track::{FieldArgs, RunOptions, load_model_points, track_sequence};

/// Arguments of `sixdope bench`.
#[derive(clap::Args)]
pub struct Args {
    /// The suite file (TOML): a list of sequences with their models.
    pub suite: PathBuf,
    /// Folder for per-sequence outputs and the tables (`bench.md`, `bench.json`).
    #[arg(long, default_value = "bench-out")]
    pub out: PathBuf,
    /// Run only the sequences whose name contains this text.
    #[arg(long)]
    pub only: Option<String>,
    /// Process at most this many frames of each sequence (quick checks).
    #[arg(long)]
    pub max_frames: Option<usize>,
    /// The paper's Table 3: run every sequence in each configuration (tracker only, basic,
    /// w/o KF selection, w/o pruning, full) and add the per-configuration averages.
    #[arg(long, conflicts_with_all = ["no_field", "no_kf_selection", "vanilla_pruning"])]
    pub ablation: bool,
    /// Run every sequence (in every configuration) this many times and add the spread of the
    /// metrics over the runs (the asynchronous field makes runs differ).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    pub repeat: u32,
    /// Live use: release each sequence's frames at FPS frames per wall-clock second as a camera
    /// would (`track --realtime`); the tracker takes the newest frame and drops the others,
    /// and the field gets only the CPU the tracker leaves. The table adds the frames dropped
    /// and the mean latency; ADD and ADD-S are over the frames processed.
    #[arg(long, value_name = "FPS", value_parser = super::track::frame_rate, allow_negative_numbers = true)]
    pub realtime: Option<f64>,
    #[command(flatten)]
    pub field: FieldArgs,
    /// Do not write a `report.html` per run.
    #[arg(long)]
    pub no_report: bool,
    /// No progress bars.
    #[arg(long)]
    pub quiet: bool,
}

/// A system configuration of the table: the full system, or one of the paper's ablations.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Config {
    /// The tracker alone, no object field (`--no-field`; no mesh, so no CD).
    TrackerOnly,
    /// The paper's "Ours (basic)": every keyframe trained and vanilla (absolute-threshold)
    /// pruning (`--no-kf-selection --vanilla-pruning`).
    Basic,
    /// "Ours w/o KF selection": every keyframe trained (`--no-kf-selection`).
    NoKfSelection,
    /// "Ours w/o pruning": vanilla pruning instead of the opacity percentile (`--vanilla-pruning`).
    NoPruning,
    /// The full system (default field).
    Full,
}

impl Config {
    /// The configurations of `--ablation`, in the order of the paper's Table 3.
    pub const ABLATION: [Config; 5] = [
        Config::TrackerOnly,
        Config::Basic,
        Config::NoKfSelection,
        Config::NoPruning,
        Config::Full,
    ];

    /// The name in the tables.
    pub fn label(self) -> &'static str {
        match self {
            Config::TrackerOnly => "tracker only (no field)",
            Config::Basic => "basic",
            Config::NoKfSelection => "w/o KF selection",
            Config::NoPruning => "w/o pruning",
            Config::Full => "full",
        }
    }

    /// The field switches of this configuration; `base` gives the ones the configuration leaves
    /// free (`--sync`, `--save-every-round`).
    fn field_args(self, base: &FieldArgs) -> FieldArgs {
        let (no_field, no_kf, vanilla) = match self {
            Config::TrackerOnly => (true, false, false),
            Config::Basic => (false, true, true),
            Config::NoKfSelection => (false, true, false),
            Config::NoPruning => (false, false, true),
            Config::Full => (false, false, false),
        };
        FieldArgs {
            no_field,
            no_kf_selection: no_kf,
            vanilla_pruning: vanilla,
            ..base.clone()
        }
    }

    /// The configuration the switches of a plain (non-ablation) run ask for.
    fn of_args(a: &FieldArgs) -> Config {
        match (a.no_field, a.no_kf_selection, a.vanilla_pruning) {
            (true, _, _) => Config::TrackerOnly,
            (false, true, true) => Config::Basic,
            (false, true, false) => Config::NoKfSelection,
            (false, false, true) => Config::NoPruning,
            (false, false, false) => Config::Full,
        }
    }

    /// Folder name of this configuration's outputs under a sequence's folder.
    fn dir_name(self) -> &'static str {
        match self {
            Config::TrackerOnly => "tracker_only",
            Config::Basic => "basic",
            Config::NoKfSelection => "no_kf_selection",
            Config::NoPruning => "no_pruning",
            Config::Full => "full",
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Suite {
    #[serde(default)]
    name: Option<String>,
    #[serde(rename = "sequence", default)]
    sequences: Vec<SuiteEntry>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SuiteEntry {
    name: String,
    path: Option<String>,
    format: Option<String>,
    object: Option<String>,
    masks: Option<String>,
    poses: Option<String>,
    model: Option<String>,
    /// Ground-truth mesh (GT object frame) for the Chamfer distance; `mesh` is accepted too.
    #[serde(alias = "mesh")]
    gt_mesh: Option<String>,
    synth: Option<SynthEntry>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SynthEntry {
    model: String,
    #[serde(default)]
    frames: Option<usize>,
    #[serde(default)]
    seed: Option<u64>,
    #[serde(default)]
    speed_deg: Option<f64>,
    #[serde(default)]
    occluders: Option<usize>,
    #[serde(default)]
    noise: Option<String>,
    #[serde(default)]
    motion: Option<String>,
    /// Frames `[A, B]` (A included, B excluded) during which a hand hides the object
    /// completely, as `sixdope synth --full-occlusion A:B`.
    #[serde(default)]
    full_occlusion: Option<[usize; 2]>,
    /// Image width, pixels (the height is 3/4 of it unless given).
    #[serde(default)]
    width: Option<usize>,
    /// Image height, pixels.
    #[serde(default)]
    height: Option<usize>,
}

/// One row of the results table: one sequence in one configuration.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// Sequence name from the suite.
    pub sequence: String,
    /// The system configuration.
    pub config: Config,
    /// Which run of this sequence and configuration (1-based; see `--repeat`).
    pub run: u32,
    /// Frames tracked.
    pub frames: usize,
    /// ADD-S AUC over [0, 0.1] m, percent.
    pub adds_auc: Option<f64>,
    /// ADD AUC over [0, 0.1] m, percent.
    pub add_auc: Option<f64>,
    /// Chamfer distance of the reconstructed mesh (`mesh.ply`) to the GT mesh, cm (when both
    /// exist and the sequence has ground-truth poses for the frame alignment).
    pub chamfer_cm: Option<f64>,
    /// The same with completeness over only the GT surface the sequence observed
    /// ([`sixdope_eval::chamfer_observed`]), cm.
    pub chamfer_observed_cm: Option<f64>,
    /// The Chamfer distance as BundleSDF's benchmark scores it (`benchmark_ho3d.py`; 6DOPE-GS
    /// reports its CD beside BundleSDF's, presumably scored the same way): the mesh refined
    /// onto the GT mesh by point-to-point ICP (2 cm threshold) first,
    /// which takes out a rigid offset between the tracker's object frame and the GT one (an
    /// error of the reference frame's GT pose moves the whole mesh), cm.
    pub chamfer_icp_cm: Option<f64>,
    /// Mean tracking time per frame, milliseconds (decoding excluded).
    pub mean_ms: f64,
    /// Peak resident memory of the run, MiB (`track`'s `peak_rss_mib`; Linux only).
    pub peak_rss_mib: Option<f64>,
    /// Frames marked lost.
    pub lost: usize,
    /// Splats of the final object field (0 without it).
    pub splats: usize,
    /// Mean ADD of the keyframe poses as tracked and after the field's refinement, mm (with
    /// the field and ground truth; see `track`'s `keyframe_add`).
    pub keyframe_add_mm: Option<[f64; 2]>,
    /// Refined keyframe poses the field handed to the tracker while it was tracking (with the
    /// field; `track`'s `poses_applied`). Only these can change the ADD of later frames: the
    /// rounds that end after the last frame refine the keyframes and the mesh but not a
    /// tracked pose, so with 0 the ADD equals the tracker's alone.
    pub field_poses_to_tracker: Option<usize>,
    /// With `--realtime`: frames the tracker dropped because newer ones had been released.
    pub dropped: Option<usize>,
    /// With `--realtime`: mean time from a frame's release to its pose, milliseconds.
    pub latency_ms: Option<f64>,
    /// Why a metric is missing (e.g. the Chamfer distance failed), if any.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub notes: Vec<String>,
    /// Error that stopped this run, if any (the suite goes on).
    pub error: Option<String>,
}

/// Mean of one configuration over the sequences where it ran.
#[derive(Debug, Clone, Serialize)]
pub struct MeanRow {
    /// The configuration.
    pub config: Config,
    /// Sequences that ran without error.
    pub sequences: usize,
    /// Mean ADD-S AUC, percent.
    pub adds_auc: Option<f64>,
    /// Mean ADD AUC, percent.
    pub add_auc: Option<f64>,
    /// Mean Chamfer distance, cm (over the sequences that have one).
    pub chamfer_cm: Option<f64>,
    /// Mean observed-surface Chamfer distance, cm (over the sequences that have one).
    pub chamfer_observed_cm: Option<f64>,
    /// Mean Chamfer distance after ICP (BundleSDF's protocol), cm (over the sequences that
    /// have one).
    pub chamfer_icp_cm: Option<f64>,
    /// Mean of the per-sequence mean times, milliseconds per frame.
    pub mean_ms: Option<f64>,
}

/// A metric over the repeated runs of one sequence and configuration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    /// Mean over the runs.
    pub mean: f64,
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
}

impl Spread {
    fn of(v: &[f64]) -> Option<Self> {
        (!v.is_empty()).then(|| Spread {
            mean: v.iter().sum::<f64>() / v.len() as f64,
            min: v.iter().copied().fold(f64::INFINITY, f64::min),
            max: v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        })
    }
}

/// The spread over the runs of one sequence in one configuration (`--repeat`).
#[derive(Debug, Clone, Serialize)]
pub struct SpreadRow {
    /// Sequence name.
    pub sequence: String,
    /// The configuration.
    pub config: Config,
    /// Runs that finished without error.
    pub runs: usize,
    /// ADD-S AUC, percent.
    pub adds_auc: Option<Spread>,
    /// ADD AUC, percent.
    pub add_auc: Option<Spread>,
    /// Mean ADD of the keyframe poses after the field's refinement, mm.
    pub keyframe_refined_mm: Option<Spread>,
    /// Frames dropped (`--realtime`).
    pub dropped: Option<Spread>,
}

/// The spread of every sequence and configuration that ran more than once without error, in
/// the order of their first row.
pub fn spreads(rows: &[Row]) -> Vec<SpreadRow> {
    let mut keys: Vec<(&str, Config)> = Vec::new();
    for r in rows {
        if !keys.contains(&(r.sequence.as_str(), r.config)) {
            keys.push((r.sequence.as_str(), r.config));
        }
    }
    keys.into_iter()
        .filter_map(|(name, config)| {
            let ok: Vec<&Row> = rows
                .iter()
                .filter(|r| r.sequence == name && r.config == config && r.error.is_none())
                .collect();
            let values = |f: &dyn Fn(&Row) -> Option<f64>| -> Vec<f64> {
                ok.iter().filter_map(|r| f(r)).collect()
            };
            (ok.len() > 1).then(|| SpreadRow {
                sequence: name.to_string(),
                config,
                runs: ok.len(),
                adds_auc: Spread::of(&values(&|r| r.adds_auc)),
                add_auc: Spread::of(&values(&|r| r.add_auc)),
                keyframe_refined_mm: Spread::of(&values(&|r| r.keyframe_add_mm.map(|k| k[1]))),
                dropped: Spread::of(&values(&|r| r.dropped.map(|n| n as f64))),
            })
        })
        .collect()
}

/// Expands `$VAR` and `${VAR}`; an unset variable is an error naming it.
fn expand(s: &str) -> anyhow::Result<String> {
    let mut out = String::new();
    let mut rest = s;
    while let Some(i) = rest.find('$') {
        out.push_str(&rest[..i]);
        let after = &rest[i + 1..];
        let (name, tail) = if let Some(b) = after.strip_prefix('{') {
            let end = b
                .find('}')
                .with_context(|| format!("unclosed ${{ in `{s}`"))?;
            (&b[..end], &b[end + 1..])
        } else {
            let end = after
                .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
                .unwrap_or(after.len());
            (&after[..end], &after[end..])
        };
        let val = std::env::var(name).with_context(|| {
            format!("`{s}` needs the environment variable {name}, which is not set")
        })?;
        out.push_str(&val);
        rest = tail;
    }
    out.push_str(rest);
    Ok(out)
}

fn resolve(base: &Path, s: &str) -> anyhow::Result<PathBuf> {
    let p = PathBuf::from(expand(s)?);
    Ok(if p.is_absolute() { p } else { base.join(p) })
}

fn synth_config(e: &SynthEntry, base: &Path) -> anyhow::Result<sixdope_synth::SynthConfig> {
    let model = if e.model.starts_with("builtin:") {
        e.model.parse().map_err(anyhow::Error::msg)?
    } else {
        sixdope_synth::ModelSpec::Path(resolve(base, &e.model)?)
    };
    let mut c = sixdope_synth::SynthConfig {
        model,
        ..Default::default()
    };
    if let Some(v) = e.frames {
        c.frames = v;
    }
    if let Some(v) = e.seed {
        c.seed = v;
    }
    if let Some(v) = e.speed_deg {
        c.speed_deg = v;
    }
    if let Some(v) = e.occluders {
        c.occluders = v;
    }
    if let Some(v) = &e.noise {
        c.noise = v.parse().map_err(anyhow::Error::msg)?;
    }
    if let Some(v) = &e.motion {
        c.motion = v.parse().map_err(anyhow::Error::msg)?;
    }
    if let Some([a, b]) = e.full_occlusion {
        c.full_occlusion = Some((a, b));
    }
    if let Some(w) = e.width {
        c.width = w;
        c.height = e.height.unwrap_or(w * 3 / 4);
    } else if let Some(h) = e.height {
        c.height = h;
    }
    c.validate()?;
    Ok(c)
}

/// A suite entry opened for one run: the sequence, the model points for ADD / ADD-S and the GT
/// mesh for the Chamfer distance (object frame of the GT poses).
struct Opened {
    seq: Box<dyn Sequence>,
    points: Vec<Vec3>,
    gt_mesh: Option<TriMesh>,
}

/// Where a suite entry's frames come from.
enum Source<'a> {
    /// A sequence folder (`path`, before expansion).
    Folder(&'a str),
    /// Generated in-process (`synth`).
    Synth(&'a SynthEntry),
}

/// The entry's source: exactly one of `path` and `synth`.
fn source(e: &SuiteEntry) -> anyhow::Result<Source<'_>> {
    match (&e.path, &e.synth) {
        (Some(_), Some(_)) => anyhow::bail!("`{}` has both `path` and `synth`", e.name),
        (None, None) => anyhow::bail!("`{}` needs `path` or `synth`", e.name),
        (None, Some(s)) => Ok(Source::Synth(s)),
        (Some(p), None) => Ok(Source::Folder(p)),
    }
}

/// Checks a whole suite before anything runs: it lists a sequence, every entry has one source
/// ([`source`]), and no two entries write the same output folder (`OUT/<name>/`, the name with
/// [`sanitize`]d characters: `a b` and `a_b` collide), which would replace one run's files with
/// the other's while both rows stay in the table.
fn check_suite(suite: &Suite) -> anyhow::Result<()> {
    if suite.sequences.is_empty() {
        anyhow::bail!("the suite lists no `[[sequence]]`");
    }
    let mut seen: std::collections::HashMap<String, &str> = std::collections::HashMap::new();
    for e in &suite.sequences {
        source(e)?;
        if let Some(first) = seen.insert(sanitize(&e.name), &e.name) {
            anyhow::bail!(
                "sequences `{first}` and `{}` would both write OUT/{}/: give them distinct names",
                e.name,
                sanitize(&e.name)
            );
        }
    }
    Ok(())
}

fn open_entry(e: &SuiteEntry, base: &Path) -> anyhow::Result<Opened> {
    match source(e)? {
        Source::Synth(s) => {
            let cfg = synth_config(s, base)?;
            let seq = sixdope_synth::SynthSequence::new(&cfg)?;
            let points = seq.synthesizer().model_points();
            let gt_mesh = match &e.gt_mesh {
                Some(m) => Some(read_mesh(&resolve(base, m)?)?),
                None => Some(seq.synthesizer().model_mesh()),
            };
            Ok(Opened {
                seq: Box::new(seq),
                points,
                gt_mesh,
            })
        }
        Source::Folder(p) => {
            let dir = resolve(base, p)?;
            let opts = OpenOptions {
                format: e
                    .format
                    .as_deref()
                    .map(str::parse)
                    .transpose()
                    .map_err(anyhow::Error::msg)?,
                object: e.object.clone(),
                masks_dir: e.masks.as_deref().map(PathBuf::from),
                poses_dir: e.poses.as_deref().map(PathBuf::from),
            };
            let seq = sixdope_io::open_sequence(&dir, &opts)
                .with_context(|| format!("opening {}", dir.display()))?;
            let model = e
                .model
                .as_deref()
                .with_context(|| format!("`{}` needs `model` (points.xyz or a mesh)", e.name))?;
            let points = load_model_points(&resolve(base, model)?)?;
            let gt_mesh = match &e.gt_mesh {
                Some(m) => Some(read_mesh(&resolve(base, m)?)?),
                None => None,
            };
            Ok(Opened {
                seq,
                points,
                gt_mesh,
            })
        }
    }
}

fn read_mesh(p: &Path) -> anyhow::Result<TriMesh> {
    sixdope_io::mesh::read_mesh(p).with_context(|| format!("reading mesh {}", p.display()))
}

/// The Chamfer distances of one run's mesh, cm (see [`Row`]).
#[derive(Debug, Clone, Copy)]
struct RunChamfer {
    /// Whole GT surface, no ICP.
    full: f64,
    /// Completeness over the observed GT surface, no ICP.
    observed: f64,
    /// Whole GT surface after ICP (BundleSDF's protocol).
    icp: f64,
}

/// Chamfer distances (cm) of `OUT/mesh.ply` (tracker's object frame) to the GT mesh (GT object
/// frame), aligned through the poses of the first frame with both a GT and a tracked pose, as
/// `sixdope eval --gt-mesh --pred-mesh` does: against the whole GT surface, with completeness
/// over the part the sequence observed (`observed`, found by reopening the sequence with
/// `reopen` as `--visible-from` does, once per suite entry: every configuration shares it), and
/// against the whole GT surface after ICP (BundleSDF's protocol, `--icp`). `Ok(None)` when
/// there is nothing to compare.
fn chamfer_of_run(
    out: &Path,
    gt_mesh: Option<&TriMesh>,
    gt: &[(String, sixdope_geom::ObjectInCamera)],
    poses: &[(String, sixdope_geom::ObjectInCamera)],
    observed: &mut Option<Vec<Vec3>>,
    reopen: impl FnOnce() -> anyhow::Result<Box<dyn Sequence>>,
) -> anyhow::Result<Option<RunChamfer>> {
    let pred_path = out.join("mesh.ply");
    let Some(gt_mesh) = gt_mesh else {
        return Ok(None);
    };
    if !pred_path.is_file() {
        return Ok(None);
    }
    let Some((_, gt0, pred0)) = sixdope_eval::reference_frame(gt, poses) else {
        return Ok(None);
    };
    let pm = read_mesh(&pred_path)?;
    let what = || format!("Chamfer distance of {}", pred_path.display());
    let opts = sixdope_eval::ChamferOptions::default();
    let full = sixdope_eval::chamfer(gt_mesh, &pm, &gt0, &pred0, &opts).with_context(what)?;
    let seen = match observed {
        Some(points) => points,
        None => {
            let seq = reopen()?;
            let obs = super::eval::ObservedOptions {
                stride: 5,
                samples: opts.n_samples,
                seed: opts.seed,
                progress: false,
            };
            let vis = super::eval::observed_surface_of(seq.as_ref(), gt, gt_mesh, &obs)?;
            observed.insert(vis.visible_points())
        }
    };
    let part = sixdope_eval::chamfer_observed(gt_mesh, seen, &pm, &gt0, &pred0, &opts)
        .with_context(what)?;
    let icp_opts = sixdope_eval::ChamferOptions { icp: true, ..opts };
    let icp = sixdope_eval::chamfer(gt_mesh, &pm, &gt0, &pred0, &icp_opts).with_context(what)?;
    Ok(Some(RunChamfer {
        full: full.chamfer_cm,
        observed: part.chamfer_cm,
        icp: icp.chamfer_cm,
    }))
}

/// Runs one suite entry in one configuration, writing its outputs under `out`.
fn run_entry(
    e: &SuiteEntry,
    base: &Path,
    out: &Path,
    config: Config,
    args: &Args,
    observed: &mut Option<Vec<Vec3>>,
) -> anyhow::Result<Row> {
    let Opened {
        seq,
        points,
        gt_mesh,
    } = open_entry(e, base)?;
    let n = seq.len();
    let n = args.max_frames.map_or(n, |m| m.min(n));
    let opts = RunOptions {
        indices: (0..n).collect(),
        config: TrackerConfig::default(),
        first_mask_only: false,
        progress: !args.quiet,
        field: config.field_args(&args.field).options(),
        rerun: None,
        realtime: args.realtime,
    };
    // A previous run into the same folder must not lend this one its model (a tracker-only
    // run writes none, and the Chamfer distance and report read these files).
    for stale in ["gaussians.ply", "mesh.ply", "report.html"] {
        let p = out.join(stale);
        if p.exists() {
            std::fs::remove_file(&p).with_context(|| format!("cannot remove {}", p.display()))?;
        }
    }
    let mut run = track_sequence(seq, &opts, out)?;
    let mut notes = Vec::new();
    let mut evaluation = None;
    if !run.gt.is_empty() {
        super::track::score_keyframes(&mut run.summary, &points, &run.gt, &run.poses)?;
        let ev = sixdope_eval::PoseEvaluation::new(points)?;
        let rep = ev.evaluate(&run.gt, &run.poses)?;
        run.summary.add_auc = Some(rep.add_auc);
        run.summary.adds_auc = Some(rep.adds_auc);
        evaluation = Some(rep);
    } else {
        notes.push("no ground-truth poses: no ADD / ADD-S / CD".to_string());
    }
    super::track::write_summary(out, &run.summary)?;
    let reopen = || open_entry(e, base).map(|o| o.seq);
    let chamfer = match chamfer_of_run(out, gt_mesh.as_ref(), &run.gt, &run.poses, observed, reopen)
    {
        Ok(c) => c,
        Err(err) => {
            eprintln!("warning: {} ({}): {err:#}", e.name, config.label());
            notes.push(format!("{err:#}"));
            None
        }
    };
    if !args.no_report {
        if args.quiet {
            // `track::report` prints the path; keep a quiet run's stdout to the table.
            let inputs = crate::report::ReportInputs {
                out_dir: out,
                sequence: run.seq.as_deref(),
                ground_truth: (!run.gt.is_empty()).then_some(run.gt.as_slice()),
                evaluation: evaluation.as_ref(),
                axis_length_m: 0.08,
                thumbnails: 12,
            };
            if let Err(err) = crate::report::write_report(&inputs) {
                eprintln!("warning: no report: {err:#}");
            }
        } else {
            super::track::report(out, &run, evaluation.as_ref());
        }
    }
    Ok(Row {
        sequence: e.name.clone(),
        config,
        run: 1,
        frames: run.summary.frames,
        adds_auc: run.summary.adds_auc,
        add_auc: run.summary.add_auc,
        chamfer_cm: chamfer.map(|c| c.full),
        chamfer_observed_cm: chamfer.map(|c| c.observed),
        chamfer_icp_cm: chamfer.map(|c| c.icp),
        mean_ms: run.summary.mean_ms,
        peak_rss_mib: run.summary.peak_rss_mib,
        lost: run.summary.lost_frames.len(),
        splats: run.summary.field.as_ref().map_or(0, |f| f.splats),
        keyframe_add_mm: run
            .summary
            .field
            .as_ref()
            .and_then(|f| f.keyframe_add.as_ref())
            .map(|k| [k.tracked_mm, k.refined_mm]),
        field_poses_to_tracker: run.summary.field.as_ref().map(|f| f.poses_applied),
        dropped: run.summary.realtime.as_ref().map(|r| r.dropped),
        latency_ms: run.summary.realtime.as_ref().map(|r| r.mean_latency_ms),
        notes,
        error: None,
    })
}

fn sanitize(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

fn fmt_opt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "–".to_string(), |x| format!("{x:.digits$}"))
}

fn mean_of<'a>(
    rows: impl IntoIterator<Item = &'a Row>,
    f: impl Fn(&Row) -> Option<f64>,
) -> Option<f64> {
    let v: Vec<f64> = rows
        .into_iter()
        .filter(|r| r.error.is_none())
        .filter_map(f)
        .collect();
    Spread::of(&v).map(|s| s.mean)
}

/// The mean of every configuration present in `rows`, in the order of their first row.
pub fn means(rows: &[Row]) -> Vec<MeanRow> {
    let mut configs: Vec<Config> = Vec::new();
    for r in rows {
        if !configs.contains(&r.config) {
            configs.push(r.config);
        }
    }
    configs
        .into_iter()
        .map(|c| {
            let of = || rows.iter().filter(move |r| r.config == c);
            MeanRow {
                config: c,
                sequences: {
                    // Distinct sequences: with `--repeat` a sequence has several rows.
                    let mut names: Vec<&str> = of()
                        .filter(|r| r.error.is_none())
                        .map(|r| r.sequence.as_str())
                        .collect();
                    names.sort_unstable();
                    names.dedup();
                    names.len()
                },
                adds_auc: mean_of(of(), |r| r.adds_auc),
                add_auc: mean_of(of(), |r| r.add_auc),
                chamfer_cm: mean_of(of(), |r| r.chamfer_cm),
                chamfer_observed_cm: mean_of(of(), |r| r.chamfer_observed_cm),
                chamfer_icp_cm: mean_of(of(), |r| r.chamfer_icp_cm),
                mean_ms: mean_of(of(), |r| Some(r.mean_ms)),
            }
        })
        .collect()
}

/// The markdown tables of a run: one row per sequence (and configuration, with `ablation`),
/// then the mean of the rows that ran (per configuration, with `ablation`).
pub fn markdown(title: &str, rows: &[Row], ablation: bool) -> String {
    let cfg_head = if ablation { " configuration |" } else { "" };
    let cfg_rule = if ablation { "---|" } else { "" };
    // Live-use runs (`--realtime`) add what the tracker kept up with.
    let live = rows.iter().any(|r| r.dropped.is_some());
    let (live_head, live_rule, live_blank) = if live {
        (" dropped | latency ms |", "---:|---:|", " | |")
    } else {
        ("", "", "")
    };
    let mut s = format!(
        "## {title}\n\n| sequence |{cfg_head} frames | ADD-S AUC | ADD AUC | CD (cm) | CD obs (cm) | CD ICP (cm) | ms/frame | peak MiB | lost | KF ADD (mm) tracked / field | KF poses to tracker |{live_head}\n|---|{cfg_rule}---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|{live_rule}\n"
    );
    let repeated = rows.iter().any(|r| r.run > 1);
    for r in rows {
        let cfg = if ablation {
            format!(" {} |", r.config.label())
        } else {
            String::new()
        };
        let name = if repeated {
            format!("{} #{}", r.sequence, r.run)
        } else {
            r.sequence.clone()
        };
        if let Some(e) = &r.error {
            s.push_str(&format!(
                "| {name} |{cfg} failed: {} | | | | | | | | | | |{live_blank}\n",
                e.replace('|', "/").replace('\n', " ")
            ));
            continue;
        }
        let kf = r
            .keyframe_add_mm
            .map_or("–".to_string(), |[a, b]| format!("{a:.2} / {b:.2}"));
        let used = r
            .field_poses_to_tracker
            .map_or("–".to_string(), |n| n.to_string());
        let live_cells = if live {
            format!(
                " {} | {} |",
                r.dropped.map_or("–".to_string(), |n| n.to_string()),
                fmt_opt(r.latency_ms, 0)
            )
        } else {
            String::new()
        };
        s.push_str(&format!(
            "| {name} |{cfg} {} | {} | {} | {} | {} | {} | {:.1} | {} | {} | {kf} | {used} |{live_cells}\n",
            r.frames,
            fmt_opt(r.adds_auc, 2),
            fmt_opt(r.add_auc, 2),
            fmt_opt(r.chamfer_cm, 3),
            fmt_opt(r.chamfer_observed_cm, 3),
            fmt_opt(r.chamfer_icp_cm, 3),
            r.mean_ms,
            fmt_opt(r.peak_rss_mib, 0),
            r.lost
        ));
    }
    if ablation {
        s.push_str(
            "\n### Mean over sequences\n\n| configuration | sequences | ADD-S AUC | ADD AUC | CD (cm) | CD obs (cm) | CD ICP (cm) | ms/frame |\n|---|---:|---:|---:|---:|---:|---:|---:|\n",
        );
        for m in means(rows) {
            s.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} | {} | {} |\n",
                m.config.label(),
                m.sequences,
                fmt_opt(m.adds_auc, 2),
                fmt_opt(m.add_auc, 2),
                fmt_opt(m.chamfer_cm, 3),
                fmt_opt(m.chamfer_observed_cm, 3),
                fmt_opt(m.chamfer_icp_cm, 3),
                fmt_opt(m.mean_ms, 1),
            ));
        }
    } else {
        s.push_str(&format!(
            "| **mean** | | {} | {} | {} | {} | {} | {} | | | | |{live_blank}\n",
            fmt_opt(mean_of(rows, |r| r.adds_auc), 2),
            fmt_opt(mean_of(rows, |r| r.add_auc), 2),
            fmt_opt(mean_of(rows, |r| r.chamfer_cm), 3),
            fmt_opt(mean_of(rows, |r| r.chamfer_observed_cm), 3),
            fmt_opt(mean_of(rows, |r| r.chamfer_icp_cm), 3),
            fmt_opt(mean_of(rows, |r| Some(r.mean_ms)), 1),
        ));
    }
    let spread = spreads(rows);
    if !spread.is_empty() {
        let f = |v: Option<Spread>, d: usize| {
            v.map_or_else(
                || "–".to_string(),
                |x| format!("{:.d$} ({:.d$}–{:.d$})", x.mean, x.min, x.max),
            )
        };
        let (spread_head, spread_rule) = if live {
            (" dropped |", "---:|")
        } else {
            ("", "")
        };
        s.push_str(&format!(
            "\n### Spread over runs: mean (min–max)\n\n| sequence | configuration | runs | ADD-S AUC | ADD AUC | KF ADD field (mm) |{spread_head}\n|---|---|---:|---:|---:|---:|{spread_rule}\n",
        ));
        for r in spread {
            let dropped = if live {
                format!(" {} |", f(r.dropped, 1))
            } else {
                String::new()
            };
            s.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} |{dropped}\n",
                r.sequence,
                r.config.label(),
                r.runs,
                f(r.adds_auc, 2),
                f(r.add_auc, 2),
                f(r.keyframe_refined_mm, 2),
            ));
        }
    }
    s
}

/// Writes `bench.md` and `bench.json` for the rows so far.
fn write_tables(
    out: &Path,
    title: &str,
    mode: &str,
    rows: &[Row],
    args: &Args,
) -> anyhow::Result<()> {
    let md = markdown(title, rows, args.ablation);
    let config = if args.ablation {
        String::new()
    } else {
        format!("Configuration: {}. ", Config::of_args(&args.field).label())
    };
    let md = format!(
        "{md}\n{config}Field mode: {mode}.{}{}\n",
        match args.realtime {
            Some(fps) => format!(
                " Live use: frames released at {fps} per second, the newest taken and the \
                 others dropped; ADD and ADD-S over the frames processed."
            ),
            None => String::new(),
        },
        match args.max_frames {
            Some(m) => format!(" At most {m} frames per sequence."),
            None => String::new(),
        }
    );
    let p = out.join("bench.md");
    std::fs::write(&p, &md).with_context(|| format!("cannot write {}", p.display()))?;
    let json = serde_json::json!({
        "suite": title,
        "field_mode": mode,
        "ablation": args.ablation,
        "max_frames": args.max_frames,
        "realtime_fps": args.realtime,
        "repeat": args.repeat,
        "rows": rows,
        "means": means(rows),
        "spread": spreads(rows),
    });
    let p = out.join("bench.json");
    std::fs::write(&p, serde_json::to_string_pretty(&json)? + "\n")
        .with_context(|| format!("cannot write {}", p.display()))
}

/// Runs `sixdope bench`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(&args.suite)
        .with_context(|| format!("cannot read suite {}", args.suite.display()))?;
    let suite: Suite = toml::from_str(&text)
        .with_context(|| format!("cannot parse suite {}", args.suite.display()))?;
    check_suite(&suite).with_context(|| format!("suite {}", args.suite.display()))?;
    let base = args
        .suite
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default();
    let entries: Vec<&SuiteEntry> = suite
        .sequences
        .iter()
        .filter(|e| args.only.as_deref().is_none_or(|o| e.name.contains(o)))
        .collect();
    if entries.is_empty() {
        anyhow::bail!("{}: no sequences to run", args.suite.display());
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let title = suite
        .name
        .clone()
        .unwrap_or_else(|| args.suite.display().to_string());
    let configs: Vec<Config> = if args.ablation {
        Config::ABLATION.to_vec()
    } else {
        vec![Config::of_args(&args.field)]
    };
    let mode = if configs == [Config::TrackerOnly] {
        "no field".to_string()
    } else {
        let base = if args.field.sync {
            "synchronous (--sync)"
        } else {
            "asynchronous"
        };
        // The settings that change with the mode (`FieldConfig::synchronous`): say them.
        let mut mode = base.to_string();
        if let Some(c) = args.field.options().map(|o| o.config) {
            let d = sixdope_track::field::FieldConfig::default();
            if c.opacity_entropy > 0.0 {
                mode += &format!(", opacity entropy {}", c.opacity_entropy);
            }
            if (c.max_crop, c.align_crop) != (d.max_crop, d.align_crop) {
                mode += &format!(", crops {} / {} px", c.max_crop, c.align_crop);
            }
        }
        mode
    };
    let repeat = args.repeat.max(1);
    let total = entries.len() * configs.len() * repeat as usize;
    let started = std::time::Instant::now();
    let mut rows = Vec::new();
    for e in &entries {
        // The GT surface this sequence observes: the same for every configuration.
        let mut observed = None;
        for (&config, k) in configs
            .iter()
            .flat_map(|c| (1..=repeat).map(move |k| (c, k)))
        {
            let mut out = if args.ablation {
                args.out.join(sanitize(&e.name)).join(config.dir_name())
            } else {
                args.out.join(sanitize(&e.name))
            };
            if repeat > 1 {
                out = out.join(format!("run{k}"));
            }
            // One line per run above the run's own progress bar (two live bars would fight).
            if !args.quiet {
                let run = if repeat > 1 {
                    format!(", run {k} of {repeat}")
                } else {
                    String::new()
                };
                eprintln!(
                    "[{}/{total}] {} ({}{run}), {:.0} s into the suite",
                    rows.len() + 1,
                    e.name,
                    config.label(),
                    started.elapsed().as_secs_f64()
                );
            }
            let row = run_entry(e, &base, &out, config, &args, &mut observed)
                .map(|r| Row { run: k, ..r })
                .unwrap_or_else(|err| {
                    eprintln!("warning: {} ({}): {err:#}", e.name, config.label());
                    Row {
                        sequence: e.name.clone(),
                        config,
                        run: k,
                        frames: 0,
                        adds_auc: None,
                        add_auc: None,
                        chamfer_cm: None,
                        chamfer_observed_cm: None,
                        chamfer_icp_cm: None,
                        mean_ms: 0.0,
                        peak_rss_mib: None,
                        lost: 0,
                        splats: 0,
                        keyframe_add_mm: None,
                        field_poses_to_tracker: None,
                        dropped: None,
                        latency_ms: None,
                        notes: Vec::new(),
                        error: Some(format!("{err:#}")),
                    }
                });
            rows.push(row);
            // Written after every run, so an interrupted suite keeps its finished rows.
            write_tables(&args.out, &title, &mode, &rows, &args)?;
        }
    }
    println!("{}", markdown(&title, &rows, args.ablation));
    println!(
        "tables in {} and {}",
        args.out.join("bench.md").display(),
        args.out.join("bench.json").display()
    );
    if rows.iter().all(|r| r.error.is_some()) {
        anyhow::bail!("every run of the suite failed");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn expands_variables_and_reports_unset_ones() {
        // A name nobody sets: expanding it must fail and name it.
        let key = "SIXDOPE_BENCH_TEST_VAR";
        assert!(expand(&format!("${key}/x")).is_err());
        assert_eq!(expand("plain/path").expect("no vars"), "plain/path");
        let path = std::env::var("PATH").expect("PATH is set");
        assert_eq!(expand("${PATH}/a").expect("set"), format!("{path}/a"));
        assert_eq!(expand("$PATH-b").expect("set"), format!("{path}-b"));
        let e = expand(&format!("${key}/x")).expect_err("unset").to_string();
        assert!(e.contains(key), "{e}");
    }

    fn row(name: &str, config: Config, adds: f64, cd: Option<f64>) -> Row {
        Row {
            sequence: name.into(),
            config,
            run: 1,
            frames: 10,
            adds_auc: Some(adds),
            add_auc: Some(adds - 5.0),
            chamfer_cm: cd,
            chamfer_observed_cm: cd.map(|c| c * 0.5),
            chamfer_icp_cm: cd.map(|c| c * 0.75),
            mean_ms: 20.0,
            peak_rss_mib: Some(100.0),
            lost: 0,
            splats: 0,
            keyframe_add_mm: None,
            field_poses_to_tracker: None,
            dropped: None,
            latency_ms: None,
            notes: Vec::new(),
            error: None,
        }
    }

    /// Live-use rows (`--realtime`) add the dropped frames and the latency, every line of the
    /// table (header, rule, rows, a failed row, the mean) keeps the same number of cells, and
    /// repeated runs get the spread of the dropped frames.
    #[test]
    fn live_rows_add_dropped_frames_and_latency_in_every_line() {
        let live = |run: u32, dropped: usize| Row {
            run,
            dropped: Some(dropped),
            latency_ms: Some(31.4),
            ..row("a", Config::Full, 90.0, None)
        };
        let mut failed = row("b", Config::Full, 0.0, None);
        failed.error = Some("boom".into());
        let md = markdown("t", &[live(1, 7), live(2, 3), failed], false);
        assert!(md.contains("| dropped | latency ms |"), "{md}");
        assert!(md.contains("| 7 | 31 |"), "{md}");
        let (table, spread) = md.split_once("### Spread").expect("two runs: a spread");
        let cells: Vec<usize> = table
            .lines()
            .filter(|l| l.starts_with('|'))
            .map(|l| l.matches('|').count())
            .collect();
        assert_eq!(cells.len(), 6, "{md}");
        assert!(cells.iter().all(|&c| c == cells[0]), "{cells:?}\n{md}");
        assert!(spread.contains("| dropped |"), "{md}");
        assert!(spread.contains("| 5.0 (3.0–7.0) |"), "{md}");
        // Without live rows the columns are not there.
        let md = markdown("t", &[row("a", Config::Full, 90.0, None)], false);
        assert!(!md.contains("dropped"), "{md}");
    }

    #[test]
    fn markdown_has_a_mean_row_over_successful_rows() {
        let ok = |name: &str, adds: f64| row(name, Config::Full, adds, None);
        let mut failed = ok("c", 0.0);
        failed.error = Some("boom\nsecond line".into());
        let md = markdown("t", &[ok("a", 90.0), ok("b", 100.0), failed], false);
        assert!(
            md.contains("| **mean** | | 95.00 | 90.00 | – | – | – | 20.0 | | | |"),
            "{md}"
        );
        assert!(md.contains("failed: boom second line"));
        assert!(!md.contains("configuration"));
    }

    #[test]
    fn repeated_runs_get_numbered_rows_and_a_spread() {
        let mut a1 = row("a", Config::Full, 90.0, None);
        a1.keyframe_add_mm = Some([1.0, 2.0]);
        let mut a2 = row("a", Config::Full, 96.0, None);
        a2.run = 2;
        a2.keyframe_add_mm = Some([1.0, 3.0]);
        let mut a3 = row("a", Config::Full, 0.0, None);
        a3.run = 3;
        a3.error = Some("boom".into());
        let b = row("b", Config::Full, 80.0, None);
        let rows = [a1, a2, a3, b];
        // "b" ran once and the failed run of "a" does not count.
        let sp = spreads(&rows);
        assert_eq!(sp.len(), 1);
        assert_eq!((sp[0].sequence.as_str(), sp[0].runs), ("a", 2));
        let add = sp[0].add_auc.expect("ADD of both runs");
        // The means count sequences, not runs.
        assert_eq!(means(&rows)[0].sequences, 2);
        assert_eq!((add.mean, add.min, add.max), (88.0, 85.0, 91.0));
        let md = markdown("t", &rows, false);
        assert!(md.contains("| a #2 | 10 | 96.00 |"), "{md}");
        assert!(
            md.contains(
                "| a | full | 2 | 93.00 (90.00–96.00) | 88.00 (85.00–91.00) | 2.50 (2.00–3.00) |"
            ),
            "{md}"
        );
        // One run each: no numbers, no spread.
        let md = markdown("t", &rows[3..], false);
        assert!(!md.contains("| b #"), "{md}");
        assert!(!md.contains("Spread"), "{md}");
    }

    #[test]
    fn ablation_tables_average_each_configuration_over_its_sequences() {
        let mut rows = vec![
            row("a", Config::Basic, 80.0, Some(0.5)),
            row("a", Config::Full, 90.0, Some(0.3)),
            row("b", Config::Basic, 70.0, None),
            row("b", Config::Full, 96.0, Some(0.5)),
        ];
        let mut failed = row("c", Config::Full, 0.0, Some(9.0));
        failed.error = Some("boom".into());
        rows.push(failed);
        let m = means(&rows);
        assert_eq!(m.len(), 2);
        assert_eq!((m[0].config, m[0].sequences), (Config::Basic, 2));
        assert_eq!(m[0].adds_auc, Some(75.0));
        assert_eq!(m[0].chamfer_cm, Some(0.5), "CD over the rows that have one");
        assert_eq!((m[1].config, m[1].sequences), (Config::Full, 2));
        assert_eq!(m[1].adds_auc, Some(93.0));
        assert!((m[1].chamfer_cm.unwrap() - 0.4).abs() < 1e-12);
        let md = markdown("t", &rows, true);
        assert!(
            md.contains(
                "| a | basic | 10 | 80.00 | 75.00 | 0.500 | 0.250 | 0.375 | 20.0 | 100 | 0 |"
            ),
            "{md}"
        );
        assert!(
            md.contains("| full | 2 | 93.00 | 88.00 | 0.400 | 0.200 | 0.300 | 20.0 |"),
            "{md}"
        );
        assert!(md.contains("| c | full | failed: boom"), "{md}");
    }

    #[test]
    fn configurations_map_to_the_field_switches() {
        let base = FieldArgs {
            sync: true,
            ..FieldArgs::default()
        };
        for c in Config::ABLATION {
            let a = c.field_args(&base);
            assert_eq!(Config::of_args(&a), c, "{c:?} round trip");
            assert!(a.sync, "{c:?} keeps --sync");
            let f = a.options();
            assert_eq!(f.is_none(), c == Config::TrackerOnly);
            if let Some(f) = f {
                assert_eq!(
                    f.config.keyframe_selection,
                    !matches!(c, Config::Basic | Config::NoKfSelection)
                );
                assert_eq!(
                    f.config.vanilla_pruning,
                    matches!(c, Config::Basic | Config::NoPruning)
                );
                assert!(f.worker.manual);
            }
        }
    }

    #[test]
    fn a_mesh_key_is_the_gt_mesh() {
        let s: Suite = toml::from_str(
            "[[sequence]]\nname = \"a\"\npath = \"x\"\nmodel = \"m.xyz\"\nmesh = \"g.obj\"\n",
        )
        .expect("parses");
        assert_eq!(s.sequences[0].gt_mesh.as_deref(), Some("g.obj"));
    }

    #[test]
    fn suite_files_parse_and_reject_unknown_keys() {
        let s: Suite = toml::from_str(
            "name = \"x\"\n[[sequence]]\nname = \"a\"\nsynth = { model = \"builtin:box\", frames = 5 }\n",
        )
        .expect("parses");
        assert_eq!(s.sequences.len(), 1);
        assert!(toml::from_str::<Suite>("[[sequence]]\nname = \"a\"\nbogus = 1\n").is_err());
    }

    /// A suite with two entries that write the same folder, with no source, or with no entry at
    /// all is refused before anything runs, naming what is wrong.
    #[test]
    fn suites_with_colliding_names_or_no_source_are_refused() {
        let parse = |t: &str| -> Suite { toml::from_str(t).expect("parses") };
        let synth = "synth = { model = \"builtin:box\", frames = 5 }";
        let twice = parse(&format!(
            "[[sequence]]\nname = \"a b\"\n{synth}\n[[sequence]]\nname = \"a_b\"\n{synth}\n"
        ));
        let err = format!("{:#}", check_suite(&twice).unwrap_err());
        assert!(
            err.contains("`a b` and `a_b`") && err.contains("OUT/a_b/"),
            "{err}"
        );
        let none = parse("[[sequence]]\nname = \"x\"\n");
        let err = format!("{:#}", check_suite(&none).unwrap_err());
        assert!(err.contains("needs `path` or `synth`"), "{err}");
        let empty = parse("name = \"nothing\"\n");
        assert!(check_suite(&empty).is_err());
        let fine = parse(&format!(
            "[[sequence]]\nname = \"a\"\n{synth}\n[[sequence]]\nname = \"b\"\n{synth}\n"
        ));
        check_suite(&fine).expect("distinct names");
    }

    /// The suites shipped in `bench/` parse, pass [`check_suite`] (one source per entry, no two
    /// entries writing the same `OUT/<name>/`), and their synthetic entries on built-in models
    /// make a valid generator configuration (the others need `SIXDOPE_DATA`).
    #[test]
    fn shipped_suites_are_valid() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../bench");
        let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
            .expect("bench/ exists")
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "toml"))
            .collect();
        files.sort();
        assert!(files.len() >= 3, "suites found: {files:?}");
        for f in &files {
            let text = std::fs::read_to_string(f).expect("readable");
            let suite: Suite = toml::from_str(&text).unwrap_or_else(|e| panic!("{f:?}: {e}"));
            check_suite(&suite).unwrap_or_else(|err| panic!("{f:?}: {err:#}"));
            for e in &suite.sequences {
                if let Ok(Source::Synth(s)) = source(e)
                    && s.model.starts_with("builtin:")
                {
                    synth_config(s, &dir).unwrap_or_else(|err| panic!("{f:?}: {}: {err}", e.name));
                }
            }
        }
    }
}
