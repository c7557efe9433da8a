//! RealSense-like sensor model applied to a clean render: axial depth noise growing with `z^2`
//! (half per-pixel, half spatially correlated as in stereo matching), quantization to
//! millimetres, dropout at grazing angles and depth edges, random holes, a range limit, and
//! colour noise with a small per-frame gain jitter. All noise is a hash of
//! `(seed, frame, pixel)`, so a frame is the same whatever the thread schedule.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use sixdope_geom::{Image, PinholeCamera};

use crate::raster::RenderOutput;
use crate::rng::{gauss, gauss_table, hash3, mix64, unit};

/// How much sensor noise to add.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NoiseLevel {
    /// Exact depth (not even quantized in memory) and colour rounded to 8 bits: for analytic
    /// tests.
    None,
    /// A clean sensor: small depth noise, mm quantization, dropout only at very grazing angles.
    Low,
    /// RealSense D4xx-like: `sigma_z = 2.5 mm * (z / 1 m)^2`, edge and grazing dropout, holes.
    #[default]
    Realsense,
}

impl std::str::FromStr for NoiseLevel {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "none" | "off" => Ok(Self::None),
            "low" => Ok(Self::Low),
            "realsense" | "rs" => Ok(Self::Realsense),
            o => Err(format!(
                "unknown noise level `{o}` (expected none, low or realsense)"
            )),
        }
    }
}

impl std::fmt::Display for NoiseLevel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::None => "none",
            Self::Low => "low",
            Self::Realsense => "realsense",
        })
    }
}

/// The parameters of the sensor model (see [`SensorModel::for_level`]).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SensorModel {
    /// Axial depth noise `sigma_z = k z^2`: `k` in 1/m.
    pub depth_sigma_k: f32,
    /// Fraction of the depth noise variance that is spatially correlated.
    pub correlated_fraction: f32,
    /// Correlation length of the correlated part, pixels.
    pub correlation_px: f32,
    /// Round depth to whole millimetres.
    pub quantize_mm: bool,
    /// Dropout starts when the angle between the surface normal and the view ray exceeds this
    /// (degrees)...
    pub grazing_start_deg: f32,
    /// ...and is certain beyond this angle (degrees).
    pub grazing_full_deg: f32,
    /// Depth jump that makes a depth edge, metres.
    pub edge_jump: f32,
    /// Dropout probability of the far side of a depth edge (stereo shadow), within 2 pixels.
    pub edge_dropout_far: f32,
    /// Dropout probability of the near side of a depth edge.
    pub edge_dropout_near: f32,
    /// Mean number of random holes per frame.
    pub holes_per_frame: f32,
    /// Largest hole radius, pixels (at 640 px width; scaled with the image width).
    pub hole_radius_px: f32,
    /// Depth beyond this is no reading, metres.
    pub max_range: f32,
    /// Colour noise standard deviation, 8-bit levels.
    pub color_sigma: f32,
    /// Standard deviation of the per-frame colour gain (1 = none).
    pub gain_sigma: f32,
}

impl SensorModel {
    /// The model of a noise level.
    pub fn for_level(level: NoiseLevel) -> Self {
        let none = Self {
            depth_sigma_k: 0.0,
            correlated_fraction: 0.0,
            correlation_px: 8.0,
            quantize_mm: false,
            grazing_start_deg: 90.0,
            grazing_full_deg: 90.0,
            edge_jump: 0.02,
            edge_dropout_far: 0.0,
            edge_dropout_near: 0.0,
            holes_per_frame: 0.0,
            hole_radius_px: 0.0,
            max_range: 1000.0,
            color_sigma: 0.0,
            gain_sigma: 0.0,
        };
        match level {
            NoiseLevel::None => none,
            NoiseLevel::Low => Self {
                depth_sigma_k: 0.001,
                correlated_fraction: 0.5,
                quantize_mm: true,
                grazing_start_deg: 82.0,
                grazing_full_deg: 88.0,
                max_range: 4.0,
                color_sigma: 1.0,
                ..none
            },
            NoiseLevel::Realsense => Self {
                depth_sigma_k: 0.0025,
                correlated_fraction: 0.5,
                quantize_mm: true,
                grazing_start_deg: 70.0,
                grazing_full_deg: 84.0,
                edge_dropout_far: 0.6,
                edge_dropout_near: 0.15,
                holes_per_frame: 6.0,
                hole_radius_px: 9.0,
                max_range: 2.0,
                color_sigma: 2.5,
                gain_sigma: 0.015,
                ..none
            },
        }
    }
}

