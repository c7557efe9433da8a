//! SO(3): the rotation group. Exponential and logarithm maps between rotation vectors (axis times
//! angle, radians) and rotation matrices, and the left/right Jacobians needed for Gauss-Newton on
//! manifolds. Small-angle branches use Taylor series so everything is smooth through zero.

use crate::{Mat3, Vec3};

/// Below this angle (radians) the Taylor expansions are used.
const SMALL_ANGLE: f64 = 1e-5;

/// Skew-symmetric matrix `[w]x` with `[w]x * v = w x v`.
pub fn hat(w: &Vec3) -> Mat3 {
    Mat3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
}

/// Inverse of [`hat`]: the vector of a skew-symmetric matrix (the antisymmetric part is used).
pub fn vee(m: &Mat3) -> Vec3 {
    Vec3::new(
        m[(2, 1)] - m[(1, 2)],
        m[(0, 2)] - m[(2, 0)],
        m[(1, 0)] - m[(0, 1)],
    ) * 0.5
}

/// Exponential map: rotation vector `phi` (radians) to a rotation matrix (Rodrigues' formula).
pub fn exp(phi: &Vec3) -> Mat3 {
    let theta2 = phi.norm_squared();
    let theta = theta2.sqrt();
    let k = hat(phi);
    let (a, b) = if theta < SMALL_ANGLE {
        (1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0)
    } else {
        (theta.sin() / theta, (1.0 - theta.cos()) / theta2)
    };
    Mat3::identity() + k * a + k * k * b
}

/// Logarithm map: rotation matrix to rotation vector with angle in `[0, pi]`.
///
/// The input is assumed orthonormal; near `pi` the axis is recovered from the symmetric part.
pub fn log(r: &Mat3) -> Vec3 {
    let cos = ((r.trace() - 1.0) * 0.5).clamp(-1.0, 1.0);
    let sin_axis = vee(r);
    // atan2 keeps full precision near 0 and near pi, where acos alone does not.
    let theta = sin_axis.norm().atan2(cos);
    if theta < SMALL_ANGLE {
        // R ~ I + [phi]x
        return sin_axis * (1.0 + theta * theta / 6.0);
    }
    if std::f64::consts::PI - theta < 1e-6 {
        // R ~ 2 a a^T - I: take the largest diagonal entry for a stable axis.
        let s = (r + Mat3::identity()) * 0.5;
        let i = (0..3)
            .max_by(|&a, &b| s[(a, a)].total_cmp(&s[(b, b)]))
            .unwrap_or(0);
        let mut axis = s.column(i).into_owned() / s[(i, i)].max(1e-300).sqrt();
        axis.normalize_mut();
        // Fix the sign using the (tiny) antisymmetric part when available.
        if sin_axis.dot(&axis) < 0.0 {
            axis = -axis;
        }
        return axis * theta;
    }
    sin_axis * (theta / theta.sin())
}

/// Left Jacobian `J_l(phi)`: `exp(phi + d) ~ exp(J_l(phi) d) exp(phi)` for small `d`.
pub fn left_jacobian(phi: &Vec3) -> Mat3 {
    let theta2 = phi.norm_squared();
    let theta = theta2.sqrt();
    let k = hat(phi);
    let (a, b) = if theta < SMALL_ANGLE {
        (0.5 - theta2 / 24.0, 1.0 / 6.0 - theta2 / 120.0)
    } else {
        (
            (1.0 - theta.cos()) / theta2,
            (theta - theta.sin()) / (theta2 * theta),
        )
    };
    Mat3::identity() + k * a + k * k * b
}

/// Inverse of the left Jacobian.
pub fn left_jacobian_inv(phi: &Vec3) -> Mat3 {
    let theta2 = phi.norm_squared();
    let theta = theta2.sqrt();
    let k = hat(phi);
    let c = if theta < SMALL_ANGLE {
        1.0 / 12.0 + theta2 / 720.0
    } else {
        (1.0 - theta * theta.sin() / (2.0 * (1.0 - theta.cos()))) / theta2
    };
    Mat3::identity() - k * 0.5 + k * k * c
}

