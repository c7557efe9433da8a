//! ADD and ADD-S pose errors over a sequence and their AUC, as BundleSDF's `benchmark_ho3d.py`
//! computes them: a model-free tracker's poses live in its own object frame, so they are first
//! aligned to the ground truth at one reference frame, `pred_i' = pred_i * pred_0^-1 * gt_0`.

use std::collections::HashMap;

use rayon::prelude::*;
use sixdope_geom::{KdTree3, ObjectInCamera, Vec3};

use crate::{EvalError, auc::auc_voc};

/// The AUC threshold range of the field, metres: errors are scored over `[0, 0.1]`.
pub const AUC_MAX_M: f64 = 0.1;

/// Errors of one ground-truth frame. `None` when the frame has no prediction (a failure).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FrameError {
    /// The frame's file stem.
    pub stem: String,
    /// ADD: mean distance between corresponding model points under the GT and the aligned
    /// predicted pose, metres.
    pub add_m: Option<f64>,
    /// ADD-S: mean distance from each model point under the GT pose to the nearest model point
    /// under the aligned predicted pose, metres.
    pub adds_m: Option<f64>,
}

/// Scores of one sequence (the field reports AUCs per sequence, then averages sequences).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PoseReport {
    /// Ground-truth frames scored (every stem of the GT list; frames without GT never appear).
    pub frames: usize,
    /// Of those, frames without a prediction: they enter the AUCs as infinite errors.
    pub missing: usize,
    /// Predictions whose stem has no ground truth: skipped, as BundleSDF skips frames without GT.
    pub unmatched_predictions: usize,
    /// Stem of the reference frame used for the alignment `pred_i * pred_0^-1 * gt_0`, or `None`
    /// when alignment was turned off.
    pub reference_stem: Option<String>,
    /// ADD AUC over `[0, 0.1]` m, percent (see [`crate::auc::auc_voc`]).
    pub add_auc: f64,
    /// ADD-S AUC over `[0, 0.1]` m, percent.
    pub adds_auc: f64,
    /// Mean ADD over the frames that have a prediction, metres (missing frames are excluded here,
    /// but count as failures in the AUC).
    pub add_mean_m: f64,
    /// Mean ADD-S over the frames that have a prediction, metres.
    pub adds_mean_m: f64,
    /// Per-frame errors, in ground-truth order.
    pub per_frame: Vec<FrameError>,
}

/// The reference frame of the alignment: the first ground-truth stem (in the order given) that
/// also has a prediction, with both poses.
///
/// BundleSDF keeps only the frames with GT and aligns at the first of them (it requires a
/// prediction for every frame); taking the first GT frame that has a prediction is the same
/// whenever predictions are complete, and still defined when the tracker skipped the start.
pub fn reference_frame(
    gt: &[(String, ObjectInCamera)],
    pred: &[(String, ObjectInCamera)],
) -> Option<(String, ObjectInCamera, ObjectInCamera)> {
    let by_stem: HashMap<&str, &ObjectInCamera> =
        pred.iter().map(|(s, p)| (s.as_str(), p)).collect();
    gt.iter()
        .find_map(|(s, g)| by_stem.get(s.as_str()).map(|p| (s.clone(), *g, **p)))
}

/// Scores predicted poses against ground truth with fixed model points (object frame, metres).
pub struct PoseEvaluation {
    points: Vec<Vec3>,
    tree: KdTree3,
    align: bool,
}

impl PoseEvaluation {
    /// Prepares the scorer over the model points (e.g. YCB's `points.xyz`, or points sampled on
    /// the CAD mesh). Fails on an empty or non-finite set.
    pub fn new(model_points: Vec<Vec3>) -> Result<Self, EvalError> {
        if model_points.is_empty() {
            return Err(EvalError::Invalid("no model points".into()));
        }
        if let Some(i) = model_points
            .iter()
            .position(|p| !p.iter().all(|c| c.is_finite()))
        {
            return Err(EvalError::Invalid(format!(
                "model point {} is not finite",
                i + 1
            )));
        }
        let tree = KdTree3::new(&model_points)?;
        Ok(Self {
            points: model_points,
            tree,
            align: true,
        })
    }

    /// Turns the first-frame alignment on (default, for model-free trackers) or off (for
    /// predictions already in the ground-truth object frame, e.g. model-based methods).
    pub fn with_alignment(mut self, align: bool) -> Self {
        self.align = align;
        self
    }

    /// The model points, object frame, metres.
    pub fn model_points(&self) -> &[Vec3] {
        &self.points
    }

