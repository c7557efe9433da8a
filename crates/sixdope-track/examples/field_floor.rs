//! Measures how close one object-field round brings keyframe poses to the truth: the keyframes
//! of a synthetic sequence (every `--step`-th frame of `builtin:box`), all but the first at
//! their true pose perturbed by `--mm` / `--deg` in random directions, one or more rounds, and
//! the mean keyframe error before and after each (translation, rotation, and the translation
//! error's camera-z mean and image-plane mean, in millimetres) with the round's wall time. With
//! `--mm 0 --deg 0` it shows the round's fixed point: where it moves exact poses to. A tuning
//! aid for the field's accuracy against the tracker's (about 2 mm on the synthetic bench).
//!
//! `perturb` is the field tests' perturbation (`field::tests::perturb`, private to that test
//! module), repeated here so that the figures match the tests' kind of start.
//!
//! `cargo run --release -p sixdope-track --example field_floor -- [OPTIONS]`, options (defaults
//! in brackets): `--mm F` [2], `--deg F` [0.5], `--seeds N` [4], `--rounds N` [1], `--views N`
//! [8], `--step N` [15], `--noise none|low|realsense` [realsense], `--occluders N` [1],
//! `--no-register` (views keep their start pose until the joint phase), `--skip-below MM`
//! (`register_skip_below`), `--no-hold` (`hold_agreeing_views` off), `--ssim F`
//! (`loss.ssim_lambda`), `--rgb F` (`loss.rgb`), `--depth F` (`loss.depth`), `--dist F`
//! (`loss.distortion`), `--mask F` (`loss.mask`), `--normal F` (`loss.normal`), `--max-crop N`
//! (`max_crop`, pixels), `--align-crop N` (`align_crop`, pixels); `--model
//! builtin:box|builtin:can|OBJ` [builtin:box] and `--synth-seed N` [1] (the sequence, as
//! `sixdope synth`), `--total N` (its length, frames; default `views * step`), `--frames A,B,..`
//! (the keyframes' frame indices, replacing
//! `--views` / `--step`), `--start DIR` (start from the poses a `sixdope track` run wrote to
//! `OUT/poses` instead of perturbed ones, aligned to the truth at the first keyframe),
//! `--later N` (the last N keyframes join only before the second round), `--per-view` (each
//! keyframe's error before / after, mm and deg), `--batch N` (as `sixdope track --sync`: a
//! round after every N keyframes, then the final round; prints each keyframe's error after the
//! final one), `--sigma-color F` (`align.sigma_color`, 0: the Gauss-Newton alignment without
//! colour), `--gain-radius N` (`align.gain_radius`: the colour residual's local gain, robust
//! to view-dependent shading; 0 off), `--sh-degree N` (the splats' SH colour degree, 0 or
//! 1), `--lr-rest F` (its learning rate, `lr.f_rest`), `--freeze` (no pose moves at all: no
//! pose learning rates, registration, alignment or refinement; what the splats alone make of
//! the start poses), `--bias` (after the last round, the model's signed depth offset at the
//! true poses against the noise-free depth: medians of `depth / alpha` and of the median
//! depth, positive behind the surface), `--no-pose-adam` (no Adam pose steps at registration,
//! in the joint phase or in the refinement: `FieldConfig::pose_adam_*` off, the Gauss-Newton
//! alignment alone moves the poses), `--median-depth` (`align.median_depth`: the alignment's
//! rendered surface from the median depth), `--entropy F` (`opacity_entropy`, 0: off).
//!
//! Measured (2026-12-18, the defaults, 4 seeds): 2.00 mm / 0.50 deg -> 2.31 mm / 0.42 deg, the
//! camera-z error going from -0.13 to -1.08 mm (the model lies inside the surface and pulls
//! every view towards its camera); with `--no-register` 1.80 mm / 0.38 deg. From exact poses on
//! noise-free data (`--mm 0 --deg 0 --noise none --occluders 0 --seeds 1`) without the holds
//! (`--no-hold --skip-below 0`) a round ends 2.49 mm / 0.28 deg from the truth: registering
//! each view against the splats of the views before it moves it 1.2-3.7 mm, growing along the
//! chain, and the joint phase does not undo it (1.49 mm with `--no-register`; 1.07 mm / 0.51
//! deg with `--rgb 0`, registering).
//!
//! The crop resolution matters (`--max-crop`, default 96: the box's 284 px crop at 1/3 scale):
//! from exact poses as above 2.49 mm at 96, 1.92 at 192, 1.62 at 288; from 2 mm / 0.5 deg
//! (seeds 0-1) 2.19 mm at 96 and 1.77 at 192, and with `--no-register` 1.57 and 1.28, for about
//! 2.5x the time at 192. As the default, 192 fails the field tests' 1 cm / 3 deg test (seed 13:
//! 4.55x / 2.81x) and the Gauss-Newton test against the GT splats.
//!
//! From the tracker's own poses (2026-12-18, `--start` from a `sixdope track --no-field` run of
//! the bench's box sequence, its 25 keyframes `--frames 0,8,14,...,140 --total 300`): one
//! round 1.02 -> 1.28 mm; with `--batch 5` (rounds as in `--sync`) 1.02 -> 2.58 mm (2.27-2.33 in
//! three runs on 2026-12-19: the rounds' time budgets make it depend on the load): views that
//! were 0.3 mm off end 2-3 mm off, 1.3 mm towards their camera, the poses following a model that
//! shrinks from round to round. No loss-weight variant tried (`--rgb 0`, `--ssim 0`, `--dist 0`)
//! ended below the start (1.7-2.8 mm).
//!
//! Where the drift towards the cameras comes from (2026-12-19, the same 39 keyframes from
//! exact poses: `--mm 0 --deg 0 --frames 0,8,...,298 --total 300 --batch 5 --seeds 1 --bias`):
//! the rounds end 2.60 mm / 0.45 deg from the truth, camera-z -1.67 mm, with the model at the
//! true poses 0.89 mm (`depth / alpha`) / 0.53 mm (median depth) behind the surface. It is not
//! the sensor (`--noise none`: 2.69 mm, z -2.12) and not the splats alone (`--freeze`: 0.40 /
//! 0.06 mm behind). It is the photometric loss: `--rgb 0` 2.10 mm, z -0.53, model 0.00 /
//! -0.12 mm; `--ssim 0` 2.71 mm, z -1.07 (the image-plane error stays about 1.9 mm in all).
//! Ruled out with temporary hooks (not kept): the silhouette's asymmetry (colour L1 and SSIM
//! over the whole crop, spill compared with black: the mean error along the viewing direction
//! went -1.54 -> -1.93 / -1.60 mm), the joint phase's Adam pose steps (off: -1.80), the
//! registration's Adam steps (off: -1.53).
//! From the tracker's poses (`--start`, as above) the colour residuals of the alignment double
//! the image-plane error: `--sigma-color 0` 1.48 -> 2.12 mm (xy 1.13; default 2.76, xy 1.82),
//! with the median depth in the alignment as well 1.88 mm. Neither beat the tracker, and in the
//! synchronous bench (`sixdope bench bench/synthetic.toml --sync`) the median depth without
//! colour gave mean ADD 95.66 (default 95.73, `--no-field` 95.59); a pose prior towards the
//! tracker's poses in the alignment (2 mm / 0.5 deg per observed pixel) held the keyframes at
//! 1.45-1.53 mm but lost the can's gain (mean ADD 95.45).
//!
//! The mechanism, as far as measured: training with colour leaves `depth / alpha` behind the
//! surface even at fixed true poses (`--freeze` +0.40 mm, `--freeze --rgb 0` -0.03 mm; the
//! median depth +0.06 / -0.13), and every pose step that uses it or colour pulls the views in.
//! With the poses moved only by a Gauss-Newton alignment on the median depth without colour
//! (hooks: no Adam pose steps in the joint phase or at registration) the drift fell to -0.43
//! mm along the viewing direction and the rounds ended 1.48 mm from exact poses (default
//! 2.53 mm in that measurement): no better than the tracker's 1.48 mm, the rest being the
//! image-plane slide along the box's faces. A stronger distortion term moves the bias but not
//! the error: `--dist 50` 2.39 mm (z -1.18, model +0.53 / +0.16 mm), `--dist 200` 3.34 mm (z
//! +0.17, xy 3.08). `--max-crop 192`: 1.65 mm (z -1.31, xy 0.93) in 1.6x the time.
//! Nor do the other terms carry it (2026-12-25, the 25 box keyframes `--frames 0,8,...,140
//! --total 300 --batch 5 --seeds 1 --bias` from a `sixdope track --no-field` run's poses,
//! default 1.02 -> 2.37 mm, z -1.53): `--mask 0` 2.29 mm (z -1.34), `--mask 1` 2.44 (-1.63),
//! `--normal 0` 2.62 (-1.31), `--depth 60` 2.37 (-1.50), colour compared only on the mask
//! eroded by a pixel (a temporary hook: the edge pixels' colour mixes in the background) 2.38
//! (-1.60); from exact poses `--rgb 0` again takes most of it out (2.23 mm, z -1.78, model
//! +1.23 mm behind -> 2.38 mm, z -0.26, model 0.35 mm in front).
//!
//! View-dependent shading (2026-12-20): `sixdope synth` shades with a light fixed to the
//! camera (0.4 + 0.7 cos), which the splats' one colour each cannot follow. Rendered without the
//! diffuse term (a temporary hook, not kept) the box's rounds from exact poses ended at 2.83 mm
//! with the image-plane error down from 1.88 to 1.25 mm but the drift towards the cameras up
//! (z -2.44, model +1.95 / +1.59 mm behind; `--freeze` +0.60 / +0.08): shading explains part of
//! the slide, not the drift. The tomato-soup can's rotation (a turn about its axis) went 3.26 ->
//! 1.52 deg. `--gain-radius 4` (the alignment's local colour gain) gives 1.44 deg there and
//! 2.16 mm on the box (raw 2.59); from the tracker's poses see the align module. Also tried with
//! hooks: colour not moving the splat centres at all (2.71 mm, z -0.53, model 0.34 mm in
//! front), or not along the viewing ray (2.40 mm, model +1.04 mm: the offset does not come from
//! there); median depth in the alignment and in the depth loss with the gain (2.07 mm, z -1.36).
//!
//! More hooks on 2026-12-25 (fourth session; not kept), the 39 box keyframes from exact poses
//! (`--mm 0 --deg 0 --frames 0,8,...,296,298 --total 300 --batch 5 --seeds 1 --bias`; default
//! 2.06 mm / 0.35 deg, z -1.78, xy 0.95, model +1.62 / +1.30 mm behind). The drift builds up
//! round by round: the first 5 views alone end 0.79 mm off (z -0.25), the first 10 1.73 mm
//! (z -0.83), the first 20 2.16 mm (z -1.54); only views that look as frame 0 does stay close
//! (frame 184, 8 deg from it: 0.47 mm). Colour's gradient kept off the splats' centres,
//! rotations and scales (two backward passes, the geometry from the other terms alone):
//! 4.10 mm (z -0.70, xy 3.77; the model 1.10 mm in front); off their opacity as well 4.85 mm
//! (z +0.11, xy 4.65); off the camera too 2.72 mm (z +0.03, xy 2.59): the drift goes, but the
//! geometry no longer follows the texture and the slide grows. The median depth as half or all
//! of the training depth term (`|median - D|` through `OutputGrads::median_depth`): 2.31 mm
//! (z -2.14) and 2.53 mm (z -2.35). The alignment's silhouette (`AlignConfig::sigma_alpha`,
//! default 0.5) off, 0.2 and 0.1: 2.82 mm (z -2.26), 2.06 (z -1.67) and 1.93 (z -1.50). A finer
//! alignment crop: `--align-crop 320` 2.36 mm (z -1.92), with `--max-crop 160` 1.73 mm (z -1.49,
//! xy 0.68) in 1.75x the time. `--sigma-color 0` 1.78 mm (z -1.55), `--no-pose-adam` 2.27 mm
//! (z -1.94), both 1.86 mm (z -1.55).
//!
//! The field's camera light (`FieldConfig::lr_light`, on by default since 2026-12-20) models that
//! shading: on the tomato-soup can from the tracker's poses (its 36 keyframes of a synchronous
//! bench run, `--batch 5 --seeds 1 --start`), 1.33 mm / 3.59 deg -> 1.34 mm / 3.47 deg, against
//! 1.30 mm / 4.07 deg without the light; its first 24 keyframes end 0.4-4.5 deg off, the last 12
//! (frames 225-296, seen after the near-top views of frames 190-220) about 6 deg off as a group
//! with or without the holds (`--no-hold`, `--skip-below 0`); from exact poses the rounds end
//! 1.38 mm / 1.45 deg off (per view 0.2-7.6 deg, the most at frames 275-287). Traced with
//! temporary hooks (not kept; stage-wise errors as the field tests' `debug_gt` prints them): the
//! first late view (frame 225) is registered in the round it joins from 2.8 to 8.9 deg off (from
//! exact poses, 0 -> 2.4-2.9 deg), the model's new splats take their colour from it, and the
//! final refinement of that round moves the other new views (1.1-1.9 deg off while held) to
//! 4.6-6.5 deg. Compared at the true pose of frame 225 with the field of frames 0-139 (from
//! exact poses), the colour error fell monotonically with the turn about the can's axis to the
//! end of a +-12 deg scan; counting only the splats that face the camera and that some earlier
//! view saw within 60 deg of head-on, it had its minimum at +2 deg. Registering against those
//! splats only did not help: from exact poses frame 225 was still registered 2.9 deg off (2.4
//! with 37 deg), and from the tracker's poses the last 12 views ended 4.2-8.9 deg off. Refusing
//! registrations that turn a view by more than 4 deg: 4.0-5.8 deg.
//!
//! Degree-1 SH colour (`--sh-degree 1`, 2026-12-20, one run each, `--batch 5 --seeds 1`): the
//! tomato-soup can from exact poses 3.26 -> 2.50 deg (`lr.f_rest` 2.5e-3, the default; 3.53 at
//! 5e-4, 2.69 at 1e-2); from the tracker's poses (3.57 deg at the start) 4.69 -> 3.77 deg, with
//! `--gain-radius 4` as well 2.37 deg (translation 1.41 -> 1.44 mm). The box from the tracker's
//! poses (1.48 mm) 2.73 -> 2.55 mm (2.58 with the gain): the drift towards the cameras stays.
//!
//! Which loss term pulls the views towards their cameras (2026-12-20, a temporary probe, not
//! kept): after a `--freeze` round on the box from exact poses, the camera-twist gradient of
//! each term alone at the exact poses, over the 38 views but the first: the depth term's
//! `dL/d rho_z` is positive (descent moves the object towards the camera) in 36 of 38 views,
//! mean +4.7, against SSIM -0.54 and mask -0.25 (both pushing it away: at the true poses the
//! trained model's silhouette is slightly too large) and L1 -0.02; the total +3.9. So the
//! colour-trained model's depth offset drives the drift, through the depth term. Also tried
//! (temporary hooks, one run each): the photometric L1 also outside the mask against black
//! (symmetric around the silhouette) made it worse (2.62 mm, z -2.13, model +1.64 / +1.28 mm
//! behind); keeping each refined keyframe's object centre where its pose before the round put
//! it (the field correcting only the orientation) gave the box from the tracker's poses 1.52
//! mm / 0.50 deg (start 1.48 / 0.46) and the synchronous synthetic bench mean ADD 95.84
//! (default 95.71), but mustard0 lost (ADD 91.79 -> 91.17, refined keyframes 5.46 -> 8.41 mm,
//! Chamfer distance 0.392 -> 0.433 cm): on real depth the field's translations are the better
//! ones.
//!
//! Not built up round by round (2026-12-25, sixth session): one round over all 39 keyframes
//! from exact poses (`--mm 0 --deg 0 --frames 0,8,...,296,298 --total 300 --seeds 1 --bias`, no
//! `--batch`) ends 2.42 mm / 0.27 deg off (z -2.19, xy 0.95; model +1.86 / +1.40 mm behind), more
//! than rounds of five (`--batch 5`: 2.14 mm): the pull towards the cameras is where the joint
//! optimization settles, not drift along the chain of rounds. With `--batch 5 --entropy 0.001`
//! 1.67 mm (z -1.24, xy 1.00; model +1.05 / +0.87); a stronger distortion term as well,
//! `--dist 30` / `--dist 60`, brings the model to +0.40 / +0.18 mm (median +0.19 / -0.03) but
//! the views end 2.06 / 2.03 mm off (z -0.89 / -0.59, xy 1.71 / 1.76, 0.59 / 0.67 deg): the
//! offset goes, the slide along the faces grows.

