//! Texture features on the object: the mask's bounding box (padded) is cropped, converted to grey,
//! optionally shrunk, and SIFT keypoints (rotation-invariant, from `kornia-imgproc`) are detected
//! and described on it. Keypoints inside the mask with a clean depth reading are lifted to 3D
//! camera-frame points with a surface normal. Matching is mutual nearest neighbour plus Lowe's
//! ratio test.

use kornia_imgproc::features::{
    DESCR_LEN, FirstOctave, SiftConfig, SiftWorkspace, sift_detect_and_compute,
};
use sixdope_geom::{Image, PinholeCamera, Vec3, cloud::valid_depth};

/// Feature detection settings.
#[derive(Debug, Clone, Copy)]
pub struct FeatureConfig {
    /// Most keypoints kept per frame (strongest first).
    pub max_features: usize,
    /// Padding around the mask's bounding box, pixels.
    pub crop_pad: usize,
    /// Crops whose longer side exceeds this (pixels) are shrunk by an integer factor first.
    pub max_crop_side: usize,
    /// SIFT contrast threshold (OpenCV's default 0.04; lower finds more on weak texture).
    pub contrast_threshold: f64,
    /// Largest depth spread in the 3x3 neighbourhood of a keypoint, metres (rejects depth edges).
    pub max_depth_spread: f32,
    /// Pixel step used to estimate a keypoint's normal from depth.
    pub normal_step: usize,
    /// Crops whose longer side is below this (pixels) are upsampled 2x before the SIFT pyramid
    /// (OpenCV's default first octave): several times more keypoints on small objects.
    pub upsample_below: usize,
    /// Most SIFT octaves (object crops are small; coarse octaves find little).
    pub max_octaves: usize,
    /// SIFT layers searched per octave (OpenCV: 3; fewer blurs per octave when lower).
    pub octave_layers: usize,
    /// Use `kornia-imgproc`'s faster approximate Gaussian blur in the SIFT pyramid.
    pub fast_blur: bool,
    /// Keypoints whose descriptor region reaches an occluder are dropped: a sample this many
    /// keypoint radii away (eight directions) that lies outside the mask with valid depth at
    /// least `occluder_gap` metres in front of the keypoint. Corners where the occluder's edge
    /// crosses the object's texture move with the occluder, not the object. 0 turns it off.
    pub occluder_radii: f32,
    /// See `occluder_radii`, metres.
    pub occluder_gap: f32,
}

impl Default for FeatureConfig {
    fn default() -> Self {
        Self {
            max_features: 400,
            crop_pad: 8,
            max_crop_side: 240,
            contrast_threshold: 0.02,
            max_depth_spread: 0.015,
            normal_step: 3,
            upsample_below: 160,
            max_octaves: 4,
            octave_layers: 3,
            fast_blur: true,
            occluder_radii: 1.0,
            occluder_gap: 0.01,
        }
    }
}

/// Keypoints of one frame lifted to 3D, with descriptors.
#[derive(Debug, Clone, Default)]
pub struct Features {
    /// Pixel coordinates `(u, v)` in the full image.
    pub pixels: Vec<[f64; 2]>,
    /// Camera-frame 3D points, metres.
    pub points: Vec<Vec3>,
    /// Camera-frame unit normals, oriented towards the camera (zero where depth is too sparse to
    /// estimate one).
    pub normals: Vec<Vec3>,
    /// Row-major `len() * 128` SIFT descriptors.
    pub descriptors: Vec<f32>,
}

impl Features {
    /// Number of lifted keypoints.
    pub fn len(&self) -> usize {
        self.points.len()
    }
    /// `true` when there are none.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}

/// Pixel rectangle `[x0, x1) x [y0, y1)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rect {
    /// Left column (inclusive).
    pub x0: usize,
    /// Top row (inclusive).
    pub y0: usize,
    /// Right column (exclusive).
    pub x1: usize,
    /// Bottom row (exclusive).
    pub y1: usize,
}

impl Rect {
    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.x1 - self.x0
    }
    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.y1 - self.y0
    }
}

/// The mask's bounding box grown by `pad` pixels and clipped to the image; `None` for an empty
/// mask.
pub fn mask_crop(mask: &Image<bool>, pad: usize) -> Option<Rect> {
    let (x0, y0, x1, y1) = mask.bounding_box()?;
    Some(Rect {
        x0: x0.saturating_sub(pad),
        y0: y0.saturating_sub(pad),
        x1: (x1 + pad).min(mask.width()),
        y1: (y1 + pad).min(mask.height()),
    })
}

