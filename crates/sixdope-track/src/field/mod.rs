//! The Gaussian Object Field of 6DOPE-GS (paper Secs. 3.2-3.4): a 2D Gaussian Splatting model of
//! the object, built on the fly from the tracker's keyframes, optimized jointly with their poses
//! (se(3) deltas, keyframe 0 fixed as the gauge), with dynamic keyframe selection (icosahedron
//! anchors, largest mask per anchor, median + 3 MAD outlier rejection), opacity-percentile
//! pruning and a final pose refinement of every keyframe against the frozen field. The splats
//! hold albedo, lit in each view by a distant light fixed to the camera that is learnt with them
//! ([`FieldConfig::lr_light`]).
//!
//! Frames: "object" is the world frame of the splats; a keyframe pose is `T_cam_obj`
//! ([`sixdope_geom::ObjectInCamera`] as a bare [`Se3`]). Units are metres and radians.
//!
//! Use [`ObjectField`] directly (synchronous: [`ObjectField::run_round`]) or through a
//! [`FieldWorker`] that owns it in its own thread, receives keyframes over a channel and sends
//! refined poses back without ever blocking the tracker.

pub mod align;
mod init;
pub mod loss;
mod round;
pub mod selection;
pub mod worker;

#[cfg(test)]
mod tests;

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use sixdope_geom::{Image, PinholeCamera, Se3};
use sixdope_splat::{
    Backend, CameraLight, CpuBackend, RenderCamera, RenderOutput, Roi, SplatError, SplatModel,
};

pub use loss::LossWeights;
pub use worker::{FieldEvent, FieldWorker, WorkerConfig};

