//! Smoke test of the rerun logger (`src/rerun_log.rs`, cargo feature `rerun`): synthesizes a few
//! frames of the built-in textured box and logs them exactly as the tracker would (image, depth,
//! mask, ground-truth pose, keyframe cameras, model points, the clean render as the "field's
//! render", timing), either to an `.rrd` file or to a running viewer. Not a benchmark.
//!
//! ```text
//! cargo run --release -p sixdope --features rerun --example rerun_smoke -- OUT.rrd [FRAMES]
//! cargo run --release -p sixdope --features rerun --example rerun_smoke -- --connect 127.0.0.1:9876
//! python3 crates/sixdope/examples/check_rrd.py OUT.rrd   # with rerun-sdk==0.36.3 installed
//! ```

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use sixdope_geom::{CameraInObject, Image};
use sixdope_synth::{SynthConfig, Synthesizer};

#[path = "../src/rerun_log.rs"]
mod rerun_log;

use rerun_log::RerunLogger;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (logger, target, frames_arg) = match args.first().map(String::as_str) {
        Some("--connect") => {
            let addr = args
                .get(1)
                .context("--connect needs an address (e.g. 127.0.0.1:9876)")?;
            (
                RerunLogger::connect(addr)?,
                rerun_log::grpc_url(addr)?,
                args.get(2),
            )
        }
        Some(p) => (
            RerunLogger::to_file(&PathBuf::from(p))?,
            p.to_string(),
            args.get(1),
        ),
        None => anyhow::bail!("usage: rerun_smoke OUT.rrd [FRAMES] | --connect ADDR [FRAMES]"),
    };
    let frames: usize = match frames_arg {
        Some(f) => f
            .parse()
            .with_context(|| format!("bad frame count {f:?}"))?,
        None => 6,
    };
    let config = SynthConfig {
        frames,
        width: 320,
        height: 240,
        points: 500,
        speed_deg: 5.0,
        occluders: 1,
        ..Default::default()
    };
    let synth = Synthesizer::new(&config)?;
    let camera = synth.camera();
    let model = synth.model_points();
    // Colour the model points by height so the point set is recognisable in the viewer.
    let colors: Vec<[u8; 3]> = model
        .iter()
        .map(|p| {
            let s = ((p.y + 0.15) / 0.3).clamp(0.0, 1.0);
            [(255.0 * s) as u8, 80, (255.0 * (1.0 - s)) as u8]
        })
        .collect();
    let mut keyframes: Vec<(usize, CameraInObject)> = Vec::new();
    let start = Instant::now();
    for i in 0..frames {
        let t = Instant::now();
        let frame = synth.frame(i);
        let render = synth.render_clean(i);
        let render_rgb: Image<[u8; 3]> = render
            .color
            .map(|c| c.map(|v| v.round().clamp(0.0, 255.0) as u8));
        let ms = t.elapsed().as_secs_f64() * 1e3;
        logger.log_frame(
            i,
            &frame.stem,
            &camera,
            &frame.rgb,
            &frame.depth,
            Some(&frame.mask),
            Some(&frame.pose),
            "synthetic ground truth",
            ms,
        )?;
        logger.log_render(i, &render_rgb)?;
        if i % 2 == 0 {
            keyframes.push((i, frame.pose.inverse()));
        }
        logger.log_keyframes(i, &keyframes, &camera)?;
        if i == 0 {
            logger.log_points(i, "model", &model, Some(&colors))?;
        }
    }
    logger.flush(Duration::from_secs(30))?;
    println!(
        "logged {frames} frames ({}x{}), {} keyframes, {} model points to {target} in {:.2} s",
        camera.width,
        camera.height,
        keyframes.len(),
        model.len(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
