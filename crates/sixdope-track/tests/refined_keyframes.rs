//! `Tracker::apply_refined_keyframes`: an object-field round that lands while the tracker has
//! moved on. Its correction must reach the keyframes added since, the previous frame and the
//! motion model, so that the very next frame is tracked in the refined frame, not held at the
//! old poses by them.

use sixdope_geom::{ObjectInCamera, Se3, Vec3, so3};
use sixdope_synth::{SynthConfig, Synthesizer};
use sixdope_track::{FrameInput, TrackError, Tracker, TrackerConfig};

/// Translation (metres) and rotation (radians) between two poses.
fn gap(a: &Se3, b: &Se3) -> (f64, f64) {
    let d = *a * b.inverse();
    ((a.translation - b.translation).norm(), d.angle())
}

#[test]
fn a_late_round_moves_the_newer_keyframes_and_the_next_frame_with_it() {
    let cfg = SynthConfig {
        frames: 40,
        seed: 2,
        speed_deg: 3.0,
        ..Default::default()
    };
    let synth = Synthesizer::new(&cfg).unwrap();
    let camera = synth.camera();
    let frames: Vec<_> = (0..36).map(|i| synth.frame(i)).collect();
    let input = |i: usize| FrameInput {
        index: i,
        rgb: &frames[i].rgb,
        depth: &frames[i].depth,
        mask: Some(&frames[i].mask),
        camera: &camera,
    };
    // Two identical trackers over the first 30 frames.
    let (mut a, mut b) = (
        Tracker::new(TrackerConfig::default()),
        Tracker::new(TrackerConfig::default()),
    );
    let last = 30;
    for i in 0..last {
        a.process(&input(i));
        b.process(&input(i));
    }
    let ids: Vec<usize> = a.keyframes().iter().map(|k| k.id).collect();
    println!("keyframes after {last} frames: {ids:?}");
    assert!(ids.len() >= 4, "too few keyframes to test: {ids:?}");
    // A round that held the first half of the keyframes lands: each of them moved by the same
    // object-frame correction `E` (T'_cam_obj = T_cam_obj E). The field keeps keyframe 0; here
    // it moves too, so that every keyframe is consistent with `b`'s moved by `E`.
    let e = Se3::new(
        so3::exp(
            &Vec3::new(0.2, -0.5, 0.8)
                .normalize()
                .scale(2f64.to_radians()),
        ),
        Vec3::new(0.003, -0.002, 0.002),
    );
    let held: Vec<usize> = ids[..ids.len() / 2].to_vec();
    let newest = *held.last().unwrap();
    let tracked = |t: &Tracker, id: usize| -> Se3 {
        t.keyframes()
            .iter()
            .find(|k| k.id == id)
            .map(|k| k.pose.inverse())
            .unwrap()
    };
    let refined: Vec<(usize, ObjectInCamera)> = held
        .iter()
        .map(|&id| {
            let p = tracked(&a, id);
            (id, ObjectInCamera::from_se3(p * e))
        })
        .collect();
    let before: Vec<(usize, Se3)> = ids.iter().map(|&id| (id, tracked(&a, id))).collect();

    // A non-finite pose is refused and changes nothing.
    let mut bad = refined.clone();
    bad.push((
        newest,
        ObjectInCamera::from_se3(Se3::from_translation(Vec3::new(f64::NAN, 0.0, 0.0))),
    ));
    assert!(matches!(
        a.apply_refined_keyframes(&bad),
        Err(TrackError::BadPose(_))
    ));
    for (id, p) in &before {
        assert_eq!(
            tracked(&a, *id),
            *p,
            "keyframe {id} changed by a refused call"
        );
    }

    let r = a.apply_refined_keyframes(&refined).unwrap();
    assert_eq!(r.applied, held.len());
    let carried: Vec<usize> = r.carried.iter().map(|(id, _)| *id).collect();
    let newer: Vec<usize> = ids.iter().copied().filter(|&id| id > newest).collect();
    assert_eq!(
        carried, newer,
        "every keyframe newer than {newest} is carried"
    );
    for (id, p) in &before {
        let now = tracked(&a, *id);
        let (dt, dr) = gap(&now, &(*p * e));
        assert!(
            dt < 1e-9 && dr < 1e-9,
            "keyframe {id}: {dt} m / {dr} rad off"
        );
        let fixed = a.keyframes().iter().any(|k| k.id == *id && k.fixed);
        assert_eq!(fixed, held.contains(id), "keyframe {id} fixed");
    }
    for (id, p) in &r.carried {
        assert_eq!(*p.se3(), tracked(&a, *id));
    }

    // The frames after it are tracked in the refined frame: tracker `a` gives what `b` gives,
    // moved by `E` (to the digit: the whole state moved rigidly). `E` itself is 4.1 mm / 2 deg
    // here; with the keyframes carried but not the previous frame (a fixed node of the pose
    // graph), frame 30 ended 1.03 mm / 0.42 deg from `b * E` (2026-12-22).
    for i in last..36 {
        let pa = *a.process(&input(i)).pose.se3();
        let pb = *b.process(&input(i)).pose.se3();
        let (dt, dr) = gap(&pa, &(pb * e));
        let (ut, ur) = gap(&pa, &pb);
        println!(
            "frame {i}: {:.2} mm / {:.3} deg from b * E, {:.2} mm / {:.3} deg from b",
            dt * 1e3,
            dr.to_degrees(),
            ut * 1e3,
            ur.to_degrees()
        );
        assert!(
            dt < 0.5e-3 && dr < 0.1f64.to_radians(),
            "frame {i}: {:.2} mm / {:.3} deg from the refined frame",
            dt * 1e3,
            dr.to_degrees()
        );
    }
}
