//! The keyframe memory pool: frames kept for the pose graph and for re-localization. A frame
//! joins when its viewpoint (direction from the object centre to the camera, in the object frame,
//! which ignores rotation about the viewing axis) differs from every keyframe's by at least a set
//! angle and it has enough valid points. For a new frame, keyframes are ranked by visibility: the
//! share of a keyframe's surface points whose normals face the new camera.

use sixdope_geom::{Se3, Vec3};

use crate::observation::Observation;

/// One keyframe.
#[derive(Debug, Clone)]
pub struct Keyframe {
    /// Frame index in the input sequence (its id in the pool API).
    pub id: usize,
    /// The frame's data.
    pub obs: Observation,
    /// `T_obj_cam` of the keyframe.
    pub pose: Se3,
    /// `true` when the pose must not be moved by the pose graph (frame 0, or refined by the
    /// object field).
    pub fixed: bool,
}

impl Keyframe {
    /// Unit direction from the object origin to the camera centre, object frame.
    pub fn view_dir(&self) -> Vec3 {
        view_dir(&self.pose)
    }
}

/// Unit direction from the object origin to the camera centre of `T_obj_cam` (object frame).
pub fn view_dir(t_obj_cam: &Se3) -> Vec3 {
    let c = t_obj_cam.translation;
    let n = c.norm();
    if n > 1e-12 {
        c / n
    } else {
        // Camera at the object centre: fall back to the optical axis (reversed).
        -t_obj_cam.rotation.column(2).into_owned()
    }
}

/// Angle between two viewpoints, radians (geodesic on the viewing sphere; in-plane rotation of
/// the camera about its line of sight does not count).
pub fn viewpoint_angle(a: &Se3, b: &Se3) -> f64 {
    view_dir(a).dot(&view_dir(b)).clamp(-1.0, 1.0).acos()
}

/// Share of an observation's dense samples (placed in the object frame by `t_obj_cam_k`) whose
/// normals face the camera `t_obj_cam_new`: `n . (c - p) / |c - p| > cos_max` (0 when it has no
/// samples).
pub fn visibility(obs: &Observation, t_obj_cam_k: &Se3, t_obj_cam_new: &Se3, cos_max: f64) -> f64 {
    if obs.samples.is_empty() {
        return 0.0;
    }
    let c = t_obj_cam_new.translation;
    let mut vis = 0usize;
    let mut total = 0usize;
    for (p, n) in obs.samples.iter().zip(&obs.sample_normals).step_by(2) {
        let po = t_obj_cam_k.transform_point(p);
        let no = t_obj_cam_k.transform_vector(n);
        let ray = c - po;
        let len = ray.norm();
        total += 1;
        if len > 0.0 && no.dot(&ray) / len > cos_max {
            vis += 1;
        }
    }
    vis as f64 / total.max(1) as f64
}

/// Keyframe pool settings.
#[derive(Debug, Clone, Copy)]
pub struct KeyframeConfig {
    /// A frame becomes a keyframe only when its viewpoint is at least this far from every
    /// keyframe's, radians.
    pub min_view_angle: f64,
    /// ... and it has at least this many valid downsampled points.
    pub min_points: usize,
    /// Most keyframes kept (later candidates are refused).
    pub max_keyframes: usize,
    /// Normals within `acos(visibility_cos)` of the ray to the camera count as visible.
    pub visibility_cos: f64,
    /// Keyframes below this visibility are not used for a frame.
    pub min_visibility: f64,
}

impl Default for KeyframeConfig {
    fn default() -> Self {
        Self {
            min_view_angle: 15f64.to_radians(),
            min_points: 1000,
            max_keyframes: 80,
            visibility_cos: 0.2,
            min_visibility: 0.3,
        }
    }
}

/// The pool.
#[derive(Debug, Clone, Default)]
pub struct KeyframePool {
    /// Keyframes in insertion order.
    pub keyframes: Vec<Keyframe>,
}

impl KeyframePool {
    /// Number of keyframes.
    pub fn len(&self) -> usize {
        self.keyframes.len()
    }

    /// `true` when empty.
    pub fn is_empty(&self) -> bool {
        self.keyframes.is_empty()
    }

    /// Whether a frame at `t_obj_cam` with `valid_points` points qualifies as a new keyframe.
    pub fn qualifies(&self, t_obj_cam: &Se3, valid_points: usize, cfg: &KeyframeConfig) -> bool {
        if valid_points < cfg.min_points || self.keyframes.len() >= cfg.max_keyframes {
            return false;
        }
        self.keyframes
            .iter()
            .all(|k| viewpoint_angle(&k.pose, t_obj_cam) >= cfg.min_view_angle)
    }

    /// Adds a keyframe (no checks; see [`KeyframePool::qualifies`]).
    pub fn push(&mut self, kf: Keyframe) {
        self.keyframes.push(kf);
    }

    /// Position in `keyframes` of keyframe `id`.
    pub fn position(&self, id: usize) -> Option<usize> {
        self.keyframes.iter().position(|k| k.id == id)
    }

