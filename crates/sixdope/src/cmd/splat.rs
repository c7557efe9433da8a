//! `sixdope splat render`: renders a Gaussian PLY (2DGS layout) from a camera given as JSON and
//! writes the colour, alpha, depth and normal images as float32 NumPy files plus PNG previews.
//!
//! The camera file is `{"width": W, "height": H, "K": [[fx,0,cx],[0,fy,cy],[0,0,1]],
//! "T_cam_world": [[4x4]]}` with OpenCV intrinsics (pixel `(u, v)` centred at `(u, v)`) and the
//! pose mapping world (PLY) coordinates into the camera frame.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use sixdope_geom::{Image, Mat3, Mat4, PinholeCamera, Se3};
use sixdope_io::gaussian_ply::{GaussianPlyData, read_gaussian_ply};
use sixdope_splat::{Backend, CpuBackend, RenderCamera, RenderOutput, SplatModel};

/// Subcommands of `sixdope splat`.
#[derive(clap::Subcommand)]
pub enum Command {
    /// Render a Gaussian PLY from a camera: writes color.npy (H,W,3), alpha.npy (H,W),
    /// depth.npy (H,W, alpha-blended, metres), normal.npy (H,W,3, camera frame) and PNG previews.
    Render {
        /// Gaussian splats in the 2DGS PLY layout.
        #[arg(long)]
        gaussians: PathBuf,
        /// Camera JSON: {"width", "height", "K" (3x3), "T_cam_world" (4x4)}.
        #[arg(long)]
        camera: PathBuf,
        /// Output folder (created if missing).
        #[arg(long)]
        out: PathBuf,
    },
}

/// Runs a `sixdope splat` subcommand.
pub fn run(cmd: Command) -> anyhow::Result<()> {
    match cmd {
        Command::Render {
            gaussians,
            camera,
            out,
        } => render(&gaussians, &camera, &out),
    }
}

fn render(gaussians: &Path, camera: &Path, out: &Path) -> anyhow::Result<()> {
    let data = read_gaussian_ply(gaussians)?;
    let model = model_from_ply(&data);
    model
        .validate()
        .with_context(|| format!("splats of {}", gaussians.display()))?;
    let cam = read_camera(camera)?;
    let rendered = CpuBackend
        .forward(&model, &cam)
        .with_context(|| format!("rendering {}", gaussians.display()))?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    write_outputs(&rendered.output, out)?;
    let o = &rendered.output;
    let covered = o.alpha.as_slice().iter().filter(|a| **a > 0.5).count();
    println!(
        "rendered {} splats ({} visible) at {}x{}: {covered} pixels with alpha > 0.5; wrote {}",
        model.len(),
        rendered.saved.visible(),
        o.alpha.width(),
        o.alpha.height(),
        out.display()
    );
    Ok(())
}

/// Converts the file's float32 arrays to the rasterizer's model (same parametrisation; a file
/// without `f_rest_*` gives view-independent colours).
pub fn model_from_ply(d: &GaussianPlyData) -> SplatModel {
    let f3 = |v: &[f32; 3]| [v[0] as f64, v[1] as f64, v[2] as f64];
    SplatModel {
        means: d.positions.iter().map(f3).collect(),
        quats: d
            .rotations
            .iter()
            .map(|q| [q[0] as f64, q[1] as f64, q[2] as f64, q[3] as f64])
            .collect(),
        log_scales: d
            .scales
            .iter()
            .map(|s| [s[0] as f64, s[1] as f64])
            .collect(),
        opacity_logits: d.opacity.iter().map(|o| *o as f64).collect(),
        f_dc: d.f_dc.iter().map(f3).collect(),
        f_rest: d.f_rest.iter().map(|f| f.map(f64::from)).collect(),
    }
}

fn matrix<const R: usize, const C: usize>(
    v: &serde_json::Value,
    key: &str,
    path: &Path,
) -> anyhow::Result<[[f64; C]; R]> {
    let Some(m) = v.get(key) else {
        bail!(
            "camera file {}: missing \"{key}\" ({R}x{C} matrix as nested arrays)",
            path.display()
        );
    };
    let rows = m.as_array().filter(|r| r.len() == R).with_context(|| {
        format!(
            "camera file {}: \"{key}\" must have {R} rows",
            path.display()
        )
    })?;
    let mut out = [[0.0; C]; R];
    for (i, row) in rows.iter().enumerate() {
        let row = row.as_array().filter(|r| r.len() == C).with_context(|| {
            format!(
                "camera file {}: row {i} of \"{key}\" must have {C} numbers",
                path.display()
            )
        })?;
        for (j, x) in row.iter().enumerate() {
            out[i][j] = x.as_f64().filter(|x| x.is_finite()).with_context(|| {
                format!(
                    "camera file {}: \"{key}\"[{i}][{j}] is not a finite number",
                    path.display()
                )
            })?;
        }
    }
    Ok(out)
}

