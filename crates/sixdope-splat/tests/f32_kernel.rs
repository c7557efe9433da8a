//! The `f32` kernels ([`CpuBackendF32`]) against the references: the forward pass against the
//! brute-force `f64` renderer of `common` (every output within 1e-5), every gradient against the
//! `f64` backend's (itself checked against finite differences in `gradients.rs`), determinism
//! across thread counts, and the refusal to differentiate a render of the other precision.

#![allow(clippy::needless_range_loop, clippy::unwrap_used)]

mod common;

use rand::Rng;
use sixdope_geom::Image;
use sixdope_splat::{
    Backend, CpuBackend, CpuBackendF32, CpuBackendWith, OutputGrads, Precision, RenderCamera,
    RenderOutput, Roi, SplatError, SplatModel,
};

/// Largest difference between a render and the reference: absolute for colour, alpha and
/// normal; for the depth outputs (metres: depth, median depth, distortion) relative to
/// `max(1 m, |reference|)`, because an intersection depth near grazing incidence (tens of
/// metres for a splat seen edge-on) carries the `f32` rounding of the ray direction amplified
/// by `1 / cos` of the incidence angle. Returns (absolute, relative, where).
fn f32_diff(a: &RenderOutput, b: &RenderOutput) -> (f64, f64, String) {
    let mut abs = (0.0f64, String::new());
    let mut rel = (0.0f64, String::new());
    let up = |w: &mut (f64, String), d: f64, what: &str, i: usize| {
        if d.is_nan() || d > w.0 {
            *w = (d, format!("{what} at pixel {i}"));
        }
    };
    for i in 0..a.alpha.as_slice().len() {
        let (p, q) = (a.color.as_slice()[i], b.color.as_slice()[i]);
        let (n, m) = (a.normal.as_slice()[i], b.normal.as_slice()[i]);
        for k in 0..3 {
            up(&mut abs, (p[k] - q[k]).abs(), "color", i);
            up(&mut abs, (n[k] - m[k]).abs(), "normal", i);
        }
        up(
            &mut abs,
            (a.alpha.as_slice()[i] - b.alpha.as_slice()[i]).abs(),
            "alpha",
            i,
        );
        for (name, x, y) in [
            ("depth", &a.depth, &b.depth),
            ("median", &a.median_depth, &b.median_depth),
            ("distortion", &a.distortion, &b.distortion),
        ] {
            let (x, y) = (x.as_slice()[i], y.as_slice()[i]);
            up(&mut rel, (x - y).abs() / y.abs().max(1.0), name, i);
        }
    }
    (abs.0, rel.0, format!("{}; {}", abs.1, rel.1))
}

/// Tolerances of the `f32` forward pass against the `f64` brute force (see [`f32_diff`]).
const ABS_TOL: f64 = 1e-5;
const DEPTH_REL_TOL: f64 = 5e-5;

#[test]
fn f32_forward_matches_brute_force_on_random_scenes() {
    for seed in 0..4u64 {
        let cam = common::camera(100, 72, 90.0, seed);
        let model = common::random_scene(&cam, 120, (1.0, 9.0), 100 + seed);
        // Seeds 2 and 3 with view-dependent (degree-1 SH) colours.
        let model = if seed >= 2 {
            common::with_sh1(model, 700 + seed)
        } else {
            model
        };
        let r = CpuBackendF32.forward(&model, &cam).unwrap();
        assert_eq!(r.saved.precision(), Precision::F32);
        let b = common::brute_force(&model, &cam);
        let (d, dr, at) = f32_diff(&r.output, &b);
        println!("seed {seed}: f32 vs brute force: abs {d:.2e}, depth rel {dr:.2e} ({at})");
        assert!(
            d < ABS_TOL && dr < DEPTH_REL_TOL,
            "seed {seed}: {d:e} / {dr:e} ({at})"
        );
        assert!(r.saved.intersections() > r.saved.visible());
    }
}

#[test]
fn f32_forward_with_roi_matches_brute_force() {
    // Views whose tiles lie hundreds of pixels from the principal point (the case tile-local
    // coordinates exist for), and scaled ROIs.
    let cam = common::camera(640, 480, 500.0, 7);
    let model = common::random_scene(&cam, 300, (2.0, 12.0), 77);
    for roi in [
        Roi {
            x0: 430,
            y0: 300,
            width: 120,
            height: 100,
            scale: 1.0,
        },
        Roi {
            x0: 20,
            y0: 40,
            width: 200,
            height: 160,
            scale: 0.5,
        },
        Roi {
            x0: 300,
            y0: 200,
            width: 60,
            height: 50,
            scale: 1.7,
        },
    ] {
        let c = cam.with_roi(roi).unwrap();
        let r = CpuBackendF32.forward(&model, &c).unwrap();
        let b = common::brute_force(&model, &c);
        let covered = b.alpha.as_slice().iter().filter(|a| **a > 0.1).count();
        let (d, dr, at) = f32_diff(&r.output, &b);
        println!("ROI {roi:?}: {covered} covered px, abs {d:.2e}, depth rel {dr:.2e} ({at})");
        assert!(covered > 100, "{roi:?}: the test needs covered pixels");
        assert!(
            d < ABS_TOL && dr < DEPTH_REL_TOL,
            "{roi:?}: {d:e} / {dr:e} ({at})"
        );
    }
}