    /// Up to `k` keyframe positions ranked by visibility from `t_obj_cam_new` (best first),
    /// keeping only those at or above `cfg.min_visibility`; ties keep the closer viewpoint.
    pub fn select(&self, t_obj_cam_new: &Se3, k: usize, cfg: &KeyframeConfig) -> Vec<usize> {
        let mut scored: Vec<(usize, f64, f64)> = self
            .keyframes
            .iter()
            .enumerate()
            .map(|(i, kf)| {
                (
                    i,
                    visibility(&kf.obs, &kf.pose, t_obj_cam_new, cfg.visibility_cos),
                    viewpoint_angle(&kf.pose, t_obj_cam_new),
                )
            })
            .filter(|&(_, v, _)| v >= cfg.min_visibility)
            .collect();
        scored.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.2.total_cmp(&b.2)));
        scored.into_iter().take(k).map(|(i, _, _)| i).collect()
    }

    /// Keyframe positions ordered by viewpoint distance to `t_obj_cam` (closest first).
    pub fn by_viewpoint(&self, t_obj_cam: &Se3) -> Vec<usize> {
        let mut v: Vec<(usize, f64)> = self
            .keyframes
            .iter()
            .enumerate()
            .map(|(i, k)| (i, viewpoint_angle(&k.pose, t_obj_cam)))
            .collect();
        v.sort_by(|a, b| a.1.total_cmp(&b.1));
        v.into_iter().map(|(i, _)| i).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sixdope_geom::{Image, Mat3, PinholeCamera, Vec6, so3};

    fn obs_facing_camera() -> Observation {
        // A small patch of points at z = 0.5 in the camera, normals towards the camera.
        let cam = PinholeCamera::new(100.0, 100.0, 10.0, 10.0, 20, 20).expect("valid");
        let samples: Vec<Vec3> = (0..100)
            .map(|i| Vec3::new((i % 10) as f64 * 0.01, (i / 10) as f64 * 0.01, 0.5))
            .collect();
        Observation {
            index: 0,
            camera: cam,
            features: Default::default(),
            ds_camera: cam,
            vertices: Image::filled(20, 20, None),
            normals: Image::filled(20, 20, None),
            sample_normals: vec![Vec3::new(0.0, 0.0, -1.0); samples.len()],
            samples,
            mask_pixels: 100,
            valid_points: 100,
        }
    }

    #[test]
    fn viewpoint_angle_ignores_in_plane_rotation() {
        let a = Se3::new(Mat3::identity(), Vec3::new(0.0, 0.0, -0.5));
        // Same camera centre, rolled 90 degrees about its optical axis.
        let roll = so3::exp(&Vec3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2));
        let b = Se3::new(roll, a.translation);
        assert!(viewpoint_angle(&a, &b) < 1e-12);
        // Orbit 30 degrees about the object's y axis.
        let orbit = Se3::new(
            so3::exp(&Vec3::new(0.0, 30f64.to_radians(), 0.0)),
            Vec3::zeros(),
        );
        let c = orbit * a;
        assert!((viewpoint_angle(&a, &c) - 30f64.to_radians()).abs() < 1e-9);
    }

    #[test]
    fn pool_adds_by_angle_and_selects_by_visibility() {
        let cfg = KeyframeConfig {
            min_points: 10,
            ..Default::default()
        };
        let cam0 = Se3::new(Mat3::identity(), Vec3::new(0.0, 0.0, -0.5));
        let mut pool = KeyframePool::default();
        assert!(pool.qualifies(&cam0, 100, &cfg));
        pool.push(Keyframe {
            id: 0,
            obs: obs_facing_camera(),
            pose: cam0,
            fixed: true,
        });
        let orbit = |deg: f64| {
            Se3::new(
                so3::exp(&Vec3::new(0.0, deg.to_radians(), 0.0)),
                Vec3::zeros(),
            ) * cam0
        };
        assert!(!pool.qualifies(&orbit(10.0), 100, &cfg));
        assert!(pool.qualifies(&orbit(20.0), 100, &cfg));
        assert!(!pool.qualifies(&orbit(20.0), 5, &cfg), "too few points");
        pool.push(Keyframe {
            id: 7,
            obs: obs_facing_camera(),
            pose: orbit(120.0),
            fixed: false,
        });
        // From the first camera, keyframe 0's surface faces us; keyframe 7's faces away (its
        // surface normal in the object frame points 120 degrees off).
        let vis0 = visibility(&pool.keyframes[0].obs, &pool.keyframes[0].pose, &cam0, 0.2);
        let vis7 = visibility(&pool.keyframes[1].obs, &pool.keyframes[1].pose, &cam0, 0.2);
        assert!(vis0 > 0.99 && vis7 < 0.01, "{vis0} {vis7}");
        assert_eq!(pool.select(&cam0, 3, &cfg), vec![0]);
        assert_eq!(pool.select(&orbit(110.0), 3, &cfg), vec![1]);
        assert_eq!(pool.by_viewpoint(&orbit(100.0)), vec![1, 0]);
        assert_eq!(pool.position(7), Some(1));
        let _ = Vec6::zeros();
    }
}