use rand::{Rng, SeedableRng};
use sixdope_geom::{Se3, Vec3, so3};
use sixdope_synth::{NoiseLevel, SynthConfig, Synthesizer};
use sixdope_track::field::{FieldConfig, KeyframeInput, ObjectField};

/// Command-line settings.
struct Args {
    mm: f64,
    deg: f64,
    seeds: u64,
    rounds: usize,
    views: usize,
    step: usize,
    noise: NoiseLevel,
    occluders: usize,
    field: FieldConfig,
    frames: Vec<usize>,
    start: Option<std::path::PathBuf>,
    total: usize,
    per_view: bool,
    later: usize,
    batch: usize,
    model: Option<String>,
    synth_seed: u64,
    bias: bool,
}

fn parse() -> Result<Args, String> {
    let mut a = Args {
        mm: 2.0,
        deg: 0.5,
        seeds: 4,
        rounds: 1,
        views: 8,
        step: 15,
        noise: NoiseLevel::Realsense,
        occluders: 1,
        field: FieldConfig::default(),
        frames: Vec::new(),
        start: None,
        total: 0,
        per_view: false,
        later: 0,
        batch: 0,
        model: None,
        synth_seed: 1,
        bias: false,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or_else(|| format!("{flag} needs a value"));
        let num = |v: String| v.parse::<f64>().map_err(|e| format!("{flag} {v}: {e}"));
        match flag.as_str() {
            "--mm" => a.mm = num(value()?)?,
            "--deg" => a.deg = num(value()?)?,
            "--seeds" => a.seeds = num(value()?)? as u64,
            "--rounds" => a.rounds = num(value()?)? as usize,
            "--views" => a.views = (num(value()?)? as usize).max(2),
            "--step" => a.step = (num(value()?)? as usize).max(1),
            "--noise" => a.noise = value()?.parse()?,
            "--occluders" => a.occluders = num(value()?)? as usize,
            "--no-register" => a.field.register_iterations = 0,
            "--skip-below" => a.field.register_skip_below = num(value()?)? * 1e-3,
            "--no-hold" => a.field.hold_agreeing_views = false,
            "--ssim" => a.field.loss.ssim_lambda = num(value()?)?,
            "--rgb" => a.field.loss.rgb = num(value()?)?,
            "--depth" => a.field.loss.depth = num(value()?)?,
            "--dist" => a.field.loss.distortion = num(value()?)?,
            "--mask" => a.field.loss.mask = num(value()?)?,
            "--normal" => a.field.loss.normal = num(value()?)?,
            "--max-crop" => a.field.max_crop = num(value()?)? as usize,
            "--frames" => {
                a.frames = value()?
                    .split(',')
                    .map(|v| {
                        v.trim()
                            .parse::<usize>()
                            .map_err(|e| format!("--frames {v}: {e}"))
                    })
                    .collect::<Result<_, _>>()?
            }
            "--start" => a.start = Some(value()?.into()),
            "--total" => a.total = num(value()?)? as usize,
            "--per-view" => a.per_view = true,
            "--batch" => a.batch = num(value()?)? as usize,
            "--later" => a.later = num(value()?)? as usize,
            "--model" => a.model = Some(value()?),
            "--synth-seed" => a.synth_seed = num(value()?)? as u64,
            "--align-crop" => a.field.align_crop = num(value()?)? as usize,
            "--sigma-color" => a.field.align.sigma_color = num(value()?)?,
            "--entropy" => a.field.opacity_entropy = num(value()?)?,
            "--gain-radius" => a.field.align.gain_radius = num(value()?)? as usize,
            "--sh-degree" => a.field.sh_degree = num(value()?)? as u8,
            "--lr-rest" => a.field.lr.f_rest = num(value()?)?,
            "--bias" => a.bias = true,
            "--no-pose-adam" => {
                a.field.pose_adam_register = false;
                a.field.pose_adam_joint = false;
                a.field.pose_adam_refine = false;
            }
            "--median-depth" => a.field.align.median_depth = true,
            "--freeze" => {
                let f = &mut a.field;
                (f.pose_lr_translation, f.pose_lr_rotation) = (0.0, 0.0);
                (f.register_iterations, f.align_register, f.align_every) = (0, false, 0);
                (f.refine_iterations, f.align.iterations) = (0, 0);
            }
            other => return Err(format!("unknown option {other} (see the example's docs)")),
        }
    }
    Ok(a)
}

