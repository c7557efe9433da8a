//! One training round of the object field: selection, joint splat + keyframe-pose optimization
//! with MAD outlier rejection and density control, then pose refinement of every keyframe against
//! the frozen splats. Everything runs on copies and is committed only when the round succeeds.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use rand::SeedableRng;
use rand::seq::SliceRandom;
use sixdope_geom::{Se3, Vec3};
use sixdope_splat::density::{self, DensifyParams, GradStats};
use sixdope_splat::regularize::opacity_entropy;
use sixdope_splat::{
    Adam, AdamConfig, Backend, CameraLight, CpuBackend, RenderCamera, SplatAdam, SplatModel,
};

use super::align::{AlignConfig, agreement, align_pose};
use super::init::{apply_delta, centre_radius, grow};
use super::loss::{LossParts, LossWeights, view_loss};
use super::selection::{icosahedron_anchors, mad_threshold, select_keyframes, view_direction};
use super::{FieldError, Keyframe, ObjectField, RoundReport};

/// Poses start moving after this fraction of the joint iterations (the splats settle first).
const POSE_WARMUP: f64 = 0.1;

/// Matched depth pixels needed before a view's agreement with the model counts
/// ([`super::FieldConfig::register_skip_below`]): fewer, and it is registered.
const AGREE_MIN_PIXELS: usize = 50;
/// A round whose late loss exceeds this multiple of its early loss has diverged.
const DIVERGENCE_FACTOR: f64 = 3.0;

/// Indices (into the field's keyframes) of the views to train on: dynamic selection (always with
/// the fixed keyframe 0) or all of them.
pub(crate) fn select(field: &ObjectField) -> Vec<usize> {
    let n = field.keyframes.len();
    if !field.config.keyframe_selection || n == 0 {
        return (0..n).collect();
    }
    let centre = if field.radius > 0.0 {
        field.centre
    } else {
        // Before the first round: the centroid of the first keyframe's masked depth.
        let c = super::init::keyframe_cloud(&field.keyframes[0], &field.config);
        c.centroid().unwrap_or_else(Vec3::zeros)
    };
    let views: Vec<(Option<Vec3>, usize)> = field
        .keyframes
        .iter()
        .map(|k| (view_direction(&k.t_cam_obj, &centre), k.mask_area))
        .collect();
    let mut sel = select_keyframes(&views, &icosahedron_anchors(field.config.anchor_level));
    if !sel.contains(&0) {
        sel.insert(0, 0);
    }
    sel
}

/// Per-keyframe pose state: a twist `delta = [rho; phi]` about the object centre, expressed in
/// the camera frame (`T = S exp(delta) S^-1 T0`, `S` the translation to the centre's camera
/// coordinates `p = T0 c`), so that translation and rotation of the object decouple; Adam on
/// each part with its own learning rate.
struct PoseState {
    delta: [f64; 6],
    pivot: Vec3,
    adam_t: Adam,
    adam_r: Adam,
}

impl PoseState {
    fn new(t0: &Se3, centre: &Vec3) -> Self {
        Self {
            delta: [0.0; 6],
            pivot: t0.transform_point(centre),
            adam_t: Adam::new(3, AdamConfig::default()),
            adam_r: Adam::new(3, AdamConfig::default()),
        }
    }

    /// The pose for the current delta.
    fn pose(&self, t0: &Se3) -> Se3 {
        let s = Se3::from_translation(self.pivot);
        s * apply_delta(&(s.inverse() * *t0), &self.delta)
    }

    /// One step from `g`, the gradient for the left camera twist (`xi_L = Ad_S delta`, so
    /// `g_rho = g_rho_L` and `g_phi = g_phi_L - p x g_rho_L`).
    fn step(&mut self, g: &sixdope_geom::Vec6, lr_t: f64, lr_r: f64) -> Result<(), FieldError> {
        let gr_l = Vec3::new(g[0], g[1], g[2]);
        let gphi = Vec3::new(g[3], g[4], g[5]) - self.pivot.cross(&gr_l);
        let (gt, gr) = ([gr_l.x, gr_l.y, gr_l.z], [gphi.x, gphi.y, gphi.z]);
        let (t, r) = self.delta.split_at_mut(3);
        self.adam_t.step(t, &gt, lr_t)?;
        self.adam_r.step(r, &gr, lr_r)?;
        Ok(())
    }
}

