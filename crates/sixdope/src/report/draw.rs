//! Raster helpers of the report: mask tint, pose axes, downscaling, PNG and base64 encoding.

use base64::Engine as _;
use image::ImageEncoder as _;
use sixdope_geom::{Image, ObjectInCamera, Vec3};
use sixdope_io::Frame;

/// Base64 (standard alphabet, padded) of bytes, for `data:` URLs.
pub fn base64(bytes: &[u8]) -> String {
    base64::engine::general_purpose::STANDARD.encode(bytes)
}

fn line(img: &mut Image<[u8; 3]>, a: [f64; 2], b: [f64; 2], color: [u8; 3]) {
    let steps = ((b[0] - a[0]).abs().max((b[1] - a[1]).abs()).ceil() as usize).clamp(1, 4096);
    for s in 0..=steps {
        let t = s as f64 / steps as f64;
        let x = a[0] + (b[0] - a[0]) * t;
        let y = a[1] + (b[1] - a[1]) * t;
        for (dx, dy) in [(0i64, 0i64), (1, 0), (0, 1), (1, 1)] {
            let (px, py) = (x.round() as i64 + dx, y.round() as i64 + dy);
            if px >= 0
                && py >= 0
                && let Some(p) = img.get_mut(px as usize, py as usize)
            {
                *p = color;
            }
        }
    }
}

/// The frame's colour image with the mask tinted green and the pose's axes drawn, downscaled by
/// an integer `factor`, as PNG bytes.
pub fn overlay_png(
    frame: &Frame,
    pose: Option<&ObjectInCamera>,
    axis_length_m: f64,
    factor: usize,
) -> anyhow::Result<Vec<u8>> {
    let mut img = frame.rgb.clone();
    if let Some(mask) = &frame.mask {
        for (p, &m) in img.as_mut_slice().iter_mut().zip(mask.as_slice()) {
            if m {
                p[0] = (p[0] as u16 * 6 / 10) as u8;
                p[1] = (p[1] as u16 * 6 / 10 + 100) as u8;
                p[2] = (p[2] as u16 * 6 / 10) as u8;
            }
        }
    }
    if let Some(pose) = pose {
        let cam = &frame.camera;
        let o = pose.transform_point(&Vec3::zeros());
        if let Some(o2) = cam.project(&o) {
            for (axis, color) in [
                (Vec3::x(), [230, 30, 30]),
                (Vec3::y(), [30, 230, 30]),
                (Vec3::z(), [40, 80, 255]),
            ] {
                let e = pose.transform_point(&(axis * axis_length_m));
                if let Some(e2) = cam.project(&e) {
                    // Three pixels wide (one per thumbnail pixel after 2x downscaling).
                    let w = factor.max(1) as f64;
                    for (dx, dy) in [(0.0, 0.0), (w, 0.0), (-w, 0.0), (0.0, w), (0.0, -w)] {
                        let sh = |p: [f64; 2]| [p[0] + dx * 0.5, p[1] + dy * 0.5];
                        line(&mut img, sh(o2), sh(e2), color);
                    }
                }
            }
        }
    }
    let f = factor.max(1);
    let (w, h) = ((img.width() / f).max(1), (img.height() / f).max(1));
    let mut buf = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        for x in 0..w {
            let mut acc = [0u32; 3];
            let mut n = 0u32;
            for yy in y * f..((y + 1) * f).min(img.height()) {
                for xx in x * f..((x + 1) * f).min(img.width()) {
                    let p = img[(xx, yy)];
                    for c in 0..3 {
                        acc[c] += p[c] as u32;
                    }
                    n += 1;
                }
            }
            for a in acc {
                buf.push((a / n.max(1)) as u8);
            }
        }
    }
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png).write_image(
        &buf,
        w as u32,
        h as u32,
        image::ExtendedColorType::Rgb8,
    )?;
    Ok(png)
}

/// An RGB image as PNG bytes.
pub fn png(img: &Image<[u8; 3]>) -> anyhow::Result<Vec<u8>> {
    let buf: Vec<u8> = img.as_slice().iter().flatten().copied().collect();
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out).write_image(
        &buf,
        img.width() as u32,
        img.height() as u32,
        image::ExtendedColorType::Rgb8,
    )?;
    Ok(out)
}