/// Rotation by `angle` about a random axis through the object origin and a move of `t` metres
/// in a random direction.
fn perturb(p: &Se3, t: f64, angle: f64, rng: &mut impl Rng) -> Se3 {
    let mut unit = || {
        Vec3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        )
        .normalize()
    };
    Se3::new(
        so3::exp(&(unit() * angle)) * p.rotation,
        p.translation + unit() * t,
    )
}

/// Mean over the keyframes but the first (fixed) of: translation error, rotation error (deg),
/// camera-frame z error, image-plane error; millimetres.
fn errors(poses: &[(usize, Se3)], gt: &[Se3]) -> [f64; 4] {
    let mut sum = [0.0; 4];
    let mut n = 0.0;
    for (id, p) in poses.iter().filter(|(id, _)| *id != 0) {
        let Some(g) = gt.get(*id) else { continue };
        let d = (p.translation - g.translation) * 1e3;
        sum[0] += d.norm();
        sum[1] += so3::angle_between(&p.rotation, &g.rotation).to_degrees();
        sum[2] += d.z;
        sum[3] += d.x.hypot(d.y);
        n += 1.0;
    }
    sum.map(|s| s / f64::max(n, 1.0))
}

/// Each keyframe's error before (at `starts`) and after (`poses`, `(id, T_cam_obj)`) as
/// `frame:before/after mm,before/after deg`.
fn per_view(poses: &[(usize, Se3)], starts: &[Se3], gt: &[Se3], frames: &[usize]) -> String {
    let mm = |q: &Se3, g: &Se3| (q.translation - g.translation).norm() * 1e3;
    let deg = |q: &Se3, g: &Se3| so3::angle_between(&q.rotation, &g.rotation).to_degrees();
    let v: Vec<String> = poses
        .iter()
        .filter_map(|(id, p)| {
            let (s, g, f) = (starts.get(*id)?, gt.get(*id)?, frames.get(*id)?);
            Some(format!(
                "{f}:{:.2}/{:.2}mm,{:.1}/{:.1}d",
                mm(s, g),
                mm(p, g),
                deg(s, g),
                deg(p, g)
            ))
        })
        .collect();
    v.join(" ")
}

