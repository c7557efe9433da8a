//! Gauss-Newton (Levenberg-Marquardt) alignment of one keyframe's pose against the frozen
//! splats: dense RGB-D registration between the field's render at the current pose and the
//! keyframe's observation, both at the crop resolution.
//!
//! Residuals, per observed pixel `p` (target mask with valid depth) where the render covers it
//! (`alpha >= 0.5`), with `V` the rendered surface point and `n` the rendered unit normal (camera
//! frame) and `X` the observed point back-projected from the target depth:
//!
//! - depth, point-to-plane: `r_d = n . (V - X) / sigma_d`, Jacobian `[n; V x n] / sigma_d`;
//! - colour, per channel: `r_c = c(p) - C(p)` over `sigma_c`, with `c` the rendered colour
//!   (normalised by alpha), `C` the observed one; moving the object by the left twist `xi`
//!   moves the rendered image by `J_pi(V) (rho + phi x V)`, so the Jacobian is
//!   `[-a; a x V] / sigma_c` with `a = J_pi(V)^T grad c(p)` (central differences on the render).
//!
//! With [`AlignConfig::gain_radius`] set (it is 0, off, by default), the colour residual compares
//! the render scaled by a local gain, `g(p) c(p) - C(p)`, per channel: `g(p)` is the ratio of
//! the box means (of that radius) of `C` and `c` over the pixels both cover, held constant in
//! the Jacobian. The splats' colour is one
//! colour per splat whatever the viewpoint (SH degree 0), while the observed shading changes
//! with it (a light fixed to the camera or the room while the object turns): compared raw, the
//! shading baked into the model pulls each view towards the viewpoints it was learnt from, most
//! visibly as a turn about a can's axis, where colour is all that holds the pose. Measured with
//! `examples/field_floor --gain-radius R` on the bench's tomato-soup can (its 36 keyframes,
//! `--batch 5`, one run each): from exact poses 3.26 deg after the rounds with raw colour,
//! 1.52 deg on the same sequence rendered without diffuse shading (a temporary hook in the
//! synthesizer's light, not kept), 1.44 deg with R = 4 and 1.98 with R = 8; from the tracker's
//! poses (3.57 deg) 4.69 deg raw and 2.82 deg with R = 4. It is not the default because the gain
//! also absorbs some of the texture's own signal: on the field tests' unshaded box, one round
//! from 1 cm / 3 deg reaches only 2.5x in rotation on one perturbation seed with R = 4 (2.9x
//! with R = 12; the test asks 3x), and on the bench's box (39 keyframes from the tracker's poses,
//! one run each) R = 4 ended at 2.98 mm against 2.75 raw, on its can at 10.61 deg against 10.49
//! (from 11.93).
//!
//! All residuals are robustified by Huber weights (IRLS). Pixels of the observation the render
//! misses cost a fixed `miss_cost` each (so that sliding off the model is not free); the step is
//! taken when the mean cost drops, else the damping grows. The twist is `[rho; phi]` on the left of
//! `T_cam_obj` (camera frame), the convention of the rest of the crate.

use sixdope_geom::{Mat6, Se3, Vec3, Vec6};
use sixdope_splat::{
    Backend, CameraLight, CpuBackend, RenderCamera, RenderOutput, Roi, SplatModel,
};

use super::loss::{Target, box_sum};
use super::{FieldError, Keyframe};

/// Settings of the Gauss-Newton pose alignment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlignConfig {
    /// Renders (cost evaluations) per keyframe at most.
    pub iterations: usize,
    /// Depth noise (metres) that scales the point-to-plane residual.
    pub sigma_depth: f64,
    /// Colour noise (`[0, 1]` units) that scales the photometric residual; 0 disables it.
    pub sigma_color: f64,
    /// Opacity noise that scales the silhouette residual `alpha - mask`; 0 disables it.
    pub sigma_alpha: f64,
    /// Huber threshold in units of sigma.
    pub huber: f64,
    /// Depth pairs farther apart than this (metres, along the ray) are not matched.
    pub max_depth_gap: f64,
    /// Radius (pixels of the alignment crop) of the box window of the colour residual's local
    /// gain, which makes colour alignment robust to view-dependent shading (module docs); 0 (the
    /// default) compares raw colours.
    pub gain_radius: usize,
    /// Cost (in squared sigmas) of an observed pixel the render does not cover.
    pub miss_cost: f64,
    /// Largest step per iteration: translation (metres) ...
    pub max_step_translation: f64,
    /// ... and rotation (radians).
    pub max_step_rotation: f64,
    /// Take a pixel's rendered surface point from the render's median depth (where the
    /// accumulated opacity crosses one half) instead of the blended `depth / alpha`. Training
    /// with colour leaves `depth / alpha` a fraction of a millimetre behind the surface (see
    /// `examples/field_floor.rs`), the median depth less so; off by default because on real
    /// data it has not helped (mustard0, `SIXDOPE_DATA=$D sixdope bench bench/shared.toml
    /// --only mustard0`, 2026-12-25, a temporary switch: ADD 94.40 against 94.41-94.54 over
    /// three default runs, refined keyframes 3.38 mm against 2.81-2.94).
    pub median_depth: bool,
}

