//! Object masks predicted by the tracker itself, for runs where only the first frame's mask is
//! given (live use): the keyframes' surface placed at the predicted pose, projected into the new
//! frame and kept where the measured depth agrees.

use sixdope_geom::{Image, PinholeCamera, Se3};

use crate::keyframes::Keyframe;

/// The pixels where the keyframes' object samples, placed at `t_obj_cam` (camera in object
/// frame), project, dilated by `radius_px`, restricted to depths within 5 cm of the projected
/// sample. All false without a pose.
pub fn predict_mask(
    keyframes: &[Keyframe],
    t_obj_cam: Option<&Se3>,
    depth: &Image<f32>,
    camera: &PinholeCamera,
    radius_px: usize,
) -> Image<bool> {
    let (w, h) = depth.size();
    let mut mask = Image::filled(w, h, false);
    let Some(pose) = t_obj_cam else {
        return mask;
    };
    let t_cam_obj = pose.inverse();
    let r = radius_px as i64;
    for kf in keyframes {
        let t = t_cam_obj * kf.pose;
        for p in &kf.obs.samples {
            let c = t.transform_point(p);
            let Some(uv) = camera.project(&c) else {
                continue;
            };
            let (u, v) = (uv[0].round() as i64, uv[1].round() as i64);
            for y in (v - r).max(0)..(v + r + 1).min(h as i64) {
                for x in (u - r).max(0)..(u + r + 1).min(w as i64) {
                    let (x, y) = (x as usize, y as usize);
                    let z = depth[(x, y)] as f64;
                    if z > 0.0 && (z - c.z).abs() < 0.05 {
                        mask[(x, y)] = true;
                    }
                }
            }
        }
    }
    mask
}