fn all_grads(w: usize, h: usize, seed: u64) -> OutputGrads {
    let mut r = common::rng(seed);
    let mut rnd = || r.random_range(-1.0..1.0);
    let mut g = OutputGrads::zeros(w, h);
    g.color = Image::from_fn(w, h, |_, _| [rnd(), rnd(), rnd()]);
    g.normal = Image::from_fn(w, h, |_, _| [rnd(), rnd(), rnd()]);
    g.alpha = Image::from_fn(w, h, |_, _| rnd());
    g.depth = Image::from_fn(w, h, |_, _| rnd());
    g.median_depth = Image::from_fn(w, h, |_, _| rnd());
    g.distortion = Image::from_fn(w, h, |_, _| rnd());
    g
}

/// One upstream gradient per output kind (so no output's gradient hides behind another's),
/// then all at once.
fn upstreams(w: usize, h: usize, seed: u64) -> Vec<(&'static str, OutputGrads)> {
    let a = all_grads(w, h, seed);
    let z = || OutputGrads::zeros(w, h);
    vec![
        (
            "color",
            OutputGrads {
                color: a.color.clone(),
                ..z()
            },
        ),
        (
            "alpha",
            OutputGrads {
                alpha: a.alpha.clone(),
                ..z()
            },
        ),
        (
            "depth",
            OutputGrads {
                depth: a.depth.clone(),
                ..z()
            },
        ),
        (
            "normal",
            OutputGrads {
                normal: a.normal.clone(),
                ..z()
            },
        ),
        (
            "median",
            OutputGrads {
                median_depth: a.median_depth.clone(),
                ..z()
            },
        ),
        (
            "distortion",
            OutputGrads {
                distortion: a.distortion.clone(),
                ..z()
            },
        ),
        ("all", a),
    ]
}

/// Compares the f32 backend's gradients with the f64 backend's: relative error below 1e-2
/// wherever the gradient is above 1e-4 of the largest of its group. Returns the worst error.
fn compare_grads(model: &SplatModel, cam: &RenderCamera, seed: u64) -> f64 {
    let v = cam.view();
    let mut worst = 0.0f64;
    for (name, g) in upstreams(v.width, v.height, seed) {
        let r64 = CpuBackend.forward(model, cam).unwrap();
        let a = CpuBackend.backward(model, cam, &r64, &g).unwrap();
        let r32 = CpuBackendF32.forward(model, cam).unwrap();
        let b = CpuBackendF32.backward(model, cam, &r32, &g).unwrap();
        let groups: [(&str, Vec<f64>, Vec<f64>); 6] = [
            (
                "means",
                a.splats.means.as_flattened().to_vec(),
                b.splats.means.as_flattened().to_vec(),
            ),
            (
                "quats",
                a.splats.quats.as_flattened().to_vec(),
                b.splats.quats.as_flattened().to_vec(),
            ),
            (
                "log_scales",
                a.splats.log_scales.as_flattened().to_vec(),
                b.splats.log_scales.as_flattened().to_vec(),
            ),
            (
                "opacity",
                a.splats.opacity_logits.clone(),
                b.splats.opacity_logits.clone(),
            ),
            (
                "f_dc",
                a.splats.f_dc.as_flattened().to_vec(),
                b.splats.f_dc.as_flattened().to_vec(),
            ),
            (
                "camera",
                a.camera.as_slice().to_vec(),
                b.camera.as_slice().to_vec(),
            ),
        ];
        let mut checked = 0;
        let mut w_here = 0.0f64;
        // "Tiny": below 1e-4 of the largest gradient of its group, or below 1e-6 of the largest
        // of all splat gradients (groups that are zero but for rounding, such as the scale
        // gradient of the median depth), as in `gradients.rs`.
        let amax = |x: &[f64]| x.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let overall = groups[..5].iter().fold(0.0f64, |m, g| m.max(amax(&g.1)));
        for (group, x, y) in &groups {
            let floor = (1e-4 * amax(x)).max(1e-6 * overall).max(1e-12);
            for (i, (p, q)) in x.iter().zip(y).enumerate() {
                if p.abs() < floor && q.abs() < floor {
                    continue;
                }
                checked += 1;
                let err = (p - q).abs() / p.abs().max(q.abs()).max(floor);
                w_here = w_here.max(err);
                assert!(
                    err < 1e-2,
                    "{name} {group}[{i}]: f64 {p:e} vs f32 {q:e} (rel. error {err:e})"
                );
            }
        }
        println!("{name}: {checked} gradients compared, worst rel. error {w_here:.2e}");
        assert!(checked > 20, "{name}: too few gradients");
        worst = worst.max(w_here);
    }
    worst
}

