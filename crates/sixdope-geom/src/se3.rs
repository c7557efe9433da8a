//! SE(3): rigid transforms as rotation matrix + translation, with exp/log on twists, the left
//! Jacobian, the adjoint and geodesic interpolation. This is the untyped math; see
//! [`crate::frames`] for transforms tagged with their source and target frames.

use std::ops::Mul;

use crate::{GeomError, Mat3, Mat4, Mat6, Vec3, Vec6, so3};

/// A rigid transform `p' = R p + t`. Twists are `[rho; phi]` (translation part first).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Se3 {
    /// Rotation matrix (orthonormal, determinant +1).
    pub rotation: Mat3,
    /// Translation in metres.
    pub translation: Vec3,
}

impl Default for Se3 {
    fn default() -> Self {
        Self::identity()
    }
}

impl Se3 {
    /// The identity transform.
    pub fn identity() -> Self {
        Self {
            rotation: Mat3::identity(),
            translation: Vec3::zeros(),
        }
    }

    /// Builds from parts; the rotation is trusted to be orthonormal.
    pub fn new(rotation: Mat3, translation: Vec3) -> Self {
        Self {
            rotation,
            translation,
        }
    }

    /// Pure translation.
    pub fn from_translation(t: Vec3) -> Self {
        Self::new(Mat3::identity(), t)
    }

    /// Validates a homogeneous 4x4 matrix read from outside (finite, last row `0 0 0 1`,
    /// rotation orthonormal to 1e-3) and re-orthonormalises its rotation block.
    pub fn from_matrix(m: &Mat4) -> Result<Self, GeomError> {
        if m.iter().any(|v| !v.is_finite()) {
            return Err(GeomError::NotRigid("non-finite entry".into()));
        }
        let last = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]];
        if last[0].abs() > 1e-6 || last[1].abs() > 1e-6 || last[2].abs() > 1e-6 {
            return Err(GeomError::NotRigid(format!(
                "last row {last:?} is not 0 0 0 1"
            )));
        }
        if (last[3] - 1.0).abs() > 1e-6 {
            return Err(GeomError::NotRigid(format!(
                "last row {last:?} is not 0 0 0 1"
            )));
        }
        let r: Mat3 = m.fixed_view::<3, 3>(0, 0).into_owned();
        let err = (r.transpose() * r - Mat3::identity()).norm();
        if err > 1e-3 || r.determinant() < 0.0 {
            return Err(GeomError::NotRigid(format!(
                "rotation block is not a rotation (|R^T R - I| = {err:.2e}, det = {:.3})",
                r.determinant()
            )));
        }
        Ok(Self::new(
            so3::orthonormalize(&r),
            m.fixed_view::<3, 1>(0, 3).into_owned(),
        ))
    }

    /// Homogeneous 4x4 matrix.
    pub fn to_matrix(&self) -> Mat4 {
        let mut m = Mat4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.rotation);
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }

    /// Inverse transform.
    pub fn inverse(&self) -> Self {
        let rt = self.rotation.transpose();
        Self::new(rt, -(rt * self.translation))
    }

    /// Applies the transform to a point.
    pub fn transform_point(&self, p: &Vec3) -> Vec3 {
        self.rotation * p + self.translation
    }

    /// Applies only the rotation (for directions and normals).
    pub fn transform_vector(&self, v: &Vec3) -> Vec3 {
        self.rotation * v
    }

    /// Exponential map of a twist `[rho; phi]`.
    pub fn exp(xi: &Vec6) -> Self {
        let rho = xi.fixed_rows::<3>(0).into_owned();
        let phi = xi.fixed_rows::<3>(3).into_owned();
        Self::new(so3::exp(&phi), so3::left_jacobian(&phi) * rho)
    }

    /// Logarithm map, inverse of [`Se3::exp`] (rotation angle in `[0, pi]`).
    pub fn log(&self) -> Vec6 {
        let phi = so3::log(&self.rotation);
        let rho = so3::left_jacobian_inv(&phi) * self.translation;
        let mut xi = Vec6::zeros();
        xi.fixed_rows_mut::<3>(0).copy_from(&rho);
        xi.fixed_rows_mut::<3>(3).copy_from(&phi);
        xi
    }

    /// Applies a left perturbation: `exp(xi) * self`.
    pub fn perturbed_left(&self, xi: &Vec6) -> Self {
        Self::exp(xi) * *self
    }

    /// Adjoint `Ad(T)` with `T exp(xi) T^-1 = exp(Ad(T) xi)`.
    pub fn adjoint(&self) -> Mat6 {
        let mut a = Mat6::zeros();
        a.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.rotation);
        a.fixed_view_mut::<3, 3>(3, 3).copy_from(&self.rotation);
        a.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(so3::hat(&self.translation) * self.rotation));
        a
    }

    /// Left Jacobian of SE(3): `exp(xi + d) ~ exp(J_l(xi) d) exp(xi)`.
    pub fn left_jacobian(xi: &Vec6) -> Mat6 {
        let rho = xi.fixed_rows::<3>(0).into_owned();
        let phi = xi.fixed_rows::<3>(3).into_owned();
        let jl = so3::left_jacobian(&phi);
        let q = q_matrix(&rho, &phi);
        let mut j = Mat6::zeros();
        j.fixed_view_mut::<3, 3>(0, 0).copy_from(&jl);
        j.fixed_view_mut::<3, 3>(3, 3).copy_from(&jl);
        j.fixed_view_mut::<3, 3>(0, 3).copy_from(&q);
        j
    }

    /// Geodesic interpolation: `s = 0` gives `self`, `s = 1` gives `other`.
    pub fn interpolate(&self, other: &Se3, s: f64) -> Self {
        let delta = (*other * self.inverse()).log();
        Self::exp(&(delta * s)) * *self
    }

    /// Rotation angle of the transform in radians.
    pub fn angle(&self) -> f64 {
        so3::log(&self.rotation).norm()
    }

    /// `true` when every entry is finite.
    pub fn is_finite(&self) -> bool {
        self.rotation.iter().all(|v| v.is_finite())
            && self.translation.iter().all(|v| v.is_finite())
    }
}

