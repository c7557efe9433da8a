//! Object masks predicted from the tracker's own model, for runs where only the first frame's mask
//! is given (live use).
//!
//! Two predictors:
//! - [`predict_mask`], the tracker's built-in fallback for a frame handed over without a mask:
//!   the keyframes' dense samples at the last good pose, dilated and depth-gated.
//! - [`propagate_mask`], the full propagation a caller runs before handing the frame over: the
//!   keyframes' surface (their vertex maps, keyframe camera frames) placed at the pose predicted
//!   for the new frame ([`ConstantVelocity`]) and z-buffered into the new image, which gives the
//!   projected support and the model's depth interval per pixel; support pixels whose measured
//!   depth agrees with that interval seed a region growing over depth-continuous pixels (so the
//!   boundary snaps to depth edges and pose-prediction errors at the silhouette are corrected,
//!   while occluders in front and background behind are left out); small holes are filled and
//!   specks dropped. Its [`PropagatedMask::quality`] is the share of the projected support whose
//!   measured depth confirms the model's front surface.
//!
//! Poses are `T_obj_cam` (camera in the object frame) as inside the tracker; depths in metres.

use std::collections::VecDeque;

use sixdope_geom::{Image, PinholeCamera, Se3, Vec6, cloud::valid_depth};

use crate::keyframes::{Keyframe, viewpoint_angle};

/// The pixels where the keyframes' object samples, placed at `t_obj_cam` (camera in object
/// frame), project, dilated by `radius_px`, restricted to depths within 5 cm of the projected
/// sample. All false without a pose.
pub fn predict_mask(
    keyframes: &[Keyframe],
    t_obj_cam: Option<&Se3>,
    depth: &Image<f32>,
    camera: &PinholeCamera,
    radius_px: usize,
) -> Image<bool> {
    let (w, h) = depth.size();
    let mut mask = Image::filled(w, h, false);
    let Some(pose) = t_obj_cam else {
        return mask;
    };
    let t_cam_obj = pose.inverse();
    let r = radius_px as i64;
    for kf in keyframes {
        let t = t_cam_obj * kf.pose;
        for p in &kf.obs.samples {
            let c = t.transform_point(p);
            let Some(uv) = camera.project(&c) else {
                continue;
            };
            let (u, v) = (uv[0].round() as i64, uv[1].round() as i64);
            for y in (v - r).max(0)..(v + r + 1).min(h as i64) {
                for x in (u - r).max(0)..(u + r + 1).min(w as i64) {
                    let (x, y) = (x as usize, y as usize);
                    let z = depth[(x, y)] as f64;
                    if z > 0.0 && (z - c.z).abs() < 0.05 {
                        mask[(x, y)] = true;
                    }
                }
            }
        }
    }
    mask
}

/// Constant-velocity pose prediction from the last two good poses, `T_obj_cam`: the last
/// frame-to-frame motion `V = T_1 T_0^{-1}` (a left increment, as the tracker applies it) is
/// spread over the frame-index gap between them and extrapolated over the gap to the new frame,
/// `T = exp((i - i_1) / (i_1 - i_0) * log V) * T_1`. Frames dropped in real-time mode therefore
/// still get a sensible prediction.
#[derive(Debug, Clone, Default)]
pub struct ConstantVelocity {
    /// `(frame index, T_obj_cam)` of the last two good frames, oldest first.
    last: Vec<(usize, Se3)>,
    /// Beyond this many frames after the last good one the velocity is not extrapolated (the
    /// last pose itself is the prediction). 0 means 10.
    pub max_gap: usize,
}

impl ConstantVelocity {
    /// An empty history.
    pub fn new() -> Self {
        Self::default()
    }

    /// Records a good (tracked or re-localized) pose of frame `index`; non-finite poses are
    /// ignored and an index not after the last one restarts the history.
    pub fn push(&mut self, index: usize, t_obj_cam: Se3) {
        if !t_obj_cam.is_finite() {
            return;
        }
        if self.last.last().is_some_and(|&(i, _)| i >= index) {
            self.last.clear();
        }
        self.last.push((index, t_obj_cam));
        if self.last.len() > 2 {
            self.last.remove(0);
        }
    }

    /// Forgets the velocity (keeps the last pose), e.g. after lost frames.
    pub fn reset_velocity(&mut self) {
        if self.last.len() > 1 {
            self.last.remove(0);
        }
    }

    /// The last good pose, when there is one.
    pub fn last_pose(&self) -> Option<Se3> {
        self.last.last().map(|&(_, p)| p)
    }

    /// The predicted `T_obj_cam` of frame `index` (`None` before the first good pose).
    pub fn predict(&self, index: usize) -> Option<Se3> {
        let &(i1, p1) = self.last.last()?;
        let max_gap = if self.max_gap == 0 { 10 } else { self.max_gap };
        if self.last.len() < 2 || index <= i1 || index - i1 > max_gap {
            return Some(p1);
        }
        let (i0, p0) = self.last[0];
        let xi: Vec6 = (p1 * p0.inverse()).log();
        let s = (index - i1) as f64 / (i1 - i0).max(1) as f64;
        let pred = Se3::exp(&(xi * s)) * p1;
        Some(if pred.is_finite() { pred } else { p1 })
    }
}

