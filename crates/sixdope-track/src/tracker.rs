//! The online, model-free tracker. Per frame: features on the masked object are matched against
//! the previous frame (RANSAC + Kabsch gives a first pose), up to `K` keyframes are chosen by
//! visibility, and a pose graph over the new frame, the previous frame and those keyframes
//! (feature point-to-point + dense point-to-plane, Huber) refines the new pose. When that fails
//! the frame is reported lost with the last good pose, and later frames are re-localized against
//! the keyframe pool.
//!
//! The object frame is fixed by the first frame: its origin is the centre of the first frame's
//! masked, outlier-filtered point cloud and its axes are those of the first camera. Output poses
//! are `T_cam_obj` in that frame.

use std::time::Instant;

use sixdope_geom::{Image, ObjectInCamera, PinholeCamera, Se3, Transform, Vec3, so3};

use crate::TrackError;
use crate::features::{FeatureConfig, FeatureExtractor, match_features, match_guided};
use crate::keyframes::{Keyframe, KeyframeConfig, KeyframePool};
use crate::observation::{DenseConfig, Observation};
use crate::posegraph::{
    FeatureEdge, GraphConfig, GraphNode, PosePrior, optimize, optimize_with_prior,
};
use crate::ransac::{Correspondence, RansacConfig, frontal_weight, ransac_rigid};

/// All tracker settings.
#[derive(Debug, Clone, Copy)]
pub struct TrackerConfig {
    /// Feature detection.
    pub features: FeatureConfig,
    /// Dense depth maps.
    pub dense: DenseConfig,
    /// RANSAC for frame-to-frame and re-localization estimates.
    pub ransac: RansacConfig,
    /// Pose graph optimizer.
    pub graph: GraphConfig,
    /// Keyframe pool.
    pub keyframes: KeyframeConfig,
    /// Most keyframes in a frame's pose graph (`K`).
    pub graph_keyframes: usize,
    /// Lowe ratio for matching.
    pub match_ratio: f32,
    /// Fewest valid object points (downsampled) for a frame to be tracked.
    pub min_points: usize,
    /// Fewest dense samples of the new frame supported by the graph, as a fraction, for the pose
    /// to be accepted.
    pub min_support: f64,
    /// Fewest RANSAC inliers to re-localize a lost object against a keyframe.
    pub reloc_min_inliers: usize,
    /// Keyframes tried (closest viewpoints first) when re-localizing.
    pub reloc_max_keyframes: usize,
    /// Feature matches whose points disagree by more than this under the initial pose are not
    /// put in the graph, metres.
    pub feature_gate: f64,
    /// Also optimize (non-fixed) keyframes in each frame's graph (BundleTrack style) instead of
    /// holding every keyframe fixed.
    pub optimize_keyframes: bool,
    /// A frame becomes a keyframe only with at least this support.
    pub keyframe_min_support: f64,
    /// ... and at least this many feature inliers (rotation about an axis of shape symmetry is
    /// seen by features only), and when it was tracked normally (not just re-localized).
    pub keyframe_min_inliers: usize,
    /// Search radius of guided keyframe matching around the predicted pixel, pixels.
    pub guided_radius: f64,
    /// Put the previous frame in the pose graph as a fixed node (frame-to-frame odometry term);
    /// otherwise it only seeds the initial estimate.
    pub prev_in_graph: bool,
    /// After lost frames, also accept a pose found by dense alignment alone from the last good
    /// pose (no keyframe matched by features). Off by default: for a surface of revolution (a
    /// can) dense geometry fits any rotation about the axis, so a dense-only re-localization
    /// locks in a wrong spin; the tracker stays lost until features agree with a keyframe.
    pub reloc_dense_only: bool,
    /// While lost, the pose is predicted by the last frame-to-frame motion (constant velocity,
    /// left increment of `T_obj_cam`) for at most this many frames; that prediction orders the
    /// keyframes tried and, within this many lost frames, seeds a dense-only re-localization
    /// (which must then reach `keyframe_min_support`). 0 turns the prediction off.
    pub lost_predict_frames: usize,
    /// More starts for that dense-only re-localization: the last velocity applied for this
    /// multiple of the lost frames instead of all of them (0: the last good pose itself). How
    /// the object moved while it was hidden is not known, and the dense alignment converges only
    /// from near the pose: each start is aligned and the best-supported one is kept (the plain
    /// prediction unless another is better by `alt_support_margin`; it must still reach
    /// `keyframe_min_support`). The synthetic can of `bench/synthetic-seeds.toml` seed 11,
    /// hidden for frames 119-130: from the prediction the alignment reached support 0.59 (below
    /// 0.60), the tracker stayed lost for 86 frames and ended at ADD AUC 75.25; from the last
    /// good pose 0.91 (half the motion 0.89, three quarters 0.84, 1.25x and 1.5x 0.00), and the
    /// sequence ends at 96.50. Empty: the prediction only.
    pub reloc_motion_scales: &'static [f64],
    /// Feature residuals in the pose graph are weighted by the product of the two ends'
    /// [`crate::ransac::frontal_weight`] with this power (0 = unweighted): keypoints seen
    /// obliquely on curved surfaces lag the true motion.
    pub feature_frontal_power: f64,
    /// Keep the keyframe poses globally consistent: keyframe-keyframe feature matches (from the
    /// graph a keyframe was created in, and loop closures found when a frame matches two
    /// keyframes that are not yet linked) form a graph over all keyframes that is re-optimized
    /// (features only, the first and field-refined keyframes fixed) whenever it gains an edge.
    /// A chain of keyframes drifts about an axis of shape symmetry; closing the loop spreads
    /// that drift out. Off by default: on the textured 005 can sequences it lowered ADD
    /// (spin, seed 1: 89.0 -> 75.1), the bridges' few-inlier matches being less reliable than
    /// the keyframes they re-pose.
    pub global_keyframes: bool,
    /// Fewest feature inliers of a frame with each of two keyframes for that pair to be tried
    /// as a loop closure, and fewest inliers of the keyframes' own match for the edge to count.
    pub loop_min_inliers: usize,
    /// Iterations of the global keyframe optimization.
    pub global_iterations: usize,
    /// Without a feature estimate from the previous frame or a keyframe, start the dense
    /// alignment from the constant-velocity prediction instead of the previous pose: dense
    /// geometry cannot see a spin about an axis of symmetry, so this keeps the spin going.
    pub predict_without_features: bool,
    /// A frame with fewer feature inliers than this in its graph gets a weak prior towards its
    /// initial (feature or constant-velocity) pose, scaled by the missing share of inliers
    /// (squared; see [`crate::posegraph::PosePrior`]); 0 turns it off.
    pub prior_below_inliers: usize,
    /// Prior information at zero inliers: rotation (1/rad^2) and translation (1/m^2).
    pub prior_info_rot: f64,
    /// See `prior_info_rot`.
    pub prior_info_trans: f64,
    /// The constant-velocity model is updated only by frames with at least this many feature
    /// inliers (dense-only frames may have turned about an axis of symmetry).
    pub velocity_min_inliers: usize,
    /// A frame without feature estimate is aligned from the prediction and from the previous
    /// pose; the latter wins when its support is higher by more than this.
    pub alt_support_margin: f64,
    /// A new keyframe must be matched by at least this many features with each of at least
    /// `keyframe_min_agreeing` keyframes of its graph (not only the previous frame): a pose that
    /// no keyframe supports directly may be off, and keyframes pass their error on.
    pub keyframe_min_edge_inliers: usize,
    /// See `keyframe_min_edge_inliers` (capped by the pool's size).
    pub keyframe_min_agreeing: usize,
    /// ... and the frames before it must have been tracked with at least `keyframe_min_inliers`
    /// inliers this many times in a row (after an occlusion or a texture-poor stretch the pose
    /// may still be settling).
    pub keyframe_settle: usize,
    /// Re-anchoring after a stretch without keyframe support: when the previous frame's best
    /// feature edge to a keyframe had fewer inliers than this, the new frame is also matched
    /// (unguided) against every keyframe. A keyframe that RANSAC-agrees with at least
    /// `reloc_min_inliers` features on a pose more than `reanchor_min_deg` / `reanchor_min_m`
    /// away from the frame's estimate, of whose matches that estimate explains fewer than half,
    /// replaces it (and the previous frame leaves the graph). Frame-to-frame tracking through an
    /// occlusion or a texture-poor stretch can turn the object the wrong way while only dense
    /// geometry is left; once the texture is back, only the keyframes can tell. 0 turns it off.
    pub reanchor_below_inliers: usize,
    /// See `reanchor_below_inliers`: smallest rotation change that counts, degrees.
    pub reanchor_min_deg: f64,
    /// See `reanchor_below_inliers`: smallest move of the object origin that counts, metres.
    pub reanchor_min_m: f64,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            features: FeatureConfig::default(),
            dense: DenseConfig::default(),
            ransac: RansacConfig::default(),
            graph: GraphConfig::default(),
            keyframes: KeyframeConfig::default(),
            graph_keyframes: 4,
            match_ratio: 0.85,
            min_points: 150,
            min_support: 0.3,
            reloc_min_inliers: 10,
            reloc_max_keyframes: 80,
            feature_gate: 0.02,
            optimize_keyframes: false,
            keyframe_min_support: 0.6,
            keyframe_min_inliers: 12,
            prev_in_graph: true,
            guided_radius: 25.0,
            reloc_dense_only: false,
            lost_predict_frames: 40,
            reloc_motion_scales: &[0.0, 0.5, 0.75, 1.25, 1.5],
            feature_frontal_power: 2.0,
            global_keyframes: false,
            loop_min_inliers: 15,
            global_iterations: 4,
            predict_without_features: true,
            prior_below_inliers: 20,
            prior_info_rot: 0.5,
            prior_info_trans: 50.0,
            velocity_min_inliers: 10,
            alt_support_margin: 0.05,
            keyframe_min_edge_inliers: 8,
            keyframe_min_agreeing: 1,
            keyframe_settle: 3,
            reanchor_below_inliers: 8,
            reanchor_min_deg: 10.0,
            reanchor_min_m: 0.02,
        }
    }
}

