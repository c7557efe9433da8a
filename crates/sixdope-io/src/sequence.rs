//! RGB-D sequences: a [`Sequence`] knows its length, camera and frame stems, and decodes frames
//! lazily, one at a time, so a 10 000-frame video costs no more memory than one frame.

use std::path::{Path, PathBuf};

use sixdope_geom::{Image, ObjectInCamera, PinholeCamera};

use crate::IoError;

/// One decoded RGB-D frame.
#[derive(Debug, Clone)]
pub struct Frame {
    /// Position in the sequence (0-based, after any start/stride selection by the caller).
    pub index: usize,
    /// File stem shared by this frame's rgb, depth, mask and pose files.
    pub stem: String,
    /// Colour, RGB 8-bit.
    pub rgb: Image<[u8; 3]>,
    /// Depth in metres along the optical axis; 0 where the sensor gave no reading.
    pub depth: Image<f32>,
    /// Object mask, when the dataset has one for this frame.
    pub mask: Option<Image<bool>>,
    /// Intrinsics of this frame (same size as `rgb` and `depth`).
    pub camera: PinholeCamera,
    /// Ground-truth (or pseudo-ground-truth) object-in-camera pose, when known.
    pub gt_pose: Option<ObjectInCamera>,
}

/// A sequence of RGB-D frames of one object.
pub trait Sequence: Send {
    /// Human-readable name (usually the folder name).
    fn name(&self) -> String;
    /// Number of frames.
    fn len(&self) -> usize;
    /// `true` when there are no frames.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Stem of frame `i` (`None` past the end).
    fn stem(&self, i: usize) -> Option<&str>;
    /// Camera intrinsics shared by the frames.
    fn camera(&self) -> PinholeCamera;
    /// Decodes frame `i`. Errors name the file that failed; callers may skip the frame and go on.
    fn frame(&self, i: usize) -> Result<Frame, IoError>;
}

/// Dataset layouts that [`open_sequence`] understands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// `rgb/`, `depth/`, `masks/`, `cam_K.txt`, `annotated_poses/` (also what `sixdope synth` writes).
    Ycbineoat,
    /// The shared YCB-V layout: like YCBInEOAT but with one pose and mask folder per object.
    Ycbv,
    /// HO3D_v3: `rgb/*.jpg`, colour-encoded depth, `meta/*.pkl`.
    Ho3d,
    /// BOP: `scene_camera.json`, `scene_gt.json`, `depth/`, `mask_visib/`.
    Bop,
}

impl std::str::FromStr for Format {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "ycbineoat" => Ok(Format::Ycbineoat),
            "ycbv" | "ycb-v" => Ok(Format::Ycbv),
            "ho3d" | "ho3d_v3" => Ok(Format::Ho3d),
            "bop" => Ok(Format::Bop),
            other => Err(format!(
                "unknown format `{other}` (expected ycbineoat, ycbv, ho3d or bop)"
            )),
        }
    }
}

/// How to open a sequence folder.
#[derive(Debug, Clone, Default)]
pub struct OpenOptions {
    /// Layout; autodetected from the folder's content when `None`.
    pub format: Option<Format>,
    /// Object to track, for multi-object layouts (YCB-V object name, BOP object id).
    pub object: Option<String>,
    /// Mask folder to use instead of the layout's default.
    pub masks_dir: Option<PathBuf>,
    /// Ground-truth pose folder to use instead of the layout's default.
    pub poses_dir: Option<PathBuf>,
}

/// Opens a sequence folder, detecting its layout unless `opts.format` says it.
pub fn open_sequence(path: &Path, opts: &OpenOptions) -> Result<Box<dyn Sequence>, IoError> {
    if !path.is_dir() {
        return Err(IoError::Missing {
            path: path.to_path_buf(),
            hint: " (expected a sequence folder)".into(),
        });
    }
    let _ = opts;
    Err(IoError::Invalid(format!(
        "{}: no sequence reader is implemented yet",
        path.display()
    )))
}