    /// ADD and ADD-S (metres) of one predicted pose against one GT pose (no alignment).
    ///
    /// Both are computed in the predicted object frame, which leaves distances unchanged:
    /// with `D = pred^-1 * gt`, ADD = mean |D p - p| and ADD-S = mean min_q |D p - q|, so one
    /// k-d tree over the model points serves every frame (BundleSDF builds one per frame over
    /// the predicted points and queries the GT points: the same numbers).
    pub fn errors(&self, gt: &ObjectInCamera, pred: &ObjectInCamera) -> (f64, f64) {
        let d = *(pred.inverse() * *gt).se3();
        let (mut add, mut adds) = (0.0, 0.0);
        for p in &self.points {
            let q = d.transform_point(p);
            add += (q - p).norm();
            adds += self.tree.nearest(&q).1;
        }
        let n = self.points.len() as f64;
        (add / n, adds / n)
    }

    /// Scores a sequence. `gt` and `pred` are `(stem, T_cam_obj)` lists (as
    /// `sixdope_io::pose::read_pose_dir` returns them); frames are matched by stem, scored in GT
    /// order. Fails when the GT list is empty, a stem repeats, or no prediction matches any GT
    /// stem (almost always a wrong folder or a naming mismatch).
    pub fn evaluate(
        &self,
        gt: &[(String, ObjectInCamera)],
        pred: &[(String, ObjectInCamera)],
    ) -> Result<PoseReport, EvalError> {
        if gt.is_empty() {
            return Err(EvalError::Invalid("no ground-truth poses".into()));
        }
        let mut by_stem: HashMap<&str, &ObjectInCamera> = HashMap::with_capacity(pred.len());
        for (s, p) in pred {
            if by_stem.insert(s.as_str(), p).is_some() {
                return Err(EvalError::Invalid(format!(
                    "prediction stem `{s}` appears twice"
                )));
            }
        }
        let mut gt_stems = std::collections::HashSet::with_capacity(gt.len());
        for (s, _) in gt {
            if !gt_stems.insert(s.as_str()) {
                return Err(EvalError::Invalid(format!(
                    "ground-truth stem `{s}` appears twice"
                )));
            }
        }
        let matched = gt
            .iter()
            .filter(|(s, _)| by_stem.contains_key(s.as_str()))
            .count();
        if matched == 0 {
            return Err(EvalError::NoCommonFrames {
                gt: gt.len(),
                pred: pred.len(),
                gt_example: gt[0].0.clone(),
                pred_example: pred.first().map(|p| p.0.clone()),
            });
        }
        let unmatched_predictions = pred
            .iter()
            .filter(|(s, _)| !gt_stems.contains(s.as_str()))
            .count();

        let (reference_stem, align) = if self.align {
            let (stem, g0, p0) =
                reference_frame(gt, pred).expect("a matched frame exists, checked above");
            // pred_i' = pred_i * (pred_0^-1 * gt_0): a fixed change of object frame.
            (Some(stem), Some(p0.inverse() * g0))
        } else {
            (None, None)
        };

        let per_frame: Vec<FrameError> = gt
            .par_iter()
            .map(|(stem, g)| {
                let (add_m, adds_m) = match by_stem.get(stem.as_str()) {
                    Some(p) => {
                        let aligned = match align {
                            Some(a) => **p * a,
                            None => **p,
                        };
                        let (a, s) = self.errors(g, &aligned);
                        (Some(a), Some(s))
                    }
                    None => (None, None),
                };
                FrameError {
                    stem: stem.clone(),
                    add_m,
                    adds_m,
                }
            })
            .collect();

        let add: Vec<f64> = per_frame
            .iter()
            .map(|f| f.add_m.unwrap_or(f64::INFINITY))
            .collect();
        let adds: Vec<f64> = per_frame
            .iter()
            .map(|f| f.adds_m.unwrap_or(f64::INFINITY))
            .collect();
        let mean = |v: &[f64]| {
            let (s, n) = v
                .iter()
                .filter(|e| e.is_finite())
                .fold((0.0, 0usize), |(s, n), e| (s + e, n + 1));
            s / n as f64
        };
        Ok(PoseReport {
            frames: gt.len(),
            missing: gt.len() - matched,
            unmatched_predictions,
            reference_stem,
            add_auc: auc_voc(&add, AUC_MAX_M),
            adds_auc: auc_voc(&adds, AUC_MAX_M),
            add_mean_m: mean(&add),
            adds_mean_m: mean(&adds),
            per_frame,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sixdope_geom::{Camera, Object, Se3, Transform, TriMesh, Vec6};

    fn pose(xi: [f64; 6]) -> ObjectInCamera {
        ObjectInCamera::from_se3(Se3::exp(&Vec6::from_row_slice(&xi)))
    }

    /// A wobbly camera-facing trajectory of `n` GT poses with stems 0..n.
    fn trajectory(n: usize) -> Vec<(String, ObjectInCamera)> {
        (0..n)
            .map(|i| {
                let f = i as f64 * 0.05;
                (
                    format!("{i:06}"),
                    pose([
                        0.1 * f.sin(),
                        0.05 * f.cos(),
                        0.6 + 0.1 * f,
                        f,
                        0.5 * f,
                        -0.3 * f,
                    ]),
                )
            })
            .collect()
    }

    fn cube_points() -> Vec<Vec3> {
        TriMesh::cuboid(Vec3::new(0.1, 0.07, 0.2))
            .sample_surface(1500, 3)
            .unwrap()
            .into_iter()
            .map(|p| p.0)
            .collect()
    }

    #[test]
    fn identical_and_frame_shifted_predictions_score_100() {
        let ev = PoseEvaluation::new(cube_points()).unwrap();
        let gt = trajectory(50);
        let r = ev.evaluate(&gt, &gt).unwrap();
        assert!(r.add_auc > 99.9999 && r.adds_auc > 99.9999, "{r:?}");
        assert_eq!((r.frames, r.missing, r.unmatched_predictions), (50, 0, 0));
        assert_eq!(r.reference_stem.as_deref(), Some("000000"));
        assert!(r.add_mean_m < 1e-12);
        // A model-free tracker's own object frame: pred_i = gt_i * X. Alignment removes X.
        let x: Transform<Object, Object> =
            Transform::from_se3(*pose([0.3, -0.2, 0.1, 1.0, 2.0, -0.5]).se3());
        let pred: Vec<_> = gt.iter().map(|(s, g)| (s.clone(), *g * x)).collect();
        let r = ev.evaluate(&gt, &pred).unwrap();
        assert!(r.add_auc > 99.9999 && r.adds_auc > 99.9999, "{r:?}");
        // Without the alignment the same predictions are all far off.
        let r = PoseEvaluation::new(cube_points())
            .unwrap()
            .with_alignment(false)
            .evaluate(&gt, &pred)
            .unwrap();
        assert!(r.add_auc < 1.0, "{}", r.add_auc);
        assert!(r.reference_stem.is_none());
    }

    #[test]
    fn constant_5cm_translation_scores_50() {
        let ev = PoseEvaluation::new(cube_points()).unwrap();
        let n = 1000;
        let gt = trajectory(n);
        // Frame 0 exact (so the alignment is the identity), every later frame 5 cm off along
        // the camera x axis: for a pure translation ADD is exactly 0.05 m.
        let shift: Transform<Camera, Camera> =
            Transform::from_se3(Se3::from_translation(Vec3::new(0.05, 0.0, 0.0)));
        let pred: Vec<_> = gt
            .iter()
            .enumerate()
            .map(|(i, (s, g))| (s.clone(), if i == 0 { *g } else { shift * *g }))
            .collect();
        let r = ev.evaluate(&gt, &pred).unwrap();
        for f in &r.per_frame[1..] {
            assert!((f.add_m.unwrap() - 0.05).abs() < 1e-12);
        }
        // By hand: sorted errors [0, .05 x (n-1)]: area = .05 * 2/n + .05 * 1 -> 50 + 100/n.
        let expect = 50.0 + 100.0 / n as f64;
        assert!(
            (r.add_auc - expect).abs() < 1e-6,
            "{} vs {expect}",
            r.add_auc
        );
        assert!((r.add_auc - 50.0).abs() < 0.2);
        assert!((r.add_mean_m - 0.05 * (n - 1) as f64 / n as f64).abs() < 1e-12);
        // ADD-S <= ADD always.
        assert!(r.adds_auc >= r.add_auc);
    }

    #[test]
    fn can_rotated_about_its_axis_is_symmetric_for_adds_only() {
        // A soup can: radius 3.4 cm, height 10 cm, axis z of its object frame.
        let can: Vec<Vec3> = TriMesh::cylinder(0.034, 0.10, 128)
            .sample_surface(3000, 11)
            .unwrap()
            .into_iter()
            .map(|p| p.0)
            .collect();
        let ev = PoseEvaluation::new(can).unwrap();
        let gt = trajectory(100);
        let spin: Transform<Object, Object> =
            Transform::from_se3(Se3::exp(&Vec6::new(0.0, 0.0, 0.0, 0.0, 0.0, 2.5)));
        let pred: Vec<_> = gt
            .iter()
            .enumerate()
            .map(|(i, (s, g))| (s.clone(), if i == 0 { *g } else { *g * spin }))
            .collect();
        let r = ev.evaluate(&gt, &pred).unwrap();
        eprintln!(
            "can spun 2.5 rad: ADD AUC {:.2}, ADD-S AUC {:.2}, ADD {:.2} cm, ADD-S {:.3} cm",
            r.add_auc,
            r.adds_auc,
            r.add_mean_m * 100.0,
            r.adds_mean_m * 100.0
        );
        assert!(r.adds_auc > 97.0, "ADD-S AUC {}", r.adds_auc);
        assert!(r.add_auc < 60.0, "ADD AUC {}", r.add_auc);
        // ADD by hand for side points: chord 2 r sin(2.5 / 2) = 6.46 cm; caps pull the mean down.
        assert!(
            r.add_mean_m > 0.04 && r.add_mean_m < 0.0646,
            "{}",
            r.add_mean_m
        );
        assert!(r.adds_mean_m < 0.003, "{}", r.adds_mean_m);
    }

    #[test]
    fn missing_predictions_are_failures_and_extra_ones_skipped() {
        let ev = PoseEvaluation::new(cube_points()).unwrap();
        let gt = trajectory(40);
        // Predict the first 30 frames exactly; 10 missing; plus 3 predictions without GT.
        let mut pred: Vec<_> = gt[..30].to_vec();
        pred.extend(trajectory(43)[40..].iter().cloned());
        let r = ev.evaluate(&gt, &pred).unwrap();
        assert_eq!((r.frames, r.missing, r.unmatched_predictions), (40, 10, 3));
        assert!((r.add_auc - 75.0).abs() < 1e-6, "{}", r.add_auc);
        assert!((r.adds_auc - 75.0).abs() < 1e-6);
        assert!(r.per_frame[35].add_m.is_none());
        assert!(r.add_mean_m < 1e-12);
        // The reference frame is the first GT frame with a prediction.
        let r = ev.evaluate(&gt, &gt[5..]).unwrap();
        assert_eq!(r.reference_stem.as_deref(), Some("000005"));
        assert_eq!(r.missing, 5);
    }

    #[test]
    fn errors_match_the_camera_frame_definitions_by_brute_force() {
        // BundleSDF: add = mean |pred p - gt p|; adi = mean over gt points of the distance to
        // the nearest predicted point, both in the camera frame.
        let pts = cube_points();
        let ev = PoseEvaluation::new(pts.clone()).unwrap();
        let gt = pose([0.05, -0.02, 0.6, 0.3, 0.2, 0.1]);
        let pred = pose([0.07, -0.01, 0.58, 0.5, 0.1, 0.0]);
        let g: Vec<Vec3> = pts.iter().map(|p| gt.transform_point(p)).collect();
        let q: Vec<Vec3> = pts.iter().map(|p| pred.transform_point(p)).collect();
        let add = g.iter().zip(&q).map(|(a, b)| (a - b).norm()).sum::<f64>() / pts.len() as f64;
        let adi = g
            .iter()
            .map(|a| {
                q.iter()
                    .map(|b| (a - b).norm())
                    .fold(f64::INFINITY, f64::min)
            })
            .sum::<f64>()
            / pts.len() as f64;
        let (e_add, e_adi) = ev.errors(&gt, &pred);
        assert!((e_add - add).abs() < 1e-12, "{e_add} vs {add}");
        assert!((e_adi - adi).abs() < 1e-12, "{e_adi} vs {adi}");
        assert!(adi < add && adi > 0.0);
    }

    #[test]
    fn bad_inputs_are_errors() {
        assert!(PoseEvaluation::new(vec![]).is_err());
        assert!(PoseEvaluation::new(vec![Vec3::new(f64::NAN, 0.0, 0.0)]).is_err());
        let ev = PoseEvaluation::new(cube_points()).unwrap();
        let gt = trajectory(5);
        assert!(ev.evaluate(&[], &gt).is_err());
        let renamed: Vec<_> = gt.iter().map(|(s, p)| (format!("frame_{s}"), *p)).collect();
        let e = ev.evaluate(&gt, &renamed).unwrap_err().to_string();
        assert!(e.contains("frame_000000") && e.contains("000000"), "{e}");
        let mut dup = gt.clone();
        dup.push(gt[0].clone());
        assert!(ev.evaluate(&gt, &dup).is_err());
        assert!(ev.evaluate(&dup, &gt).is_err());
    }
}