/// How a frame was tracked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackStatus {
    /// Tracked from the previous frame and the keyframes.
    Ok,
    /// Not tracked: the pose is the last good one.
    Lost,
    /// Tracked again after lost frames, by matching against the keyframe pool.
    Relocalized,
}

impl TrackStatus {
    /// Lower-case name, as written to `track.jsonl`.
    pub fn as_str(&self) -> &'static str {
        match self {
            TrackStatus::Ok => "ok",
            TrackStatus::Lost => "lost",
            TrackStatus::Relocalized => "relocalized",
        }
    }
}

/// One frame handed to the tracker.
#[derive(Debug, Clone, Copy)]
pub struct FrameInput<'a> {
    /// Frame index in the sequence (used as keyframe id).
    pub index: usize,
    /// Colour, RGB.
    pub rgb: &'a Image<[u8; 3]>,
    /// Depth, metres (0 = none).
    pub depth: &'a Image<f32>,
    /// Object mask. Without one, a mask is predicted from the previous pose and the keyframes.
    pub mask: Option<&'a Image<bool>>,
    /// Intrinsics.
    pub camera: &'a PinholeCamera,
}

/// `last` moved on by the frame-to-frame motion `vel` (a left increment of `T_obj_cam`) for
/// `steps` frames.
fn extrapolate(last: Se3, vel: Se3, steps: usize) -> Se3 {
    (0..steps).fold(last, |p, _| vel * p)
}

/// What [`Tracker::apply_refined_keyframes`] did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RefinedKeyframes {
    /// Refined poses set (and held fixed) in the pool.
    pub applied: usize,
    /// Keyframes newer than the newest refined one, moved by its correction: `(id, T_cam_obj)`.
    pub carried: Vec<(usize, ObjectInCamera)>,
}

/// The tracker's answer for one frame.
#[derive(Debug, Clone)]
pub struct TrackResult {
    /// Object in camera, `T_cam_obj` (object frame = the tracker's, see the module docs).
    pub pose: ObjectInCamera,
    /// Ok, lost or relocalized.
    pub status: TrackStatus,
    /// Feature inliers used (sum over the graph's edges to the new frame).
    pub inliers: usize,
    /// Features detected and lifted to 3D on the object.
    pub features: usize,
    /// Fraction of the frame's dense samples supported by the graph after optimization.
    pub support: f64,
    /// `true` when the frame was added to the keyframe pool.
    pub keyframe: bool,
    /// Ids of the keyframes in this frame's graph.
    pub keyframes_used: Vec<usize>,
    /// Processing time of this frame, milliseconds.
    pub ms: f64,
    /// Time spent preparing the frame (features, dense maps), milliseconds.
    pub ms_observe: f64,
    /// Time spent matching and in RANSAC, milliseconds.
    pub ms_match: f64,
    /// Time spent in the pose graph, milliseconds.
    pub ms_graph: f64,
    /// Why the frame is lost, when it is.
    pub reason: Option<String>,
    /// `true` when a keyframe overruled the frame-to-frame estimate (re-anchoring, see
    /// [`TrackerConfig::reanchor_below_inliers`]).
    pub reanchored: bool,
}

/// Feature matches between two keyframes: `(id_a, id_b, (point in a, point in b) pairs, weights)`.
type KeyframeEdge = (usize, usize, Vec<(Vec3, Vec3)>, Vec<f64>);

/// A frame's feature matches with one keyframe: `(keyframe, (point in frame, point in keyframe)
/// pairs, weights)` (the keyframe as a pool position or an id, as the user says).
type FrameKeyframeEdge = (usize, Vec<(Vec3, Vec3)>, Vec<f64>);

/// RANSAC's answer on feature matches: `T_b_a`, the inlier point pairs and their weights.
type RansacPairs = (Se3, Vec<(Vec3, Vec3)>, Vec<f64>);

/// The online tracker.
pub struct Tracker {
    cfg: TrackerConfig,
    extractor: FeatureExtractor,
    pool: KeyframePool,
    /// Previous successfully tracked frame (cleared while lost).
    prev: Option<(Observation, Se3)>,
    /// `T_obj_cam` of the last good frame.
    last_good: Option<Se3>,
    lost: bool,
    /// Last frame-to-frame motion `T_k T_{k-1}^{-1}` of `T_obj_cam` (cleared at a loss's end).
    velocity: Option<Se3>,
    /// Frames lost since the last good one.
    lost_frames: usize,
    /// Keyframe-keyframe feature matches found when keyframes were added: `(id_a, id_b, pairs)`.
    kf_edges: Vec<KeyframeEdge>,
    /// Keyframe id pairs `(a, b)`, `a < b`, whose direct match was tried as a loop closure.
    loop_tried: std::collections::HashSet<(usize, usize)>,
    /// `true` once a loop-closure edge was found (new keyframes then re-run the global
    /// optimization too).
    has_loop: bool,
    /// Frames kept in the global keyframe graph for the loop closures they made.
    bridges: Vec<Bridge>,
    /// Frames tracked in a row with at least `keyframe_min_inliers` inliers.
    good_run: usize,
    /// Inliers of the last tracked frame's best feature edge to a keyframe (see
    /// `TrackerConfig::reanchor_below_inliers`).
    last_kf_edge_inliers: usize,
}

