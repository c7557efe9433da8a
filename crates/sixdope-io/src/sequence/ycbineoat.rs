//! YCBInEOAT and the shared YCB-V layout.
//!
//! ```text
//! seq/rgb/<stem>.{png,jpg}      colour
//! seq/depth/<stem>.png          uint16 millimetres, 0 = no reading
//! seq/cam_K.txt                 3x3 intrinsics
//! seq/masks/<stem>.png          optional (or gt_mask/, or OpenOptions::masks_dir)
//! seq/annotated_poses/<stem>.txt optional 4x4 object-in-camera (or poses_dir, or one poses* folder)
//! ```
//! YCB-V has one pose and one mask folder per object: `annotated_poses/<object>/`,
//! `masks/<object>/`, chosen by [`OpenOptions::object`].
//!
//! Rules, decided here once:
//! - frames are the rgb files, sorted by stem (numerically when every stem is an integer, e.g.
//!   nanosecond timestamps); gaps in the stems are fine;
//! - an rgb file without a depth file of its stem is skipped, with one warning line on stderr;
//! - a mask folder holding a single file is a first-frame mask (frame 0 gets it, other frames
//!   none); otherwise masks attach by stem and frames without one get none;
//! - a pose folder must hold exactly one pose per rgb stem: a frame without a pose file, or a
//!   pose file without an rgb frame, is an error naming the folder and the stem.

use std::path::{Path, PathBuf};

use super::files::{
    DepthEncoding, FileSequence, FrameFiles, attach_masks, attach_poses, pair_rgb_depth,
    require_dir, resolve_dir,
};
use crate::IoError;
use crate::image_io::{image_size, read_cam_k};
use crate::sequence::{Format, OpenOptions};

/// Sub-folders of `dir`, sorted by name.
pub(crate) fn sub_dirs(dir: &Path) -> Result<Vec<String>, IoError> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).map_err(|e| IoError::os(dir, e))? {
        let e = e.map_err(|e| IoError::os(dir, e))?;
        if e.path().is_dir()
            && let Some(n) = e.file_name().to_str()
        {
            out.push(n.to_string());
        }
    }
    out.sort();
    Ok(out)
}

/// `true` when `annotated_poses/` holds sub-folders (the YCB-V per-object layout).
pub(crate) fn is_ycbv(dir: &Path) -> bool {
    let p = dir.join("annotated_poses");
    p.is_dir() && sub_dirs(&p).map(|d| !d.is_empty()).unwrap_or(false)
}

/// Opens a YCBInEOAT folder (or one written by `sixdope synth`).
pub fn open_ycbineoat(dir: &Path, opts: &OpenOptions) -> Result<FileSequence, IoError> {
    let masks = match &opts.masks_dir {
        Some(m) => Some(resolve_dir(dir, m)),
        None => ["masks", "gt_mask"]
            .iter()
            .map(|n| dir.join(n))
            .find(|p| p.is_dir()),
    };
    let poses = match &opts.poses_dir {
        Some(p) => Some(resolve_dir(dir, p)),
        None => default_pose_dir(dir)?,
    };
    open_layout(dir, name_of(dir), Format::Ycbineoat, masks, poses)
}

/// Opens the shared YCB-V layout for `opts.object` (an error lists the objects when it is unset
/// or unknown).
pub fn open_ycbv(dir: &Path, opts: &OpenOptions) -> Result<FileSequence, IoError> {
    let ann = require_dir(&dir.join("annotated_poses"), "per-object annotated_poses")?;
    let objects = sub_dirs(&ann)?;
    let Some(obj) = opts.object.as_deref() else {
        return Err(IoError::Invalid(format!(
            "{} holds several objects: choose one with --object (one of: {})",
            dir.display(),
            objects.join(", ")
        )));
    };
    if !objects.iter().any(|o| o == obj) {
        return Err(IoError::Invalid(format!(
            "{} has no object `{obj}` (objects: {})",
            dir.display(),
            objects.join(", ")
        )));
    }
    let masks = match &opts.masks_dir {
        Some(m) => Some(resolve_dir(dir, m)),
        None => Some(dir.join("masks").join(obj)).filter(|p| p.is_dir()),
    };
    let poses = match &opts.poses_dir {
        Some(p) => resolve_dir(dir, p),
        None => ann.join(obj),
    };
    let name = format!("{}/{obj}", name_of(dir));
    open_layout(dir, name, Format::Ycbv, masks, Some(poses))
}

pub(crate) fn name_of(dir: &Path) -> String {
    let d = dir.canonicalize().unwrap_or_else(|_| dir.to_path_buf());
    d.file_name()
        .and_then(|n| n.to_str())
        .unwrap_or("sequence")
        .to_string()
}

/// `annotated_poses/` when present, else the one folder whose name starts with `poses`; several
/// such folders are ambiguous and an error.
fn default_pose_dir(dir: &Path) -> Result<Option<PathBuf>, IoError> {
    let ann = dir.join("annotated_poses");
    if ann.is_dir() {
        return Ok(Some(ann));
    }
    let cands: Vec<String> = sub_dirs(dir)?
        .into_iter()
        .filter(|n| n.starts_with("poses"))
        .collect();
    match cands.len() {
        0 => Ok(None),
        1 => Ok(Some(dir.join(&cands[0]))),
        _ => Err(IoError::Invalid(format!(
            "{} has several pose folders ({}): choose one with --poses",
            dir.display(),
            cands.join(", ")
        ))),
    }
}

fn open_layout(
    dir: &Path,
    name: String,
    format: Format,
    masks: Option<PathBuf>,
    poses: Option<PathBuf>,
) -> Result<FileSequence, IoError> {
    let pairs = pair_rgb_depth(dir, &name)?;
    let (w, h) = image_size(&pairs.pairs[0].1)?;
    let cam_path = dir.join("cam_K.txt");
    let camera = read_cam_k(&cam_path, w, h)?;
    let mut frames: Vec<FrameFiles> = pairs
        .pairs
        .into_iter()
        .map(|(stem, rgb, depth)| FrameFiles {
            stem,
            rgb,
            depth,
            depth_encoding: DepthEncoding::U16 {
                metres_per_unit: 0.001,
            },
            mask: None,
            camera,
            gt_pose: None,
        })
        .collect();
    if let Some(m) = masks {
        attach_masks(&mut frames, &require_dir(&m, "mask")?)?;
    }
    if let Some(p) = poses {
        attach_poses(&mut frames, &p, &pairs.all_stems)?;
    }
    FileSequence::new(name, format, frames)
}
