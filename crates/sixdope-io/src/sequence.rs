//! RGB-D sequences: a [`Sequence`] knows its length, camera, frame stems and ground-truth poses,
//! and decodes frames lazily, one at a time, so a 10 000-frame video costs no more memory than one
//! frame. [`open_sequence`] detects the layout of a folder (or takes [`OpenOptions::format`]):
//!
//! - [`Format::Bop`] when `scene_camera.json` is present;
//! - [`Format::Ho3d`] when `meta/` is present;
//! - [`Format::Ycbv`] when `annotated_poses/` holds sub-folders (one per object);
//! - [`Format::Ycbineoat`] when `rgb/` and `depth/` are present.
//!
//! The rules of each reader (which frames are kept, how masks and poses attach, which errors) are
//! in the docs of its module: [`ycbineoat`], [`ho3d`], [`bop`].

use std::path::{Path, PathBuf};

use sixdope_geom::{Image, ObjectInCamera, PinholeCamera};

use crate::IoError;

pub mod bop;
pub mod files;
pub mod ho3d;
pub mod ycbineoat;

pub use files::{DepthEncoding, FileSequence, FrameFiles};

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
    /// Ground-truth object-in-camera pose of frame `i` without decoding its images (`None` when
    /// unknown or past the end). The default decodes nothing and knows nothing.
    fn gt_pose(&self, i: usize) -> Option<ObjectInCamera> {
        let _ = i;
        None
    }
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
    /// Mask folder to use instead of the layout's default (`masks/`, `gt_mask/`, YCB-V
    /// `masks/<object>/`, BOP `mask_visib/`). A relative path that does not exist as given is
    /// looked up inside the sequence folder (`masks_first_frame` works). A folder holding a
    /// single image is a first-frame mask: frame 0 gets it, the other frames none.
    pub masks_dir: Option<PathBuf>,
    /// Ground-truth pose folder (one 4x4 object-in-camera file per frame stem) to use instead of
    /// the layout's default (`annotated_poses/` or the one `poses*` folder, YCB-V
    /// `annotated_poses/<object>/`, HO3D meta, BOP `scene_gt.json`); resolved like `masks_dir`.
    /// It must hold exactly one pose per colour image, or opening fails naming the stem.
    pub poses_dir: Option<PathBuf>,
}

impl Format {
    /// Detects the layout of a sequence folder from the files it holds.
    pub fn detect(path: &Path) -> Result<Format, IoError> {
        if path.join("scene_camera.json").is_file() {
            Ok(Format::Bop)
        } else if path.join("meta").is_dir() {
            Ok(Format::Ho3d)
        } else if ycbineoat::is_ycbv(path) {
            Ok(Format::Ycbv)
        } else if path.join("rgb").is_dir() && path.join("depth").is_dir() {
            Ok(Format::Ycbineoat)
        } else {
            Err(IoError::Invalid(format!(
                "{}: cannot tell the dataset layout (expected rgb/ and depth/ for YCBInEOAT or \
                 YCB-V, meta/ for HO3D, scene_camera.json for BOP); pass --format",
                path.display()
            )))
        }
    }
}

/// Opens a sequence folder, detecting its layout unless `opts.format` says it.
pub fn open_sequence(path: &Path, opts: &OpenOptions) -> Result<Box<dyn Sequence>, IoError> {
    if !path.is_dir() {
        return Err(IoError::Missing {
            path: path.to_path_buf(),
            hint: " (expected a sequence folder)".into(),
        });
    }
    let format = match opts.format {
        Some(f) => f,
        None => Format::detect(path)?,
    };
    let seq = match format {
        Format::Ycbineoat => ycbineoat::open_ycbineoat(path, opts)?,
        Format::Ycbv => ycbineoat::open_ycbv(path, opts)?,
        Format::Ho3d => ho3d::open_ho3d(path, opts)?,
        Format::Bop => bop::open_bop(path, opts)?,
    };
    Ok(Box::new(seq))
}
