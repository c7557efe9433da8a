//! The per-view training loss of the object field and its per-pixel gradients (for
//! [`sixdope_splat::OutputGrads`]):
//!
//! `L = w_rgb [(1 - lambda) L1_mask + lambda (1 - SSIM_mask)] + w_depth L_depth + w_mask L_mask
//!      + w_normal L_normal + w_dist L_dist`
//!
//! - `L1_mask`: mean over mask pixels and channels of `|c - C|` (rendered colour `c` is
//!   premultiplied, i.e. over black);
//! - `SSIM_mask`: mean over channels of the SSIM (7x7 box window, clipped at borders) averaged over
//!   mask pixels, comparing `c` with the observation composited over black (`C` in the mask, 0
//!   outside);
//! - `L_depth`: mean over valid masked depth pixels of `|depth/alpha - D|` (metres), where
//!   `alpha >= ALPHA_MIN` and the residual is below `depth_trunc` (robust to edges);
//! - `L_mask`: mean over the crop of `|alpha - M|`;
//! - `L_normal`: mean over pixels with an observed normal `N` (camera frame, from the observed
//!   depth) of `1 - n . N`, `n` the alpha-blended rendered normal;
//! - `L_dist`: mean over the crop of the positive part of the 2DGS depth distortion (metres).
//!   The rasterizer's `sum_i sum_{j<i} 2 w_i w_j (z_i - z_j)` equals the 2DGS
//!   `sum_{i,j} w_i w_j |z_i - z_j|` only where the intersection depths increase in compositing
//!   order; where they do not (splats seen near edge-on intersect rays tens of metres away) it
//!   goes negative: in the 1 cm / 3 deg test round of the field's test box, 334,589 pixel
//!   evaluations were below -0.1 mm, the lowest -18 m. Summed as is, the optimizer could lower
//!   the loss by making the order worse (a round ran with twice the steps diverged from a mean
//!   loss of -0.42); the positive part gives it nothing to gain there.

use sixdope_geom::{Image, Vec3};
use sixdope_splat::{OutputGrads, RenderOutput};

/// Pixels whose rendered opacity is below this take no part in the depth term.
pub const ALPHA_MIN: f64 = 0.05;
/// Half-width of the SSIM box window (7x7).
pub const SSIM_RADIUS: usize = 3;
const C1: f64 = 1e-4;
const C2: f64 = 9e-4;

/// Weights of the loss terms (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossWeights {
    /// Weight of the photometric term.
    pub rgb: f64,
    /// SSIM share `lambda` of the photometric term.
    pub ssim_lambda: f64,
    /// Weight of the depth L1 (per metre).
    pub depth: f64,
    /// Depth residuals above this (metres) are ignored.
    pub depth_trunc: f64,
    /// Weight of the mask/alpha L1.
    pub mask: f64,
    /// Weight of the normal consistency.
    pub normal: f64,
    /// Weight of the depth distortion (per metre).
    pub distortion: f64,
    /// Compare colour and normals only where the render already covers the mask
    /// (`alpha >= 0.5`): used to register a new view against a partial model, whose missing
    /// parts must not pull the pose.
    pub covered_only: bool,
}

impl Default for LossWeights {
    fn default() -> Self {
        Self {
            rgb: 1.0,
            ssim_lambda: 0.2,
            depth: 20.0,
            depth_trunc: 0.03,
            mask: 0.3,
            normal: 0.05,
            distortion: 10.0,
            covered_only: false,
        }
    }
}

/// The observation a view is compared with, at the rendered (crop) resolution.
#[derive(Debug, Clone)]
pub struct Target {
    /// Colour in `[0, 1]`.
    pub color: Image<[f64; 3]>,
    /// Depth, metres (0 = invalid).
    pub depth: Image<f64>,
    /// Object mask.
    pub mask: Image<bool>,
    /// Camera-frame unit normals from the observed depth (inside the mask), `None` elsewhere.
    pub normal: Image<Option<Vec3>>,
}

/// The loss terms of one view (unweighted) and the weighted total.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LossParts {
    /// `L1_mask`.
    pub l1: f64,
    /// `1 - SSIM_mask`.
    pub dssim: f64,
    /// `L_depth`, metres.
    pub depth: f64,
    /// `L_mask`.
    pub mask: f64,
    /// `L_normal`.
    pub normal: f64,
    /// `L_dist`, metres.
    pub distortion: f64,
    /// Weighted sum.
    pub total: f64,
}

