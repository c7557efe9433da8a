//! The tiled forward pass against the brute-force renderer of `common`.

#![allow(clippy::needless_range_loop, clippy::unwrap_used)]

mod common;

use sixdope_splat::{Backend, CpuBackend, Roi};

#[test]
fn forward_matches_brute_force_on_random_scenes() {
    for seed in 0..4u64 {
        let cam = common::camera(100, 72, 90.0, seed);
        let model = common::random_scene(&cam, 120, (1.0, 9.0), 100 + seed);
        // Seeds 2 and 3 with view-dependent (degree-1 SH) colours; 1 and 3 lit by a light fixed
        // in the camera frame (from above, left and behind the camera).
        let model = if seed >= 2 {
            common::with_sh1(model, 700 + seed)
        } else {
            model
        };
        let cam = if seed % 2 == 1 {
            cam.with_light(common::light()).unwrap()
        } else {
            cam
        };
        let r = CpuBackend.forward(&model, &cam).unwrap();
        let b = common::brute_force(&model, &cam);
        let (d, at) = common::max_diff(&r.output, &b);
        assert!(d < 1e-5, "seed {seed}: max difference {d:e} ({at})");
        println!("seed {seed}: max |tiled - brute force| = {d:.2e} ({at})");
        // Non-trivial: a good part of the image is covered, and culled splats exist.
        let covered = r
            .output
            .alpha
            .as_slice()
            .iter()
            .filter(|a| **a > 0.1)
            .count();
        assert!(
            covered > 100 * 72 / 3,
            "seed {seed}: only {covered} covered pixels"
        );
        assert!(r.saved.visible() < model.len());
        assert!(
            r.saved.intersections() > r.saved.visible(),
            "splats must cross tiles"
        );
    }
}

#[test]
fn forward_with_roi_matches_brute_force() {
    let cam = common::camera(160, 120, 140.0, 7);
    let model = common::random_scene(&cam, 150, (1.0, 8.0), 77);
    for roi in [
        Roi {
            x0: 33,
            y0: 17,
            width: 70,
            height: 50,
            scale: 1.0,
        },
        Roi {
            x0: 10,
            y0: 20,
            width: 120,
            height: 90,
            scale: 0.5,
        },
        Roi {
            x0: 40,
            y0: 30,
            width: 40,
            height: 30,
            scale: 1.7,
        },
    ] {
        let c = cam.with_roi(roi).unwrap();
        let r = CpuBackend.forward(&model, &c).unwrap();
        let v = c.view();
        assert_eq!(r.output.color.size(), (v.width, v.height));
        let b = common::brute_force(&model, &c);
        let (d, at) = common::max_diff(&r.output, &b);
        assert!(d < 1e-5, "{roi:?}: max difference {d:e} ({at})");
        println!("ROI {roi:?}: max |tiled - brute force| = {d:.2e}");
    }
}

#[test]
fn roi_crop_equals_the_same_pixels_of_the_full_render() {
    let cam = common::camera(96, 64, 80.0, 3);
    let model = common::random_scene(&cam, 80, (1.0, 6.0), 33);
    let full = CpuBackend.forward(&model, &cam).unwrap().output;
    let roi = Roi {
        x0: 21,
        y0: 9,
        width: 40,
        height: 37,
        scale: 1.0,
    };
    let crop = CpuBackend
        .forward(&model, &cam.with_roi(roi).unwrap())
        .unwrap()
        .output;
    for y in 0..37 {
        for x in 0..40 {
            let a = crop.color[(x, y)];
            let b = full.color[(x + 21, y + 9)];
            for k in 0..3 {
                assert!((a[k] - b[k]).abs() < 1e-12);
            }
            assert!((crop.depth[(x, y)] - full.depth[(x + 21, y + 9)]).abs() < 1e-12);
        }
    }
}

#[test]
fn forward_is_deterministic_across_thread_counts() {
    let cam = common::camera(80, 64, 70.0, 1);
    let model = common::random_scene(&cam, 200, (1.0, 8.0), 11);
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let three = rayon::ThreadPoolBuilder::new()
        .num_threads(3)
        .build()
        .unwrap();
    let a = one.install(|| CpuBackend.forward(&model, &cam).unwrap().output);
    let b = three.install(|| CpuBackend.forward(&model, &cam).unwrap().output);
    assert_eq!(a, b);
}