/// Errors of the object field.
#[derive(Debug, thiserror::Error)]
pub enum FieldError {
    /// A keyframe whose images disagree in size with each other or with its camera.
    #[error("keyframe {id}: {reason}")]
    BadKeyframe {
        /// Keyframe id.
        id: usize,
        /// What is wrong.
        reason: String,
    },
    /// A keyframe without enough valid depth inside its mask (it is skipped).
    #[error("keyframe {id} has only {valid} valid depth pixels inside its mask (need {needed})")]
    NoValidDepth {
        /// Keyframe id.
        id: usize,
        /// Valid masked depth pixels found.
        valid: usize,
        /// Minimum required ([`FieldConfig::min_valid_depth_pixels`]).
        needed: usize,
    },
    /// A keyframe id that was already added.
    #[error("keyframe {0} was already added")]
    DuplicateKeyframe(usize),
    /// A round cannot run yet (no keyframes, or no splats could be initialised).
    #[error("cannot run a round: {0}")]
    NotReady(String),
    /// The round produced NaN / diverged; it was dropped and the previous field kept.
    #[error("round dropped: {0}")]
    Diverged(String),
    /// An error of the rasterizer (bad camera or model).
    #[error("rasterizer: {0}")]
    Splat(#[from] SplatError),
    /// The worker thread is gone.
    #[error("the field worker thread has stopped")]
    WorkerGone,
}

/// Settings of the object field. Defaults suit a 640x480 RGB-D view of an object of about
/// 10-20 cm at 0.4-1 m and a CPU budget of a few seconds per round.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldConfig {
    /// Largest side (pixels) of the object-centric crop that is rendered; the ROI (mask bounding
    /// box plus margin) is downscaled to fit.
    pub max_crop: usize,
    /// Largest side (pixels) of the crop the Gauss-Newton pose alignment renders (finer than
    /// `max_crop`: at the training resolution the downsampled observation and the render
    /// disagree by a fraction of a pixel, which biases the pose).
    ///
    /// Finer crops, `max_crop` 160 with `align_crop` 320 (2026-12-25, a temporary switch, not
    /// kept; from exact poses the lowest error of `examples/field_floor.rs`, 1.73 mm against
    /// 2.06): `SIXDOPE_DATA=$D sixdope bench bench/synthetic-seeds.toml --only builtin-box-s12
    /// --sync` ADD 98.07 against 97.37 (`--no-field` 98.96, Chamfer distance 0.136 against
    /// 0.193 cm); `bench/synthetic.toml --sync` mean ADD 95.97 against 95.96 (box 98.28, builtin
    /// can 94.60, cracker box 94.49, tomato-soup can 96.51; `--no-field` 97.99 / 93.03 / 94.51
    /// / 96.82; Chamfer distance 0.108 against 0.158 cm) in 7.7 min against about 5. Not the
    /// default: asynchronous, the slower rounds land nothing that moves the synthetic suite
    /// (mean ADD 95.59, the same as `--no-field`, against 95.78; 37.5 ms per frame against
    /// 37.7, `--no-field` 33.8), and mustard0 (`bench/shared.toml --only mustard0`) falls to
    /// 94.19 against 94.47. With the opacity-entropy term as well (a later session of the same
    /// day, the same switch):
    /// `bench/synthetic.toml --sync` mean ADD 96.14 (box 98.31, builtin can 94.85, cracker box
    /// 94.62, tomato-soup can 96.80; Chamfer distance 0.118 cm) in 7.9 min, against 96.14 (97.85
    /// / 94.49 / 95.40 / 96.82; 0.115 cm) in 4.7 min at these crops; builtin-box-s12 `--sync`
    /// 98.36 against 98.06; the whole `bench/synthetic-seeds.toml --sync` 92.79 against 92.48.
    /// These crops are the synchronous mode's ([`Self::synchronous`]).
    pub align_crop: usize,
    /// Gauss-Newton after the Adam registration of a new view (kept when it lowers the loss).
    pub align_register: bool,
    /// Joint steps between Gauss-Newton passes over the trained views' poses (0: none).
    pub align_every: usize,
    /// Most views one Gauss-Newton pass of the joint phase aligns (0: every trained view), the
    /// least recently aligned first. Each alignment renders the view at `align_crop` a few
    /// times (0.1-0.2 s); over every trained view, the passes grew with the keyframes: on a
    /// synthetic box (`sixdope track ... --sync`, 40 keyframes, 22 trained views) they took
    /// 15 of the round's 29 s, 105 alignments. With 8 (and [`Self::max_register_per_round`]
    /// 8) that round took 13.8 s against 24.6-29.0, the rounds from 25 keyframes on 11-14 s
    /// instead of 12-29, ADD 97.02 against 97.06; the synchronous synthetic bench
    /// (`sixdope bench bench/synthetic.toml --sync`, 2026-12-22) mean ADD 95.96 against 95.93
    /// (box 98.01 / 97.97, builtin can 94.60 / 94.62, cracker box 94.87 / 94.89, tomato can
    /// 96.37 / 96.23), mean Chamfer distance 0.159 against 0.174 cm.
    pub align_max_views: usize,
    /// Settings of the Gauss-Newton pose alignment (registration and final refinement).
    pub align: align::AlignConfig,
    /// Margin added around the mask bounding box, as a fraction of its larger side.
    pub crop_margin: f64,
    /// Voxel size (metres) of the initial point cloud (one splat per voxel).
    pub init_voxel: f64,
    /// Pixel stride when back-projecting a keyframe's depth for initialisation.
    pub init_stride: usize,
    /// Initial opacity of new splats, in (0, 1).
    pub init_opacity: f64,
    /// Initial scale of a new splat as a multiple of the distance to its nearest neighbour in the
    /// voxel-downsampled cloud. Overlapping surfels make the front surface opaque: at 0.7 the
    /// far side of the object showed through between them and `depth / alpha` lay 1-7 mm behind
    /// the surface, which pulled the keyframe poses toward the camera (clean synthetic box:
    /// refined keyframe ADD 2.4 mm at 0.7, 1.75 mm at 1.3).
    pub init_scale_factor: f64,
    /// Keyframes with fewer valid depth pixels inside the mask are skipped.
    pub min_valid_depth_pixels: usize,
    /// Optimization steps (one keyframe view per step) of the joint splat + pose phase. At 150
    /// the keyframe rotations had not settled: over the eight 1 cm / 3 deg perturbations of the
    /// field tests, 300 steps lowered the mean rotation error after a round from 1.04 to 0.90
    /// deg, lower for every perturbation, with translation unchanged (3.17 / 3.15 mm), for 1.3x
    /// the round time (5.3 -> 6.8 s there). Exact poses drift a little more (0.71 -> 0.89 mm,
    /// 0.30 -> 0.35 deg after a round).
    ///
    /// Shorter rounds, so that more of them land beside the tracker, did not help (2026-12-25,
    /// every round at 120 steps, a temporary switch): `sixdope bench bench/synthetic.toml` mean
    /// ADD 95.70 (box 98.01, builtin can 93.46, cracker box 94.64, tomato-soup can 96.69; 3-15
    /// refined poses reached the tracker, against 3 at 300 steps) and 95.56 with
    /// `--opacity-entropy 0.001`, against 95.77 at 300 (three runs the same day; `--no-field`
    /// 95.59).
    pub iterations: usize,
    /// Joint steps of the last round of a run ([`ObjectField::run_final_round`]) when the field
    /// already has a round behind it.
    pub final_iterations: usize,
    /// Time for refining the keyframes that were neither added nor trained on in this round
    /// (they were refined in an earlier one); those left when it runs out keep their pose.
    pub refine_budget: Duration,
    /// Wall-clock budget of the last round of a run ([`ObjectField::run_final_round`]): when it
    /// runs out, views not yet registered stay out of the round, the joint phase stops, and the
    /// keyframes not yet refined keep the pose they have (the end of a run never waits long).
    pub final_budget: Duration,
    /// Pose-only steps per keyframe of the final refinement against the frozen field.
    pub refine_iterations: usize,
    /// Pose-only steps that register a newly selected view against the splats so far (on the
    /// pixels they cover) before the model grows from it. With no registration at all (this 0
    /// and `align_register` off; 2026-12-25, a temporary switch) the synthetic tomato-soup can's
    /// late keyframes turned about its axis as before: `sixdope bench bench/synthetic.toml
    /// --sync --only tomato` ADD 96.19 against 96.37, frames 275-299 11.9 deg off about the
    /// axis against 14.5 (`--no-field` 96.82, 4.7 deg).
    pub register_iterations: usize,
    /// Most new views one round registers and trains on (0: all), the nearest to the views
    /// already in the model first; the others are refined against the round's field like the
    /// views not selected and are trained on in a later round. Registration costs about 0.5-1
    /// s a view beside a busy tracker, and a round that registered every new view did not
    /// land: on a 1200-frame synthetic box (`sixdope track`, asynchronous) the second round
    /// began with 29 new keyframes, spent 14.7 s registering 16 of them and 17.4 s in its joint
    /// phase, and was still running when the 28-second sequence ended; the final round, with
    /// 48 new ones, spent its 10 s budget registering and never reached its joint phase.
    pub max_register_per_round: usize,
    /// A new view whose median point-to-plane distance to the splats so far is below this
    /// (metres; 0: always register) keeps its tracked pose instead of being registered. A
    /// partial model is biased where it is seen from a new side, and registering against it
    /// moved exact poses by 1-4.6 mm, each registered view passing its error on to the next
    /// through the splats grown from it (synthetic box, 8 views 45 degrees apart: 2.6 mm mean
    /// keyframe error after one round from exact poses, 0.7 mm with this at 1 mm); a view that
    /// already agrees that well has nothing to gain.
    pub register_skip_below: f64,
    /// A view kept at registration (it agreed with the model within `register_skip_below` and
    /// `register_skip_max_spill`) also keeps its pose through the joint phase (no Adam pose
    /// steps, no Gauss-Newton passes); only the final refinement may move it. Pose steps taken
    /// while the splats are still being fitted drift poses that were already right, and the
    /// splats then follow them: eight keyframes of the synthetic box sequence with RealSense-like
    /// noise at their exact poses moved 1.65 mm / 0.25 deg in a round (almost all towards
    /// their camera), 0.70 mm / 0.31 deg with this; the field tests' exact views 0.92 -> 0.15
    /// mm. Perturbed views are registered and move as before (the 1 cm / 3 deg test is
    /// unchanged). Benches: synthetic `--sync` mean ADD 94.85 -> 95.19, CD 0.180 -> 0.160;
    /// mustard0 unchanged.
    ///
    /// Holding more views did not help (2026-12-25, temporary switches, not kept; `sixdope bench
    /// bench/synthetic.toml --sync`, default mean ADD 95.96, `--no-field` 95.59; mustard0 is
    /// `bench/shared.toml --only mustard0`, default 94.38-94.54):
    /// - held views also skipping the round's final refinement: mean 95.30 (builtin can 92.81
    ///   against 94.60, tomato-soup can 96.17 against 96.37), mustard0 94.62;
    /// - a looser agreement test, 2 mm: mustard0 94.69; 3 mm with 3 % spill: mustard0 94.22.
    ///   On `bench/synthetic-seeds.toml --only builtin-box-s12 --sync` (97.37, `--no-field`
    ///   98.96) 2 mm gave 97.58 and 3 mm / 3 % with the refinement skipped 98.44 (mustard0
    ///   94.17);
    /// - new views more than 35 deg from every trained view (the first view of a new side,
    ///   registered against splats seen only at grazing angles) keeping their tracked pose
    ///   through the round they join: mean 95.91 (tomato-soup can 96.77, cracker box 94.25
    ///   against 94.87); the tomato can alone 96.83 at 30 deg (CD 0.258 cm), 96.72 at 45;
    ///   registering them on depth and silhouette only (no colour) and then holding them,
    ///   tomato 96.78 and cracker 94.27; so registered and not held, 96.52 and 94.72. Their
    ///   agreement does not tell the cases apart: median point-to-plane 0.7-1.6 mm on both
    ///   objects, the cracker box's keyframe 189 (5 mm off as tracked) at 1.05 mm.
    pub hold_agreeing_views: bool,
    /// ... and whose render spills out of the observed mask on at most this fraction of its
    /// pixels (beyond a 2-pixel margin). Point-to-plane distance cannot see a pose slid along
    /// the surface: on the synthetic box, views perturbed by 1 cm / 3 deg passed the depth test
    /// alone, kept their error, and the round ended at 6.4 mm / 4.0 deg (perturbation seed 13).
    pub register_skip_max_spill: f64,
    /// A registration after which the render spills out of the observed mask on a larger
    /// fraction of its pixels than before, by more than this, is taken as failed: the view
    /// keeps its tracked pose, is tried again after the other views, and failing again stays
    /// out of the round. Against a partial model, registration can slide a view to where the
    /// few pixels the model covers fit best (synthetic box, 1 cm / 3 deg perturbations: a view
    /// went from 10 to 17.8 mm while its spill rose from 0.16 to 0.26, and every later view was
    /// registered against splats grown from it).
    pub register_max_spill_growth: f64,
    /// Splat-only steps over the registered views after each registration in the first round,
    /// while the model is built view by view (it settles before the next view is registered
    /// against it).
    pub settle_iterations: usize,
    /// Splat learning rates (means in metres per step; `f_rest` matters only with
    /// [`Self::sh_degree`] 1).
    pub lr: sixdope_splat::LearningRates,
    /// Degree of the splats' spherical-harmonic colour: 0 (one colour per splat, the default)
    /// or 1 (colour linear in the viewing direction, which can follow shading that changes
    /// with the viewpoint, e.g. under a light that moves with the camera). Degree 1 is not the
    /// default because it has not measurably helped: on the synthetic bench (`sixdope bench
    /// bench/synthetic.toml [--sync] --sh-degree 1`) it gave mean ADD 95.72 synchronous
    /// against 95.71 with degree 0 (the tomato-soup can's turn about its axis better, the
    /// cracker box worse), and asynchronous 95.71 in two runs and 95.59 in a third against
    /// 95.59 (the difference is the builtin can, and depends on when the first round's poses
    /// land); on mustard0 (`bench/shared.toml --only mustard0`) ADD 91.86 against 91.83 and
    /// Chamfer distance 0.381 against 0.372 cm (2026-12-20). Synchronously it used to put
    /// surfaces inside the box's mesh (Chamfer distance 0.48-0.61 cm): the box's least-seen
    /// face grew thinner with degree 1 and the mesh fusion read the far side through it, which
    /// [`surface_depth`] no longer does (0.15 cm).
    pub sh_degree: u8,
    /// Learning rate (per step) of the scene's light, a distant light fixed in the camera
    /// frame ([`sixdope_splat::CameraLight`]): with it, the splats hold the albedo under the
    /// ambient light and each view multiplies it by `1 + max(0, n_c . w)`, so that a surface
    /// point may change brightness as the object turns in front of a camera whose lights stay
    /// put (a robot or a hand moving the object before a static camera). 0 leaves the light
    /// off (`w = 0`, colour fixed to the splats; `--no-light`). The light starts at `w = 0`
    /// and is learnt with the splats (Adam, no decay), in every round's joint phase and in the
    /// first round's settling steps.
    ///
    /// Without it, shading that moves over the surface as the object turns is baked into the
    /// splats' colour and pulls each view towards the viewpoints it was learnt from, most of all
    /// in a turn about a can's axis, which only colour holds. `sixdope synth` lights its scenes
    /// so (ambient 0.4, diffuse 0.7 from above, left and behind the camera: `w = 1.75 l`). On
    /// the synchronous synthetic bench (`sixdope bench bench/synthetic.toml --sync`, one run
    /// each, 2026-12-20; these runs repeat to the digit) the tomato-soup can's light came out
    /// within 3 deg of the truth, `|w|` 1.77 against 1.75; mean ADD 95.93 against 95.71 without
    /// the light (`--no-field` 95.59): box 97.97 / 97.73 (97.99), builtin can 94.62 / 94.75
    /// (93.03), cracker box 94.89 / 94.49 (94.51), tomato can 96.23 / 95.87 (96.82). The tomato
    /// can's refined keyframes over its first 140 frames: 1.40 mm ADD against 2.20 (tracked
    /// 1.89). The asynchronous bench is unchanged (95.59: its field returns its poses after the
    /// tracker is done). mustard0 (`bench/shared.toml --only mustard0`): ADD-S / ADD 95.58 /
    /// 91.76 against 95.59 / 91.83, Chamfer distance 0.362 against 0.372 cm. At 0.01 the can's
    /// light had not grown to its size by the end of the run (tomato can ADD 95.99).
    pub lr_light: f64,
    /// Adam steps on a new view's pose at its registration (before its Gauss-Newton
    /// alignment); off, only the alignment registers it.
    ///
    /// The three `pose_adam_*` switches take Adam's pose steps out of a round (registration,
    /// joint phase, refinement of new views), leaving the poses to the Gauss-Newton alignment.
    /// All stay on: on the synthetic data the Adam steps pull the views towards their cameras
    /// (`examples/field_floor.rs`), but on real depth they carry the corrections. Measured on
    /// 2026-12-25 (with a temporary switch in the command line, not kept): mustard0
    /// (`SIXDOPE_DATA=$D sixdope bench bench/shared.toml --only mustard0`, asynchronous) gave
    /// ADD 94.54, 94.41 and 94.45 with all on (refined keyframes 2.81-2.94 mm), 93.23 with
    /// all off (4.98 mm), 93.64 without them at registration (3.87 mm), 94.33 without them
    /// in the joint phase (2.93 mm), 94.22 without them in the refinement (3.37 mm). The
    /// synchronous synthetic bench (`sixdope bench bench/synthetic.toml --sync`, one run each)
    /// gained only with the joint phase's off, [`align::AlignConfig::median_depth`] and
    /// `max_crop` 192 together: mean ADD 96.26 against 95.96 (box 98.02 / 98.02, builtin can
    /// 95.89 / 94.60, cracker box 94.47 / 94.87, tomato-soup can 96.66 / 96.37; `--no-field`
    /// 95.59), Chamfer distance 0.113 against 0.158 cm; each of the three alone gave 95.51
    /// (joint off), 95.77 (crop 192), and all Adam off with the median depth 95.76 at crop 96,
    /// 96.13 at 192 (94.90 with the colour residual off as well). That combination costs
    /// mustard0 half a point (ADD 93.88 / 93.92 in two runs, refined keyframes 3.33-3.42 mm),
    /// and its slower rounds land none of the box's refined poses in the asynchronous
    /// synthetic bench (all off, median, 192: mean ADD 95.58 against 95.77 default).
    pub pose_adam_register: bool,
    /// Adam steps on the trained views' poses in the joint phase (see
    /// [`Self::pose_adam_register`]).
    pub pose_adam_joint: bool,
    /// Adam steps on the new views' poses in the final refinement against the frozen field
    /// (see [`Self::pose_adam_register`]); the views of earlier rounds get the Gauss-Newton
    /// alignment alone either way.
    pub pose_adam_refine: bool,
    /// Pose learning rate of the translation part, metres per step (0 freezes the poses).
    pub pose_lr_translation: f64,
    /// Pose learning rate of the rotation part, radians per step.
    pub pose_lr_rotation: f64,
    /// Loss weights.
    pub loss: LossWeights,
    /// Weight of the opacity-entropy term in the joint phase's splat updates
    /// ([`sixdope_splat::regularize::opacity_entropy`], per splat seen in the view; 0: off).
    ///
    /// Measured on 2026-12-25 (one run each; `D=$(realpath ../shared/data)`, `sixdope bench ...
    /// --opacity-entropy W --no-report --quiet`):
    /// - `examples/field_floor.rs` from exact poses (`--mm 0 --deg 0 --frames 0,8,...,296,298
    ///   --total 300 --batch 5 --seeds 1 --bias --entropy W`, 39 box keyframes): 2.14 mm
    ///   (camera-z -1.92, model +1.62 mm behind the surface) at 0; 1.84 mm (-1.39) at 1e-4;
    ///   1.68 mm (-1.18, model +1.05) at 1e-3; 1.74 mm at 1e-2; 1.68 mm at 0.1;
    /// - `SIXDOPE_DATA=$D sixdope bench bench/synthetic.toml --sync`: mean ADD 96.14 at 1e-3
    ///   (box 97.88, builtin can 94.49, cracker box 95.35, tomato-soup can 96.82; Chamfer
    ///   distance 0.117 cm), 96.17 at 1e-4 and at 1e-2 (tomato can 96.34 / 96.50), 95.71 with
    ///   the first round left out (1e-3), against 95.96 at 0 (98.02 / 94.60 / 94.87 / 96.37,
    ///   0.158 cm) and 95.59 with `--no-field`;
    /// - `bench/synthetic-seeds.toml --only builtin-box-s12 --sync`: 98.02 against 97.37
    ///   (`--no-field` 98.96); the same seeds' s11 97.46 against 97.37, s13 97.54 against 97.51;
    /// - asynchronous (the default): `bench/synthetic.toml` 95.63 at 1e-3 and at 1e-2 against
    ///   95.78 (the builtin can's one landed round, 93.20 against 93.78; the other three
    ///   within 0.01); `bench/synthetic-seeds.toml` 92.87 at 1e-3 against 92.88 (`--no-field`
    ///   92.90); mustard0 (`bench/shared.toml --only mustard0`) 94.39 at 1e-3 and 94.14 at 1e-2
    ///   against 94.44, Chamfer distance 0.301 / 0.295 against 0.299 cm.
    ///
    /// - the whole `bench/synthetic-seeds.toml --sync` (16 sequences, a later session of the
    ///   same day): mean ADD 92.48 at 1e-3 against 91.91 at 0 (`--no-field` 92.90), Chamfer
    ///   distance 0.138 against 0.182 cm; the box's seeds 97.48-98.02 against 97.15-97.51.
    ///
    /// Off by default ([`Self::default`]): it helps the synchronous mode and the field's own
    /// accuracy, but in the default asynchronous mode, where a 300-frame sequence lands one
    /// round, it gains nothing and costs the builtin can 0.6. The synchronous mode uses 1e-3
    /// ([`Self::synchronous`]). Back-face culling of the splats as
    /// well (a temporary switch in the rasterizer's projection, not kept): `field_floor` 1.60
    /// mm (1.75 with culling alone), box-s12 98.13, but `bench/synthetic.toml --sync` 95.79 and
    /// mustard0 94.13 / 94.15 in two runs.
    pub opacity_entropy: f64,
    /// Icosahedron subdivision level of the selection anchors (0: 12 vertices + 20 face centres).
    pub anchor_level: usize,
    /// Dynamic keyframe selection on; off (`--no-kf-selection`) trains on every keyframe.
    pub keyframe_selection: bool,
    /// Views whose loss exceeds `median + mad_k * MAD` are excluded from the update and flagged.
    pub mad_k: f64,
    /// Lower bound of the MAD as a fraction of the median loss, so that near-identical losses do
    /// not turn ordinary views into outliers: with the default `mad_k` a view is flagged only
    /// above 1.9 times the median loss. Views' losses differ by what they show (texture,
    /// grazing surfaces), and at 0.1 (1.3 times the median) sound views were left out of most
    /// updates: in the 1 cm / 3 deg field tests views 3-5 of seed 11 were flagged, and on the
    /// synthetic box sequence in `--sync` mode most new keyframes of every round were. 0.3
    /// still flags a view 3 cm / 15 deg off (field tests) and, over the eight 1 cm / 3 deg
    /// perturbations, took the mean error after a round from 3.15 mm / 0.90 deg to 2.48 mm /
    /// 0.68 deg (4.0x / 4.4x; every perturbation better); mustard0's refined keyframes from
    /// 6.4 to 5.0 mm ADD.
    pub mad_floor: f64,
    /// Density control every this many steps (densify + prune + caps); 0 disables it.
    pub density_every: usize,
    /// No densification after this fraction of the iterations.
    pub densify_until: f64,
    /// Mean positional gradient (loss per pixel of the crop) above which splats are densified.
    pub densify_grad: f64,
    /// Opacity-percentile pruning (6DOPE-GS): threshold tau of the 95th percentile. The
    /// field's most opaque surfels saturate (the final 95th percentile on mustard0 is 0.9998),
    /// so a tau below about 0.99 never triggers the pruning at all (0.3, 0.45, 0.6, 0.8 and
    /// 0.99 gave the same field); at 0.999 it prunes while the top is still forming. mustard0,
    /// one run each (`sixdope track ... --eval`, then `sixdope eval --gt-mesh`), pruning at
    /// every density step: Chamfer distance 0.416 cm at 0.6, 0.397 at 0.999, 0.396 at 0.9999
    /// (after ICP 0.303, 0.291, 0.282), ADD 91.83 / 91.79 / 91.79; the asynchronous synthetic
    /// bench was unchanged (CD 0.114 / 0.115, ADD 95.59 / 95.55), but the synchronous one, with
    /// its many rounds, lost on the cracker box (ADD 94.29 -> 93.34, CD 0.245 -> 0.302): see
    /// [`Self::prune_every`].
    pub prune_tau: f64,
    /// Steps between two opacity-percentile prunings (0: never). They run with density
    /// control, at the first density step at or after each multiple of this, so a value that
    /// is a multiple of [`Self::density_every`] prunes exactly at its multiples. At 200 (every
    /// second density step, once per 300-step round) the synchronous synthetic cracker box
    /// keeps its accuracy (ADD 94.51, CD 0.220 cm, against 94.29 / 0.245 with tau 0.6 and
    /// 93.34 / 0.302 pruning every 100 steps) and mustard0 its gain (CD 0.395 cm, ADD 91.84;
    /// one run each, `sixdope bench bench/synthetic.toml --sync --only cracker`).
    pub prune_every: usize,
    /// Fraction pruned per pruning step (5 %).
    pub prune_fraction: f64,
    /// `--vanilla-pruning`: prune by an absolute opacity threshold instead of the percentile.
    pub vanilla_pruning: bool,
    /// Absolute opacity threshold of vanilla pruning.
    pub vanilla_threshold: f64,
    /// Scale cap as a fraction of the object radius.
    pub max_scale_fraction: f64,
    /// Cap on the number of splats.
    pub max_splats: usize,
    /// A keyframe whose refined pose moves the model's centre by more than this (metres, in
    /// its camera) from where its pose before the round put it keeps its old pose (with a
    /// warning). The translation of `T_new * T_old^-1` would also count the lever arm of a
    /// turn about the object (9 deg at 0.65 m is about 100 mm), which kept every correction of
    /// a spin beyond about 4 deg out.
    ///
    /// On the synthetic data the refined poses lean towards their cameras (the colour term
    /// puts the model behind the surface: see `examples/field_floor.rs`). Keeping the model
    /// centre's distance along the camera ray from before the round (2026-12-25, a temporary
    /// switch, not kept) took that out (the example's 25 box keyframes, rounds of 5 from the
    /// tracker's poses: 1.02 -> 1.67 mm, camera-z -0.11 mm, against 2.37 mm and -1.53) and the
    /// synchronous synthetic bench's Chamfer distance from 0.158 to 0.122 cm, but not its ADD
    /// (`sixdope bench bench/synthetic.toml --sync`: mean 95.96 either way; box 97.83 against
    /// 98.02, builtin can 95.30 / 94.60, cracker box 94.55 / 94.87, tomato-soup can 96.18 /
    /// 96.37), and mustard0 lost (`bench/shared.toml --only mustard0`: ADD 93.92 against
    /// 94.38-94.54): on real depth the corrections along the ray are worth keeping. So are the
    /// others: keeping the whole centre position from before the round (the field correcting
    /// rotation only) made `bench/synthetic-seeds.toml --only builtin-box-s12 --sync` as good
    /// as the tracker alone (ADD 98.98 against 97.37, `--no-field` 98.96; Chamfer distance 0.091
    /// against 0.193 cm; refined keyframes 0.97 mm against 1.02 tracked, 3.59 / 2.56 by default)
    /// and cost mustard0 2.6 points (91.87); keeping only what exceeds 2 mm of each round's
    /// centre shift gave 98.65 and mustard0 93.01 (refined keyframes 5.42 mm against 2.90).
    pub max_pose_change_translation: f64,
    /// ... or by more than this rotation (radians). A tighter limit does not stop the drift of
    /// the synthetic tomato-soup can's late keyframes about its axis (about 11 deg as a group
    /// after frame 250, against 4 deg tracked alone): it comes in steps smaller than 4 deg a
    /// round. Measured 2026-12-25 with a temporary switch (`SIXDOPE_DATA=$D sixdope bench
    /// bench/synthetic.toml --sync --only tomato`): ADD 96.44 at 4 deg, 96.41 at 8, 96.37 at the
    /// default 20 (`--no-field` 96.82), the same poses as the default's up to frame 274;
    /// mustard0 (`bench/shared.toml --only mustard0`) 94.56 / 94.55 against 94.41-94.54.
    /// Nor does keeping only the part of each refined pose's change that the geometry
    /// determines (same bench, 2026-12-25, a temporary switch): the change, as a twist about
    /// the model's centre with the rotation scaled by its radius, was kept along each
    /// eigenvector of the depth and silhouette residuals' Gauss-Newton `H` at the refined pose
    /// with weight `l / (l + eps l_max)`. The can's turn about its axis is no clean null direction of that
    /// `H` (its smallest eigenvalue was 0.002-0.01 of the largest), and the tomato can's ADD
    /// was 96.26 at `eps` = 0.01, 96.24 at 0.1 and 96.84 at 1 (which keeps almost no change).
    pub max_pose_change_rotation: f64,
    /// Seed of the view order.
    pub seed: u64,
}

