//! The part of a ground-truth surface that a sequence actually observed, for the Chamfer
//! distance "against the visible surface".
//!
//! A tracker that reconstructs from one camera can only rebuild what the camera saw: on
//! YCBInEOAT `mustard0`, about 40 % of the bottle (its back) never faces the camera, and the
//! distance from those GT points to any reconstruction of the front dominates the Chamfer
//! distance against the full mesh. BundleSDF's benchmark therefore scores HO3D against
//! `visible_mesh.ply`, the visible part of the GT. [`VisibleSurface`] builds that subset from the
//! sequence itself: a GT surface sample counts as observed when, in at least one frame, at its
//! ground-truth pose, it
//! 1. faces the camera (its outward face normal points against the viewing ray),
//! 2. projects inside the image (and inside the object mask, when one is given), and
//! 3. agrees with the measured depth there within a tolerance (default
//!    [`VisibleSurface::DEFAULT_TOLERANCE_M`], 1 cm: pseudo-ground-truth poses and sensor depth
//!    are off by several millimetres; the facing test, not the tolerance, keeps the back out).
//!
//! Occluders (hands, grippers) give depth in front of the object, so what they hide is not
//! observed. Both Chamfer numbers are worth reporting: the full one says how complete the model
//! is, the visible one how accurate the observed part is.

use sixdope_geom::{GeomError, Image, ObjectInCamera, PinholeCamera, TriMesh, Vec3};

use crate::EvalError;

/// Samples of a GT surface (object frame, metres) with outward normals and whether any frame
/// observed them.
#[derive(Debug, Clone)]
pub struct VisibleSurface {
    points: Vec<Vec3>,
    normals: Vec<Vec3>,
    seen: Vec<bool>,
    tolerance_m: f64,
    views: usize,
    /// Per frame of [`Self::observe_sequence`]: its stem and [`Self::observe`]'s depth residual.
    residuals: Vec<(String, f64)>,
}

impl VisibleSurface {
    /// Depth agreement for a sample to count as observed, metres.
    pub const DEFAULT_TOLERANCE_M: f64 = 0.01;

    /// `n` samples of `mesh` (uniform by area, deterministic for `seed`), none observed yet.
    /// Normals are the faces' (counter-clockwise winding is outward, as in the YCB models).
    pub fn from_mesh(mesh: &TriMesh, n: usize, seed: u64) -> Result<Self, EvalError> {
        let samples = mesh.sample_surface(n, seed)?;
        let mut points = Vec::with_capacity(samples.len());
        let mut normals = Vec::with_capacity(samples.len());
        for (p, f) in samples {
            let [a, b, c] = mesh.faces[f].map(|i| mesh.vertices[i as usize]);
            let nrm = (b - a).cross(&(c - a));
            let len = nrm.norm();
            if !(len.is_finite() && len > 0.0) {
                continue; // degenerate face: sampled with zero probability, but be safe
            }
            points.push(p);
            normals.push(nrm / len);
        }
        if points.is_empty() {
            return Err(EvalError::Geom(GeomError::Empty(
                "visible surface: the mesh gave no samples".into(),
            )));
        }
        let seen = vec![false; points.len()];
        Ok(Self {
            points,
            normals,
            seen,
            tolerance_m: Self::DEFAULT_TOLERANCE_M,
            views: 0,
            residuals: Vec::new(),
        })
    }

    /// Sets the depth tolerance (metres, positive and finite; others are ignored).
    pub fn with_tolerance(mut self, tolerance_m: f64) -> Self {
        if tolerance_m.is_finite() && tolerance_m > 0.0 {
            self.tolerance_m = tolerance_m;
        }
        self
    }

    /// Marks the samples that one frame observed: `depth` in metres (0 or non-finite = no
    /// reading), an optional object mask of the same size, the frame's intrinsics and its
    /// ground-truth object-in-camera pose. A depth or mask of another size than the camera is an
    /// error.
    ///
    /// Returns the frame's depth residual: the mean `|measured depth - GT surface depth|`
    /// (metres) over the samples it observed (whether or not an earlier frame had): how well the
    /// ground-truth pose and model explain this frame's depth (`None` when it observed none).
    /// Pseudo-ground truth (and sensor bias) shows here: a reconstruction aligned by a frame with
    /// a large residual is offset from the GT model by about that much.
    pub fn observe(
        &mut self,
        depth: &Image<f32>,
        mask: Option<&Image<bool>>,
        camera: &PinholeCamera,
        t_cam_obj: &ObjectInCamera,
    ) -> Result<Option<f64>, EvalError> {
        let size = (camera.width, camera.height);
        if depth.size() != size || mask.is_some_and(|m| m.size() != size) {
            return Err(EvalError::Invalid(format!(
                "visible surface: depth {:?} / mask {:?} do not match the camera's {size:?}",
                depth.size(),
                mask.map(|m| m.size())
            )));
        }
        let rot = t_cam_obj.se3().rotation;
        let (mut sum, mut n_obs) = (0.0, 0usize);
        for ((p, n), seen) in self
            .points
            .iter()
            .zip(&self.normals)
            .zip(self.seen.iter_mut())
        {
            let pc = t_cam_obj.transform_point(p);
            if (rot * n).dot(&pc) >= 0.0 {
                continue; // faces away from the camera
            }
            let Some([u, v]) = camera.project(&pc) else {
                continue;
            };
            let (x, y) = (u.round(), v.round());
            if x < 0.0 || y < 0.0 || x >= size.0 as f64 || y >= size.1 as f64 {
                continue;
            }
            let (x, y) = (x as usize, y as usize);
            if mask.is_some_and(|m| m.get(x, y) != Some(&true)) {
                continue;
            }
            let Some(&z) = depth.get(x, y) else {
                continue;
            };
            let dz = (f64::from(z) - pc.z).abs();
            if z.is_finite() && z > 0.0 && dz <= self.tolerance_m {
                *seen = true;
                sum += dz;
                n_obs += 1;
            }
        }
        self.views += 1;
        Ok((n_obs > 0).then(|| sum / n_obs as f64))
    }

