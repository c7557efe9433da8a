//! Per-splat work of the rasterizer: from model parameters and camera to the 2DGS ray transform
//! `M`, projected centre, conservative pixel bounding box, colour and camera-facing normal; and the
//! chain rule back from per-splat gradients of those quantities to the model parameters and the
//! camera twist.

use rayon::prelude::*;
use sixdope_geom::{Mat3, Vec3};

use crate::light::CameraLight;
use crate::model::{SplatModel, sh_channel, sh1_basis, sigmoid};
use crate::{MIN_ALPHA, NEAR_PLANE, SH_C0, SH_C1};

/// A splat as the per-pixel loop needs it.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Projected {
    /// Index of the splat in the model.
    pub idx: u32,
    /// Inclusive pixel bounding box `[x0, y0, x1, y1]` in the view.
    pub bbox: [u32; 4],
    /// `M = K [t_u s_u, t_v s_v, mu_c]`, row-major.
    pub m: [f64; 9],
    /// Pinhole projection of the centre, in the `x + 0.5` sample coordinates.
    pub mean2d: [f64; 2],
    /// Opacity in `(0, 1)`.
    pub opacity: f64,
    /// Pairs with `min(u^2 + v^2, 2 d^2)` above this cannot reach alpha `1/255` (conservative).
    pub m_cut: f64,
    /// Colour in this view: [`SplatModel::color_towards`] the viewing direction, times the
    /// light's shade at the camera-facing normal.
    pub color: [f64; 3],
    /// Camera-frame unit normal, flipped to face the camera.
    pub normal: [f64; 3],
    /// Centre depth `mu_c.z`, metres (the compositing order).
    pub depth: f64,
    /// Quadratic form `Q = M^-T diag(1, 1, -m_cut) M^-1` of the cut-off conic in homogeneous
    /// sample coordinates, `[Q00, Q01, Q02, Q11, Q12, Q22]`: `P^T Q P <= 0` exactly where
    /// `u^2 + v^2 <= m_cut`. `None` when `M` is ill-conditioned or the conic is not an ellipse
    /// in `p_x` (`Q00` not clearly positive): rows then use the whole box.
    pub conic: Option<[f64; 6]>,
    /// `1 / (2 Q00)`, for the chord of each row.
    pub inv_2q00: f64,
}

/// Camera-frame quantities of one splat.
pub(crate) struct Frame {
    /// Scales `s_u, s_v`.
    pub s: [f64; 2],
    /// `R_c e_u s_u`.
    pub tu: Vec3,
    /// `R_c e_v s_v`.
    pub tv: Vec3,
    /// Unflipped camera-frame normal `R_c e_w`.
    pub n: Vec3,
    /// Centre in the camera frame.
    pub mu_c: Vec3,
    /// +1 or -1: the sign that makes the normal face the camera.
    pub flip: f64,
}

pub(crate) fn frame(model: &SplatModel, i: usize, r_cw: &Mat3, t_cw: &Vec3) -> Frame {
    let r = model.rotation(i);
    let s = model.scales(i);
    let rc = r_cw * r;
    let mu = Vec3::from(model.means[i]);
    let mu_c = r_cw * mu + t_cw;
    let n: Vec3 = rc.column(2).into_owned();
    let flip = if n.dot(&mu_c) > 0.0 { -1.0 } else { 1.0 };
    Frame {
        s,
        tu: rc.column(0) * s[0],
        tv: rc.column(1) * s[1],
        n,
        mu_c,
        flip,
    }
}

/// Unit direction from the camera centre to a splat centre, world frame, from the centre in the
/// camera frame: `R_cw^T mu_c / |mu_c|` (the SH viewing direction).
fn view_dir(r_cw: &Mat3, mu_c: &Vec3) -> [f64; 3] {
    let d = r_cw.transpose() * mu_c / mu_c.norm();
    [d.x, d.y, d.z]
}

/// The unshaded colour of splat `i` in this view (degree 0, or degree 1 towards the camera).
fn base_color(model: &SplatModel, i: usize, r_cw: &Mat3, mu_c: &Vec3) -> [f64; 3] {
    if model.f_rest.is_empty() {
        model.color(i)
    } else {
        model.color_towards(i, &view_dir(r_cw, mu_c))
    }
}

fn row(m: &Mat3, r: usize) -> [f64; 3] {
    [m[(r, 0)], m[(r, 1)], m[(r, 2)]]
}