/// The indices `a..b` of the window of radius `r` about index `i`, clipped to `0..len`.
#[inline]
fn window(i: usize, r: usize, len: usize) -> (usize, usize) {
    (i.saturating_sub(r), (i + r + 1).min(len))
}

/// Box sums over `(2r+1)^2` windows clipped to the image, as differences of prefix sums along
/// each row and then down each column. Both passes run row-major, each with one prefix buffer;
/// the row pass runs four rows' prefix chains at a time (about 4 % of a round's CPU time
/// against one row at a time:
/// `perf stat` task-clock of the `exact_poses_on_sensor` test, 7.34-7.40 vs 7.65-7.79 s). The
/// SSIM of one view takes 24 of these; with a fresh prefix vector per row and a column-major
/// second pass they were a sixth of a training round. The additions are the same, in the same
/// order, as in that version, so the sums are the same to the bit.
pub(super) fn box_sum(v: &[f64], w: usize, h: usize, r: usize) -> Vec<f64> {
    if w == 0 || h == 0 {
        return Vec::new();
    }
    let mut tmp = vec![0.0; w * h];
    let mut pre = vec![0.0; (h + 1) * w];
    // Four rows at a time: four independent chains of additions instead of one.
    const ROWS: usize = 4;
    let mut pre4 = vec![[0.0f64; ROWS]; w + 1];
    for (rows, outs) in v.chunks(ROWS * w).zip(tmp.chunks_mut(ROWS * w)) {
        let n = rows.len() / w;
        for x in 0..w {
            let mut p = pre4[x];
            for k in 0..n {
                p[k] += rows[k * w + x];
            }
            pre4[x + 1] = p;
        }
        for k in 0..n {
            for (x, o) in outs[k * w..(k + 1) * w].iter_mut().enumerate() {
                let (a, b) = window(x, r, w);
                *o = pre4[b][k] - pre4[a][k];
            }
        }
    }
    // Column prefix sums: row y of `pre` holds the sums of rows 0..y of `tmp`.
    pre[..w].fill(0.0);
    for y in 0..h {
        let (done, next) = pre.split_at_mut((y + 1) * w);
        for ((p, &q), &t) in next[..w]
            .iter_mut()
            .zip(&done[y * w..])
            .zip(&tmp[y * w..(y + 1) * w])
        {
            *p = q + t;
        }
    }
    let mut out = vec![0.0; w * h];
    for (y, o) in out.chunks_exact_mut(w).enumerate() {
        let (a, b) = window(y, r, h);
        for ((o, &pb), &pa) in o.iter_mut().zip(&pre[b * w..]).zip(&pre[a * w..]) {
            *o = pb - pa;
        }
    }
    out
}

/// Weighted mean SSIM `sum_q wq S_q` of one channel and its gradient with respect to `x`.
fn ssim_weighted(x: &[f64], y: &[f64], wq: &[f64], w: usize, h: usize) -> (f64, Vec<f64>) {
    let r = SSIM_RADIUS;
    // Pixels per clipped window (what a box sum of ones gives, exactly).
    let span = |i: usize, len: usize| {
        let (a, b) = window(i, r, len);
        (b - a) as f64
    };
    let n: Vec<f64> = (0..w * h)
        .map(|q| span(q % w, w) * span(q / w, h))
        .collect();
    let sx = box_sum(x, w, h, r);
    let sy = box_sum(y, w, h, r);
    let xx: Vec<f64> = x.iter().map(|v| v * v).collect();
    let yy: Vec<f64> = y.iter().map(|v| v * v).collect();
    let xy: Vec<f64> = x.iter().zip(y).map(|(a, b)| a * b).collect();
    let sxx = box_sum(&xx, w, h, r);
    let syy = box_sum(&yy, w, h, r);
    let sxy = box_sum(&xy, w, h, r);
    let mut value = 0.0;
    let (mut a, mut b, mut c) = (vec![0.0; w * h], vec![0.0; w * h], vec![0.0; w * h]);
    for q in 0..w * h {
        if wq[q] == 0.0 {
            continue;
        }
        let nq = n[q];
        let (mx, my) = (sx[q] / nq, sy[q] / nq);
        let (exx, eyy, exy) = (sxx[q] / nq, syy[q] / nq, sxy[q] / nq);
        let a1 = 2.0 * mx * my + C1;
        let a2 = 2.0 * (exy - mx * my) + C2;
        let b1 = mx * mx + my * my + C1;
        let b2 = (exx - mx * mx) + (eyy - my * my) + C2;
        let s = a1 * a2 / (b1 * b2);
        value += wq[q] * s;
        let d_mx = s * (2.0 * my / a1 - 2.0 * my / a2 - 2.0 * mx / b1 + 2.0 * mx / b2);
        let d_exx = -s / b2;
        let d_exy = 2.0 * s / a2;
        a[q] = wq[q] * d_mx / nq;
        b[q] = wq[q] * d_exx / nq;
        c[q] = wq[q] * d_exy / nq;
    }
    let (ba, bb, bc) = (
        box_sum(&a, w, h, r),
        box_sum(&b, w, h, r),
        box_sum(&c, w, h, r),
    );
    let grad = (0..w * h)
        .map(|p| ba[p] + 2.0 * x[p] * bb[p] + y[p] * bc[p])
        .collect();
    (value, grad)
}