/// Settings of [`propagate_mask`].
#[derive(Debug, Clone, Copy)]
pub struct PropagationConfig {
    /// Keyframes projected, closest viewpoints first.
    pub max_keyframes: usize,
    /// A measured depth within this of the model's front surface confirms it (quality), metres.
    pub confirm_tol: f64,
    /// Measured depths more than this in front of the model's front surface are occluders, more
    /// than this behind its back surface are background, metres.
    pub gate_tol: f64,
    /// How far (pixels) the region may grow beyond the projected support: covers the
    /// keyframes' eroded borders and pose-prediction error ...
    pub grow_px: usize,
    /// ... plus this fraction of the support's size (square root of its pixel count), so that
    /// more of a surface turning into view, which no keyframe has seen yet, is taken in. Off
    /// (0) by default: on mustard0 a wider band lets shadows and the gripper in (mean IoU 0.897
    /// with 0, 0.874 with 0.15), on a synthetic box turning a new face in after a full
    /// occlusion it gains little (0.856 with 0, 0.861 with 0.15).
    pub grow_frac: f64,
    /// Largest depth step between 4-neighbours still grown over, metres (plus
    /// `grow_jump_rel` times the depth).
    pub grow_jump: f64,
    /// Depth-proportional part of the growing step (a slanted surface's steps grow with depth).
    pub grow_jump_rel: f64,
    /// With colour: largest colour step between 4-neighbours still grown over (sum of the
    /// absolute RGB differences, 0..765; 765 turns it off). Lenient by default, as textures
    /// have sharp edges inside the object (a textured synthetic box: mean IoU 0.920 with 60,
    /// 0.964 with 150); the colour likelihoods below do most of the work.
    pub grow_colour_step: u16,
    /// With colour, a pixel is not grown into when its colour (8 levels per channel) is
    /// likelier in the background around the band than on the depth-confirmed object and more
    /// than this share of the background samples has it (0: any background sample): a surface
    /// touching the object at the same depth (a table, a shadow, a gripper) is left out.
    pub background_colour_share: f64,
    /// Also grow into pixels without a depth reading whose colour is likelier on the object
    /// than in the background (the object's silhouette often has no depth), carrying the last
    /// measured depth along.
    pub grow_no_depth: bool,
    /// Holes (enclosed non-mask regions) up to this share of the mask's area are filled.
    pub max_hole_frac: f64,
    /// Connected pieces smaller than this share of the largest piece are dropped.
    pub min_piece_frac: f64,
    /// Support pixels without a depth reading are kept in the mask (the silhouette there is the
    /// model's).
    pub keep_no_depth: bool,
}

impl Default for PropagationConfig {
    fn default() -> Self {
        Self {
            max_keyframes: 16,
            confirm_tol: 0.015,
            gate_tol: 0.02,
            grow_px: 12,
            grow_frac: 0.0,
            grow_jump: 0.004,
            grow_jump_rel: 0.006,
            grow_colour_step: 150,
            background_colour_share: 0.0,
            grow_no_depth: true,
            max_hole_frac: 0.02,
            min_piece_frac: 0.02,
            keep_no_depth: true,
        }
    }
}

/// A propagated mask and how well the depth agreed with the model.
#[derive(Debug, Clone)]
pub struct PropagatedMask {
    /// The mask, the depth image's size.
    pub mask: Image<bool>,
    /// Share of the projected support (pixels with a depth reading) whose depth lies within
    /// `confirm_tol` of the model's front surface, 0..1 (0 with no support): low when the
    /// predicted pose is off, the object is occluded or has left the view.
    pub quality: f64,
    /// Pixels of the projected support.
    pub support_px: usize,
    /// IoU of the projected support with the final mask.
    pub support_iou: f64,
    /// Keyframes projected.
    pub keyframes_used: usize,
}

impl PropagatedMask {
    fn empty(w: usize, h: usize) -> Self {
        Self {
            mask: Image::filled(w, h, false),
            quality: 0.0,
            support_px: 0,
            support_iou: 0.0,
            keyframes_used: 0,
        }
    }
}

