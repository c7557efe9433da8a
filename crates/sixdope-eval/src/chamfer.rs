//! Chamfer distance between a reconstructed mesh and the ground-truth mesh, in centimetres, as
//! BundleSDF's `benchmark_ho3d.py` computes it:
//! 1. move the predicted mesh (tracker's object frame) into the GT object frame with
//!    `gt_0^-1 * pred_0`, the poses of one reference frame;
//! 2. crop it: drop every face with a vertex outside the GT bounding box grown by 0.3 m;
//! 3. sample both surfaces uniformly by area;
//! 4. optionally refine with point-to-point ICP (2 cm threshold) of predicted onto GT samples;
//! 5. `CD = 0.5 * (mean d(gt -> pred) + mean d(pred -> gt)) * 100`, nearest-neighbour distances.
//!
//! Differences from the script, by design: BundleSDF's GT is the HO3D `visible_mesh.ply` cloud
//! (5 mm voxels) and it keeps only the largest connected component of the cropped prediction; here
//! both surfaces are the given meshes, sampled with the same seed (so a mesh scores exactly 0
//! against itself), and no component filtering is done.

use sixdope_geom::{KdTree3, ObjectInCamera, Se3, TriMesh, Vec3};

use crate::EvalError;
use crate::icp::{IcpOptions, icp_point_to_point};

/// Settings of [`chamfer`]; the defaults follow the BundleSDF benchmark.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ChamferOptions {
    /// Refine the predicted samples onto the GT samples with point-to-point ICP first.
    pub icp: bool,
    /// ICP settings (2 cm threshold, 30 iterations).
    pub icp_options: IcpOptions,
    /// Surface samples per mesh (BundleSDF samples 99999 on the prediction).
    pub n_samples: usize,
    /// Sampling seed, used for both meshes.
    pub seed: u64,
    /// Growth of the GT bounding box for the crop, metres (BundleSDF: 0.3).
    pub crop_margin_m: f64,
}

impl Default for ChamferOptions {
    fn default() -> Self {
        Self {
            icp: false,
            icp_options: IcpOptions::default(),
            n_samples: 100_000,
            seed: 0,
            crop_margin_m: 0.3,
        }
    }
}

/// What [`chamfer`] measured.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ChamferReport {
    /// Chamfer distance, centimetres.
    pub chamfer_cm: f64,
    /// Mean distance from GT samples to their nearest predicted sample, metres.
    pub gt_to_pred_m: f64,
    /// Mean distance from predicted samples to their nearest GT sample, metres.
    pub pred_to_gt_m: f64,
    /// Predicted faces kept by the crop, of `pred_faces_total`.
    pub pred_faces_kept: usize,
    /// Faces of the predicted mesh before the crop.
    pub pred_faces_total: usize,
    /// ICP fitness (inlier fraction of predicted samples) when ICP ran.
    pub icp_fitness: Option<f64>,
    /// ICP inlier RMSE, metres, when ICP ran.
    pub icp_rmse_m: Option<f64>,
}

/// The Chamfer distance in centimetres with default options apart from `icp`, `n_samples` and
/// `seed`. `t_gt0` / `t_pred0` are the GT and predicted object-in-camera poses of the same
/// reference frame (see [`crate::pose::reference_frame`]); the GT mesh is in the GT object
/// frame, the predicted mesh in the tracker's object frame.
pub fn chamfer_cm(
    gt_mesh: &TriMesh,
    pred_mesh: &TriMesh,
    t_gt0: &ObjectInCamera,
    t_pred0: &ObjectInCamera,
    icp: bool,
    n_samples: usize,
    seed: u64,
) -> Result<f64, EvalError> {
    let opts = ChamferOptions {
        icp,
        n_samples,
        seed,
        ..ChamferOptions::default()
    };
    Ok(chamfer(gt_mesh, pred_mesh, t_gt0, t_pred0, &opts)?.chamfer_cm)
}

/// The Chamfer distance with all its parts; see the module documentation for the steps.
pub fn chamfer(
    gt_mesh: &TriMesh,
    pred_mesh: &TriMesh,
    t_gt0: &ObjectInCamera,
    t_pred0: &ObjectInCamera,
    opts: &ChamferOptions,
) -> Result<ChamferReport, EvalError> {
    check_samples(opts)?;
    let gt_pts = gt_samples(gt_mesh, opts)?;
    chamfer_core(gt_mesh, &gt_pts, None, pred_mesh, t_gt0, t_pred0, opts)
}

