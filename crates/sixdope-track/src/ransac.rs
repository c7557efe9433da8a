//! Rigid registration of 3D correspondences: weighted Kabsch/Umeyama (no scale) and RANSAC over
//! minimal 3-point samples with a distance and a normal-angle inlier gate, refit on the inliers.
//!
//! Used to get a frame's pose relative to another frame from feature matches lifted to 3D.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sixdope_geom::{Mat3, Se3, Vec3, so3};

/// Least-squares rigid transform `T` minimising `sum_i w_i |T src_i - dst_i|^2` (Kabsch with
/// weights, reflection-corrected). `None` when fewer than 3 points, weights sum to ~0, or the
/// points are degenerate (collinear): then the rotation is not determined.
pub fn kabsch(src: &[Vec3], dst: &[Vec3], weights: Option<&[f64]>) -> Option<Se3> {
    let n = src.len();
    if n < 3 || dst.len() != n || weights.is_some_and(|w| w.len() != n) {
        return None;
    }
    let w = |i: usize| weights.map_or(1.0, |w| w[i]);
    let wsum: f64 = (0..n).map(w).sum();
    if wsum.is_nan() || wsum <= 1e-12 {
        return None;
    }
    let cs = (0..n).map(|i| src[i] * w(i)).sum::<Vec3>() / wsum;
    let cd = (0..n).map(|i| dst[i] * w(i)).sum::<Vec3>() / wsum;
    let mut h = Mat3::zeros();
    for i in 0..n {
        h += (src[i] - cs) * (dst[i] - cd).transpose() * w(i);
    }
    if !h.iter().all(|v| v.is_finite()) {
        return None;
    }
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let s = svd.singular_values;
    // Collinear or coincident points: the second singular value vanishes.
    if s[1] <= 1e-9 * s[0].max(1e-300) || s[0] <= 1e-18 {
        return None;
    }
    let v = vt.transpose();
    let mut d = Mat3::identity();
    if (v * u.transpose()).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = so3::orthonormalize(&(v * d * u.transpose()));
    let t = cd - r * cs;
    let out = Se3::new(r, t);
    out.is_finite().then_some(out)
}

/// RANSAC settings.
#[derive(Debug, Clone, Copy)]
pub struct RansacConfig {
    /// Number of 3-point hypotheses drawn (at most).
    pub iterations: usize,
    /// Inlier distance `|T src - dst|`, metres.
    pub inlier_dist: f64,
    /// Inlier normal gate: maximum angle between the transformed source normal and the target
    /// normal, radians (ignored where normals are not given).
    pub max_normal_angle: f64,
    /// Fewest inliers for a result.
    pub min_inliers: usize,
    /// Minimum side of a sampled triangle, metres (rejects near-degenerate samples).
    pub min_sample_spread: f64,
    /// Seed of the sampler, so that runs are reproducible.
    pub seed: u64,
    /// The final refit weights each inlier by [`frontal_weight`] of its two ends with this power
    /// (0 = unweighted). On curved surfaces a keypoint seen obliquely is localized towards the
    /// less foreshortened side, so its lifted 3D point lags the true motion (a can spinning about
    /// its axis is tracked ~10% too slowly); frontal keypoints are nearly unbiased.
    pub frontal_power: f64,
}

impl Default for RansacConfig {
    fn default() -> Self {
        Self {
            iterations: 300,
            inlier_dist: 0.01,
            max_normal_angle: 45f64.to_radians(),
            min_inliers: 8,
            min_sample_spread: 0.005,
            seed: 0x5eed,
            frontal_power: 2.0,
        }
    }
}

/// A RANSAC result: the transform mapping source points onto target points, and its inliers.
#[derive(Debug, Clone)]
pub struct RansacResult {
    /// `T_dst_src`, refit on all inliers.
    pub transform: Se3,
    /// Indices (into the correspondence list) of the inliers of `transform`.
    pub inliers: Vec<usize>,
    /// Root-mean-square inlier distance, metres.
    pub rmse: f64,
}

/// One 3D correspondence with optional unit normals (both in their own frames).
#[derive(Debug, Clone, Copy)]
pub struct Correspondence {
    /// Point in the source frame, metres.
    pub src: Vec3,
    /// Point in the target frame, metres.
    pub dst: Vec3,
    /// Unit normal at `src` in the source frame (zero vector when unknown).
    pub src_normal: Vec3,
    /// Unit normal at `dst` in the target frame (zero vector when unknown).
    pub dst_normal: Vec3,
}