/// Predicts the object's mask in a new frame from the keyframes' surface placed at `t_obj_cam`
/// (the pose predicted for that frame, camera in object frame), the frame's depth (metres,
/// 0 = none), its colour (optional: without it the growing follows depth only) and intrinsics;
/// see the module docs for the steps. Never fails: no keyframes, a pose that puts the object out
/// of view or images of another size than `camera` give an empty mask with quality 0.
pub fn propagate_mask(
    keyframes: &[Keyframe],
    t_obj_cam: &Se3,
    depth: &Image<f32>,
    rgb: Option<&Image<[u8; 3]>>,
    camera: &PinholeCamera,
    cfg: &PropagationConfig,
) -> PropagatedMask {
    let (w, h) = depth.size();
    let rgb = rgb.filter(|c| c.size() == (w, h));
    if keyframes.is_empty()
        || !t_obj_cam.is_finite()
        || w != camera.width
        || h != camera.height
        || w == 0
        || h == 0
    {
        return PropagatedMask::empty(w, h);
    }
    // 1. Z-buffer the nearest keyframes' vertex maps: front and back model depth per pixel.
    let mut order: Vec<(usize, f64)> = keyframes
        .iter()
        .enumerate()
        .map(|(i, k)| (i, viewpoint_angle(&k.pose, t_obj_cam)))
        .collect();
    order.sort_by(|a, b| a.1.total_cmp(&b.1));
    order.truncate(cfg.max_keyframes.max(1));
    let n = w * h;
    let mut zmin = vec![f32::INFINITY; n];
    let mut zmax = vec![f32::NEG_INFINITY; n];
    let t_cam_obj = t_obj_cam.inverse();
    let (mut bx0, mut by0, mut bx1, mut by1) = (w, h, 0usize, 0usize);
    for &(k, _) in &order {
        let kf = &keyframes[k];
        let t = t_cam_obj * kf.pose;
        // Full-image pixels per vertex-map pixel of this keyframe.
        let stride = kf.obs.camera.fx / kf.obs.ds_camera.fx.max(1e-9);
        let zoom = camera.fx / kf.obs.camera.fx.max(1e-9);
        for v in kf.obs.vertices.as_slice().iter().flatten() {
            let c = t.transform_point(v);
            if c.z.is_nan() || c.z <= 1e-3 {
                continue;
            }
            let Some(uv) = camera.project(&c) else {
                continue;
            };
            if !(uv[0] > -8.0 && uv[1] > -8.0 && uv[0] < w as f64 + 8.0 && uv[1] < h as f64 + 8.0) {
                continue;
            }
            let foot = stride * zoom * v.z / c.z;
            let r = (((foot - 1.0) * 0.5).ceil().max(0.0) as i64).min(8);
            let (u, vv) = (uv[0].round() as i64, uv[1].round() as i64);
            let z = c.z as f32;
            let (x0, x1) = ((u - r).max(0), (u + r + 1).min(w as i64));
            let (y0, y1) = ((vv - r).max(0), (vv + r + 1).min(h as i64));
            if x0 >= x1 || y0 >= y1 {
                continue;
            }
            for y in y0 as usize..y1 as usize {
                let row = y * w;
                for x in x0 as usize..x1 as usize {
                    let i = row + x;
                    zmin[i] = zmin[i].min(z);
                    zmax[i] = zmax[i].max(z);
                }
            }
            bx0 = bx0.min(x0 as usize);
            by0 = by0.min(y0 as usize);
            bx1 = bx1.max(x1 as usize);
            by1 = by1.max(y1 as usize);
        }
    }
    if bx0 >= bx1 || by0 >= by1 {
        let mut out = PropagatedMask::empty(w, h);
        out.keyframes_used = order.len();
        return out;
    }
    // 2. The band the region may grow into, and the box around it where background colours
    //    are sampled.
    let support_est = zmin[..]
        .iter()
        .skip(by0 * w)
        .take((by1 - by0) * w)
        .filter(|z| z.is_finite())
        .count();
    let g = cfg.grow_px + (cfg.grow_frac * (support_est as f64).sqrt()).round() as usize;
    let (gx0, gy0) = (bx0.saturating_sub(g), by0.saturating_sub(g));
    let (gx1, gy1) = ((bx1 + g).min(w), (by1 + g).min(h));
    let band = dilate_support(&zmin, w, (gx0, gy0, gx1, gy1), g);
    let bw = gx1 - gx0;
    let in_band = |x: usize, y: usize| {
        x >= gx0 && y >= gy0 && x < gx1 && y < gy1 && band[(y - gy0) * bw + (x - gx0)]
    };
    let colour = rgb.map(|c| c.as_slice());
    let bin = |c: [u8; 3]| {
        ((c[0] as usize >> 5) << 6) | ((c[1] as usize >> 5) << 3) | (c[2] as usize >> 5)
    };
    let mut fg_hist = vec![0u32; 512];
    let mut bg_hist = vec![0u32; 512];
    // 3. Classify the support; seeds are depth-consistent support pixels. Confirmed pixels give
    //    the object's colours, support pixels on the background or occluders and the pixels
    //    beyond the band the background's.
    let d = depth.as_slice();
    let (confirm, gate) = (cfg.confirm_tol as f32, cfg.gate_tol as f32);
    let mut mask = vec![false; n];
    let mut queue = VecDeque::new();
    let mut no_depth = Vec::new();
    let (mut support, mut with_depth, mut confirmed) = (0usize, 0usize, 0usize);
    let (mut model_lo, mut model_hi) = (f32::INFINITY, f32::NEG_INFINITY);
    for y in by0..by1 {
        for x in bx0..bx1 {
            let i = y * w + x;
            if !zmin[i].is_finite() {
                continue;
            }
            support += 1;
            model_lo = model_lo.min(zmin[i]);
            model_hi = model_hi.max(zmax[i]);
            let z = d[i];
            if !valid_depth(z) {
                no_depth.push(i);
                continue;
            }
            with_depth += 1;
            if (z - zmin[i]).abs() <= confirm {
                confirmed += 1;
                if let Some(c) = colour {
                    fg_hist[bin(c[i])] += 1;
                }
            }
            if z >= zmin[i] - gate && z <= zmax[i] + gate {
                mask[i] = true;
                queue.push_back((i, z));
            } else if let Some(c) = colour {
                bg_hist[bin(c[i])] += 1;
            }
        }
    }
    if let Some(c) = colour {
        let (ox0, oy0) = (gx0.saturating_sub(g), gy0.saturating_sub(g));
        let (ox1, oy1) = ((gx1 + g).min(w), (gy1 + g).min(h));
        for y in oy0..oy1 {
            for x in ox0..ox1 {
                if !in_band(x, y) {
                    bg_hist[bin(c[y * w + x])] += 1;
                }
            }
        }
    }
    let (n_fg, n_bg) = (
        fg_hist.iter().map(|&v| v as f64).sum::<f64>(),
        bg_hist.iter().map(|&v| v as f64).sum::<f64>(),
    );
    // Colour likelihoods on the object and in the background (Laplace smoothed). `strict`:
    // the object's at least the background's; otherwise only a common background colour that
    // is likelier there fails. True without colour or without samples of either.
    let min_bg = (cfg.background_colour_share * n_bg).max(0.5);
    let object_colour = |i: usize, strict: bool| {
        colour.is_none_or(|c| {
            if n_fg < 1.0 || n_bg < 1.0 {
                return true;
            }
            let b = bin(c[i]);
            let pf = (fg_hist[b] as f64 + 0.5) / (n_fg + 256.0);
            let pb = (bg_hist[b] as f64 + 0.5) / (n_bg + 256.0);
            if strict {
                pf >= pb
            } else {
                pf >= pb || (bg_hist[b] as f64) < min_bg
            }
        })
    };
    let colour_step_ok = |a: usize, b: usize| {
        colour.is_none_or(|c| {
            let (p, q) = (c[a], c[b]);
            let diff: u16 = (0..3)
                .map(|k| (p[k] as i16 - q[k] as i16).unsigned_abs())
                .sum();
            diff <= cfg.grow_colour_step
        })
    };
    if cfg.keep_no_depth {
        for i in no_depth {
            if object_colour(i, true) {
                mask[i] = true;
                queue.push_back((i, zmin[i]));
            }
        }
    }
    // 4. Region growing over depth-continuous, object-coloured pixels of the band.
    let (lo, hi) = (model_lo - gate, model_hi + gate);
    // Without colour there is nothing to follow through pixels without depth.
    let grow_no_depth = cfg.grow_no_depth && colour.is_some();
    while let Some((i, zp)) = queue.pop_front() {
        let (x, y) = (i % w, i / w);
        let step = cfg.grow_jump as f32 + cfg.grow_jump_rel as f32 * zp;
        let mut try_px = |xq: usize, yq: usize| {
            if !in_band(xq, yq) {
                return;
            }
            let q = yq * w + xq;
            if mask[q] || zmin[q].is_finite() {
                // Support pixels were classified already.
                return;
            }
            let zq = d[q];
            if !colour_step_ok(i, q) || !object_colour(q, !valid_depth(zq)) {
                return;
            }
            if valid_depth(zq) {
                if (zq - zp).abs() <= step && zq >= lo && zq <= hi {
                    mask[q] = true;
                    queue.push_back((q, zq));
                }
            } else if grow_no_depth {
                mask[q] = true;
                queue.push_back((q, zp));
            }
        };
        if x > 0 {
            try_px(x - 1, y);
        }
        try_px(x + 1, y);
        if y > 0 {
            try_px(x, y - 1);
        }
        try_px(x, y + 1);
    }
    // 5. Small holes filled, specks dropped (within the grown box).
    let area = mask.iter().filter(|&&m| m).count();
    let rect = (gx0, gy0, gx1, gy1);
    let max_hole = (cfg.max_hole_frac * area as f64).round() as usize;
    fill_holes(&mut mask, w, rect, max_hole);
    drop_specks(&mut mask, w, rect, cfg.min_piece_frac);
    let mut inter = 0usize;
    let mut union = 0usize;
    for y in gy0..gy1 {
        for x in gx0..gx1 {
            let i = y * w + x;
            let s = zmin[i].is_finite();
            inter += (s && mask[i]) as usize;
            union += (s || mask[i]) as usize;
        }
    }
    let mask = Image::from_vec(w, h, mask).unwrap_or_else(|_| Image::filled(w, h, false));
    PropagatedMask {
        mask,
        quality: if with_depth == 0 {
            0.0
        } else {
            confirmed as f64 / with_depth as f64
        },
        support_px: support,
        support_iou: if union == 0 {
            0.0
        } else {
            inter as f64 / union as f64
        },
        keyframes_used: order.len(),
    }
}