/// Grey levels 0-255 (Rec. 601 luma) of `rect`, box-averaged over `factor x factor` blocks.
/// Returns the buffer and its size.
pub fn grey_crop(rgb: &Image<[u8; 3]>, rect: Rect, factor: usize) -> (Vec<f32>, usize, usize) {
    let f = factor.max(1);
    let w = rect.width() / f;
    let h = rect.height() / f;
    let mut out = vec![0f32; w * h];
    let norm = 1.0 / (f * f) as f32;
    for y in 0..h {
        for x in 0..w {
            let mut acc = 0f32;
            for dy in 0..f {
                let row = rgb.row(rect.y0 + y * f + dy);
                for dx in 0..f {
                    let [r, g, b] = row[rect.x0 + x * f + dx];
                    acc += 0.299 * r as f32 + 0.587 * g as f32 + 0.114 * b as f32;
                }
            }
            out[y * w + x] = acc * norm;
        }
    }
    (out, w, h)
}

/// Camera-frame unit normal at pixel `(x, y)` from depth differences `step` pixels apart, oriented
/// towards the camera; `None` near holes or depth edges.
pub fn normal_at(
    depth: &Image<f32>,
    cam: &PinholeCamera,
    x: usize,
    y: usize,
    step: usize,
) -> Option<Vec3> {
    let (w, h) = depth.size();
    if x < step || y < step || x + step >= w || y + step >= h {
        return None;
    }
    let p = |xx: usize, yy: usize| -> Option<Vec3> {
        let z = depth[(xx, yy)];
        valid_depth(z).then(|| cam.unproject(xx as f64, yy as f64, z as f64))
    };
    let c = p(x, y)?;
    let r = p(x + step, y)?;
    let l = p(x - step, y)?;
    let d = p(x, y + step)?;
    let u = p(x, y - step)?;
    let jump = 0.01 * step as f64;
    for q in [&r, &l, &d, &u] {
        if (q - c).norm() > jump {
            return None;
        }
    }
    let n = (r - l).cross(&(d - u));
    let len = n.norm();
    if len.is_nan() || len <= 0.0 {
        return None;
    }
    let n = n / len;
    Some(if n.dot(&c) > 0.0 { -n } else { n })
}

/// Whether one of eight samples `r` pixels around `(x, y)` lies outside `mask` with valid depth
/// below `z_front` (something in front of the object there).
fn next_to_occluder(
    depth: &Image<f32>,
    mask: &Image<bool>,
    x: usize,
    y: usize,
    z_front: f32,
    r: f32,
) -> bool {
    let (w, h) = depth.size();
    const D: f32 = std::f32::consts::FRAC_1_SQRT_2;
    const DIRS: [(f32, f32); 8] = [
        (1.0, 0.0),
        (D, D),
        (0.0, 1.0),
        (-D, D),
        (-1.0, 0.0),
        (-D, -D),
        (0.0, -1.0),
        (D, -D),
    ];
    DIRS.iter().any(|&(dx, dy)| {
        let (sx, sy) = ((x as f32 + dx * r).round(), (y as f32 + dy * r).round());
        if sx < 0.0 || sy < 0.0 || sx >= w as f32 || sy >= h as f32 {
            return false;
        }
        let (sx, sy) = (sx as usize, sy as usize);
        let d = depth[(sx, sy)];
        !mask[(sx, sy)] && valid_depth(d) && d < z_front
    })
}

/// Reusable feature extractor (holds the SIFT scratch buffers between frames).
#[derive(Default)]
pub struct FeatureExtractor {
    ws: SiftWorkspace,
    detected: usize,
}

impl FeatureExtractor {
    /// A new extractor with empty scratch.
    pub fn new() -> Self {
        Self::default()
    }

    /// Keypoints SIFT detected in the last [`FeatureExtractor::extract`] call, before lifting.
    pub fn last_detected(&self) -> usize {
        self.detected
    }

