//! One frame prepared for tracking: the object's features lifted to 3D, and its masked depth
//! downsampled into a vertex map and a normal map (camera frame) plus a sparse set of dense
//! sample points, which the pose graph uses for point-to-plane residuals.

use sixdope_geom::{
    Image, PinholeCamera, Vec3,
    cloud::{normal_map, valid_depth},
};

use crate::features::{FeatureConfig, FeatureExtractor, Features, mask_crop};

/// Settings of the dense (depth) part of an observation.
#[derive(Debug, Clone, Copy)]
pub struct DenseConfig {
    /// Largest depth subsampling factor (4 turns 640x480 into 160x120); smaller objects get a
    /// smaller one, down to 1, so that about `target_points` pixels remain.
    pub stride: usize,
    /// Wanted number of object pixels in the downsampled maps.
    pub target_points: usize,
    /// Mask erosion radius, pixels of the full image: samples this close to the mask's border are
    /// dropped (depth there often belongs to the background).
    pub erode: usize,
    /// Masked depths farther than this from the masked median depth are dropped, metres.
    pub max_from_median: f32,
    /// Most dense sample points kept per frame.
    pub max_samples: usize,
    /// Largest depth jump between neighbouring downsampled pixels still treated as one surface
    /// when estimating normals, metres.
    pub normal_max_jump: f64,
}

impl Default for DenseConfig {
    fn default() -> Self {
        Self {
            stride: 4,
            target_points: 2500,
            erode: 5,
            max_from_median: 0.25,
            max_samples: 500,
            normal_max_jump: 0.03,
        }
    }
}

/// A frame ready for matching and pose-graph residuals. All geometry is in its camera's frame.
#[derive(Debug, Clone)]
pub struct Observation {
    /// Frame index in the input sequence.
    pub index: usize,
    /// Intrinsics of the full image.
    pub camera: PinholeCamera,
    /// Features on the object.
    pub features: Features,
    /// Intrinsics of the downsampled maps, which cover the mask's padded bounding box: map pixel
    /// `(x, y)` is full pixel `(x0 + x * s, y0 + y * s)` for the box corner `(x0, y0)` and
    /// stride `s`.
    pub ds_camera: PinholeCamera,
    /// Downsampled masked vertex map, metres (`None` off the object or without depth).
    pub vertices: Image<Option<Vec3>>,
    /// Unit normals of `vertices`, oriented towards the camera.
    pub normals: Image<Option<Vec3>>,
    /// Dense sample points (subset of `vertices` with normals).
    pub samples: Vec<Vec3>,
    /// Normals of `samples`.
    pub sample_normals: Vec<Vec3>,
    /// Number of mask pixels in the full image.
    pub mask_pixels: usize,
    /// Number of object pixels with valid depth and normal (estimated from the downsampled maps:
    /// their count times the stride squared), before subsampling to `samples`.
    pub valid_points: usize,
}

/// Camera of an image subsampled by taking every `s`-th pixel from pixel 0.
pub fn subsampled_camera(cam: &PinholeCamera, s: usize) -> PinholeCamera {
    let sf = s.max(1) as f64;
    PinholeCamera {
        fx: cam.fx / sf,
        fy: cam.fy / sf,
        cx: cam.cx / sf,
        cy: cam.cy / sf,
        width: cam.width.div_ceil(s.max(1)),
        height: cam.height.div_ceil(s.max(1)),
    }
}

fn median(v: &mut [f32]) -> Option<f32> {
    if v.is_empty() {
        return None;
    }
    let m = v.len() / 2;
    v.select_nth_unstable_by(m, |a, b| a.total_cmp(b));
    Some(v[m])
}

