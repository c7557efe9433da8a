//! BOP scenes (one scene folder of a BOP split):
//!
//! ```text
//! scene/scene_camera.json  {"<im_id>": {"cam_K": [9 numbers], "depth_scale": s, ...}, ...}
//! scene/scene_gt.json      {"<im_id>": [{"cam_R_m2c": [9], "cam_t_m2c": [3] (mm), "obj_id": n}, ...]}
//! scene/rgb/<im_id:06>.{png,jpg}
//! scene/depth/<im_id:06>.png  uint16; millimetres = value * depth_scale
//! scene/mask_visib/<im_id:06>_<gt_index:06>.png
//! ```
//!
//! The object is [`OpenOptions::object`] (`5`, `000005` or `obj_000005`); without it a scene
//! showing a single object id uses that one, and a scene with several is an error listing them.
//! Each frame takes the first ground-truth instance of that object (its pose, converted to
//! metres, and its `mask_visib` mask); a frame where the object is not annotated has no pose
//! and no mask. `scene_gt.json` is optional (test splits): without it no frame has ground truth.
//! [`OpenOptions::masks_dir`] / [`OpenOptions::poses_dir`] replace the BOP masks / poses with
//! per-stem files as in YCBInEOAT.

use std::collections::BTreeSet;
use std::path::Path;

use serde_json::Value as Json;
use sixdope_geom::{Mat3, Mat4, ObjectInCamera, PinholeCamera};

use super::files::{
    DepthEncoding, FileSequence, FrameFiles, attach_masks, attach_poses, pair_rgb_depth,
    require_dir, resolve_dir,
};
use super::ycbineoat::name_of;
use crate::IoError;
use crate::error::read_text;
use crate::image_io::image_size;
use crate::sequence::{Format, OpenOptions};

fn read_json(path: &Path) -> Result<serde_json::Map<String, Json>, IoError> {
    let text = read_text(path)?;
    match serde_json::from_str::<Json>(&text) {
        Ok(Json::Object(m)) => Ok(m),
        Ok(_) => Err(IoError::malformed(
            path,
            "expected a JSON object keyed by image id",
        )),
        Err(e) => Err(IoError::malformed(path, e.to_string())),
    }
}

fn floats(path: &Path, v: Option<&Json>, what: &str, n: usize) -> Result<Vec<f64>, IoError> {
    let bad = || IoError::malformed(path, format!("{what}: expected {n} numbers"));
    let arr = v.and_then(Json::as_array).ok_or_else(bad)?;
    let out: Vec<f64> = arr.iter().filter_map(Json::as_f64).collect();
    if out.len() != n || arr.len() != n || out.iter().any(|x| !x.is_finite()) {
        return Err(bad());
    }
    Ok(out)
}

/// Parses an object id given as `5`, `000005` or `obj_000005`.
fn parse_obj_id(s: &str) -> Option<u64> {
    s.trim().trim_start_matches("obj_").parse().ok()
}

