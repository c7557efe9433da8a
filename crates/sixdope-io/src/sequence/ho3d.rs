//! HO3D_v3 sequences (hand-held objects):
//!
//! ```text
//! seq/rgb/<stem>.jpg     colour
//! seq/depth/<stem>.png   RGB-encoded depth: metres = (R + 256 G) * 0.00012498664727900177
//! seq/meta/<stem>.pkl    Python pickle: camMat (3x3), objRot (Rodrigues, (3,1) or (3,)),
//!                        objTrans (3,), in HO3D's OpenGL camera frame
//! seq/masks/<stem>.png   optional object masks (or OpenOptions::masks_dir)
//! ```
//!
//! The ground truth is converted to sixdope's OpenCV camera frame:
//! `T_cam_obj = diag(1, -1, -1, 1) * [R(objRot) | objTrans]`. A frame whose `objTrans` or
//! `objRot` is `None` (or absent) has no ground truth. Every frame needs its meta file with a
//! `camMat` (per-frame intrinsics); colour images without depth are skipped with a warning.
//! [`OpenOptions::poses_dir`] replaces the meta poses with 4x4 pose files (already OpenCV).

use std::path::Path;

use sixdope_geom::{Mat3, Mat4, ObjectInCamera, PinholeCamera, so3};

use super::files::{
    DepthEncoding, FileSequence, FrameFiles, attach_masks, attach_poses, pair_rgb_depth,
    require_dir, resolve_dir,
};
use super::ycbineoat::name_of;
use crate::IoError;
use crate::image_io::image_size;
use crate::pickle::{Value, read_pickle};
use crate::sequence::{Format, OpenOptions};

/// What one HO3D meta file says about its frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Ho3dMeta {
    /// Intrinsics matrix `camMat`.
    pub cam_mat: Mat3,
    /// Ground-truth object-in-camera pose in the OpenCV camera frame, if annotated.
    pub gt_pose: Option<ObjectInCamera>,
}

fn numbers(path: &Path, meta: &Value, key: &str, n: usize) -> Result<Option<Vec<f64>>, IoError> {
    let Some(v) = meta.get(key) else {
        return Ok(None);
    };
    if v.is_none() {
        return Ok(None);
    }
    let (_, data) = v
        .as_f64_array()
        .ok_or_else(|| IoError::malformed(path, format!("`{key}` is not an array of numbers")))?;
    if data.len() != n || data.iter().any(|x| !x.is_finite()) {
        return Err(IoError::malformed(
            path,
            format!(
                "`{key}` has {} values, expected {n} finite ones",
                data.len()
            ),
        ));
    }
    Ok(Some(data))
}

/// Reads one HO3D meta pickle.
pub fn read_ho3d_meta(path: &Path) -> Result<Ho3dMeta, IoError> {
    let meta = read_pickle(path)?;
    if !matches!(meta, Value::Dict(_)) {
        return Err(IoError::malformed(path, "the pickle does not hold a dict"));
    }
    let k = numbers(path, &meta, "camMat", 9)?
        .ok_or_else(|| IoError::malformed(path, "no `camMat` intrinsics"))?;
    let cam_mat = Mat3::from_row_slice(&k);
    let rot = numbers(path, &meta, "objRot", 3)?;
    let trans = numbers(path, &meta, "objTrans", 3)?;
    let gt_pose = match (rot, trans) {
        (Some(r), Some(t)) => {
            let r = so3::exp(&sixdope_geom::Vec3::new(r[0], r[1], r[2]));
            let mut m = Mat4::identity();
            for i in 0..3 {
                // OpenGL (y up, z backward) to OpenCV (y down, z forward): negate rows 1 and 2.
                let s = if i == 0 { 1.0 } else { -1.0 };
                for j in 0..3 {
                    m[(i, j)] = s * r[(i, j)];
                }
                m[(i, 3)] = s * t[i];
            }
            Some(
                ObjectInCamera::from_matrix(&m)
                    .map_err(|e| IoError::malformed(path, e.to_string()))?,
            )
        }
        _ => None,
    };
    Ok(Ho3dMeta { cam_mat, gt_pose })
}

/// Opens an HO3D_v3 sequence folder.
pub fn open_ho3d(dir: &Path, opts: &OpenOptions) -> Result<FileSequence, IoError> {
    let name = name_of(dir);
    let meta_dir = require_dir(&dir.join("meta"), "meta")?;
    let pairs = pair_rgb_depth(dir, &name)?;
    let (w, h) = image_size(&pairs.pairs[0].1)?;
    let mut frames = Vec::with_capacity(pairs.pairs.len());
    for (stem, rgb, depth) in pairs.pairs {
        let mp = meta_dir.join(format!("{stem}.pkl"));
        if !mp.is_file() {
            return Err(IoError::Missing {
                path: mp,
                hint: format!(" (frame `{stem}` needs its meta file)"),
            });
        }
        let meta = read_ho3d_meta(&mp)?;
        let camera = PinholeCamera::from_matrix(&meta.cam_mat, w, h)
            .map_err(|e| IoError::malformed(&mp, e.to_string()))?;
        frames.push(FrameFiles {
            stem,
            rgb,
            depth,
            depth_encoding: DepthEncoding::Ho3d,
            mask: None,
            camera,
            gt_pose: meta.gt_pose,
        });
    }
    let masks = match &opts.masks_dir {
        Some(m) => Some(resolve_dir(dir, m)),
        None => Some(dir.join("masks")).filter(|p| p.is_dir()),
    };
    if let Some(m) = masks {
        attach_masks(&mut frames, &require_dir(&m, "mask")?)?;
    }
    if let Some(p) = &opts.poses_dir {
        attach_poses(&mut frames, &resolve_dir(dir, p), &pairs.all_stems)?;
    }
    FileSequence::new(name, Format::Ho3d, frames)
}
