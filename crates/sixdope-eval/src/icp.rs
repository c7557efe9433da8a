//! Rigid registration of point sets: the closed-form Kabsch/Umeyama fit (no scale) and
//! point-to-point ICP as Open3D's `registration_icp` runs it in the BundleSDF mesh benchmark
//! (nearest neighbour within a distance threshold, identity start, at most 30 iterations, stop when
//! fitness and inlier RMSE change by less than 1e-6).

use sixdope_geom::{KdTree3, Mat3, Se3, Vec3};

use crate::EvalError;

/// The rigid `T` minimising `sum |T * src_i - dst_i|^2` over paired points (Kabsch / Umeyama
/// without scale, via a 3x3 SVD; a reflection is turned into the nearest rotation).
///
/// Fails with fewer than 3 pairs, unequal lengths, or non-finite input. Collinear input gives a
/// valid rotation that is not unique about the line.
pub fn kabsch(src: &[Vec3], dst: &[Vec3]) -> Result<Se3, EvalError> {
    if src.len() != dst.len() {
        return Err(EvalError::Invalid(format!(
            "kabsch: {} source points but {} target points",
            src.len(),
            dst.len()
        )));
    }
    if src.len() < 3 {
        return Err(EvalError::Invalid(format!(
            "kabsch: needs at least 3 point pairs, got {}",
            src.len()
        )));
    }
    let n = src.len() as f64;
    let cs = src.iter().sum::<Vec3>() / n;
    let cd = dst.iter().sum::<Vec3>() / n;
    let mut h = Mat3::zeros();
    for (s, d) in src.iter().zip(dst) {
        h += (s - cs) * (d - cd).transpose();
    }
    if !h.iter().all(|v| v.is_finite()) || !cs.iter().chain(cd.iter()).all(|v| v.is_finite()) {
        return Err(EvalError::Invalid("kabsch: non-finite points".into()));
    }
    let svd = h.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(EvalError::Invalid("kabsch: SVD did not converge".into()));
    };
    let v = v_t.transpose();
    let mut d = Mat3::identity();
    if (v * u.transpose()).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = v * d * u.transpose();
    Ok(Se3::new(r, cd - r * cs))
}

/// Settings of [`icp_point_to_point`]; the defaults are those of the BundleSDF benchmark.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct IcpOptions {
    /// Pairs farther apart than this are ignored, metres (BundleSDF: 0.02).
    pub max_correspondence_m: f64,
    /// Iteration cap (Open3D default: 30).
    pub max_iterations: usize,
    /// Stop when fitness changes by less than this (Open3D default: 1e-6).
    pub relative_fitness: f64,
    /// Stop when inlier RMSE changes by less than this, metres (Open3D default: 1e-6).
    pub relative_rmse: f64,
}

impl Default for IcpOptions {
    fn default() -> Self {
        Self {
            max_correspondence_m: 0.02,
            max_iterations: 30,
            relative_fitness: 1e-6,
            relative_rmse: 1e-6,
        }
    }
}

/// Outcome of [`icp_point_to_point`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpResult {
    /// `T_target_source`: maps the source points onto the target.
    pub transform: Se3,
    /// Fraction of source points with a target point within the threshold, after the last step.
    pub fitness: f64,
    /// RMS distance of those inlier pairs, metres.
    pub inlier_rmse_m: f64,
    /// Kabsch updates applied.
    pub iterations: usize,
}

