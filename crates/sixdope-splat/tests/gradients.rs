//! Every analytic gradient (centres, quaternions, log-scales, opacity logits, SH colours of
//! degrees 0 and 1, the camera twist and the camera light) against central finite differences, one
//! output at a time.

#![allow(clippy::needless_range_loop, clippy::unwrap_used)]

mod common;

use rand::Rng;
use sixdope_geom::{Image, Vec6};
use sixdope_splat::{
    Backend, CpuBackend, OutputGrads, RenderCamera, RenderOutput, Roi, SplatModel,
};

#[derive(Clone, Copy, Debug)]
enum Out {
    Color,
    Alpha,
    Depth,
    Normal,
    Median,
    Distortion,
}

/// Random per-pixel weights for one output; the loss is `sum(weights * output)`.
fn weights(w: usize, h: usize, which: Out, seed: u64) -> OutputGrads {
    let mut r = common::rng(seed);
    let mut g = OutputGrads::zeros(w, h);
    let mut rnd = || r.random_range(-1.0..1.0);
    match which {
        Out::Color => g.color = Image::from_fn(w, h, |_, _| [rnd(), rnd(), rnd()]),
        Out::Normal => g.normal = Image::from_fn(w, h, |_, _| [rnd(), rnd(), rnd()]),
        Out::Alpha => g.alpha = Image::from_fn(w, h, |_, _| rnd()),
        Out::Depth => g.depth = Image::from_fn(w, h, |_, _| rnd()),
        Out::Median => g.median_depth = Image::from_fn(w, h, |_, _| rnd()),
        Out::Distortion => g.distortion = Image::from_fn(w, h, |_, _| rnd()),
    }
    g
}

fn loss(o: &RenderOutput, g: &OutputGrads) -> f64 {
    let d3 = |a: &Image<[f64; 3]>, b: &Image<[f64; 3]>| -> f64 {
        a.as_slice()
            .iter()
            .zip(b.as_slice())
            .map(|(p, q)| p[0] * q[0] + p[1] * q[1] + p[2] * q[2])
            .sum()
    };
    let d1 = |a: &Image<f64>, b: &Image<f64>| -> f64 {
        a.as_slice()
            .iter()
            .zip(b.as_slice())
            .map(|(p, q)| p * q)
            .sum()
    };
    d3(&o.color, &g.color)
        + d3(&o.normal, &g.normal)
        + d1(&o.alpha, &g.alpha)
        + d1(&o.depth, &g.depth)
        + d1(&o.median_depth, &g.median_depth)
        + d1(&o.distortion, &g.distortion)
}

fn eval(model: &SplatModel, cam: &RenderCamera, g: &OutputGrads) -> f64 {
    loss(&CpuBackend.forward(model, cam).unwrap().output, g)
}

/// Central difference with step `h`, and whether it agrees with the step `2h` one (the loss is
/// piecewise smooth: the 1/255 and transmittance cut-offs and the median switch are jumps, where
/// finite differences are meaningless).
fn central(f: &mut dyn FnMut(f64) -> f64, h: f64) -> (f64, bool) {
    let d1 = (f(h) - f(-h)) / (2.0 * h);
    let d2 = (f(2.0 * h) - f(-2.0 * h)) / (4.0 * h);
    let smooth = (d1 - d2).abs() <= 1e-4 * d1.abs().max(d2.abs()) + 1e-7;
    (d1, smooth)
}

struct Tally {
    checked: usize,
    skipped: usize,
    worst: f64,
}

fn compare(name: &str, analytic: f64, numeric: f64, smooth: bool, floor: f64, t: &mut Tally) {
    if !smooth {
        t.skipped += 1;
        return;
    }
    t.checked += 1;
    let err = (analytic - numeric).abs() / analytic.abs().max(numeric.abs()).max(floor);
    t.worst = t.worst.max(err);
    assert!(
        err < 1e-2,
        "{name}: analytic {analytic:e} vs numeric {numeric:e} (rel. error {err:e})"
    );
}

