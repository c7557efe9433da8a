//! The online pose graph: nodes are frames with poses `T_obj_cam` (camera in the object frame),
//! edges are (a) sparse feature matches, residual `T_obj_cam_i p_i - T_obj_cam_j p_j` (3-vector,
//! object frame), and (b) dense projective point-to-plane terms between frame pairs on
//! downsampled depth, residual `n . (T_j q - T_i v)` with `v`, `n` the target frame's vertex and
//! normal where the source point `q` projects. Huber-weighted Gauss-Newton with
//! Levenberg-Marquardt damping on se(3), analytic Jacobians for left perturbations
//! `T' = exp(xi) T`. Fixed nodes (frame 0, keyframes the object field refined) are not moved.

use nalgebra::{DMatrix, DVector, Matrix3x6, RowVector6};
use sixdope_geom::{Mat3, Se3, Vec3, Vec6, so3};

use crate::observation::Observation;

/// Residual of a feature match and its Jacobians with respect to left perturbations of the two
/// node poses: `r = X_i p_i - X_j p_j` (object frame, metres).
pub fn feature_residual(
    xi: &Se3,
    xj: &Se3,
    pi: &Vec3,
    pj: &Vec3,
) -> (Vec3, Matrix3x6<f64>, Matrix3x6<f64>) {
    let a = xi.transform_point(pi);
    let b = xj.transform_point(pj);
    let mut ji = Matrix3x6::zeros();
    ji.fixed_view_mut::<3, 3>(0, 0).copy_from(&Mat3::identity());
    ji.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-so3::hat(&a)));
    let mut jj = Matrix3x6::zeros();
    jj.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&(-Mat3::identity()));
    jj.fixed_view_mut::<3, 3>(0, 3).copy_from(&so3::hat(&b));
    (a - b, ji, jj)
}

/// Point-to-plane residual and Jacobians: source point `q` (camera `j`), target vertex `v` and
/// normal `n` (camera `i`); `r = (R_i n) . (X_j q - X_i v)` in metres.
pub fn point_to_plane_residual(
    xi: &Se3,
    xj: &Se3,
    v: &Vec3,
    n: &Vec3,
    q: &Vec3,
) -> (f64, RowVector6<f64>, RowVector6<f64>) {
    let a = xj.transform_point(q);
    let b = xi.transform_point(v);
    let no = xi.transform_vector(n);
    let r = no.dot(&(a - b));
    let nxa = no.cross(&a);
    let ji = RowVector6::new(-no.x, -no.y, -no.z, nxa.x, nxa.y, nxa.z);
    let jj = RowVector6::new(no.x, no.y, no.z, -nxa.x, -nxa.y, -nxa.z);
    (r, ji, jj)
}

/// A node of the graph.
#[derive(Debug, Clone, Copy)]
pub struct GraphNode<'a> {
    /// `T_obj_cam` of this frame.
    pub pose: Se3,
    /// Held fixed when `true`.
    pub fixed: bool,
    /// The frame's data (dense maps and samples).
    pub obs: &'a Observation,
}

/// Feature matches between nodes `i` and `j`: camera-frame points of the same surface point.
#[derive(Debug, Clone, Default)]
pub struct FeatureEdge {
    /// First node.
    pub i: usize,
    /// Second node.
    pub j: usize,
    /// `(point in camera i, point in camera j)` pairs, metres.
    pub pairs: Vec<(Vec3, Vec3)>,
    /// Weight of each pair, multiplying [`GraphConfig::weight_feature`] (empty = all 1; the
    /// tracker down-weights keypoints seen obliquely, see
    /// [`crate::ransac::frontal_weight`]).
    pub weights: Vec<f64>,
}

impl FeatureEdge {
    /// Weight of pair `k` (1 when no weights are given).
    pub fn weight(&self, k: usize) -> f64 {
        self.weights.get(k).copied().unwrap_or(1.0)
    }
}