/// Projects every splat; `None` entries are culled (behind the near plane, too transparent, or
/// off the view).
pub(crate) fn project_all(
    model: &SplatModel,
    k: &Mat3,
    r_cw: &Mat3,
    t_cw: &Vec3,
    light: &CameraLight,
    width: usize,
    height: usize,
) -> Vec<Option<Projected>> {
    (0..model.len())
        .into_par_iter()
        .map(|i| project_one(model, i, k, r_cw, t_cw, light, width, height))
        .collect()
}

#[allow(clippy::too_many_arguments)]
fn project_one(
    model: &SplatModel,
    i: usize,
    k: &Mat3,
    r_cw: &Mat3,
    t_cw: &Vec3,
    light: &CameraLight,
    width: usize,
    height: usize,
) -> Option<Projected> {
    let opacity = sigmoid(model.opacity_logits[i]);
    // alpha = min(0.99, o G) >= 1/255 needs o G >= 1/255, i.e. m <= 2 ln(255 o).
    if opacity < MIN_ALPHA {
        return None;
    }
    let f = frame(model, i, r_cw, t_cw);
    let in_front = f.mu_c.z >= NEAR_PLANE;
    if !in_front {
        return None;
    }
    let mut cols = Mat3::zeros();
    cols.set_column(0, &f.tu);
    cols.set_column(1, &f.tv);
    cols.set_column(2, &f.mu_c);
    let m = k * cols;
    let m_max = 2.0 * (opacity / MIN_ALPHA).ln();
    let m_cut = m_max * (1.0 + 1e-9) + 1e-9;
    let mean2d = [m[(0, 2)] / m[(2, 2)], m[(1, 2)] / m[(2, 2)]];
    // Screen extent in sample coordinates: union of the circle of the 2D filter and the image
    // of the disk u^2 + v^2 <= m_max (an ellipse when the disk lies wholly in front).
    let rad = (m_max * 0.5).sqrt();
    let (mut lo_x, mut hi_x) = (mean2d[0] - rad, mean2d[0] + rad);
    let (mut lo_y, mut hi_y) = (mean2d[1] - rad, mean2d[1] + rad);
    let r = m_max.sqrt();
    let sc = |v: [f64; 3]| [v[0] * r, v[1] * r, v[2]];
    let a = sc(row(&m, 0));
    let b = sc(row(&m, 1));
    let c = sc(row(&m, 2));
    let dot = |p: [f64; 3], q: [f64; 3]| p[2] * q[2] - p[0] * q[0] - p[1] * q[1];
    let cdc = dot(c, c);
    if cdc > 1e-12 * c[2] * c[2] {
        for (row_v, lo, hi) in [(a, &mut lo_x, &mut hi_x), (b, &mut lo_y, &mut hi_y)] {
            let mean = dot(row_v, c) / cdc;
            let ext = (mean * mean - dot(row_v, row_v) / cdc).max(0.0).sqrt();
            *lo = lo.min(mean - ext);
            *hi = hi.max(mean + ext);
        }
    } else {
        // The disk reaches the camera plane: its image is unbounded.
        lo_x = f64::NEG_INFINITY;
        hi_x = f64::INFINITY;
        lo_y = f64::NEG_INFINITY;
        hi_y = f64::INFINITY;
    }
    // Pixel x is sampled at x + 0.5; widen by one pixel against rounding.
    let to_range = |lo: f64, hi: f64, n: usize| -> Option<(u32, u32)> {
        let a = (lo - 0.5).ceil() - 1.0;
        let b = (hi - 0.5).floor() + 1.0;
        let a = a.max(0.0);
        let b = b.min(n as f64 - 1.0);
        let nonempty = a <= b;
        if !nonempty {
            return None;
        }
        Some((a as u32, b as u32))
    };
    let (x0, x1) = to_range(lo_x, hi_x, width)?;
    let (y0, y1) = to_range(lo_y, hi_y, height)?;
    let nf = f.n * f.flip;
    let conic = cutoff_conic(&m, m_cut).filter(|q| {
        let qmax = q.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        q[0] > 1e-9 * qmax
    });
    let inv_2q00 = conic.map_or(0.0, |q| 0.5 / q[0]);
    let shade = light.shade(&nf);
    let base = base_color(model, i, r_cw, &f.mu_c);
    Some(Projected {
        idx: i as u32,
        bbox: [x0, y0, x1, y1],
        m: [
            m[(0, 0)],
            m[(0, 1)],
            m[(0, 2)],
            m[(1, 0)],
            m[(1, 1)],
            m[(1, 2)],
            m[(2, 0)],
            m[(2, 1)],
            m[(2, 2)],
        ],
        mean2d,
        opacity,
        m_cut,
        color: base.map(|c| c * shade),
        normal: [nf.x, nf.y, nf.z],
        depth: f.mu_c.z,
        conic,
        inv_2q00,
    })
}

