//! Geometry at the bottom of sixdope: SE(3)/SO(3) Lie groups with their Jacobians, frame-tagged
//! rigid transforms, pinhole cameras, dense images, point clouds from depth, triangle meshes
//! (area-uniform sampling) and nearest-neighbour search.
//!
//! Conventions used everywhere in sixdope:
//! - units are metres and radians unless a name says otherwise (`depth_mm`);
//! - a pose named `T_a_b` maps coordinates in frame `b` to frame `a` (`p_a = T_a_b * p_b`);
//! - twists are 6-vectors `[rho; phi]` (translation part first, rotation part second) and
//!   perturbations are applied on the left: `T' = exp(xi) * T`;
//! - cameras follow OpenCV: x right, y down, z forward; the centre of pixel `(u, v)` (column, row)
//!   is at continuous image coordinates `(u, v)`, as in OpenCV intrinsics.

pub mod camera;
pub mod cloud;
pub mod frames;
pub mod image;
pub mod knn;
pub mod mesh;
pub mod se3;
pub mod so3;

pub use camera::PinholeCamera;
pub use cloud::PointCloud;
pub use frames::{Camera, CameraInObject, Object, ObjectInCamera, Transform, World};
pub use image::Image;
pub use knn::KdTree3;
pub use mesh::TriMesh;
pub use se3::Se3;

/// Re-exported so downstream crates name the same nalgebra types.
pub use nalgebra;

/// 3-vector of f64 (metres, unless stated).
pub type Vec3 = nalgebra::Vector3<f64>;
/// 6-vector twist `[rho; phi]`.
pub type Vec6 = nalgebra::Vector6<f64>;
/// 3x3 matrix of f64.
pub type Mat3 = nalgebra::Matrix3<f64>;
/// 4x4 matrix of f64 (homogeneous transforms).
pub type Mat4 = nalgebra::Matrix4<f64>;
/// 6x6 matrix of f64 (SE(3) Jacobians, adjoints).
pub type Mat6 = nalgebra::Matrix6<f64>;

/// Errors of geometric constructors fed from outside data.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GeomError {
    /// A matrix that should be a rigid transform is not (non-finite, not orthonormal, bad last row).
    #[error("not a rigid transform: {0}")]
    NotRigid(String),
    /// Camera intrinsics that cannot be used (non-finite or non-positive focal length, zero size).
    #[error("invalid camera intrinsics: {0}")]
    BadIntrinsics(String),
    /// A buffer whose length does not match the stated image size.
    #[error("image buffer of {got} elements does not match {width}x{height}")]
    BadImageSize {
        /// Elements supplied.
        got: usize,
        /// Stated width in pixels.
        width: usize,
        /// Stated height in pixels.
        height: usize,
    },
    /// An operation that needs data got none (empty point set, empty mesh).
    #[error("empty input: {0}")]
    Empty(String),
}
