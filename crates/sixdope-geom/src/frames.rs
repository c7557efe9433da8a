//! Rigid transforms tagged with their frames, so that composing `T_a_b * T_c_d` with `b != c` or
//! using a camera-in-object pose where an object-in-camera pose is expected does not compile.
//!
//! `Transform<A, B>` is `T_a_b`: it maps coordinates in frame `B` into frame `A`.

use std::fmt;
use std::marker::PhantomData;
use std::ops::Mul;

use crate::{GeomError, Mat4, Se3, Vec3};

/// Marker for a camera frame (OpenCV axes: x right, y down, z forward).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Camera;
/// Marker for an object frame (the model frame, or the tracker's own object frame).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Object;
/// Marker for a world frame (e.g. a scene or a first camera).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct World;

/// `T_a_b`: a rigid transform from frame `B` to frame `A`.
pub struct Transform<A, B> {
    se3: Se3,
    _frames: PhantomData<fn(B) -> A>,
}

/// Object pose in the camera, `T_cam_obj`: what pose files of YCBInEOAT, BOP and YCB-V hold.
pub type ObjectInCamera = Transform<Camera, Object>;
/// Camera pose in the object frame, `T_obj_cam`.
pub type CameraInObject = Transform<Object, Camera>;

impl<A, B> Clone for Transform<A, B> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<A, B> Copy for Transform<A, B> {}
impl<A, B> PartialEq for Transform<A, B> {
    fn eq(&self, other: &Self) -> bool {
        self.se3 == other.se3
    }
}
impl<A, B> fmt::Debug for Transform<A, B> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Transform({:?})", self.se3)
    }
}
impl<A, B> Default for Transform<A, B> {
    fn default() -> Self {
        Self::identity()
    }
}

impl<A, B> Transform<A, B> {
    /// Wraps untyped math; the caller states the frames.
    pub fn from_se3(se3: Se3) -> Self {
        Self {
            se3,
            _frames: PhantomData,
        }
    }

    /// The identity (frames `A` and `B` coincide).
    pub fn identity() -> Self {
        Self::from_se3(Se3::identity())
    }

    /// Validates and wraps a 4x4 homogeneous matrix (see [`Se3::from_matrix`]).
    pub fn from_matrix(m: &Mat4) -> Result<Self, GeomError> {
        Se3::from_matrix(m).map(Self::from_se3)
    }

    /// The untyped transform.
    pub fn se3(&self) -> &Se3 {
        &self.se3
    }

    /// Homogeneous 4x4 matrix.
    pub fn to_matrix(&self) -> Mat4 {
        self.se3.to_matrix()
    }

    /// `T_b_a`.
    pub fn inverse(&self) -> Transform<B, A> {
        Transform::from_se3(self.se3.inverse())
    }

    /// Maps a point given in `B` into `A`.
    pub fn transform_point(&self, p_b: &Vec3) -> Vec3 {
        self.se3.transform_point(p_b)
    }

    /// Maps a direction given in `B` into `A`.
    pub fn transform_vector(&self, v_b: &Vec3) -> Vec3 {
        self.se3.transform_vector(v_b)
    }

    /// Translation part (the origin of `B` expressed in `A`), metres.
    pub fn translation(&self) -> Vec3 {
        self.se3.translation
    }
}

impl<A, B, C> Mul<Transform<B, C>> for Transform<A, B> {
    type Output = Transform<A, C>;
    fn mul(self, rhs: Transform<B, C>) -> Transform<A, C> {
        Transform::from_se3(self.se3 * rhs.se3)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Vec6;

    #[test]
    fn typed_composition_matches_untyped() {
        let t_cam_obj: ObjectInCamera =
            Transform::from_se3(Se3::exp(&Vec6::new(0.1, 0.0, 0.5, 0.2, 0.1, 0.0)));
        let t_world_cam: Transform<World, Camera> =
            Transform::from_se3(Se3::exp(&Vec6::new(0.0, 1.0, 0.0, 0.0, 0.3, 0.0)));
        let t_world_obj = t_world_cam * t_cam_obj;
        let p = Vec3::new(0.01, 0.02, 0.03);
        let a = t_world_obj.transform_point(&p);
        let b = t_world_cam.transform_point(&t_cam_obj.transform_point(&p));
        assert!((a - b).norm() < 1e-12);
        let back: CameraInObject = t_cam_obj.inverse();
        assert!((back.transform_point(&t_cam_obj.transform_point(&p)) - p).norm() < 1e-12);
    }
}