/// Right Jacobian `J_r(phi) = J_l(-phi)`: `exp(phi + d) ~ exp(phi) exp(J_r(phi) d)`.
pub fn right_jacobian(phi: &Vec3) -> Mat3 {
    left_jacobian(&(-phi))
}

/// Geodesic angle (radians) between two rotations.
pub fn angle_between(a: &Mat3, b: &Mat3) -> f64 {
    let c = (((a.transpose() * b).trace() - 1.0) * 0.5).clamp(-1.0, 1.0);
    c.acos()
}

/// Projects a nearly-orthonormal matrix to the closest rotation (SVD, determinant +1).
pub fn orthonormalize(m: &Mat3) -> Mat3 {
    let svd = m.svd(true, true);
    match (svd.u, svd.v_t) {
        (Some(u), Some(vt)) => {
            let mut d = Mat3::identity();
            if (u * vt).determinant() < 0.0 {
                d[(2, 2)] = -1.0;
            }
            u * d * vt
        }
        _ => Mat3::identity(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vecs() -> Vec<Vec3> {
        vec![
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(1e-7, -2e-7, 3e-8),
            Vec3::new(0.3, -0.2, 0.1),
            Vec3::new(-1.0, 2.0, 0.5),
            Vec3::new(0.0, 0.0, std::f64::consts::PI - 1e-9),
            Vec3::new(1.2, 0.4, -2.2).normalize() * 3.1,
        ]
    }

    #[test]
    fn exp_log_round_trip() {
        for v in vecs() {
            let r = exp(&v);
            assert!((r.transpose() * r - Mat3::identity()).norm() < 1e-12);
            assert!((r.determinant() - 1.0).abs() < 1e-12);
            let back = log(&r);
            assert!((exp(&back) - r).norm() < 1e-9, "v={v:?} back={back:?}");
            if v.norm() < 3.0 {
                assert!((back - v).norm() < 1e-9, "v={v:?} back={back:?}");
            }
        }
    }

    #[test]
    fn left_jacobian_matches_finite_differences() {
        let h = 1e-6;
        for v in vecs().into_iter().take(5) {
            let jl = left_jacobian(&v);
            let r = exp(&v);
            for i in 0..3 {
                let mut d = Vec3::zeros();
                d[i] = h;
                let plus = exp(&(v + d)) * r.transpose();
                let minus = exp(&(v - d)) * r.transpose();
                let num = (log(&plus) - log(&minus)) / (2.0 * h);
                assert!((num - jl.column(i)).norm() < 1e-6, "v={v:?} i={i}");
            }
            let inv = left_jacobian_inv(&v);
            assert!((inv * jl - Mat3::identity()).norm() < 1e-8);
            let jr = right_jacobian(&v);
            for i in 0..3 {
                let mut d = Vec3::zeros();
                d[i] = h;
                let num = (log(&(r.transpose() * exp(&(v + d))))
                    - log(&(r.transpose() * exp(&(v - d)))))
                    / (2.0 * h);
                assert!((num - jr.column(i)).norm() < 1e-6);
            }
        }
    }

    #[test]
    fn hat_vee_and_orthonormalize() {
        let w = Vec3::new(1.0, 2.0, 3.0);
        let v = Vec3::new(-0.5, 0.25, 4.0);
        assert!((hat(&w) * v - w.cross(&v)).norm() < 1e-15);
        assert_eq!(vee(&hat(&w)), w);
        let r = exp(&Vec3::new(0.2, 0.3, -0.1));
        let noisy = r + Mat3::from_element(1e-4);
        let o = orthonormalize(&noisy);
        assert!((o.transpose() * o - Mat3::identity()).norm() < 1e-12);
        assert!(angle_between(&o, &r) < 1e-3);
    }
}
