//! The splat model as structure of arrays, in the parametrisation that is optimized (and that the
//! standard 2DGS PLY layout stores): centre in metres (world/object frame), quaternion
//! `(w, x, y, z)` (need not be unit: it is normalised when used), log of the two surfel scales
//! (metres), opacity as a logit, and spherical-harmonic colour coefficients of degree 0 and 1.

use sixdope_geom::{Mat3, Vec3};

use crate::{SH_C0, SH_C1, SplatError};

/// 2D Gaussian surfels, one entry per splat in each array (all arrays have the same length).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SplatModel {
    /// Centres `mu` in the world (object) frame, metres.
    pub means: Vec<[f64; 3]>,
    /// Rotations as quaternions `(w, x, y, z)`, normalised on use; columns of `R(q)` are the
    /// surfel tangents `t_u`, `t_v` and its normal `t_w`.
    pub quats: Vec<[f64; 4]>,
    /// Natural log of the scales `(s_u, s_v)` along `t_u`, `t_v`, scales in metres.
    pub log_scales: Vec<[f64; 2]>,
    /// Opacity logits: opacity `o = 1 / (1 + exp(-logit))`.
    pub opacity_logits: Vec<f64>,
    /// Degree-0 SH coefficients (RGB): colour `= max(0, 0.5 + SH_C0 * f_dc)`, in `[0, 1]` units.
    pub f_dc: Vec<[f64; 3]>,
    /// Degree-1 SH coefficients, in the order of the 3DGS PLY's `f_rest_0..8`: entry `3 c + j`
    /// is basis function `j` of channel `c` (RGB), the bases being `-SH_C1 d_y`, `SH_C1 d_z`,
    /// `-SH_C1 d_x` of the unit direction `d` from the camera centre to the splat centre (world
    /// frame). Empty for a model of degree 0 (view-independent colour, what
    /// [`SplatModel::push`] builds; nothing of degree 1 is computed then), else one entry per
    /// splat (see [`SplatModel::set_sh_degree`]).
    pub f_rest: Vec<[f64; 9]>,
}

/// Colour of one channel from its SH coefficients at viewing direction `d` (unit, world
/// frame), before the clamp at zero.
#[inline]
pub fn sh_channel(f_dc: f64, f_rest: &[f64], d: &[f64; 3]) -> f64 {
    0.5 + SH_C0 * f_dc + SH_C1 * (-d[1] * f_rest[0] + d[2] * f_rest[1] - d[0] * f_rest[2])
}

/// The degree-1 basis `(-SH_C1 d_y, SH_C1 d_z, -SH_C1 d_x)` at unit direction `d`: the
/// derivative of a channel's colour with respect to its three `f_rest` coefficients.
#[inline]
pub fn sh1_basis(d: &[f64; 3]) -> [f64; 3] {
    [-SH_C1 * d[1], SH_C1 * d[2], -SH_C1 * d[0]]
}

/// One splat in natural units, for building models by hand (see [`SplatModel::push`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Splat {
    /// Centre, metres.
    pub mean: [f64; 3],
    /// Quaternion `(w, x, y, z)`.
    pub quat: [f64; 4],
    /// Scales `(s_u, s_v)`, metres (> 0).
    pub scales: [f64; 2],
    /// Opacity in `(0, 1)`.
    pub opacity: f64,
    /// RGB colour in `[0, 1]`.
    pub color: [f64; 3],
}

/// Gradients of a scalar loss with respect to every array of a [`SplatModel`] (same layout and
/// parametrisation: logits, log-scales, raw quaternions), plus the per-splat norm of the
/// image-plane positional gradient used by density control.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SplatGrads {
    /// `dL/d mu`, per metre.
    pub means: Vec<[f64; 3]>,
    /// `dL/d q` for the raw (unnormalised) quaternion.
    pub quats: Vec<[f64; 4]>,
    /// `dL/d log s`.
    pub log_scales: Vec<[f64; 2]>,
    /// `dL/d logit`.
    pub opacity_logits: Vec<f64>,
    /// `dL/d f_dc`.
    pub f_dc: Vec<[f64; 3]>,
    /// `dL/d f_rest` (empty for a model of degree 0).
    pub f_rest: Vec<[f64; 9]>,
    /// `|dL/d pi|`: norm of the gradient with respect to the splat centre moved parallel to the
    /// image plane, in loss per pixel (the "view-space positional gradient" of 3DGS density
    /// control). Zero for splats that were culled.
    pub mean2d_norm: Vec<f64>,
}

