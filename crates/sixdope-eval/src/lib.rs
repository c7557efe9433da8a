//! The paper's evaluation metrics, computed the way the BundleSDF / BundleTrack benchmark scripts
//! compute them, so that sixdope's numbers are comparable with the published tables:
//!
//! - [`pose`]: ADD and ADD-S per frame (metres) after aligning a model-free tracker's object frame
//!   to the ground truth at one reference frame (`pred_i * pred_0^-1 * gt_0`), and their AUC over
//!   `[0, 0.1]` m in percent, per sequence ([`PoseEvaluation::evaluate`] → [`PoseReport`]);
//! - [`auc`]: the AUC itself ([`auc::auc_voc`], the BundleSDF `compute_auc`, and the 1 mm grid
//!   variant [`auc::auc_grid`]);
//! - [`chamfer`]: Chamfer distance (cm) between the reconstructed and the ground-truth mesh;
//! - [`icp`]: Kabsch/Umeyama fits and point-to-point ICP used by the Chamfer refinement;
//! - [`tsdf`]: TSDF fusion of depth maps into an object-frame voxel volume ([`TsdfVolume`]) and
//!   its mesh with vertex colours, the reconstruction that the Chamfer distance scores;
//! - [`silhouette`]: measured object silhouettes at reduced resolution ([`Silhouette`]), which
//!   carve the free space of a closed mesh where no depth saw the object;
//! - [`marching_cubes`]: the zero level set of a scalar grid as an indexed, watertight,
//!   outward-oriented mesh (our own 256-case tables).
//!
//! Poses are `ObjectInCamera` (`T_cam_obj`), distances metres unless a name says `_cm`.
//!
//! ```
//! use sixdope_eval::PoseEvaluation;
//! use sixdope_geom::{ObjectInCamera, Se3, Vec3};
//!
//! let points = vec![Vec3::new(0.05, 0.0, 0.0), Vec3::new(0.0, 0.05, 0.0), Vec3::new(0.0, 0.0, 0.05)];
//! let gt: Vec<(String, ObjectInCamera)> = (0..10)
//!     .map(|i| {
//!         let t = Se3::from_translation(Vec3::new(0.01 * i as f64, 0.0, 0.6));
//!         (format!("{i:04}"), ObjectInCamera::from_se3(t))
//!     })
//!     .collect();
//! let report = PoseEvaluation::new(points)?.evaluate(&gt, &gt)?;
//! assert!(report.add_auc > 99.99 && report.adds_auc > 99.99);
//! # Ok::<(), sixdope_eval::EvalError>(())
//! ```

pub mod auc;
pub mod chamfer;
pub mod icp;
pub mod marching_cubes;
pub mod pose;
pub mod silhouette;
pub mod tsdf;
pub mod visible;

pub use chamfer::{ChamferOptions, ChamferReport, chamfer, chamfer_cm, chamfer_observed};
pub use marching_cubes::{ScalarGrid, marching_cubes};
pub use pose::{FrameError, PoseEvaluation, PoseReport, reference_frame};
pub use silhouette::Silhouette;
pub use tsdf::TsdfVolume;
pub use visible::VisibleSurface;

/// Errors of the metrics: inputs that cannot be scored.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// No prediction stem equals any ground-truth stem (wrong folder, or differently named files).
    #[error(
        "none of the {pred} predicted poses matches any of the {gt} ground-truth frames by file stem \
         (ground truth has e.g. `{gt_example}`, predictions {})",
        pred_example.as_ref().map_or("are empty".to_string(), |s| format!("have e.g. `{s}`"))
    )]
    NoCommonFrames {
        /// Number of ground-truth poses.
        gt: usize,
        /// Number of predicted poses.
        pred: usize,
        /// One ground-truth stem.
        gt_example: String,
        /// One predicted stem, if any.
        pred_example: Option<String>,
    },
    /// Unusable input (empty or non-finite points, a repeated stem, a mesh without area, ...).
    #[error("{0}")]
    Invalid(String),
    /// A geometric construction failed.
    #[error(transparent)]
    Geom(#[from] sixdope_geom::GeomError),
}