fn is_inlier(t: &Se3, c: &Correspondence, dist2: f64, cos_gate: f64) -> Option<f64> {
    let d2 = (t.transform_point(&c.src) - c.dst).norm_squared();
    if d2 > dist2 {
        return None;
    }
    let ns = c.src_normal;
    let nd = c.dst_normal;
    if ns.norm_squared() > 0.5 && nd.norm_squared() > 0.5 {
        let cos = (t.rotation * ns).dot(&nd);
        if cos < cos_gate {
            return None;
        }
    }
    Some(d2)
}

fn inliers_of(t: &Se3, corr: &[Correspondence], cfg: &RansacConfig) -> (Vec<usize>, f64) {
    let dist2 = cfg.inlier_dist * cfg.inlier_dist;
    let cos_gate = cfg.max_normal_angle.cos();
    let mut idx = Vec::new();
    let mut cost = 0.0;
    for (i, c) in corr.iter().enumerate() {
        match is_inlier(t, c, dist2, cos_gate) {
            Some(d2) => {
                idx.push(i);
                cost += d2;
            }
            None => cost += dist2,
        }
    }
    (idx, cost)
}

/// How frontally the camera at the origin sees a surface point `p` with unit normal `n` (both
/// in that camera's frame): `max(0, -n . p / |p|)^power`, in `(0, 1]` (at least 1e-3, so a match
/// seen edge-on still counts a little). A zero normal (unknown) gets [`UNKNOWN_NORMAL_WEIGHT`];
/// `power <= 0` gives 1.
pub fn frontal_weight(p: &Vec3, n: &Vec3, power: f64) -> f64 {
    if power <= 0.0 {
        return 1.0;
    }
    let len = p.norm();
    if n.norm_squared() < 0.5 || len <= 0.0 || !len.is_finite() {
        return UNKNOWN_NORMAL_WEIGHT;
    }
    let c = (-n.dot(p) / len).clamp(0.0, 1.0);
    c.powf(power).max(1e-3)
}

/// Weight [`frontal_weight`] gives a point whose normal is unknown.
pub const UNKNOWN_NORMAL_WEIGHT: f64 = 0.5;

fn refit(corr: &[Correspondence], idx: &[usize], power: f64) -> Option<Se3> {
    let src: Vec<Vec3> = idx.iter().map(|&i| corr[i].src).collect();
    let dst: Vec<Vec3> = idx.iter().map(|&i| corr[i].dst).collect();
    if power <= 0.0 {
        return kabsch(&src, &dst, None);
    }
    let w: Vec<f64> = idx
        .iter()
        .map(|&i| {
            let c = &corr[i];
            frontal_weight(&c.src, &c.src_normal, power)
                * frontal_weight(&c.dst, &c.dst_normal, power)
        })
        .collect();
    kabsch(&src, &dst, Some(&w))
}