/// A tracked frame kept (pose and feature matches only) in the global keyframe graph because it
/// matched two keyframes that no edge linked.
struct Bridge {
    /// Frame index (which refined keyframes it is newer than).
    id: usize,
    /// `T_obj_cam`, moved by the global optimization.
    pose: Se3,
    /// `(keyframe id, (point in this frame, point in the keyframe) pairs, weights)`.
    edges: Vec<FrameKeyframeEdge>,
}

impl Tracker {
    /// A tracker with the given settings and an empty keyframe pool.
    pub fn new(cfg: TrackerConfig) -> Self {
        Self {
            cfg,
            extractor: FeatureExtractor::new(),
            pool: KeyframePool::default(),
            prev: None,
            last_good: None,
            lost: false,
            velocity: None,
            lost_frames: 0,
            kf_edges: Vec::new(),
            loop_tried: std::collections::HashSet::new(),
            has_loop: false,
            bridges: Vec::new(),
            good_run: 0,
            last_kf_edge_inliers: usize::MAX,
        }
    }

    /// The settings.
    pub fn config(&self) -> &TrackerConfig {
        &self.cfg
    }

    /// The keyframe pool (read-only; see [`Tracker::set_keyframe_pose`]).
    pub fn keyframes(&self) -> &[Keyframe] {
        &self.pool.keyframes
    }

    /// Sets keyframe `id`'s pose (object in camera, in the tracker's object frame) and whether the
    /// pose graph must hold it fixed from now on: how the object field hands back refined
    /// keyframe poses.
    pub fn set_keyframe_pose(
        &mut self,
        id: usize,
        pose: ObjectInCamera,
        fixed: bool,
    ) -> Result<(), TrackError> {
        let k = self
            .pool
            .position(id)
            .ok_or(TrackError::UnknownKeyframe(id))?;
        if !pose.se3().is_finite() {
            return Err(TrackError::BadPose(format!(
                "keyframe {id}: non-finite pose"
            )));
        }
        self.pool.keyframes[k].pose = pose.inverse().se3().to_owned();
        self.pool.keyframes[k].fixed = fixed;
        Ok(())
    }

    /// Takes the keyframe poses of a finished object-field round (`(id, T_cam_obj)`; ids the
    /// pool no longer holds are ignored) and holds them fixed from now on, as
    /// [`Self::set_keyframe_pose`] does, and carries the newest one's correction forward.
    ///
    /// A round that ran beside the tracker (asynchronous) lands some hundred frames after it
    /// started: the keyframes added meanwhile, the previous frame (a fixed node of every
    /// frame's pose graph) and the constant-velocity motion were all tracked from the old
    /// poses. Left so, they hold the old error against the refined keyframes, and the track
    /// keeps most of it (mustard0: frames 260-400 were still 3-4 mm worse than those of the
    /// synchronous run, whose rounds land at once). So the correction of the newest refined
    /// keyframe `r`, `D = T'_obj_cam_r T_obj_cam_r^-1`, moves each of them too: what the
    /// features measured, their motion relative to `r`, is kept (`T'_obj_cam = D T_obj_cam`),
    /// and the velocity becomes `D V D^-1`.
    ///
    /// Every refined pose is taken. Refusing those that fit the keyframe's own feature matches
    /// worse was tried (2026-12-25, a temporary switch, not kept): a refined keyframe kept its
    /// tracked pose, and the field was told to start from it, when the weighted mean squared
    /// 3D residual of its stored keyframe-keyframe matches (each capped at 1 cm) grew by more
    /// than `g^2` against the poses before its first refinement. `SIXDOPE_DATA=$D sixdope bench
    /// bench/synthetic.toml --sync`: mean ADD AUC 96.03 at `g` = 2 mm (box 98.04, builtin can
    /// 94.68, cracker box 94.96, tomato-soup can 96.45) and 95.81 at 1 mm (cracker 94.06)
    /// against 95.96 without (tomato 96.37, `--no-field` 96.82); the tomato-soup can's four
    /// seeds of `bench/synthetic-seeds.toml --only tomato --sync` 79.48 against 80.67 without
    /// (`--no-field` 83.20); mustard0 94.43 against 94.38. The tomato can's late frames turn
    /// about its axis after the round that refines the first view past the near-top ones
    /// (frame 225, 6 deg off), whose 27 matches with the near-top keyframes do not see the
    /// turn (RMS 5.2 mm before and 5.0 mm after). The keyframes' dense depth tells no better
    /// (same day, a temporary switch): refusing refined poses whose mean point-to-plane distance
    /// to their three nearest keyframes by viewpoint (both ways, associated within 1 cm) was
    /// larger at the round's poses than at those before it gave `bench/synthetic-seeds.toml
    /// --only builtin-box-s12 --sync` ADD 97.99 against 97.37 (`--no-field` 98.96) but refused
    /// 17 of mustard0's 18 landed poses (`bench/shared.toml --only mustard0`: 91.00 against
    /// 94.47): there the tracker's poses fit the depth better and are further from the truth.
    /// Nor does fusing the two (2026-12-25, fourth session, a temporary switch): a keyframe
    /// graph over the round's keyframes (the first fixed), each refined pose a
    /// [`crate::posegraph::PosePrior`] and dense point-to-plane terms between every keyframe
    /// and its three nearest by viewpoint (within 60 deg, the per-frame graph's settings;
    /// priors weighted `(1.5 mm / sigma_t)^2` and `(1.5 mm / sigma_r)^2` against a dense
    /// residual's 1), solved after each landing, gave `--only builtin-box-s12 --sync` ADD
    /// 96.35 at `sigma_t` 2 mm / `sigma_r` 0.3 deg, 95.77 at 10 mm, 97.20 at 0.5 mm and 96.37
    /// at 2 mm / 3 deg, against 97.37 without: the keyframes' mutual depth pulls away from the
    /// truth on the synthetic box too, the more the weaker the priors.
    ///
    /// The carried correction (same day, temporary switches; `sixdope bench
    /// bench/synthetic.toml`, asynchronous): without it mean ADD 95.71 (box 97.99, builtin can
    /// 93.54, cracker box 94.51, tomato-soup can 96.82: the three that did not gain are then
    /// level with `--no-field` to the digit), with the mean twist of the three newest refined
    /// keyframes' corrections 95.75 (98.00, 93.67, 94.55, 96.80), against 95.77 (98.01, 93.77,
    /// 94.56, 96.76) with the newest one's.
    ///
    /// What the landed corrections look like against the truth (same day, the poses before and
    /// after each landing logged by a temporary hook; `sixdope track SEQ --sync` on the
    /// sequence of `bench/synthetic-seeds.toml`'s builtin-box-s12, and mustard0, asynchronous
    /// as `bench/shared.toml` runs it, against its FoundationPose poses). Their direction
    /// holds from round to round on both (cosine of the first and the last landing's total
    /// shift of the object centre 0.6-1.0 for most keyframes), so it does not tell drift from
    /// noise either. Along the camera ray the field
    /// moves the box's keyframes 0.0-0.3 mm towards their cameras per landing on average, and
    /// after 9 landings their centres sit 2.36 mm too near (2.36 mm across the ray); mustard0's
    /// it moves away, +1.55, +1.04 and +0.34 mm in its 3 landings, where the truth asked
    /// +4.78, +2.34 and +0.97. Taking back a landing's mean approach (only when negative, so
    /// that mustard0 was untouched: ADD 94.46) and handing the poses so moved to the field gave
    /// builtin-box-s12 97.66 (97.61 with the field keeping its own poses, 97.46 with the
    /// median, 97.58 / 97.65 measured from each keyframe's first tracked pose; 97.35 without,
    /// `--no-field` 98.96), but `sixdope bench bench/synthetic.toml --sync` 95.78 against 95.96
    /// (box 97.74, builtin can 95.27, cracker box 93.90, tomato-soup can 96.21).
    ///
    /// Returns the keyframes so moved, `(id, T_cam_obj)`, for the field to start from. A
    /// non-finite pose is refused before anything changes.
    pub fn apply_refined_keyframes(
        &mut self,
        refined: &[(usize, ObjectInCamera)],
    ) -> Result<RefinedKeyframes, TrackError> {
        if let Some((id, _)) = refined.iter().find(|(_, p)| !p.se3().is_finite()) {
            return Err(TrackError::BadPose(format!(
                "keyframe {id}: non-finite pose"
            )));
        }
        let mut out = RefinedKeyframes::default();
        // (id, old T_obj_cam, new T_obj_cam) of the newest refined keyframe.
        let mut newest: Option<(usize, Se3, Se3)> = None;
        for (id, pose) in refined {
            let Some(k) = self.pool.position(*id) else {
                continue;
            };
            let old = self.pool.keyframes[k].pose;
            self.set_keyframe_pose(*id, *pose, true)?;
            if newest.as_ref().is_none_or(|n| *id > n.0) {
                newest = Some((*id, old, self.pool.keyframes[k].pose));
            }
            out.applied += 1;
        }
        let Some((r, old, new)) = newest else {
            return Ok(out);
        };
        let d = new * old.inverse();
        if (d.translation.norm() < 1e-12 && d.angle() < 1e-12) || !d.is_finite() {
            return Ok(out);
        }
        // The round's own keyframes were just fixed, so `!fixed` leaves them out.
        for kf in self
            .pool
            .keyframes
            .iter_mut()
            .filter(|k| k.id > r && !k.fixed)
        {
            kf.pose = d * kf.pose;
            out.carried.push((kf.id, to_output(&kf.pose)));
        }
        for b in self.bridges.iter_mut().filter(|b| b.id > r) {
            b.pose = d * b.pose;
        }
        // The track itself, when it has moved past `r` (while lost, the last good pose and the
        // velocity it is predicted by). A previous frame that is `r` itself, as after a
        // synchronous round, is left: the next frame's graph holds the refined keyframe in its
        // place, and moving the start and the velocity too made the synthetic box's track worse
        // (synchronous bench ADD 98.01 -> 97.78, its refined keyframes being 2.4 mm off
        // against 1.6 tracked).
        let moved_on = self.prev.as_ref().is_none_or(|(obs, _)| obs.index > r);
        if moved_on {
            if let Some((_, p)) = &mut self.prev {
                *p = d * *p;
            }
            if let Some(p) = &mut self.last_good {
                *p = d * *p;
            }
            if let Some(v) = &mut self.velocity {
                *v = d * *v * d.inverse();
            }
        }
        Ok(out)
    }

