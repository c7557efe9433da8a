//! Shared test helpers: random scenes and an independent brute-force renderer (every pixel
//! against every splat, no tiles, no bounding boxes, no culling shortcuts), written directly from
//! the formula of issue 4.
#![allow(dead_code, clippy::unwrap_used, clippy::needless_range_loop)]

use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sixdope_geom::{PinholeCamera, Se3, Vec6};
use sixdope_splat::model::{Splat, matrix_to_quat};
use sixdope_splat::{RenderCamera, RenderOutput, SplatModel};

/// Brute-force render of the formula (with the camera's light).
pub fn brute_force(model: &SplatModel, camera: &RenderCamera) -> RenderOutput {
    let view = camera.view();
    let (w, h) = (view.width, view.height);
    // OpenCV intrinsics, sampled at x + 0.5: shift the principal point by half a pixel.
    let k = Matrix3::new(
        view.fx,
        0.0,
        view.cx + 0.5,
        0.0,
        view.fy,
        view.cy + 0.5,
        0.0,
        0.0,
        1.0,
    );
    let pose = camera.t_cam_world();
    // Camera centre in the world frame, for the degree-1 SH viewing direction.
    let centre = -(pose.rotation.transpose() * pose.translation);
    struct S {
        m: Matrix3<f64>,
        depth: f64,
        o: f64,
        c: [f64; 3],
        n: Vector3<f64>,
    }
    let mut splats = Vec::new();
    for i in 0..model.len() {
        let q = model.quats[i];
        let qn = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
        let uq = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            q[0] / qn,
            q[1] / qn,
            q[2] / qn,
            q[3] / qn,
        ));
        let r = uq.to_rotation_matrix().into_inner();
        let rc = pose.rotation * r;
        let mu = Vector3::new(model.means[i][0], model.means[i][1], model.means[i][2]);
        let mu_c = pose.rotation * mu + pose.translation;
        if mu_c.z < 0.01 {
            continue;
        }
        let su = model.log_scales[i][0].exp();
        let sv = model.log_scales[i][1].exp();
        let cols = Matrix3::from_columns(&[rc.column(0) * su, rc.column(1) * sv, mu_c]);
        let mut n: Vector3<f64> = rc.column(2).into_owned();
        if n.dot(&mu_c) > 0.0 {
            n = -n;
        }
        let o = 1.0 / (1.0 + (-model.opacity_logits[i]).exp());
        let f = model.f_dc[i];
        // Degree-1 SH at the direction from the camera centre to the splat centre.
        let d = (mu - centre).normalize();
        let sh1 = |c: usize| {
            let Some(f) = model.f_rest.get(i) else {
                return 0.0;
            };
            let r = &f[3 * c..3 * c + 3];
            0.488_602_511_902_919_9 * (-d.y * r[0] + d.z * r[1] - d.x * r[2])
        };
        // Lambert shading by the camera's light: 1 + max(0, n . w), n facing the camera.
        let shade = 1.0 + n.dot(&camera.light().w).max(0.0);
        let c = [
            (0.5 + 0.28209479 * f[0] + sh1(0)).max(0.0) * shade,
            (0.5 + 0.28209479 * f[1] + sh1(1)).max(0.0) * shade,
            (0.5 + 0.28209479 * f[2] + sh1(2)).max(0.0) * shade,
        ];
        splats.push((
            mu_c.z,
            i,
            S {
                m: k * cols,
                depth: mu_c.z,
                o,
                c,
                n,
            },
        ));
    }
    splats.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let mut out = RenderOutput::zeros(w, h);
    for y in 0..h {
        for x in 0..w {
            let p = [x as f64 + 0.5, y as f64 + 0.5];
            let mut t = 1.0;
            let mut col = [0.0; 3];
            let mut nrm = Vector3::zeros();
            let mut dep = 0.0;
            let mut med = 0.0;
            // Composited weights and intersection depths, for the distortion afterwards.
            let mut wz: Vec<(f64, f64)> = Vec::new();
            for (_, _, s) in &splats {
                let m0: Vector3<f64> = s.m.row(0).transpose();
                let m1: Vector3<f64> = s.m.row(1).transpose();
                let m2: Vector3<f64> = s.m.row(2).transpose();
                let hu = -m0 + p[0] * m2;
                let hv = -m1 + p[1] * m2;
                let cr = hu.cross(&hv);
                if cr.z == 0.0 {
                    continue;
                }
                let (u, v) = (cr.x / cr.z, cr.y / cr.z);
                let proj = [s.m[(0, 2)] / s.m[(2, 2)], s.m[(1, 2)] / s.m[(2, 2)]];
                let d2 = (p[0] - proj[0]).powi(2) + (p[1] - proj[1]).powi(2);
                let g = (-0.5 * (u * u + v * v).min(2.0 * d2)).exp();
                let alpha = (s.o * g).min(0.99);
                if alpha < 1.0 / 255.0 {
                    continue;
                }
                if t * (1.0 - alpha) < 1e-4 {
                    break;
                }
                let wgt = alpha * t;
                // Intersection point mu_c + u t_u s_u + v t_v s_v; its z is row 2 of M . (u,v,1).
                let z = s.m[(2, 0)] * u + s.m[(2, 1)] * v + s.m[(2, 2)];
                let _ = s.depth;
                for c in 0..3 {
                    col[c] += wgt * s.c[c];
                }
                nrm += wgt * s.n;
                dep += wgt * z;
                if t > 0.5 {
                    med = z;
                }
                wz.push((wgt, z));
                t *= 1.0 - alpha;
            }
            let mut dist = 0.0;
            for i in 0..wz.len() {
                for j in 0..i {
                    dist += 2.0 * wz[i].0 * wz[j].0 * (wz[i].1 - wz[j].1);
                }
            }
            out.color[(x, y)] = col;
            out.alpha[(x, y)] = 1.0 - t;
            out.depth[(x, y)] = dep;
            out.normal[(x, y)] = [nrm.x, nrm.y, nrm.z];
            out.median_depth[(x, y)] = med;
            out.distortion[(x, y)] = dist;
        }
    }
    out
}