impl Default for FieldConfig {
    fn default() -> Self {
        Self {
            max_crop: 96,
            align_crop: 160,
            align_every: 50,
            align_max_views: 8,
            align_register: true,
            align: align::AlignConfig::default(),
            crop_margin: 0.1,
            init_voxel: 0.005,
            init_stride: 2,
            init_opacity: 0.8,
            init_scale_factor: 1.3,
            min_valid_depth_pixels: 100,
            iterations: 300,
            final_iterations: 50,
            refine_iterations: 8,
            refine_budget: Duration::from_secs(3),
            final_budget: Duration::from_secs(10),
            register_iterations: 30,
            max_register_per_round: 8,
            register_skip_below: 0.001,
            hold_agreeing_views: true,
            register_skip_max_spill: 0.01,
            register_max_spill_growth: 0.02,
            settle_iterations: 30,
            lr: sixdope_splat::LearningRates {
                means: 1e-4,
                quats: 2e-3,
                log_scales: 5e-3,
                opacity_logits: 5e-2,
                f_dc: 1e-2,
                f_rest: 2.5e-3,
            },
            sh_degree: 0,
            lr_light: 0.03,
            pose_adam_register: true,
            pose_adam_joint: true,
            pose_adam_refine: true,
            pose_lr_translation: 1e-3,
            pose_lr_rotation: 4e-3,
            loss: LossWeights::default(),
            opacity_entropy: 0.0,
            anchor_level: 0,
            keyframe_selection: true,
            mad_k: 3.0,
            mad_floor: 0.3,
            density_every: 100,
            densify_until: 0.7,
            densify_grad: 2e-4,
            prune_tau: 0.999,
            prune_fraction: 0.05,
            prune_every: 200,
            vanilla_pruning: false,
            vanilla_threshold: 0.05,
            max_scale_fraction: 0.1,
            max_splats: 50_000,
            max_pose_change_translation: 0.05,
            max_pose_change_rotation: 0.35,
            seed: 7,
        }
    }
}

