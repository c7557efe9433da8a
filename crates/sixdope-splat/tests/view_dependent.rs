//! Degree-1 SH colour end to end: a surfel seen from two viewpoints in two different colours
//! (shading that changes with the view) is fitted by Adam on its SH coefficients through the
//! rasterizer's backward pass. Degree 0 can only average the two colours; degree 1 reproduces
//! both.

#![allow(clippy::unwrap_used)]

use sixdope_geom::{Image, PinholeCamera, Se3, Vec3, so3};
use sixdope_splat::model::Splat;
use sixdope_splat::{
    AdamConfig, Backend, CpuBackend, LearningRates, OutputGrads, RenderCamera, SplatAdam,
    SplatModel,
};

/// Camera 0.5 m from the origin, turned by `yaw` about the object's y axis, looking at it.
fn view(yaw: f64) -> RenderCamera {
    let k = PinholeCamera::new(80.0, 80.0, 23.5, 23.5, 48, 48).unwrap();
    let r_cw = so3::exp(&Vec3::new(0.0, -yaw, 0.0));
    RenderCamera::new(k, Se3::new(r_cw, Vec3::new(0.0, 0.0, 0.5))).unwrap()
}

/// Mean absolute colour error, where the surfel covers the pixel, after `steps` of Adam on the
/// colour of a surfel facing +z against a target colour per view; `lr_rest` 0 keeps degree 0.
fn fit(lr_rest: f64, steps: usize) -> f64 {
    let mut m = SplatModel::new();
    m.push(Splat {
        mean: [0.0; 3],
        quat: [1.0, 0.0, 0.0, 0.0],
        scales: [0.05, 0.05],
        opacity: 0.99,
        color: [0.5; 3],
    });
    m.set_sh_degree(1);
    let views = [(view(0.5), [0.9, 0.4, 0.2]), (view(-0.5), [0.3, 0.4, 0.8])];
    let lr = LearningRates {
        means: 0.0,
        quats: 0.0,
        log_scales: 0.0,
        opacity_logits: 0.0,
        f_dc: 0.02,
        f_rest: lr_rest,
    };
    let mut adam = SplatAdam::new(m.len(), lr, AdamConfig::default());
    // Mean error over the covered pixels of both views, and the loss gradient.
    let err = |m: &SplatModel| {
        let mut total = (0.0, 0usize);
        let mut grads = sixdope_splat::SplatGrads::zeros(m.len());
        for (cam, target) in &views {
            let r = CpuBackend.forward(m, cam).unwrap();
            let o = &r.output;
            let mut g = OutputGrads::zeros(48, 48);
            g.color = Image::from_fn(48, 48, |x, y| {
                let (c, a) = (o.color[(x, y)], o.alpha[(x, y)]);
                if a > 0.5 {
                    total.0 += (0..3).map(|k| (c[k] / a - target[k]).abs()).sum::<f64>() / 3.0;
                    total.1 += 1;
                }
                [0, 1, 2].map(|k| 2.0 * (c[k] - a * target[k]))
            });
            let gr = CpuBackend.backward(m, cam, &r, &g).unwrap();
            grads.accumulate(&gr.splats).unwrap();
        }
        (total.0 / total.1.max(1) as f64, grads)
    };
    for _ in 0..steps {
        let (_, g) = err(&m);
        adam.step(&mut m, &g).unwrap();
    }
    err(&m).0
}

#[test]
fn degree_one_sh_fits_colour_that_changes_with_the_view() {
    let sh0 = fit(0.0, 400);
    let sh1 = fit(0.02, 400);
    println!("mean colour error: degree 0 {sh0:.4}, degree 1 {sh1:.4}");
    // Degree 0 settles between the two targets: half their mean per-channel difference, 0.2.
    assert!(sh0 > 0.15, "degree 0 cannot fit two colours: {sh0}");
    assert!(sh1 < 0.01, "degree 1 must fit both views: {sh1}");
}