#[test]
fn f32_gradients_match_the_f64_gradients() {
    for seed in 0..2u64 {
        let cam = common::camera(40, 34, 40.0, 50 + seed);
        let model = common::random_scene(&cam, 12, (2.0, 7.0), 500 + seed);
        compare_grads(&model, &cam, seed);
    }
    let cam = common::camera(100, 72, 90.0, 3);
    let model = common::random_scene(&cam, 120, (1.0, 9.0), 103);
    compare_grads(&model, &cam, 9);
}

/// Splats of 0.2-1.2 px: most rows of their footprints are at most four pixels long, where the
/// kernels put two rows into one vector (the object crops of the field are mostly such splats).
#[test]
fn f32_kernels_match_the_references_on_sub_pixel_splats() {
    let cam = common::camera(96, 80, 90.0, 11);
    let model = common::random_scene(&cam, 400, (0.2, 1.2), 1100);
    let r = CpuBackendF32.forward(&model, &cam).unwrap();
    let b = common::brute_force(&model, &cam);
    let (d, dr, at) = f32_diff(&r.output, &b);
    println!("sub-pixel splats: f32 vs brute force: abs {d:.2e}, depth rel {dr:.2e} ({at})");
    // The scene's edge-on splats (every seventh) are a pixel across, so their ray intersections
    // lie up to ~100 m away (1 / cos of the incidence angle) and carry the f32 rounding of the
    // ray direction amplified as much: 1.3e-4 relative at the worst pixel (the same before rows
    // were paired). Colour, alpha and normals keep the 1e-5 bound.
    assert!(d < ABS_TOL && dr < 5e-4, "{d:e} / {dr:e} ({at})");
    let covered = b.alpha.as_slice().iter().filter(|a| **a > 0.1).count();
    assert!(covered > 500, "only {covered} covered pixels");
    compare_grads(&model, &cam, 12);
}

#[test]
fn f32_gradients_match_the_f64_gradients_far_from_the_image_origin() {
    let cam = common::camera(640, 480, 500.0, 7);
    let roi = Roi {
        x0: 430,
        y0: 300,
        width: 120,
        height: 100,
        scale: 1.0,
    };
    let cam = cam.with_roi(roi).unwrap();
    let model = common::random_scene(&cam, 60, (2.0, 12.0), 707);
    compare_grads(&model, &cam, 3);
}

#[test]
fn f32_kernels_are_deterministic_across_thread_counts() {
    let cam = common::camera(80, 64, 70.0, 4);
    let model = common::random_scene(&cam, 150, (1.0, 8.0), 44);
    let g = all_grads(80, 64, 5);
    let run = |n: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap();
        pool.install(|| {
            let r = CpuBackendF32.forward(&model, &cam).unwrap();
            let grads = CpuBackendF32.backward(&model, &cam, &r, &g).unwrap();
            (r.output, grads)
        })
    };
    let a = run(1);
    assert_eq!(a, run(3));
    assert!(a.1.camera.norm() > 0.0);
}

#[test]
fn a_render_is_differentiated_only_by_its_own_precision() {
    let cam = common::camera(40, 34, 40.0, 50);
    let model = common::random_scene(&cam, 12, (2.0, 7.0), 500);
    let g = all_grads(40, 34, 1);
    let r32 = CpuBackendF32.forward(&model, &cam).unwrap();
    let e = CpuBackend.backward(&model, &cam, &r32, &g).unwrap_err();
    assert!(matches!(e, SplatError::BadGradients(_)), "{e}");
    let r64 = CpuBackend.forward(&model, &cam).unwrap();
    assert!(CpuBackendF32.backward(&model, &cam, &r64, &g).is_err());
    // The run-time choice behaves as the fixed backends.
    let with = CpuBackendWith {
        precision: Precision::F32,
    };
    let rw = with.forward(&model, &cam).unwrap();
    assert_eq!(rw.output, r32.output);
    assert_eq!(
        with.backward(&model, &cam, &rw, &g).unwrap(),
        CpuBackendF32.backward(&model, &cam, &r32, &g).unwrap()
    );
    assert_eq!(CpuBackendWith::default().precision, Precision::F64);
}
