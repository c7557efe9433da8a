//! Reading and writing the per-frame image files of RGB-D datasets: colour (PNG/JPEG), depth
//! (16-bit PNG in millimetres, or HO3D's colour-encoded depth), masks (8-bit PNG, object where
//! the value is above 127) and the `cam_K.txt` intrinsics file.
//!
//! Every error names the file. Images are decoded from their content (a `.png` that holds a JPEG
//! still reads), so only a truly corrupt or unsupported file fails.

use std::io::Cursor;
use std::path::Path;

use image::{DynamicImage, ImageReader};
use sixdope_geom::{Image, Mat3, PinholeCamera};

use crate::IoError;
use crate::error::read_float_rows;

/// Metres per unit of HO3D's colour-encoded depth: `metres = (R + 256 * G) * HO3D_DEPTH_SCALE`.
pub const HO3D_DEPTH_SCALE: f64 = 0.000_124_986_647_279_001_77;

fn image_err(path: &Path, reason: impl Into<String>) -> IoError {
    IoError::Image {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// Decodes any supported image file (PNG or JPEG, detected from the bytes).
pub fn decode_image(path: &Path) -> Result<DynamicImage, IoError> {
    let bytes = std::fs::read(path).map_err(|e| IoError::os(path, e))?;
    let reader = ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| image_err(path, e.to_string()))?;
    if reader.format().is_none() {
        return Err(image_err(
            path,
            "unknown image format (expected PNG or JPEG)",
        ));
    }
    reader.decode().map_err(|e| image_err(path, e.to_string()))
}

/// Width and height of an image file in pixels, read from its header only (cheap).
pub fn image_size(path: &Path) -> Result<(usize, usize), IoError> {
    if !path.is_file() {
        return Err(IoError::Missing {
            path: path.to_path_buf(),
            hint: String::new(),
        });
    }
    let (w, h) = ImageReader::open(path)
        .map_err(|e| IoError::os(path, e))?
        .with_guessed_format()
        .map_err(|e| image_err(path, e.to_string()))?
        .into_dimensions()
        .map_err(|e| image_err(path, e.to_string()))?;
    Ok((w as usize, h as usize))
}

fn wrap<T>(path: &Path, w: u32, h: u32, data: Vec<T>) -> Result<Image<T>, IoError> {
    Image::from_vec(w as usize, h as usize, data).map_err(|e| image_err(path, e.to_string()))
}

/// Reads a colour image as 8-bit RGB (grey is replicated, alpha dropped, 16-bit scaled down).
pub fn read_rgb(path: &Path) -> Result<Image<[u8; 3]>, IoError> {
    let rgb = decode_image(path)?.into_rgb8();
    let (w, h) = rgb.dimensions();
    let data = rgb
        .into_raw()
        .chunks_exact(3)
        .map(|c| [c[0], c[1], c[2]])
        .collect();
    wrap(path, w, h, data)
}

/// Reads a single-channel 16-bit depth PNG and converts each value `v` to metres as
/// `v * metres_per_unit` (0.001 for millimetres); 0 stays 0 (no reading). An 8-bit or colour
/// image is rejected, because silently reading it would give wrong distances.
pub fn read_depth_u16(path: &Path, metres_per_unit: f32) -> Result<Image<f32>, IoError> {
    let img = decode_image(path)?;
    let (w, h) = (img.width(), img.height());
    let data: Vec<f32> = match img {
        DynamicImage::ImageLuma16(b) => b
            .into_raw()
            .into_iter()
            .map(|v| v as f32 * metres_per_unit)
            .collect(),
        other => {
            return Err(image_err(
                path,
                format!(
                    "expected a single-channel 16-bit depth PNG, found {:?}",
                    other.color()
                ),
            ));
        }
    };
    wrap(path, w, h, data)
}

/// Reads a 16-bit depth PNG in millimetres (YCBInEOAT, YCB-V, `sixdope synth`) as metres.
pub fn read_depth_mm(path: &Path) -> Result<Image<f32>, IoError> {
    read_depth_u16(path, 0.001)
}

/// Reads HO3D's colour-encoded depth: `metres = (R + 256 * G) * HO3D_DEPTH_SCALE` (R, G the
/// 8-bit red and green channels), 0 = no reading.
pub fn read_depth_ho3d(path: &Path) -> Result<Image<f32>, IoError> {
    let img = decode_image(path)?;
    if img.color().channel_count() < 3 {
        return Err(image_err(
            path,
            format!(
                "expected an RGB-encoded HO3D depth image, found {:?}",
                img.color()
            ),
        ));
    }
    let rgb = img.into_rgb8();
    let (w, h) = rgb.dimensions();
    let data = rgb
        .into_raw()
        .chunks_exact(3)
        .map(|c| ((c[0] as f64 + 256.0 * c[1] as f64) * HO3D_DEPTH_SCALE) as f32)
        .collect();
    wrap(path, w, h, data)
}

/// Reads a mask: any image; a pixel is object where its (luma) value is above 127 of 255.
pub fn read_mask(path: &Path) -> Result<Image<bool>, IoError> {
    let l = decode_image(path)?.into_luma8();
    let (w, h) = l.dimensions();
    let data = l.into_raw().into_iter().map(|v| v > 127).collect();
    wrap(path, w, h, data)
}

fn save(
    path: &Path,
    w: usize,
    h: usize,
    bytes: &[u8],
    ty: image::ExtendedColorType,
) -> Result<(), IoError> {
    let (w32, h32) = (
        u32::try_from(w).map_err(|_| image_err(path, "image too wide"))?,
        u32::try_from(h).map_err(|_| image_err(path, "image too tall"))?,
    );
    image::save_buffer_with_format(path, bytes, w32, h32, ty, image::ImageFormat::Png).map_err(
        |e| match e {
            image::ImageError::IoError(io) => IoError::os(path, io),
            other => image_err(path, other.to_string()),
        },
    )
}

/// Writes depth in metres as a 16-bit PNG in millimetres (rounded to the nearest mm); pixels
/// that are 0, negative or not finite are written as 0 (no reading). Depth beyond 65.535 m
/// cannot be stored and is an error.
pub fn write_depth_png_mm(path: &Path, depth: &Image<f32>) -> Result<(), IoError> {
    let mut bytes = Vec::with_capacity(depth.as_slice().len() * 2);
    for &d in depth.as_slice() {
        let mm = if d.is_finite() && d > 0.0 {
            (d * 1000.0).round()
        } else {
            0.0
        };
        if mm > u16::MAX as f32 {
            return Err(image_err(
                path,
                format!("depth {d} m does not fit a 16-bit millimetre PNG (max 65.535 m)"),
            ));
        }
        // PNG stores 16-bit samples big-endian; `image` expects native-endian u16 bytes.
        bytes.extend_from_slice(&(mm as u16).to_ne_bytes());
    }
    save(
        path,
        depth.width(),
        depth.height(),
        &bytes,
        image::ExtendedColorType::L16,
    )
}

/// Writes an 8-bit RGB PNG.
pub fn write_rgb_png(path: &Path, rgb: &Image<[u8; 3]>) -> Result<(), IoError> {
    let bytes: Vec<u8> = rgb.as_slice().iter().flatten().copied().collect();
    save(
        path,
        rgb.width(),
        rgb.height(),
        &bytes,
        image::ExtendedColorType::Rgb8,
    )
}

/// Writes a mask as an 8-bit grey PNG: 255 for object, 0 elsewhere (what [`read_mask`] reads).
pub fn write_mask_png(path: &Path, mask: &Image<bool>) -> Result<(), IoError> {
    let bytes: Vec<u8> = mask
        .as_slice()
        .iter()
        .map(|&b| if b { 255 } else { 0 })
        .collect();
    save(
        path,
        mask.width(),
        mask.height(),
        &bytes,
        image::ExtendedColorType::L8,
    )
}

/// Reads the 3x3 intrinsics matrix of a `cam_K.txt` (nine numbers, usually three rows of three).
pub fn read_cam_k_matrix(path: &Path) -> Result<Mat3, IoError> {
    let rows = read_float_rows(path)?;
    let vals: Vec<f64> = rows.iter().flatten().copied().collect();
    if vals.len() != 9 || (rows.len() == 3 && rows.iter().any(|r| r.len() != 3)) {
        return Err(IoError::malformed(
            path,
            format!(
                "expected a 3x3 intrinsics matrix (9 numbers), found {} numbers in {} rows",
                vals.len(),
                rows.len()
            ),
        ));
    }
    Ok(Mat3::from_row_slice(&vals))
}

/// Reads `cam_K.txt` as a camera for images of `width` x `height` pixels; a matrix that is not
/// a pinhole `[[fx,0,cx],[0,fy,cy],[0,0,1]]` with positive focal lengths is an error naming the
/// file.
pub fn read_cam_k(path: &Path, width: usize, height: usize) -> Result<PinholeCamera, IoError> {
    let k = read_cam_k_matrix(path)?;
    PinholeCamera::from_matrix(&k, width, height)
        .map_err(|e| IoError::malformed(path, e.to_string()))
}

/// Writes `cam_K.txt`: the 3x3 matrix `K`, three rows, full precision (the image size is not
/// stored; readers take it from the images).
pub fn write_cam_k(path: &Path, camera: &PinholeCamera) -> Result<(), IoError> {
    let k = camera.matrix();
    let mut text = String::new();
    for r in 0..3 {
        let row: Vec<String> = (0..3).map(|c| format!("{:.18e}", k[(r, c)])).collect();
        text.push_str(&row.join(" "));
        text.push('\n');
    }
    std::fs::write(path, text).map_err(|e| IoError::os(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_rgb_mask_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let depth = Image::from_fn(7, 5, |x, y| {
            if x == 0 {
                0.0
            } else if x == 1 {
                f32::NAN
            } else {
                0.2 + 0.1234 * x as f32 + 0.01 * y as f32
            }
        });
        let p = dir.path().join("d.png");
        write_depth_png_mm(&p, &depth).unwrap();
        let back = read_depth_mm(&p).unwrap();
        assert_eq!(back.size(), (7, 5));
        for (a, b) in depth.as_slice().iter().zip(back.as_slice()) {
            if a.is_finite() && *a > 0.0 {
                assert!((a - b).abs() <= 0.0005 + 1e-6, "{a} vs {b}");
                assert!(((a * 1000.0).round() - b * 1000.0).abs() < 1e-3);
            } else {
                assert_eq!(*b, 0.0);
            }
        }
        let far = Image::filled(2, 2, 70.0f32);
        assert!(
            write_depth_png_mm(&p, &far)
                .unwrap_err()
                .to_string()
                .contains("d.png")
        );

        let rgb = Image::from_fn(6, 4, |x, y| [x as u8 * 40, y as u8 * 60, 7]);
        let pr = dir.path().join("c.png");
        write_rgb_png(&pr, &rgb).unwrap();
        assert_eq!(read_rgb(&pr).unwrap(), rgb);
        // An rgb png is not a depth image.
        assert!(
            read_depth_mm(&pr)
                .unwrap_err()
                .to_string()
                .contains("16-bit")
        );

        let mask = Image::from_fn(6, 4, |x, y| (x + y) % 3 == 0);
        let pm = dir.path().join("m.png");
        write_mask_png(&pm, &mask).unwrap();
        assert_eq!(read_mask(&pm).unwrap(), mask);
        assert_eq!(image_size(&pm).unwrap(), (6, 4));
    }

    #[test]
    fn ho3d_depth_decoding() {
        let dir = tempfile::tempdir().unwrap();
        // R + 256 G = 300 + ... ; pick R=44, G=1 -> 300 units.
        let rgb = Image::from_fn(3, 2, |x, _| [44 + x as u8, 1, 200]);
        let p = dir.path().join("h.png");
        write_rgb_png(&p, &rgb).unwrap();
        let d = read_depth_ho3d(&p).unwrap();
        for x in 0..3 {
            let want = (300 + x) as f32 * 0.000_124_986_65;
            assert!((d[(x, 1)] - want).abs() < 1e-7);
        }
    }

    #[test]
    fn cam_k_round_trip_and_errors() {
        let dir = tempfile::tempdir().unwrap();
        let cam = PinholeCamera::new(319.582, 417.1187, 320.215, 244.349, 640, 480).unwrap();
        let p = dir.path().join("cam_K.txt");
        write_cam_k(&p, &cam).unwrap();
        assert_eq!(read_cam_k(&p, 640, 480).unwrap(), cam);
        std::fs::write(&p, "1 0 2\n0 1 3\n").unwrap();
        let e = read_cam_k(&p, 10, 10).unwrap_err().to_string();
        assert!(e.contains("cam_K.txt") && e.contains("3x3"), "{e}");
        std::fs::write(&p, "1 0 2\n0 1 3\n0 0 q\n").unwrap();
        let e = read_cam_k(&p, 10, 10).unwrap_err().to_string();
        assert!(e.contains("cam_K.txt") && e.contains("not a number"), "{e}");
        std::fs::write(&p, "-1 0 2\n0 1 3\n0 0 1\n").unwrap();
        let e = read_cam_k(&p, 10, 10).unwrap_err().to_string();
        assert!(e.contains("cam_K.txt"), "{e}");
    }

    #[test]
    fn corrupt_and_missing_images_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("broken.png");
        let mut bytes = b"\x89PNG\r\n\x1a\n".to_vec();
        bytes.extend_from_slice(&[0u8; 40]);
        std::fs::write(&p, &bytes).unwrap();
        let e = read_rgb(&p).unwrap_err();
        assert!(matches!(e, IoError::Image { .. }), "{e:?}");
        assert!(e.to_string().contains("broken.png"), "{e}");
        std::fs::write(&p, b"hello").unwrap();
        assert!(
            read_mask(&p)
                .unwrap_err()
                .to_string()
                .contains("broken.png")
        );
        let e = read_rgb(&dir.path().join("none.jpg"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("none.jpg") && e.contains("does not exist"),
            "{e}"
        );
    }
}
