//! Throughput of the synthesizer: frames per second of rendering + RealSense noise at 640x480,
//! for a 16k-face textured YCB mesh when `SIXDOPE_DATA` (or a path argument) gives one, else the
//! built-in box. Not a test: run with
//! `cargo run --release -p sixdope-synth --example synth_bench [-- MODEL.obj [FRAMES]]`.

use std::time::Instant;

use sixdope_synth::{ModelSpec, NoiseLevel, SynthConfig, Synthesizer};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let model = match args.first() {
        Some(p) => p.clone(),
        None => match std::env::var("SIXDOPE_DATA") {
            Ok(d) => format!("{d}/models/003_cracker_box/textured.obj"),
            Err(_) => "builtin:box".into(),
        },
    };
    let frames: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(120);
    let model: ModelSpec = model.parse()?;
    let config = SynthConfig {
        model,
        frames,
        speed_deg: 3.0,
        noise: NoiseLevel::Realsense,
        ..Default::default()
    };
    let t = Instant::now();
    let synth = Synthesizer::new(&config)?;
    let faces = synth.object().mesh.faces.len();
    println!(
        "model {} ({} faces, texture {:?}, closed so back faces culled: {}) prepared in {:.2} s; {} threads",
        config.model,
        faces,
        synth.object().mesh.texture.size(),
        synth.object().mesh.closed,
        t.elapsed().as_secs_f64(),
        rayon::current_num_threads()
    );
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!("load average before: {}", load.trim());
    // Warm up.
    let _ = synth.frame(0);
    let (t, c) = (Instant::now(), cpu_seconds());
    for i in 0..frames {
        std::hint::black_box(synth.render_clean(i));
    }
    let (render_s, render_cpu) = (t.elapsed().as_secs_f64(), cpu_seconds() - c);
    let (t, c) = (Instant::now(), cpu_seconds());
    for i in 0..frames {
        std::hint::black_box(synth.frame(i));
    }
    let (full_s, full_cpu) = (t.elapsed().as_secs_f64(), cpu_seconds() - c);
    println!(
        "640x480, {frames} frames: render only {:.1} frames/s ({:.2} ms/frame); render + realsense noise {:.1} frames/s ({:.2} ms/frame)",
        frames as f64 / render_s,
        1e3 * render_s / frames as f64,
        frames as f64 / full_s,
        1e3 * full_s / frames as f64
    );
    let cpu_ms = 1e3 * full_cpu / frames as f64;
    println!(
        "CPU time per frame: render {:.2} ms, render + noise {:.2} ms; on {} idle cores that is {:.1} frames/s",
        1e3 * render_cpu / frames as f64,
        cpu_ms,
        rayon::current_num_threads(),
        1e3 * rayon::current_num_threads() as f64 / cpu_ms
    );
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!("load average after: {}", load.trim());
    Ok(())
}

/// CPU seconds (user + system) this process has used, from `/proc/self/stat` (Linux; 0 where
/// unreadable), assuming 100 clock ticks per second.
fn cpu_seconds() -> f64 {
    let Ok(s) = std::fs::read_to_string("/proc/self/stat") else {
        return 0.0;
    };
    // Fields after the command name (which is in parentheses and may hold spaces).
    let rest = s.rsplit_once(')').map(|(_, r)| r).unwrap_or("");
    let f: Vec<&str> = rest.split_whitespace().collect();
    let tick = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    // utime and stime are fields 14 and 15 of the stat line, 12 and 13 after the name.
    (tick(11) + tick(12)) / 100.0
}