fn cutoff_conic(m: &Mat3, m_cut: f64) -> Option<[f64; 6]> {
    let scale = m.row(0).norm() * m.row(1).norm() * m.row(2).norm();
    let conditioned = m.determinant().abs() > 1e-9 * scale;
    if !conditioned {
        return None;
    }
    let inv = m.try_inverse()?;
    let d = Mat3::from_diagonal(&Vec3::new(1.0, 1.0, -m_cut));
    let q = inv.transpose() * d * inv;
    let qv = [
        q[(0, 0)],
        q[(0, 1)],
        q[(0, 2)],
        q[(1, 1)],
        q[(1, 2)],
        q[(2, 2)],
    ];
    if qv.iter().all(|v| v.is_finite()) {
        Some(qv)
    } else {
        None
    }
}

/// Per-splat gradient of the loss with respect to the projected quantities.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct ProjGrad {
    /// `dL/dM`, row-major.
    pub m: [f64; 9],
    /// `dL/d opacity`.
    pub opacity: f64,
    /// `dL/d colour`.
    pub color: [f64; 3],
    /// `dL/d (flipped camera-frame normal)`.
    pub normal: [f64; 3],
}

impl ProjGrad {
    pub(crate) fn add(&mut self, o: &ProjGrad) {
        for k in 0..9 {
            self.m[k] += o.m[k];
        }
        self.opacity += o.opacity;
        for k in 0..3 {
            self.color[k] += o.color[k];
            self.normal[k] += o.normal[k];
        }
    }
}

/// Chain rule of one splat. Returns the parameter gradients (written into `out` at `i`) and the
/// splat's contribution to the camera twist gradient `[rho; phi]`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn backward_one(
    model: &SplatModel,
    i: usize,
    g: &ProjGrad,
    k: &Mat3,
    r_cw: &Mat3,
    t_cw: &Vec3,
    light: &CameraLight,
    out: &mut ParamGrad,
) -> [f64; 6] {
    let f = frame(model, i, r_cw, t_cw);
    // Shading: colour = base * shade(n_f), n_f = flip * n; the shade's gradient reaches the
    // light's `w` and the flipped normal.
    let nf = f.n * f.flip;
    let shade = light.shade(&nf);
    let mut g_nf = Vec3::from(g.normal);
    if light.lit(&nf) {
        let base = base_color(model, i, r_cw, &f.mu_c);
        let g_shade: f64 = (0..3).map(|c| g.color[c] * base[c]).sum();
        let gw = nf * g_shade;
        out.light = [gw.x, gw.y, gw.z];
        g_nf += light.w * g_shade;
    }
    let g_color = g.color.map(|c| c * shade);
    let gm = Mat3::new(
        g.m[0], g.m[1], g.m[2], g.m[3], g.m[4], g.m[5], g.m[6], g.m[7], g.m[8],
    );
    let gx = k.transpose() * gm;
    let g_tu: Vec3 = gx.column(0).into_owned();
    let g_tv: Vec3 = gx.column(1).into_owned();
    let g_mu_c: Vec3 = gx.column(2).into_owned();
    let g_n = g_nf * f.flip;
    // Camera twist (left perturbation): d mu_c = rho + phi x mu_c, d t = phi x t for t_u, t_v, n.
    let g_phi = f.mu_c.cross(&g_mu_c) + f.tu.cross(&g_tu) + f.tv.cross(&g_tv) + f.n.cross(&g_n);
    // World parameters.
    let rt = r_cw.transpose();
    let g_mu = rt * g_mu_c;
    let mut g_r = Mat3::zeros();
    g_r.set_column(0, &(rt * g_tu * f.s[0]));
    g_r.set_column(1, &(rt * g_tv * f.s[1]));
    g_r.set_column(2, &(rt * g_n));
    out.means = [g_mu.x, g_mu.y, g_mu.z];
    out.log_scales = [g_tu.dot(&f.tu), g_tv.dot(&f.tv)];
    out.quats = quat_backward(&model.quats[i], &g_r);
    let o = sigmoid(model.opacity_logits[i]);
    out.opacity_logit = g.opacity * o * (1.0 - o);
    // Image-plane positional gradient: move mu_c by (z/fx dpx, z/fy dpy, 0).
    let z = f.mu_c.z;
    let gpx = g_mu_c.x * z / k[(0, 0)];
    let gpy = g_mu_c.y * z / k[(1, 1)];
    out.mean2d_norm = (gpx * gpx + gpy * gpy).sqrt();
    let fdc = &model.f_dc[i];
    let Some(rest) = model.f_rest.get(i) else {
        // Degree 0.
        for (c, f) in fdc.iter().enumerate() {
            if 0.5 + SH_C0 * f > 0.0 {
                out.f_dc[c] = g_color[c] * SH_C0;
            }
        }
        return [g_mu_c.x, g_mu_c.y, g_mu_c.z, g_phi.x, g_phi.y, g_phi.z];
    };
    // Degree 1: SH at the viewing direction d = R_cw^T mu_c / |mu_c|.
    let d = view_dir(r_cw, &f.mu_c);
    let basis = sh1_basis(&d);
    let mut g_d = Vec3::zeros();
    for c in 0..3 {
        let rc = &rest[3 * c..3 * c + 3];
        if sh_channel(fdc[c], rc, &d) <= 0.0 {
            continue;
        }
        let gc = g_color[c];
        out.f_dc[c] = gc * SH_C0;
        for (o, b) in out.f_rest[3 * c..3 * c + 3].iter_mut().zip(basis) {
            *o = gc * b;
        }
        g_d += Vec3::new(-rc[2], -rc[0], rc[1]) * (gc * SH_C1);
    }
    // d depends on mu - c_w (c_w the camera centre): a camera twist moves c_w by -R_cw^T rho and
    // leaves d unchanged under phi, so the direction's gradient reaches mu and rho only.
    let mut g_rho_dir = Vec3::zeros();
    if g_d != Vec3::zeros() {
        let r = f.mu_c.norm();
        let dc = f.mu_c / r;
        let g_dc = r_cw * g_d;
        g_rho_dir = (g_dc - dc * dc.dot(&g_dc)) / r;
        let g_mu_dir = rt * g_rho_dir;
        for k in 0..3 {
            out.means[k] += g_mu_dir[k];
        }
    }
    let g_rho = g_mu_c + g_rho_dir;
    [g_rho.x, g_rho.y, g_rho.z, g_phi.x, g_phi.y, g_phi.z]
}