impl FieldConfig {
    /// The settings of the synchronous mode (`sixdope track|bench|demo --sync`, the paper's
    /// mode, where the tracker waits for every round): [`Self::default`] with the opacity-entropy
    /// term on ([`Self::opacity_entropy`] 1e-3) and finer crops ([`Self::max_crop`] 160,
    /// [`Self::align_crop`] 320). Waiting, the tracker loses no frames to a slower round, so the
    /// rounds may spend the time the asynchronous default cannot (there, slower rounds land
    /// nothing on a 300-frame sequence; see [`Self::align_crop`]).
    ///
    /// Measured on 2026-12-25 (2 vCPUs, one run each; `D=$(realpath ../shared/data)`,
    /// `SIXDOPE_DATA=$D sixdope bench SUITE --sync --no-report --quiet`), mean ADD AUC and
    /// Chamfer distance against the default settings in `--sync` and against `--no-field`:
    /// - `bench/synthetic-seeds.toml` (16 sequences): 92.79, 0.113 cm (the entropy alone 92.48,
    ///   0.138 cm; neither 91.91, 0.182 cm; `--no-field` 92.90). Against the entropy alone 12 of
    ///   the 16 rose, every box seed by 0.3-0.6 (97.90-98.36 against 97.48-98.02, `--no-field`
    ///   98.23-98.96); the tomato-soup can's s11, lost and re-localized in every mode, fell to
    ///   75.95 (82.73; `--no-field` 80.63), its s12 rose to 92.59 (84.48; 90.25);
    /// - `bench/synthetic.toml`: 96.14 (box 98.31, builtin can 94.85, cracker box 94.62,
    ///   tomato-soup can 96.80; 0.118 cm) in 7.9 min, the entropy alone also 96.14 (97.85 / 94.49
    ///   / 95.40 / 96.82; 0.115 cm) in 4.7 min, neither 95.96 (0.158 cm), `--no-field` 95.59
    ///   (97.99 / 93.03 / 94.51 / 96.82).
    ///
    /// Peak memory rises with the crops' targets (`bench/synthetic-seeds.toml --sync`, the box
    /// and the cracker box: 495-707 MiB against 370-497), still bounded by the keyframe pool
    /// and the splat cap.
    pub fn synchronous() -> Self {
        Self {
            opacity_entropy: 1e-3,
            max_crop: 160,
            align_crop: 320,
            ..Self::default()
        }
    }
}