/// [`chamfer`] with completeness measured only over `observed`, the samples of the GT surface
/// (GT object frame, metres) that the sequence saw ([`crate::VisibleSurface::visible_points`]):
/// `CD = 0.5 * (mean d(observed -> pred) + mean d(pred -> full GT)) * 100`. A single camera
/// cannot rebuild what it never saw, so the unseen part does not count against completeness
/// (BundleSDF scores HO3D against its `visible_mesh.ply` for the same reason), while accuracy
/// (and ICP, when on) still uses the whole GT surface, so nothing the reconstruction invents
/// there is forgiven.
pub fn chamfer_observed(
    gt_mesh: &TriMesh,
    observed: &[Vec3],
    pred_mesh: &TriMesh,
    t_gt0: &ObjectInCamera,
    t_pred0: &ObjectInCamera,
    opts: &ChamferOptions,
) -> Result<ChamferReport, EvalError> {
    check_samples(opts)?;
    if observed.is_empty() || observed.iter().any(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(EvalError::Invalid(format!(
            "Chamfer distance needs finite observed ground-truth samples, got {} (none observed?)",
            observed.len()
        )));
    }
    let gt_pts = gt_samples(gt_mesh, opts)?;
    chamfer_core(
        gt_mesh,
        &gt_pts,
        Some(observed),
        pred_mesh,
        t_gt0,
        t_pred0,
        opts,
    )
}

/// Steps 1-5 of the module documentation; completeness over `complete_over` when given, else
/// over `gt_pts`.
fn chamfer_core(
    gt_mesh: &TriMesh,
    gt_pts: &[Vec3],
    complete_over: Option<&[Vec3]>,
    pred_mesh: &TriMesh,
    t_gt0: &ObjectInCamera,
    t_pred0: &ObjectInCamera,
    opts: &ChamferOptions,
) -> Result<ChamferReport, EvalError> {
    pred_mesh
        .validate()
        .map_err(|e| EvalError::Invalid(format!("predicted mesh: {e}")))?;
    let (lo, hi) = gt_mesh
        .bounds()
        .ok_or_else(|| EvalError::Invalid("ground-truth mesh has no vertices".into()))?;
    let m = Vec3::repeat(opts.crop_margin_m);
    let (lo, hi) = (lo - m, hi + m);

    // Tracker object frame -> camera -> GT object frame.
    let t_gtobj_predobj: Se3 = *(t_gt0.inverse() * *t_pred0).se3();
    let moved = pred_mesh.transformed(&t_gtobj_predobj);
    let inside = |v: &Vec3| (0..3).all(|k| v[k] >= lo[k] && v[k] <= hi[k]);
    let faces: Vec<[u32; 3]> = moved
        .faces
        .iter()
        .copied()
        .filter(|f| f.iter().all(|&i| inside(&moved.vertices[i as usize])))
        .collect();
    let pred_faces_total = moved.faces.len();
    let pred_faces_kept = faces.len();
    let cropped = TriMesh { faces, ..moved };

    let mut pred_pts = samples(
        &cropped,
        opts,
        "predicted mesh (after moving it into the GT frame and cropping to the GT box + margin)",
    )?;

    let gt_tree = KdTree3::new(gt_pts)?;
    let (mut icp_fitness, mut icp_rmse_m) = (None, None);
    if opts.icp {
        let r = icp_point_to_point(&pred_pts, &gt_tree, gt_pts, &opts.icp_options)?;
        for p in &mut pred_pts {
            *p = r.transform.transform_point(p);
        }
        icp_fitness = Some(r.fitness);
        icp_rmse_m = Some(r.inlier_rmse_m);
    }
    let pred_tree = KdTree3::new(&pred_pts)?;
    let mean = |v: Vec<f64>| v.iter().sum::<f64>() / v.len() as f64;
    let gt_to_pred_m = mean(pred_tree.nearest_distances(complete_over.unwrap_or(gt_pts)));
    let pred_to_gt_m = mean(gt_tree.nearest_distances(&pred_pts));
    Ok(ChamferReport {
        chamfer_cm: 0.5 * (gt_to_pred_m + pred_to_gt_m) * 100.0,
        gt_to_pred_m,
        pred_to_gt_m,
        pred_faces_kept,
        pred_faces_total,
        icp_fitness,
        icp_rmse_m,
    })
}

fn gt_samples(gt_mesh: &TriMesh, opts: &ChamferOptions) -> Result<Vec<Vec3>, EvalError> {
    gt_mesh
        .validate()
        .map_err(|e| EvalError::Invalid(format!("ground-truth mesh: {e}")))?;
    samples(gt_mesh, opts, "ground-truth mesh")
}

fn check_samples(opts: &ChamferOptions) -> Result<(), EvalError> {
    if opts.n_samples == 0 {
        return Err(EvalError::Invalid(
            "Chamfer distance needs n_samples > 0".into(),
        ));
    }
    Ok(())
}