/// Signed offset of the field's surface from the true one, rendered at the true poses `gt` of
/// the keyframes (`frames`) and compared with the noise-free depth of `clean`: the medians
/// (millimetres, positive = the model lies behind the surface as the camera sees it) of
/// `depth / alpha` and of the median depth, over mask pixels the render covers (`alpha >= 0.5`)
/// within 2 cm of the truth.
fn depth_offset(
    field: &ObjectField,
    clean: &Synthesizer,
    frames: &[usize],
    gt: &[Se3],
) -> Result<(f64, f64), Box<dyn std::error::Error>> {
    let camera = clean.camera();
    let (mut blended, mut median) = (Vec::new(), Vec::new());
    for (&i, pose) in frames.iter().zip(gt) {
        let f = clean.frame(i);
        let out = field.render(&camera, pose, None)?;
        for y in 0..camera.height {
            for x in 0..camera.width {
                let (a, d) = (out.alpha[(x, y)], f.depth[(x, y)] as f64);
                if !f.mask[(x, y)] || d <= 0.0 || a < 0.5 {
                    continue;
                }
                let e = out.depth[(x, y)] / a - d;
                if e.abs() < 0.02 {
                    blended.push(e);
                }
                let m = out.median_depth[(x, y)];
                if m > 0.0 && (m - d).abs() < 0.02 {
                    median.push(m - d);
                }
            }
        }
    }
    let mid = |v: &mut Vec<f64>| {
        if v.is_empty() {
            return f64::NAN;
        }
        let k = v.len() / 2;
        *v.select_nth_unstable_by(k, f64::total_cmp).1 * 1e3
    };
    Ok((mid(&mut blended), mid(&mut median)))
}

