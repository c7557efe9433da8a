//! Bad input gives errors that say what is wrong, never a panic.

#![allow(clippy::needless_range_loop, clippy::unwrap_used)]

mod common;

use sixdope_geom::{PinholeCamera, Se3};
use sixdope_splat::{Backend, CpuBackend, OutputGrads, RenderCamera, Roi, SplatError};

#[test]
fn bad_models_are_rejected_with_the_array_named() {
    let cam = common::camera(32, 32, 30.0, 1);
    let good = common::random_scene(&cam, 5, (2.0, 4.0), 2);
    let mut m = good.clone();
    m.means[2][0] = f64::NAN;
    let e = CpuBackend.forward(&m, &cam).unwrap_err();
    assert!(
        matches!(e, SplatError::BadModel(_)) && e.to_string().contains("means of splat 2"),
        "{e}"
    );
    let mut m = good.clone();
    m.opacity_logits[1] = f64::INFINITY;
    assert!(
        CpuBackend
            .forward(&m, &cam)
            .unwrap_err()
            .to_string()
            .contains("opacity_logits")
    );
    let mut m = good.clone();
    m.quats[0] = [0.0; 4];
    assert!(
        CpuBackend
            .forward(&m, &cam)
            .unwrap_err()
            .to_string()
            .contains("quaternion")
    );
    let mut m = good.clone();
    m.log_scales.pop();
    assert!(
        CpuBackend
            .forward(&m, &cam)
            .unwrap_err()
            .to_string()
            .contains("log_scales")
    );
    // An empty model renders an empty image.
    let r = CpuBackend
        .forward(&sixdope_splat::SplatModel::new(), &cam)
        .unwrap();
    assert!(r.output.alpha.as_slice().iter().all(|a| *a == 0.0));
}

#[test]
fn bad_gradients_and_mismatched_renders_are_rejected() {
    let cam = common::camera(32, 24, 30.0, 1);
    let model = common::random_scene(&cam, 5, (2.0, 4.0), 2);
    let r = CpuBackend.forward(&model, &cam).unwrap();
    let e = CpuBackend
        .backward(&model, &cam, &r, &OutputGrads::zeros(24, 32))
        .unwrap_err();
    assert!(matches!(e, SplatError::BadGradients(_)), "{e}");
    let mut g = OutputGrads::zeros(32, 24);
    g.depth[(3, 4)] = f64::NAN;
    assert!(
        CpuBackend
            .backward(&model, &cam, &r, &g)
            .unwrap_err()
            .to_string()
            .contains("depth")
    );
    let mut fewer = model.clone();
    fewer.means.pop();
    fewer.quats.pop();
    fewer.log_scales.pop();
    fewer.opacity_logits.pop();
    fewer.f_dc.pop();
    assert!(
        CpuBackend
            .backward(&fewer, &cam, &r, &OutputGrads::zeros(32, 24))
            .is_err()
    );
    let other = cam
        .with_roi(Roi {
            x0: 0,
            y0: 0,
            width: 16,
            height: 16,
            scale: 1.0,
        })
        .unwrap();
    assert!(
        CpuBackend
            .backward(&model, &other, &r, &OutputGrads::zeros(16, 16))
            .is_err()
    );
}

#[test]
fn bad_cameras_are_rejected() {
    let k = PinholeCamera::new(50.0, 50.0, 16.0, 16.0, 32, 32).unwrap();
    let mut pose = Se3::identity();
    pose.rotation[(0, 0)] = f64::NAN;
    assert!(matches!(
        RenderCamera::new(k, pose),
        Err(SplatError::BadCamera(_))
    ));
    let cam = RenderCamera::new(k, Se3::identity()).unwrap();
    for roi in [
        Roi {
            x0: 20,
            y0: 0,
            width: 16,
            height: 8,
            scale: 1.0,
        },
        Roi {
            x0: 0,
            y0: 0,
            width: 0,
            height: 8,
            scale: 1.0,
        },
        Roi {
            x0: 0,
            y0: 0,
            width: 8,
            height: 8,
            scale: f64::NAN,
        },
        Roi {
            x0: 0,
            y0: 0,
            width: 8,
            height: 8,
            scale: -1.0,
        },
    ] {
        assert!(cam.with_roi(roi).is_err(), "{roi:?}");
    }
    // A view wider than the rasterizer's column index reaches is an error, not a wrapped index.
    let wide = PinholeCamera::new(50.0, 50.0, 35_000.0, 2.0, 70_000, 4).unwrap();
    let cam = RenderCamera::new(wide, Se3::identity()).unwrap();
    let model = common::random_scene(&cam, 4, (2.0, 4.0), 2);
    match CpuBackend.forward(&model, &cam) {
        Err(SplatError::BadCamera(msg)) => assert!(msg.contains("70000x4"), "{msg}"),
        other => panic!("expected a camera error, got {:?}", other.map(|_| ())),
    }
}