/// Parameter gradients of one splat.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct ParamGrad {
    pub means: [f64; 3],
    pub quats: [f64; 4],
    pub log_scales: [f64; 2],
    pub opacity_logit: f64,
    pub f_dc: [f64; 3],
    pub f_rest: [f64; 9],
    pub mean2d_norm: f64,
    /// `dL/dw` of the camera light through this splat's shade.
    pub light: [f64; 3],
}

/// `dL/dq` for the raw quaternion given `dL/dR` of `R(q / |q|)`.
fn quat_backward(q: &[f64; 4], g: &Mat3) -> [f64; 4] {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    let (w, x, y, z) = (q[0] / n, q[1] / n, q[2] / n, q[3] / n);
    let gw = 2.0
        * (-z * g[(0, 1)] + y * g[(0, 2)] + z * g[(1, 0)] - x * g[(1, 2)] - y * g[(2, 0)]
            + x * g[(2, 1)]);
    let gx = 2.0
        * (y * g[(0, 1)] + z * g[(0, 2)] + y * g[(1, 0)] - 2.0 * x * g[(1, 1)] - w * g[(1, 2)]
            + z * g[(2, 0)]
            + w * g[(2, 1)]
            - 2.0 * x * g[(2, 2)]);
    let gy = 2.0
        * (-2.0 * y * g[(0, 0)] + x * g[(0, 1)] + w * g[(0, 2)] + x * g[(1, 0)] + z * g[(1, 2)]
            - w * g[(2, 0)]
            + z * g[(2, 1)]
            - 2.0 * y * g[(2, 2)]);
    let gz = 2.0
        * (-2.0 * z * g[(0, 0)] - w * g[(0, 1)] + x * g[(0, 2)] + w * g[(1, 0)]
            - 2.0 * z * g[(1, 1)]
            + y * g[(1, 2)]
            + x * g[(2, 0)]
            + y * g[(2, 1)]);
    let gh = [gw, gx, gy, gz];
    let qh = [w, x, y, z];
    let d: f64 = (0..4).map(|k| gh[k] * qh[k]).sum();
    [
        (gh[0] - qh[0] * d) / n,
        (gh[1] - qh[1] * d) / n,
        (gh[2] - qh[2] * d) / n,
        (gh[3] - qh[3] * d) / n,
    ]
}