impl Mul for Se3 {
    type Output = Se3;
    fn mul(self, rhs: Se3) -> Se3 {
        Se3::new(
            self.rotation * rhs.rotation,
            self.rotation * rhs.translation + self.translation,
        )
    }
}

/// The `Q` block of the SE(3) left Jacobian (Barfoot, State Estimation for Robotics, eq. 7.86).
fn q_matrix(rho: &Vec3, phi: &Vec3) -> Mat3 {
    let th2 = phi.norm_squared();
    let th = th2.sqrt();
    let p = so3::hat(phi);
    let r = so3::hat(rho);
    let (c1, c2, c3) = if th < 1e-4 {
        (
            1.0 / 6.0 - th2 / 120.0,
            1.0 / 24.0 - th2 / 720.0,
            1.0 / 120.0 - th2 / 2520.0,
        )
    } else {
        let (s, c) = th.sin_cos();
        (
            (th - s) / (th2 * th),
            (th2 + 2.0 * c - 2.0) / (2.0 * th2 * th2),
            (2.0 * th - 3.0 * s + th * c) / (2.0 * th2 * th2 * th),
        )
    };
    let pr = p * r;
    let rp = r * p;
    let prp = pr * p;
    r * 0.5 + (pr + rp + prp) * c1 + (p * pr + rp * p - prp * 3.0) * c2 + (prp * p + p * prp) * c3
}

#[cfg(test)]
mod tests {
    use super::*;

    fn twists() -> Vec<Vec6> {
        vec![
            Vec6::zeros(),
            Vec6::new(0.1, -0.2, 0.3, 1e-8, 2e-8, -1e-8),
            Vec6::new(0.5, 0.1, -0.3, 0.2, -0.4, 0.1),
            Vec6::new(-1.0, 2.0, 0.5, 1.5, 0.3, -1.0),
        ]
    }

    #[test]
    fn exp_log_round_trip_and_inverse() {
        for xi in twists() {
            let t = Se3::exp(&xi);
            assert!((t.log() - xi).norm() < 1e-9, "{xi:?}");
            let id = t * t.inverse();
            assert!((id.to_matrix() - Mat4::identity()).norm() < 1e-12);
            let m = Se3::from_matrix(&t.to_matrix()).expect("rigid");
            assert!((m.to_matrix() - t.to_matrix()).norm() < 1e-12);
        }
    }

    #[test]
    fn left_jacobian_matches_finite_differences() {
        let h = 1e-6;
        for xi in twists() {
            let j = Se3::left_jacobian(&xi);
            let t_inv = Se3::exp(&xi).inverse();
            for i in 0..6 {
                let mut d = Vec6::zeros();
                d[i] = h;
                let num = ((Se3::exp(&(xi + d)) * t_inv).log()
                    - (Se3::exp(&(xi - d)) * t_inv).log())
                    / (2.0 * h);
                assert!(
                    (num - j.column(i)).norm() < 1e-6,
                    "xi={xi:?} col {i}: num {num:?} vs {:?}",
                    j.column(i)
                );
            }
        }
    }

    #[test]
    fn adjoint_identity() {
        let t = Se3::exp(&Vec6::new(0.3, -0.1, 0.2, 0.4, 0.2, -0.6));
        let xi = Vec6::new(0.05, 0.02, -0.01, 0.03, -0.02, 0.01);
        let lhs = t * Se3::exp(&xi) * t.inverse();
        let rhs = Se3::exp(&(t.adjoint() * xi));
        assert!((lhs.to_matrix() - rhs.to_matrix()).norm() < 1e-12);
    }

    #[test]
    fn interpolation_end_points_and_midpoint() {
        let a = Se3::exp(&Vec6::new(0.1, 0.2, 0.3, 0.1, 0.0, 0.0));
        let b = Se3::exp(&Vec6::new(0.3, 0.0, 0.3, 0.5, 0.0, 0.0));
        assert!((a.interpolate(&b, 0.0).to_matrix() - a.to_matrix()).norm() < 1e-12);
        assert!((a.interpolate(&b, 1.0).to_matrix() - b.to_matrix()).norm() < 1e-12);
        let m = a.interpolate(&b, 0.5);
        assert!((so3::angle_between(&m.rotation, &a.rotation) - 0.2).abs() < 1e-9);
    }

    #[test]
    fn from_matrix_rejects_bad_input() {
        let mut m = Mat4::identity();
        m[(0, 0)] = f64::NAN;
        assert!(Se3::from_matrix(&m).is_err());
        let mut m = Mat4::identity();
        m[(3, 0)] = 1.0;
        assert!(Se3::from_matrix(&m).is_err());
        let mut m = Mat4::identity();
        m[(0, 0)] = 2.0;
        assert!(Se3::from_matrix(&m).is_err());
        let mut m = Mat4::identity();
        m[(0, 0)] = -1.0;
        assert!(Se3::from_matrix(&m).is_err());
    }
}