fn fmt(e: &[f64; 4]) -> String {
    format!(
        "{:.2} mm / {:.2} deg (z {:+.2}, xy {:.2})",
        e[0], e[1], e[2], e[3]
    )
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a = parse()?;
    let synth_cfg = SynthConfig {
        frames: if a.total > 0 {
            a.total
        } else {
            a.views * a.step
        },
        seed: a.synth_seed,
        model: match &a.model {
            Some(m) => m.parse()?,
            None => "builtin:box".parse()?,
        },
        speed_deg: 3.0,
        occluders: a.occluders,
        noise: a.noise,
        ..Default::default()
    };
    let synth = Synthesizer::new(&synth_cfg)?;
    // The same sequence without sensor noise, for `--bias` only.
    let clean = if a.bias {
        Some(Synthesizer::new(&SynthConfig {
            noise: NoiseLevel::None,
            ..synth_cfg
        })?)
    } else {
        None
    };
    let bias = |field: &ObjectField, frames: &[usize], gt: &[Se3]| {
        let Some(clean) = &clean else {
            return Ok::<(), Box<dyn std::error::Error>>(());
        };
        let (b, m) = depth_offset(field, clean, frames, gt)?;
        println!(
            "  model at the true poses: depth/alpha {b:+.2} mm, median depth {m:+.2} mm behind the surface"
        );
        Ok(())
    };
    let camera = synth.camera();
    // Mean errors before and after each round (in batch mode: before, after the final round).
    let rounds = if a.batch > 0 { 1 } else { a.rounds };
    let mut mean = vec![[0.0; 4]; rounds + 1];
    for seed in 0..a.seeds {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(100 + seed);
        let mut field = ObjectField::new(a.field.clone());
        let mut gt = Vec::new();
        let frames: Vec<usize> = if a.frames.is_empty() {
            (0..a.views).map(|v| v * a.step).collect()
        } else {
            a.frames.clone()
        };
        if let Some(&f) = frames.iter().find(|&&f| f >= synth.len()) {
            return Err(format!(
                "frame {f} is beyond the sequence's {} (--total)",
                synth.len()
            )
            .into());
        }
        // A tracked pose of frame `i` from `--start DIR` (the synthetic writer's stems).
        let read = |i: usize| -> Result<Se3, Box<dyn std::error::Error>> {
            let dir = a.start.as_ref().ok_or("no --start")?;
            Ok(*sixdope_io::pose::read_pose(&dir.join(format!("{i:06}.txt")))?.se3())
        };
        // `T_track_gt` of the object frames: the tracked poses aligned to the truth at the first
        // keyframe, set there.
        let mut off: Option<Se3> = None;
        let mut inputs = Vec::new();
        let mut starts = Vec::new();
        for &i in &frames {
            let f = synth.frame(i);
            let pose = *f.pose.se3();
            let start = if gt.is_empty() {
                if a.start.is_some() {
                    off = Some(read(i)?.inverse() * pose);
                }
                pose
            } else if let Some(off) = off {
                read(i)? * off
            } else {
                perturb(&pose, a.mm * 1e-3, a.deg.to_radians(), &mut rng)
            };
            gt.push(pose);
            starts.push(start);
            inputs.push(KeyframeInput {
                id: gt.len() - 1,
                rgb: f.rgb,
                depth: f.depth,
                mask: f.mask,
                camera,
                t_cam_obj: start,
            });
        }
        let mut later = inputs.split_off(inputs.len() - a.later.min(inputs.len() - 1));
        let before = errors(&starts.iter().copied().enumerate().collect::<Vec<_>>(), &gt);
        if a.batch > 0 {
            // As `sixdope track --sync`: a round after every `batch` keyframes, then a final one.
            let t0 = std::time::Instant::now();
            for (j, kf) in inputs.into_iter().enumerate() {
                field.add_keyframe(kf)?;
                if (j + 1) % a.batch == 0 && j + 1 >= 3 {
                    field.run_round()?;
                }
            }
            let report = field.run_final_round()?;
            println!("  {}", per_view(&report.poses, &starts, &gt, &frames));
            let after = errors(&report.poses, &gt);
            bias(&field, &frames, &gt)?;
            println!(
                "batch {}: {} -> {} in {:.1} s",
                a.batch,
                fmt(&before),
                fmt(&after),
                t0.elapsed().as_secs_f64()
            );
            mean[0] = std::array::from_fn(|k| mean[0][k] + before[k] / a.seeds as f64);
            mean[1] = std::array::from_fn(|k| mean[1][k] + after[k] / a.seeds as f64);
            continue;
        }
        for kf in inputs {
            field.add_keyframe(kf)?;
        }
        let mut line = format!("seed {seed}: ");
        line += &fmt(&before);
        mean[0] = std::array::from_fn(|k| mean[0][k] + before[k] / a.seeds as f64);
        for r in 0..a.rounds {
            if r == 1 {
                for kf in later.drain(..) {
                    field.add_keyframe(kf)?;
                }
            }
            let report = field.run_round()?;
            let after = errors(&report.poses, &gt);
            if a.per_view {
                println!("  {}", per_view(&report.poses, &starts, &gt, &frames));
            }
            line += &format!(
                " -> {} in {:.1} s",
                fmt(&after),
                report.duration.as_secs_f64()
            );
            mean[r + 1] = std::array::from_fn(|k| mean[r + 1][k] + after[k] / a.seeds as f64);
        }
        bias(&field, &frames, &gt)?;
        println!("{line}");
    }
    let all: Vec<String> = mean.iter().map(fmt).collect();
    println!("mean over {} seeds: {}", a.seeds, all.join(" -> "));
    Ok(())
}