/// Opens a BOP scene folder.
pub fn open_bop(dir: &Path, opts: &OpenOptions) -> Result<FileSequence, IoError> {
    let cam_path = dir.join("scene_camera.json");
    let cams = read_json(&cam_path)?;
    let gt_path = dir.join("scene_gt.json");
    let gts = if gt_path.is_file() {
        Some(read_json(&gt_path)?)
    } else {
        None
    };
    let mut name = name_of(dir);
    let pairs = pair_rgb_depth(dir, &name)?;
    let (w, h) = image_size(&pairs.pairs[0].1)?;

    // Which object.
    let mut ids = BTreeSet::new();
    if let Some(g) = &gts {
        for (k, v) in g {
            let list = v.as_array().ok_or_else(|| {
                IoError::malformed(&gt_path, format!("image {k}: expected a list of objects"))
            })?;
            for o in list {
                let id = o.get("obj_id").and_then(Json::as_u64).ok_or_else(|| {
                    IoError::malformed(&gt_path, format!("image {k}: an entry has no obj_id"))
                })?;
                ids.insert(id);
            }
        }
    }
    let listing = || {
        ids.iter()
            .map(u64::to_string)
            .collect::<Vec<_>>()
            .join(", ")
    };
    let obj = match opts.object.as_deref() {
        Some(s) => {
            let id = parse_obj_id(s)
                .ok_or_else(|| IoError::Invalid(format!("`{s}` is not a BOP object id")))?;
            if gts.is_some() && !ids.contains(&id) {
                return Err(IoError::Invalid(format!(
                    "{}: no object {id} in this scene (objects: {})",
                    gt_path.display(),
                    listing()
                )));
            }
            Some(id)
        }
        None if ids.len() == 1 => ids.iter().next().copied(),
        None if ids.is_empty() => None,
        None => {
            return Err(IoError::Invalid(format!(
                "{} shows several objects: choose one with --object (one of: {})",
                dir.display(),
                listing()
            )));
        }
    };
    if let Some(id) = obj {
        name = format!("{name}/obj_{id:06}");
    }

    let mut frames = Vec::with_capacity(pairs.pairs.len());
    for (stem, rgb, depth) in pairs.pairs {
        let im: u64 = stem.parse().map_err(|_| {
            IoError::Invalid(format!(
                "{}: BOP image names are integers, found `{stem}`",
                rgb.display()
            ))
        })?;
        let key = im.to_string();
        let cam = cams.get(&key).ok_or_else(|| {
            IoError::malformed(
                &cam_path,
                format!("no entry for image {key} ({})", rgb.display()),
            )
        })?;
        let k = floats(
            &cam_path,
            cam.get("cam_K"),
            &format!("image {key} cam_K"),
            9,
        )?;
        let camera = PinholeCamera::from_matrix(&Mat3::from_row_slice(&k), w, h)
            .map_err(|e| IoError::malformed(&cam_path, format!("image {key}: {e}")))?;
        let scale = match cam.get("depth_scale") {
            None => 1.0,
            Some(v) => v
                .as_f64()
                .filter(|s| s.is_finite() && *s > 0.0)
                .ok_or_else(|| {
                    IoError::malformed(&cam_path, format!("image {key}: bad depth_scale {v}"))
                })?,
        };
        let mut frame = FrameFiles {
            stem,
            rgb,
            depth,
            depth_encoding: DepthEncoding::U16 {
                metres_per_unit: (scale * 0.001) as f32,
            },
            mask: None,
            camera,
            gt_pose: None,
        };
        if let (Some(g), Some(id)) = (&gts, obj) {
            let list = g.get(&key).and_then(Json::as_array);
            let hit = list.and_then(|l| {
                l.iter()
                    .position(|o| o.get("obj_id").and_then(Json::as_u64) == Some(id))
                    .map(|i| (i, &l[i]))
            });
            if let Some((i, o)) = hit {
                let what = format!("image {key} object {id}");
                let r = floats(
                    &gt_path,
                    o.get("cam_R_m2c"),
                    &format!("{what} cam_R_m2c"),
                    9,
                )?;
                let t = floats(
                    &gt_path,
                    o.get("cam_t_m2c"),
                    &format!("{what} cam_t_m2c"),
                    3,
                )?;
                let mut m = Mat4::identity();
                for a in 0..3 {
                    for b in 0..3 {
                        m[(a, b)] = r[3 * a + b];
                    }
                    m[(a, 3)] = t[a] * 0.001;
                }
                frame.gt_pose = Some(
                    ObjectInCamera::from_matrix(&m)
                        .map_err(|e| IoError::malformed(&gt_path, format!("{what}: {e}")))?,
                );
                let mp = dir.join("mask_visib").join(format!("{im:06}_{i:06}.png"));
                frame.mask = mp.is_file().then_some(mp);
            }
        }
        frames.push(frame);
    }
    if let Some(m) = &opts.masks_dir {
        for f in &mut frames {
            f.mask = None;
        }
        attach_masks(&mut frames, &require_dir(&resolve_dir(dir, m), "mask")?)?;
    }
    if let Some(p) = &opts.poses_dir {
        attach_poses(&mut frames, &resolve_dir(dir, p), &pairs.all_stems)?;
    }
    FileSequence::new(name, Format::Bop, frames)
}