/// A keyframe as handed over by the tracker.
#[derive(Debug, Clone)]
pub struct KeyframeInput {
    /// The tracker's keyframe id (unique).
    pub id: usize,
    /// Colour image.
    pub rgb: Image<[u8; 3]>,
    /// Depth, metres (0 / non-finite = invalid).
    pub depth: Image<f32>,
    /// Object mask.
    pub mask: Image<bool>,
    /// Intrinsics (OpenCV) of the full image.
    pub camera: PinholeCamera,
    /// Current estimate of the object-in-camera pose `T_cam_obj`.
    pub t_cam_obj: Se3,
}

/// A keyframe inside the field: its crop at the rendered resolution and its current pose.
#[derive(Debug, Clone)]
pub(crate) struct Keyframe {
    pub id: usize,
    pub camera: PinholeCamera,
    pub roi: Roi,
    pub t_cam_obj: Se3,
    /// Number of mask pixels in the full image (selection criterion).
    pub mask_area: usize,
    pub target: loss::Target,
    /// A finer crop and its target for the Gauss-Newton pose alignment
    /// ([`FieldConfig::align_crop`]), when finer than the training crop.
    pub fine: Option<(Roi, loss::Target)>,
    /// Full-resolution input cut to the crop (`roi` at scale 1; its `camera` is the crop's),
    /// kept for initialisation of new splats and the mesh's colours.
    pub input: KeyframeInput,
    /// Pixel of the full image at the input crop's `(0, 0)`.
    pub input_origin: (usize, usize),
}