/// Optimizer settings.
#[derive(Debug, Clone, Copy)]
pub struct GraphConfig {
    /// Outer iterations (dense re-association each time).
    pub iterations: usize,
    /// Huber threshold of feature residuals, metres.
    pub huber_feature: f64,
    /// Huber threshold of dense residuals, metres.
    pub huber_dense: f64,
    /// Weight of each feature residual (relative to a dense one).
    pub weight_feature: f64,
    /// Weight of each dense residual.
    pub weight_dense: f64,
    /// Dense association gate at the first iteration, metres (it shrinks to `dense_gate_end`).
    pub dense_gate_start: f64,
    /// Dense association gate at the last iteration, metres.
    pub dense_gate_end: f64,
    /// Largest angle between associated normals, radians.
    pub dense_max_normal_angle: f64,
    /// Distance under which a dense sample counts as supported (for [`GraphReport`]), metres.
    pub support_dist: f64,
    /// Compute [`GraphReport::support`] (off for graphs whose nodes carry no dense data, such
    /// as the tracker's global keyframe graph; the support is then all zeros).
    pub support: bool,
}

impl Default for GraphConfig {
    fn default() -> Self {
        Self {
            iterations: 6,
            huber_feature: 0.005,
            huber_dense: 0.004,
            weight_feature: 20.0,
            weight_dense: 1.0,
            dense_gate_start: 0.03,
            dense_gate_end: 0.01,
            dense_max_normal_angle: 50f64.to_radians(),
            support_dist: 0.01,
            support: true,
        }
    }
}

/// What the optimization found.
#[derive(Debug, Clone, Default)]
pub struct GraphReport {
    /// Robust cost before and after, per residual.
    pub cost_before: f64,
    /// Robust cost after the last iteration.
    pub cost_after: f64,
    /// For every node: the fraction of its dense samples that, projected into any other node of
    /// the graph, land within `support_dist` of that node's surface (0 when it has no samples).
    pub support: Vec<f64>,
    /// Dense residuals in the last iteration.
    pub dense_terms: usize,
    /// Feature residuals (3-vectors) used.
    pub feature_terms: usize,
}

struct DenseTerm {
    i: usize,
    j: usize,
    v: Vec3,
    n: Vec3,
    q: Vec3,
}

fn huber_weight(r: f64, delta: f64) -> f64 {
    let a = r.abs();
    if a <= delta { 1.0 } else { delta / a }
}

fn huber_cost(r: f64, delta: f64) -> f64 {
    let a = r.abs();
    if a <= delta {
        0.5 * a * a
    } else {
        delta * (a - 0.5 * delta)
    }
}

/// Projective association of node `j`'s samples into node `i`'s downsampled maps.
fn associate(
    nodes: &[GraphNode],
    i: usize,
    j: usize,
    gate: f64,
    cos_gate: f64,
    out: &mut Vec<DenseTerm>,
) -> usize {
    let (ni, nj) = (&nodes[i], &nodes[j]);
    let t_ci_cj = ni.pose.inverse() * nj.pose;
    let mut supported = 0;
    for (q, nq) in nj.obs.samples.iter().zip(&nj.obs.sample_normals) {
        let c = t_ci_cj.transform_point(q);
        let Some(uv) = ni.obs.ds_camera.project(&c) else {
            continue;
        };
        let Some((v, n)) = ni.obs.surface_at(uv) else {
            continue;
        };
        let d = (c - v).norm();
        if d > gate {
            continue;
        }
        if (t_ci_cj.rotation * nq).dot(&n) < cos_gate {
            continue;
        }
        supported += 1;
        out.push(DenseTerm { i, j, v, n, q: *q });
    }
    supported
}