/// The support (finite `zmin`) dilated by a square of half-size `r`, over `rect`
/// (`x0, y0, x1, y1`, exclusive ends), row-major in that rectangle.
fn dilate_support(
    zmin: &[f32],
    w: usize,
    rect: (usize, usize, usize, usize),
    r: usize,
) -> Vec<bool> {
    let (x0, y0, x1, y1) = rect;
    let (bw, bh) = (x1 - x0, y1 - y0);
    // Horizontal pass: distance to the last support pixel seen from the left and the right.
    let mut horiz = vec![false; bw * bh];
    for y in 0..bh {
        let row = &zmin[(y0 + y) * w + x0..(y0 + y) * w + x1];
        let mut last: Option<usize> = None;
        for x in 0..bw {
            if row[x].is_finite() {
                last = Some(x);
            }
            if last.is_some_and(|l| x - l <= r) {
                horiz[y * bw + x] = true;
            }
        }
        last = None;
        for x in (0..bw).rev() {
            if row[x].is_finite() {
                last = Some(x);
            }
            if last.is_some_and(|l| l - x <= r) {
                horiz[y * bw + x] = true;
            }
        }
    }
    let mut out = vec![false; bw * bh];
    for x in 0..bw {
        let mut last: Option<usize> = None;
        for y in 0..bh {
            if horiz[y * bw + x] {
                last = Some(y);
            }
            if last.is_some_and(|l| y - l <= r) {
                out[y * bw + x] = true;
            }
        }
        last = None;
        for y in (0..bh).rev() {
            if horiz[y * bw + x] {
                last = Some(y);
            }
            if last.is_some_and(|l| l - y <= r) {
                out[y * bw + x] = true;
            }
        }
    }
    out
}

