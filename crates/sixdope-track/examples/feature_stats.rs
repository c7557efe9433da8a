//! Prints, for a few frames of a sequence, the mask box, the features found and lifted, and the
//! extraction time, for the default feature settings and variants (a tuning aid).
//!
//! `cargo run --release -p sixdope-track --example feature_stats -- SEQ [FRAMES...]`

use std::time::Instant;

use sixdope_io::sequence::{OpenOptions, open_sequence};
use sixdope_track::features::{FeatureConfig, FeatureExtractor, mask_crop};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let seq_path = args.get(1).ok_or("usage: feature_stats SEQ [FRAMES...]")?;
    let seq = open_sequence(std::path::Path::new(seq_path), &OpenOptions::default())?;
    let frames: Vec<usize> = if args.len() > 2 {
        args[2..].iter().filter_map(|s| s.parse().ok()).collect()
    } else {
        vec![0, 75, 80]
    };
    let variants = [
        ("default", FeatureConfig::default()),
        (
            "exact blur",
            FeatureConfig {
                fast_blur: false,
                ..Default::default()
            },
        ),
        (
            "3 octaves",
            FeatureConfig {
                max_octaves: 3,
                ..Default::default()
            },
        ),
        (
            "upsampled",
            FeatureConfig {
                upsample_below: 10_000,
                ..Default::default()
            },
        ),
        (
            "never upsampled, contrast 0.01",
            FeatureConfig {
                upsample_below: 0,
                contrast_threshold: 0.01,
                ..Default::default()
            },
        ),
    ];
    let mut ex = FeatureExtractor::new();
    for i in frames {
        let f = seq.frame(i)?;
        let Some(mask) = f.mask.as_ref() else {
            println!("frame {i}: no mask");
            continue;
        };
        println!(
            "frame {i}: mask {} px, crop {:?}",
            mask.count(),
            mask_crop(mask, 8)
        );
        for (name, cfg) in &variants {
            let t = Instant::now();
            let feats = ex.extract(&f.rgb, &f.depth, mask, &f.camera, cfg);
            println!(
                "  {name:28} {:4} lifted ({:4} detected) {:6.1} ms",
                feats.len(),
                ex.last_detected(),
                t.elapsed().as_secs_f64() * 1e3
            );
        }
    }
    Ok(())
}