/// Fraction of node `j`'s samples supported by node `i` within `dist` metres.
fn support_count(nodes: &[GraphNode], i: usize, j: usize, dist: f64, cos_gate: f64) -> Vec<bool> {
    let (ni, nj) = (&nodes[i], &nodes[j]);
    let t_ci_cj = ni.pose.inverse() * nj.pose;
    nj.obs
        .samples
        .iter()
        .zip(&nj.obs.sample_normals)
        .map(|(q, nq)| {
            let c = t_ci_cj.transform_point(q);
            let Some(uv) = ni.obs.ds_camera.project(&c) else {
                return false;
            };
            let Some((v, n)) = ni.obs.surface_at(uv) else {
                return false;
            };
            (c - v).norm() <= dist && (t_ci_cj.rotation * nq).dot(&n) >= cos_gate
        })
        .collect()
}

/// A Gaussian prior on one node's pose: cost `0.5 (info_trans |rho|^2 + info_rot |phi|^2)` with
/// `[rho; phi] = log(X X0^-1)` (left increment from `pose`). The tracker puts a weak one on a
/// frame matched by few features, so that directions dense geometry cannot see (rotation about
/// an axis of symmetry) stay at the predicted pose instead of wandering.
#[derive(Debug, Clone, Copy)]
pub struct PosePrior {
    /// Node index.
    pub node: usize,
    /// Prior mean `X0` (`T_obj_cam`).
    pub pose: Se3,
    /// Information of the translation part, 1/m^2.
    pub info_trans: f64,
    /// Information of the rotation part, 1/rad^2.
    pub info_rot: f64,
}

impl PosePrior {
    fn residual(&self, x: &Se3) -> Vec6 {
        (*x * self.pose.inverse()).log()
    }

    fn cost(&self, x: &Se3) -> f64 {
        let r = self.residual(x);
        0.5 * (self.info_trans * r.fixed_rows::<3>(0).norm_squared()
            + self.info_rot * r.fixed_rows::<3>(3).norm_squared())
    }
}

/// Optimizes the non-fixed node poses in place. `dense_pairs` lists `(i, j)` node pairs whose
/// depth is aligned (both directions are used). When no node is fixed, node 0 is held fixed to
/// remove the gauge freedom.
pub fn optimize(
    nodes: &mut [GraphNode],
    features: &[FeatureEdge],
    dense_pairs: &[(usize, usize)],
    cfg: &GraphConfig,
) -> GraphReport {
    optimize_with_prior(nodes, features, dense_pairs, cfg, None)
}