/// Reads and validates a camera JSON file.
pub fn read_camera(path: &Path) -> anyhow::Result<RenderCamera> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read camera file {}", path.display()))?;
    let v: serde_json::Value = serde_json::from_str(&text)
        .with_context(|| format!("camera file {} is not valid JSON", path.display()))?;
    let size = |key: &str| -> anyhow::Result<usize> {
        v.get(key)
            .and_then(|x| x.as_u64())
            .filter(|x| *x > 0 && *x <= 1 << 15)
            .map(|x| x as usize)
            .with_context(|| {
                format!(
                    "camera file {}: \"{key}\" must be a positive integer (pixels)",
                    path.display()
                )
            })
    };
    let (w, h) = (size("width")?, size("height")?);
    let k: [[f64; 3]; 3] = matrix(&v, "K", path)?;
    let t: [[f64; 4]; 4] = matrix(&v, "T_cam_world", path)?;
    let km = Mat3::from_fn(|i, j| k[i][j]);
    let intr = PinholeCamera::from_matrix(&km, w, h)
        .with_context(|| format!("camera file {}: bad \"K\"", path.display()))?;
    let pose = Se3::from_matrix(&Mat4::from_fn(|i, j| t[i][j]))
        .with_context(|| format!("camera file {}: bad \"T_cam_world\"", path.display()))?;
    Ok(RenderCamera::new(intr, pose)?)
}

/// Writes a float32 little-endian NumPy `.npy` (format 1.0) file of the given shape.
pub fn write_npy(path: &Path, shape: &[usize], data: &[f32]) -> anyhow::Result<()> {
    if shape.iter().product::<usize>() != data.len() {
        bail!(
            "{}: {} values do not fill shape {shape:?}",
            path.display(),
            data.len()
        );
    }
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_txt = if dims.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {shape_txt}, }}");
    // Magic (6) + version (2) + length (2) + header, padded with spaces and a newline to 64.
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    let mut bytes = Vec::with_capacity(10 + header.len() + data.len() * 4);
    bytes.extend_from_slice(b"\x93NUMPY\x01\x00");
    bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    for v in data {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    std::fs::write(path, bytes).with_context(|| format!("cannot write {}", path.display()))
}

fn to_u8(v: f64) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0).round() as u8
}

fn save_png(path: &Path, w: usize, h: usize, rgb: Vec<u8>) -> anyhow::Result<()> {
    let img = image::RgbImage::from_raw(w as u32, h as u32, rgb)
        .context("preview buffer has the wrong size")?;
    img.save(path)
        .with_context(|| format!("cannot write {}", path.display()))
}