/// 4-connected pieces of the pixels of `rect` where `mask[i] == value`: for each piece its
/// pixel indices (full image) and whether it touches the rectangle's border.
fn pieces(
    mask: &[bool],
    w: usize,
    rect: (usize, usize, usize, usize),
    value: bool,
) -> Vec<(Vec<usize>, bool)> {
    let (x0, y0, x1, y1) = rect;
    let bw = x1 - x0;
    let mut seen = vec![false; bw * (y1 - y0)];
    let mut out = Vec::new();
    let mut stack = Vec::new();
    for sy in y0..y1 {
        for sx in x0..x1 {
            let s = sy * w + sx;
            if mask[s] != value || seen[(sy - y0) * bw + sx - x0] {
                continue;
            }
            seen[(sy - y0) * bw + sx - x0] = true;
            stack.push((sx, sy));
            let mut px = Vec::new();
            let mut border = false;
            while let Some((x, y)) = stack.pop() {
                px.push(y * w + x);
                if x == x0 || y == y0 || x + 1 == x1 || y + 1 == y1 {
                    border = true;
                }
                for (xq, yq) in neighbours4(x, y, (x0, y0, x1, y1)) {
                    let j = (yq - y0) * bw + xq - x0;
                    if mask[yq * w + xq] == value && !seen[j] {
                        seen[j] = true;
                        stack.push((xq, yq));
                    }
                }
            }
            out.push((px, border));
        }
    }
    out
}

/// The 4-neighbours of pixel `(x, y)` inside the rectangle `[x0, x1) x [y0, y1)` (left, right,
/// up, down).
fn neighbours4(
    x: usize,
    y: usize,
    (x0, y0, x1, y1): (usize, usize, usize, usize),
) -> impl Iterator<Item = (usize, usize)> {
    [
        (x > x0).then(|| (x - 1, y)),
        (x + 1 < x1).then_some((x + 1, y)),
        (y > y0).then(|| (x, y - 1)),
        (y + 1 < y1).then_some((x, y + 1)),
    ]
    .into_iter()
    .flatten()
}

/// Fills the enclosed holes (non-mask pieces not touching `rect`'s border) of at most
/// `max_hole` pixels.
pub(crate) fn fill_holes(
    mask: &mut [bool],
    w: usize,
    rect: (usize, usize, usize, usize),
    max_hole: usize,
) {
    for (px, border) in pieces(mask, w, rect, false) {
        if !border && px.len() <= max_hole {
            for i in px {
                mask[i] = true;
            }
        }
    }
}

/// Drops mask pieces smaller than `frac` times the largest piece.
fn drop_specks(mask: &mut [bool], w: usize, rect: (usize, usize, usize, usize), frac: f64) {
    let p = pieces(mask, w, rect, true);
    let largest = p.iter().map(|(px, _)| px.len()).max().unwrap_or(0);
    let min = (frac * largest as f64).ceil() as usize;
    for (px, _) in p {
        if px.len() < min {
            for i in px {
                mask[i] = false;
            }
        }
    }
}

/// Why [`mask_from_box`] could not make a mask.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BoxMaskError {
    /// The box is empty or lies outside the image.
    #[error("box ({0}, {1}, {2}, {3}) is empty or outside the {4}x{5} image")]
    BadBox(usize, usize, usize, usize, usize, usize),
    /// The depth image and the camera disagree in size.
    #[error("depth image is {0}x{1} but the camera is {2}x{3}")]
    SizeMismatch(usize, usize, usize, usize),
    /// No valid depth off the supporting plane near the box centre.
    #[error("no valid depth near the box centre (off the supporting plane)")]
    NoDepth,
}

/// Settings of [`mask_from_box`]; depths and distances in metres.
#[derive(Debug, Clone)]
pub struct BoxMaskConfig {
    /// Width of the box's border ring used to fit the supporting plane, as a share of the box's
    /// smaller side (at least 3 px).
    pub ring: f64,
    /// Plane inlier distance: `plane_tol + plane_tol_rel * z` metres.
    pub plane_tol: f64,
    /// Depth-proportional part of the plane inlier distance.
    pub plane_tol_rel: f64,
    /// A plane is removed only when at least this share of the ring's valid pixels lie on it.
    pub plane_min_share: f64,
    /// Neighbouring pixels are depth-continuous when their depths differ by at most
    /// `step + step_rel * z` metres.
    pub step: f64,
    /// Depth-proportional part of the continuity step.
    pub step_rel: f64,
    /// Histogram bin (metres) of the depth mode near the box centre.
    pub bin: f64,
    /// Share of the box (each side) around its centre where the depth mode is taken and seeds are.
    pub centre: f64,
    /// RANSAC hypotheses for the plane.
    pub iterations: usize,
    /// How many pixels out from the grown region pixels without depth are added.
    pub invalid_reach: usize,
}

impl Default for BoxMaskConfig {
    fn default() -> Self {
        Self {
            ring: 0.1,
            plane_tol: 0.006,
            plane_tol_rel: 0.004,
            plane_min_share: 0.25,
            step: 0.004,
            step_rel: 0.008,
            bin: 0.01,
            centre: 0.4,
            iterations: 256,
            invalid_reach: 4,
        }
    }
}