/// Largest absolute difference between two renders, with the name of the output and pixel.
pub fn max_diff(a: &RenderOutput, b: &RenderOutput) -> (f64, String) {
    let mut worst = (0.0, String::new());
    let mut upd = |d: f64, what: &str, i: usize| {
        if d.is_nan() || d > worst.0 {
            worst = (d, format!("{what} at pixel {i}"));
        }
    };
    for (i, (p, q)) in a
        .color
        .as_slice()
        .iter()
        .zip(b.color.as_slice())
        .enumerate()
    {
        for k in 0..3 {
            upd((p[k] - q[k]).abs(), "color", i);
        }
    }
    for (i, (p, q)) in a
        .normal
        .as_slice()
        .iter()
        .zip(b.normal.as_slice())
        .enumerate()
    {
        for k in 0..3 {
            upd((p[k] - q[k]).abs(), "normal", i);
        }
    }
    let scalar = [
        ("alpha", &a.alpha, &b.alpha),
        ("depth", &a.depth, &b.depth),
        ("median", &a.median_depth, &b.median_depth),
        ("distortion", &a.distortion, &b.distortion),
    ];
    for (name, p, q) in scalar {
        for (i, (x, y)) in p.as_slice().iter().zip(q.as_slice()).enumerate() {
            upd((x - y).abs(), name, i);
        }
    }
    worst
}

/// A light fixed in the camera frame: from above, left and behind the camera, diffuse 1.75
/// times the ambient (the synthesizer's default light).
pub fn light() -> sixdope_splat::CameraLight {
    sixdope_splat::CameraLight::new(Vector3::new(-0.35, -0.75, -0.56).normalize() * 1.75)
}

pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// Random rotation (uniform enough for tests).
pub fn random_rotation(r: &mut ChaCha8Rng) -> Matrix3<f64> {
    let v = Vector3::new(
        r.random_range(-3.0..3.0),
        r.random_range(-3.0..3.0),
        r.random_range(-3.0..3.0),
    );
    sixdope_geom::so3::exp(&v)
}

/// A rotation whose normal (third column) is `n` (unit), with a random in-plane angle.
pub fn rotation_with_normal(n: &Vector3<f64>, r: &mut ChaCha8Rng) -> Matrix3<f64> {
    let a = if n.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let t1 = n.cross(&a).normalize();
    let t2 = n.cross(&t1);
    let th: f64 = r.random_range(0.0..std::f64::consts::TAU);
    let u = t1 * th.cos() + t2 * th.sin();
    let v = n.cross(&u);
    Matrix3::from_columns(&[u, v, *n])
}

