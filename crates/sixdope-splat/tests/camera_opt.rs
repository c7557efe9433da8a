//! Camera-only optimization: from a 3 cm / 10 degree perturbation of a random textured scene,
//! Adam on the left twist of `T_cam_world` must return to the true pose within 1 mm / 0.1 deg.

#![allow(clippy::needless_range_loop, clippy::unwrap_used)]

mod common;

use nalgebra::Vector3;
use rand::Rng;
use sixdope_geom::{PinholeCamera, Se3, Vec6, so3};
use sixdope_splat::model::{Splat, matrix_to_quat};
use sixdope_splat::{
    Adam, AdamConfig, Backend, CpuBackend, CpuBackendF32, OutputGrads, RenderCamera, RenderOutput,
    SplatModel,
};

/// Surfels tangent to a 10 cm sphere and a 12 cm box around the origin, with a smooth random
/// colour texture (a few sinusoids of random direction and phase) plus per-splat noise.
fn textured_object(seed: u64) -> SplatModel {
    let mut r = common::rng(seed);
    let waves: Vec<(Vector3<f64>, f64, usize)> = (0..6)
        .map(|i| {
            let d = Vector3::new(
                r.random_range(-1.0..1.0),
                r.random_range(-1.0..1.0),
                r.random_range(-1.0..1.0),
            );
            (
                d.normalize() * r.random_range(15.0..60.0),
                r.random_range(0.0..std::f64::consts::TAU),
                i % 3,
            )
        })
        .collect();
    let mut m = SplatModel::new();
    let put =
        |m: &mut SplatModel, p: Vector3<f64>, n: Vector3<f64>, r: &mut rand_chacha::ChaCha8Rng| {
            let mut c = [0.5; 3];
            for (d, ph, ch) in &waves {
                c[*ch] += 0.25 * (d.dot(&p) + ph).sin();
            }
            for v in &mut c {
                *v = (*v + r.random_range(-0.05..0.05)).clamp(0.0, 1.0);
            }
            let rot = common::rotation_with_normal(&n, r);
            m.push(Splat {
                mean: [p.x, p.y, p.z],
                quat: matrix_to_quat(&rot),
                scales: [r.random_range(0.004..0.008), r.random_range(0.004..0.008)],
                opacity: r.random_range(0.7..0.95),
                color: c,
            });
        };
    for _ in 0..1500 {
        let d = Vector3::new(
            r.random_range(-1.0..1.0),
            r.random_range(-1.0..1.0),
            r.random_range(-1.0..1.0),
        );
        if d.norm() < 1e-3 || d.norm() > 1.0 {
            continue;
        }
        let n = d.normalize();
        put(&mut m, n * 0.08, n, &mut r);
    }
    // A box offset from the sphere so the scene has no rotational symmetry.
    for _ in 0..900 {
        let face = r.random_range(0..6usize);
        let (a, s) = (face / 2, if face % 2 == 0 { 1.0 } else { -1.0 });
        let mut p = Vector3::new(
            r.random_range(-0.05..0.05),
            r.random_range(-0.05..0.05),
            r.random_range(-0.05..0.05),
        );
        p[a] = 0.05 * s;
        let mut n = Vector3::zeros();
        n[a] = s;
        put(&mut m, p + Vector3::new(0.09, -0.06, -0.03), n, &mut r);
    }
    m
}

/// Squared error of colour and alpha. Depth is left out on purpose: the depth output is
/// the ray-plane intersection depth even where the 2D screen-space filter sets the weight, so for
/// near-grazing surfels it takes huge values that swing with the pose (as in the reference 2DGS
/// rasterizer); a tracker should compare `depth / alpha` with outlier rejection instead.
fn l2(out: &RenderOutput, target: &RenderOutput) -> (f64, OutputGrads) {
    let (w, h) = out.color.size();
    let mut g = OutputGrads::zeros(w, h);
    let mut loss = 0.0;
    for y in 0..h {
        for x in 0..w {
            let (a, b) = (out.color[(x, y)], target.color[(x, y)]);
            let mut gc = [0.0; 3];
            for k in 0..3 {
                loss += (a[k] - b[k]).powi(2);
                gc[k] = 2.0 * (a[k] - b[k]);
            }
            g.color[(x, y)] = gc;
            let da = out.alpha[(x, y)] - target.alpha[(x, y)];
            loss += da * da;
            g.alpha[(x, y)] = 2.0 * da;
        }
    }
    (loss, g)
}