    /// While lost and within the prediction's reach (at most `lost_predict_frames`): the last
    /// good pose, the last velocity and the frames lost so far; `None` beyond that or without a
    /// velocity.
    fn lost_motion(&self) -> Option<(Se3, Se3, usize)> {
        let (last, vel) = (self.last_good?, self.velocity?);
        let n = self.lost_frames + 1;
        (n <= self.cfg.lost_predict_frames).then_some((last, vel, n))
    }

    /// While lost: the last good pose moved on by the last velocity for the frames lost so far
    /// ([`Self::lost_motion`]).
    fn predicted_while_lost(&self) -> Option<Se3> {
        self.lost_motion()
            .map(|(last, vel, n)| extrapolate(last, vel, n))
    }

    /// While lost and within the prediction's reach: the other starts of a dense-only
    /// re-localization, the last good pose moved on by the last velocity for each
    /// [`TrackerConfig::reloc_motion_scales`] multiple of the lost frames (the prediction's own
    /// step count and repeats left out).
    fn lost_motion_starts(&self) -> Vec<Se3> {
        let Some((last, vel, n)) = self.lost_motion() else {
            return Vec::new();
        };
        let mut steps: Vec<usize> = self
            .cfg
            .reloc_motion_scales
            .iter()
            .filter(|s| s.is_finite() && **s >= 0.0)
            .map(|s| (n as f64 * s).round() as usize)
            .filter(|&k| k != n)
            .collect();
        steps.sort_unstable();
        steps.dedup();
        steps
            .into_iter()
            .map(|k| extrapolate(last, vel, k))
            .collect()
    }

    fn lost(&mut self, t0: Instant, reason: String) -> TrackResult {
        self.lost_frames += 1;
        self.good_run = 0;
        self.lost = true;
        self.prev = None;
        TrackResult {
            pose: to_output(&self.last_good.unwrap_or_default()),
            status: TrackStatus::Lost,
            inliers: 0,
            features: 0,
            support: 0.0,
            keyframe: false,
            keyframes_used: Vec::new(),
            ms: t0.elapsed().as_secs_f64() * 1e3,
            ms_observe: 0.0,
            ms_match: 0.0,
            ms_graph: 0.0,
            reason: Some(reason),
            reanchored: false,
        }
    }

    /// Marks a frame lost without processing it (e.g. its files could not be read): the reported
    /// pose is the last good one and the next frame is re-localized.
    pub fn skip(&mut self, reason: &str) -> TrackResult {
        self.lost(Instant::now(), reason.to_string())
    }