    /// The depth residual ([`Self::observe`]) of every frame [`Self::observe_sequence`] used,
    /// with its stem, in frame order.
    pub fn depth_residuals(&self) -> &[(String, f64)] {
        &self.residuals
    }

    /// Observes every `stride`-th frame of a sequence (from frame 0) at the pose `pose_of(index,
    /// stem)` gives (usually the sequence's ground truth); frames without a pose, or whose images
    /// fail to decode or do not match the camera, are skipped and counted. `progress(done, of)`
    /// is called after each frame. Returns the number of frames skipped.
    pub fn observe_sequence(
        &mut self,
        seq: &dyn sixdope_io::Sequence,
        stride: usize,
        mut pose_of: impl FnMut(usize, &str) -> Option<ObjectInCamera>,
        mut progress: impl FnMut(usize, usize),
    ) -> usize {
        let stride = stride.max(1);
        let indices: Vec<usize> = (0..seq.len()).step_by(stride).collect();
        let mut skipped = 0;
        for (k, &i) in indices.iter().enumerate() {
            let stem = seq.stem(i).map(str::to_owned);
            let pose = stem.as_deref().and_then(|stem| pose_of(i, stem));
            let used = pose.and_then(|pose| {
                let f = seq.frame(i).ok()?;
                self.observe(&f.depth, f.mask.as_ref(), &f.camera, &pose)
                    .ok()
            });
            match (used, stem) {
                (Some(r), Some(stem)) => {
                    if let Some(r) = r {
                        self.residuals.push((stem, r));
                    }
                }
                _ => skipped += 1,
            }
            progress(k + 1, indices.len());
        }
        skipped
    }