impl SplatGrads {
    /// All-zero gradients for `n` splats of degree 0 (`f_rest` empty; [`Self::accumulate`]
    /// takes degree-1 gradients into it as they come).
    pub fn zeros(n: usize) -> Self {
        Self {
            means: vec![[0.0; 3]; n],
            quats: vec![[0.0; 4]; n],
            log_scales: vec![[0.0; 2]; n],
            opacity_logits: vec![0.0; n],
            f_dc: vec![[0.0; 3]; n],
            f_rest: Vec::new(),
            mean2d_norm: vec![0.0; n],
        }
    }

    /// Number of splats.
    pub fn len(&self) -> usize {
        self.means.len()
    }

    /// `true` for no splats.
    pub fn is_empty(&self) -> bool {
        self.means.is_empty()
    }

    /// Adds `other` (same length) into `self`, e.g. to sum gradients over several views.
    pub fn accumulate(&mut self, other: &SplatGrads) -> Result<(), SplatError> {
        if other.len() != self.len() {
            return Err(SplatError::BadGradients(format!(
                "cannot add gradients of {} splats to {}",
                other.len(),
                self.len()
            )));
        }
        fn add<const N: usize>(a: &mut [[f64; N]], b: &[[f64; N]]) {
            for (x, y) in a.iter_mut().zip(b) {
                for k in 0..N {
                    x[k] += y[k];
                }
            }
        }
        add(&mut self.means, &other.means);
        add(&mut self.quats, &other.quats);
        add(&mut self.log_scales, &other.log_scales);
        add(&mut self.f_dc, &other.f_dc);
        if self.f_rest.is_empty() && !other.f_rest.is_empty() {
            self.f_rest = vec![[0.0; 9]; self.len()];
        }
        if !other.f_rest.is_empty() {
            add(&mut self.f_rest, &other.f_rest);
        }
        for (x, y) in self.opacity_logits.iter_mut().zip(&other.opacity_logits) {
            *x += y;
        }
        for (x, y) in self.mean2d_norm.iter_mut().zip(&other.mean2d_norm) {
            *x += y;
        }
        Ok(())
    }
}

/// Logistic sigmoid.
pub fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// Inverse of [`sigmoid`] for `p` in `(0, 1)` (clamped to `[1e-6, 1 - 1e-6]`).
pub fn logit(p: f64) -> f64 {
    let p = p.clamp(1e-6, 1.0 - 1e-6);
    (p / (1.0 - p)).ln()
}

/// Rotation matrix of a quaternion `(w, x, y, z)` (normalised first; identity if it is zero).
pub fn quat_to_matrix(q: &[f64; 4]) -> Mat3 {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    let nonzero = n > 0.0;
    if !nonzero {
        return Mat3::identity();
    }
    let (w, x, y, z) = (q[0] / n, q[1] / n, q[2] / n, q[3] / n);
    Mat3::new(
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - w * z),
        2.0 * (x * z + w * y),
        2.0 * (x * y + w * z),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - w * x),
        2.0 * (x * z - w * y),
        2.0 * (y * z + w * x),
        1.0 - 2.0 * (x * x + y * y),
    )
}