    /// Tracks one frame.
    pub fn process(&mut self, frame: &FrameInput) -> TrackResult {
        let t0 = Instant::now();
        let predicted;
        let mask = match frame.mask {
            Some(m) => m,
            None => {
                predicted = crate::mask::predict_mask(
                    &self.pool.keyframes,
                    self.last_good.as_ref(),
                    frame.depth,
                    frame.camera,
                    self.cfg.dense.stride * 2,
                );
                &predicted
            }
        };
        let obs = Observation::build(
            frame.index,
            frame.rgb,
            frame.depth,
            mask,
            frame.camera,
            &mut self.extractor,
            &self.cfg.features,
            &self.cfg.dense,
        );
        if obs.valid_points < self.cfg.min_points {
            let why = if obs.mask_pixels == 0 {
                "empty mask".to_string()
            } else {
                format!("only {} valid object points", obs.valid_points)
            };
            return self.lost(t0, why);
        }
        if self.pool.is_empty() {
            return self.initialize(obs, t0);
        }
        let t_obs = Instant::now();
        let was_lost = self.lost;
        // 1. A first estimate: previous frame, then keyframes.
        let mut init: Option<(Se3, usize, Option<FeatureEdge>)> = None;
        if let Some((pobs, ppose)) = &self.prev {
            let m = match_features(&obs.features, &pobs.features, self.cfg.match_ratio);
            if let Some((t, pairs, weights)) =
                self.ransac_pairs(&obs, pobs, &m, self.cfg.ransac.min_inliers)
            {
                init = Some((
                    *ppose * t,
                    pairs.len(),
                    Some(FeatureEdge {
                        i: 0,
                        j: 1,
                        pairs,
                        weights,
                    }),
                ));
            }
        }
        let pose_pred = if was_lost {
            self.predicted_while_lost()
        } else {
            None
        };
        if init.is_none() {
            let guess = pose_pred.or(self.last_good).unwrap_or_default();
            let (cands, min_inl): (Vec<usize>, usize) = if was_lost {
                let mut c = self.pool.by_viewpoint(&guess);
                c.truncate(self.cfg.reloc_max_keyframes);
                (c, self.cfg.reloc_min_inliers)
            } else {
                let mut c = self.pool.by_viewpoint(&guess);
                c.truncate(self.cfg.graph_keyframes + 2);
                (c, self.cfg.ransac.min_inliers)
            };
            if let Some((k, (t, pairs, _))) = self.best_keyframe_match(&obs, cands, min_inl) {
                init = Some((self.pool.keyframes[k].pose * t, pairs.len(), None));
            }
        }
        // Without a feature estimate, the dense alignment starts from the previous pose
        // (texture-poor frames); after a loss, from the last good pose, and then the result must
        // be better supported to count.
        let mut min_support = self.cfg.min_support;
        // More starts for the graph when the first is a prediction: the previous pose, or after
        // a loss other guesses of the motion while the object was hidden.
        let mut alt_inits: Vec<Se3> = Vec::new();
        let (mut init_pose, _, mut prev_edge) = match init {
            Some(x) => x,
            None => match (&self.prev, was_lost, self.last_good) {
                (Some((_, p)), false, _) => match self.velocity {
                    Some(v) if self.cfg.predict_without_features => {
                        alt_inits.push(*p);
                        (v * *p, 0, None)
                    }
                    _ => (*p, 0, None),
                },
                (_, true, Some(p)) if self.cfg.reloc_dense_only => {
                    min_support = self.cfg.keyframe_min_support;
                    alt_inits = self.lost_motion_starts();
                    (pose_pred.unwrap_or(p), 0, None)
                }
                (_, true, _) if pose_pred.is_some() => {
                    min_support = self.cfg.keyframe_min_support;
                    alt_inits = self.lost_motion_starts();
                    (pose_pred.unwrap_or_default(), 0, None)
                }
                (_, true, _) => {
                    return self.lost(t0, "no keyframe matched by features".into());
                }
                _ => return self.lost(t0, "no keyframe matched".into()),
            },
        };
        // 1b. After a stretch without keyframe support, ask every keyframe.
        let mut reanchored = false;
        if !was_lost
            && self.last_kf_edge_inliers < self.cfg.reanchor_below_inliers
            && let Some(p) = self.reanchor(&obs, &init_pose)
        {
            init_pose = p;
            prev_edge = None;
            alt_inits.clear();
            reanchored = true;
        }
        // 2. Keyframes for the graph, by visibility from the initial pose.
        let mut sel = self
            .pool
            .select(&init_pose, self.cfg.graph_keyframes, &self.cfg.keyframes);
        if sel.is_empty() {
            sel = self.pool.by_viewpoint(&init_pose);
            sel.truncate(1);
        }
        // 3. Pose graph: node 0 = new frame, node 1 = previous frame (if any), then keyframes.
        let prev_is_kf = self.prev.as_ref().is_some_and(|(o, _)| {
            self.pool
                .position(o.index)
                .is_some_and(|k| sel.contains(&k))
        });
        let mut nodes = vec![GraphNode {
            pose: init_pose,
            fixed: false,
            obs: &obs,
        }];
        let mut edges = Vec::new();
        if let Some((pobs, ppose)) = &self.prev
            && !prev_is_kf
            && self.cfg.prev_in_graph
            && !reanchored
        {
            nodes.push(GraphNode {
                pose: *ppose,
                fixed: true,
                obs: pobs,
            });
            if let Some(e) = prev_edge {
                edges.push(e);
            }
        }
        let mut inliers: usize = edges.iter().map(|e| e.pairs.len()).sum();
        let mut kf_nodes = Vec::new();
        for &k in &sel {
            let kf = &self.pool.keyframes[k];
            let node = nodes.len();
            kf_nodes.push((node, k));
            nodes.push(GraphNode {
                pose: kf.pose,
                fixed: kf.fixed || !self.cfg.optimize_keyframes,
                obs: &kf.obs,
            });
            // Guided by the initial pose: keyframe features projected into the new image.
            let t_new_kf = init_pose.inverse() * kf.pose;
            let proj: Vec<Option<[f64; 2]>> = kf
                .obs
                .features
                .points
                .iter()
                .map(|p| frame.camera.project(&t_new_kf.transform_point(p)))
                .collect();
            let m = match_guided(
                &obs.features,
                &kf.obs.features,
                &proj,
                self.cfg.guided_radius,
                self.cfg.match_ratio,
            );
            let gate2 = self.cfg.feature_gate * self.cfg.feature_gate;
            let kept: Vec<(usize, usize)> = m
                .into_iter()
                .filter(|&(a, b)| {
                    (init_pose.transform_point(&obs.features.points[a])
                        - kf.pose.transform_point(&kf.obs.features.points[b]))
                    .norm_squared()
                        <= gate2
                })
                .collect();
            if kept.len() >= 3 {
                inliers += kept.len();
                let (pairs, weights) = self.weighted_pairs(&obs, &kf.obs, &kept);
                edges.push(FeatureEdge {
                    i: 0,
                    j: node,
                    pairs,
                    weights,
                });
            }
        }
        if self.cfg.optimize_keyframes {
            for &(na, ka) in &kf_nodes {
                for &(nb, kb) in &kf_nodes {
                    let (ida, idb) = (self.pool.keyframes[ka].id, self.pool.keyframes[kb].id);
                    for (a, b, pairs, weights) in &self.kf_edges {
                        if *a == ida && *b == idb {
                            edges.push(FeatureEdge {
                                i: na,
                                j: nb,
                                pairs: pairs.clone(),
                                weights: weights.clone(),
                            });
                        }
                    }
                }
            }
        }
        let mut pairs: Vec<(usize, usize)> = (1..nodes.len()).map(|j| (0, j)).collect();
        if self.cfg.optimize_keyframes {
            for a in 0..kf_nodes.len() {
                for b in a + 1..kf_nodes.len() {
                    pairs.push((kf_nodes[a].0, kf_nodes[b].0));
                }
            }
        }
        let t_opt = Instant::now();
        let prior = (inliers < self.cfg.prior_below_inliers).then(|| {
            let f = (1.0 - inliers as f64 / self.cfg.prior_below_inliers as f64).powi(2);
            PosePrior {
                node: 0,
                pose: init_pose,
                info_trans: f * self.cfg.prior_info_trans,
                info_rot: f * self.cfg.prior_info_rot,
            }
        });
        let mut report = optimize_with_prior(&mut nodes, &edges, &pairs, &self.cfg.graph, prior);
        if !alt_inits.is_empty() {
            // The constant-velocity prediction may be wrong (the motion changed while features
            // were missing, e.g. under an occluder): also try from the other starts, and keep one
            // when the depth clearly supports it better than the best so far.
            let mut best = (
                report.support.first().copied().unwrap_or(0.0),
                nodes[0].pose,
            );
            for alt in alt_inits {
                nodes[0].pose = alt;
                let prior = prior.map(|p| PosePrior { pose: alt, ..p });
                let rep2 = optimize_with_prior(&mut nodes, &edges, &pairs, &self.cfg.graph, prior);
                let s2 = rep2.support.first().copied().unwrap_or(0.0);
                if s2 > best.0 + self.cfg.alt_support_margin {
                    best = (s2, nodes[0].pose);
                    report = rep2;
                }
            }
            nodes[0].pose = best.1;
        }
        let ms_opt = t_opt.elapsed().as_secs_f64() * 1e3;
        let t_graph = Instant::now();
        let pose = nodes[0].pose;
        let support = report.support.first().copied().unwrap_or(0.0);
        let kf_poses: Vec<(usize, Se3)> =
            kf_nodes.iter().map(|&(n, k)| (k, nodes[n].pose)).collect();
        drop(nodes);
        if !pose.is_finite() || support < min_support {
            return self.lost(
                t0,
                format!("pose graph support {support:.2} below {min_support:.2}"),
            );
        }
        if self.cfg.optimize_keyframes {
            for (k, p) in kf_poses {
                if !self.pool.keyframes[k].fixed {
                    self.pool.keyframes[k].pose = p;
                }
            }
        }
        let status = if was_lost {
            TrackStatus::Relocalized
        } else {
            TrackStatus::Ok
        };
        let mut keyframe = false;
        // Inliers of each feature edge between the new frame and a keyframe.
        let kf_edge_inliers: Vec<usize> = edges
            .iter()
            .filter(|e| e.i == 0 && kf_nodes.iter().any(|(n, _)| *n == e.j))
            .map(|e| e.pairs.len())
            .collect();
        let agreeing = kf_edge_inliers
            .iter()
            .filter(|&&n| n >= self.cfg.keyframe_min_edge_inliers)
            .count();
        if support >= self.cfg.keyframe_min_support
            && agreeing >= self.pool.len().min(self.cfg.keyframe_min_agreeing)
            && self.good_run >= self.cfg.keyframe_settle
            && inliers >= self.cfg.keyframe_min_inliers
            && status == TrackStatus::Ok
            && self
                .pool
                .qualifies(&pose, obs.valid_points, &self.cfg.keyframes)
        {
            keyframe = true;
            if self.cfg.optimize_keyframes || self.cfg.global_keyframes {
                for e in &edges {
                    if let Some(&(_, k)) = kf_nodes.iter().find(|(n, _)| *n == e.j) {
                        let idb = self.pool.keyframes[k].id;
                        self.kf_edges
                            .push((obs.index, idb, e.pairs.clone(), e.weights.clone()));
                    }
                }
            }
            self.pool.push(Keyframe {
                id: obs.index,
                obs: obs.clone(),
                pose,
                fixed: false,
            });
        }
        self.good_run = if inliers >= self.cfg.keyframe_min_inliers && status == TrackStatus::Ok {
            self.good_run + 1
        } else {
            0
        };
        let mut pose = pose;
        if self.cfg.global_keyframes && status == TrackStatus::Ok {
            // Keyframes this frame matched well: candidates for a loop closure between them.
            let mut strong: Vec<(usize, usize)> = edges
                .iter()
                .filter(|e| e.i == 0 && e.pairs.len() >= self.cfg.loop_min_inliers)
                .filter_map(|e| {
                    kf_nodes
                        .iter()
                        .find(|(n, _)| *n == e.j)
                        .map(|&(_, k)| (k, e.pairs.len()))
                })
                .collect();
            strong.sort_by_key(|&(_, n)| std::cmp::Reverse(n));
            let anchor = strong.first().map(|&(k, _)| k);
            let frame_edges: Vec<FrameKeyframeEdge> = if keyframe {
                Vec::new()
            } else {
                edges
                    .iter()
                    .filter(|e| e.i == 0)
                    .filter_map(|e| {
                        let &(_, k) = kf_nodes.iter().find(|(n, _)| *n == e.j)?;
                        Some((k, e.pairs.clone(), e.weights.clone()))
                    })
                    .collect()
            };
            let linked = !keyframe && self.try_bridge(obs.index, &pose, &strong, frame_edges);
            if linked || (keyframe && self.has_loop) {
                let before = anchor.map(|k| self.pool.keyframes[k].pose);
                self.optimize_keyframes_global();
                // Move this frame with the keyframe it matched best.
                if let (Some(k), Some(b)) = (anchor, before) {
                    pose = self.pool.keyframes[k].pose * b.inverse() * pose;
                    if keyframe
                        && let Some(last) = self.pool.keyframes.last()
                        && last.id == obs.index
                    {
                        pose = last.pose;
                    }
                }
            }
        }
        let nfeat = obs.features.len();
        let keyframes_used = sel.iter().map(|&k| self.pool.keyframes[k].id).collect();
        self.last_kf_edge_inliers = kf_edge_inliers.iter().copied().max().unwrap_or(0);
        self.velocity = match (self.last_good, was_lost) {
            // The jump of a re-anchoring is no motion.
            _ if reanchored => None,
            (Some(last), false) if inliers >= self.cfg.velocity_min_inliers => {
                Some(pose * last.inverse())
            }
            // Dense-only frames and re-localizations keep the last feature-backed velocity.
            _ => self.velocity,
        };
        self.lost_frames = 0;
        self.prev = Some((obs, pose));
        self.last_good = Some(pose);
        self.lost = false;
        TrackResult {
            pose: to_output(&pose),
            status,
            inliers,
            features: nfeat,
            support,
            keyframe,
            keyframes_used,
            ms: t0.elapsed().as_secs_f64() * 1e3,
            ms_observe: (t_obs - t0).as_secs_f64() * 1e3,
            ms_match: (t_graph - t_obs).as_secs_f64() * 1e3 - ms_opt,
            ms_graph: ms_opt,
            reason: None,
            reanchored,
        }
    }