/// A random elliptical hole.
struct Hole {
    cx: f32,
    cy: f32,
    rx: f32,
    ry: f32,
}

/// Applies the sensor model to a clean render: returns the 8-bit colour and the sensor depth
/// (metres, 0 = no reading).
pub fn apply(
    model: &SensorModel,
    camera: &PinholeCamera,
    clean: &RenderOutput,
    seed: u64,
    frame: u64,
) -> (Image<[u8; 3]>, Image<f32>) {
    let (w, h) = clean.depth.size();
    let fseed = hash3(seed, frame, 0x005E_450A);
    let mut rng = ChaCha8Rng::seed_from_u64(fseed);
    let gain = 1.0 + model.gain_sigma * gauss(rng.random());
    let nholes = {
        let m = model.holes_per_frame.max(0.0);
        let base = m.floor();
        base as usize + (rng.random::<f32>() < m - base) as usize
    };
    let rmax = model.hole_radius_px * w as f32 / 640.0;
    let holes: Vec<Hole> = (0..nholes)
        .map(|_| Hole {
            cx: rng.random::<f32>() * w as f32,
            cy: rng.random::<f32>() * h as f32,
            rx: rmax * (0.3 + 0.7 * rng.random::<f32>()),
            ry: rmax * (0.3 + 0.7 * rng.random::<f32>()),
        })
        .collect();
    let cos_start = model.grazing_start_deg.to_radians().cos();
    let cos_full = model.grazing_full_deg.to_radians().cos();
    let sd_iid = (1.0 - model.correlated_fraction).max(0.0).sqrt();
    let sd_cor = model.correlated_fraction.max(0.0).sqrt();
    let cell = model.correlation_px.max(1.0);
    let inv_cell = 1.0 / cell;
    // The correlated noise lives on a lattice of `cell` pixels, bilinearly interpolated; its
    // variance at a pixel is between 1/4 and 1, so scale by 1.5 to bring the mean near 1.
    let gw = (w as f32 / cell).ceil() as usize + 2;
    let gh = (h as f32 / cell).ceil() as usize + 2;
    let lattice: Vec<f32> = (0..gw * gh)
        .map(|k| 1.5 * gauss(hash3(fseed, 0xC0FF, k as u64)))
        .collect();
    let ray_x: Vec<f32> = (0..w)
        .map(|x| ((x as f64 - camera.cx) / camera.fx) as f32)
        .collect();
    let lut = gauss_table();
    let cdepth = clean.depth.as_slice();
    let ccolor = clean.color.as_slice();
    let cnorm = clean.normals.as_slice();
    let colour_noise = model.color_sigma > 0.0;
    let edges = model.edge_dropout_far > 0.0 || model.edge_dropout_near > 0.0;
    let grazing = model.grazing_start_deg < 90.0;
    let mut rgb = vec![[0u8; 3]; w * h];
    let mut depth = vec![0.0f32; w * h];
    rgb.par_chunks_mut(w)
        .zip(depth.par_chunks_mut(w))
        .enumerate()
        .for_each(|(y, (crow, drow))| {
            let row_holes: Vec<&Hole> = holes
                .iter()
                .filter(|hl| (y as f32 - hl.cy).abs() <= hl.ry)
                .collect();
            let gy = y as f32 * inv_cell;
            let gy0 = gy as usize;
            let ty = gy - gy0 as f32;
            let ray_y = ((y as f64 - camera.cy) / camera.fy) as f32;
            // One 64-bit hash per pixel: four 12-bit indices into the normal quantile table
            // (three colour channels, the per-pixel depth noise) and 16 bits of uniform. Tight
            // separate loops (hashes, colour, depth) pipeline far better than one fused loop.
            let row0 = y * w;
            let hs: Vec<u64> = (0..w)
                .map(|x| mix64(fseed ^ ((row0 + x) as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)))
                .collect();
            let crow_in = &ccolor[row0..row0 + w];
            if colour_noise {
                let sg = model.color_sigma;
                for ((o, c), &h1) in crow.iter_mut().zip(crow_in).zip(&hs) {
                    let n0 = lut[(h1 & 4095) as usize];
                    let n1 = lut[((h1 >> 12) & 4095) as usize];
                    let n2 = lut[((h1 >> 24) & 4095) as usize];
                    *o = [
                        ((c[0] * gain + sg * n0).clamp(0.0, 255.0) + 0.5) as u8,
                        ((c[1] * gain + sg * n1).clamp(0.0, 255.0) + 0.5) as u8,
                        ((c[2] * gain + sg * n2).clamp(0.0, 255.0) + 0.5) as u8,
                    ];
                }
            } else {
                for (o, c) in crow.iter_mut().zip(crow_in) {
                    *o = c.map(|v| ((v * gain).clamp(0.0, 255.0) + 0.5) as u8);
                }
            }
            for x in 0..w {
                let k = row0 + x;
                let h1 = hs[x];
                // Depth.
                let z = cdepth[k];
                if z <= 0.0 {
                    continue;
                }
                // Holes.
                if row_holes.iter().any(|hl| {
                    ((x as f32 - hl.cx) / hl.rx).powi(2) + ((y as f32 - hl.cy) / hl.ry).powi(2)
                        <= 1.0
                }) {
                    continue;
                }
                // Grazing angle.
                if grazing {
                    let n = cnorm[k];
                    let r = [ray_x[x], ray_y, 1.0];
                    let rl2 = r[0] * r[0] + r[1] * r[1] + 1.0;
                    let d = n[0] * r[0] + n[1] * r[1] + n[2];
                    // cos^2 of the angle, compared without a square root or division.
                    if d * d < cos_start * cos_start * rl2 {
                        let cosang = (d * d / rl2).sqrt();
                        let p = ((cos_start - cosang) / (cos_start - cos_full).max(1e-6)).min(1.0);
                        if (h1 >> 48) as f32 * (1.0 / 65_536.0) < p {
                            continue;
                        }
                    }
                }
                // Depth edges: compare with pixels up to 2 away along the row, 1 along the column.
                if edges {
                    let mut nearer = false;
                    let mut farther = false;
                    let mut look = |kk: usize| {
                        let zn = cdepth[kk];
                        let zn = if zn <= 0.0 { f32::INFINITY } else { zn };
                        nearer |= zn < z - model.edge_jump;
                        farther |= zn > z + model.edge_jump;
                    };
                    for d in [-2isize, -1, 1, 2] {
                        let xx = x as isize + d;
                        if xx >= 0 && xx < w as isize {
                            look(k - x + xx as usize);
                        }
                    }
                    if y > 0 {
                        look(k - w);
                    }
                    if y + 1 < h {
                        look(k + w);
                    }
                    let u2 = if nearer || farther {
                        unit(mix64(h1))
                    } else {
                        1.0
                    };
                    if (nearer && u2 < model.edge_dropout_far)
                        || (farther && u2 < model.edge_dropout_near)
                    {
                        continue;
                    }
                }
                let mut zn = z;
                if model.depth_sigma_k > 0.0 {
                    let sigma = model.depth_sigma_k * z * z;
                    let g_iid = lut[((h1 >> 36) & 4095) as usize];
                    let gx = x as f32 * inv_cell;
                    let gx0 = gx as usize;
                    let tx = gx - gx0 as f32;
                    let i00 = gy0 * gw + gx0;
                    let (g00, g10) = (lattice[i00], lattice[i00 + 1]);
                    let (g01, g11) = (lattice[i00 + gw], lattice[i00 + gw + 1]);
                    let top = g00 + (g10 - g00) * tx;
                    let bot = g01 + (g11 - g01) * tx;
                    let g_cor = top + (bot - top) * ty;
                    zn += sigma * (sd_iid * g_iid + sd_cor * g_cor);
                }
                if model.quantize_mm {
                    // Round half up (zn > 0 here, and a cast is much faster than f32::round).
                    zn = ((zn * 1000.0 + 0.5) as i32) as f32 * 0.001;
                }
                if zn > 0.0 && zn <= model.max_range {
                    drow[x] = zn;
                }
            }
        });
    (
        Image::from_vec(w, h, rgb).expect("buffer sized to the render"),
        Image::from_vec(w, h, depth).expect("buffer sized to the render"),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat(z: f32) -> (PinholeCamera, RenderOutput) {
        let c = PinholeCamera::new(600.0, 600.0, 319.5, 239.5, 640, 480).unwrap();
        let out = RenderOutput {
            color: Image::filled(640, 480, [100.0, 150.0, 200.0]),
            depth: Image::filled(640, 480, z),
            ids: Image::filled(640, 480, 1),
            normals: Image::filled(640, 480, [0.0, 0.0, -1.0]),
        };
        (c, out)
    }

    #[test]
    fn depth_noise_grows_with_z_squared_and_is_deterministic() {
        let m = SensorModel::for_level(NoiseLevel::Realsense);
        let mut sds = Vec::new();
        for z in [0.5f32, 1.0] {
            let (c, out) = flat(z);
            let (rgb, d) = apply(&m, &c, &out, 3, 7);
            let v: Vec<f64> = d
                .as_slice()
                .iter()
                .filter(|&&x| x > 0.0)
                .map(|&x| x as f64)
                .collect();
            let valid = v.len() as f64 / (640.0 * 480.0);
            assert!(valid > 0.9 && valid < 1.0, "holes only: {valid}");
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            let sd = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len() as f64).sqrt();
            assert!((mean - z as f64).abs() < 2e-4, "{mean}");
            // Quantized to whole millimetres.
            assert!(
                v.iter()
                    .all(|x| ((x * 1000.0) - (x * 1000.0).round()).abs() < 1e-3)
            );
            sds.push(sd);
            let (rgb2, d2) = apply(&m, &c, &out, 3, 7);
            assert_eq!(
                (rgb.as_slice(), d.as_slice()),
                (rgb2.as_slice(), d2.as_slice())
            );
            let (_, d3) = apply(&m, &c, &out, 3, 8);
            assert_ne!(d.as_slice(), d3.as_slice());
        }
        // sigma(1 m) / sigma(0.5 m) = 4 for z^2 noise (quantization adds a little at 0.5 m).
        let ratio = sds[1] / sds[0];
        assert!(ratio > 2.8 && ratio < 4.5, "{sds:?}");
        assert!((sds[1] - 0.0025).abs() < 0.0008, "{sds:?}");
    }

    #[test]
    fn grazing_surfaces_and_edges_drop_out() {
        let m = SensorModel::for_level(NoiseLevel::Realsense);
        let (c, mut out) = flat(0.6);
        // Left half seen at 85 degrees: dropped; a step edge at column 400.
        let g = 85f32.to_radians();
        for y in 0..480 {
            for x in 0..640 {
                if x < 320 {
                    // Exactly 85 degrees from this pixel's view ray.
                    let r = nalgebra::Vector3::new(
                        (x as f32 - 319.5) / 600.0,
                        (y as f32 - 239.5) / 600.0,
                        1.0,
                    )
                    .normalize();
                    let p = r.cross(&nalgebra::Vector3::y()).normalize();
                    let n = -r * g.cos() + p * g.sin();
                    out.normals[(x, y)] = [n.x, n.y, n.z];
                }
                if x >= 400 {
                    out.depth[(x, y)] = 0.9;
                }
            }
        }
        let (_, d) = apply(&m, &c, &out, 1, 0);
        let frac = |x0: usize, x1: usize| {
            let mut n = 0;
            for y in 0..480 {
                for x in x0..x1 {
                    n += (d[(x, y)] > 0.0) as usize;
                }
            }
            n as f64 / ((x1 - x0) * 480) as f64
        };
        assert!(frac(100, 200) < 0.02, "{}", frac(100, 200));
        assert!(frac(330, 390) > 0.9);
        // The far side of the step (columns 400, 401) is mostly shadowed.
        assert!(frac(400, 402) < 0.6, "{}", frac(400, 402));
        let none = SensorModel::for_level(NoiseLevel::None);
        let (_, d) = apply(&none, &c, &out, 1, 0);
        assert_eq!(d.as_slice(), out.depth.as_slice());
    }
}