/// What a round did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RoundReport {
    /// Round number (1 = first).
    pub round: usize,
    /// Ids of the keyframes trained on: those selected, less the new views rejected at
    /// registration or left for a later round (out of time, failed registration,
    /// [`FieldConfig::max_register_per_round`]).
    pub selected: Vec<usize>,
    /// Ids of the new views that kept their tracked pose at registration: they already agreed
    /// with the splats so far ([`FieldConfig::register_skip_below`]).
    pub kept_at_registration: Vec<usize>,
    /// Ids of the views whose registration failed ([`FieldConfig::register_max_spill_growth`]),
    /// once per failure.
    pub registration_failures: Vec<usize>,
    /// Ids flagged as outliers (loss beyond median + k MAD): rejected at registration, excluded
    /// at their last evaluation in the joint phase, or beyond the threshold after refinement.
    /// Those rejected at registration or after refinement keep their previous pose.
    pub flagged: Vec<usize>,
    /// Refined `T_cam_obj` of every keyframe (id, pose).
    pub poses: Vec<(usize, Se3)>,
    /// Splats after the round.
    pub splats: usize,
    /// Mean per-view loss at the first and the last 10 % of the joint phase.
    pub loss_start: f64,
    /// See `loss_start`.
    pub loss_end: f64,
    /// Wall time of the round.
    pub duration: Duration,
    /// Warnings (e.g. skipped keyframes).
    pub warnings: Vec<String>,
    /// The scene's light after the round (camera frame, [`FieldConfig::lr_light`]).
    pub light: CameraLight,
}

/// The Gaussian Object Field: splats in the object frame plus the keyframes it was built from.
pub struct ObjectField {
    config: FieldConfig,
    keyframes: Vec<Keyframe>,
    model: SplatModel,
    /// The scene's light, camera frame ([`FieldConfig::lr_light`]).
    light: CameraLight,
    rounds: usize,
    /// Object centre (object frame) and radius (metres), from the initial cloud.
    centre: sixdope_geom::Vec3,
    radius: f64,
    /// Keyframes added since the last round.
    pending: usize,
    /// Once set, an ordinary round stops as if out of time ([`Self::set_stop_flag`]).
    stop: Option<Arc<AtomicBool>>,
    #[cfg(test)]
    pub(crate) inject_nan_at: Option<usize>,
    /// Ground-truth poses by keyframe index, for stage-wise error prints in tests.
    #[cfg(test)]
    pub(crate) debug_gt: Option<Vec<Se3>>,
}

impl ObjectField {
    /// An empty field.
    pub fn new(config: FieldConfig) -> Self {
        Self {
            config,
            keyframes: Vec::new(),
            model: SplatModel::new(),
            light: CameraLight::default(),
            rounds: 0,
            centre: sixdope_geom::Vec3::zeros(),
            radius: 0.0,
            pending: 0,
            stop: None,
            #[cfg(test)]
            inject_nan_at: None,
            #[cfg(test)]
            debug_gt: None,
        }
    }

    /// A flag that, once set (from another thread), makes the ordinary round in progress stop as
    /// a round out of time does: views not registered yet stay out, the joint phase ends, and
    /// keyframes not refined yet keep their pose. [`Self::run_final_round`] ignores it (it has
    /// its own budget). The worker sets it when the run ends, so that the end never waits for a
    /// whole ordinary round before the final one.
    pub fn set_stop_flag(&mut self, flag: Arc<AtomicBool>) {
        self.stop = Some(flag);
    }

    /// Whether the flag of [`Self::set_stop_flag`] is set.
    pub(crate) fn stop_requested(&self) -> bool {
        self.stop
            .as_ref()
            .is_some_and(|s| s.load(std::sync::atomic::Ordering::Relaxed))
    }

    /// The settings.
    pub fn config(&self) -> &FieldConfig {
        &self.config
    }

    /// Adds a keyframe. The first keyframe added is the fixed gauge (its pose is never changed).
    /// Fails (and the keyframe is not added) on mismatched sizes, a duplicate id, a non-finite
    /// pose, or too little valid depth inside the mask.
    pub fn add_keyframe(&mut self, kf: KeyframeInput) -> Result<(), FieldError> {
        if self.keyframes.iter().any(|k| k.id == kf.id) {
            return Err(FieldError::DuplicateKeyframe(kf.id));
        }
        let k = init::prepare_keyframe(kf, &self.config)?;
        self.keyframes.push(k);
        self.pending += 1;
        Ok(())
    }

    /// Number of keyframes held.
    pub fn num_keyframes(&self) -> usize {
        self.keyframes.len()
    }

    /// Keyframes added since the last round.
    pub fn pending_keyframes(&self) -> usize {
        self.pending
    }

    /// Rounds completed (dropped rounds do not count).
    pub fn rounds(&self) -> usize {
        self.rounds
    }