    fn initialize(&mut self, obs: Observation, t0: Instant) -> TrackResult {
        let origin = robust_centre(&obs.samples).unwrap_or_default();
        // T_obj_cam0: object axes = first camera axes, origin at the cloud centre.
        let pose = Se3::from_translation(-origin);
        self.pool.push(Keyframe {
            id: obs.index,
            obs: obs.clone(),
            pose,
            fixed: true,
        });
        let nfeat = obs.features.len();
        self.prev = Some((obs, pose));
        self.last_good = Some(pose);
        self.lost = false;
        TrackResult {
            pose: to_output(&pose),
            status: TrackStatus::Ok,
            inliers: 0,
            features: nfeat,
            support: 1.0,
            keyframe: true,
            keyframes_used: Vec::new(),
            ms: t0.elapsed().as_secs_f64() * 1e3,
            ms_observe: t0.elapsed().as_secs_f64() * 1e3,
            ms_match: 0.0,
            ms_graph: 0.0,
            reason: None,
            reanchored: false,
        }
    }

    /// Keeps this frame as a bridge in the global keyframe graph when it matched (with at least
    /// `loop_min_inliers` each) two keyframes that have no feature edge between them: a loop
    /// closure. `strong` lists `(keyframe position, inliers)`; `frame_edges` are the frame's
    /// `(keyframe position, pairs, weights)`. Returns `true` when a bridge was added.
    fn try_bridge(
        &mut self,
        id: usize,
        pose: &Se3,
        strong: &[(usize, usize)],
        frame_edges: Vec<FrameKeyframeEdge>,
    ) -> bool {
        if self.bridges.len() >= self.cfg.keyframes.max_keyframes {
            return false;
        }
        let mut new_pairs = Vec::new();
        for (x, &(ka, _)) in strong.iter().enumerate() {
            for &(kb, _) in &strong[x + 1..] {
                let (ida, idb) = (self.pool.keyframes[ka].id, self.pool.keyframes[kb].id);
                let key = (ida.min(idb), ida.max(idb));
                if self.loop_tried.contains(&key)
                    || self
                        .kf_edges
                        .iter()
                        .any(|(a, b, _, _)| (*a, *b) == key || (*b, *a) == key)
                {
                    continue;
                }
                new_pairs.push(key);
            }
        }
        if new_pairs.is_empty() {
            return false;
        }
        self.loop_tried.extend(new_pairs);
        let edges = frame_edges
            .into_iter()
            .filter(|(_, p, _)| p.len() >= 6)
            .map(|(k, p, w)| (self.pool.keyframes[k].id, p, w))
            .collect();
        self.bridges.push(Bridge {
            id,
            pose: *pose,
            edges,
        });
        self.has_loop = true;
        true
    }

