//! Model-free 6D object tracking from RGB-D: SIFT features on the masked object lifted to 3D,
//! RANSAC/Kabsch frame-to-frame estimates, a keyframe memory pool chosen by viewpoint, and an
//! online pose graph (sparse feature point-to-point + dense point-to-plane residuals, Huber,
//! Gauss-Newton/Levenberg-Marquardt on se(3) with analytic Jacobians) over the new frame and the
//! keyframes that see the same surface. This is the BundleTrack-style front end of 6DOPE-GS; the
//! object field refines keyframes through [`Tracker::apply_refined_keyframes`].
//!
//! Poses inside the tracker are `T_obj_cam` (camera in the object frame); what it returns is
//! `T_cam_obj` ([`sixdope_geom::ObjectInCamera`]).

pub mod features;
pub mod field;
pub mod keyframes;
pub mod mask;
pub mod observation;
pub mod posegraph;
pub mod ransac;
pub mod tracker;

pub use tracker::{FrameInput, RefinedKeyframes, TrackResult, TrackStatus, Tracker, TrackerConfig};

/// Errors of the tracker's API.
#[derive(Debug, thiserror::Error)]
pub enum TrackError {
    /// No keyframe has this id.
    #[error("no keyframe with id {0}")]
    UnknownKeyframe(usize),
    /// A pose that cannot be used (non-finite).
    #[error("bad pose: {0}")]
    BadPose(String),
}
