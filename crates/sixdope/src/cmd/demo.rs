//! `sixdope demo`: renders a built-in synthetic RGB-D sequence in memory (no files needed), tracks
//! it with the model-free tracker and prints ADD / ADD-S against the exact ground truth, and where
//! the outputs are (poses, per-frame log, summary, ground-truth poses and model points, so that
//! `sixdope eval` can re-score them). `--first-mask-only` runs it as live use: only the first
//! frame's mask is given, the others are propagated and scored against the exact masks.

use std::path::PathBuf;

use anyhow::Context;
use sixdope_synth::{ModelSpec, NoiseLevel, SynthConfig, SynthSequence};
use sixdope_track::TrackerConfig;

use super::track::{
    FieldArgs, RunOptions, evaluate, print_field, print_masks, print_peak_memory, report,
    track_sequence, write_summary,
};

/// Arguments of `sixdope demo`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Output folder (default: a new folder under the system's temporary directory).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Object: `builtin:box`, `builtin:can`, or a textured OBJ.
    #[arg(long, default_value = "builtin:box")]
    pub model: String,
    /// Number of frames.
    #[arg(long, default_value_t = 150)]
    pub frames: usize,
    /// Rotation speed, degrees per frame.
    #[arg(long, default_value_t = 2.0)]
    pub speed: f64,
    /// Hand-like occluders crossing the object.
    #[arg(long, default_value_t = 1)]
    pub occluders: usize,
    /// Seed of motion, occluders and noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Image width (the height is 3/4 of it).
    #[arg(long, default_value_t = 640)]
    pub width: usize,
    /// Live use: give the tracker the first frame's mask only and propagate the others
    /// (written to `OUT/masks/`, scored against the exact synthetic masks).
    #[arg(long)]
    pub first_mask_only: bool,
    /// Do not write `OUT/report.html`.
    #[arg(long)]
    pub no_report: bool,
    #[command(flatten)]
    pub field: FieldArgs,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Runs `sixdope demo`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let model: ModelSpec = args.model.parse().map_err(|e: String| anyhow::anyhow!(e))?;
    let cfg = SynthConfig {
        model,
        frames: args.frames,
        seed: args.seed,
        speed_deg: args.speed,
        occluders: args.occluders,
        noise: NoiseLevel::Realsense,
        width: args.width,
        height: args.width * 3 / 4,
        ..SynthConfig::default()
    };
    let seq = SynthSequence::new(&cfg).context("preparing the synthetic sequence")?;
    let out = match &args.out {
        Some(p) => p.clone(),
        None => std::env::temp_dir().join(format!("sixdope-demo-{}", std::process::id())),
    };
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let synth = seq.synthesizer();
    let points = synth.model_points();
    let gt_dir = out.join("gt_poses");
    std::fs::create_dir_all(&gt_dir).with_context(|| format!("creating {}", gt_dir.display()))?;
    for i in 0..synth.len() {
        if let Some(p) = synth.pose(i) {
            sixdope_io::pose::write_pose(
                &gt_dir.join(format!("{}.txt", sixdope_synth::generate::stem(i))),
                &p,
            )?;
        }
    }
    let pts_path = out.join("points.xyz");
    let text: String = points
        .iter()
        .map(|p| format!("{:.6} {:.6} {:.6}\n", p.x, p.y, p.z))
        .collect();
    std::fs::write(&pts_path, text).with_context(|| format!("writing {}", pts_path.display()))?;
    println!(
        "demo: {} frames of {} ({} deg/frame, {} occluder(s), realsense noise, {}x{}), rendered in memory",
        cfg.frames, cfg.model, cfg.speed_deg, cfg.occluders, cfg.width, cfg.height
    );
    let opts = RunOptions {
        indices: (0..cfg.frames).collect(),
        config: TrackerConfig::default(),
        first_mask_only: args.first_mask_only,
        progress: !args.quiet,
        field: args.field.options(),
        rerun: None,
        realtime: None,
    };
    let mut run = track_sequence(Box::new(seq), &opts, &out)?;
    let s = &mut run.summary;
    println!(
        "tracked: {} ok, {} relocalized, {} lost, {} keyframes, {:.1} ms/frame (tracker), {:.1} ms/frame with rendering",
        s.ok,
        s.relocalized,
        s.lost_frames.len(),
        s.keyframes,
        s.mean_ms,
        s.mean_wall_ms
    );
    print_peak_memory(s.peak_rss_mib);
    print_field(s.field.as_ref(), &out);
    print_masks(s.masks.as_ref());
    let rep = evaluate(points, &run.gt, &run.poses)?;
    s.add_auc = Some(rep.add_auc);
    s.adds_auc = Some(rep.adds_auc);
    write_summary(&out, s)?;
    if !args.no_report {
        report(&out, &run, Some(&rep));
    }
    println!("outputs: {}", out.display());
    println!("  poses/<stem>.txt   tracked object-in-camera poses (tracker's object frame)");
    println!("  track.jsonl        per frame: status, inliers, support, keyframes used, ms");
    println!("  summary.json       totals and the AUCs above");
    println!(
        "  gt_poses/, points.xyz   ground truth: sixdope eval --gt {0}/gt_poses --pred {0}/poses --model {0}/points.xyz",
        out.display()
    );
    Ok(())
}
