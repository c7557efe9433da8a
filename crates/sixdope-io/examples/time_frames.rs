//! Times `Sequence::frame` on a dataset folder:
//! `cargo run --release -p sixdope-io --example time_frames -- DIR [FRAMES] [OBJECT]`.
//! Prints the per-frame decode time (mean, median, max) in milliseconds.

use std::path::PathBuf;
use std::time::Instant;

use sixdope_io::{OpenOptions, open_sequence};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let dir = PathBuf::from(
        args.next()
            .ok_or("usage: time_frames DIR [FRAMES] [OBJECT]")?,
    );
    let n: usize = args.next().map(|s| s.parse()).transpose()?.unwrap_or(100);
    let opts = OpenOptions {
        object: args.next(),
        ..Default::default()
    };
    let t0 = Instant::now();
    let seq = open_sequence(&dir, &opts)?;
    let open_ms = t0.elapsed().as_secs_f64() * 1e3;
    let n = n.min(seq.len());
    let mut ms = Vec::with_capacity(n);
    for i in 0..n {
        let t = Instant::now();
        let f = seq.frame(i)?;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
        std::hint::black_box(f);
    }
    let mean = ms.iter().sum::<f64>() / n.max(1) as f64;
    ms.sort_by(f64::total_cmp);
    println!(
        "{}: {} frames, open {open_ms:.1} ms; frame() over {n}: mean {mean:.2} ms, median {:.2} ms, max {:.2} ms",
        seq.name(),
        seq.len(),
        ms.get(n / 2).copied().unwrap_or(0.0),
        ms.last().copied().unwrap_or(0.0)
    );
    Ok(())
}