fn camera_for(k: &Keyframe, pose: &Se3, light: &CameraLight) -> Result<RenderCamera, FieldError> {
    Ok(RenderCamera::new(k.camera, *pose)?
        .with_roi(k.roi)?
        .with_light(*light)?)
}

/// A forward render with its loss and per-pixel gradients, ready for the backward pass.
struct Evaluated {
    parts: LossParts,
    cam: RenderCamera,
    rendered: sixdope_splat::Rendered<sixdope_splat::CpuSaved>,
    og: Option<sixdope_splat::OutputGrads>,
}

impl Evaluated {
    fn backward(&self, model: &SplatModel) -> Result<sixdope_splat::Gradients, FieldError> {
        let og = self
            .og
            .as_ref()
            .ok_or_else(|| FieldError::Diverged("no output gradients".into()))?;
        Ok(CpuBackend.backward(model, &self.cam, &self.rendered, og)?)
    }
}

/// Renders keyframe `k` at `pose` and computes its loss (and its per-pixel gradients).
fn evaluate(
    model: &SplatModel,
    light: &CameraLight,
    k: &Keyframe,
    pose: &Se3,
    wts: &LossWeights,
    with_grad: bool,
) -> Result<Evaluated, FieldError> {
    let cam = camera_for(k, pose, light)?;
    let rendered = CpuBackend.forward(model, &cam)?;
    let (parts, og) = view_loss(&rendered.output, &k.target, wts, with_grad);
    if !parts.total.is_finite() {
        return Err(FieldError::Diverged(format!(
            "non-finite loss on keyframe {}",
            k.id
        )));
    }
    Ok(Evaluated {
        parts,
        cam,
        rendered,
        og,
    })
}

fn diverged(e: sixdope_splat::SplatError) -> FieldError {
    FieldError::Diverged(e.to_string())
}

#[cfg(test)]
fn debug_errors(field: &ObjectField, stage: &str, poses: &[Se3]) {
    if let Some(gt) = &field.debug_gt {
        let e: Vec<String> = poses
            .iter()
            .zip(gt)
            .map(|(p, g)| {
                let r = *p * g.inverse();
                format!(
                    "{:.1}/{:.2}",
                    (p.translation - g.translation).norm() * 1e3,
                    r.angle().to_degrees()
                )
            })
            .collect();
        eprintln!("STAGE {stage}: {}", e.join(" "));
    }
}
#[cfg(not(test))]
fn debug_errors(_: &ObjectField, _: &str, _: &[Se3]) {}

