//! Contact sheet of a written sequence: evenly spaced frames, each shown as the colour image with
//! the mask overlaid (green tint, bright outline) next to its depth (near = bright, no reading =
//! dark red), so a person can see at a glance what was made.

use std::path::{Path, PathBuf};

use crate::SynthError;

/// Width of one tile of the sheet, pixels.
const TILE_W: u32 = 256;
/// Frames per row of the sheet.
const PER_ROW: u32 = 3;

fn open(path: &Path) -> Result<image::DynamicImage, SynthError> {
    image::open(path).map_err(|e| SynthError::Image {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

/// Reads up to `max_frames` evenly spaced frames of the sequence in `seq_dir` (YCBInEOAT layout
/// with PNG colour) and writes the sheet to `out` (PNG). Returns `out`.
pub fn write_contact_sheet(
    seq_dir: &Path,
    out: &Path,
    max_frames: usize,
) -> Result<PathBuf, SynthError> {
    let rgbs = sixdope_io::pose::list_files_with_ext(&seq_dir.join("rgb"), &["png", "jpg"])?;
    if rgbs.is_empty() {
        return Err(SynthError::Config(format!(
            "{} has no frames",
            seq_dir.join("rgb").display()
        )));
    }
    let n = rgbs.len();
    let k = max_frames.clamp(1, n);
    let picks: Vec<usize> = (0..k)
        .map(|j| if k == 1 { 0 } else { j * (n - 1) / (k - 1) })
        .collect();
    let first = open(&rgbs[0].1)?;
    let scale = TILE_W as f32 / first.width() as f32;
    let tile_h = ((first.height() as f32 * scale).round() as u32).max(1);
    let rows = (k as u32).div_ceil(PER_ROW);
    let gap = 4;
    let sheet_w = PER_ROW * (2 * TILE_W + gap) + gap;
    let sheet_h = rows * (tile_h + gap) + gap;
    let mut sheet = image::RgbImage::from_pixel(sheet_w, sheet_h, image::Rgb([255, 255, 255]));
    for (slot, &i) in picks.iter().enumerate() {
        let (stem, rgb_path) = &rgbs[i];
        let rgb = open(rgb_path)?.into_rgb8();
        let mask_path = seq_dir.join("masks").join(format!("{stem}.png"));
        let mask = open(&mask_path)?.into_luma8();
        let depth_path = seq_dir.join("depth").join(format!("{stem}.png"));
        let depth = open(&depth_path)?.into_luma16();
        if mask.dimensions() != rgb.dimensions() || depth.dimensions() != rgb.dimensions() {
            return Err(SynthError::Image {
                path: mask_path,
                reason: "mask or depth size differs from the colour image".into(),
            });
        }
        let (w, h) = rgb.dimensions();
        let ox = gap + (slot as u32 % PER_ROW) * (2 * TILE_W + gap);
        let oy = gap + (slot as u32 / PER_ROW) * (tile_h + gap);
        let inside = |x: i64, y: i64| {
            x >= 0
                && y >= 0
                && x < w as i64
                && y < h as i64
                && mask.get_pixel(x as u32, y as u32)[0] > 127
        };
        for ty in 0..tile_h {
            for tx in 0..TILE_W {
                let sx = (((tx as f32 + 0.5) / scale) as u32).min(w - 1);
                let sy = (((ty as f32 + 0.5) / scale) as u32).min(h - 1);
                let (xi, yi) = (sx as i64, sy as i64);
                let m = inside(xi, yi);
                let r = (1.0 / scale).ceil() as i64;
                let edge = m
                    && (!inside(xi - r, yi)
                        || !inside(xi + r, yi)
                        || !inside(xi, yi - r)
                        || !inside(xi, yi + r));
                let c = rgb.get_pixel(sx, sy).0;
                let px = if edge {
                    [40, 255, 40]
                } else if m {
                    [
                        (c[0] as f32 * 0.7) as u8,
                        (c[1] as f32 * 0.7 + 0.3 * 255.0) as u8,
                        (c[2] as f32 * 0.7) as u8,
                    ]
                } else {
                    c
                };
                sheet.put_pixel(ox + tx, oy + ty, image::Rgb(px));
                let d = depth.get_pixel(sx, sy)[0];
                let dp = if d == 0 {
                    [90, 0, 0]
                } else {
                    // 0.3 m -> white, 1.5 m -> black.
                    let t = ((d as f32 / 1000.0 - 0.3) / 1.2).clamp(0.0, 1.0);
                    let v = (255.0 * (1.0 - t)) as u8;
                    [v, v, v]
                };
                sheet.put_pixel(ox + TILE_W + tx, oy + ty, image::Rgb(dp));
            }
        }
    }
    sheet.save(out).map_err(|e| SynthError::Image {
        path: out.to_path_buf(),
        reason: e.to_string(),
    })?;
    Ok(out.to_path_buf())
}
