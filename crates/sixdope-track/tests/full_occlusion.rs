//! Issue 8's recovery case: a synthetic sequence in which a hand hides the object completely for
//! 20 frames. Those frames must be reported lost, and within 5 frames of the object's return the
//! tracker must have re-localized it against the keyframe pool with a pose error under 1 cm.

use sixdope_geom::{Se3, Vec3};
use sixdope_synth::{SynthConfig, Synthesizer};
use sixdope_track::{FrameInput, TrackStatus, Tracker, TrackerConfig};

/// Mean distance (metres) between model points moved by the tracked pose and by the ground truth,
/// after mapping the tracker's object frame (fixed by frame 0) to the model frame.
fn add_error(tracked: &Se3, gt: &Se3, t_model_trk: &Se3, points: &[Vec3]) -> f64 {
    let est = *tracked * t_model_trk.inverse();
    points
        .iter()
        .map(|p| (est.transform_point(p) - gt.transform_point(p)).norm())
        .sum::<f64>()
        / points.len() as f64
}

/// Tracks synthetic frame `f` as frame `index`, with its own mask.
fn track_frame(
    tracker: &mut Tracker,
    index: usize,
    f: &sixdope_synth::SynthFrame,
    camera: &sixdope_geom::PinholeCamera,
) -> sixdope_track::TrackResult {
    tracker.process(&FrameInput {
        index,
        rgb: &f.rgb,
        depth: &f.depth,
        mask: Some(&f.mask),
        camera,
    })
}

#[test]
fn fully_occluded_frames_are_lost_and_the_pose_recovers_within_five_frames() {
    // 1 degree per frame: the object turns ~32 degrees between its last view before the hand
    // (which slides in over 6 frames) and its first full view after, so the view it comes back
    // with is near a keyframe's. (At 2 degrees per frame it returns ~45 degrees past every
    // keyframe, a side a model-free tracker has not seen, and stays lost beyond 5 frames.)
    let (a, b) = (24usize, 44usize);
    let cfg = SynthConfig {
        frames: 56,
        seed: 3,
        speed_deg: 1.0,
        full_occlusion: Some((a, b)),
        ..Default::default()
    };
    let synth = Synthesizer::new(&cfg).unwrap();
    let camera = synth.camera();
    let points: Vec<Vec3> = synth.model_points().into_iter().step_by(4).collect();
    let mut tracker = Tracker::new(TrackerConfig::default());
    let mut t_model_trk = Se3::identity();
    let mut recovered_at = None;
    for i in 0..cfg.frames {
        let f = synth.frame(i);
        let r = track_frame(&mut tracker, i, &f, &camera);
        let gt = f.pose.se3().to_owned();
        let tracked = r.pose.se3().to_owned();
        if i == 0 {
            // T_cam_trk = T_cam_model * T_model_trk at frame 0.
            t_model_trk = gt.inverse() * tracked;
        }
        let err = add_error(&tracked, &gt, &t_model_trk, &points);
        println!(
            "frame {i:2}: {:<11} mask {:5} px, error {:.2} mm, {} inliers, {}",
            r.status.as_str(),
            f.mask.as_slice().iter().filter(|&&m| m).count(),
            err * 1e3,
            r.inliers,
            r.reason.as_deref().unwrap_or("")
        );
        if (a..b).contains(&i) {
            assert_eq!(r.status, TrackStatus::Lost, "frame {i} is fully occluded");
        } else if i < a.saturating_sub(6) {
            assert_ne!(r.status, TrackStatus::Lost, "frame {i} is fully visible");
            assert!(err < 0.01, "frame {i} before the occlusion: {err} m");
        } else if i >= b + 5 {
            assert_ne!(r.status, TrackStatus::Lost, "frame {i}: not recovered");
            assert!(err < 0.01, "frame {i}, {} after the return: {err} m", i - b);
        }
        if i >= b && r.status == TrackStatus::Relocalized {
            recovered_at.get_or_insert(i);
        }
    }
    let at = recovered_at.expect("re-localized after the occlusion");
    println!("re-localized at frame {at}, {} after the return", at - b);
    assert!(at < b + 5);
}

/// Tracks frames 0-19 of a box turning 3 degrees per frame, hides it for 12 frames (empty mask),
/// and shows frame 19 again (the object stopped while hidden) in a flat grey image: no features,
/// so only a dense-only re-localization can find it. Returns the status of that frame and its
/// ADD error (metres).
fn return_after_a_stop(cfg: TrackerConfig) -> (TrackStatus, f64) {
    let synth = Synthesizer::new(&SynthConfig {
        frames: 20,
        seed: 5,
        speed_deg: 3.0,
        ..Default::default()
    })
    .expect("a valid synthetic configuration");
    let camera = synth.camera();
    let points: Vec<Vec3> = synth.model_points().into_iter().step_by(4).collect();
    let mut tracker = Tracker::new(cfg);
    let mut t_model_trk = Se3::identity();
    for i in 0..20 {
        let f = synth.frame(i);
        let r = track_frame(&mut tracker, i, &f, &camera);
        assert_ne!(r.status, TrackStatus::Lost, "frame {i}");
        if i == 0 {
            t_model_trk = f.pose.se3().inverse() * *r.pose.se3();
        }
    }
    let last = synth.frame(19);
    let hidden = sixdope_geom::Image::filled(camera.width, camera.height, false);
    for i in 20..32 {
        let r = tracker.process(&FrameInput {
            index: i,
            rgb: &last.rgb,
            depth: &last.depth,
            mask: Some(&hidden),
            camera: &camera,
        });
        assert_eq!(r.status, TrackStatus::Lost, "frame {i} is hidden");
    }
    let grey = sixdope_geom::Image::filled(camera.width, camera.height, [128u8; 3]);
    let r = tracker.process(&FrameInput {
        index: 32,
        rgb: &grey,
        depth: &last.depth,
        mask: Some(&last.mask),
        camera: &camera,
    });
    let err = add_error(r.pose.se3(), last.pose.se3(), &t_model_trk, &points);
    println!(
        "return: {} ({}), error {:.2} mm",
        r.status.as_str(),
        r.reason.as_deref().unwrap_or(""),
        err * 1e3
    );
    (r.status, err)
}

/// The object stops while hidden: the constant-velocity prediction puts it 39 degrees past
/// where it is, too far for the dense alignment; the start at the last good pose
/// ([`TrackerConfig::reloc_motion_scales`] 0) finds it. With the prediction alone the frame
/// stays lost.
#[test]
fn an_object_that_stopped_while_hidden_is_relocalized_from_the_last_good_pose() {
    let (status, err) = return_after_a_stop(TrackerConfig::default());
    assert_eq!(status, TrackStatus::Relocalized);
    assert!(err < 0.005, "{:.2} mm", err * 1e3);
    let only_prediction = TrackerConfig {
        reloc_motion_scales: &[],
        ..TrackerConfig::default()
    };
    let (status, err) = return_after_a_stop(only_prediction);
    assert!(
        status == TrackStatus::Lost || err > 0.02,
        "the prediction alone found it: {status:?}, {:.2} mm",
        err * 1e3
    );
}