impl Default for AlignConfig {
    fn default() -> Self {
        Self {
            iterations: 8,
            sigma_depth: 0.002,
            sigma_color: 0.05,
            sigma_alpha: 0.5,
            huber: 1.5,
            max_depth_gap: 0.02,
            gain_radius: 0,
            miss_cost: 0.0,
            max_step_translation: 0.02,
            max_step_rotation: 0.1,
            median_depth: false,
        }
    }
}

/// The normal equations of one render: `H`, `g` (`= J^T W r`), the mean robust cost per observed
/// pixel and the number of matched depth pixels.
struct System {
    h: Mat6,
    g: Vec6,
    cost: f64,
    matched: usize,
    n_obs: usize,
}

/// Huber cost `rho(r)` and IRLS weight of a residual in sigma units.
fn huber(r: f64, k: f64) -> (f64, f64) {
    let a = r.abs();
    if a <= k {
        (0.5 * r * r, 1.0)
    } else {
        (k * (a - 0.5 * k), k / a)
    }
}

/// Jacobian of a rendered image value at a fixed pixel with respect to the left twist of the
/// object pose, given the image gradient `(gx, gy)` (per pixel) there and the surface point `v`
/// (camera frame) it shows: `[-a; a x v]` with `a = J_pi(v)^T (gx, gy)`.
fn image_jacobian(gx: f64, gy: f64, v: &Vec3, view: &sixdope_geom::PinholeCamera) -> Vec6 {
    let z = v.z;
    let a = Vec3::new(
        gx * view.fx / z,
        gy * view.fy / z,
        -(gx * view.fx * v.x + gy * view.fy * v.y) / (z * z),
    );
    let axv = a.cross(v);
    Vec6::new(-a.x, -a.y, -a.z, axv.x, axv.y, axv.z)
}

/// The crop and target a keyframe is aligned at: the finer alignment crop when it has one,
/// else its training crop.
fn alignment_target(k: &Keyframe) -> (Roi, &Target) {
    match &k.fine {
        Some((r, t)) => (*r, t),
        None => (k.roi, &k.target),
    }
}

/// The point-to-plane pair of pixel `(x, y)`, where the render has depth `dr` and the blended
/// normal `n` (camera frame) and the observation has depth `dt` (metres): the unit normal and
/// the observed point, or `None` when the depths are more than `max_gap` apart or the normal
/// vanishes (no match).
fn depth_pair(
    view: &sixdope_geom::PinholeCamera,
    (x, y): (usize, usize),
    n: &Vec3,
    dr: f64,
    dt: f64,
    max_gap: f64,
) -> Option<(Vec3, Vec3)> {
    let nn = n.norm();
    ((dr - dt).abs() <= max_gap && nn >= 1e-6)
        .then(|| (n / nn, view.unproject(x as f64, y as f64, dt)))
}

/// The rendered surface at pixel `(x, y)` of `out`, whose opacity is `a > 0`: its depth
/// (metres; the blended `depth / alpha`, or with `median` the render's median depth, see
/// [`AlignConfig::median_depth`]) and the camera-frame point it back-projects to; `None` where
/// that depth is not positive and finite.
fn rendered_point(
    out: &RenderOutput,
    view: &sixdope_geom::PinholeCamera,
    (x, y): (usize, usize),
    a: f64,
    median: bool,
) -> Option<(f64, Vec3)> {
    let dr = if median {
        out.median_depth[(x, y)]
    } else {
        out.depth[(x, y)] / a
    };
    (dr.is_finite() && dr > 0.0).then(|| (dr, view.unproject(x as f64, y as f64, dr)))
}