fn pose_error(a: &Se3, b: &Se3) -> (f64, f64) {
    let d = *a * b.inverse();
    // Compare camera centres (metres) and rotation angle (degrees).
    let ca = -(a.rotation.transpose() * a.translation);
    let cb = -(b.rotation.transpose() * b.translation);
    ((ca - cb).norm(), so3::log(&d.rotation).norm().to_degrees())
}

#[test]
fn camera_only_optimization_recovers_the_pose() {
    recover_pose(&CpuBackend);
}

/// The same with the `f32` kernels (the target is still the `f64` render).
#[test]
fn camera_only_optimization_recovers_the_pose_with_f32_kernels() {
    recover_pose(&CpuBackendF32);
}

fn recover_pose<B: Backend>(backend: &B) {
    let model = textured_object(4);
    let k = PinholeCamera::new(170.0, 170.0, 47.5, 47.5, 96, 96).unwrap();
    // Camera 0.5 m in front of the object, slightly off-axis.
    let t_true = Se3::exp(&Vec6::new(0.01, -0.02, 0.5, 0.2, -0.3, 0.1));
    let cam_true = RenderCamera::new(k, t_true).unwrap();
    let target = CpuBackend.forward(&model, &cam_true).unwrap().output;
    let centroid = model
        .means
        .iter()
        .fold(Vector3::zeros(), |a, m| a + Vector3::from(*m))
        / model.len() as f64;
    assert!(target.alpha.as_slice().iter().filter(|a| **a > 0.5).count() > 1500);
    for (trial, seed) in [11u64, 12].into_iter().enumerate() {
        let mut r = common::rng(seed);
        let mut dir = || {
            Vector3::new(
                r.random_range(-1.0..1.0),
                r.random_range(-1.0..1.0),
                r.random_range(-1.0..1.0),
            )
            .normalize()
        };
        let (dt, dr) = (dir() * 0.03, dir() * 10f64.to_radians());
        let mut xi = Vec6::zeros();
        xi.fixed_rows_mut::<3>(0).copy_from(&dt);
        xi.fixed_rows_mut::<3>(3).copy_from(&dr);
        let mut cam = cam_true.perturbed(&xi);
        let (e0t, e0r) = pose_error(cam.t_cam_world(), &t_true);
        // Adam on a twist about the object centre c (camera frame): xi = Ad(S) eta with
        // S = translation by c, so rotation and translation are decoupled; the chain rule is
        // dL/d eta = Ad(S)^T dL/d xi, with dL/d xi the renderer's left-twist gradient.
        let mut opt_t = Adam::new(
            3,
            AdamConfig {
                eps: 1e-12,
                ..Default::default()
            },
        );
        let mut opt_r = Adam::new(
            3,
            AdamConfig {
                eps: 1e-12,
                ..Default::default()
            },
        );
        let iters = 240;
        let mut last = f64::INFINITY;
        for it in 0..iters {
            let rendered = backend.forward(&model, &cam).unwrap();
            let (loss, g) = l2(&rendered.output, &target);
            last = loss;
            let grads = backend.backward(&model, &cam, &rendered, &g).unwrap();
            let c = cam.t_cam_world().transform_point(&centroid);
            let s = Se3::from_translation(c);
            let g_eta = s.adjoint().transpose() * grads.camera;
            // Cosine decay of the step sizes (metres and radians per step).
            let frac = it as f64 / iters as f64;
            let sched =
                |a: f64, b: f64| b + 0.5 * (a - b) * (1.0 + (std::f64::consts::PI * frac).cos());
            let mut eta = [0.0; 6];
            opt_t
                .step(&mut eta[..3], &g_eta.as_slice()[..3], sched(3e-3, 1e-6))
                .unwrap();
            opt_r
                .step(&mut eta[3..], &g_eta.as_slice()[3..], sched(1e-2, 3e-6))
                .unwrap();
            let xi = s.adjoint() * Vec6::from_column_slice(&eta);
            cam = cam.perturbed(&xi);
        }
        let (et, er) = pose_error(cam.t_cam_world(), &t_true);
        println!(
            "trial {trial}: start {:.1} mm / {:.2} deg -> {:.3} mm / {:.4} deg (loss {last:.3e})",
            e0t * 1e3,
            e0r,
            et * 1e3,
            er
        );
        assert!(e0r > 9.9);
        assert!(
            et < 1e-3 && er < 0.1,
            "trial {trial}: {:.3} mm / {:.4} deg",
            et * 1e3,
            er
        );
    }
}