/// The round itself (see [`ObjectField::run_round`]). With a `deadline`, registration, the joint
/// phase and the pose refinement each stop when it has passed (what is left keeps its pose); a
/// set `stop` flag counts as a passed deadline.
pub(crate) fn run_round(
    field: &mut ObjectField,
    iterations: usize,
    deadline: Option<Instant>,
    stop: Option<&AtomicBool>,
) -> Result<RoundReport, FieldError> {
    let start = Instant::now();
    let late_now = || {
        deadline.is_some_and(|d| Instant::now() >= d)
            || stop.is_some_and(|s| s.load(Ordering::Relaxed))
    };
    let cfg = field.config.clone();
    let n_kf = field.keyframes.len();
    if n_kf == 0 {
        return Err(FieldError::NotReady("no keyframes".into()));
    }
    let selected = select(field);
    let mut report = RoundReport {
        round: field.rounds + 1,
        selected: selected.iter().map(|&i| field.keyframes[i].id).collect(),
        ..Default::default()
    };

    // Splats: start from the current field and add the surface of the new keyframes.
    let mut model = field.model.clone();
    let new_from = n_kf - field.pending.min(n_kf);
    let grow_from: Vec<usize> = if model.is_empty() {
        vec![0]
    } else {
        (new_from..n_kf).collect()
    };
    let added = grow(&model, &field.keyframes, &grow_from, &cfg);
    model.extend(&added);
    if model.is_empty() {
        return Err(FieldError::NotReady(
            "no splats could be initialised from the keyframes' depth".into(),
        ));
    }
    density::cap_count(&mut model, cfg.max_splats);
    let (centre, radius) =
        centre_radius(&model.means).ok_or_else(|| FieldError::NotReady("no splats".into()))?;
    let max_scale = cfg.max_scale_fraction * radius;
    density::cap_scales(&mut model, max_scale)?;

    // The scene's light ([`super::FieldConfig::lr_light`]), learnt with the splats.
    let mut light = field.light;
    let mut light_adam = Adam::new(3, AdamConfig::default());
    let orig: Vec<Se3> = field.keyframes.iter().map(|k| k.t_cam_obj).collect();
    let mut base = orig.clone();

    // Register the selected views the model has not seen yet, nearest first, each against the
    // splats so far (pose only, on the pixels the model covers), then grow the model from it.
    let first = field.model.is_empty();
    let mut known: Vec<usize> = if first {
        vec![0]
    } else {
        selected.iter().copied().filter(|&i| i < new_from).collect()
    };
    let mut todo: Vec<usize> = selected
        .iter()
        .copied()
        .filter(|i| !known.contains(i))
        .collect();
    let dir = |i: usize| view_direction(&orig[i], &centre).unwrap_or_else(Vec3::z);
    let reg_wts = LossWeights {
        mask: 0.0,
        distortion: 0.0,
        covered_only: true,
        ..cfg.loss
    };
    if first && !todo.is_empty() {
        settle(&mut model, &mut light, field, &known, &base, &cfg)?;
    }
    // Views kept at registration, whose poses the joint phase holds (`hold_agreeing_views`).
    let mut held: Vec<usize> = Vec::new();
    let mut reg_losses: Vec<f64> = Vec::new();
    let mut rejected: Vec<usize> = Vec::new();
    let mut unregistered: Vec<usize> = Vec::new();
    // Views whose registration failed (see below), tried once more after the others.
    let mut deferred: Vec<usize> = Vec::new();
    let mut retrying = false;
    // New views taken up for registration (retries of deferred ones not counted again).
    let mut attempts = 0usize;
    while !todo.is_empty() || (!retrying && !deferred.is_empty()) {
        if todo.is_empty() {
            retrying = true;
            todo.append(&mut deferred);
        }
        // Out of time, or enough new views for one round: the views not registered yet stay
        // out of this round (refined against its field, trained on in a later one).
        let out_of_time = late_now();
        let enough =
            !first && cfg.max_register_per_round > 0 && attempts >= cfg.max_register_per_round;
        if out_of_time || enough {
            todo.append(&mut deferred);
            if out_of_time {
                report.warnings.push(format!(
                    "{} views not registered: round out of time",
                    todo.len()
                ));
            }
            unregistered.append(&mut todo);
            break;
        }
        let (j, _) = todo
            .iter()
            .enumerate()
            .map(|(j, &i)| {
                let best = known
                    .iter()
                    .map(|&k| dir(k).dot(&dir(i)))
                    .fold(f64::NEG_INFINITY, f64::max);
                (j, best)
            })
            .fold((0, f64::NEG_INFINITY), |a, b| if b.1 > a.1 { b } else { a });
        let v = todo.remove(j);
        if !retrying {
            attempts += 1;
        }
        let k = &field.keyframes[v];
        // A view that already agrees with the splats so far keeps its tracked pose.
        let register = v != 0 && cfg.register_iterations > 0;
        let agreement_at = |p: &Se3| {
            agreement(
                &model,
                &light,
                k,
                p,
                cfg.align.max_depth_gap,
                AGREE_MIN_PIXELS,
            )
        };
        let before = if register {
            agreement_at(&base[v])?
        } else {
            None
        };
        let agrees = cfg.register_skip_below > 0.0
            && before.is_some_and(|a| {
                a.median_residual < cfg.register_skip_below
                    && a.spill <= cfg.register_skip_max_spill
            });
        if agrees {
            report.kept_at_registration.push(k.id);
            if cfg.hold_agreeing_views {
                held.push(v);
            }
        }
        let registered = register && !agrees;
        let start = base[v];
        let loss = if registered {
            let (p, l) = refine_pose_adam(
                &model,
                &light,
                k,
                &base[v],
                &reg_wts,
                &centre,
                if cfg.pose_adam_register {
                    cfg.register_iterations
                } else {
                    0
                },
                (cfg.pose_lr_translation, cfg.pose_lr_rotation),
            )?;
            base[v] = p;
            if cfg.align_register && cfg.align.iterations > 0 {
                // Gauss-Newton on the pixels the partial model covers (misses cost nothing).
                let ac = AlignConfig {
                    miss_cost: 0.0,
                    ..cfg.align
                };
                let g = align_pose(&model, &light, k, &base[v], &ac)?.0;
                let lg = evaluate(&model, &light, k, &g, &reg_wts, false)?
                    .parts
                    .total;
                if lg <= l {
                    base[v] = g;
                    lg
                } else {
                    l
                }
            } else {
                l
            }
        } else {
            evaluate(&model, &light, k, &base[v], &reg_wts, false)?
                .parts
                .total
        };
        // A registration that made the render spill further out of the observed mask slid the
        // view to a wrong fit of the partial model (occluded pixels spill before and after
        // alike): it keeps its tracked pose and waits until the other views are in the model;
        // failing again, it stays out of this round (refined against the final field like the
        // views not selected).
        if registered {
            let after = agreement_at(&base[v])?;
            let failed = match (before, after) {
                (Some(b), Some(a)) => a.spill > b.spill + cfg.register_max_spill_growth,
                (Some(_), None) => true,
                _ => false,
            };
            if failed {
                base[v] = start;
                if retrying {
                    report.warnings.push(format!(
                        "keyframe {}: registration against the partial model failed twice \
                         (its render left the mask); not used in this round",
                        k.id
                    ));
                    unregistered.push(v);
                } else {
                    deferred.push(v);
                }
                report.registration_failures.push(k.id);
                continue;
            }
        }
        reg_losses.push(loss);
        // A view that disagrees with the model so far (median + k MAD) neither grows it nor
        // takes part in the joint phase.
        if v != 0 && mad_threshold(&reg_losses, cfg.mad_k, cfg.mad_floor).is_some_and(|t| loss > t)
        {
            rejected.push(v);
            continue;
        }
        if first {
            let mut tmp = k.clone();
            tmp.t_cam_obj = base[v];
            let add = grow(&model, std::slice::from_ref(&tmp), &[0], &cfg);
            model.extend(&add);
        }
        known.push(v);
        // While the model is built from the registered views (first round), let the splats
        // settle on them before the next one is registered against them.
        if first {
            settle(&mut model, &mut light, field, &known, &base, &cfg)?;
        }
    }
    let selected: Vec<usize> = selected
        .iter()
        .copied()
        .filter(|i| !rejected.contains(i) && !unregistered.contains(i))
        .collect();
    report.selected = selected.iter().map(|&i| field.keyframes[i].id).collect();
    debug_errors(field, "registered", &base);
    density::cap_count(&mut model, cfg.max_splats);
    let (centre, radius) =
        centre_radius(&model.means).ok_or_else(|| FieldError::NotReady("no splats".into()))?;
    let max_scale = cfg.max_scale_fraction * radius;
    density::cap_scales(&mut model, max_scale)?;
    let mut poses: Vec<PoseState> = (0..n_kf)
        .map(|i| PoseState::new(&base[i], &centre))
        .collect();
    let mut adam = SplatAdam::new(model.len(), cfg.lr, AdamConfig::default());
    let mut stats = GradStats::new(model.len());
    let mut losses = vec![f64::NAN; n_kf];
    let mut last_flagged = vec![false; n_kf];
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed ^ field.rounds as u64);
    let mut order: Vec<usize> = Vec::new();
    let iters = iterations;
    let (mut early, mut n_early, mut late, mut n_late) = (0.0, 0usize, 0.0, 0usize);
    let tenth = (iters / 10).max(1);

    let mut losses_run: Vec<f64> = Vec::with_capacity(iters);
    // Step after which each view was last aligned by a Gauss-Newton pass (0: not yet).
    let mut aligned_at = vec![0usize; n_kf];
    for it in 0..iters {
        if it > 0 && late_now() {
            report.warnings.push(format!(
                "joint phase stopped after {it} of {iters} steps: out of time"
            ));
            break;
        }
        if order.is_empty() {
            order = selected.clone();
            order.shuffle(&mut rng);
        }
        let v = order.pop().unwrap_or(0);
        let k = &field.keyframes[v];
        let pose = poses[v].pose(&base[v]);
        #[cfg(test)]
        if field.inject_nan_at == Some(it) {
            model.f_dc[0][0] = f64::NAN;
        }
        model.validate().map_err(diverged)?;
        let ev = evaluate(&model, &light, k, &pose, &cfg.loss, true)?;
        let parts = ev.parts;
        losses[v] = parts.total;
        losses_run.push(parts.total);
        let sel_losses: Vec<f64> = selected.iter().map(|&i| losses[i]).collect();
        if let Some(t) = mad_threshold(&sel_losses, cfg.mad_k, cfg.mad_floor)
            && parts.total > t
        {
            last_flagged[v] = true;
            continue;
        }
        last_flagged[v] = false;
        let mut grads = ev.backward(&model)?;
        opacity_entropy(&model, &mut grads.splats, cfg.opacity_entropy).map_err(diverged)?;
        let frac = it as f64 / iters.max(1) as f64;
        let decay = 0.1f64.powf(frac);
        adam.lr.means = cfg.lr.means * decay;
        stats.add(&grads.splats).map_err(diverged)?;
        adam.step(&mut model, &grads.splats).map_err(diverged)?;
        step_light(&mut light, &mut light_adam, &grads.light, cfg.lr_light)?;
        if cfg.pose_adam_joint && v != 0 && frac >= POSE_WARMUP && !held.contains(&v) {
            poses[v].step(
                &grads.camera,
                cfg.pose_lr_translation * decay,
                cfg.pose_lr_rotation * decay,
            )?;
        }
        density::cap_scales(&mut model, max_scale)?;
        // Gauss-Newton pass: every trained view's pose against the current splats (the
        // alternation converges where Adam's small pose steps stall).
        if cfg.align_every > 0
            && cfg.align.iterations > 0
            && (it + 1) % cfg.align_every == 0
            && it + 1 < iters
            && frac >= POSE_WARMUP
            && cfg.pose_lr_translation + cfg.pose_lr_rotation > 0.0
        {
            let cur: Vec<Se3> = (0..n_kf).map(|i| poses[i].pose(&base[i])).collect();
            debug_errors(field, "before GN", &cur);
            let mut pass: Vec<usize> = selected
                .iter()
                .copied()
                .filter(|&v| v != 0 && !held.contains(&v))
                .collect();
            if cfg.align_max_views > 0 && pass.len() > cfg.align_max_views {
                // The least recently aligned first (stable: ties in selection order).
                pass.sort_by_key(|&v| aligned_at[v]);
                pass.truncate(cfg.align_max_views);
            }
            for &v in &pass {
                aligned_at[v] = it + 1;
                let p = poses[v].pose(&base[v]);
                let g = align_pose(&model, &light, &field.keyframes[v], &p, &cfg.align)?.0;
                base[v] = g;
                poses[v] = PoseState::new(&g, &centre);
            }
        }
        if cfg.density_every > 0 && (it + 1) % cfg.density_every == 0 && it + 1 < iters {
            if frac < cfg.densify_until {
                let o = density::densify(
                    &mut model,
                    &stats,
                    DensifyParams {
                        grad_threshold: cfg.densify_grad,
                        split_scale: 0.5 * max_scale,
                    },
                )?;
                adam.remap(&o);
            }
            // Vanilla pruning (the ablation) runs at every density step, as 3DGS's does; the
            // percentile one at the first density step at or after each multiple of
            // `prune_every` (a step count that is not a multiple of `density_every` still prunes).
            let pe = cfg.prune_every;
            let (from, to) = (it + 1 - cfg.density_every, it + 1);
            if cfg.vanilla_pruning || (pe > 0 && to / pe > from / pe) {
                let o = prune(&mut model, &cfg)?;
                adam.remap(&o);
            }
            let o = density::cap_count(&mut model, cfg.max_splats);
            adam.remap(&o);
            stats = GradStats::new(model.len());
            if model.is_empty() {
                return Err(FieldError::Diverged("pruning removed every splat".into()));
            }
        }
    }
    model.validate().map_err(diverged)?;
    // Mean loss of the first and the last tenth of the steps run.
    let ran = losses_run.len();
    let tenth = tenth.min(ran.div_ceil(2)).max(1);
    for (it, l) in losses_run.iter().enumerate() {
        if it < tenth {
            early += l;
            n_early += 1;
        }
        if it + tenth >= ran {
            late += l;
            n_late += 1;
        }
    }
    report.loss_start = early / n_early.max(1) as f64;
    report.loss_end = late / n_late.max(1) as f64;
    if !(report.loss_end.is_finite() && report.loss_start.is_finite())
        || (n_early > 0 && report.loss_end > DIVERGENCE_FACTOR * report.loss_start)
    {
        return Err(FieldError::Diverged(format!(
            "loss went from {:.4} to {:.4}",
            report.loss_start, report.loss_end
        )));
    }

    // Pose refinement of every keyframe against the frozen splats (RGB, depth, normals, mask).
    let refine_wts = LossWeights {
        distortion: 0.0,
        ..cfg.loss
    };
    // The new and the trained keyframes first; the others (refined in an earlier round) only
    // while the refinement budget lasts, else they keep their pose.
    let mut refined: Vec<Se3> = (0..n_kf).map(|i| poses[i].pose(&base[i])).collect();
    refined[0] = base[0];
    let mut final_loss = vec![f64::NAN; n_kf];
    let mut order: Vec<usize> = (0..n_kf)
        .filter(|&i| i >= new_from || selected.contains(&i))
        .collect();
    order.extend((0..n_kf).filter(|&i| i < new_from && !selected.contains(&i)));
    let refine_start = Instant::now();
    for i in order {
        let k = &field.keyframes[i];
        let start_pose = poses[i].pose(&base[i]);
        if (i < new_from && !selected.contains(&i) && refine_start.elapsed() > cfg.refine_budget)
            || late_now()
        {
            continue;
        }
        let gn = cfg.align.iterations > 0;
        // Keyframes refined in an earlier round are near their optimum: Gauss-Newton alone.
        let adam_iters = if (gn && i < new_from) || !cfg.pose_adam_refine {
            0
        } else {
            cfg.refine_iterations
        };
        if i == 0
            || (adam_iters == 0 && !gn)
            || cfg.pose_lr_translation + cfg.pose_lr_rotation <= 0.0
        {
            final_loss[i] = evaluate(&model, &light, k, &start_pose, &refine_wts, false)?
                .parts
                .total;
            refined[i] = if i == 0 { base[0] } else { start_pose };
            continue;
        }
        let (best, best_loss) = if adam_iters > 0 {
            refine_pose_adam(
                &model,
                &light,
                k,
                &start_pose,
                &refine_wts,
                &centre,
                adam_iters,
                (cfg.pose_lr_translation, cfg.pose_lr_rotation),
            )?
        } else {
            (start_pose, f64::NAN)
        };
        if gn {
            let p = align_pose(&model, &light, k, &best, &cfg.align)?.0;
            final_loss[i] = evaluate(&model, &light, k, &p, &refine_wts, false)?
                .parts
                .total;
            refined[i] = p;
        } else {
            final_loss[i] = best_loss;
            refined[i] = best;
        }
    }

    let cur: Vec<Se3> = (0..n_kf).map(|i| poses[i].pose(&base[i])).collect();
    debug_errors(field, "joint end", &cur);
    debug_errors(field, "refined", &refined);
    // Outliers after refinement keep their old pose unless the refinement lowered their loss
    // against the final field (a view with little texture or coverage has a high loss at any
    // pose); views rejected at registration and implausible jumps keep their old pose.
    let thr = mad_threshold(&final_loss, cfg.mad_k, cfg.mad_floor);
    let mut flagged: Vec<usize> = Vec::new();
    for i in 0..n_kf {
        let id = field.keyframes[i].id;
        let mut outlier = thr.is_some_and(|t| final_loss[i] > t);
        if outlier || (selected.contains(&i) && last_flagged[i]) {
            flagged.push(id);
        }
        if outlier && i != 0 && !rejected.contains(&i) {
            let at_orig = evaluate(
                &model,
                &light,
                &field.keyframes[i],
                &orig[i],
                &refine_wts,
                false,
            )?;
            outlier = at_orig.parts.total <= final_loss[i];
        }
        let outlier = outlier || rejected.contains(&i);
        if rejected.contains(&i) {
            flagged.push(id);
        }
        let rel = refined[i] * orig[i].inverse();
        let moved = centre_shift(&refined[i], &orig[i], &centre);
        let jump =
            moved > cfg.max_pose_change_translation || rel.angle() > cfg.max_pose_change_rotation;
        if jump {
            report.warnings.push(format!(
                "keyframe {id}: refined pose moved {:.1} mm / {:.1} deg, kept the old one",
                moved * 1e3,
                rel.angle().to_degrees()
            ));
        }
        if outlier || jump || !refined[i].is_finite() {
            refined[i] = orig[i];
        }
    }
    flagged.sort_unstable();
    flagged.dedup();

    // Commit.
    for (k, p) in field.keyframes.iter_mut().zip(&refined) {
        k.t_cam_obj = *p;
    }
    report.poses = field
        .keyframes
        .iter()
        .map(|k| (k.id, k.t_cam_obj))
        .collect();
    report.flagged = flagged;
    report.splats = model.len();
    field.model = model;
    field.light = light;
    report.light = light;
    field.centre = centre;
    field.radius = radius;
    field.rounds += 1;
    field.pending = 0;
    report.duration = start.elapsed();
    Ok(report)
}