fn write_outputs(o: &RenderOutput, dir: &Path) -> anyhow::Result<()> {
    let (w, h) = o.alpha.size();
    let flat3 = |im: &Image<[f64; 3]>| -> Vec<f32> {
        im.as_slice().iter().flatten().map(|v| *v as f32).collect()
    };
    let flat = |im: &Image<f64>| -> Vec<f32> { im.as_slice().iter().map(|v| *v as f32).collect() };
    write_npy(&dir.join("color.npy"), &[h, w, 3], &flat3(&o.color))?;
    write_npy(&dir.join("alpha.npy"), &[h, w], &flat(&o.alpha))?;
    write_npy(&dir.join("depth.npy"), &[h, w], &flat(&o.depth))?;
    write_npy(&dir.join("normal.npy"), &[h, w, 3], &flat3(&o.normal))?;
    // Previews: colour as is, alpha as grey, expected depth (depth / alpha) normalised to the
    // rendered range (near = bright), normals mapped from [-1, 1] to [0, 255].
    save_png(
        &dir.join("color.png"),
        w,
        h,
        o.color
            .as_slice()
            .iter()
            .flatten()
            .map(|v| to_u8(*v))
            .collect(),
    )?;
    save_png(
        &dir.join("alpha.png"),
        w,
        h,
        o.alpha
            .as_slice()
            .iter()
            .flat_map(|a| [to_u8(*a); 3])
            .collect(),
    )?;
    let exp: Vec<Option<f64>> = o
        .depth
        .as_slice()
        .iter()
        .zip(o.alpha.as_slice())
        .map(|(d, a)| (*a > 0.05).then_some(d / a))
        .collect();
    let (lo, hi) = exp
        .iter()
        .flatten()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), d| {
            (l.min(*d), h.max(*d))
        });
    let span = if hi > lo { hi - lo } else { 1.0 };
    save_png(
        &dir.join("depth.png"),
        w,
        h,
        exp.iter()
            .flat_map(|d| [d.map_or(0, |d| to_u8(1.0 - 0.8 * (d - lo) / span)); 3])
            .collect(),
    )?;
    save_png(
        &dir.join("normal.png"),
        w,
        h,
        o.normal
            .as_slice()
            .iter()
            .flat_map(|n| {
                let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
                if l < 1e-6 {
                    [0, 0, 0]
                } else {
                    [0, 1, 2].map(|k| to_u8(0.5 + 0.5 * n[k] / l))
                }
            })
            .collect(),
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use sixdope_io::gaussian_ply::write_gaussian_ply;
    use sixdope_splat::model::Splat;

    fn scene() -> SplatModel {
        let mut m = SplatModel::new();
        for i in 0..30 {
            let a = i as f64 * 0.7;
            let t = i as f64 / 30.0;
            m.push(Splat {
                mean: [
                    0.05 * t * a.cos(),
                    0.04 * t * a.sin(),
                    0.02 * (i % 3) as f64,
                ],
                quat: [1.0, 0.1 * a.sin(), 0.0, 0.05],
                scales: [0.01, 0.006],
                opacity: 0.8,
                color: [0.9, 0.3, 0.1 + 0.02 * i as f64],
            });
        }
        m
    }

    const CAM: &str = r#"{"width": 64, "height": 48,
        "K": [[60, 0, 31.5], [0, 60, 23.5], [0, 0, 1]],
        "T_cam_world": [[1,0,0,0],[0,1,0,0],[0,0,1,0.4],[0,0,0,1]]}"#;

    #[test]
    fn render_writes_npy_and_png() {
        let dir = tempfile::tempdir().unwrap();
        let ply = dir.path().join("s.ply");
        let mut m = scene();
        m.set_sh_degree(1);
        m.f_rest[3][4] = 0.25;
        write_gaussian_ply(&ply, &sixdope_track::field::export_ply(&m)).unwrap();
        // PLY round trip keeps the model to float32 precision, degree-1 SH included.
        let back = model_from_ply(&read_gaussian_ply(&ply).unwrap());
        assert!((back.means[3][0] - m.means[3][0]).abs() < 1e-7);
        assert_eq!(back.f_rest[3][4], 0.25);
        assert_eq!(back.f_rest[2], [0.0; 9]);
        let cam = dir.path().join("cam.json");
        std::fs::write(&cam, CAM).unwrap();
        let out = dir.path().join("out");
        run(Command::Render {
            gaussians: ply,
            camera: cam,
            out: out.clone(),
        })
        .unwrap();
        let npy = std::fs::read(out.join("color.npy")).unwrap();
        assert_eq!(&npy[..6], b"\x93NUMPY");
        let hlen = u16::from_le_bytes([npy[8], npy[9]]) as usize;
        assert_eq!((10 + hlen) % 64, 0);
        let header = std::str::from_utf8(&npy[10..10 + hlen]).unwrap();
        assert!(header.contains("'shape': (48, 64, 3)"), "{header}");
        assert_eq!(npy.len(), 10 + hlen + 48 * 64 * 3 * 4);
        let alpha = std::fs::read(out.join("alpha.npy")).unwrap();
        let ah = u16::from_le_bytes([alpha[8], alpha[9]]) as usize;
        let vals: Vec<f32> = alpha[10 + ah..]
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        // The centre of the view is covered, the corner is not.
        assert!(vals[24 * 64 + 32] > 0.5 && vals[0] < 1e-6);
        for f in [
            "depth.npy",
            "normal.npy",
            "color.png",
            "alpha.png",
            "depth.png",
            "normal.png",
        ] {
            assert!(out.join(f).exists(), "{f}");
        }
    }

    #[test]
    fn camera_errors_are_clear() {
        let dir = tempfile::tempdir().unwrap();
        let cam = dir.path().join("cam.json");
        std::fs::write(
            &cam,
            r#"{"width": 64, "height": 48, "T_cam_world": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}"#,
        )
        .unwrap();
        let e = format!("{:#}", read_camera(&cam).unwrap_err());
        assert!(e.contains("missing \"K\"") && e.contains("cam.json"), "{e}");
        std::fs::write(&cam, CAM.replace("0.4]", "NaN]")).unwrap();
        assert!(read_camera(&cam).is_err());
        std::fs::write(&cam, CAM.replace("[0, 60, 23.5]", "[0, 60]")).unwrap();
        let e = format!("{:#}", read_camera(&cam).unwrap_err());
        assert!(e.contains("row 1 of \"K\""), "{e}");
        std::fs::write(&cam, CAM.replace("\"width\": 64", "\"width\": 0")).unwrap();
        assert!(format!("{:#}", read_camera(&cam).unwrap_err()).contains("width"));
        assert!(read_camera(&dir.path().join("none.json")).is_err());
        // A PLY with a missing property fails with its name, through the command.
        let ply = dir.path().join("bad.ply");
        std::fs::write(
            &ply,
            "ply\nformat binary_little_endian 1.0\nelement vertex 0\nproperty float x\nend_header\n",
        )
        .unwrap();
        std::fs::write(&cam, CAM).unwrap();
        let e = format!(
            "{:#}",
            run(Command::Render {
                gaussians: ply,
                camera: cam,
                out: dir.path().join("o"),
            })
            .unwrap_err()
        );
        assert!(
            e.contains("bad.ply") && e.contains("missing vertex property `y`"),
            "{e}"
        );
    }
}