/// Point-to-point ICP from the identity: pair every moved source point with its nearest target
/// point, keep pairs closer than the threshold, re-fit with [`kabsch`] against the original source
/// points, repeat. Returns the identity (fitness 0) when fewer than 3 pairs are ever found, as
/// Open3D does when nothing is in range.
pub fn icp_point_to_point(
    source: &[Vec3],
    target: &KdTree3,
    target_points: &[Vec3],
    opts: &IcpOptions,
) -> Result<IcpResult, EvalError> {
    use rayon::prelude::*;
    if target.len() != target_points.len() {
        return Err(EvalError::Invalid(
            "icp: the k-d tree was not built over the target points given".into(),
        ));
    }
    let evaluate = |t: &Se3| -> (Vec<(usize, usize)>, f64, f64) {
        let pairs: Vec<(usize, usize, f64)> = source
            .par_iter()
            .enumerate()
            .filter_map(|(i, s)| {
                let (j, d) = target.nearest(&t.transform_point(s));
                (d <= opts.max_correspondence_m).then_some((i, j, d))
            })
            .collect();
        let fitness = pairs.len() as f64 / source.len().max(1) as f64;
        let rmse = if pairs.is_empty() {
            0.0
        } else {
            (pairs.iter().map(|p| p.2 * p.2).sum::<f64>() / pairs.len() as f64).sqrt()
        };
        (
            pairs.into_iter().map(|p| (p.0, p.1)).collect(),
            fitness,
            rmse,
        )
    };
    let mut t = Se3::identity();
    let (mut pairs, mut fitness, mut rmse) = evaluate(&t);
    let mut iterations = 0;
    for _ in 0..opts.max_iterations {
        if pairs.len() < 3 {
            break;
        }
        let src: Vec<Vec3> = pairs.iter().map(|&(i, _)| source[i]).collect();
        let dst: Vec<Vec3> = pairs.iter().map(|&(_, j)| target_points[j]).collect();
        t = kabsch(&src, &dst)?;
        iterations += 1;
        let (p, f, r) = evaluate(&t);
        let converged =
            (f - fitness).abs() < opts.relative_fitness && (r - rmse).abs() < opts.relative_rmse;
        (pairs, fitness, rmse) = (p, f, r);
        if converged {
            break;
        }
    }
    Ok(IcpResult {
        transform: t,
        fitness,
        inlier_rmse_m: rmse,
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use sixdope_geom::{TriMesh, Vec6};

    #[test]
    fn kabsch_recovers_exact_transform() {
        let src: Vec<Vec3> = (0..50)
            .map(|i| {
                let f = i as f64;
                Vec3::new((f * 0.7).sin(), (f * 1.3).cos(), (f * 0.29).sin() * 2.0)
            })
            .collect();
        let t = Se3::exp(&Vec6::new(0.3, -0.1, 0.7, 1.2, -0.4, 2.5));
        let dst: Vec<Vec3> = src.iter().map(|p| t.transform_point(p)).collect();
        let est = kabsch(&src, &dst).unwrap();
        assert!((est.to_matrix() - t.to_matrix()).norm() < 1e-10);
        assert!((est.rotation.determinant() - 1.0).abs() < 1e-12);
        assert!(kabsch(&src[..2], &dst[..2]).is_err());
        assert!(kabsch(&src, &dst[..10]).is_err());
    }

    #[test]
    fn icp_undoes_small_misalignment() {
        let mesh = TriMesh::cuboid(Vec3::new(0.1, 0.06, 0.04));
        let target: Vec<Vec3> = mesh
            .sample_surface(4000, 1)
            .unwrap()
            .into_iter()
            .map(|p| p.0)
            .collect();
        let tree = KdTree3::new(&target).unwrap();
        let off = Se3::exp(&Vec6::new(0.004, -0.003, 0.002, 0.03, -0.02, 0.04));
        let source: Vec<Vec3> = target.iter().map(|p| off.transform_point(p)).collect();
        let r = icp_point_to_point(&source, &tree, &target, &IcpOptions::default()).unwrap();
        let residual = r.transform * off;
        assert!(residual.log().norm() < 1e-6, "{:?}", residual.log());
        assert!(r.fitness > 0.999 && r.inlier_rmse_m < 1e-6, "{r:?}");
        // Nothing within the threshold: identity, fitness 0.
        let far: Vec<Vec3> = target
            .iter()
            .map(|p| p + Vec3::new(1.0, 0.0, 0.0))
            .collect();
        let r = icp_point_to_point(&far, &tree, &target, &IcpOptions::default()).unwrap();
        assert_eq!(r.iterations, 0);
        assert_eq!(r.fitness, 0.0);
    }
}