/// How far (metres, in the camera) the pose `t_new` puts the object-frame point `centre` from
/// where `t_old` put it: the size of a pose change as the camera sees the object move. A turn
/// about the object's centre moves it nowhere, whereas the translation of `t_new * t_old^-1`
/// would count its lever arm about the camera (9 deg at 0.65 m is about 100 mm).
pub(crate) fn centre_shift(t_new: &Se3, t_old: &Se3, centre: &Vec3) -> f64 {
    (t_new.transform_point(centre) - t_old.transform_point(centre)).norm()
}

/// Splat-only steps ([`super::FieldConfig::settle_iterations`]) over the registered views
/// `known` at poses `base`.
fn settle(
    model: &mut SplatModel,
    light: &mut CameraLight,
    field: &ObjectField,
    known: &[usize],
    base: &[Se3],
    cfg: &super::FieldConfig,
) -> Result<(), FieldError> {
    if cfg.settle_iterations == 0 || known.is_empty() {
        return Ok(());
    }
    let mut opt = SplatAdam::new(model.len(), cfg.lr, AdamConfig::default());
    let mut light_adam = Adam::new(3, AdamConfig::default());
    for s in 0..cfg.settle_iterations {
        let i = known[s % known.len()];
        let ev = evaluate(model, light, &field.keyframes[i], &base[i], &cfg.loss, true)?;
        let g = ev.backward(model)?;
        opt.step(model, &g.splats).map_err(diverged)?;
        step_light(light, &mut light_adam, &g.light, cfg.lr_light)?;
    }
    model.validate().map_err(diverged)?;
    Ok(())
}

