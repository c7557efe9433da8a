//! The two benchmark scenes, shared by `benches/raster.rs` and `examples/raster_timing.rs`.
#![allow(dead_code)]

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sixdope_geom::{Image, Mat3, PinholeCamera, Se3, Vec3, so3};
use sixdope_splat::model::{Splat, matrix_to_quat};
use sixdope_splat::{OutputGrads, RenderCamera, Roi, SplatModel};

fn rotation_with_normal(n: &Vec3, r: &mut ChaCha8Rng) -> Mat3 {
    let a = if n.x.abs() < 0.9 {
        Vec3::x()
    } else {
        Vec3::y()
    };
    let t1 = n.cross(&a).normalize();
    let t2 = n.cross(&t1);
    let th: f64 = r.random_range(0.0..std::f64::consts::TAU);
    let u = t1 * th.cos() + t2 * th.sin();
    Mat3::from_columns(&[u, n.cross(&u), *n])
}

/// `n` surfels tangent to a sphere of `radius` metres around the origin, random colours,
/// scales drawn from `scale` (metres), opacities 0.5-0.95.
pub fn sphere(n: usize, radius: f64, scale: (f64, f64), seed: u64) -> SplatModel {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    let mut m = SplatModel::new();
    while m.len() < n {
        let d = Vec3::new(
            r.random_range(-1.0..1.0),
            r.random_range(-1.0..1.0),
            r.random_range(-1.0..1.0),
        );
        if d.norm() > 1.0 || d.norm() < 1e-3 {
            continue;
        }
        let nrm = d.normalize();
        let p = nrm * radius;
        m.push(Splat {
            mean: [p.x, p.y, p.z],
            quat: matrix_to_quat(&rotation_with_normal(&nrm, &mut r)),
            scales: [
                r.random_range(scale.0..scale.1),
                r.random_range(scale.0..scale.1),
            ],
            opacity: r.random_range(0.5..0.95),
            color: [
                r.random_range(0.0..1.0),
                r.random_range(0.0..1.0),
                r.random_range(0.0..1.0),
            ],
        });
    }
    m
}

/// Non-zero upstream gradients for every output (colour, alpha, depth, normal, distortion).
pub fn grads(w: usize, h: usize) -> OutputGrads {
    let mut g = OutputGrads::zeros(w, h);
    g.color = Image::from_fn(w, h, |x, y| [0.01 * ((x + y) % 7) as f64, 0.02, -0.01]);
    g.alpha = Image::from_fn(w, h, |x, _| 0.01 * (x % 3) as f64);
    g.depth = Image::filled(w, h, 0.1);
    g.normal = Image::filled(w, h, [0.01, 0.0, -0.01]);
    g.distortion = Image::filled(w, h, 0.1);
    g
}

fn k640() -> PinholeCamera {
    PinholeCamera::new(600.0, 600.0, 319.5, 239.5, 640, 480).expect("valid")
}

/// 20k surfels (scales 0.8-1.6 mm) on a 5 cm sphere 0.4 m in front of a 640x480 camera
/// (about 150 px across), rendered in a 160x160 ROI around it.
pub fn object_20k_160() -> (&'static str, SplatModel, RenderCamera, OutputGrads) {
    let model = sphere(20_000, 0.05, (0.0008, 0.0016), 1);
    let pose = Se3::new(
        so3::exp(&Vec3::new(0.3, 0.2, 0.0)),
        Vec3::new(0.0, 0.0, 0.4),
    );
    let cam = RenderCamera::new(k640(), pose)
        .expect("valid")
        .with_roi(Roi {
            x0: 240,
            y0: 160,
            width: 160,
            height: 160,
            scale: 1.0,
        })
        .expect("inside");
    ("object_20k_160", model, cam, grads(160, 160))
}

/// 100k surfels (scales 2-5 mm) on a 0.35 m sphere 0.6 m away, filling the 640x480 view.
pub fn scene_100k_640() -> (&'static str, SplatModel, RenderCamera, OutputGrads) {
    let model = sphere(100_000, 0.35, (0.002, 0.005), 2);
    let pose = Se3::new(
        so3::exp(&Vec3::new(0.1, 0.0, 0.0)),
        Vec3::new(0.0, 0.0, 0.6),
    );
    let cam = RenderCamera::new(k640(), pose).expect("valid");
    ("scene_100k_640", model, cam, grads(640, 480))
}