/// A camera looking down +z of the world from a random small pose offset.
pub fn camera(width: usize, height: usize, f: f64, seed: u64) -> RenderCamera {
    let mut r = rng(seed);
    let k = PinholeCamera::new(
        f,
        f * 1.03,
        width as f64 / 2.0 - 0.3,
        height as f64 / 2.0 + 0.2,
        width,
        height,
    )
    .unwrap();
    let xi = Vec6::new(
        r.random_range(-0.02..0.02),
        r.random_range(-0.02..0.02),
        r.random_range(-0.02..0.02),
        r.random_range(-0.05..0.05),
        r.random_range(-0.05..0.05),
        r.random_range(-0.05..0.05),
    );
    RenderCamera::new(k, Se3::exp(&xi)).unwrap()
}

/// Gives every splat random degree-1 SH coefficients in `[-0.6, 0.6]` (a view-dependent colour).
pub fn with_sh1(mut m: SplatModel, seed: u64) -> SplatModel {
    let mut r = rng(seed);
    m.set_sh_degree(1);
    for f in &mut m.f_rest {
        for x in f.iter_mut() {
            *x = r.random_range(-0.6..0.6);
        }
    }
    m
}

/// Random splats in front of `camera` (frustum at depths 0.4-1.0 m) plus the special cases:
/// edge-on (within `edge_deg` of it), behind the camera, inside the near plane, and a large one
/// near the camera whose disk crosses the camera plane.
pub fn random_scene(
    camera: &RenderCamera,
    n: usize,
    scale_px: (f64, f64),
    seed: u64,
) -> SplatModel {
    let mut r = rng(seed);
    let view = camera.view();
    let pose_inv = camera.t_cam_world().inverse();
    let mut m = SplatModel::new();
    let add = |m: &mut SplatModel,
               mu_c: Vector3<f64>,
               rot_c: Matrix3<f64>,
               s: [f64; 2],
               o: f64,
               c: [f64; 3]| {
        let mu = pose_inv.transform_point(&mu_c);
        let rot = pose_inv.rotation * rot_c;
        let mut q = matrix_to_quat(&rot);
        // Unnormalised quaternions must work too.
        let sc = 0.7 + 0.6 * ((m.len() % 5) as f64 / 4.0);
        for v in &mut q {
            *v *= sc;
        }
        m.push(Splat {
            mean: [mu.x, mu.y, mu.z],
            quat: q,
            scales: s,
            opacity: o,
            color: c,
        });
    };
    for i in 0..n {
        let z: f64 = r.random_range(0.4..1.0);
        let px: f64 = r.random_range(-5.0..view.width as f64 + 5.0);
        let py: f64 = r.random_range(-5.0..view.height as f64 + 5.0);
        let mu_c = Vector3::new(
            (px - view.cx) * z / view.fx,
            (py - view.cy) * z / view.fy,
            z,
        );
        let s_px = [
            r.random_range(scale_px.0..scale_px.1),
            r.random_range(scale_px.0..scale_px.1),
        ];
        let s = [s_px[0] * z / view.fx, s_px[1] * z / view.fx];
        let rot = if i % 7 == 3 {
            // Nearly edge-on: the normal is almost perpendicular to the viewing ray.
            let ray = mu_c.normalize();
            let side = ray.cross(&Vector3::new(0.3, 1.0, 0.1)).normalize();
            let tilt: f64 = r.random_range(0.5f64..2.0).to_radians();
            let n = (side * tilt.cos() + ray * tilt.sin()).normalize();
            rotation_with_normal(&n, &mut r)
        } else {
            random_rotation(&mut r)
        };
        let o = r.random_range(0.05..0.98);
        let c = [
            r.random_range(0.0..1.0),
            r.random_range(0.0..1.0),
            r.random_range(0.0..1.0),
        ];
        add(&mut m, mu_c, rot, s, o, c);
    }
    // Behind the camera and inside the near plane: must be culled (they would cover the view).
    add(
        &mut m,
        Vector3::new(0.0, 0.0, -0.3),
        Matrix3::identity(),
        [0.2, 0.2],
        0.9,
        [1.0, 0.0, 0.0],
    );
    add(
        &mut m,
        Vector3::new(0.01, 0.0, 0.005),
        Matrix3::identity(),
        [0.2, 0.2],
        0.9,
        [0.0, 1.0, 0.0],
    );
    // Close, large and tilted: its disk crosses the camera plane (unbounded image).
    let n = Vector3::new(0.0, 0.8, -0.6).normalize();
    add(
        &mut m,
        Vector3::new(0.005, 0.0, 0.05),
        rotation_with_normal(&n, &mut r),
        [0.03, 0.02],
        0.3,
        [0.2, 0.3, 0.9],
    );
    m
}