fn samples(mesh: &TriMesh, opts: &ChamferOptions, what: &str) -> Result<Vec<Vec3>, EvalError> {
    Ok(mesh
        .sample_surface(opts.n_samples, opts.seed)
        .map_err(|e| EvalError::Invalid(format!("{what}: {e}")))?
        .into_iter()
        .map(|(p, _)| p)
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use sixdope_geom::{Object, Transform, Vec6};

    fn pose(xi: [f64; 6]) -> ObjectInCamera {
        ObjectInCamera::from_se3(Se3::exp(&Vec6::from_row_slice(&xi)))
    }

    fn opts(icp: bool) -> ChamferOptions {
        ChamferOptions {
            icp,
            n_samples: 30_000,
            seed: 5,
            ..ChamferOptions::default()
        }
    }

    #[test]
    fn mesh_with_itself_is_zero_in_any_object_frame() {
        let gt = TriMesh::cylinder(0.04, 0.12, 64);
        let id = ObjectInCamera::identity();
        let r = chamfer(&gt, &gt, &id, &id, &opts(false)).unwrap();
        assert_eq!(r.chamfer_cm, 0.0);
        assert_eq!(r.pred_faces_kept, r.pred_faces_total);
        // The tracker's object frame differs by X: pred vertices are X^-1 * gt vertices and the
        // reference poses are gt_0 and gt_0 * X.
        let x: Transform<Object, Object> =
            Transform::from_se3(*pose([0.2, 0.1, -0.3, 0.4, -1.0, 2.0]).se3());
        let g0 = pose([0.0, 0.05, 0.7, 0.1, 0.2, 0.3]);
        let pred = gt.transformed(x.inverse().se3());
        let r = chamfer(&gt, &pred, &g0, &(g0 * x), &opts(false)).unwrap();
        assert!(r.chamfer_cm < 1e-9, "{r:?}");
    }

    #[test]
    fn plate_shifted_1mm_along_its_normal_is_about_0_1cm() {
        // A 20 x 20 cm plate, 4 mm thick, shifted 1 mm along its normal: the big faces sit 1 mm
        // apart, the rims (4 % of the area) slide along themselves.
        let gt = TriMesh::cuboid(Vec3::new(0.2, 0.2, 0.004));
        let shift = Se3::from_translation(Vec3::new(0.0, 0.0, 0.001));
        let pred = gt.transformed(&shift);
        let id = ObjectInCamera::identity();
        let cd = chamfer_cm(&gt, &pred, &id, &id, false, 30_000, 1).unwrap();
        eprintln!("plate shifted 1 mm: CD {cd:.4} cm");
        assert!(cd > 0.09 && cd <= 0.1 + 1e-9, "{cd}");
        // ICP takes the shift out.
        let cd = chamfer_cm(&gt, &pred, &id, &id, true, 30_000, 1).unwrap();
        assert!(cd < 0.005, "{cd}");
    }

    #[test]
    fn concentric_spheres_1mm_apart() {
        // Every point of one sphere is 1 mm from the other: CD = 0.1 cm up to faceting/sampling.
        let gt = TriMesh::uv_sphere(0.05, 48, 96);
        let pred = TriMesh::uv_sphere(0.051, 48, 96);
        let id = ObjectInCamera::identity();
        let r = chamfer(&gt, &pred, &id, &id, &opts(false)).unwrap();
        eprintln!("spheres 1 mm apart: CD {:.4} cm", r.chamfer_cm);
        assert!((r.chamfer_cm - 0.1).abs() < 0.01, "{r:?}");
        assert!((r.gt_to_pred_m - r.pred_to_gt_m).abs() < 2e-4, "{r:?}");
    }

    #[test]
    fn icp_refines_a_small_misregistration() {
        let gt = TriMesh::cuboid(Vec3::new(0.08, 0.05, 0.12));
        let off = Se3::exp(&Vec6::new(0.004, -0.002, 0.003, 0.02, 0.03, -0.01));
        let pred = gt.transformed(&off);
        let id = ObjectInCamera::identity();
        let without = chamfer(&gt, &pred, &id, &id, &opts(false)).unwrap();
        let with = chamfer(&gt, &pred, &id, &id, &opts(true)).unwrap();
        assert!(without.chamfer_cm > 0.15, "{without:?}");
        assert!(with.chamfer_cm < 0.02, "{with:?}");
        assert!(with.icp_fitness.unwrap() > 0.99);
    }

    #[test]
    fn crop_drops_far_geometry() {
        // The prediction holds the object plus a far-away floater (1 m off): the crop removes the
        // floater's faces, leaving exactly the GT faces, so CD is 0 again.
        let gt = TriMesh::cuboid(Vec3::new(0.1, 0.1, 0.1));
        let floater = TriMesh::uv_sphere(0.2, 8, 16)
            .transformed(&Se3::from_translation(Vec3::new(1.0, 0.0, 0.0)));
        let mut pred = gt.clone();
        let off = pred.vertices.len() as u32;
        pred.vertices.extend(floater.vertices.iter());
        pred.faces.extend(
            floater
                .faces
                .iter()
                .map(|f| [f[0] + off, f[1] + off, f[2] + off]),
        );
        let id = ObjectInCamera::identity();
        let r = chamfer(&gt, &pred, &id, &id, &opts(false)).unwrap();
        assert_eq!(r.pred_faces_kept, gt.faces.len());
        assert_eq!(r.chamfer_cm, 0.0);
        // Without the crop (huge margin) the floater dominates.
        let wide = ChamferOptions {
            crop_margin_m: 10.0,
            ..opts(false)
        };
        assert!(chamfer(&gt, &pred, &id, &id, &wide).unwrap().chamfer_cm > 5.0);
        // All of it outside: a clear error.
        let e = chamfer(&gt, &floater, &id, &id, &opts(false)).unwrap_err();
        assert!(e.to_string().contains("predicted mesh"), "{e}");
    }
}