    /// Detects, describes and lifts the features of one frame's object region. An empty mask or a
    /// crop too small for SIFT gives no features (not an error: the tracker reports the frame).
    pub fn extract(
        &mut self,
        rgb: &Image<[u8; 3]>,
        depth: &Image<f32>,
        mask: &Image<bool>,
        cam: &PinholeCamera,
        cfg: &FeatureConfig,
    ) -> Features {
        let mut out = Features::default();
        self.detected = 0;
        let Some(rect) = mask_crop(mask, cfg.crop_pad) else {
            return out;
        };
        if rgb.size() != mask.size() || depth.size() != mask.size() {
            return out;
        }
        let side = rect.width().max(rect.height());
        let factor = side.div_ceil(cfg.max_crop_side.max(16)).max(1);
        let (grey, w, h) = grey_crop(rgb, rect, factor);
        if w < 16 || h < 16 {
            return out;
        }
        let sift = SiftConfig {
            n_features: cfg.max_features,
            contrast_threshold: cfg.contrast_threshold,
            n_octave_layers: cfg.octave_layers.max(1),
            ..SiftConfig::default()
        };
        let Ok(feats) = sift_detect_and_compute(
            &mut self.ws,
            &grey,
            w,
            h,
            &sift,
            if factor == 1 && side < cfg.upsample_below {
                FirstOctave::Double
            } else {
                FirstOctave::Native
            },
            cfg.max_octaves.max(1),
            cfg.fast_blur,
        ) else {
            return out;
        };
        self.detected = feats.len();
        let (iw, ih) = depth.size();
        for (i, kp) in feats.keypoints.iter().enumerate() {
            let u = rect.x0 as f64 + (kp.x as f64 + 0.5) * factor as f64 - 0.5;
            let v = rect.y0 as f64 + (kp.y as f64 + 0.5) * factor as f64 - 0.5;
            let (xi, yi) = (u.round(), v.round());
            if xi < 1.0 || yi < 1.0 || xi >= (iw - 1) as f64 || yi >= (ih - 1) as f64 {
                continue;
            }
            let (xi, yi) = (xi as usize, yi as usize);
            if !mask[(xi, yi)] {
                continue;
            }
            let z = depth[(xi, yi)];
            if !valid_depth(z) {
                continue;
            }
            // Reject depth edges: the whole 3x3 neighbourhood must be valid and close in depth.
            let mut lo = f32::INFINITY;
            let mut hi = f32::NEG_INFINITY;
            for yy in yi - 1..=yi + 1 {
                for xx in xi - 1..=xi + 1 {
                    let d = depth[(xx, yy)];
                    if valid_depth(d) {
                        lo = lo.min(d);
                        hi = hi.max(d);
                    } else {
                        lo = f32::NEG_INFINITY;
                    }
                }
            }
            if (hi - lo).is_nan() || hi - lo > cfg.max_depth_spread {
                continue;
            }
            if cfg.occluder_radii > 0.0 {
                let r = cfg.occluder_radii * 0.5 * kp.size * factor as f32;
                if next_to_occluder(depth, mask, xi, yi, z - cfg.occluder_gap, r) {
                    continue;
                }
            }
            let n = normal_at(depth, cam, xi, yi, cfg.normal_step).unwrap_or_else(Vec3::zeros);
            let Some(d) = feats.descriptors.get(i * DESCR_LEN..(i + 1) * DESCR_LEN) else {
                continue;
            };
            out.pixels.push([u, v]);
            out.points.push(cam.unproject(u, v, z as f64));
            out.normals.push(n);
            out.descriptors.extend_from_slice(d);
        }
        out
    }
}

/// Squared L2 distance of two SIFT descriptors (8 independent accumulators, so the compiler
/// vectorizes it).
fn l2_sq(x: &[f32], y: &[f32]) -> f32 {
    let mut acc = [0f32; 8];
    for (cx, cy) in x.chunks_exact(8).zip(y.chunks_exact(8)) {
        for k in 0..8 {
            let d = cx[k] - cy[k];
            acc[k] += d * d;
        }
    }
    acc.iter().sum()
}

fn desc(f: &Features, i: usize) -> &[f32] {
    &f.descriptors[i * DESCR_LEN..(i + 1) * DESCR_LEN]
}

/// Mutual nearest neighbours passing the ratio test among candidate pairs `(i, j)` for which
/// `candidate(i, j)` holds; one distance evaluation per candidate pair serves both directions.
#[allow(clippy::needless_range_loop)]
fn mutual_matches(
    a: &Features,
    b: &Features,
    ratio: f32,
    candidate: impl Fn(usize, usize) -> bool,
) -> Vec<(usize, usize)> {
    let (na, nb) = (a.len(), b.len());
    let mut best_a = vec![(usize::MAX, f32::MAX, f32::MAX); na];
    let mut best_b = vec![(usize::MAX, f32::MAX, f32::MAX); nb];
    for i in 0..na {
        let da = desc(a, i);
        for j in 0..nb {
            if !candidate(i, j) {
                continue;
            }
            let d = l2_sq(da, desc(b, j));
            let e = &mut best_a[i];
            if d < e.1 {
                *e = (j, d, e.1);
            } else if d < e.2 {
                e.2 = d;
            }
            let e = &mut best_b[j];
            if d < e.1 {
                *e = (i, d, e.1);
            } else if d < e.2 {
                e.2 = d;
            }
        }
    }
    let r2 = ratio * ratio;
    let mut out = Vec::new();
    for (i, &(j, d1, d2)) in best_a.iter().enumerate() {
        if j == usize::MAX || best_b[j].0 != i {
            continue;
        }
        if d2 < f32::MAX && d1 >= r2 * d2 {
            continue;
        }
        out.push((i, j));
    }
    out
}

