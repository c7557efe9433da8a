//! Times `Sequence::frame` on a dataset folder:
//! `cargo run --release -p sixdope-io --example time_frames -- DIR [FRAMES] [OBJECT]`.
//! Prints the per-frame decode time (mean, median, max) in milliseconds.

use std::path::PathBuf;
use std::time::Instant;

use sixdope_io::{OpenOptions, image_io, open_sequence};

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
    // Per-file decode times of the first frames' images, when the folder has rgb/ and depth/.
    let part = |sub: &str, exts: &[&str], f: &dyn Fn(&std::path::Path) -> bool| {
        let files = sixdope_io::pose::list_files_with_ext(&dir.join(sub), exts).unwrap_or_default();
        let k = files.len().min(n);
        let t = Instant::now();
        let ok = files.iter().take(k).all(|(_, p)| f(p));
        if k > 0 && ok {
            println!(
                "  {sub}: {:.2} ms per image over {k}",
                t.elapsed().as_secs_f64() * 1e3 / k as f64
            );
        }
    };
    part("rgb", &["png", "jpg"], &|p| image_io::read_rgb(p).is_ok());
    part("depth", &["png"], &|p| image_io::read_depth_mm(p).is_ok());
    part("masks", &["png"], &|p| image_io::read_mask(p).is_ok());
    Ok(())
}