/// Loss of one view and, when `with_grad`, `dL/d(output)` for the backward pass.
/// `out` and `target` must have the same size (checked by the caller).
pub fn view_loss(
    out: &RenderOutput,
    target: &Target,
    wts: &LossWeights,
    with_grad: bool,
) -> (LossParts, Option<OutputGrads>) {
    let (w, h) = target.mask.size();
    let np = (w * h).max(1) as f64;
    let used: Vec<bool> = target
        .mask
        .as_slice()
        .iter()
        .zip(out.alpha.as_slice())
        .map(|(&m, &a)| m && (!wts.covered_only || a >= 0.5))
        .collect();
    let mask = target.mask.as_slice();
    let n_mask = used.iter().filter(|&&m| m).count().max(1) as f64;
    let mut g = with_grad.then(|| OutputGrads::zeros(w, h));
    let mut parts = LossParts::default();

    // Photometric L1 inside the mask.
    let l1_scale = wts.rgb * (1.0 - wts.ssim_lambda) / (3.0 * n_mask);
    for y in 0..h {
        for x in 0..w {
            if !used[y * w + x] {
                continue;
            }
            let (c, t) = (out.color[(x, y)], target.color[(x, y)]);
            for k in 0..3 {
                let d = c[k] - t[k];
                parts.l1 += d.abs();
                if let Some(g) = g.as_mut() {
                    g.color[(x, y)][k] += l1_scale * d.signum();
                }
            }
        }
    }
    parts.l1 /= 3.0 * n_mask;

    // SSIM inside the mask (observation over black).
    if wts.ssim_lambda > 0.0 {
        let wq: Vec<f64> = used
            .iter()
            .map(|&m| if m { 1.0 / n_mask } else { 0.0 })
            .collect();
        let mut ssim = 0.0;
        for k in 0..3 {
            let xs: Vec<f64> = out.color.as_slice().iter().map(|c| c[k]).collect();
            let ys: Vec<f64> = target
                .color
                .as_slice()
                .iter()
                .zip(mask)
                .map(|(c, &m)| if m { c[k] } else { 0.0 })
                .collect();
            let (v, gr) = ssim_weighted(&xs, &ys, &wq, w, h);
            ssim += v / 3.0;
            if let Some(g) = g.as_mut() {
                let s = -wts.rgb * wts.ssim_lambda / 3.0;
                for (px, gv) in g.color.as_mut_slice().iter_mut().zip(&gr) {
                    px[k] += s * gv;
                }
            }
        }
        parts.dssim = 1.0 - ssim;
    }

    // Depth, mask, normals, distortion.
    let n_depth = (0..w * h)
        .filter(|&i| mask[i] && target.depth.as_slice()[i] > 0.0)
        .count()
        .max(1) as f64;
    let n_normal = target
        .normal
        .as_slice()
        .iter()
        .zip(&used)
        .filter(|(n, u)| n.is_some() && **u)
        .count()
        .max(1) as f64;
    for y in 0..h {
        for x in 0..w {
            let a = out.alpha[(x, y)];
            let m = target.mask[(x, y)];
            let dt = target.depth[(x, y)];
            if m && dt > 0.0 && a >= ALPHA_MIN {
                let dr = out.depth[(x, y)];
                let e = dr / a - dt;
                if e.abs() < wts.depth_trunc {
                    parts.depth += e.abs();
                    if let Some(g) = g.as_mut() {
                        let s = wts.depth * e.signum() / n_depth;
                        g.depth[(x, y)] += s / a;
                        g.alpha[(x, y)] += -s * dr / (a * a);
                    }
                }
            }
            let mt = if m { 1.0 } else { 0.0 };
            parts.mask += (a - mt).abs();
            if let Some(g) = g.as_mut() {
                g.alpha[(x, y)] += wts.mask * (a - mt).signum() / np;
            }
            if let Some(nt) = target.normal[(x, y)].filter(|_| used[y * w + x]) {
                let n = out.normal[(x, y)];
                parts.normal += 1.0 - (n[0] * nt.x + n[1] * nt.y + n[2] * nt.z);
                if let Some(g) = g.as_mut() {
                    let s = -wts.normal / n_normal;
                    g.normal[(x, y)] = [s * nt.x, s * nt.y, s * nt.z];
                }
            }
            let d = out.distortion[(x, y)];
            if d > 0.0 {
                parts.distortion += d;
                if let Some(g) = g.as_mut() {
                    g.distortion[(x, y)] = wts.distortion / np;
                }
            }
        }
    }
    parts.depth /= n_depth;
    parts.mask /= np;
    parts.normal /= n_normal;
    parts.distortion /= np;
    parts.total = wts.rgb * ((1.0 - wts.ssim_lambda) * parts.l1 + wts.ssim_lambda * parts.dssim)
        + wts.depth * parts.depth
        + wts.mask * parts.mask
        + wts.normal * parts.normal
        + wts.distortion * parts.distortion;
    (parts, g)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random_case(w: usize, h: usize, seed: u64) -> (RenderOutput, Target) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut r = |a: f64, b: f64| rng.random_range(a..b);
        let mut out = RenderOutput::zeros(w, h);
        let mut target = Target {
            color: Image::filled(w, h, [0.0; 3]),
            depth: Image::filled(w, h, 0.0),
            mask: Image::filled(w, h, false),
            normal: Image::filled(w, h, None),
        };
        for y in 0..h {
            for x in 0..w {
                let a = r(0.1, 0.99);
                out.alpha[(x, y)] = a;
                out.color[(x, y)] = [r(0.0, 1.0), r(0.0, 1.0), r(0.0, 1.0)];
                out.depth[(x, y)] = a * r(0.49, 0.51);
                out.normal[(x, y)] = [r(-0.5, 0.5), r(-0.5, 0.5), r(-1.0, -0.2)];
                out.distortion[(x, y)] = r(0.0, 1e-3);
                let m = r(0.0, 1.0) < 0.7;
                target.mask[(x, y)] = m;
                target.color[(x, y)] = [r(0.0, 1.0), r(0.0, 1.0), r(0.0, 1.0)];
                if m && r(0.0, 1.0) < 0.8 {
                    target.depth[(x, y)] = r(0.49, 0.51);
                    target.normal[(x, y)] = Some(Vec3::new(r(-0.3, 0.3), 0.1, -1.0).normalize());
                }
            }
        }
        (out, target)
    }

    /// Every per-pixel gradient against central differences of the loss.
    #[test]
    fn gradients_match_finite_differences() {
        let (w, h) = (9, 8);
        let (out, target) = random_case(w, h, 3);
        let wts = LossWeights::default();
        let (_, g) = view_loss(&out, &target, &wts, true);
        let g = g.unwrap();
        let eps = 1e-7;
        let f = |o: &RenderOutput| view_loss(o, &target, &wts, false).0.total;
        let mut worst: f64 = 0.0;
        let mut check = |analytic: f64, plus: &RenderOutput, minus: &RenderOutput| {
            let num = (f(plus) - f(minus)) / (2.0 * eps);
            let err = (num - analytic).abs() / (1e-6 + num.abs().max(analytic.abs()));
            worst = worst.max(if (num - analytic).abs() < 1e-6 {
                0.0
            } else {
                err
            });
        };
        for y in 0..h {
            for x in 0..w {
                for k in 0..3 {
                    let (mut p, mut m) = (out.clone(), out.clone());
                    p.color[(x, y)][k] += eps;
                    m.color[(x, y)][k] -= eps;
                    check(g.color[(x, y)][k], &p, &m);
                    let (mut p, mut m) = (out.clone(), out.clone());
                    p.normal[(x, y)][k] += eps;
                    m.normal[(x, y)][k] -= eps;
                    check(g.normal[(x, y)][k], &p, &m);
                }
                let (mut p, mut m) = (out.clone(), out.clone());
                p.alpha[(x, y)] += eps;
                m.alpha[(x, y)] -= eps;
                check(g.alpha[(x, y)], &p, &m);
                let (mut p, mut m) = (out.clone(), out.clone());
                p.depth[(x, y)] += eps;
                m.depth[(x, y)] -= eps;
                check(g.depth[(x, y)], &p, &m);
                let (mut p, mut m) = (out.clone(), out.clone());
                p.distortion[(x, y)] += eps;
                m.distortion[(x, y)] -= eps;
                check(g.distortion[(x, y)], &p, &m);
            }
        }
        assert!(worst < 1e-4, "worst relative gradient error {worst}");
    }

    /// Negative distortion (intersection depths out of order) neither lowers the loss nor
    /// gets a gradient; positive distortion counts in full.
    #[test]
    fn negative_distortion_is_not_rewarded() {
        let (w, h) = (6, 5);
        let (mut out, target) = random_case(w, h, 9);
        let wts = LossWeights::default();
        let (base, _) = view_loss(&out, &target, &wts, true);
        out.distortion[(2, 3)] = -5.0;
        let (neg, g) = view_loss(&out, &target, &wts, true);
        let g = g.unwrap();
        assert_eq!(g.distortion[(2, 3)], 0.0);
        assert!(g.distortion[(1, 1)] > 0.0);
        let old = base.distortion * (w * h) as f64;
        let without = old - neg.distortion * (w * h) as f64;
        assert!(
            neg.distortion >= 0.0 && without > 0.0 && without < 1e-3,
            "{base:?} {neg:?}"
        );
        out.distortion[(2, 3)] = 0.5;
        let (pos, _) = view_loss(&out, &target, &wts, false);
        assert!((pos.distortion - (neg.distortion + 0.5 / (w * h) as f64)).abs() < 1e-12);
    }

    #[test]
    fn box_sums_equal_the_clipped_window_sums() {
        let (w, h) = (13, 9);
        let v: Vec<f64> = (0..w * h)
            .map(|i| ((i * 7919) % 101) as f64 / 100.0 - 0.3)
            .collect();
        for r in [0, 1, 3, 8] {
            let got = box_sum(&v, w, h, r);
            for y in 0..h {
                for x in 0..w {
                    let mut want = 0.0;
                    for yy in y.saturating_sub(r)..(y + r + 1).min(h) {
                        for xx in x.saturating_sub(r)..(x + r + 1).min(w) {
                            want += v[yy * w + xx];
                        }
                    }
                    let g = got[y * w + x];
                    assert!((g - want).abs() < 1e-12, "r {r} ({x}, {y}): {g} vs {want}");
                }
            }
        }
    }

    #[test]
    fn ssim_of_identical_images_is_one_and_loss_zero() {
        let (w, h) = (12, 10);
        let (mut out, target) = random_case(w, h, 5);
        for y in 0..h {
            for x in 0..w {
                let m = target.mask[(x, y)];
                out.alpha[(x, y)] = if m { 1.0 } else { 0.0 };
                out.color[(x, y)] = if m { target.color[(x, y)] } else { [0.0; 3] };
                out.depth[(x, y)] = if m { target.depth[(x, y)] } else { 0.0 };
                let n = target.normal[(x, y)].unwrap_or_else(Vec3::zeros);
                out.normal[(x, y)] = [n.x, n.y, n.z];
                out.distortion[(x, y)] = 0.0;
            }
        }
        let (p, _) = view_loss(&out, &target, &LossWeights::default(), false);
        assert!(
            p.dssim.abs() < 1e-12 && p.l1 == 0.0 && p.mask == 0.0,
            "{p:?}"
        );
        assert!(p.depth.abs() < 1e-12 && p.normal.abs() < 1e-12, "{p:?}");
        assert!(p.total.abs() < 1e-10);
    }
}
