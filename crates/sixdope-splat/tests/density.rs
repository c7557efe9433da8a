//! Density control (clone/split, opacity-percentile pruning, caps) and its bookkeeping with the
//! optimizer and gradient statistics.

#![allow(clippy::needless_range_loop, clippy::unwrap_used)]

use sixdope_geom::Vec3;
use sixdope_splat::density::{
    DensifyParams, GradStats, Origin, cap_count, cap_scales, densify, opacity_percentile,
    prune_opacity_percentile, prune_transparent,
};
use sixdope_splat::model::Splat;
use sixdope_splat::{AdamConfig, LearningRates, SplatAdam, SplatGrads, SplatModel};

fn splat(x: f64, scales: [f64; 2], opacity: f64) -> Splat {
    Splat {
        mean: [x, 0.0, 0.5],
        quat: [0.9, 0.1, -0.3, 0.2],
        scales,
        opacity,
        color: [0.5, 0.4, 0.3],
    }
}

fn model(splats: &[Splat]) -> SplatModel {
    let mut m = SplatModel::new();
    for s in splats {
        m.push(*s);
    }
    m
}

#[test]
fn densify_clones_small_and_splits_large() {
    let mut m = model(&[
        splat(0.0, [0.001, 0.002], 0.8),
        splat(0.1, [0.02, 0.005], 0.7),
        splat(0.2, [0.03, 0.03], 0.6),
    ]);
    let orig = m.clone();
    let mut stats = GradStats::new(3);
    let mut g = SplatGrads::zeros(3);
    g.mean2d_norm = vec![1.0, 2.0, 1e-4];
    stats.add(&g).unwrap();
    g.mean2d_norm = vec![3.0, 0.0, 1e-4];
    stats.add(&g).unwrap();
    assert!((stats.mean(0) - 2.0).abs() < 1e-12 && (stats.mean(1) - 2.0).abs() < 1e-12);
    let o = densify(
        &mut m,
        &stats,
        DensifyParams {
            grad_threshold: 0.5,
            split_scale: 0.01,
        },
    )
    .unwrap();
    // Kept: 0 (cloned) and 2 (low gradient); splat 1 is replaced by two children.
    assert_eq!(
        o,
        vec![
            Origin::Kept(0),
            Origin::Kept(2),
            Origin::New(0),
            Origin::New(1),
            Origin::New(1)
        ]
    );
    assert_eq!(m.len(), 5);
    assert_eq!(m.means[2], orig.means[0]);
    assert_eq!(m.log_scales[2], orig.log_scales[0]);
    // Children: +-0.78 s along the longer axis t_u, that scale / 1.6, the other unchanged.
    let t_u: Vec3 = orig.rotation(1).column(0).into_owned();
    let c = Vec3::from(orig.means[1]);
    let a = Vec3::from(m.means[3]);
    let b = Vec3::from(m.means[4]);
    assert!((a - (c + t_u * 0.78 * 0.02)).norm() < 1e-12);
    assert!((b - (c - t_u * 0.78 * 0.02)).norm() < 1e-12);
    assert!((m.scales(3)[0] - 0.02 / 1.6).abs() < 1e-12);
    assert!((m.scales(4)[1] - 0.005).abs() < 1e-12);
    assert_eq!(m.opacity_logits[3], orig.opacity_logits[1]);
    // Optimizer and statistics follow the edit.
    let mut opt = SplatAdam::new(3, LearningRates::default(), AdamConfig::default());
    let mut m0 = orig.clone();
    let mut g0 = SplatGrads::zeros(3);
    g0.means[2] = [1.0, 0.0, 0.0];
    opt.step(&mut m0, &g0).unwrap();
    opt.remap(&o);
    assert_eq!(opt.len(), 5);
    opt.step(&mut m, &SplatGrads::zeros(5)).unwrap();
    // Kept splat 2 (now index 1) keeps its momentum and keeps moving; new ones do not move.
    assert!(m.means[1][0] < orig.means[2][0]);
    assert_eq!(m.means[2], orig.means[0]);
    stats.remap(&o);
    assert_eq!(stats.count, vec![2, 2, 0, 0, 0]);
    assert!(
        densify(
            &mut m,
            &GradStats::new(2),
            DensifyParams {
                grad_threshold: 0.1,
                split_scale: 0.01
            }
        )
        .is_err()
    );
}

#[test]
fn opacity_percentile_pruning_stops_when_the_95th_percentile_exceeds_tau() {
    // 96 faint splats and 4 opaque ones.
    let mut s = Vec::new();
    for i in 0..96 {
        s.push(splat(i as f64, [0.01, 0.01], 0.05 + 0.001 * i as f64));
    }
    for i in 0..4 {
        s.push(splat(100.0 + i as f64, [0.01, 0.01], 0.9));
    }
    let mut m = model(&s);
    assert!(opacity_percentile(&m, 0.95).unwrap() < 0.2);
    // One round removes the faintest 5 %.
    let mut one = m.clone();
    let o = prune_opacity_percentile(&mut one, 0.5, 0.05, 1).unwrap();
    assert_eq!(one.len(), 95);
    assert_eq!(o[0], Origin::Kept(5));
    // Until done: the result's 95th percentile exceeds tau, and one round fewer would not.
    let o = prune_opacity_percentile(&mut m, 0.5, 0.05, 1000).unwrap();
    let p95 = opacity_percentile(&m, 0.95).unwrap();
    assert!(p95 > 0.5, "p95 {p95}");
    assert!(m.len() < 96 && m.len() > 60, "{} left", m.len());
    assert!(o.contains(&Origin::Kept(99)) && o.contains(&Origin::Kept(96)));
    // The survivors are the most opaque ones.
    let kept_min = (0..m.len()).map(|i| m.opacity(i)).fold(1.0, f64::min);
    let dropped_max = (0..100)
        .filter(|i| !o.contains(&Origin::Kept(*i)))
        .map(|i| s[i].opacity)
        .fold(0.0, f64::max);
    assert!(kept_min >= dropped_max);
    // Already above tau: nothing happens.
    let before = m.clone();
    prune_opacity_percentile(&mut m, 0.5, 0.05, 10).unwrap();
    assert_eq!(m, before);
    assert!(prune_opacity_percentile(&mut m, 0.5, 1.5, 1).is_err());
}

#[test]
fn caps_and_transparent_pruning() {
    let mut m = model(&[
        splat(0.0, [0.5, 0.001], 0.9),
        splat(1.0, [0.01, 0.02], 0.001),
        splat(2.0, [0.01, 0.2], 0.5),
        splat(3.0, [0.01, 0.02], 0.7),
    ]);
    cap_scales(&mut m, 0.05).unwrap();
    assert!((m.scales(0)[0] - 0.05).abs() < 1e-12 && (m.scales(0)[1] - 0.001).abs() < 1e-12);
    assert!((m.scales(2)[1] - 0.05).abs() < 1e-12);
    assert!(cap_scales(&mut m, -1.0).is_err());
    let o = cap_count(&mut m, 2);
    assert_eq!(o, vec![Origin::Kept(0), Origin::Kept(3)]);
    assert_eq!(m.means[1][0], 3.0);
    let mut m2 = model(&[
        splat(0.0, [0.01, 0.01], 0.001),
        splat(1.0, [0.01, 0.01], 0.5),
    ]);
    assert_eq!(
        prune_transparent(&mut m2, 1.0 / 255.0),
        vec![Origin::Kept(1)]
    );
    assert_eq!(cap_count(&mut m2, 5), vec![Origin::Kept(0)]);
}