    /// The current splats (object frame).
    pub fn model(&self) -> &SplatModel {
        &self.model
    }

    /// The scene's light as learnt so far (camera frame; off unless [`FieldConfig::lr_light`]
    /// is positive).
    pub fn light(&self) -> &CameraLight {
        &self.light
    }

    /// Object centre (object frame, metres) and radius estimated from the keyframes' depth.
    pub fn bounds(&self) -> (sixdope_geom::Vec3, f64) {
        (self.centre, self.radius)
    }

    /// Current `T_cam_obj` of every keyframe (id, pose), in insertion order.
    pub fn keyframe_poses(&self) -> Vec<(usize, Se3)> {
        self.keyframes.iter().map(|k| (k.id, k.t_cam_obj)).collect()
    }

    /// Overrides the pose of keyframe `id` while no round has refined it yet (the tracker's
    /// pose graph moved it, or the tracker carried a round's correction onto it). Returns
    /// `false`, changing nothing, for an unknown id, a non-finite pose, or a keyframe a round
    /// already refined: the field owns those poses, and a tracker's message about such a
    /// keyframe can only be older than that round (asynchronous mode: the next round may have
    /// started with the keyframe before the message arrives).
    pub fn set_keyframe_pose(&mut self, id: usize, t_cam_obj: Se3) -> bool {
        let unrefined_from = self.keyframes.len() - self.pending.min(self.keyframes.len());
        match self
            .keyframes
            .iter_mut()
            .enumerate()
            .find(|(_, k)| k.id == id)
        {
            Some((i, k)) if t_cam_obj.is_finite() && i >= unrefined_from => {
                k.t_cam_obj = t_cam_obj;
                true
            }
            _ => false,
        }
    }

    /// Ids of the keyframes that dynamic selection would train on now.
    pub fn selected_keyframes(&self) -> Vec<usize> {
        round::select(self)
            .into_iter()
            .map(|i| self.keyframes[i].id)
            .collect()
    }

    /// Runs one training round now (synchronous): selection, joint splat + pose optimization with
    /// density control, then pose refinement of every keyframe against the frozen splats. On NaN
    /// or divergence the round is dropped: the previous splats and poses are kept and the error
    /// says why.
    pub fn run_round(&mut self) -> Result<RoundReport, FieldError> {
        let stop = self.stop.clone();
        round::run_round(self, self.config.iterations, None, stop.as_deref())
    }

    /// The last round of a run (on the keyframes that arrived since the previous one): as
    /// [`Self::run_round`] with at most [`FieldConfig::final_iterations`] joint steps, so that
    /// the end of a run does not wait for a full round, and within
    /// [`FieldConfig::final_budget`] of wall-clock time.
    pub fn run_final_round(&mut self) -> Result<RoundReport, FieldError> {
        let deadline = std::time::Instant::now() + self.config.final_budget;
        let iters = if self.rounds == 0 {
            self.config.iterations
        } else {
            self.config.final_iterations.min(self.config.iterations)
        };
        round::run_round(self, iters, Some(deadline), None)
    }

    /// Renders the field from `camera` at pose `t_cam_obj` (optionally only `roi`).
    pub fn render(
        &self,
        camera: &PinholeCamera,
        t_cam_obj: &Se3,
        roi: Option<Roi>,
    ) -> Result<RenderOutput, FieldError> {
        render_lit(&self.model, &self.light, camera, t_cam_obj, roi)
    }

    /// First-surface depth ([`surface_depth`], metres, 0 where the rendered opacity is below
    /// 0.5 or the front is too thin to be a surface) rendered at every keyframe's viewpoint over
    /// its crop (mask bounding box plus margin, full resolution), with the crop's intrinsics,
    /// pose `T_cam_obj` and the observed RGB of the crop: input for TSDF fusion of `mesh.ply`.
    pub fn keyframe_depths(&self) -> Result<Vec<RenderedKeyframe>, FieldError> {
        let mut out = Vec::with_capacity(self.keyframes.len());
        for k in &self.keyframes {
            let roi = Roi {
                scale: 1.0,
                ..k.roi
            };
            let r = self.render(&k.camera, &k.t_cam_obj, Some(roi))?;
            let camera = k.camera.crop(roi.x0, roi.y0, roi.width, roi.height);
            let (w, h) = r.alpha.size();
            let (iw, ih) = k.input.rgb.size();
            let rgb = Image::from_fn(w, h, |x, y| {
                let (xx, yy) = (
                    (roi.x0 + x)
                        .saturating_sub(k.input_origin.0)
                        .min(iw.saturating_sub(1)),
                    (roi.y0 + y)
                        .saturating_sub(k.input_origin.1)
                        .min(ih.saturating_sub(1)),
                );
                k.input.rgb[(xx, yy)]
            });
            out.push(RenderedKeyframe {
                id: k.id,
                camera,
                t_cam_obj: k.t_cam_obj,
                depth: surface_depth(&r, 0.5),
                alpha: r.alpha.map(|a| *a as f32),
                rgb,
            });
        }
        Ok(out)
    }

    /// Depth and colour rendered from virtual viewpoints around the object for TSDF fusion:
    /// one camera per icosahedron anchor (subdivision `level`) that lies within
    /// `max_angle` (radians) of some keyframe's viewing direction (views of surface no keyframe
    /// saw would see the splats' back sides), at the keyframes' median distance from the centre,
    /// looking at the centre, with a square image whose pixels cover about `pixel_m` metres at
    /// the centre's distance. Depth is the first-surface depth ([`surface_depth`], 0 where it
    /// finds no surface); colour is the rendered colour normalised by the opacity.
    pub fn virtual_depths(
        &self,
        level: usize,
        max_angle: f64,
        pixel_m: f64,
    ) -> Result<Vec<RenderedKeyframe>, FieldError> {
        let (c, r) = (self.centre, self.radius);
        if self.keyframes.is_empty() || r <= 0.0 || pixel_m.is_nan() || pixel_m <= 0.0 {
            return Ok(Vec::new());
        }
        let dirs: Vec<(sixdope_geom::Vec3, f64)> = self
            .keyframes
            .iter()
            .filter_map(|k| {
                let cam = k.t_cam_obj.inverse().translation;
                let d = (cam - c).norm();
                (d > r).then(|| ((cam - c) / d, d))
            })
            .collect();
        let dist: Vec<f64> = dirs.iter().map(|d| d.1).collect();
        let Some(d) = selection::median(&dist) else {
            return Ok(Vec::new());
        };
        let f = d / pixel_m;
        // The views need only the surface near the centre, not all of the outline.
        let size = ((2.6 * r * f / d).ceil() as usize).clamp(16, 1024);
        let half = (size as f64 - 1.0) / 2.0;
        let cam = PinholeCamera::new(f, f, half, half, size, size)
            .map_err(|e| FieldError::NotReady(format!("virtual camera: {e}")))?;
        let mut out = Vec::new();
        for (i, a) in selection::icosahedron_anchors(level).iter().enumerate() {
            let near = dirs
                .iter()
                .map(|(v, _)| v.dot(a).clamp(-1.0, 1.0).acos())
                .fold(f64::INFINITY, f64::min);
            if near > max_angle {
                continue;
            }
            let eye = c + a * d;
            let z = -a;
            let up = if z.z.abs() < 0.9 {
                sixdope_geom::Vec3::z()
            } else {
                sixdope_geom::Vec3::x()
            };
            let x = z.cross(&up).normalize();
            let y = z.cross(&x);
            let r_obj_cam = sixdope_geom::Mat3::from_columns(&[x, y, z]);
            let t_cam_obj = Se3::new(r_obj_cam, eye).inverse();
            let rend = self.render(&cam, &t_cam_obj, None)?;
            let rgb = Image::from_fn(size, size, |x, y| {
                let a = rend.alpha[(x, y)].max(1e-6);
                let col = rend.color[(x, y)];
                let q = |v: f64| ((v / a) * 255.0).round().clamp(0.0, 255.0) as u8;
                [q(col[0]), q(col[1]), q(col[2])]
            });
            out.push(RenderedKeyframe {
                id: usize::MAX - i,
                camera: cam,
                t_cam_obj,
                depth: surface_depth(&rend, 0.5),
                alpha: rend.alpha.map(|a| *a as f32),
                rgb,
            });
        }
        Ok(out)
    }