    /// Re-optimizes all keyframe poses on the keyframe-keyframe feature edges (fixed keyframes
    /// stay put).
    fn optimize_keyframes_global(&mut self) {
        let kfs = &self.pool.keyframes;
        if kfs.len() < 3 {
            return;
        }
        let mut nodes: Vec<GraphNode> = kfs
            .iter()
            .map(|k| GraphNode {
                pose: k.pose,
                fixed: k.fixed,
                obs: &k.obs,
            })
            .collect();
        let nk = nodes.len();
        // Bridge frames keep no observation: with no dense pairs and no support computed the
        // optimizer never reads a node's `obs`, so they borrow the first keyframe's.
        for b in &self.bridges {
            nodes.push(GraphNode {
                pose: b.pose,
                fixed: false,
                obs: &kfs[0].obs,
            });
        }
        let mut edges: Vec<FeatureEdge> = self
            .kf_edges
            .iter()
            .filter(|(_, _, pairs, _)| pairs.len() >= 6)
            .filter_map(|(a, b, pairs, weights)| {
                Some(FeatureEdge {
                    i: self.pool.position(*a)?,
                    j: self.pool.position(*b)?,
                    pairs: pairs.clone(),
                    weights: weights.clone(),
                })
            })
            .collect();
        for (x, b) in self.bridges.iter().enumerate() {
            for (kid, pairs, weights) in &b.edges {
                if let Some(j) = self.pool.position(*kid) {
                    edges.push(FeatureEdge {
                        i: nk + x,
                        j,
                        pairs: pairs.clone(),
                        weights: weights.clone(),
                    });
                }
            }
        }
        let cfg = GraphConfig {
            iterations: self.cfg.global_iterations,
            support: false,
            ..self.cfg.graph
        };
        optimize(&mut nodes, &edges, &[], &cfg);
        let poses: Vec<Se3> = nodes.iter().map(|n| n.pose).collect();
        for (k, p) in self.pool.keyframes.iter_mut().zip(&poses) {
            if !k.fixed && p.is_finite() {
                k.pose = *p;
            }
        }
        for (b, p) in self.bridges.iter_mut().zip(&poses[nk..]) {
            if p.is_finite() {
                b.pose = *p;
            }
        }
    }

    /// Re-anchoring (see `TrackerConfig::reanchor_below_inliers`): the pose `T_obj_cam` that the
    /// keyframe agreeing with the most of `obs`'s features gives, when it overrules `estimate`
    /// ([`overrules`]).
    fn reanchor(&self, obs: &Observation, estimate: &Se3) -> Option<Se3> {
        let min_inl = self.cfg.reloc_min_inliers;
        if obs.features.len() < min_inl {
            return None;
        }
        let (k, (t_kf_new, pairs, _)) =
            self.best_keyframe_match(obs, 0..self.pool.len(), min_inl)?;
        let kf_pose = self.pool.keyframes[k].pose;
        let pose = kf_pose * t_kf_new;
        overrules(estimate, &pose, &kf_pose, &pairs, &self.cfg).then_some(pose)
    }

    /// The keyframe among `candidates` (pool positions, tried in order) whose unguided feature
    /// matches with `obs` give the most RANSAC inliers (at least `min_inliers`; the first of
    /// equals), with RANSAC's answer (`T_kf_new`, inlier pairs, weights).
    fn best_keyframe_match(
        &self,
        obs: &Observation,
        candidates: impl IntoIterator<Item = usize>,
        min_inliers: usize,
    ) -> Option<(usize, RansacPairs)> {
        let mut best: Option<(usize, RansacPairs)> = None;
        for k in candidates {
            let kf = &self.pool.keyframes[k];
            let m = match_features(&obs.features, &kf.obs.features, self.cfg.match_ratio);
            if let Some(r) = self.ransac_pairs(obs, &kf.obs, &m, min_inliers)
                && best.as_ref().is_none_or(|b| r.1.len() > b.1.1.len())
            {
                best = Some((k, r));
            }
        }
        best
    }

    /// Point pairs of matches `(index in a, index in b)` and their pose-graph weights (product
    /// of the two ends' frontal weights).
    fn weighted_pairs(
        &self,
        a: &Observation,
        b: &Observation,
        matches: &[(usize, usize)],
    ) -> (Vec<(Vec3, Vec3)>, Vec<f64>) {
        let pw = self.cfg.feature_frontal_power;
        let (fa, fb) = (&a.features, &b.features);
        let (pairs, mut weights): (Vec<(Vec3, Vec3)>, Vec<f64>) = matches
            .iter()
            .map(|&(i, j)| {
                let w = frontal_weight(&fa.points[i], &fa.normals[i], pw)
                    * frontal_weight(&fb.points[j], &fb.normals[j], pw);
                ((fa.points[i], fb.points[j]), w)
            })
            .unzip();
        // Relative weights (mean 1): the edge as a whole keeps its pull against the dense terms
        // even when every keypoint is seen obliquely.
        let mean = weights.iter().sum::<f64>() / weights.len().max(1) as f64;
        if mean > 0.0 {
            weights.iter_mut().for_each(|w| *w /= mean);
        }
        (pairs, weights)
    }

    /// RANSAC on matches `(index in a, index in b)`: `T_b_a`, the inlier point pairs and their
    /// weights.
    fn ransac_pairs(
        &self,
        a: &Observation,
        b: &Observation,
        matches: &[(usize, usize)],
        min_inliers: usize,
    ) -> Option<RansacPairs> {
        if matches.len() < min_inliers.max(3) {
            return None;
        }
        let corr: Vec<Correspondence> = matches
            .iter()
            .map(|&(i, j)| Correspondence {
                src: a.features.points[i],
                dst: b.features.points[j],
                src_normal: a.features.normals[i],
                dst_normal: b.features.normals[j],
            })
            .collect();
        let cfg = RansacConfig {
            min_inliers,
            seed: self.cfg.ransac.seed ^ (a.index as u64).wrapping_mul(0x9e37_79b9),
            ..self.cfg.ransac
        };
        let res = ransac_rigid(&corr, &cfg)?;
        let inl: Vec<(usize, usize)> = res.inliers.iter().map(|&k| matches[k]).collect();
        let (pairs, weights) = self.weighted_pairs(a, b, &inl);
        Some((res.transform, pairs, weights))
    }
}

/// Whether a keyframe's RANSAC pose `candidate` (`T_obj_cam` of the new frame, from `pairs` =
/// (point in the new frame, point in the keyframe at `kf_pose`), camera frames) should replace
/// the frame's `estimate`: it differs by more than `reanchor_min_deg` or `reanchor_min_m` (the
/// object origin in the camera), and `estimate` brings fewer than half of the pairs within
/// RANSAC's inlier distance of each other.
fn overrules(
    estimate: &Se3,
    candidate: &Se3,
    kf_pose: &Se3,
    pairs: &[(Vec3, Vec3)],
    cfg: &TrackerConfig,
) -> bool {
    let rot = so3::angle_between(&estimate.rotation, &candidate.rotation).to_degrees();
    let moved = (estimate.inverse().translation - candidate.inverse().translation).norm();
    if rot < cfg.reanchor_min_deg && moved < cfg.reanchor_min_m {
        return false;
    }
    let d2 = cfg.ransac.inlier_dist * cfg.ransac.inlier_dist;
    let explained = pairs
        .iter()
        .filter(|(a, b)| {
            (estimate.transform_point(a) - kf_pose.transform_point(b)).norm_squared() <= d2
        })
        .count();
    2 * explained < pairs.len()
}

