//! Tests of the object field on a synthetic textured object: a ground-truth 2DGS box rendered
//! from known viewpoints gives RGB, depth and masks with exact poses.

use std::time::Instant;

use rand::{Rng, SeedableRng};
use sixdope_geom::{Image, Mat3, PinholeCamera, Se3, Vec3, so3};
use sixdope_splat::model::{Splat, matrix_to_quat};
use sixdope_splat::{Backend, CpuBackend, RenderCamera, SplatModel};

use super::*;

/// A 10 x 7 x 5 cm box of surfels with a smooth multi-frequency texture, centred at the origin.
fn gt_box() -> SplatModel {
    let half: [f64; 3] = [0.05, 0.035, 0.025];
    let step: f64 = 0.0025;
    let mut m = SplatModel::new();
    let tex = |p: &Vec3| -> [f64; 3] {
        let f = std::f64::consts::TAU / 0.03;
        [
            0.5 + 0.35 * (f * p.x + 1.3 * f * p.z).sin(),
            0.5 + 0.35 * (f * p.y - 0.7 * f * p.x).sin(),
            0.5 + 0.35 * (1.4 * f * p.z + f * p.y).cos(),
        ]
    };
    for axis in 0..3 {
        for sign in [-1.0, 1.0] {
            let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
            let na = (2.0 * half[a] / step).round() as i64;
            let nb = (2.0 * half[b] / step).round() as i64;
            let mut nrm = Vec3::zeros();
            nrm[axis] = sign;
            let mut ta = Vec3::zeros();
            ta[a] = 1.0;
            let tb = nrm.cross(&ta);
            let rot = Mat3::from_columns(&[ta, tb, nrm]);
            for i in 0..=na {
                for j in 0..=nb {
                    let mut p = Vec3::zeros();
                    p[axis] = sign * half[axis];
                    p[a] = -half[a] + i as f64 * step;
                    p[b] = -half[b] + j as f64 * step;
                    m.push(Splat {
                        mean: [p.x, p.y, p.z],
                        quat: matrix_to_quat(&rot),
                        scales: [0.0016, 0.0016],
                        opacity: 0.98,
                        color: tex(&p),
                    });
                }
            }
        }
    }
    m
}

fn camera() -> PinholeCamera {
    PinholeCamera::new(600.0, 600.0, 319.5, 239.5, 640, 480).unwrap()
}

/// `T_cam_obj` of a camera at distance `d` looking at the origin from azimuth / elevation.
fn look_at(az: f64, el: f64, d: f64) -> Se3 {
    let c = Vec3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin()) * d;
    let z = (-c).normalize();
    let up = Vec3::new(0.0, 0.0, 1.0);
    let x = z.cross(&up).normalize();
    let y = z.cross(&x);
    let r_obj_cam = Mat3::from_columns(&[x, y, z]);
    Se3::new(r_obj_cam, c).inverse()
}

/// A keyframe rendered from the ground truth at `pose`.
fn render_keyframe(gt: &SplatModel, id: usize, pose: &Se3) -> KeyframeInput {
    let cam = camera();
    let r = CpuBackend
        .forward(gt, &RenderCamera::new(cam, *pose).unwrap())
        .unwrap()
        .output;
    let (w, h) = (cam.width, cam.height);
    let mask = Image::from_fn(w, h, |x, y| r.alpha[(x, y)] > 0.5);
    let depth = Image::from_fn(w, h, |x, y| {
        if mask[(x, y)] {
            (r.depth[(x, y)] / r.alpha[(x, y)]) as f32
        } else {
            0.0
        }
    });
    let rgb = Image::from_fn(w, h, |x, y| {
        let c = r.color[(x, y)];
        let bg = if mask[(x, y)] { 0.0 } else { 0.3 };
        let f = |v: f64| ((v + bg) * 255.0).round().clamp(0.0, 255.0) as u8;
        [f(c[0]), f(c[1]), f(c[2])]
    });
    KeyframeInput {
        id,
        rgb,
        depth,
        mask,
        camera: cam,
        t_cam_obj: *pose,
    }
}

fn views() -> Vec<Se3> {
    (0..8)
        .map(|i| {
            let az = i as f64 * std::f64::consts::TAU / 8.0 + 0.3;
            let el = if i % 2 == 0 { 0.35 } else { -0.15 };
            look_at(az, el, 0.45)
        })
        .collect()
}

/// Object-centric perturbation: rotation `angle` about a random axis through the object origin,
/// translation `t` metres in a random direction.
fn perturb(p: &Se3, t: f64, angle: f64, rng: &mut impl Rng) -> Se3 {
    let mut unit = || {
        let v = Vec3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        v.normalize()
    };
    let r = so3::exp(&(unit() * angle)) * p.rotation;
    Se3::new(r, p.translation + unit() * t)
}

/// Translation (metres) and rotation (radians) error of an object-in-camera pose.
fn pose_error(est: &Se3, gt: &Se3) -> (f64, f64) {
    let dr = est.rotation * gt.rotation.transpose();
    let angle = ((dr.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos();
    ((est.translation - gt.translation).norm(), angle)
}

fn mean_error(poses: &[(usize, Se3)], gt: &[Se3]) -> (f64, f64) {
    let (mut t, mut r) = (0.0, 0.0);
    let others: Vec<_> = poses.iter().filter(|(id, _)| *id != 0).collect();
    for (id, p) in &others {
        let e = pose_error(p, &gt[*id]);
        t += e.0;
        r += e.1;
    }
    (t / others.len() as f64, r / others.len() as f64)
}

#[test]
fn one_round_reduces_keyframe_pose_error_three_fold() {
    let gt = gt_box();
    let poses = views();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let mut field = ObjectField::new(FieldConfig::default());
    for (i, p) in poses.iter().enumerate() {
        let mut kf = render_keyframe(&gt, i, p);
        if i > 0 {
            kf.t_cam_obj = perturb(p, 0.01, 3f64.to_radians(), &mut rng);
        }
        field.add_keyframe(kf).unwrap();
    }
    let before = mean_error(&field.keyframe_poses(), &poses);
    let t0 = Instant::now();
    let report = field.run_round().unwrap();
    let secs = t0.elapsed().as_secs_f64();
    let after = mean_error(&report.poses, &poses);
    for (id, p) in &report.poses {
        let e = pose_error(p, &poses[*id]);
        eprintln!(
            "  keyframe {id}: {:.2} mm {:.2} deg",
            e.0 * 1e3,
            e.1.to_degrees()
        );
    }
    eprintln!(
        "perturbed 1 cm / 3 deg: mean error {:.2} mm / {:.2} deg -> {:.2} mm / {:.2} deg \
         ({:.1}x / {:.1}x) in {secs:.2} s, {} splats, selected {:?}, flagged {:?}, loss {:.4} -> {:.4}",
        before.0 * 1e3,
        before.1.to_degrees(),
        after.0 * 1e3,
        after.1.to_degrees(),
        before.0 / after.0,
        before.1 / after.1,
        report.splats,
        report.selected,
        report.flagged,
        report.loss_start,
        report.loss_end
    );
    assert!(
        before.0 / after.0 >= 3.0,
        "translation {before:?} -> {after:?}"
    );
    assert!(
        before.1 / after.1 >= 3.0,
        "rotation {before:?} -> {after:?}"
    );
}