    /// The splats in the layout of `sixdope_io::gaussian_ply` (object frame), for
    /// `OUT/gaussians.ply`.
    pub fn export_ply(&self) -> sixdope_io::gaussian_ply::GaussianPlyData {
        export_ply(&self.model)
    }
}

/// Rendered opacity below which a ray holds (almost) no splat: where a fusion of the field's
/// renders may carve free space.
pub const EMPTY_BELOW_ALPHA: f32 = 0.05;

/// A keyframe (or virtual) viewpoint with the field's rendered depth, for mesh fusion.
#[derive(Debug, Clone)]
pub struct RenderedKeyframe {
    /// Keyframe id (virtual views: `usize::MAX - anchor index`).
    pub id: usize,
    /// Intrinsics of the rendered image (a keyframe's crop, or a virtual camera).
    pub camera: PinholeCamera,
    /// Pose `T_cam_obj`.
    pub t_cam_obj: Se3,
    /// Rendered surface depth ([`surface_depth`]), metres (0 = no surface).
    pub depth: Image<f32>,
    /// Rendered opacity in `[0, 1]`: near 0 only where no splat lies along the ray, so a fusion
    /// may carve free space there (and should not where the opacity is merely below the depth's
    /// 0.5 threshold: the field may be thin there, not empty).
    pub alpha: Image<f32>,
    /// The keyframe's observed colour over the same image (virtual views: the rendered
    /// colour), for vertex colours.
    pub rgb: Image<[u8; 3]>,
}

/// Renders `model` (object frame) from `camera` at `t_cam_obj`, unlit: the splats' albedo
/// ([`ObjectField::render`] and [`FieldWorker::render`] add the field's light).
pub fn render_model(
    model: &SplatModel,
    camera: &PinholeCamera,
    t_cam_obj: &Se3,
    roi: Option<Roi>,
) -> Result<RenderOutput, FieldError> {
    render_lit(model, &CameraLight::default(), camera, t_cam_obj, roi)
}

/// Renders `model` (object frame) from `camera` at `t_cam_obj` (optionally only `roi`), lit by
/// `light`.
pub(crate) fn render_lit(
    model: &SplatModel,
    light: &CameraLight,
    camera: &PinholeCamera,
    t_cam_obj: &Se3,
    roi: Option<Roi>,
) -> Result<RenderOutput, FieldError> {
    let mut cam = RenderCamera::new(*camera, *t_cam_obj)?.with_light(*light)?;
    if let Some(r) = roi {
        cam = cam.with_roi(r)?;
    }
    Ok(CpuBackend.forward(model, &cam)?.output)
}

/// The depth of the first surface along each pixel's ray, for mesh fusion, where the opacity is
/// at least `min_alpha` (else 0: no surface): the expected depth (`depth / alpha`, smooth across
/// splats) where it agrees with the median depth (the splat that takes the opacity past 0.5)
/// within [`SURFACE_DEPTH_AGREEMENT_M`]. Where they disagree, a thin front lets what lies behind
/// it show through and the expected depth blends the two surfaces, which would put a phantom
/// surface inside the object: the median depth is taken where it lies in front of the expected
/// one (the front reaches 0.5 opacity on its own), and no depth (0) where it lies behind (the
/// front is too thin to reach 0.5, and the median is the far side seen through it). Taking the
/// median there too put sheets of surface inside the synthetic box of the synchronous bench
/// with degree-1 colour (`sixdope bench bench/synthetic.toml --sync --sh-degree 1 --only
/// builtin-box`: Chamfer distance 0.483 cm, 0.152 without), and on mustard0 the Chamfer
/// distance went from 0.392-0.398 to 0.372 cm (`bench/shared.toml --only mustard0`).
pub fn surface_depth(r: &RenderOutput, min_alpha: f64) -> Image<f32> {
    let (w, h) = r.alpha.size();
    Image::from_fn(w, h, |x, y| {
        let a = r.alpha[(x, y)];
        if a < min_alpha {
            return 0.0;
        }
        let (expected, median) = (r.depth[(x, y)] / a, r.median_depth[(x, y)]);
        if (expected - median).abs() <= SURFACE_DEPTH_AGREEMENT_M {
            expected as f32
        } else if median < expected {
            median as f32
        } else {
            0.0
        }
    })
}

/// Largest difference (metres) between the expected and the median depth of a pixel for which
/// [`surface_depth`] keeps the expected one.
pub const SURFACE_DEPTH_AGREEMENT_M: f64 = 0.003;

/// Splats as `sixdope_io::gaussian_ply` data (same parametrisation: logits, log-scales, SH
/// coefficients, quaternions `(w, x, y, z)`; normals are the surfel normals). The degree-1 SH
/// (`f_rest_*`) are written for a model of degree 1.
pub fn export_ply(model: &SplatModel) -> sixdope_io::gaussian_ply::GaussianPlyData {
    let f3 = |v: &[f64; 3]| [v[0] as f32, v[1] as f32, v[2] as f32];
    sixdope_io::gaussian_ply::GaussianPlyData {
        positions: model.means.iter().map(f3).collect(),
        normals: (0..model.len())
            .map(|i| {
                let n = model.normal(i);
                [n.x as f32, n.y as f32, n.z as f32]
            })
            .collect(),
        f_dc: model.f_dc.iter().map(f3).collect(),
        f_rest: model.f_rest.iter().map(|f| f.map(|x| x as f32)).collect(),
        opacity: model.opacity_logits.iter().map(|&o| o as f32).collect(),
        scales: model
            .log_scales
            .iter()
            .map(|s| [s[0] as f32, s[1] as f32])
            .collect(),
        rotations: model
            .quats
            .iter()
            .map(|q| [q[0] as f32, q[1] as f32, q[2] as f32, q[3] as f32])
            .collect(),
    }
}