/// Mutual-nearest-neighbour matches passing Lowe's ratio test (`ratio`, e.g. 0.8) between two
/// feature sets, as `(index in a, index in b)`.
pub fn match_features(a: &Features, b: &Features, ratio: f32) -> Vec<(usize, usize)> {
    if a.is_empty() || b.is_empty() {
        return Vec::new();
    }
    mutual_matches(a, b, ratio, |_, _| true)
}

/// Guided matching: `b`'s features predicted at pixels `b_in_a` of `a`'s image (`None` when not
/// predicted, e.g. behind the camera). A pair is a candidate only when the prediction lies within
/// `radius` pixels of `a`'s keypoint; among candidates, mutual nearest neighbours passing the
/// ratio test are kept. Much cheaper than [`match_features`] once a pose guess exists, and it
/// cannot match repeated texture far from where it should be.
pub fn match_guided(
    a: &Features,
    b: &Features,
    b_in_a: &[Option<[f64; 2]>],
    radius: f64,
    ratio: f32,
) -> Vec<(usize, usize)> {
    let (na, nb) = (a.len(), b.len());
    if na == 0 || nb == 0 || b_in_a.len() != nb {
        return Vec::new();
    }
    let r2 = radius * radius;
    mutual_matches(a, b, ratio, |i, j| match b_in_a[j] {
        Some([u, v]) => {
            let [ua, va] = a.pixels[i];
            (ua - u) * (ua - u) + (va - v) * (va - v) <= r2
        }
        None => false,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn occluder_in_front_is_found_background_behind_is_not() {
        // Object (mask) on the left half at 0.5 m; the right half is either an occluder at 0.4 m
        // or background at 0.8 m, or a depth hole.
        let mask = Image::from_fn(40, 40, |x, _| x < 20);
        for (right, expect) in [(0.4f32, true), (0.8, false), (0.0, false)] {
            let depth = Image::from_fn(40, 40, |x, _| if x < 20 { 0.5 } else { right });
            // A keypoint 4 px from the edge: reached with radius 6, not with radius 3.
            assert_eq!(
                next_to_occluder(&depth, &mask, 15, 20, 0.49, 6.0),
                expect,
                "right side at {right} m"
            );
            assert!(!next_to_occluder(&depth, &mask, 15, 20, 0.49, 3.0));
        }
        // Samples past the image border do not count (everything in the image is in front, but
        // the samples inside the image lie in the mask).
        let depth = Image::filled(40, 40, 0.4f32);
        let corner = Image::from_fn(40, 40, |x, y| x < 10 && y < 10);
        assert!(!next_to_occluder(&depth, &corner, 1, 1, 0.49, 6.0));
        assert!(next_to_occluder(&depth, &corner, 5, 5, 0.49, 6.0));
    }

    /// A textured plane (a pattern of blobs) at depth 0.6 m, and the same scene rotated in plane.
    fn scene(angle: f64) -> (Image<[u8; 3]>, Image<f32>, Image<bool>, PinholeCamera) {
        let cam = PinholeCamera::new(500.0, 500.0, 160.0, 120.0, 320, 240).expect("valid");
        let (c, s) = (angle.cos(), angle.sin());
        let rgb = Image::from_fn(320, 240, |x, y| {
            let dx = x as f64 - 160.0;
            let dy = y as f64 - 120.0;
            // Rotate the sampling position so the pattern rotates by `angle` in the image.
            let px = c * dx + s * dy;
            let py = -s * dx + c * dy;
            let v = 128.0
                + 60.0 * ((px * 0.11).sin() * (py * 0.07).cos())
                + 50.0 * ((px * 0.031 + py * 0.05).sin())
                + 40.0 * (((px * px + py * py).sqrt() * 0.2).sin());
            let g = v.clamp(0.0, 255.0) as u8;
            [g, g, g]
        });
        let depth = Image::filled(320, 240, 0.6f32);
        let mask = Image::from_fn(320, 240, |x, y| {
            let dx = x as f64 - 160.0;
            let dy = y as f64 - 120.0;
            dx * dx + dy * dy < 100.0 * 100.0
        });
        (rgb, depth, mask, cam)
    }

    #[test]
    fn crop_of_empty_mask_is_none_and_pad_clips() {
        let m = Image::filled(10, 10, false);
        assert!(mask_crop(&m, 3).is_none());
        let m = Image::from_fn(10, 10, |x, y| x == 1 && y == 8);
        assert_eq!(
            mask_crop(&m, 3),
            Some(Rect {
                x0: 0,
                y0: 5,
                x1: 5,
                y1: 10
            })
        );
    }

    #[test]
    fn features_match_under_in_plane_rotation() {
        let mut ex = FeatureExtractor::new();
        let cfg = FeatureConfig::default();
        let (rgb0, d0, m0, cam) = scene(0.0);
        let angle = 40f64.to_radians();
        let (rgb1, d1, m1, _) = scene(angle);
        let f0 = ex.extract(&rgb0, &d0, &m0, &cam, &cfg);
        let f1 = ex.extract(&rgb1, &d1, &m1, &cam, &cfg);
        assert!(f0.len() > 30, "found {}", f0.len());
        assert!(f1.len() > 30, "found {}", f1.len());
        // Features lie in the mask, on the plane, facing the camera.
        for (p, n) in f0.points.iter().zip(&f0.normals) {
            assert!((p.z - 0.6).abs() < 1e-6);
            assert!(n.z < -0.99 || n.norm() == 0.0);
        }
        let m = match_features(&f0, &f1, 0.8);
        // The same pairs as kornia's brute-force matcher with cross check.
        let k: Vec<(usize, usize)> = kornia_imgproc::features::sift_match_descriptors(
            &f0.descriptors,
            f0.len(),
            &f1.descriptors,
            f1.len(),
            0.8,
            true,
        )
        .into_iter()
        .map(|[i, j]| (i as usize, j as usize))
        .collect();
        // (Summation order differs, so a borderline ratio test may flip: allow 5%.)
        let common = m.iter().filter(|p| k.contains(p)).count();
        assert!(
            common * 20 >= m.len().max(k.len()) * 19,
            "{common} of {} / {}",
            m.len(),
            k.len()
        );
        assert!(m.len() > 15, "matches {}", m.len());
        // Most matches agree with the true in-plane rotation about the principal point.
        let (c, s) = (angle.cos(), angle.sin());
        let good = m
            .iter()
            .filter(|&&(i, j)| {
                let [u0, v0] = f0.pixels[i];
                let [u1, v1] = f1.pixels[j];
                // scene(angle) samples the pattern at R(angle) * (p - c): the image content moves
                // by R(-angle).
                let (dx, dy) = (u1 - 160.0, v1 - 120.0);
                let px = c * dx + s * dy + 160.0;
                let py = -s * dx + c * dy + 120.0;
                (px - u0).hypot(py - v0) < 2.0
            })
            .count();
        assert!(good * 10 >= m.len() * 8, "{good} of {} consistent", m.len());
        // Guided by the true motion, matching finds at least as many consistent pairs.
        let pred: Vec<Option<[f64; 2]>> = f1
            .pixels
            .iter()
            .map(|&[u1, v1]| {
                let (dx, dy) = (u1 - 160.0, v1 - 120.0);
                Some([c * dx + s * dy + 160.0, -s * dx + c * dy + 120.0])
            })
            .collect();
        let g = match_guided(&f0, &f1, &pred, 3.0, 0.8);
        assert!(g.len() >= good, "guided {} vs {good}", g.len());
        for &(i, j) in &g {
            let [u0, v0] = f0.pixels[i];
            let [pu, pv] = pred[j].expect("predicted");
            assert!((pu - u0).hypot(pv - v0) <= 3.0);
        }
        // A prediction far off finds nothing.
        let off: Vec<Option<[f64; 2]>> =
            pred.iter().map(|p| p.map(|[u, v]| [u + 50.0, v])).collect();
        assert!(match_guided(&f0, &f1, &off, 3.0, 0.8).len() < 3);
        // An empty mask gives nothing, without panicking.
        let empty = Image::filled(320, 240, false);
        assert!(ex.extract(&rgb0, &d0, &empty, &cam, &cfg).is_empty());
        let no_depth = Image::filled(320, 240, 0.0f32);
        assert!(ex.extract(&rgb0, &no_depth, &m0, &cam, &cfg).is_empty());
    }
}
