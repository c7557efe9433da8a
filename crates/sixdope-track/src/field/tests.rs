//! Tests of the object field on a synthetic textured object: a ground-truth 2DGS box rendered
//! from known viewpoints gives RGB, depth and masks with exact poses.

use std::time::Instant;

use rand::{Rng, SeedableRng};
use sixdope_geom::{Image, Mat3, PinholeCamera, Se3, Vec3, so3};
use sixdope_splat::model::{Splat, matrix_to_quat};
use sixdope_splat::{Backend, CpuBackend, RenderCamera, SplatModel};

use super::*;

/// Half extents (metres) of the test box.
const BOX_HALF: [f64; 3] = [0.05, 0.035, 0.025];

/// A 10 x 7 x 5 cm box of surfels with a smooth multi-frequency texture, centred at the origin.
fn gt_box() -> SplatModel {
    let half = BOX_HALF;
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

/// A keyframe of the test box as a sensor would see it: colour and mask rendered from the GT
/// splats, depth of the true box surface (ray cast). The field's depth conventions are thereby
/// tested against the surface, not against a render of the same kind as its own (a depth of
/// `depth / alpha` of the GT splats hid a 1-7 mm bias of the field's depth; see
/// [`FieldConfig::init_scale_factor`]).
fn render_keyframe(gt: &SplatModel, id: usize, pose: &Se3) -> KeyframeInput {
    let mut kf = render_keyframe_exact(gt, id, pose);
    let cam = kf.camera;
    let inv = pose.inverse();
    kf.depth = Image::from_fn(cam.width, cam.height, |x, y| {
        if !kf.mask[(x, y)] {
            return 0.0;
        }
        // Slab test of the ray through the pixel (camera frame, z = 1) against the box.
        let d = cam.ray(x as f64, y as f64);
        let (o, dir) = (inv.translation, inv.rotation * d);
        let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
        for k in 0..3 {
            let (a, b) = (
                (-BOX_HALF[k] - o[k]) / dir[k],
                (BOX_HALF[k] - o[k]) / dir[k],
            );
            t0 = t0.max(a.min(b));
            t1 = t1.min(a.max(b));
        }
        if t0 <= t1 { t0 as f32 } else { 0.0 }
    });
    kf
}

/// A keyframe whose depth is the GT splats' own `depth / alpha`: data the splats explain exactly,
/// for testing the pose solver's convergence.
fn render_keyframe_exact(gt: &SplatModel, id: usize, pose: &Se3) -> KeyframeInput {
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

/// A field holding the test box's eight views, every one but the first at its pose perturbed
/// by 1 cm / 3 deg in random directions (`seed`); and the true poses.
fn perturbed_field(seed: u64) -> (ObjectField, Vec<Se3>) {
    let gt = gt_box();
    let poses = views();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut field = ObjectField::new(FieldConfig::default());
    for (i, p) in poses.iter().enumerate() {
        let mut kf = render_keyframe(&gt, i, p);
        if i > 0 {
            kf.t_cam_obj = perturb(p, 0.01, 3f64.to_radians(), &mut rng);
        }
        field.add_keyframe(kf).unwrap();
    }
    (field, poses)
}

/// The test: the test box's views perturbed by 1 cm / 3 deg, one round. Over eight
/// perturbations (seeds 11-18) the mean keyframe error must fall at least 3.5x in translation
/// and in rotation (4.0x / 4.4x; 3.2x / 3.3x before [`FieldConfig::mad_floor`] was raised), and
/// each perturbation's at least the 3x (3.5x / 3.9x the lowest).
/// One round's outcome depends chaotically on rounding (summing the camera gradient in another
/// order moved seed 11 from 3.0x to 2.3x), so one seed says little. Perturbation seed 13 is the
/// case of [`FieldConfig::register_max_spill_growth`]: a view registered against the first two
/// views' splats slid to 17.8 mm and the round ended at 1.6x / 0.9x without it.
#[test]
fn one_round_reduces_keyframe_pose_error_over_eight_perturbations() {
    let seeds = 11..=18u64;
    let n = seeds.clone().count() as f64;
    let (mut t_after, mut r_after) = (0.0, 0.0);
    for seed in seeds {
        let (mut field, poses) = perturbed_field(seed);
        let before = mean_error(&field.keyframe_poses(), &poses);
        let t0 = Instant::now();
        let report = field.run_round().unwrap();
        let after = mean_error(&report.poses, &poses);
        let (rt, rr) = (before.0 / after.0, before.1 / after.1);
        eprintln!(
            "seed {seed}: {:.2} mm / {:.2} deg -> {:.2} mm / {:.2} deg ({rt:.1}x / {rr:.1}x) in \
             {:.1} s, {} splats, registration failures {:?}, flagged {:?}",
            before.0 * 1e3,
            before.1.to_degrees(),
            after.0 * 1e3,
            after.1.to_degrees(),
            t0.elapsed().as_secs_f64(),
            report.splats,
            report.registration_failures,
            report.flagged
        );
        assert!(rt >= 3.0 && rr >= 3.0, "seed {seed}: {rt:.2}x / {rr:.2}x");
        t_after += after.0 / n;
        r_after += after.1 / n;
    }
    let (rt, rr) = (0.01 / t_after, 3f64.to_radians() / r_after);
    eprintln!(
        "mean over the perturbations: 10.00 mm / 3.00 deg -> {:.2} mm / {:.2} deg \
         ({rt:.2}x / {rr:.2}x)",
        t_after * 1e3,
        r_after.to_degrees()
    );
    assert!(rt >= 3.5 && rr >= 3.5, "{rt:.2}x / {rr:.2}x");
}

/// Views whose tracked poses are exact must come out of a round about as good: registering
/// them against the partial model of the first round moved them by 1-4.6 mm, each passing its
/// error on to the next (2.6 mm mean after the round), before views that already agree with
/// the model kept their pose ([`FieldConfig::register_skip_below`]); the joint phase then still
/// moved them by 0.92 mm / 0.32 deg, 0.15 mm / 0.18 deg since it holds them
/// ([`FieldConfig::hold_agreeing_views`]).
#[test]
fn one_round_keeps_exact_keyframe_poses() {
    let gt = gt_box();
    let poses = views();
    let mut field = ObjectField::new(FieldConfig::default());
    for (i, p) in poses.iter().enumerate() {
        field.add_keyframe(render_keyframe(&gt, i, p)).unwrap();
    }
    field.debug_gt = Some(poses.clone());
    let report = field.run_round().unwrap();
    let after = mean_error(&report.poses, &poses);
    eprintln!(
        "exact poses: mean error after one round {:.2} mm / {:.3} deg; kept at registration {:?}",
        after.0 * 1e3,
        after.1.to_degrees(),
        report.kept_at_registration
    );
    assert!(
        after.0 < 0.5e-3 && after.1 < 0.3f64.to_radians(),
        "exact poses moved to {:.2} mm / {:.3} deg",
        after.0 * 1e3,
        after.1.to_degrees()
    );
}

/// `FieldConfig::opacity_entropy` reaches the joint phase: a round trained with it leaves the
/// splats' opacities nearer 0 or 1 (a lower mean binary entropy) than the same round without it.
#[test]
fn opacity_entropy_saturates_the_opacities() {
    let gt = gt_box();
    let poses = views();
    let run = |w: f64| -> f64 {
        let mut field = ObjectField::new(FieldConfig {
            opacity_entropy: w,
            ..quick()
        });
        for (i, p) in poses.iter().enumerate().take(4) {
            field.add_keyframe(render_keyframe(&gt, i, p)).unwrap();
        }
        field.run_round().unwrap();
        let m = &field.model;
        let h = |o: f64| -o * o.ln() - (1.0 - o) * (1.0 - o).ln();
        (0..m.len()).map(|i| h(m.opacity(i))).sum::<f64>() / m.len() as f64
    };
    let (off, on) = (run(0.0), run(1e-2));
    eprintln!("mean opacity entropy after a round: {off:.4} nats without, {on:.4} with");
    assert!(on < 0.8 * off, "{on} against {off}");
}

/// A cheap configuration for the tests that only need a working round.
fn quick() -> FieldConfig {
    FieldConfig {
        iterations: 60,
        refine_iterations: 6,
        register_iterations: 6,
        ..FieldConfig::default()
    }
}

/// The `pose_adam_*` switches gate every Adam pose step of a round: with them off and the
/// Gauss-Newton alignment off too (`align.iterations` 0), perturbed views come out of a round
/// at their start poses (measured: the largest change 3e-8, in metres or radians); with them on
/// (alignment still off), the round moves them (the largest change 0.028).
#[test]
fn without_adam_pose_steps_or_alignment_a_round_moves_no_pose() {
    let run = |adam: bool| -> f64 {
        let (mut field, _) = perturbed_field(11);
        field.config = FieldConfig {
            pose_adam_register: adam,
            pose_adam_joint: adam,
            pose_adam_refine: adam,
            align: super::align::AlignConfig {
                iterations: 0,
                ..FieldConfig::default().align
            },
            ..quick()
        };
        let start = field.keyframe_poses();
        let report = field.run_round().unwrap();
        start
            .iter()
            .map(|(id, p)| {
                let (_, q) = report.poses.iter().find(|(j, _)| j == id).unwrap();
                let (t, r) = pose_error(q, p);
                t.max(r)
            })
            .fold(0.0, f64::max)
    };
    let (frozen, moved) = (run(false), run(true));
    eprintln!("largest pose change: {frozen:e} without Adam, {moved:e} with");
    // (Rounding only: the held pose passes through the round's pose parametrisation.)
    assert!(frozen < 1e-6, "{frozen:e}");
    assert!(moved > 1e-4, "{moved:e}");
}

/// The "memory bounded by the cap": however much densification asks for, no round
/// leaves more than `max_splats` splats, over rounds that each grow the model from new views.
/// The same rounds with no cap end above it (so the cap is what holds the count).
#[test]
fn rounds_never_exceed_the_splat_cap() {
    let gt = gt_box();
    let poses = views();
    let run = |max_splats: usize| -> Vec<usize> {
        let cfg = FieldConfig {
            max_splats,
            // A density step every 20 of the 60 steps, and every splat's gradient passes:
            // densification clones or splits them all.
            density_every: 20,
            densify_grad: 0.0,
            densify_until: 1.0,
            ..quick()
        };
        let mut field = ObjectField::new(cfg);
        let mut counts = Vec::new();
        for (i, p) in poses.iter().enumerate() {
            field.add_keyframe(render_keyframe(&gt, i, p)).unwrap();
            if i % 3 == 2 {
                let report = field.run_round().unwrap();
                assert_eq!(report.splats, field.model().len());
                counts.push(report.splats);
            }
        }
        counts
    };
    let free = run(usize::MAX);
    let cap = 400;
    let capped = run(cap);
    eprintln!("splats after each round: no cap {free:?}, cap {cap} {capped:?}");
    assert!(
        free.iter().any(|&n| n > cap),
        "the rounds must want more than {cap} splats for the test to mean anything: {free:?}"
    );
    assert!(capped.iter().all(|&n| n <= cap), "{capped:?}");
}

/// `max_register_per_round`: a round registers and trains on at most that many new views;
/// the others are refined against its field (every keyframe gets a pose back) and a later
/// round trains on them.
#[test]
fn a_round_registers_at_most_max_register_per_round_new_views() {
    let gt = gt_box();
    let poses = views();
    let mut field = ObjectField::new(FieldConfig {
        max_register_per_round: 2,
        ..quick()
    });
    for (i, p) in poses.iter().enumerate().take(2) {
        field.add_keyframe(render_keyframe(&gt, i, p)).unwrap();
    }
    field.run_round().unwrap();
    for (i, p) in poses.iter().enumerate().skip(2) {
        field.add_keyframe(render_keyframe(&gt, i, p)).unwrap();
    }
    let r2 = field.run_round().unwrap();
    let new_in = |r: &RoundReport| -> Vec<usize> {
        r.selected.iter().copied().filter(|&id| id >= 2).collect()
    };
    let trained2 = new_in(&r2);
    eprintln!("round 2 trained on {:?}", r2.selected);
    assert!(
        !trained2.is_empty() && trained2.len() <= 2,
        "{:?}",
        r2.selected
    );
    assert_eq!(r2.poses.len(), poses.len(), "every keyframe is refined");
    let r3 = field.run_round().unwrap();
    eprintln!("round 3 trained on {:?}", r3.selected);
    assert!(
        new_in(&r3).iter().any(|id| !trained2.contains(id)),
        "a later round trains on the views left out: {:?}",
        r3.selected
    );
}

#[test]
fn rendered_depth_matches_gt_depth_with_gt_poses() {
    let gt = gt_box();
    let poses = views();
    let cfg = FieldConfig {
        pose_lr_translation: 0.0,
        pose_lr_rotation: 0.0,
        register_iterations: 0,
        ..quick()
    };
    let mut field = ObjectField::new(cfg);
    let kfs: Vec<KeyframeInput> = poses
        .iter()
        .enumerate()
        .step_by(2)
        .map(|(i, p)| render_keyframe(&gt, i, p))
        .collect();
    for kf in &kfs {
        field.add_keyframe(kf.clone()).unwrap();
    }
    let report = field.run_round().unwrap();
    for (id, p) in &report.poses {
        assert_eq!(*p, poses[*id], "poses must stay fixed");
    }
    let depths = field.keyframe_depths().unwrap();
    let mut err = Vec::new();
    for (d, kf) in depths.iter().zip(&kfs) {
        // The render covers the keyframe's crop: its offset in the full image.
        let x0 = (kf.camera.cx - d.camera.cx).round() as usize;
        let y0 = (kf.camera.cy - d.camera.cy).round() as usize;
        let (w, h) = d.depth.size();
        assert_eq!(d.rgb.size(), (w, h));
        for y in 0..h {
            for x in 0..w {
                let (r, g, m) = (
                    d.depth[(x, y)],
                    kf.depth[(x0 + x, y0 + y)],
                    kf.mask[(x0 + x, y0 + y)],
                );
                assert_eq!(d.rgb[(x, y)], kf.rgb[(x0 + x, y0 + y)]);
                if m && g > 0.0 && r > 0.0 {
                    err.push((r - g).abs() as f64);
                }
            }
        }
    }
    let n_mask: usize = kfs.iter().map(|k| k.mask.count()).sum();
    let med = super::selection::median(&err).unwrap();
    eprintln!(
        "GT poses: median |depth - gt| = {:.3} mm over {} px ({:.1} % of the masks covered)",
        med * 1e3,
        err.len(),
        100.0 * err.len() as f64 / n_mask as f64
    );
    // Depth more than 5 mm off is a wrong surface (mostly the far side read through a thin
    // front). Where the median depth lies behind such a front, `surface_depth` gives no depth:
    // before it took the median there, which covered 91.0 % of the masks with 1.77 % of the
    // covered pixels more than 5 mm off; now 88.6 % with 0.85 %.
    let far = err.iter().filter(|e| **e > 0.005).count() as f64 / err.len() as f64;
    eprintln!(
        "{:.2} % of the covered pixels more than 5 mm off",
        100.0 * far
    );
    assert!(med < 0.002, "median depth error {med}");
    assert!(err.len() as f64 > 0.85 * n_mask as f64);
    assert!(
        far < 0.012,
        "{:.2} % of the depth more than 5 mm off",
        100.0 * far
    );

    // The views ring the equator: the poles' anchors are beyond 45 degrees of every keyframe
    // and give no view (they would see the splats' back sides); the others give depth views
    // that see the surface.
    let (lim, px) = (45f64.to_radians(), 0.002);
    let views = field.virtual_depths(1, lim, px).unwrap();
    let anchors = super::selection::icosahedron_anchors(1).len();
    assert!(
        !views.is_empty() && views.len() < anchors,
        "{} of {anchors}",
        views.len()
    );
    for v in &views {
        let seen = v.depth.as_slice().iter().filter(|&&d| d > 0.0).count();
        assert!(seen > 100, "virtual view {} sees {seen} px", v.id);
    }
}

#[test]
fn mad_rejection_flags_a_corrupted_view_and_keeps_its_pose() {
    let gt = gt_box();
    let poses = views();
    let mut field = ObjectField::new(FieldConfig {
        pose_lr_translation: 0.0,
        pose_lr_rotation: 0.0,
        register_iterations: 0,
        ..quick()
    });
    let bad_id = 2;
    let bad_pose = perturb(
        &poses[bad_id],
        0.03,
        15f64.to_radians(),
        &mut rand_chacha::ChaCha8Rng::seed_from_u64(3),
    );
    for (i, p) in poses.iter().enumerate() {
        let mut kf = render_keyframe(&gt, i, p);
        if i == bad_id {
            kf.t_cam_obj = bad_pose;
        }
        field.add_keyframe(kf).unwrap();
    }
    let report = field.run_round().unwrap();
    eprintln!("flagged {:?}", report.flagged);
    assert!(report.flagged.contains(&bad_id), "{:?}", report.flagged);
    assert!(report.flagged.len() <= 2, "{:?}", report.flagged);
    let (_, p) = report.poses.iter().find(|(id, _)| *id == bad_id).unwrap();
    assert_eq!(*p, bad_pose, "an outlier's pose must not be changed");
}

#[test]
fn nan_round_is_dropped_and_the_previous_field_kept() {
    let gt = gt_box();
    let poses = views();
    let mut field = ObjectField::new(quick());
    for (i, p) in poses.iter().enumerate().take(4) {
        field.add_keyframe(render_keyframe(&gt, i, p)).unwrap();
    }
    field.run_round().unwrap();
    let model = field.model().clone();
    let kf_poses = field.keyframe_poses();
    let mut kf = render_keyframe(&gt, 4, &poses[4]);
    kf.t_cam_obj = perturb(
        &poses[4],
        0.01,
        0.05,
        &mut rand_chacha::ChaCha8Rng::seed_from_u64(1),
    );
    field.add_keyframe(kf).unwrap();
    field.inject_nan_at = Some(10);
    let e = field.run_round().unwrap_err();
    assert!(matches!(e, FieldError::Diverged(_)), "{e}");
    assert_eq!(field.model(), &model);
    assert_eq!(field.rounds(), 1);
    assert_eq!(&field.keyframe_poses()[..4], &kf_poses[..]);
    assert_eq!(field.pending_keyframes(), 1);
    // The tracker may still move the keyframe no round refined, but not those the first round
    // did (its message can only be older than that round).
    assert!(!field.set_keyframe_pose(2, poses[2]));
    assert_eq!(field.keyframe_poses()[2], kf_poses[2]);
    assert!(field.set_keyframe_pose(4, poses[4]));
    assert_eq!(field.keyframe_poses()[4], (4, poses[4]));
    assert!(!field.set_keyframe_pose(4, Se3::from_translation(Vec3::new(f64::NAN, 0.0, 0.0))));
    assert!(!field.set_keyframe_pose(9, poses[4]));
}

#[test]
fn keyframe_without_depth_is_skipped() {
    let gt = gt_box();
    let mut kf = render_keyframe(&gt, 0, &views()[0]);
    kf.depth = Image::filled(640, 480, 0.0);
    let mut field = ObjectField::new(quick());
    let e = field.add_keyframe(kf.clone()).unwrap_err();
    assert!(matches!(e, FieldError::NoValidDepth { id: 0, .. }), "{e}");
    assert_eq!(field.num_keyframes(), 0);
    kf.depth = Image::filled(640, 480, f32::NAN);
    assert!(field.add_keyframe(kf.clone()).is_err());
    kf.mask = Image::filled(10, 10, true);
    assert!(matches!(
        field.add_keyframe(kf).unwrap_err(),
        FieldError::BadKeyframe { .. }
    ));
}

#[test]
fn jump_test_measures_the_object_not_the_lever_arm() {
    // A keyframe 0.65 m away whose refined pose turns the object 9 deg about its centre (a spin
    // the tracker missed): the camera sees the object stay where it was, and the default jump
    // limit (50 mm) must let the correction through, though `T_new * T_old^-1` translates by
    // about 100 mm.
    let centre = Vec3::new(0.01, -0.02, 0.03);
    let old = look_at(0.4, 0.3, 0.65) * Se3::new(Mat3::identity(), -centre);
    let turn = Se3::new(
        so3::exp(&Vec3::new(0.2, 0.9, -0.3).normalize().scale(0.157)),
        Vec3::zeros(),
    );
    let about_centre =
        |t: &Se3| Se3::new(Mat3::identity(), centre) * *t * Se3::new(Mat3::identity(), -centre);
    let new = old * about_centre(&turn);
    let cfg = FieldConfig::default();
    let lever = (new * old.inverse()).translation.norm();
    assert!(lever > cfg.max_pose_change_translation, "lever arm {lever}");
    let shift = round::centre_shift(&new, &old, &centre);
    assert!(shift < 1e-9, "turn about the centre moved it {shift} m");
    // A slide of the object by 6 cm in the camera is a jump; by 2 cm it is not.
    for (d, jump) in [(0.06, true), (0.02, false)] {
        let slid = Se3::new(Mat3::identity(), Vec3::new(d, 0.0, 0.0)) * old;
        let shift = round::centre_shift(&slid, &old, &centre);
        assert!((shift - d).abs() < 1e-12, "{shift} vs {d}");
        assert_eq!(shift > cfg.max_pose_change_translation, jump);
    }
}

#[test]
fn opacity_percentile_pruning_as_specified() {
    let mk = |opac: &[f64]| {
        let mut m = SplatModel::new();
        for (i, &o) in opac.iter().enumerate() {
            m.push(Splat {
                mean: [i as f64 * 0.001, 0.0, 0.5],
                quat: [1.0, 0.0, 0.0, 0.0],
                scales: [0.002, 0.002],
                opacity: o,
                color: [0.5; 3],
            });
        }
        m
    };
    let cfg = FieldConfig::default();
    assert!(
        cfg.prune_tau < 0.9995,
        "the opaque splats below are above tau"
    );
    // 97 faint + 3 opaque: p95 is faint, so each step removes the faintest 5 %.
    let mut opac: Vec<f64> = (0..97).map(|i| 0.1 + 0.004 * i as f64).collect();
    opac.extend([0.9995, 0.9996, 0.9997]);
    let mut m = mk(&opac);
    let mut sizes = vec![m.len()];
    for _ in 0..100 {
        round::prune(&mut m, &cfg).unwrap();
        sizes.push(m.len());
        if sizes[sizes.len() - 1] == sizes[sizes.len() - 2] {
            break;
        }
    }
    assert_eq!(&sizes[..3], &[100, 95, 91]);
    let p95 = sixdope_splat::density::opacity_percentile(&m, 0.95).unwrap();
    assert!(
        p95 > cfg.prune_tau,
        "stops once the 95th percentile exceeds tau: {p95}"
    );
    let n = m.len();
    assert!(3.0 / n as f64 > 0.05 && n < 70, "{sizes:?}");
    for o in [0.9995, 0.9996, 0.9997] {
        assert!((0..m.len()).any(|i| (m.opacity(i) - o).abs() < 1e-9));
    }
    // Survivors are the most opaque ones: the faint ones left are the top of the faint range.
    let faint_left = n - 3;
    let min_left = (0..m.len()).map(|i| m.opacity(i)).fold(1.0, f64::min);
    let expected_min = 0.1 + 0.004 * (97 - faint_left) as f64;
    assert!(
        (min_left - expected_min).abs() < 1e-9,
        "{min_left} {expected_min}"
    );
    // Already above tau: nothing is pruned.
    let mut m2 = mk(&[0.1, 0.2, 0.9995, 0.9995, 0.9995]);
    round::prune(&mut m2, &cfg).unwrap();
    assert_eq!(m2.len(), 5);
    // Vanilla pruning: absolute threshold, all at once.
    let vcfg = FieldConfig {
        vanilla_pruning: true,
        vanilla_threshold: 0.25,
        ..cfg
    };
    let mut m3 = mk(&opac);
    round::prune(&mut m3, &vcfg).unwrap();
    let expected = opac.iter().filter(|&&o| o >= 0.25).count();
    assert_eq!(m3.len(), expected);
}

/// A worker whose rounds start on their own: every `n` keyframes, once it holds `min`
/// (`round_every` 600 s, so never by time in a test), with `threads` field threads at normal
/// priority (idle priority could starve beside parallel tests).
fn automatic_worker(n: usize, min: usize, threads: usize) -> FieldWorker {
    FieldWorker::spawn(
        quick(),
        WorkerConfig {
            round_every_keyframes: n,
            round_every: std::time::Duration::from_secs(600),
            min_keyframes: min,
            manual: false,
            threads,
            low_priority: false,
            duty: 1.0,
        },
    )
}

/// The refined poses of the first round `w` reports within a minute (empty if none did).
fn poses_within_a_minute(w: &FieldWorker) -> Vec<(usize, Se3)> {
    let t0 = Instant::now();
    let mut got = Vec::new();
    while got.is_empty() && t0.elapsed().as_secs() < 60 {
        std::thread::sleep(std::time::Duration::from_millis(50));
        got = w.poll_poses();
    }
    got
}

#[test]
fn worker_runs_rounds_and_returns_poses_without_blocking() {
    let gt = gt_box();
    let poses = views();
    let w = FieldWorker::spawn(
        quick(),
        WorkerConfig {
            manual: true,
            // Priority is not under test; idle priority could starve beside parallel tests.
            low_priority: false,
            ..WorkerConfig::default()
        },
    );
    for (i, p) in poses.iter().enumerate().take(3) {
        w.add_keyframe(render_keyframe(&gt, i, p)).unwrap();
    }
    assert!(w.poll_poses().is_empty());
    let report = w.run_round_now().unwrap();
    assert_eq!(report.poses.len(), 3);
    assert_eq!(w.poll_poses().len(), 3);
    assert!(!w.snapshot().is_empty());
    // The snapshot carries the round's light, and the worker renders with it as the field does.
    assert_eq!(w.light(), report.light);
    let r = w.render(&camera(), &poses[0], None).unwrap();
    assert!(r.alpha.as_slice().iter().any(|&a| a > 0.5));
    let field = w.finish(false).unwrap();
    assert_eq!(field.rounds(), 1);
    assert_eq!(*field.light(), report.light);
    let own = field.render(&camera(), &poses[0], None).unwrap();
    assert_eq!(own.color.as_slice(), r.color.as_slice());
    assert_eq!(field.export_ply().len(), field.model().len());
    // Automatic rounds every N keyframes.
    let w = automatic_worker(3, 3, 2);
    for (i, p) in poses.iter().enumerate().take(3) {
        w.add_keyframe(render_keyframe(&gt, i, p)).unwrap();
    }
    assert_eq!(poses_within_a_minute(&w).len(), 3);
}

/// The first round starts as soon as the field holds `min_keyframes`, without waiting for
/// `round_every` or `round_every_keyframes` (it waited for either before: 600 s here).
#[test]
fn worker_starts_the_first_round_at_min_keyframes() {
    let gt = gt_box();
    let poses = views();
    let w = automatic_worker(100, 3, 1);
    for (i, p) in poses.iter().enumerate().take(3) {
        w.add_keyframe(render_keyframe(&gt, i, p)).unwrap();
    }
    assert_eq!(poses_within_a_minute(&w).len(), 3);
}

/// Keyframes that queue up while a round runs go into the next round together, and once the
/// worker is told to finish it starts no more rounds: the queue goes to the final round. (The
/// worker used to take one queued command per loop and, with a round due after every keyframe,
/// start a round, cut short at once, for each keyframe left at the end: 4 rounds here.)
#[test]
fn worker_starts_no_round_per_queued_keyframe_when_finishing() {
    let gt = gt_box();
    let poses = views();
    let w = automatic_worker(1, 1, 1);
    let kfs: Vec<KeyframeInput> = poses
        .iter()
        .enumerate()
        .take(4)
        .map(|(i, p)| render_keyframe(&gt, i, p))
        .collect();
    for kf in kfs {
        w.add_keyframe(kf).unwrap();
    }
    let field = w.finish(false).unwrap();
    assert_eq!(field.num_keyframes(), 4);
    assert!(field.rounds() <= 1, "{} rounds", field.rounds());
}

/// With `SIXDOPE_DATA` set: 8 keyframes of mustard0 with FoundationPose poses perturbed by
/// 1 cm / 3 deg (all but the first), one round; prints time and pose-error reduction.
#[test]
fn mustard0_one_round() {
    let Ok(root) = std::env::var("SIXDOPE_DATA") else {
        eprintln!("skipped: SIXDOPE_DATA is not set");
        return;
    };
    let dir = std::path::Path::new(&root).join("mustard0");
    let opts = sixdope_io::sequence::OpenOptions {
        poses_dir: Some(dir.join("poses_foundationpose")),
        ..Default::default()
    };
    let seq = sixdope_io::sequence::open_sequence(&dir, &opts).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let mut field = ObjectField::new(FieldConfig::default());
    let mut gt = std::collections::HashMap::new();
    for (n, i) in (0..seq.len()).step_by(seq.len() / 8).take(8).enumerate() {
        let f = seq.frame(i).unwrap();
        let pose = *f.gt_pose.unwrap().se3();
        gt.insert(i, pose);
        let t = if n == 0 {
            pose
        } else {
            perturb(&pose, 0.01, 3f64.to_radians(), &mut rng)
        };
        let kf = KeyframeInput {
            id: i,
            rgb: f.rgb,
            depth: f.depth,
            mask: f.mask.unwrap(),
            camera: f.camera,
            t_cam_obj: t,
        };
        if let Err(e) = field.add_keyframe(kf) {
            eprintln!("keyframe {i} skipped: {e}");
        }
    }
    let err = |poses: &[(usize, Se3)]| {
        let v: Vec<(f64, f64)> = poses
            .iter()
            .skip(1)
            .map(|(id, p)| pose_error(p, &gt[id]))
            .collect();
        let n = v.len() as f64;
        (
            v.iter().map(|e| e.0).sum::<f64>() / n,
            v.iter().map(|e| e.1).sum::<f64>() / n,
        )
    };
    let before = err(&field.keyframe_poses());
    let t0 = Instant::now();
    let report = field.run_round().unwrap();
    let secs = t0.elapsed().as_secs_f64();
    let after = err(&report.poses);
    for (id, p) in &report.poses {
        let e = pose_error(p, &gt[id]);
        eprintln!(
            "  frame {id}: {:.2} mm {:.2} deg",
            e.0 * 1e3,
            e.1.to_degrees()
        );
    }
    eprintln!(
        "mustard0: mean error {:.2} mm / {:.2} deg -> {:.2} mm / {:.2} deg ({:.1}x / {:.1}x) \
         in {secs:.2} s, {} splats, selected {:?}, flagged {:?}, warnings {:?}",
        before.0 * 1e3,
        before.1.to_degrees(),
        after.0 * 1e3,
        after.1.to_degrees(),
        before.0 / after.0,
        before.1 / after.1,
        report.splats,
        report.selected,
        report.flagged,
        report.warnings
    );
    assert!(after.0 < before.0, "{before:?} -> {after:?}");
}

/// Gauss-Newton alignment of each prepared keyframe against `gt` from its true pose perturbed by
/// 2 mm / 1 deg (perturbation seed `seed`, the views in order): the mean (translation, rotation)
/// error of the starts and of the results.
fn mean_alignment_error(
    gt: &SplatModel,
    keyframes: &[super::Keyframe],
    poses: &[Se3],
    ac: &super::align::AlignConfig,
    seed: u64,
) -> ((f64, f64), (f64, f64)) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let n = poses.len() as f64;
    let (mut before, mut after) = ((0.0, 0.0), (0.0, 0.0));
    for (k, p) in keyframes.iter().zip(poses) {
        let start = perturb(p, 0.002, 1f64.to_radians(), &mut rng);
        let (est, _) = super::align::align_pose(gt, &Default::default(), k, &start, ac).unwrap();
        let (e0, e1) = (pose_error(&start, p), pose_error(&est, p));
        before = (before.0 + e0.0 / n, before.1 + e0.1 / n);
        after = (after.0 + e1.0 / n, after.1 + e1.1 / n);
    }
    (before, after)
}

/// The test views of `gt`, rendered by `make` and prepared as the field would.
fn prepared_views(
    gt: &SplatModel,
    poses: &[Se3],
    make: fn(&SplatModel, usize, &Se3) -> KeyframeInput,
    cfg: &FieldConfig,
) -> Vec<super::Keyframe> {
    poses
        .iter()
        .enumerate()
        .map(|(i, p)| super::init::prepare_keyframe(make(gt, i, p), cfg).unwrap())
        .collect()
}

/// Gauss-Newton alignment against the ground-truth splats recovers perturbed poses (the
/// optimizer's accuracy, independent of the field's quality), with all terms and depth alone.
#[test]
fn gauss_newton_alignment_against_gt_splats_recovers_the_pose() {
    let gt = gt_box();
    let poses = views();
    let cfg = FieldConfig::default();
    let base = cfg.align;
    for (name, ac) in [
        ("rgb-d + silhouette", base),
        (
            "depth only",
            super::align::AlignConfig {
                sigma_color: 0.0,
                sigma_alpha: 0.0,
                ..base
            },
        ),
    ] {
        let t0 = Instant::now();
        let keyframes = prepared_views(&gt, &poses, render_keyframe_exact, &cfg);
        let (before, after) = mean_alignment_error(&gt, &keyframes, &poses, &ac, 21);
        eprintln!(
            "{name} against the GT splats: {:.2} mm / {:.2} deg -> {:.3} mm / {:.3} deg in {:.2} s",
            before.0 * 1e3,
            before.1.to_degrees(),
            after.0 * 1e3,
            after.1.to_degrees(),
            t0.elapsed().as_secs_f64()
        );
        assert!(
            after.0 < 3e-4 && after.1 < 0.3f64.to_radians(),
            "{name}: {after:?}"
        );
    }
}

/// Depth-only Gauss-Newton against the GT splats, the views' depth being the box's true surface
/// (not the splats' own render): the splats' blended `depth / alpha` departs from the box where
/// surfels of two faces overlap at its edges, their median depth much less, so with
/// [`super::align::AlignConfig::median_depth`] the alignment lands closer to the true poses
/// (measured: 2.00 mm / 1.00 deg -> 1.02 mm / 0.68 deg from `depth / alpha`, 0.49 mm / 0.27
/// deg from the median depth).
#[test]
fn median_depth_alignment_follows_the_true_surface_closer_than_blended_depth() {
    let gt = gt_box();
    let poses = views();
    let cfg = FieldConfig::default();
    let blended = super::align::AlignConfig {
        sigma_color: 0.0,
        sigma_alpha: 0.0,
        ..cfg.align
    };
    let median = super::align::AlignConfig {
        median_depth: true,
        ..blended
    };
    let keyframes = prepared_views(&gt, &poses, render_keyframe, &cfg);
    let mut errors = Vec::new();
    for ac in [blended, median] {
        let (_, after) = mean_alignment_error(&gt, &keyframes, &poses, &ac, 21);
        eprintln!(
            "median depth {}: 2.00 mm / 1.00 deg -> {:.3} mm / {:.3} deg",
            ac.median_depth,
            after.0 * 1e3,
            after.1.to_degrees()
        );
        errors.push(after);
    }
    let (b, m) = (errors[0], errors[1]);
    assert!(m.0 < 7e-4 && m.1 < 0.4f64.to_radians(), "median: {m:?}");
    assert!(
        m.0 < 0.7 * b.0 && m.1 < 0.7 * b.1,
        "median {m:?}, blended {b:?}"
    );
}

/// Colour alignment under shading the splats do not model: the observed colour of each view is
/// the GT splats' colour times a Lambert + ambient shade of the rendered normal under a light
/// fixed to the camera (0.4 + 0.7 cos, as `sixdope synth` renders), so each face's brightness
/// changes with the viewpoint. With the depth term switched off (and no silhouette), the local
/// gain of the colour residual lands well closer than raw colours (measured: raw 2.41 mm /
/// 0.63 deg, with a gain radius of 4 px 1.33 mm / 0.26 deg; raw colours on unshaded views
/// 0.49 mm / 0.12 deg, for reference; a radius of 12 px gives 0.54 mm / 0.15 deg here, but
/// 4 px did better on the synthetic tomato-soup can, see the align module).
#[test]
fn colour_alignment_with_local_gain_ignores_view_dependent_shading() {
    let gt = gt_box();
    let cfg = FieldConfig::default();
    let light = Vec3::new(-0.35, -0.75, -0.56).normalize();
    let colour_only = super::align::AlignConfig {
        sigma_depth: 1e3,
        sigma_alpha: 0.0,
        ..cfg.align
    };
    // The keyframes as rendered and shaded, each prepared once for every configuration.
    let (mut plain, mut shaded) = (Vec::new(), Vec::new());
    for (i, p) in views().iter().enumerate() {
        let kf = render_keyframe_exact(&gt, i, p);
        let out = CpuBackend
            .forward(&gt, &RenderCamera::new(kf.camera, *p).unwrap())
            .unwrap()
            .output;
        let mut lit = kf.clone();
        lit.rgb = Image::from_fn(kf.camera.width, kf.camera.height, |x, y| {
            let c = kf.rgb[(x, y)];
            if !kf.mask[(x, y)] {
                return c;
            }
            let n = Vec3::from(out.normal[(x, y)]);
            let shade = 0.4 + 0.7 * (n.dot(&light) / n.norm().max(1e-9)).max(0.0);
            c.map(|v| (v as f64 * shade).round().clamp(0.0, 255.0) as u8)
        });
        plain.push(super::init::prepare_keyframe(kf, &cfg).unwrap());
        shaded.push(super::init::prepare_keyframe(lit, &cfg).unwrap());
    }
    let mut errors = Vec::new();
    for (is_shaded, gain_radius) in [(false, 0), (true, 0), (true, 4)] {
        let ac = super::align::AlignConfig {
            gain_radius,
            ..colour_only
        };
        let keyframes = if is_shaded { &shaded } else { &plain };
        let (_, (t, r)) = mean_alignment_error(&gt, keyframes, &views(), &ac, 5);
        eprintln!(
            "colour only, shaded {is_shaded}, gain radius {gain_radius}: {:.3} mm / {:.3} deg",
            t * 1e3,
            r.to_degrees()
        );
        errors.push((t, r));
    }
    let (plain, raw, gained) = (errors[0], errors[1], errors[2]);
    assert!(
        gained.0 < 0.7 * raw.0 && gained.1 < 0.7 * raw.1,
        "unshaded {plain:?}; shaded: raw {raw:?}, with gain {gained:?}"
    );
}

/// The registration gate's agreement measure against the ground-truth splats: at the exact
/// pose the render neither misses the depth nor spills out of the mask. Slid 1 cm along one of
/// the box's axes, the faces parallel to it stay in their planes, so the point-to-plane median
/// can stay small (what let the depth test alone keep wrong poses); the spill then shows the
/// shift, so every slide fails one of the gate's two tests.
#[test]
fn agreement_sees_a_pose_slid_along_the_surface() {
    let gt = gt_box();
    let cfg = FieldConfig::default();
    let mut only_spill = 0;
    for (i, p) in views().iter().enumerate() {
        let k = super::init::prepare_keyframe(render_keyframe_exact(&gt, i, p), &cfg).unwrap();
        let at = |pose: &Se3| {
            super::align::agreement(
                &gt,
                &Default::default(),
                &k,
                pose,
                cfg.align.max_depth_gap,
                50,
            )
            .unwrap()
            .unwrap()
        };
        let exact = at(p);
        assert!(
            exact.median_residual < 5e-4 && exact.spill < 0.005,
            "view {i}: {exact:?}"
        );
        for axis in 0..3 {
            // T_cam_obj moved by 1 cm along the object's axis: t += R e_axis * 1 cm.
            let shift = p.rotation * Vec3::ith(axis, 0.01);
            let slid = at(&Se3::new(p.rotation, p.translation + shift));
            eprintln!("view {i} axis {axis}: exact {exact:?}; slid 1 cm {slid:?}");
            let depth_sees = slid.median_residual >= cfg.register_skip_below;
            let spill_sees = slid.spill > cfg.register_skip_max_spill;
            assert!(depth_sees || spill_sees, "view {i} axis {axis}: {slid:?}");
            if !depth_sees {
                only_spill += 1;
            }
        }
    }
    eprintln!("{only_spill} of 24 slides pass the depth test and fail the spill test");
    assert!(only_spill >= 8, "{only_spill}");
}

enum Tol {
    Relative(f64),
    Cosine(f64),
}

/// The Gauss-Newton gradient `J^T W r` of the depth and colour terms against central
/// differences of the summed robust cost.
#[test]
fn align_gradient_matches_finite_differences() {
    let gt = gt_box();
    let p = views()[3];
    let cfg = FieldConfig::default();
    let k = super::init::prepare_keyframe(render_keyframe(&gt, 3, &p), &cfg).unwrap();
    let start = perturb(
        &p,
        0.002,
        f64::to_radians(1.0),
        &mut rand_chacha::ChaCha8Rng::seed_from_u64(2),
    );
    let base = super::align::AlignConfig {
        miss_cost: 0.0,
        ..Default::default()
    };
    for (name, ac, tol) in [
        (
            "depth",
            super::align::AlignConfig {
                sigma_color: 0.0,
                sigma_alpha: 0.0,
                ..base
            },
            Tol::Cosine(0.8),
        ),
        (
            "color",
            super::align::AlignConfig {
                sigma_depth: 1e6,
                sigma_alpha: 0.0,
                ..base
            },
            Tol::Relative(0.15),
        ),
    ] {
        let (g, _) = super::align::debug_gradient(&gt, &k, &start, &ac);
        let mut num = [0.0; 6];
        for i in 0..6 {
            let eps = if i < 3 { 1e-4 } else { 3e-4 };
            let mut xi = sixdope_geom::Vec6::zeros();
            xi[i] = eps;
            let cp = super::align::debug_gradient(&gt, &k, &(Se3::exp(&xi) * start), &ac).1;
            let cm = super::align::debug_gradient(&gt, &k, &(Se3::exp(&-xi) * start), &ac).1;
            num[i] = (cp - cm) / (2.0 * eps);
        }
        let num = sixdope_geom::Vec6::from_column_slice(&num);
        let rel = (g - num).norm() / num.norm();
        let cos = g.dot(&num) / (g.norm() * num.norm());
        eprintln!(
            "{name}: analytic {:?}\n       numeric {:?}\n       relative error {rel:.3}, cosine {cos:.3}",
            g.as_slice(),
            num.as_slice()
        );
        // Depth: point-to-plane is exact on planes only; at the box's edges and silhouette,
        // pixels change partners or enter / leave the match, which the numeric derivative of
        // the summed cost sees and Gauss-Newton does not: check the direction there.
        match tol {
            Tol::Relative(t) => assert!(rel < t, "{name}: relative error {rel}"),
            Tol::Cosine(c) => assert!(cos > c, "{name}: cosine {cos}"),
        }
    }
}

#[test]
fn final_round_out_of_time_keeps_the_unregistered_poses() {
    let gt = gt_box();
    let poses = views();
    let mut field = ObjectField::new(FieldConfig {
        final_budget: std::time::Duration::ZERO,
        ..quick()
    });
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut given = Vec::new();
    for (i, p) in poses.iter().enumerate().take(5) {
        let mut kf = render_keyframe(&gt, i, p);
        if i > 0 {
            kf.t_cam_obj = perturb(p, 0.005, 0.03, &mut rng);
        }
        given.push(kf.t_cam_obj);
        field.add_keyframe(kf).unwrap();
    }
    let t0 = Instant::now();
    let report = field.run_final_round().unwrap();
    let secs = t0.elapsed().as_secs_f64();
    eprintln!(
        "zero-budget final round: {secs:.2} s, warnings {:?}",
        report.warnings
    );
    assert!(
        report.warnings.iter().any(|w| w.contains("out of time")),
        "{:?}",
        report.warnings
    );
    // Nothing was registered or refined: every keyframe keeps the pose it came with.
    for ((_, kept), given) in field.keyframe_poses().iter().zip(&given) {
        let (dt, da) = pose_error(kept, given);
        // (acos near 1 resolves ~1e-8 rad.)
        assert!(dt < 1e-12 && da < 1e-6, "pose moved {dt} m / {da} rad");
    }
    assert!(!field.model().is_empty());
    assert_eq!(field.rounds(), 1);
}

#[test]
fn surface_depth_keeps_the_front_surface_or_none_where_a_thin_front_shows_what_is_behind() {
    use sixdope_splat::RenderOutput;
    // Pixel 0: one opaque-ish surface (expected = median = 0.50 m). Pixel 1: a front splat at
    // 0.50 m of opacity 0.6 over a back one at 0.56 m: the expected depth blends them to
    // 0.524 m, the median is the front. Pixel 2: too transparent to be a surface. Pixel 3: a
    // front of opacity 0.4 at 0.50 m over an opaque back at 0.56 m: the median is the back, seen
    // through a front too thin to reach 0.5, and neither depth is the first surface.
    let (w, h) = (4, 1);
    let mut r = RenderOutput::zeros(w, h);
    let (a0, z0) = (0.99, 0.50);
    r.alpha[(0, 0)] = a0;
    r.depth[(0, 0)] = a0 * z0;
    r.median_depth[(0, 0)] = z0;
    let (wf, wb) = (0.6, 0.4 * 0.99);
    r.alpha[(1, 0)] = wf + wb;
    r.depth[(1, 0)] = wf * 0.50 + wb * 0.56;
    r.median_depth[(1, 0)] = 0.50;
    r.alpha[(2, 0)] = 0.3;
    r.depth[(2, 0)] = 0.3 * 0.5;
    r.median_depth[(2, 0)] = 0.5;
    let (wf, wb) = (0.4, 0.6 * 0.99);
    r.alpha[(3, 0)] = wf + wb;
    r.depth[(3, 0)] = wf * 0.50 + wb * 0.56;
    r.median_depth[(3, 0)] = 0.56;
    let d = surface_depth(&r, 0.5);
    assert!((d[(0, 0)] - 0.50).abs() < 1e-6);
    let blended = r.depth[(1, 0)] / r.alpha[(1, 0)];
    assert!(
        blended > 0.52,
        "the expected depth is pulled back: {blended}"
    );
    assert!((d[(1, 0)] - 0.50).abs() < 1e-6, "front kept: {}", d[(1, 0)]);
    assert_eq!(d[(2, 0)], 0.0);
    assert_eq!(
        d[(3, 0)],
        0.0,
        "no surface where the median lies behind a thin front"
    );
    // Within the agreement the smooth expected depth is kept.
    r.depth[(0, 0)] = a0 * (z0 + 0.002);
    assert!((surface_depth(&r, 0.5)[(0, 0)] - 0.502).abs() < 1e-6);
}

#[test]
fn a_set_stop_flag_ends_an_ordinary_round_early_but_not_the_final_one() {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    let gt = gt_box();
    let poses = views();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let mut field = ObjectField::new(quick());
    let stop = Arc::new(AtomicBool::new(false));
    field.set_stop_flag(Arc::clone(&stop));
    let mut given = Vec::new();
    for (i, p) in poses.iter().enumerate().take(4) {
        let mut kf = render_keyframe(&gt, i, p);
        if i > 0 {
            kf.t_cam_obj = perturb(p, 0.01, 3f64.to_radians(), &mut rng);
        }
        given.push(kf.t_cam_obj);
        field.add_keyframe(kf).unwrap();
    }
    stop.store(true, Ordering::Relaxed);
    let report = field.run_round().unwrap();
    // Nothing was registered or trained: every view but frame 0 stays out and keeps its pose.
    assert!(
        report.warnings.iter().any(|w| w.contains("out of time")),
        "{:?}",
        report.warnings
    );
    let moved = |p: &Se3, q: &Se3| {
        (p.translation - q.translation).norm() + (p.rotation - q.rotation).norm() > 1e-12
    };
    for (id, p) in &report.poses {
        assert!(!moved(p, &given[*id]), "keyframe {id} moved");
    }
    // The final round ignores the flag: it trains and refines.
    for (i, p) in poses.iter().enumerate().skip(4).take(2) {
        field.add_keyframe(render_keyframe(&gt, i, p)).unwrap();
    }
    let last = field.run_final_round().unwrap();
    assert!(
        !last.warnings.iter().any(|w| w.contains("out of time")),
        "{:?}",
        last.warnings
    );
    assert!(
        last.poses
            .iter()
            .any(|(id, p)| *id > 0 && *id < 4 && moved(p, &given[*id]))
    );
}

/// Exact poses on sensor-like data: eight keyframes of the synthetic cereal box sequence of the
/// benchmark suite (`sixdope synth --model builtin:box --seed 1 --speed 3 --occluders 1`,
/// RealSense-like noise, one every 15 frames of the first 120) at their ground-truth poses, one
/// round. They end 0.70 mm / 0.31 deg off on average (mean camera-z error -0.46 mm). Without
/// [`FieldConfig::hold_agreeing_views`] it was 1.65 mm / 0.25 deg, nearly every view moved
/// towards its camera (-1.0 mm), more than the tracker's 1.6 mm error on that sequence: pose
/// steps while the splats are still being fitted drift poses that were right, and the splats
/// follow (on the same frames read from a written sequence, 0 / 100 / 300 / 600 joint steps
/// gave 0.72 / 1.28 / 1.73 / 2.00 mm). The test fails without the hold.
///
/// It also bounds how far the model's surface lies inside the true one. The median signed
/// distance of the opaque splat centres to the box was -1.00 mm without the camera light
/// ([`FieldConfig::lr_light`] 0; -0.99 mm on 2026-12-20, the views 0.73 mm / 0.29 deg from the
/// truth) and is -1.32 mm with it (0.69 mm / 0.21 deg): the fit deflates the model, which pulls
/// every view toward its camera. With no photometric term it was -0.34 mm; with SSIM alone
/// -1.69 mm and without the distortion term -1.60 mm, both of which fail the bound. It also
/// checks that the light learnt in the round is the synthesizer's.
#[test]
fn exact_poses_on_sensor_like_data_stay_within_the_floor() {
    let cfg = sixdope_synth::SynthConfig {
        frames: 120,
        seed: 1,
        speed_deg: 3.0,
        occluders: 1,
        ..Default::default()
    };
    let synth = sixdope_synth::Synthesizer::new(&cfg).unwrap();
    let camera = synth.camera();
    let mut field = ObjectField::new(FieldConfig::default());
    let mut gt = Vec::new();
    for i in (0..120).step_by(15) {
        let f = synth.frame(i);
        let pose = *f.pose.se3();
        gt.push(pose);
        let kf = KeyframeInput {
            id: gt.len() - 1,
            rgb: f.rgb,
            depth: f.depth,
            mask: f.mask,
            camera,
            t_cam_obj: pose,
        };
        field.add_keyframe(kf).unwrap();
    }
    let report = field.run_round().unwrap();
    // The light learnt with the splats is the synthesizer's (a light fixed to the camera,
    // ambient 0.4, diffuse 0.7: w = 1.75 times its direction).
    let light = sixdope_synth::Light::default();
    let d = light.direction.map(f64::from);
    let w_true = Vec3::new(d[0], d[1], d[2]) * f64::from(light.diffuse / light.ambient);
    let w = field.light().w;
    let angle = w.angle(&w_true).to_degrees();
    eprintln!(
        "light after one round: w = {:.3?} ({:.1} deg from the synthesizer's, |w| {:.2}          against {:.2})",
        w.as_slice(),
        angle,
        w.norm(),
        w_true.norm()
    );
    assert!(
        angle < 15.0 && (w.norm() / w_true.norm() - 1.0).abs() < 0.35,
        "light {w:?} against {w_true:?}"
    );
    let (t, r) = mean_error(&report.poses, &gt);
    let z: f64 = report
        .poses
        .iter()
        .filter(|(id, _)| *id != 0)
        .map(|(id, p)| (p.translation - gt[*id].translation).z)
        .sum::<f64>()
        / (gt.len() - 1) as f64;
    eprintln!(
        "exact poses, sensor-like data: {:.2} mm / {:.3} deg after one round, mean camera-z \
         error {:.2} mm, flagged {:?}",
        t * 1e3,
        r.to_degrees(),
        z * 1e3,
        report.flagged
    );
    assert!(
        t < 1.2e-3 && r < 0.45f64.to_radians(),
        "{:.2} mm / {:.3} deg",
        t * 1e3,
        r.to_degrees()
    );
    // Signed distance (outside positive) of the splat centres to the box, which is its mesh's
    // bounding box in the object frame.
    let (lo, hi) = synth.model_mesh().bounds().unwrap();
    let (centre, half) = ((lo + hi) / 2.0, (hi - lo) / 2.0);
    let mut sdf: Vec<f64> = field
        .model
        .means
        .iter()
        .zip(&field.model.opacity_logits)
        .filter(|(_, o)| **o > 0.0)
        .map(|(m, _)| {
            let q = (Vec3::from(*m) - centre).abs() - half;
            q.sup(&Vec3::zeros()).norm() + q.max().min(0.0)
        })
        .collect();
    sdf.sort_by(f64::total_cmp);
    let median = sdf[sdf.len() / 2];
    eprintln!(
        "median signed distance of {} opaque splat centres to the box: {:.2} mm",
        sdf.len(),
        median * 1e3
    );
    assert!(median > -1.5e-3, "{:.2} mm", median * 1e3);
}