/// Per pixel and channel, the gain `g = mean(C) / mean(c)` that brings the rendered colour `c`
/// (normalised by alpha) to the observed `C`, the means taken over the pixels within `r` (box
/// window) that the mask and the render (`alpha >= 0.5`) both cover; clamped to `[1/4, 4]`, and 1
/// where the window holds almost no rendered colour.
fn local_gains(out: &RenderOutput, t: &Target, r: usize) -> Vec<[f64; 3]> {
    let (w, h) = t.mask.size();
    let covered = |i: usize| t.mask.as_slice()[i] && out.alpha.as_slice()[i] >= 0.5;
    let mut gains = vec![[1.0; 3]; w * h];
    for ch in 0..3 {
        let (rendered, observed): (Vec<f64>, Vec<f64>) = (0..w * h)
            .map(|i| {
                if covered(i) {
                    let a = out.alpha.as_slice()[i];
                    (out.color.as_slice()[i][ch] / a, t.color.as_slice()[i][ch])
                } else {
                    (0.0, 0.0)
                }
            })
            .unzip();
        let sr = box_sum(&rendered, w, h, r);
        let so = box_sum(&observed, w, h, r);
        for ((g, rs), os) in gains.iter_mut().zip(&sr).zip(&so) {
            if *rs > 1e-3 {
                g[ch] = (os / rs).clamp(0.25, 4.0);
            }
        }
    }
    gains
}

/// Builds the normal equations for the render `out` of keyframe `k` from `cam`.
fn build(out: &RenderOutput, t: &Target, cam: &RenderCamera, cfg: &AlignConfig) -> System {
    let view = cam.view();
    let (w, h) = t.mask.size();
    let mut sys = System {
        h: Mat6::zeros(),
        g: Vec6::zeros(),
        cost: 0.0,
        matched: 0,
        n_obs: 0,
    };
    let mut n_obs = 0usize;
    let gains = (cfg.sigma_color > 0.0 && cfg.gain_radius > 0)
        .then(|| local_gains(out, t, cfg.gain_radius));
    let norm_color = |x: usize, y: usize| -> Option<[f64; 3]> {
        let a = out.alpha[(x, y)];
        (a >= 0.5).then(|| {
            let c = out.color[(x, y)];
            [c[0] / a, c[1] / a, c[2] / a]
        })
    };
    let add = |j: &Vec6, r: f64, sys: &mut System| {
        let (c, wgt) = huber(r, cfg.huber);
        sys.cost += c;
        sys.h += j * j.transpose() * wgt;
        sys.g += j * (wgt * r);
    };
    for y in 0..h {
        for x in 0..w {
            let a = out.alpha[(x, y)];
            // Silhouette: `alpha - M`, moved like the colour (alpha gradient), where the render
            // has a surface point to move.
            if cfg.sigma_alpha > 0.0 && x > 0 && y > 0 && x + 1 < w && y + 1 < h && a > 0.05 {
                let gx = 0.5 * (out.alpha[(x + 1, y)] - out.alpha[(x - 1, y)]);
                let gy = 0.5 * (out.alpha[(x, y + 1)] - out.alpha[(x, y - 1)]);
                if let Some((_, v)) = rendered_point(out, &view, (x, y), a, cfg.median_depth)
                    .filter(|_| gx != 0.0 || gy != 0.0)
                {
                    let j = image_jacobian(gx, gy, &v, &view) / cfg.sigma_alpha;
                    let m = if t.mask[(x, y)] { 1.0 } else { 0.0 };
                    add(&j, (a - m) / cfg.sigma_alpha, &mut sys);
                }
            }
            if !t.mask[(x, y)] {
                if a >= 0.5 {
                    // The render covers background: as costly as a missed object pixel.
                    sys.cost += cfg.miss_cost;
                }
                continue;
            }
            let dt = t.depth[(x, y)];
            if dt > 0.0 {
                n_obs += 1;
            }
            if a < 0.5 {
                if dt > 0.0 {
                    sys.cost += cfg.miss_cost;
                }
                continue;
            }
            let Some((dr, v)) = rendered_point(out, &view, (x, y), a, cfg.median_depth) else {
                continue;
            };
            let n = Vec3::from(out.normal[(x, y)]);
            if dt > 0.0 {
                match depth_pair(&view, (x, y), &n, dr, dt, cfg.max_depth_gap) {
                    None => sys.cost += cfg.miss_cost,
                    Some((n, xo)) => {
                        let r = n.dot(&(v - xo)) / cfg.sigma_depth;
                        let vn = v.cross(&n);
                        let j = Vec6::new(n.x, n.y, n.z, vn.x, vn.y, vn.z) / cfg.sigma_depth;
                        add(&j, r, &mut sys);
                        sys.matched += 1;
                    }
                }
            }
            if cfg.sigma_color <= 0.0 || x == 0 || y == 0 || x + 1 >= w || y + 1 >= h {
                continue;
            }
            let (Some(c), Some(cl), Some(cr), Some(cu), Some(cd)) = (
                norm_color(x, y),
                norm_color(x - 1, y),
                norm_color(x + 1, y),
                norm_color(x, y - 1),
                norm_color(x, y + 1),
            ) else {
                continue;
            };
            let obs = t.color[(x, y)];
            let gain = gains.as_ref().map_or([1.0; 3], |g| g[y * w + x]);
            for ch in 0..3 {
                let gx = 0.5 * (cr[ch] - cl[ch]) * gain[ch];
                let gy = 0.5 * (cd[ch] - cu[ch]) * gain[ch];
                let j = image_jacobian(gx, gy, &v, &view) / cfg.sigma_color;
                let r = (gain[ch] * c[ch] - obs[ch]) / cfg.sigma_color;
                // Three channels weigh as one depth pixel.
                let (cst, wgt) = huber(r, cfg.huber);
                sys.cost += cst / 3.0;
                sys.h += j * j.transpose() * (wgt / 3.0);
                sys.g += j * (wgt * r / 3.0);
            }
        }
    }
    sys.n_obs = n_obs.max(1);
    sys.cost /= n_obs.max(1) as f64;
    sys
}