/// Unit quaternion `(w, x, y, z)` of a rotation matrix (Shepperd's method, `w >= 0`).
pub fn matrix_to_quat(r: &Mat3) -> [f64; 4] {
    let tr = r.trace();
    let q = if tr > 0.0 {
        let s = (tr + 1.0).sqrt() * 2.0;
        [
            0.25 * s,
            (r[(2, 1)] - r[(1, 2)]) / s,
            (r[(0, 2)] - r[(2, 0)]) / s,
            (r[(1, 0)] - r[(0, 1)]) / s,
        ]
    } else if r[(0, 0)] > r[(1, 1)] && r[(0, 0)] > r[(2, 2)] {
        let s = (1.0 + r[(0, 0)] - r[(1, 1)] - r[(2, 2)]).sqrt() * 2.0;
        [
            (r[(2, 1)] - r[(1, 2)]) / s,
            0.25 * s,
            (r[(0, 1)] + r[(1, 0)]) / s,
            (r[(0, 2)] + r[(2, 0)]) / s,
        ]
    } else if r[(1, 1)] > r[(2, 2)] {
        let s = (1.0 + r[(1, 1)] - r[(0, 0)] - r[(2, 2)]).sqrt() * 2.0;
        [
            (r[(0, 2)] - r[(2, 0)]) / s,
            (r[(0, 1)] + r[(1, 0)]) / s,
            0.25 * s,
            (r[(1, 2)] + r[(2, 1)]) / s,
        ]
    } else {
        let s = (1.0 + r[(2, 2)] - r[(0, 0)] - r[(1, 1)]).sqrt() * 2.0;
        [
            (r[(1, 0)] - r[(0, 1)]) / s,
            (r[(0, 2)] + r[(2, 0)]) / s,
            (r[(1, 2)] + r[(2, 1)]) / s,
            0.25 * s,
        ]
    };
    if q[0] < 0.0 {
        [-q[0], -q[1], -q[2], -q[3]]
    } else {
        q
    }
}

impl SplatModel {
    /// An empty model.
    pub fn new() -> Self {
        Self::default()
    }

    /// Number of splats.
    pub fn len(&self) -> usize {
        self.means.len()
    }

    /// `true` for no splats.
    pub fn is_empty(&self) -> bool {
        self.means.is_empty()
    }

    /// Appends a splat given in natural units (scales in metres, opacity and colour in `(0, 1)`);
    /// colour is stored as the degree-0 SH coefficient that reproduces it (degree-1 ones zero
    /// in a model of degree 1).
    pub fn push(&mut self, s: Splat) {
        self.means.push(s.mean);
        self.quats.push(s.quat);
        self.log_scales
            .push([s.scales[0].max(1e-12).ln(), s.scales[1].max(1e-12).ln()]);
        self.opacity_logits.push(logit(s.opacity));
        self.f_dc.push([
            (s.color[0] - 0.5) / SH_C0,
            (s.color[1] - 0.5) / SH_C0,
            (s.color[2] - 0.5) / SH_C0,
        ]);
        if !self.f_rest.is_empty() {
            self.f_rest.push([0.0; 9]);
        }
    }

    /// Degree of the SH colour: 0 (`f_rest` empty) or 1.
    pub fn sh_degree(&self) -> u8 {
        u8::from(!self.f_rest.is_empty())
    }

    /// Sets the SH degree: 1 adds zero degree-1 coefficients to a model of degree 0 (same
    /// colours), 0 drops them (the colour seen along every direction becomes the mean one).
    pub fn set_sh_degree(&mut self, degree: u8) {
        if degree == 0 {
            self.f_rest.clear();
        } else if self.f_rest.is_empty() {
            self.f_rest = vec![[0.0; 9]; self.len()];
        }
    }

    /// Opacity of splat `i` in `(0, 1)`.
    pub fn opacity(&self, i: usize) -> f64 {
        sigmoid(self.opacity_logits[i])
    }

    /// Scales `(s_u, s_v)` of splat `i`, metres.
    pub fn scales(&self, i: usize) -> [f64; 2] {
        [self.log_scales[i][0].exp(), self.log_scales[i][1].exp()]
    }

    /// Rotation matrix `R(q)` of splat `i` (world frame from surfel frame).
    pub fn rotation(&self, i: usize) -> Mat3 {
        quat_to_matrix(&self.quats[i])
    }

    /// World-frame unit normal `t_w = t_u x t_v` of splat `i`.
    pub fn normal(&self, i: usize) -> Vec3 {
        self.rotation(i).column(2).into_owned()
    }

    /// View-independent RGB colour of splat `i` in `[0, 1]` (no upper clamp, as in 2DGS): its
    /// degree-0 part, the mean over viewing directions (what a mesh's vertex colours use).
    pub fn color(&self, i: usize) -> [f64; 3] {
        let f = self.f_dc[i];
        [
            (0.5 + SH_C0 * f[0]).max(0.0),
            (0.5 + SH_C0 * f[1]).max(0.0),
            (0.5 + SH_C0 * f[2]).max(0.0),
        ]
    }