    /// Number of frames passed to [`Self::observe`].
    pub fn views(&self) -> usize {
        self.views
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// `true` when there are no samples (never, after [`Self::from_mesh`]).
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Share of the samples observed, in `[0, 1]`.
    pub fn fraction(&self) -> f64 {
        self.seen.iter().filter(|s| **s).count() as f64 / self.points.len().max(1) as f64
    }

    /// The observed samples (object frame, metres).
    pub fn visible_points(&self) -> Vec<Vec3> {
        self.points
            .iter()
            .zip(&self.seen)
            .filter(|(_, s)| **s)
            .map(|(p, _)| *p)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sixdope_geom::{Se3, Vec3, so3};

    fn at(angle_y: f64) -> ObjectInCamera {
        ObjectInCamera::from_se3(Se3::new(
            so3::exp(&Vec3::new(0.0, angle_y, 0.0)),
            Vec3::new(0.0, 0.0, 0.5),
        ))
    }

    /// Depth of an axis-aligned box seen along +z from the origin: a plane at its front face.
    fn plane_depth(cam: &PinholeCamera, z: f32) -> Image<f32> {
        Image::filled(cam.width, cam.height, z)
    }

    #[test]
    fn a_frontal_view_sees_the_front_and_not_the_back() {
        // A 4 cm cube 0.5 m in front of the camera (object frame = camera frame shifted).
        let cube = TriMesh::cuboid(Vec3::repeat(0.04));
        let cam = PinholeCamera::new(500.0, 500.0, 159.5, 119.5, 320, 240).unwrap();
        let pose = at(0.0);
        let mut vis = VisibleSurface::from_mesh(&cube, 6000, 1).unwrap();
        // The front face (z = -0.02 in the object frame) is at depth 0.48.
        vis.observe(&plane_depth(&cam, 0.48), None, &cam, &pose)
            .unwrap();
        let seen = vis.visible_points();
        // The depth is exact there: residual 0; 3 mm behind it the residual is 3 mm, and a
        // second frame's samples count even where an earlier frame saw them.
        let r = vis
            .observe(&plane_depth(&cam, 0.483), None, &cam, &pose)
            .unwrap()
            .unwrap();
        assert!((r - 0.003).abs() < 1e-6, "{r}");
        let r0 = VisibleSurface::from_mesh(&cube, 6000, 1)
            .unwrap()
            .observe(&plane_depth(&cam, 0.48), None, &cam, &pose)
            .unwrap()
            .unwrap();
        assert!(r0 < 1e-6, "{r0}");
        // One face of six, give or take the sampling.
        assert!(
            (vis.fraction() - 1.0 / 6.0).abs() < 0.03,
            "{}",
            vis.fraction()
        );
        assert!(
            seen.iter().all(|p| (p.z + 0.02).abs() < 1e-9),
            "only the front face"
        );
        assert_eq!(vis.views(), 2);

        // Depth 2 cm off: beyond a 1 cm tolerance nothing more is seen, within 3 cm it is.
        let mut far = VisibleSurface::from_mesh(&cube, 6000, 1).unwrap();
        let none = far
            .observe(&plane_depth(&cam, 0.50), None, &cam, &pose)
            .unwrap();
        assert_eq!(far.fraction(), 0.0);
        assert_eq!(none, None, "no sample observed: no residual");
        let mut loose = VisibleSurface::from_mesh(&cube, 6000, 1)
            .unwrap()
            .with_tolerance(0.03);
        loose
            .observe(&plane_depth(&cam, 0.50), None, &cam, &pose)
            .unwrap();
        assert!(loose.fraction() > 0.15);
    }

    #[test]
    fn an_empty_mask_or_no_depth_sees_nothing_and_a_wrong_size_is_an_error() {
        let cube = TriMesh::cuboid(Vec3::repeat(0.04));
        let cam = PinholeCamera::new(500.0, 500.0, 159.5, 119.5, 320, 240).unwrap();
        let pose = at(0.0);
        let mut vis = VisibleSurface::from_mesh(&cube, 2000, 1).unwrap();
        let empty = Image::filled(320, 240, false);
        vis.observe(&plane_depth(&cam, 0.48), Some(&empty), &cam, &pose)
            .unwrap();
        vis.observe(&plane_depth(&cam, 0.0), None, &cam, &pose)
            .unwrap();
        vis.observe(&plane_depth(&cam, f32::NAN), None, &cam, &pose)
            .unwrap();
        assert_eq!(vis.fraction(), 0.0);
        let small = Image::filled(100, 100, 0.48f32);
        assert!(vis.observe(&small, None, &cam, &pose).is_err());
    }

    #[test]
    fn turning_the_object_around_sees_more_of_it() {
        let cube = TriMesh::cuboid(Vec3::repeat(0.04));
        let cam = PinholeCamera::new(500.0, 500.0, 159.5, 119.5, 320, 240).unwrap();
        let mut vis = VisibleSurface::from_mesh(&cube, 6000, 2).unwrap();
        // Four quarter turns about the vertical axis: four side faces, not top or bottom.
        for k in 0..4 {
            let angle = k as f64 * std::f64::consts::FRAC_PI_2;
            let pose = at(angle);
            vis.observe(&plane_depth(&cam, 0.48), None, &cam, &pose)
                .unwrap();
        }
        assert!(
            (vis.fraction() - 4.0 / 6.0).abs() < 0.04,
            "{}",
            vis.fraction()
        );
    }

    #[test]
    fn a_front_only_reconstruction_scores_well_against_the_visible_part_only() {
        use crate::{ChamferOptions, chamfer, chamfer_observed};
        let cube = TriMesh::cuboid(Vec3::repeat(0.04));
        let front = TriMesh::new(
            cube.vertices.clone(),
            cube.faces
                .iter()
                .copied()
                .filter(|f| {
                    f.iter()
                        .all(|&i| (cube.vertices[i as usize].z + 0.02).abs() < 1e-12)
                })
                .collect(),
        )
        .unwrap();
        assert_eq!(front.faces.len(), 2);
        let cam = PinholeCamera::new(500.0, 500.0, 159.5, 119.5, 320, 240).unwrap();
        let pose = at(0.0);
        let mut vis = VisibleSurface::from_mesh(&cube, 20_000, 3).unwrap();
        vis.observe(&plane_depth(&cam, 0.48), None, &cam, &pose)
            .unwrap();
        let opts = ChamferOptions {
            n_samples: 20_000,
            ..ChamferOptions::default()
        };
        let full = chamfer(&cube, &front, &pose, &pose, &opts).unwrap();
        let seen =
            chamfer_observed(&cube, &vis.visible_points(), &front, &pose, &pose, &opts).unwrap();
        // Against the whole cube the missing five faces cost centimetres of completeness; against
        // what was seen only the sampling spacing (~0.3 mm) remains.
        assert!(full.gt_to_pred_m > 0.01, "{full:?}");
        assert!(seen.chamfer_cm < 0.05, "{seen:?}");
        assert!(seen.pred_to_gt_m < 1e-3, "{seen:?}");
        assert!(chamfer_observed(&cube, &[], &front, &pose, &pose, &opts).is_err());
    }
}