fn render(
    model: &SplatModel,
    light: &CameraLight,
    k: &Keyframe,
    roi: Roi,
    pose: &Se3,
) -> Result<(RenderOutput, RenderCamera), FieldError> {
    let cam = RenderCamera::new(k.camera, *pose)?
        .with_roi(roi)?
        .with_light(*light)?;
    Ok((CpuBackend.forward(model, &cam)?.output, cam))
}

/// Levenberg-Marquardt on the pose of keyframe `k` against the frozen `model` from `start`:
/// returns the pose of lowest cost and that cost (mean robust cost per observed pixel, squared
/// sigmas). Keyframes the model does not cover at all come back unchanged.
pub(crate) fn align_pose(
    model: &SplatModel,
    light: &CameraLight,
    k: &Keyframe,
    start: &Se3,
    cfg: &AlignConfig,
) -> Result<(Se3, f64), FieldError> {
    let (roi, t) = alignment_target(k);
    let (out, cam) = render(model, light, k, roi, start)?;
    let mut sys = build(&out, t, &cam, cfg);
    let mut pose = *start;
    let mut lambda = 1e-4;
    for _ in 1..cfg.iterations.max(1) {
        if sys.matched < 6 {
            break;
        }
        let mut a = sys.h;
        for i in 0..6 {
            a[(i, i)] += lambda * sys.h[(i, i)].max(1e-9);
        }
        let Some(chol) = a.cholesky() else {
            lambda *= 10.0;
            continue;
        };
        let mut xi = -chol.solve(&sys.g);
        let (tn, rn) = (xi.fixed_rows::<3>(0).norm(), xi.fixed_rows::<3>(3).norm());
        let s = (cfg.max_step_translation / tn.max(1e-12))
            .min(cfg.max_step_rotation / rn.max(1e-12))
            .min(1.0);
        xi *= s;
        if !xi.iter().all(|v| v.is_finite()) {
            break;
        }
        let cand = Se3::exp(&xi) * pose;
        let (o2, c2) = render(model, light, k, roi, &cand)?;
        let s2 = build(&o2, t, &c2, cfg);
        if s2.cost < sys.cost {
            pose = cand;
            sys = s2;
            lambda = (lambda * 0.3).max(1e-7);
            if xi.fixed_rows::<3>(0).norm() < 1e-6 && xi.fixed_rows::<3>(3).norm() < 1e-5 {
                break;
            }
        } else {
            lambda *= 10.0;
            if lambda > 1e3 {
                break;
            }
        }
    }
    Ok((pose, sys.cost))
}