    /// RGB colour of splat `i` seen along the unit direction `d` (world frame, from the camera
    /// centre to the splat): degrees 0 and 1, clamped at zero.
    pub fn color_towards(&self, i: usize, d: &[f64; 3]) -> [f64; 3] {
        let Some(rest) = self.f_rest.get(i) else {
            return self.color(i);
        };
        let dc = &self.f_dc[i];
        [0, 1, 2].map(|c| sh_channel(dc[c], &rest[3 * c..3 * c + 3], d).max(0.0))
    }

    /// Checks that all arrays have the same length and hold finite values, and that no
    /// quaternion is (near) zero; the error names the array and the splat.
    pub fn validate(&self) -> Result<(), SplatError> {
        let n = self.means.len();
        let lens = [
            ("quats", self.quats.len()),
            ("log_scales", self.log_scales.len()),
            ("opacity_logits", self.opacity_logits.len()),
            ("f_dc", self.f_dc.len()),
        ];
        for (name, len) in lens {
            if len != n {
                return Err(SplatError::BadModel(format!(
                    "{name} has {len} entries but means has {n}"
                )));
            }
        }
        if !self.f_rest.is_empty() && self.f_rest.len() != n {
            return Err(SplatError::BadModel(format!(
                "f_rest has {} entries but means has {n} (it must be empty or match)",
                self.f_rest.len()
            )));
        }
        fn check(name: &str, vals: impl Iterator<Item = (usize, bool)>) -> Result<(), SplatError> {
            for (i, ok) in vals {
                if !ok {
                    return Err(SplatError::BadModel(format!(
                        "{name} of splat {i} is not finite"
                    )));
                }
            }
            Ok(())
        }
        let fin = |v: &[f64]| v.iter().all(|x| x.is_finite());
        check("means", self.means.iter().map(|v| fin(v)).enumerate())?;
        check("quats", self.quats.iter().map(|v| fin(v)).enumerate())?;
        check(
            "log_scales",
            self.log_scales.iter().map(|v| fin(v)).enumerate(),
        )?;
        check(
            "opacity_logits",
            self.opacity_logits
                .iter()
                .map(|v| v.is_finite())
                .enumerate(),
        )?;
        check("f_dc", self.f_dc.iter().map(|v| fin(v)).enumerate())?;
        check("f_rest", self.f_rest.iter().map(|v| fin(v)).enumerate())?;
        for (i, q) in self.quats.iter().enumerate() {
            let n2 = q.iter().map(|x| x * x).sum::<f64>();
            if n2 < 1e-24 {
                return Err(SplatError::BadModel(format!(
                    "quaternion of splat {i} is zero"
                )));
            }
        }
        for (i, s) in self.log_scales.iter().enumerate() {
            if s[0] > 30.0 || s[1] > 30.0 {
                return Err(SplatError::BadModel(format!(
                    "log scale of splat {i} ({:?}) is absurdly large",
                    s
                )));
            }
        }
        Ok(())
    }

    /// A new model holding splats `indices` of this one, in that order (indices may repeat).
    pub fn select(&self, indices: &[usize]) -> Self {
        Self {
            means: indices.iter().map(|&i| self.means[i]).collect(),
            quats: indices.iter().map(|&i| self.quats[i]).collect(),
            log_scales: indices.iter().map(|&i| self.log_scales[i]).collect(),
            opacity_logits: indices.iter().map(|&i| self.opacity_logits[i]).collect(),
            f_dc: indices.iter().map(|&i| self.f_dc[i]).collect(),
            f_rest: if self.f_rest.is_empty() {
                Vec::new()
            } else {
                indices.iter().map(|&i| self.f_rest[i]).collect()
            },
        }
    }