/// One Adam step of the light's `w` from its gradient `g` at learning rate `lr` (0: the light
/// stays as it is, off by default).
fn step_light(
    light: &mut CameraLight,
    adam: &mut Adam,
    g: &Vec3,
    lr: f64,
) -> Result<(), FieldError> {
    if lr <= 0.0 {
        return Ok(());
    }
    let mut w = [light.w.x, light.w.y, light.w.z];
    adam.step(&mut w, &[g.x, g.y, g.z], lr)?;
    light.w = Vec3::from(w);
    Ok(())
}

/// Pose-only Adam on keyframe `k` against frozen splats from `start` for `iters` steps
/// (learning rates decaying tenfold); returns the pose of lowest loss and that loss.
#[allow(clippy::too_many_arguments)]
pub(crate) fn refine_pose_adam(
    model: &SplatModel,
    light: &CameraLight,
    k: &Keyframe,
    start: &Se3,
    wts: &LossWeights,
    centre: &Vec3,
    iters: usize,
    (lr_t, lr_r): (f64, f64),
) -> Result<(Se3, f64), FieldError> {
    let mut st = PoseState::new(start, centre);
    let (mut best, mut best_loss) = (*start, f64::INFINITY);
    for r in 0..iters {
        let pose = st.pose(start);
        let ev = evaluate(model, light, k, &pose, wts, true)?;
        if ev.parts.total < best_loss {
            best_loss = ev.parts.total;
            best = pose;
        }
        let g = ev.backward(model)?;
        let decay = 0.1f64.powf(r as f64 / iters as f64);
        st.step(&g.camera, lr_t * decay, lr_r * decay)?;
    }
    let last = st.pose(start);
    let l = evaluate(model, light, k, &last, wts, false)?.parts.total;
    if l < best_loss {
        best_loss = l;
        best = last;
    }
    Ok((best, best_loss))
}

/// One pruning step: opacity-percentile (6DOPE-GS) or, for the ablation, an absolute threshold.
pub(crate) fn prune(
    model: &mut SplatModel,
    cfg: &super::FieldConfig,
) -> Result<Vec<density::Origin>, FieldError> {
    if cfg.vanilla_pruning {
        Ok(density::prune_transparent(model, cfg.vanilla_threshold))
    } else {
        Ok(density::prune_opacity_percentile(
            model,
            cfg.prune_tau,
            cfg.prune_fraction,
            1,
        )?)
    }
}