fn check_scene(model: &SplatModel, cam: &RenderCamera, seed: u64) {
    let view = cam.view();
    for (oi, which) in [
        Out::Color,
        Out::Alpha,
        Out::Depth,
        Out::Normal,
        Out::Median,
        Out::Distortion,
    ]
    .into_iter()
    .enumerate()
    {
        let g = weights(view.width, view.height, which, seed * 10 + oi as u64);
        let r = CpuBackend.forward(model, cam).unwrap();
        let grads = CpuBackend.backward(model, cam, &r, &g).unwrap();
        let sg = &grads.splats;
        let mut t = Tally {
            checked: 0,
            skipped: 0,
            worst: 0.0,
        };
        // A gradient is "tiny" below 1e-4 of the largest one of its group.
        let mx = |v: &[f64]| v.iter().fold(0.0f64, |a, b| a.max(b.abs()));
        let floors = [
            mx(sg.means.as_flattened()),
            mx(sg.quats.as_flattened()),
            mx(sg.log_scales.as_flattened()),
            mx(&sg.opacity_logits),
            mx(sg.f_dc.as_flattened()),
            mx(sg.f_rest.as_flattened()),
        ]
        .map(|m| 1e-4 * m);
        // ...and below 1e-6 of the largest of all (e.g. exactly-zero groups, such as the scale
        // gradient of depth outputs, which only see rounding noise).
        let overall = floors.iter().fold(0.0f64, |a, b| a.max(*b)) * 1e4;
        let floors = floors.map(|f| f.max(1e-6 * overall).max(1e-12));
        assert!(
            floors.iter().take(4).all(|f| *f > 0.0)
                || matches!(
                    which,
                    Out::Alpha | Out::Depth | Out::Median | Out::Distortion
                ),
            "{which:?}: all-zero gradients"
        );
        // One splat parameter (`at` picks it in a model) against central differences of step `h`.
        let mut check = |name: String,
                         analytic: f64,
                         h: f64,
                         floor: f64,
                         at: &dyn Fn(&mut SplatModel) -> &mut f64| {
            let mut f = |d: f64| {
                let mut m = model.clone();
                *at(&mut m) += d;
                eval(&m, cam, &g)
            };
            let (n, s) = central(&mut f, h);
            compare(&name, analytic, n, s, floor, &mut t);
        };
        for i in 0..model.len() {
            for k in 0..3 {
                check(
                    format!("{which:?} mean[{i}][{k}]"),
                    sg.means[i][k],
                    1e-6,
                    floors[0],
                    &|m| &mut m.means[i][k],
                );
            }
            for k in 0..4 {
                check(
                    format!("{which:?} quat[{i}][{k}]"),
                    sg.quats[i][k],
                    1e-6,
                    floors[1],
                    &|m| &mut m.quats[i][k],
                );
            }
            for k in 0..2 {
                check(
                    format!("{which:?} log_scale[{i}][{k}]"),
                    sg.log_scales[i][k],
                    1e-6,
                    floors[2],
                    &|m| &mut m.log_scales[i][k],
                );
            }
            check(
                format!("{which:?} opacity[{i}]"),
                sg.opacity_logits[i],
                1e-6,
                floors[3],
                &|m| &mut m.opacity_logits[i],
            );
            for k in 0..3 {
                check(
                    format!("{which:?} f_dc[{i}][{k}]"),
                    sg.f_dc[i][k],
                    1e-5,
                    floors[4],
                    &|m| &mut m.f_dc[i][k],
                );
            }
            for k in 0..if model.f_rest.is_empty() { 0 } else { 9 } {
                check(
                    format!("{which:?} f_rest[{i}][{k}]"),
                    sg.f_rest[i][k],
                    1e-5,
                    floors[5],
                    &|m| &mut m.f_rest[i][k],
                );
            }
        }
        let cam_floor = (1e-4 * grads.camera.amax()).max(1e-12);
        for k in 0..6 {
            let mut f = |d: f64| {
                let mut xi = Vec6::zeros();
                xi[k] = d;
                eval(model, &cam.perturbed(&xi), &g)
            };
            let (n, s) = central(&mut f, 1e-6);
            compare(
                &format!("{which:?} camera[{k}]"),
                grads.camera[k],
                n,
                s,
                cam_floor,
                &mut t,
            );
        }
        if cam.light().is_on() {
            let light_floor = (1e-4 * grads.light.amax()).max(1e-12);
            for k in 0..3 {
                let mut f = |d: f64| {
                    let mut l = *cam.light();
                    l.w[k] += d;
                    eval(model, &cam.with_light(l).unwrap(), &g)
                };
                let (n, s) = central(&mut f, 1e-6);
                compare(
                    &format!("{which:?} light[{k}]"),
                    grads.light[k],
                    n,
                    s,
                    light_floor,
                    &mut t,
                );
            }
        }
        println!(
            "{which:?}: {} gradients checked, {} skipped at discontinuities, worst rel. error {:.2e}",
            t.checked, t.skipped, t.worst
        );
        assert!(
            t.skipped * 10 <= t.checked,
            "{which:?}: too many non-smooth points"
        );
        assert!(t.checked > 100);
    }
}

#[test]
fn gradients_match_finite_differences() {
    for seed in 0..2u64 {
        let cam = common::camera(40, 34, 40.0, 50 + seed);
        let model = common::random_scene(&cam, 12, (2.0, 7.0), 500 + seed);
        check_scene(&model, &cam, seed);
        // View-dependent colours: degree-1 SH reach the centres and the camera translation.
        let model = common::with_sh1(model, 600 + seed);
        check_scene(&model, &cam, seed + 20);
        // Lit by a light fixed in the camera frame: its gradient reaches the light, the
        // splats' rotations and the camera rotation through each splat's shade.
        check_scene(&model, &cam.with_light(common::light()).unwrap(), seed + 40);
    }
}

#[test]
fn gradients_match_finite_differences_in_a_scaled_roi() {
    let cam = common::camera(90, 80, 80.0, 9);
    let roi = Roi {
        x0: 20,
        y0: 14,
        width: 50,
        height: 46,
        scale: 0.7,
    };
    let cam = cam.with_roi(roi).unwrap();
    let model = common::random_scene(&cam, 10, (2.0, 6.0), 909);
    check_scene(&model, &cam, 7);
}

#[test]
fn backward_is_deterministic_across_thread_counts() {
    let cam = common::camera(80, 64, 70.0, 4);
    let model = common::random_scene(&cam, 150, (1.0, 8.0), 44);
    let g = weights(80, 64, Out::Color, 1);
    let mut g2 = weights(80, 64, Out::Distortion, 2);
    g2.color = g.color.clone();
    let run = |n: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap();
        pool.install(|| {
            let r = CpuBackend.forward(&model, &cam).unwrap();
            CpuBackend.backward(&model, &cam, &r, &g2).unwrap()
        })
    };
    let a = run(1);
    assert_eq!(a, run(3));
    assert!(a.camera.norm() > 0.0);
}