/// How well a view agrees with the model at a pose ([`agreement`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Agreement {
    /// Median absolute point-to-plane distance (metres) between rendered and observed depth,
    /// over the observed pixels the render covers (`alpha >= 0.5`) whose depths are within
    /// the gap. Blind to shifts along the surface (a face of a box slid within its plane).
    pub median_residual: f64,
    /// Fraction of the rendered pixels (`alpha >= 0.5`) farther than [`SPILL_MARGIN_PX`] from
    /// the observed mask: the model (a part of the object, at worst) should project inside the
    /// object's silhouette, so this sees the shifts along the surface that depth does not.
    pub spill: f64,
}

/// Rendered pixels within this many pixels (Chebyshev) of the observed mask do not count as
/// spilling out of it ([`Agreement::spill`]): the blur of the splats at the silhouette.
pub(crate) const SPILL_MARGIN_PX: usize = 2;

/// How the render of `model` at `pose` agrees with keyframe `k` (at the alignment crop);
/// `None` when fewer than `min_pixels` observed pixels match in depth (`max_gap` metres). What
/// decides whether a new view already agrees with the model well enough to keep its pose.
pub(crate) fn agreement(
    model: &SplatModel,
    light: &CameraLight,
    k: &Keyframe,
    pose: &Se3,
    max_gap: f64,
    min_pixels: usize,
) -> Result<Option<Agreement>, FieldError> {
    let (roi, t) = alignment_target(k);
    let (out, cam) = render(model, light, k, roi, pose)?;
    let view = cam.view();
    let (w, h) = t.mask.size();
    let mut res: Vec<f64> = Vec::new();
    let (mut drawn, mut spilled) = (0usize, 0usize);
    let m = SPILL_MARGIN_PX;
    for y in 0..h {
        for x in 0..w {
            let a = out.alpha[(x, y)];
            if a < 0.5 {
                continue;
            }
            drawn += 1;
            let near_mask = (y.saturating_sub(m)..(y + m + 1).min(h))
                .any(|yy| (x.saturating_sub(m)..(x + m + 1).min(w)).any(|xx| t.mask[(xx, yy)]));
            if !near_mask {
                spilled += 1;
            }
            let dt = t.depth[(x, y)];
            if !t.mask[(x, y)] || dt <= 0.0 {
                continue;
            }
            let Some((dr, v)) = rendered_point(&out, &view, (x, y), a, false) else {
                continue;
            };
            let n = Vec3::from(out.normal[(x, y)]);
            if let Some((n, xo)) = depth_pair(&view, (x, y), &n, dr, dt, max_gap) {
                res.push(n.dot(&(v - xo)).abs());
            }
        }
    }
    if res.len() < min_pixels {
        return Ok(None);
    }
    let mid = res.len() / 2;
    Ok(Some(Agreement {
        median_residual: *res.select_nth_unstable_by(mid, f64::total_cmp).1,
        spill: spilled as f64 / drawn.max(1) as f64,
    }))
}

/// Gradient `J^T W r` and cost (both summed over pixels) at `pose`, for tests.
#[cfg(test)]
pub(crate) fn debug_gradient(
    model: &SplatModel,
    k: &Keyframe,
    pose: &Se3,
    cfg: &AlignConfig,
) -> (Vec6, f64) {
    let (roi, t) = alignment_target(k);
    let (out, cam) = render(model, &CameraLight::default(), k, roi, pose).unwrap();
    let s = build(&out, t, &cam, cfg);
    (s.g, s.cost * s.n_obs as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn huber_is_continuous_with_matching_weights() {
        let k = 1.5;
        let (a, wa) = huber(k - 1e-9, k);
        let (b, wb) = huber(k + 1e-9, k);
        assert!((a - b).abs() < 1e-8 && (wa - wb).abs() < 1e-6);
        // The IRLS weight is rho'(r) / r.
        for r in [0.3, 2.0, -4.0] {
            let d = (huber(r + 1e-6, k).0 - huber(r - 1e-6, k).0) / 2e-6;
            assert!((d / r - huber(r, k).1).abs() < 1e-6);
        }
    }
}