fn to_output(t_obj_cam: &Se3) -> ObjectInCamera {
    Transform::from_se3(t_obj_cam.inverse())
}

/// Centre of a point cloud after dropping outliers: the mean of the points within three median
/// distances of the coordinate-wise median. `None` when empty.
pub fn robust_centre(points: &[Vec3]) -> Option<Vec3> {
    if points.is_empty() {
        return None;
    }
    let med = |k: usize| -> f64 {
        let mut v: Vec<f64> = points.iter().map(|p| p[k]).collect();
        let m = v.len() / 2;
        v.select_nth_unstable_by(m, |a, b| a.total_cmp(b));
        v[m]
    };
    let m = Vec3::new(med(0), med(1), med(2));
    let mut d: Vec<f64> = points.iter().map(|p| (p - m).norm()).collect();
    let mid = d.len() / 2;
    d.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    let thresh = 3.0 * d[mid].max(1e-6);
    let kept: Vec<&Vec3> = points
        .iter()
        .filter(|p| (*p - m).norm() <= thresh)
        .collect();
    Some(kept.iter().copied().sum::<Vec3>() / kept.len().max(1) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_keyframe_overrules_only_a_distant_estimate_that_misses_its_matches() {
        let cfg = TrackerConfig::default();
        // Object points on a can-like cylinder (radius 3.4 cm about the object z axis).
        let pts: Vec<Vec3> = (0..20)
            .map(|k| {
                let a = k as f64 * 0.3;
                Vec3::new(0.034 * a.cos(), 0.034 * a.sin(), -0.04 + 0.004 * k as f64)
            })
            .collect();
        // Camera in object, `yaw` radians about the object's axis.
        let cam_in_obj = |yaw: f64| {
            Se3::new(so3::exp(&Vec3::new(0.0, 0.0, yaw)), Vec3::zeros())
                * Se3::new(
                    so3::exp(&Vec3::new(1.2, 0.0, 0.0)),
                    Vec3::new(0.0, -0.5, 0.3),
                )
        };
        let pairs_of = |pts: &[Vec3], frame: &Se3, kf: &Se3| -> Vec<(Vec3, Vec3)> {
            pts.iter()
                .map(|p| {
                    (
                        frame.inverse().transform_point(p),
                        kf.inverse().transform_point(p),
                    )
                })
                .collect()
        };
        let truth = cam_in_obj(0.0);
        let kf = cam_in_obj(0.4);
        let pairs = pairs_of(&pts, &truth, &kf);
        // The same pose, or one 5 degrees off: nothing to re-anchor.
        assert!(!overrules(&truth, &truth, &kf, &pairs, &cfg));
        assert!(!overrules(&cam_in_obj(0.087), &truth, &kf, &pairs, &cfg));
        // Spun 40 degrees about the axis (what dense geometry cannot see): overruled.
        assert!(overrules(&cam_in_obj(0.7), &truth, &kf, &pairs, &cfg));
        // As far off, but the estimate explains the matches (points on the axis): kept.
        let axis: Vec<Vec3> = (0..10)
            .map(|k| Vec3::new(0.0, 0.0, 0.01 * k as f64))
            .collect();
        let on_axis = pairs_of(&axis, &truth, &kf);
        assert!(!overrules(&cam_in_obj(0.7), &truth, &kf, &on_axis, &cfg));
        // Moved 3 cm, no rotation: overruled.
        let shifted = Se3::from_translation(Vec3::new(0.03, 0.0, 0.0)) * truth;
        assert!(overrules(&shifted, &truth, &kf, &pairs, &cfg));
    }

    #[test]
    fn first_frame_defines_the_object_and_keyframe_api_checks_ids() {
        let cam = PinholeCamera::new(300.0, 300.0, 80.0, 60.0, 160, 120).expect("valid");
        let depth = Image::filled(160, 120, 0.5f32);
        let rgb = Image::from_fn(160, 120, |x, y| {
            let v = (128.0 + 100.0 * ((x as f64 * 0.3).sin() * (y as f64 * 0.2).cos())) as u8;
            [v, v, v]
        });
        let mask = Image::from_fn(160, 120, |x, y| {
            (40..120).contains(&x) && (30..90).contains(&y)
        });
        let mut t = Tracker::new(TrackerConfig::default());
        fn frame<'a>(
            rgb: &'a Image<[u8; 3]>,
            depth: &'a Image<f32>,
            mask: &'a Image<bool>,
            cam: &'a PinholeCamera,
        ) -> FrameInput<'a> {
            FrameInput {
                index: 0,
                rgb,
                depth,
                mask: Some(mask),
                camera: cam,
            }
        }
        let r = t.process(&frame(&rgb, &depth, &mask, &cam));
        assert_eq!(r.status, TrackStatus::Ok);
        assert!(r.keyframe);
        // Object origin: centre of the masked cloud, axes of the first camera.
        let p = r.pose.se3();
        assert!((p.rotation - sixdope_geom::Mat3::identity()).norm() < 1e-12);
        let c = cam.unproject(79.5, 59.5, 0.5);
        assert!(
            (p.translation - c).norm() < 0.01,
            "{:?} vs {c:?}",
            p.translation
        );
        // An empty mask: lost, with the last good pose.
        let empty = Image::filled(160, 120, false);
        let lost = t.process(&FrameInput {
            index: 1,
            ..frame(&rgb, &depth, &empty, &cam)
        });
        assert_eq!(lost.status, TrackStatus::Lost);
        assert_eq!(lost.pose, r.pose);
        assert!(lost.reason.expect("reason").contains("empty mask"));
        // The same view again re-localizes against keyframe 0.
        let again = t.process(&FrameInput {
            index: 2,
            ..frame(&rgb, &depth, &mask, &cam)
        });
        assert_eq!(again.status, TrackStatus::Relocalized);
        assert!((again.pose.se3().translation - p.translation).norm() < 2e-3);
        // Keyframe API.
        let moved = ObjectInCamera::from_se3(Se3::from_translation(Vec3::new(0.0, 0.0, 0.6)));
        t.set_keyframe_pose(0, moved, true)
            .expect("keyframe 0 exists");
        assert!(t.keyframes()[0].fixed);
        assert!((t.keyframes()[0].pose.translation.z + 0.6).abs() < 1e-12);
        assert!(matches!(
            t.set_keyframe_pose(7, moved, true),
            Err(TrackError::UnknownKeyframe(7))
        ));
        let bad = ObjectInCamera::from_se3(Se3::from_translation(Vec3::new(f64::NAN, 0.0, 0.0)));
        assert!(t.set_keyframe_pose(0, bad, false).is_err());
    }

    #[test]
    fn robust_centre_ignores_a_far_outlier() {
        let mut pts: Vec<Vec3> = (0..100)
            .map(|i| Vec3::new((i % 10) as f64 * 0.01, (i / 10) as f64 * 0.01, 0.5))
            .collect();
        let c0 = robust_centre(&pts).expect("non-empty");
        pts.push(Vec3::new(5.0, 5.0, 5.0));
        let c1 = robust_centre(&pts).expect("non-empty");
        assert!((c0 - c1).norm() < 1e-3);
        assert!((c0 - Vec3::new(0.045, 0.045, 0.5)).norm() < 1e-9);
        assert!(robust_centre(&[]).is_none());
    }
}