    /// Appends all splats of `other` (the result has the higher of the two SH degrees).
    pub fn extend(&mut self, other: &SplatModel) {
        let degree = self.sh_degree().max(other.sh_degree());
        self.set_sh_degree(degree);
        self.means.extend_from_slice(&other.means);
        self.quats.extend_from_slice(&other.quats);
        self.log_scales.extend_from_slice(&other.log_scales);
        self.opacity_logits.extend_from_slice(&other.opacity_logits);
        self.f_dc.extend_from_slice(&other.f_dc);
        if degree > 0 {
            if other.f_rest.is_empty() {
                self.f_rest.resize(self.means.len(), [0.0; 9]);
            } else {
                self.f_rest.extend_from_slice(&other.f_rest);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternion_round_trip_and_push() {
        let r = sixdope_geom::so3::exp(&Vec3::new(0.3, -1.2, 2.0));
        let q = matrix_to_quat(&r);
        assert!((quat_to_matrix(&q) - r).norm() < 1e-12);
        let q2 = [q[0] * 3.0, q[1] * 3.0, q[2] * 3.0, q[3] * 3.0];
        assert!((quat_to_matrix(&q2) - r).norm() < 1e-12);
        let mut m = SplatModel::new();
        m.push(Splat {
            mean: [0.0; 3],
            quat: q,
            scales: [0.01, 0.02],
            opacity: 0.7,
            color: [0.2, 0.5, 0.9],
        });
        assert!((m.opacity(0) - 0.7).abs() < 1e-12);
        assert!((m.scales(0)[1] - 0.02).abs() < 1e-12);
        assert!((m.color(0)[2] - 0.9).abs() < 1e-12);
        assert!(m.validate().is_ok());
    }

    #[test]
    fn validate_names_the_problem() {
        let mut m = SplatModel::new();
        m.push(Splat {
            mean: [0.0; 3],
            quat: [1.0, 0.0, 0.0, 0.0],
            scales: [0.01, 0.02],
            opacity: 0.7,
            color: [0.2, 0.5, 0.9],
        });
        let mut bad = m.clone();
        bad.means[0][1] = f64::NAN;
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("means") && e.contains("splat 0"), "{e}");
        let mut bad = m.clone();
        bad.quats[0] = [0.0; 4];
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("quaternion")
        );
        let mut bad = m.clone();
        bad.f_dc.push([0.0; 3]);
        assert!(bad.validate().unwrap_err().to_string().contains("f_dc"));
        let mut bad = m.clone();
        bad.set_sh_degree(1);
        bad.f_rest[0][4] = f64::INFINITY;
        assert!(bad.validate().unwrap_err().to_string().contains("f_rest"));
        bad.f_rest.push([0.0; 9]);
        assert!(bad.validate().unwrap_err().to_string().contains("f_rest"));
    }

    #[test]
    fn sh_degree_follows_f_rest_through_push_select_and_extend() {
        let s = Splat {
            mean: [0.0; 3],
            quat: [1.0, 0.0, 0.0, 0.0],
            scales: [0.01, 0.02],
            opacity: 0.7,
            color: [0.2, 0.5, 0.9],
        };
        let mut a = SplatModel::new();
        a.push(s);
        assert_eq!((a.sh_degree(), a.f_rest.len()), (0, 0));
        let mut b = a.clone();
        b.set_sh_degree(1);
        b.push(s);
        b.f_rest[1][0] = -0.5;
        assert_eq!(
            b.f_rest,
            vec![[0.0; 9], [-0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]]
        );
        // Same colour along any direction while the degree-1 part is zero.
        let d = [0.6, 0.0, 0.8];
        assert_eq!(b.color_towards(0, &d), a.color(0));
        // Red along +y: 0.2 - SH_C1 * d_y * f_rest_0; the other channels keep their colour.
        let c1 = b.color_towards(1, &[0.0, 1.0, 0.0]);
        assert!((c1[0] - (0.2 + SH_C1 * 0.5)).abs() < 1e-12 && (c1[2] - 0.9).abs() < 1e-12);
        assert_eq!(b.select(&[1, 1]).f_rest.len(), 2);
        assert!(a.select(&[0]).f_rest.is_empty());
        let mut c = a.clone();
        c.extend(&b);
        assert_eq!(c.sh_degree(), 1);
        assert_eq!(c.f_rest.len(), 3);
        assert_eq!(c.f_rest[2], b.f_rest[1]);
        b.extend(&a);
        assert_eq!(b.f_rest.len(), 3);
        assert!(b.validate().is_ok() && c.validate().is_ok());
        b.set_sh_degree(0);
        assert!(b.f_rest.is_empty());
    }
}