/// First object mask from a bounding-box prompt and depth alone (live start without a given mask).
///
/// `bbox = (x0, y0, x1, y1)` in pixels, exclusive ends (clamped to the image); `depth` in metres
/// (0 or non-finite = no reading) with intrinsics `camera`. Steps: (1) a plane is fitted by RANSAC
/// to the 3D points of the box's border ring (table, wall) and, when it holds enough of the ring,
/// every box pixel on it is excluded; (2) the dominant depth mode of the remaining pixels in the
/// box centre is taken as the object's depth; (3) a region grows from the centre pixels at that
/// depth over depth-continuous pixels inside the box, never further in depth from the mode than
/// the box's metric size; (4) enclosed holes are filled and only the largest piece is kept.
/// Deterministic (fixed RANSAC seed).
pub fn mask_from_box(
    depth: &Image<f32>,
    camera: &PinholeCamera,
    bbox: (usize, usize, usize, usize),
    cfg: &BoxMaskConfig,
) -> Result<Image<bool>, BoxMaskError> {
    use rand::{Rng, SeedableRng};
    let (w, h) = depth.size();
    if (w, h) != (camera.width, camera.height) {
        return Err(BoxMaskError::SizeMismatch(
            w,
            h,
            camera.width,
            camera.height,
        ));
    }
    let (x0, y0) = (bbox.0.min(w), bbox.1.min(h));
    let (x1, y1) = (bbox.2.min(w), bbox.3.min(h));
    if x1 <= x0 || y1 <= y0 {
        return Err(BoxMaskError::BadBox(bbox.0, bbox.1, bbox.2, bbox.3, w, h));
    }
    let (bw, bh) = (x1 - x0, y1 - y0);
    let z = depth.as_slice();
    let point = |x: usize, y: usize| -> Option<nalgebra::Vector3<f64>> {
        let d = z[y * w + x];
        valid_depth(d).then(|| camera.unproject(x as f64, y as f64, f64::from(d)))
    };

    // (1) Supporting plane from the border ring.
    let ring = ((cfg.ring * bw.min(bh) as f64).round() as usize).max(3);
    let mut ring_pts = Vec::new();
    for y in y0..y1 {
        for x in x0..x1 {
            let edge = (x - x0).min(x1 - 1 - x).min(y - y0).min(y1 - 1 - y);
            if edge < ring
                && let Some(p) = point(x, y)
            {
                ring_pts.push(p);
            }
        }
    }
    let tol = |p: &nalgebra::Vector3<f64>| cfg.plane_tol + cfg.plane_tol_rel * p.z;
    let mut plane: Option<(nalgebra::Vector3<f64>, f64)> = None;
    if ring_pts.len() >= 3 {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x5eed_b0c5);
        let mut best = (0usize, nalgebra::Vector3::zeros(), 0.0);
        for _ in 0..cfg.iterations {
            let a = ring_pts[rng.random_range(0..ring_pts.len())];
            let b = ring_pts[rng.random_range(0..ring_pts.len())];
            let c = ring_pts[rng.random_range(0..ring_pts.len())];
            let n = (b - a).cross(&(c - a));
            let norm = n.norm();
            if norm < 1e-9 {
                continue;
            }
            let n = n / norm;
            let off = n.dot(&a);
            let count = ring_pts
                .iter()
                .filter(|p| (n.dot(p) - off).abs() < tol(p))
                .count();
            if count > best.0 {
                best = (count, n, off);
            }
        }
        if best.0 as f64 >= cfg.plane_min_share * ring_pts.len() as f64 && best.0 >= 3 {
            // Least-squares refit on the inliers.
            let (n0, off0) = (best.1, best.2);
            let inl: Vec<_> = ring_pts
                .iter()
                .filter(|p| (n0.dot(p) - off0).abs() < tol(p))
                .collect();
            let c = inl.iter().fold(nalgebra::Vector3::zeros(), |s, p| s + **p) / inl.len() as f64;
            let cov = inl.iter().fold(nalgebra::Matrix3::zeros(), |s, p| {
                let d = **p - c;
                s + d * d.transpose()
            });
            let eig = nalgebra::SymmetricEigen::new(cov);
            let imin = eig.eigenvalues.imin();
            let n = eig.eigenvectors.column(imin).into_owned();
            plane = Some(if n.iter().all(|v| v.is_finite()) {
                (n, n.dot(&c))
            } else {
                (n0, off0)
            });
        }
    }
    let usable = |x: usize, y: usize| -> bool {
        match point(x, y) {
            None => false,
            Some(p) => plane.is_none_or(|(n, off)| (n.dot(&p) - off).abs() >= tol(&p)),
        }
    };

    // (2) Dominant depth mode in the centre.
    let cx0 = x0 + ((1.0 - cfg.centre) * 0.5 * bw as f64) as usize;
    let cx1 = (x1 - ((1.0 - cfg.centre) * 0.5 * bw as f64) as usize).max(cx0 + 1);
    let cy0 = y0 + ((1.0 - cfg.centre) * 0.5 * bh as f64) as usize;
    let cy1 = (y1 - ((1.0 - cfg.centre) * 0.5 * bh as f64) as usize).max(cy0 + 1);
    let mut centre_z = Vec::new();
    for y in cy0..cy1 {
        for x in cx0..cx1 {
            if usable(x, y) {
                centre_z.push(f64::from(z[y * w + x]));
            }
        }
    }
    if centre_z.is_empty() {
        return Err(BoxMaskError::NoDepth);
    }
    let zmin = centre_z.iter().copied().fold(f64::INFINITY, f64::min);
    let zmax = centre_z.iter().copied().fold(0.0, f64::max);
    let nb = (((zmax - zmin) / cfg.bin) as usize + 1).min(100_000);
    let mut hist = vec![0usize; nb];
    for &d in &centre_z {
        hist[(((d - zmin) / cfg.bin) as usize).min(nb - 1)] += 1;
    }
    let smooth = |i: usize| -> usize {
        hist[i] + if i > 0 { hist[i - 1] } else { 0 } + hist.get(i + 1).copied().unwrap_or(0)
    };
    let mode_bin = (0..nb)
        .max_by_key(|&i| (smooth(i), usize::MAX - i))
        .unwrap_or(0);
    let mode = zmin + (mode_bin as f64 + 0.5) * cfg.bin;

    // (3) Region growing over depth-continuous pixels.
    let reach = (bw as f64 / camera.fx).max(bh as f64 / camera.fy) * mode;
    let mut mask = vec![false; w * h];
    let mut queue = VecDeque::new();
    for y in cy0..cy1 {
        for x in cx0..cx1 {
            if usable(x, y) && (f64::from(z[y * w + x]) - mode).abs() <= 1.5 * cfg.bin {
                mask[y * w + x] = true;
                queue.push_back((x, y));
            }
        }
    }
    while let Some((x, y)) = queue.pop_front() {
        let zp = f64::from(z[y * w + x]);
        let step = cfg.step + cfg.step_rel * zp;
        for (nx, ny) in neighbours4(x, y, (x0, y0, x1, y1)) {
            let i = ny * w + nx;
            if !mask[i] && usable(nx, ny) {
                let zq = f64::from(z[i]);
                if (zq - zp).abs() <= step && (zq - mode).abs() <= reach {
                    mask[i] = true;
                    queue.push_back((nx, ny));
                }
            }
        }
    }

    // (4) Clean-up: pixels without depth next to the region (depth shadows and dropouts at the
    // silhouette, where stereo depth fails) join it, up to `invalid_reach` pixels out; then only
    // the largest piece is kept and its enclosed holes are filled.
    for _ in 0..cfg.invalid_reach {
        let mut add = Vec::new();
        for y in y0..y1 {
            for x in x0..x1 {
                let i = y * w + x;
                if !mask[i]
                    && !valid_depth(z[i])
                    && ((x > x0 && mask[i - 1])
                        || (x + 1 < x1 && mask[i + 1])
                        || (y > y0 && mask[i - w])
                        || (y + 1 < y1 && mask[i + w]))
                {
                    add.push(i);
                }
            }
        }
        if add.is_empty() {
            break;
        }
        for i in add {
            mask[i] = true;
        }
    }
    let rect = (x0, y0, x1, y1);
    drop_specks(&mut mask, w, rect, 1.0);
    fill_holes(&mut mask, w, rect, bw * bh);
    Image::from_vec(w, h, mask).map_err(|_| BoxMaskError::SizeMismatch(w, h, w, h))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::features::{FeatureConfig, FeatureExtractor};
    use crate::observation::{DenseConfig, Observation};
    use sixdope_geom::{Mat3, Vec3};

    const W: usize = 320;
    const H: usize = 240;

    fn cam() -> PinholeCamera {
        PinholeCamera::new(300.0, 300.0, 160.0, 120.0, W, H).expect("valid")
    }

    /// A 10 x 8 cm box face at 0.5 m centred at `(cx, cy)` pixels on a wall at 0.9 m.
    fn scene(cx: f64, cy: f64) -> (Image<f32>, Image<bool>) {
        let c = cam();
        let (hx, hy) = (0.05 * c.fx / 0.5, 0.04 * c.fy / 0.5);
        let inside =
            |x: usize, y: usize| (x as f64 - cx).abs() <= hx && (y as f64 - cy).abs() <= hy;
        let depth = Image::from_fn(W, H, |x, y| if inside(x, y) { 0.5 } else { 0.9 });
        let mask = Image::from_fn(W, H, inside);
        (depth, mask)
    }

    fn keyframe(depth: &Image<f32>, mask: &Image<bool>, pose: Se3) -> Keyframe {
        let rgb = Image::from_fn(W, H, |x, y| {
            let v = (128.0 + 90.0 * ((x as f64 * 0.4).sin() * (y as f64 * 0.3).cos())) as u8;
            [v, v, v]
        });
        let obs = Observation::build(
            0,
            &rgb,
            depth,
            mask,
            &cam(),
            &mut FeatureExtractor::new(),
            &FeatureConfig::default(),
            &DenseConfig::default(),
        );
        Keyframe {
            id: 0,
            obs,
            pose,
            fixed: true,
        }
    }

    #[test]
    fn a_moved_face_is_found_with_its_depth_edges_and_occluders_are_left_out() {
        let (d0, m0) = scene(160.0, 120.0);
        // Object frame = first camera frame.
        let kf = keyframe(&d0, &m0, Se3::identity());
        // The object moved 2 cm right: camera in object frame moved 2 cm left.
        let (d1, m1) = scene(160.0 + 0.02 * 300.0 / 0.5, 120.0);
        let exact = Se3::from_translation(Vec3::new(-0.02, 0.0, 0.0));
        let cfg = PropagationConfig::default();
        let p = propagate_mask(std::slice::from_ref(&kf), &exact, &d1, None, &cam(), &cfg);
        let iou = p.mask.iou(&m1);
        assert!(iou > 0.97, "IoU {iou}");
        assert!(p.quality > 0.95, "quality {}", p.quality);
        // A prediction 1 cm off: the region growing still snaps to the depth edges.
        let off = Se3::from_translation(Vec3::new(-0.01, 0.005, 0.0));
        let p = propagate_mask(std::slice::from_ref(&kf), &off, &d1, None, &cam(), &cfg);
        let iou = p.mask.iou(&m1);
        assert!(iou > 0.95, "IoU {iou} with a 1 cm prediction error");
        // 2.5 cm off: part of the support falls on the wall (quality drops), and the face's far
        // side lies beyond the growing band.
        let far = Se3::from_translation(Vec3::new(-0.045, 0.0, 0.0));
        let p = propagate_mask(std::slice::from_ref(&kf), &far, &d1, None, &cam(), &cfg);
        let iou = p.mask.iou(&m1);
        assert!(
            iou > 0.8 && iou < 0.95,
            "IoU {iou} with a 2.5 cm prediction error"
        );
        assert!(
            p.quality < 0.9,
            "quality {} should show the offset",
            p.quality
        );
        // An occluder 5 cm in front of the left third of the face is not in the mask.
        let mut d2 = d1.clone();
        let occ = |x: usize, y: usize| m1[(x, y)] && x < 168;
        for y in 0..H {
            for x in 0..W {
                if occ(x, y) {
                    d2[(x, y)] = 0.45;
                }
            }
        }
        let p = propagate_mask(std::slice::from_ref(&kf), &exact, &d2, None, &cam(), &cfg);
        let visible = Image::from_fn(W, H, |x, y| m1[(x, y)] && !occ(x, y));
        let iou = p.mask.iou(&visible);
        assert!(iou > 0.95, "IoU {iou} with the visible part");
        assert!(p.quality < 0.8 && p.quality > 0.3, "quality {}", p.quality);
    }

    #[test]
    fn colour_keeps_a_surface_touching_the_object_at_the_same_depth_out() {
        // The face of `scene` (yellow) stands on a grey strip at the same depth: depth alone
        // cannot tell them apart, colour can.
        let (mut d, m) = scene(160.0, 120.0);
        let (_, y1) = (0..H)
            .filter(|&y| m[(160, y)])
            .fold((H, 0), |a, y| (a.0.min(y), y));
        let strip = |x: usize, y: usize| y > y1 && y <= y1 + 25 && (100..220).contains(&x);
        for y in 0..H {
            for x in 0..W {
                if strip(x, y) {
                    d[(x, y)] = 0.5;
                }
            }
        }
        let rgb = Image::from_fn(W, H, |x, y| {
            if m[(x, y)] {
                [220, 190, 30]
            } else if strip(x, y) {
                [150, 150, 150]
            } else {
                [60, 60, 70]
            }
        });
        let kf = keyframe(&d, &m, Se3::identity());
        let cfg = PropagationConfig::default();
        let kfs = std::slice::from_ref(&kf);
        let with = propagate_mask(kfs, &Se3::identity(), &d, Some(&rgb), &cam(), &cfg);
        let without = propagate_mask(kfs, &Se3::identity(), &d, None, &cam(), &cfg);
        let (iw, io) = (with.mask.iou(&m), without.mask.iou(&m));
        assert!(iw > 0.97, "with colour: IoU {iw}");
        assert!(io < 0.9, "depth only should leak into the strip: IoU {io}");
        let leaked = |p: &PropagatedMask| {
            (0..H)
                .flat_map(|y| (0..W).map(move |x| (x, y)))
                .filter(|&(x, y)| strip(x, y) && p.mask[(x, y)])
                .count()
        };
        assert_eq!(leaked(&with), 0);
        assert!(leaked(&without) > 100);
        // A colour image of another size is ignored (depth only).
        let small = Image::filled(10, 10, [0u8; 3]);
        let p = propagate_mask(kfs, &Se3::identity(), &d, Some(&small), &cam(), &cfg);
        assert_eq!(p.mask.count(), without.mask.count());
    }

    #[test]
    fn no_keyframes_a_pose_out_of_view_or_wrong_sizes_give_an_empty_mask() {
        let (d0, m0) = scene(160.0, 120.0);
        let kf = keyframe(&d0, &m0, Se3::identity());
        let cfg = PropagationConfig::default();
        let p = propagate_mask(&[], &Se3::identity(), &d0, None, &cam(), &cfg);
        assert_eq!(p.mask.count(), 0);
        assert_eq!(p.quality, 0.0);
        // Object behind the camera.
        let behind = Se3::new(
            Mat3::from_diagonal(&Vec3::new(1.0, -1.0, -1.0)),
            Vec3::zeros(),
        );
        let p = propagate_mask(std::slice::from_ref(&kf), &behind, &d0, None, &cam(), &cfg);
        assert_eq!(p.mask.count(), 0);
        let small = Image::filled(10, 10, 0.5f32);
        let p = propagate_mask(
            std::slice::from_ref(&kf),
            &Se3::identity(),
            &small,
            None,
            &cam(),
            &cfg,
        );
        assert_eq!(p.mask.size(), (10, 10));
        assert_eq!(p.mask.count(), 0);
        let nan = Se3::from_translation(Vec3::new(f64::NAN, 0.0, 0.0));
        let p = propagate_mask(std::slice::from_ref(&kf), &nan, &d0, None, &cam(), &cfg);
        assert_eq!(p.mask.count(), 0);
    }

    #[test]
    fn constant_velocity_extrapolates_a_constant_twist_exactly_across_gaps() {
        let xi = Vec6::new(0.01, -0.004, 0.002, 0.03, -0.02, 0.05);
        let start = Se3::new(
            sixdope_geom::so3::exp(&Vec3::new(0.2, 0.1, -0.3)),
            Vec3::new(0.1, 0.0, -0.6),
        );
        let at = |i: usize| Se3::exp(&(xi * i as f64)) * start;
        let mut cv = ConstantVelocity::new();
        assert!(cv.predict(3).is_none());
        cv.push(2, at(2));
        // One pose only: the prediction is that pose.
        assert_eq!(cv.predict(3), Some(at(2)));
        cv.push(5, at(5));
        for i in [6, 7, 9] {
            let p = cv.predict(i).expect("has poses");
            let e = (p * at(i).inverse()).log().norm();
            assert!(e < 1e-9, "frame {i}: error {e}");
        }
        // Too far ahead: the last pose.
        assert_eq!(cv.predict(40), Some(at(5)));
        cv.reset_velocity();
        assert_eq!(cv.predict(6), Some(at(5)));
        // A restart (index going back) forgets the old history.
        cv.push(6, at(6));
        cv.push(1, at(1));
        assert_eq!(cv.predict(2), Some(at(1)));
        assert_eq!(cv.last_pose(), Some(at(1)));
    }
}