/// [`optimize`] with an optional [`PosePrior`] on one node. The prior's Jacobian is taken as the
/// identity (exact at the prior mean; the prior is meant to be weak).
pub fn optimize_with_prior(
    nodes: &mut [GraphNode],
    features: &[FeatureEdge],
    dense_pairs: &[(usize, usize)],
    cfg: &GraphConfig,
    prior: Option<PosePrior>,
) -> GraphReport {
    let n = nodes.len();
    let mut report = GraphReport {
        support: vec![0.0; n],
        ..Default::default()
    };
    if n == 0 {
        return report;
    }
    let any_fixed = nodes.iter().any(|x| x.fixed);
    let free: Vec<Option<usize>> = {
        let mut k = 0;
        nodes
            .iter()
            .enumerate()
            .map(|(idx, x)| {
                if x.fixed || (!any_fixed && idx == 0) {
                    None
                } else {
                    k += 1;
                    Some(k - 1)
                }
            })
            .collect()
    };
    let m = free.iter().flatten().count();
    let cos_gate = cfg.dense_max_normal_angle.cos();
    let mut lambda = 1e-4;
    let iters = cfg.iterations.max(1);
    for it in 0..iters {
        let s = if iters > 1 {
            it as f64 / (iters - 1) as f64
        } else {
            1.0
        };
        let gate = cfg.dense_gate_start + (cfg.dense_gate_end - cfg.dense_gate_start) * s;
        let mut terms = Vec::new();
        for &(a, b) in dense_pairs {
            if a >= n || b >= n || a == b {
                continue;
            }
            associate(nodes, a, b, gate, cos_gate, &mut terms);
            associate(nodes, b, a, gate, cos_gate, &mut terms);
        }
        report.dense_terms = terms.len();
        let cost = |nodes: &[GraphNode]| -> f64 {
            let mut c = 0.0;
            for e in features {
                for (k, (pi, pj)) in e.pairs.iter().enumerate() {
                    let r =
                        nodes[e.i].pose.transform_point(pi) - nodes[e.j].pose.transform_point(pj);
                    c += cfg.weight_feature * e.weight(k) * huber_cost(r.norm(), cfg.huber_feature);
                }
            }
            for t in &terms {
                let (r, _, _) =
                    point_to_plane_residual(&nodes[t.i].pose, &nodes[t.j].pose, &t.v, &t.n, &t.q);
                c += cfg.weight_dense * huber_cost(r, cfg.huber_dense);
            }
            if let Some(p) = &prior
                && p.node < nodes.len()
            {
                c += p.cost(&nodes[p.node].pose);
            }
            c
        };
        let c0 = cost(nodes);
        if it == 0 {
            report.cost_before = c0;
        }
        report.cost_after = c0;
        if m == 0 {
            continue;
        }
        let mut h = DMatrix::<f64>::zeros(6 * m, 6 * m);
        let mut g = DVector::<f64>::zeros(6 * m);
        let mut add = |bi: Option<usize>,
                       bj: Option<usize>,
                       ji: &nalgebra::DMatrix<f64>,
                       jj: &nalgebra::DMatrix<f64>,
                       r: &nalgebra::DVector<f64>,
                       w: f64| {
            if let Some(a) = bi {
                let jt = ji.transpose() * w;
                let mut hv = h.view_mut((6 * a, 6 * a), (6, 6));
                hv += &jt * ji;
                let mut gv = g.rows_mut(6 * a, 6);
                gv += &jt * r;
                if let Some(b) = bj {
                    let mut hab = h.view_mut((6 * a, 6 * b), (6, 6));
                    hab += &jt * jj;
                }
            }
            if let Some(b) = bj {
                let jt = jj.transpose() * w;
                let mut hv = h.view_mut((6 * b, 6 * b), (6, 6));
                hv += &jt * jj;
                let mut gv = g.rows_mut(6 * b, 6);
                gv += &jt * r;
                if let Some(a) = bi {
                    let mut hba = h.view_mut((6 * b, 6 * a), (6, 6));
                    hba += &jt * ji;
                }
            }
        };
        let mut nfeat = 0;
        for e in features {
            let (bi, bj) = (free[e.i], free[e.j]);
            if bi.is_none() && bj.is_none() {
                continue;
            }
            for (k, (pi, pj)) in e.pairs.iter().enumerate() {
                let (r, ji, jj) = feature_residual(&nodes[e.i].pose, &nodes[e.j].pose, pi, pj);
                let w =
                    cfg.weight_feature * e.weight(k) * huber_weight(r.norm(), cfg.huber_feature);
                let ji = DMatrix::from_column_slice(3, 6, ji.as_slice());
                let jj = DMatrix::from_column_slice(3, 6, jj.as_slice());
                let r = DVector::from_column_slice(r.as_slice());
                add(bi, bj, &ji, &jj, &r, w);
                nfeat += 1;
            }
        }
        report.feature_terms = nfeat;
        for t in &terms {
            let (bi, bj) = (free[t.i], free[t.j]);
            if bi.is_none() && bj.is_none() {
                continue;
            }
            let (r, ji, jj) =
                point_to_plane_residual(&nodes[t.i].pose, &nodes[t.j].pose, &t.v, &t.n, &t.q);
            let w = cfg.weight_dense * huber_weight(r, cfg.huber_dense);
            let ji = DMatrix::from_row_slice(1, 6, ji.as_slice());
            let jj = DMatrix::from_row_slice(1, 6, jj.as_slice());
            add(bi, bj, &ji, &jj, &DVector::from_element(1, r), w);
        }
        if let Some(p) = &prior
            && let Some(Some(b)) = free.get(p.node)
        {
            let r = p.residual(&nodes[p.node].pose);
            for k in 0..6 {
                let w = if k < 3 { p.info_trans } else { p.info_rot };
                h[(6 * b + k, 6 * b + k)] += w;
                g[6 * b + k] += w * r[k];
            }
        }
        // Levenberg-Marquardt step with a few retries.
        let saved: Vec<Se3> = nodes.iter().map(|x| x.pose).collect();
        let mut accepted = false;
        for _ in 0..5 {
            let mut hd = h.clone();
            for k in 0..6 * m {
                hd[(k, k)] += lambda * (h[(k, k)] + 1e-6);
            }
            let Some(chol) = hd.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let dx = chol.solve(&(-&g));
            if !dx.iter().all(|v| v.is_finite()) {
                lambda *= 10.0;
                continue;
            }
            for (k, node) in nodes.iter_mut().enumerate() {
                if let Some(b) = free[k] {
                    let xi = Vec6::from_iterator(dx.rows(6 * b, 6).iter().copied());
                    node.pose = Se3::exp(&xi) * saved[k];
                    node.pose.rotation = so3::orthonormalize(&node.pose.rotation);
                }
            }
            let c1 = cost(nodes);
            if c1 <= c0 {
                lambda = (lambda * 0.3).max(1e-7);
                report.cost_after = c1;
                accepted = true;
                break;
            }
            for (k, node) in nodes.iter_mut().enumerate() {
                node.pose = saved[k];
            }
            lambda *= 10.0;
        }
        if !accepted && it + 1 < iters {
            // Stuck at this association: the next, tighter one may still move.
            continue;
        }
    }
    // Support of every node by the others, at the final poses.
    for j in 0..n {
        if !cfg.support {
            break;
        }
        let len = nodes[j].obs.samples.len();
        if len == 0 {
            continue;
        }
        let mut any = vec![false; len];
        for i in 0..n {
            if i == j {
                continue;
            }
            for (k, s) in support_count(nodes, i, j, cfg.support_dist, cos_gate)
                .into_iter()
                .enumerate()
            {
                any[k] |= s;
            }
        }
        report.support[j] = any.iter().filter(|&&b| b).count() as f64 / len as f64;
    }
    report
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::features::{FeatureConfig, FeatureExtractor};
    use crate::observation::DenseConfig;
    use sixdope_geom::{Image, PinholeCamera};

    fn poses() -> (Se3, Se3) {
        (
            Se3::exp(&Vec6::new(0.1, -0.2, 0.3, 0.2, -0.4, 0.3)),
            Se3::exp(&Vec6::new(-0.05, 0.1, 0.2, -0.3, 0.1, 0.5)),
        )
    }

    #[test]
    fn feature_jacobians_match_finite_differences() {
        let (xi, xj) = poses();
        let pi = Vec3::new(0.02, -0.03, 0.6);
        let pj = Vec3::new(-0.01, 0.04, 0.55);
        let (_, ji, jj) = feature_residual(&xi, &xj, &pi, &pj);
        let h = 1e-6;
        for k in 0..6 {
            let mut d = Vec6::zeros();
            d[k] = h;
            let (rp, _, _) = feature_residual(&(Se3::exp(&d) * xi), &xj, &pi, &pj);
            let (rm, _, _) = feature_residual(&(Se3::exp(&-d) * xi), &xj, &pi, &pj);
            let num = (rp - rm) / (2.0 * h);
            assert!((num - ji.column(k)).norm() < 1e-7, "i col {k}");
            let (rp, _, _) = feature_residual(&xi, &(Se3::exp(&d) * xj), &pi, &pj);
            let (rm, _, _) = feature_residual(&xi, &(Se3::exp(&-d) * xj), &pi, &pj);
            let num = (rp - rm) / (2.0 * h);
            assert!((num - jj.column(k)).norm() < 1e-7, "j col {k}");
        }
    }

    #[test]
    fn a_pose_prior_alone_moves_the_node_to_its_mean_and_weighted_features_count() {
        let (x0, _) = poses();
        let o = render_observation(&camera_looking_at_origin(Vec3::new(0.0, 0.0, -0.5)), 0);
        let mean = Se3::exp(&Vec6::new(0.01, -0.02, 0.005, 0.05, -0.03, 0.02)) * x0;
        let mut nodes = vec![GraphNode {
            pose: x0,
            fixed: false,
            obs: &o,
        }];
        // A single free node with no residuals is held as the gauge: give it a fixed partner.
        nodes.push(GraphNode {
            pose: x0,
            fixed: true,
            obs: &o,
        });
        let cfg = GraphConfig {
            iterations: 10,
            support: false,
            ..Default::default()
        };
        let prior = PosePrior {
            node: 0,
            pose: mean,
            info_trans: 100.0,
            info_rot: 1.0,
        };
        let rep = optimize_with_prior(&mut nodes, &[], &[], &cfg, Some(prior));
        assert!((nodes[0].pose * mean.inverse()).log().norm() < 1e-6);
        assert!(rep.cost_after < rep.cost_before);
        assert_eq!(rep.support, vec![0.0, 0.0], "support off");
        // Features pull against the prior; a zero weight removes a feature's pull.
        let p = Vec3::new(0.02, 0.01, 0.5);
        let target = x0.transform_point(&p) + Vec3::new(0.01, 0.0, 0.0);
        let edge = |w: f64| FeatureEdge {
            i: 0,
            j: 1,
            pairs: vec![(p, x0.inverse().transform_point(&target))],
            weights: vec![w],
        };
        for (w, moved) in [(0.0, false), (1.0, true)] {
            nodes[0].pose = x0;
            optimize_with_prior(&mut nodes, &[edge(w)], &[], &cfg, Some(prior));
            let off = (nodes[0].pose * mean.inverse()).log().norm();
            assert_eq!(off > 1e-4, moved, "weight {w}: {off}");
        }
    }

    #[test]
    fn point_to_plane_jacobians_match_finite_differences() {
        let (xi, xj) = poses();
        let v = Vec3::new(0.02, -0.03, 0.6);
        let n = Vec3::new(0.2, -0.3, -1.0).normalize();
        let q = Vec3::new(-0.01, 0.04, 0.55);
        let (_, ji, jj) = point_to_plane_residual(&xi, &xj, &v, &n, &q);
        let h = 1e-6;
        for k in 0..6 {
            let mut d = Vec6::zeros();
            d[k] = h;
            let (rp, _, _) = point_to_plane_residual(&(Se3::exp(&d) * xi), &xj, &v, &n, &q);
            let (rm, _, _) = point_to_plane_residual(&(Se3::exp(&-d) * xi), &xj, &v, &n, &q);
            assert!(((rp - rm) / (2.0 * h) - ji[k]).abs() < 1e-7, "i col {k}");
            let (rp, _, _) = point_to_plane_residual(&xi, &(Se3::exp(&d) * xj), &v, &n, &q);
            let (rm, _, _) = point_to_plane_residual(&xi, &(Se3::exp(&-d) * xj), &v, &n, &q);
            assert!(((rp - rm) / (2.0 * h) - jj[k]).abs() < 1e-7, "j col {k}");
        }
    }

    /// Depth of a bumpy, textured surface in front of a camera at `pose` (T_obj_cam).
    fn render_observation(pose: &Se3, index: usize) -> Observation {
        let cam = PinholeCamera::new(300.0, 300.0, 80.0, 60.0, 160, 120).expect("valid");
        // Object: height field z_obj = 0.01 sin(25x) cos(20y) over |x|,|y| < 0.12 (object frame),
        // seen from the camera by ray casting (fixed-point iteration on the ray).
        let t_cam_obj = pose.inverse();
        let origin = pose.translation; // camera centre in object frame
        let mut depth = Image::filled(160, 120, 0f32);
        let mut mask = Image::filled(160, 120, false);
        for y in 0..120 {
            for x in 0..160 {
                let dir = pose.transform_vector(&cam.ray(x as f64, y as f64));
                let f = |p: &Vec3| 0.01 * (25.0 * p.x).sin() * (20.0 * p.y).cos();
                // Intersect with z = f(x, y) by iterating on the ray parameter.
                let mut s = (0.0 - origin.z) / dir.z;
                let mut ok = s.is_finite() && s > 0.0;
                for _ in 0..30 {
                    if !ok {
                        break;
                    }
                    let p = origin + dir * s;
                    s = (f(&p) - origin.z) / dir.z;
                    ok = s.is_finite() && s > 0.0;
                }
                if !ok {
                    continue;
                }
                let p = origin + dir * s;
                if p.x.abs() < 0.12 && p.y.abs() < 0.12 {
                    let pc = t_cam_obj.transform_point(&p);
                    depth[(x, y)] = pc.z as f32;
                    mask[(x, y)] = true;
                }
            }
        }
        let rgb = Image::filled(160, 120, [128u8, 128, 128]);
        let mut ex = FeatureExtractor::new();
        let dcfg = DenseConfig {
            stride: 2,
            erode: 2,
            ..Default::default()
        };
        Observation::build(
            index,
            &rgb,
            &depth,
            &mask,
            &cam,
            &mut ex,
            &FeatureConfig::default(),
            &dcfg,
        )
    }

    fn camera_looking_at_origin(from: Vec3) -> Se3 {
        // z axis towards the origin; y roughly down.
        let z = (-from).normalize();
        let x = Vec3::new(0.0, 1.0, 0.0).cross(&z).normalize();
        let y = z.cross(&x);
        Se3::new(Mat3::from_columns(&[x, y, z]), from)
    }

    #[test]
    fn dense_and_feature_terms_recover_a_perturbed_pose() {
        let x0 = camera_looking_at_origin(Vec3::new(0.0, 0.0, -0.5));
        let x1 = camera_looking_at_origin(Vec3::new(0.1, 0.05, -0.48));
        let o0 = render_observation(&x0, 0);
        let o1 = render_observation(&x1, 1);
        assert!(o0.samples.len() > 200 && o1.samples.len() > 200);
        let wrong = Se3::exp(&Vec6::new(0.008, -0.006, 0.005, 0.03, -0.02, 0.04)) * x1;
        // Dense only.
        let mut nodes = vec![
            GraphNode {
                pose: x0,
                fixed: true,
                obs: &o0,
            },
            GraphNode {
                pose: wrong,
                fixed: false,
                obs: &o1,
            },
        ];
        let cfg = GraphConfig {
            iterations: 10,
            ..Default::default()
        };
        let rep = optimize(&mut nodes, &[], &[(0, 1)], &cfg);
        let err = nodes[1].pose * x1.inverse();
        assert!(err.translation.norm() < 1.5e-3, "{:?}", err.translation);
        assert!(
            err.angle() < 0.5f64.to_radians(),
            "{}",
            err.angle().to_degrees()
        );
        assert!(rep.cost_after < rep.cost_before);
        assert!(rep.support[1] > 0.8, "support {:?}", rep.support);
        assert!(nodes[0].pose == x0, "fixed node moved");
        // Features only (exact correspondences from the object surface).
        let pts_obj: Vec<Vec3> = (0..30)
            .map(|k| {
                let t = k as f64 * 0.7;
                Vec3::new(
                    0.08 * t.sin(),
                    0.08 * (1.3 * t).cos(),
                    0.01 * (2.0 * t).sin(),
                )
            })
            .collect();
        let edge = FeatureEdge {
            i: 0,
            j: 1,
            pairs: pts_obj
                .iter()
                .map(|p| {
                    (
                        x0.inverse().transform_point(p),
                        x1.inverse().transform_point(p),
                    )
                })
                .collect(),
            weights: Vec::new(),
        };
        nodes[1].pose = wrong;
        optimize(&mut nodes, &[edge], &[], &cfg);
        let err = nodes[1].pose * x1.inverse();
        assert!(err.translation.norm() < 1e-6 && err.angle() < 1e-6);
    }
}