/// Robustly estimates `T_dst_src` from correspondences containing outliers: 3-point samples,
/// Kabsch, inliers by distance and normal angle (MSAC score), then refit on the inliers until the
/// inlier set stops growing. `None` when no hypothesis reaches `cfg.min_inliers`.
pub fn ransac_rigid(corr: &[Correspondence], cfg: &RansacConfig) -> Option<RansacResult> {
    let n = corr.len();
    if n < 3 || n < cfg.min_inliers {
        return None;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let spread2 = cfg.min_sample_spread * cfg.min_sample_spread;
    let mut best: Option<(Se3, usize, f64)> = None;
    let mut iters = cfg.iterations;
    let mut k = 0;
    while k < iters {
        k += 1;
        let a = rng.random_range(0..n);
        let b = rng.random_range(0..n);
        let c = rng.random_range(0..n);
        if a == b || b == c || a == c {
            continue;
        }
        let s = [corr[a].src, corr[b].src, corr[c].src];
        let d = [corr[a].dst, corr[b].dst, corr[c].dst];
        // Rigid motions preserve distances: a cheap rejection of wrong samples.
        let mut ok = true;
        for (i, j) in [(0, 1), (1, 2), (0, 2)] {
            let ls = (s[i] - s[j]).norm_squared();
            let ld = (d[i] - d[j]).norm();
            if ls < spread2 || (ls.sqrt() - ld).abs() > 2.0 * cfg.inlier_dist {
                ok = false;
            }
        }
        if !ok {
            continue;
        }
        let Some(t) = kabsch(&s, &d, None) else {
            continue;
        };
        let (idx, cost) = inliers_of(&t, corr, cfg);
        if idx.len() >= 3 && best.as_ref().is_none_or(|(_, _, bc)| cost < *bc) {
            // Adaptive stopping (99% confidence of an all-inlier sample).
            let ratio = idx.len() as f64 / n as f64;
            let p_good = ratio.powi(3).clamp(1e-9, 1.0 - 1e-12);
            let need = ((1.0 - 0.99f64).ln() / (1.0 - p_good).ln()).ceil();
            if need.is_finite() && need >= 0.0 {
                iters = iters.min((need as usize).max(20));
            }
            best = Some((t, idx.len(), cost));
        }
    }
    let (mut t, _, _) = best?;
    let (mut idx, _) = inliers_of(&t, corr, cfg);
    for _ in 0..4 {
        let Some(t2) = refit(corr, &idx, cfg.frontal_power) else {
            break;
        };
        let (idx2, _) = inliers_of(&t2, corr, cfg);
        if idx2.len() < idx.len() {
            break;
        }
        let grown = idx2.len() > idx.len();
        t = t2;
        idx = idx2;
        if !grown {
            break;
        }
    }
    if idx.len() < cfg.min_inliers {
        return None;
    }
    let rmse = (idx
        .iter()
        .map(|&i| (t.transform_point(&corr[i].src) - corr[i].dst).norm_squared())
        .sum::<f64>()
        / idx.len() as f64)
        .sqrt();
    Some(RansacResult {
        transform: t,
        inliers: idx,
        rmse,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use sixdope_geom::Vec6;

    fn random_points(n: usize, seed: u64) -> Vec<Vec3> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                Vec3::new(
                    rng.random_range(-0.1..0.1),
                    rng.random_range(-0.1..0.1),
                    rng.random_range(0.5..0.7),
                )
            })
            .collect()
    }

    #[test]
    fn frontal_weight_is_the_powered_cosine_to_the_camera() {
        let p = Vec3::new(0.0, 0.0, 0.5);
        // Facing the camera.
        assert!((frontal_weight(&p, &Vec3::new(0.0, 0.0, -1.0), 2.0) - 1.0).abs() < 1e-12);
        // 60 degrees off the ray: cos = 0.5, squared.
        let n = Vec3::new(60f64.to_radians().sin(), 0.0, -60f64.to_radians().cos());
        assert!((frontal_weight(&p, &n, 2.0) - 0.25).abs() < 1e-12);
        assert!((frontal_weight(&p, &n, 4.0) - 0.0625).abs() < 1e-12);
        // Facing away: the floor, not zero.
        assert!((frontal_weight(&p, &Vec3::new(0.0, 0.0, 1.0), 2.0) - 1e-3).abs() < 1e-12);
        // Unknown normal, and weighting off.
        assert_eq!(
            frontal_weight(&p, &Vec3::zeros(), 2.0),
            UNKNOWN_NORMAL_WEIGHT
        );
        assert_eq!(frontal_weight(&p, &n, 0.0), 1.0);
    }

    #[test]
    fn frontal_refit_discounts_oblique_inliers() {
        // Frontal points move exactly; oblique ones (normals 70 degrees off their rays) lag by
        // a few millimetres, as keypoints seen obliquely on a curved surface do.
        let t = Se3::exp(&Vec6::new(0.01, 0.0, 0.0, 0.0, 0.05, 0.0));
        let src = random_points(60, 4);
        let corr: Vec<Correspondence> = src
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let oblique = i % 2 == 0;
                let ray = s.normalize();
                let side = ray.cross(&Vec3::y()).normalize();
                let a = if oblique { 70f64 } else { 0.0 }.to_radians();
                let n = -ray * a.cos() + side * a.sin();
                let mut d = t.transform_point(s);
                if oblique {
                    d -= (d - s) * 0.3;
                }
                Correspondence {
                    src: *s,
                    dst: d,
                    src_normal: n,
                    dst_normal: t.rotation * n,
                }
            })
            .collect();
        let err = |power: f64| {
            let cfg = RansacConfig {
                frontal_power: power,
                inlier_dist: 0.02,
                ..Default::default()
            };
            let res = ransac_rigid(&corr, &cfg).expect("solvable");
            assert_eq!(res.inliers.len(), 60);
            (res.transform * t.inverse()).log().norm()
        };
        let (plain, weighted) = (err(0.0), err(2.0));
        assert!(
            weighted < 0.3 * plain,
            "weighted {weighted} vs plain {plain}"
        );
    }

    #[test]
    fn kabsch_recovers_exact_transform_and_rejects_degenerate() {
        let t = Se3::exp(&Vec6::new(0.1, -0.05, 0.2, 0.4, -0.3, 1.2));
        let src = random_points(20, 1);
        let dst: Vec<Vec3> = src.iter().map(|p| t.transform_point(p)).collect();
        let est = kabsch(&src, &dst, None).expect("well posed");
        assert!((est.to_matrix() - t.to_matrix()).norm() < 1e-10);
        // Weights: a point with weight zero may be anything.
        let mut dst2 = dst.clone();
        dst2[0] += Vec3::new(1.0, 2.0, 3.0);
        let mut w = vec![1.0; 20];
        w[0] = 0.0;
        let est = kabsch(&src, &dst2, Some(&w)).expect("well posed");
        assert!((est.to_matrix() - t.to_matrix()).norm() < 1e-10);
        // Collinear points do not determine a rotation.
        let line: Vec<Vec3> = (0..5).map(|i| Vec3::new(i as f64, 0.0, 0.0)).collect();
        assert!(kabsch(&line, &line, None).is_none());
        assert!(kabsch(&src[..2], &dst[..2], None).is_none());
    }

    #[test]
    fn ransac_finds_inliers_among_40_percent_outliers() {
        let t = Se3::exp(&Vec6::new(0.03, 0.02, -0.04, 0.1, 0.5, -0.2));
        let src = random_points(100, 2);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut corr = Vec::new();
        let mut truth = Vec::new();
        for (i, p) in src.iter().enumerate() {
            let outlier = i % 5 < 2;
            let noise = Vec3::new(
                rng.random_range(-0.001..0.001),
                rng.random_range(-0.001..0.001),
                rng.random_range(-0.001..0.001),
            );
            let dst = if outlier {
                Vec3::new(
                    rng.random_range(-0.2..0.2),
                    rng.random_range(-0.2..0.2),
                    rng.random_range(0.4..0.8),
                )
            } else {
                t.transform_point(p) + noise
            };
            truth.push(!outlier);
            corr.push(Correspondence {
                src: *p,
                dst,
                src_normal: Vec3::zeros(),
                dst_normal: Vec3::zeros(),
            });
        }
        let res = ransac_rigid(&corr, &RansacConfig::default()).expect("solvable");
        let dt = res.transform * t.inverse();
        assert!(dt.translation.norm() < 2e-3, "{:?}", dt.translation);
        assert!(dt.angle() < 1f64.to_radians());
        assert_eq!(res.inliers.len(), 60, "exactly the 60 true inliers");
        assert!(res.inliers.iter().all(|&i| truth[i]));
        assert!(res.rmse < 2e-3);
    }

    #[test]
    fn ransac_normal_gate_rejects_flipped_normals() {
        let t = Se3::exp(&Vec6::new(0.01, 0.0, 0.0, 0.0, 0.0, 0.3));
        let src = random_points(30, 4);
        let corr: Vec<Correspondence> = src
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let n = Vec3::new(0.0, 0.0, -1.0);
                let nd = t.rotation * n;
                Correspondence {
                    src: *p,
                    dst: t.transform_point(p),
                    src_normal: n,
                    // Every third target normal points away: those must not count.
                    dst_normal: if i % 3 == 0 { -nd } else { nd },
                }
            })
            .collect();
        let res = ransac_rigid(&corr, &RansacConfig::default()).expect("solvable");
        assert_eq!(res.inliers.len(), 20);
        assert!(res.inliers.iter().all(|i| i % 3 != 0));
    }

    #[test]
    fn ransac_gives_up_on_pure_noise() {
        let a = random_points(40, 5);
        let b = random_points(40, 6);
        let corr: Vec<Correspondence> = a
            .iter()
            .zip(&b)
            .map(|(s, d)| Correspondence {
                src: *s,
                dst: *d,
                src_normal: Vec3::zeros(),
                dst_normal: Vec3::zeros(),
            })
            .collect();
        let cfg = RansacConfig {
            min_inliers: 10,
            inlier_dist: 0.002,
            ..Default::default()
        };
        assert!(ransac_rigid(&corr, &cfg).is_none());
    }
}