impl Observation {
    /// Prepares a frame. `mask` must have the image's size (a wrong size counts as empty). Never
    /// fails: an empty mask or no depth simply gives an observation with no points, which the
    /// tracker reports as lost.
    #[allow(clippy::too_many_arguments)]
    pub fn build(
        index: usize,
        rgb: &Image<[u8; 3]>,
        depth: &Image<f32>,
        mask: &Image<bool>,
        camera: &PinholeCamera,
        extractor: &mut FeatureExtractor,
        fcfg: &FeatureConfig,
        dcfg: &DenseConfig,
    ) -> Self {
        let sizes_ok = rgb.size() == depth.size() && mask.size() == depth.size();
        let mask_pixels = if sizes_ok { mask.count() } else { 0 };
        // Maps cover the mask's box only, subsampled so that about `target_points` remain.
        let rect = if sizes_ok {
            mask_crop(mask, 2 * dcfg.stride.max(1))
        } else {
            None
        };
        let s = ((mask_pixels as f64 / dcfg.target_points.max(1) as f64)
            .sqrt()
            .floor() as usize)
            .clamp(1, dcfg.stride.max(1));
        let (x0, y0, cw, ch) = rect.map_or((0, 0, 1, 1), |r| (r.x0, r.y0, r.width(), r.height()));
        let ds_camera = subsampled_camera(&camera.crop(x0, y0, cw, ch), s);
        let (dw, dh) = (ds_camera.width, ds_camera.height);
        let mut vertices: Image<Option<Vec3>> = Image::filled(dw, dh, None);
        let mut features = Features::default();
        if mask_pixels > 0 {
            let (w, h) = depth.size();
            let e = dcfg.erode;
            let inside = |x: usize, y: usize| -> bool {
                if x < e || y < e || x + e >= w || y + e >= h {
                    return false;
                }
                mask[(x, y)] && mask[(x - e, y)] && mask[(x + e, y)] && mask[(x, y - e)] && {
                    mask[(x, y + e)]
                }
            };
            let full = |xd: usize, yd: usize| (x0 + xd * s, y0 + yd * s);
            let mut zs = Vec::new();
            for yd in 0..dh {
                for xd in 0..dw {
                    let (x, y) = full(xd, yd);
                    if x < w && y < h && inside(x, y) && valid_depth(depth[(x, y)]) {
                        zs.push(depth[(x, y)]);
                    }
                }
            }
            if let Some(med) = median(&mut zs) {
                for yd in 0..dh {
                    for xd in 0..dw {
                        let (x, y) = full(xd, yd);
                        if x >= w || y >= h || !inside(x, y) {
                            continue;
                        }
                        let z = depth[(x, y)];
                        if valid_depth(z) && (z - med).abs() <= dcfg.max_from_median {
                            vertices[(xd, yd)] =
                                Some(ds_camera.unproject(xd as f64, yd as f64, z as f64));
                        }
                    }
                }
                features = extractor.extract(rgb, depth, mask, camera, fcfg);
                // Features far from the object's depth are background leaking through the mask.
                let keep: Vec<bool> = features
                    .points
                    .iter()
                    .map(|p| (p.z as f32 - med).abs() <= dcfg.max_from_median)
                    .collect();
                if keep.iter().any(|k| !k) {
                    features = filter_features(&features, &keep);
                }
            }
        }
        let normals = normal_map(&vertices, dcfg.normal_max_jump * s as f64);
        let mut all = Vec::new();
        for (v, n) in vertices.as_slice().iter().zip(normals.as_slice()) {
            if let (Some(v), Some(n)) = (v, n) {
                all.push((*v, *n));
            }
        }
        let valid_points = all.len() * s * s;
        let step = all.len().div_ceil(dcfg.max_samples.max(1)).max(1);
        let (samples, sample_normals) = all.into_iter().step_by(step).unzip();
        Self {
            index,
            camera: *camera,
            features,
            ds_camera,
            vertices,
            normals,
            samples,
            sample_normals,
            mask_pixels,
            valid_points,
        }
    }

    /// Vertex and normal (camera frame) at downsampled pixel coordinates, when both exist.
    pub fn surface_at(&self, uv: [f64; 2]) -> Option<(Vec3, Vec3)> {
        let (x, y) = (uv[0].round(), uv[1].round());
        if x < 0.0 || y < 0.0 {
            return None;
        }
        let (x, y) = (x as usize, y as usize);
        let v = self.vertices.get(x, y).copied().flatten()?;
        let n = self.normals.get(x, y).copied().flatten()?;
        Some((v, n))
    }
}

fn filter_features(f: &Features, keep: &[bool]) -> Features {
    let mut out = Features::default();
    let d = kornia_imgproc::features::DESCR_LEN;
    for (i, &k) in keep.iter().enumerate() {
        if k {
            out.pixels.push(f.pixels[i]);
            out.points.push(f.points[i]);
            out.normals.push(f.normals[i]);
            out.descriptors
                .extend_from_slice(&f.descriptors[i * d..(i + 1) * d]);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plane_observation_has_plane_samples_and_empty_inputs_give_none() {
        let cam = PinholeCamera::new(500.0, 500.0, 160.0, 120.0, 320, 240).expect("valid");
        let depth = Image::filled(320, 240, 0.5f32);
        let rgb = Image::filled(320, 240, [100u8, 100, 100]);
        let mask = Image::from_fn(320, 240, |x, y| {
            (100..220).contains(&x) && (60..180).contains(&y)
        });
        let mut ex = FeatureExtractor::new();
        let o = Observation::build(
            0,
            &rgb,
            &depth,
            &mask,
            &cam,
            &mut ex,
            &FeatureConfig::default(),
            &DenseConfig::default(),
        );
        assert!(o.valid_points > 500);
        assert!(o.samples.len() <= 500 && o.samples.len() > 200);
        for (p, n) in o.samples.iter().zip(&o.sample_normals) {
            assert!((p.z - 0.5).abs() < 1e-9);
            assert!(n.z < -0.999);
            let uv = cam.project(p).expect("in front");
            assert!(mask[(uv[0].round() as usize, uv[1].round() as usize)]);
        }
        // A background pixel far behind is dropped by the median filter.
        let mut d2 = depth.clone();
        d2[(160, 120)] = 2.0;
        let o2 = Observation::build(
            0,
            &rgb,
            &d2,
            &mask,
            &cam,
            &mut ex,
            &FeatureConfig::default(),
            &DenseConfig::default(),
        );
        let uv = o2
            .ds_camera
            .project(&cam.unproject(160.0, 120.0, 2.0))
            .expect("in front");
        assert!(o2.surface_at(uv).is_none());
        assert!(o.surface_at(uv).is_some());
        for (m, d) in [
            (Image::filled(320, 240, false), depth.clone()),
            (mask.clone(), Image::filled(320, 240, 0.0f32)),
            (Image::filled(10, 10, true), depth.clone()),
        ] {
            let o = Observation::build(
                0,
                &rgb,
                &d,
                &m,
                &cam,
                &mut ex,
                &FeatureConfig::default(),
                &DenseConfig::default(),
            );
            assert_eq!(o.valid_points, 0);
            assert!(o.samples.is_empty() && o.features.is_empty());
        }
    }
}
