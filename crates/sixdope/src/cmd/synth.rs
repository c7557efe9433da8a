//! `sixdope synth`: writes a synthetic RGB-D sequence with exact ground truth (YCBInEOAT layout
//! plus `model.ply`, `points.xyz` and `meta.json`), showing a progress bar while frames are
//! rendered and written.

use std::path::PathBuf;

use anyhow::Context;
use sixdope_synth::{ModelSpec, MotionProfile, NoiseLevel, SynthConfig};

/// Parses a non-negative, finite number of degrees per frame.
fn non_negative_deg(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("`{s}` is not a number"))?;
    if !v.is_finite() || v < 0.0 {
        return Err(format!(
            "speed must be a finite number of degrees per frame >= 0, got {s}"
        ));
    }
    Ok(v)
}

/// Parses a frame window `A:B` (frames `A` to `B - 1`).
fn window(s: &str) -> Result<(usize, usize), String> {
    let (a, b) = s
        .split_once([':', '-', ','])
        .ok_or_else(|| format!("`{s}` is not a window A:B"))?;
    let a: usize = a
        .trim()
        .parse()
        .map_err(|_| format!("`{a}` is not a frame number"))?;
    let b: usize = b
        .trim()
        .parse()
        .map_err(|_| format!("`{b}` is not a frame number"))?;
    if a >= b {
        return Err(format!("window {a}:{b} is empty (need A < B)"));
    }
    Ok((a, b))
}

/// Parses `builtin:box`, `builtin:can` or the path of a readable file.
fn model(s: &str) -> Result<ModelSpec, String> {
    let m: ModelSpec = s.parse()?;
    if let ModelSpec::Path(p) = &m {
        if !p.is_file() {
            return Err(format!(
                "model file {} does not exist or is not a file",
                p.display()
            ));
        }
        std::fs::File::open(p).map_err(|e| format!("cannot read model {}: {e}", p.display()))?;
    }
    Ok(m)
}

/// Arguments of `sixdope synth`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Object: `builtin:box` (16x21x7 cm cereal box), `builtin:can` (6.8 x 10 cm can, symmetric
    /// in shape but not in texture) or a textured OBJ file.
    #[arg(long, default_value = "builtin:box", value_parser = model)]
    pub model: ModelSpec,
    /// Output folder (created; must not already hold frames unless --force).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of frames.
    #[arg(long, default_value_t = 300, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    pub frames: u64,
    /// Seed of the motion, occluders and noise: the same seed gives the same bytes.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Rotation speed, degrees per frame.
    #[arg(long, default_value_t = 2.0, value_parser = non_negative_deg, allow_negative_numbers = true)]
    pub speed: f64,
    /// Number of hand-like occluders crossing the object.
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u64).range(0..=32))]
    pub occluders: u64,
    /// Sensor noise: none, low or realsense.
    #[arg(long, default_value = "realsense")]
    pub noise: NoiseLevel,
    /// Image width, pixels.
    #[arg(long, default_value_t = 640, value_parser = clap::value_parser!(u64).range(16..=8192))]
    pub width: u64,
    /// Image height, pixels.
    #[arg(long, default_value_t = 480, value_parser = clap::value_parser!(u64).range(16..=8192))]
    pub height: u64,
    /// Motion profile: constant, pause-jerk or spin (about the model z axis, with a slow tilt).
    #[arg(long, default_value = "constant")]
    pub motion: MotionProfile,
    /// Frames A:B (A included, B excluded) during which a hand hides the object completely.
    #[arg(long, value_parser = window)]
    pub full_occlusion: Option<(usize, usize)>,
    /// Motion blur: colour averaged over this many sub-frame renders (1 = none).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=64))]
    pub blur: u64,
    /// Render an OBJ whose texture is missing in plain grey (with a warning) instead of failing.
    #[arg(long)]
    pub untextured: bool,
    /// Number of surface samples in points.xyz.
    #[arg(long, default_value_t = 2000, value_parser = clap::value_parser!(u64).range(1..=10_000_000))]
    pub points: u64,
    /// Camera-to-object distance, metres.
    #[arg(long, default_value_t = 0.65)]
    pub distance: f64,
    /// Also write OUT/preview.png: a contact sheet of 12 frames with the mask overlaid and depth.
    #[arg(long)]
    pub preview: bool,
    /// Delete the frames, ground truth and preview of a previous sequence in OUT first.
    #[arg(long)]
    pub force: bool,
}

/// Runs `sixdope synth`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let config = SynthConfig {
        model: args.model,
        frames: args.frames as usize,
        seed: args.seed,
        speed_deg: args.speed,
        occluders: args.occluders as usize,
        noise: args.noise,
        width: args.width as usize,
        height: args.height as usize,
        motion: args.motion,
        full_occlusion: args.full_occlusion,
        blur_samples: args.blur as usize,
        untextured: args.untextured,
        points: args.points as usize,
        distance: args.distance,
    };
    config.validate()?;
    if args.force {
        for d in ["rgb", "depth", "masks", "annotated_poses"] {
            let p = args.out.join(d);
            if p.is_dir() {
                std::fs::remove_dir_all(&p).with_context(|| format!("removing {}", p.display()))?;
            }
        }
        for f in [
            "cam_K.txt",
            "model.ply",
            "points.xyz",
            "meta.json",
            "preview.png",
        ] {
            let p = args.out.join(f);
            if p.is_file() {
                std::fs::remove_file(&p).with_context(|| format!("removing {}", p.display()))?;
            }
        }
    }
    let bar = indicatif::ProgressBar::new(config.frames as u64);
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "{spinner} synth [{elapsed_precise}] {bar:40} {pos}/{len} frames ({per_sec}, eta {eta})",
    ) {
        bar.set_style(style);
    }
    let summary = sixdope_synth::generate(&config, &args.out, &mut |done, _total| {
        bar.set_position(done as u64);
    })?;
    bar.finish_and_clear();
    for w in &summary.warnings {
        eprintln!("warning: {w}");
    }
    println!(
        "wrote {} frames of {} to {} in {:.1} s ({:.1} frames/s), view-sphere coverage {:.0} %",
        summary.frames,
        config.model,
        summary.out_dir.display(),
        summary.seconds,
        summary.frames as f64 / summary.seconds.max(1e-9),
        100.0 * summary.view_coverage
    );
    if args.preview {
        let p = sixdope_synth::preview::write_contact_sheet(
            &args.out,
            &args.out.join("preview.png"),
            12,
        )?;
        println!("preview: {}", p.display());
    }
    Ok(())
}
