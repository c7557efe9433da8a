//! Adaptive density control of the object field: clone and split splats whose accumulated
//! image-plane positional gradient is large (3DGS), opacity-percentile pruning (6DOPE-GS: prune
//! the bottom 5 % by opacity until the 95th percentile exceeds a threshold), a scale cap and a
//! count cap. Every edit returns the [`Origin`] of each new splat so that optimizer state
//! ([`crate::SplatAdam::remap`]) and statistics ([`GradStats::remap`]) can follow.

use sixdope_geom::Vec3;

use crate::SplatError;
use crate::model::{SplatGrads, SplatModel};

/// Where a splat of an edited model comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Origin {
    /// The unchanged splat that had this index before the edit (keeps optimizer state).
    Kept(usize),
    /// A new splat derived from the splat with this old index (fresh optimizer state).
    New(usize),
}

/// Running sums of the positional gradient norm per splat (over views and steps).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GradStats {
    /// Sum of `mean2d_norm` over the renders in which the splat was visible.
    pub sum: Vec<f64>,
    /// Number of such renders.
    pub count: Vec<u32>,
}

impl GradStats {
    /// Empty statistics for `n` splats.
    pub fn new(n: usize) -> Self {
        Self {
            sum: vec![0.0; n],
            count: vec![0; n],
        }
    }

    /// Adds the gradients of one render (a splat counts as seen when its gradient is non-zero).
    pub fn add(&mut self, grads: &SplatGrads) -> Result<(), SplatError> {
        if grads.len() != self.sum.len() {
            return Err(SplatError::BadParameter(format!(
                "statistics for {} splats, gradients for {}",
                self.sum.len(),
                grads.len()
            )));
        }
        for (i, &g) in grads.mean2d_norm.iter().enumerate() {
            if g > 0.0 && g.is_finite() {
                self.sum[i] += g;
                self.count[i] += 1;
            }
        }
        Ok(())
    }

    /// Mean positional gradient of splat `i` (0 if never seen).
    pub fn mean(&self, i: usize) -> f64 {
        if self.count[i] == 0 {
            0.0
        } else {
            self.sum[i] / self.count[i] as f64
        }
    }

    /// Follows an edit: kept splats keep their sums, new ones start empty.
    pub fn remap(&mut self, origins: &[Origin]) {
        let (mut s, mut c) = (
            Vec::with_capacity(origins.len()),
            Vec::with_capacity(origins.len()),
        );
        for o in origins {
            match *o {
                Origin::Kept(i) => {
                    s.push(self.sum[i]);
                    c.push(self.count[i]);
                }
                Origin::New(_) => {
                    s.push(0.0);
                    c.push(0);
                }
            }
        }
        self.sum = s;
        self.count = c;
    }
}

/// Parameters of [`densify`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DensifyParams {
    /// Splats whose mean positional gradient (loss per pixel) exceeds this are densified.
    pub grad_threshold: f64,
    /// Splats whose larger scale (metres) is at most this are cloned, larger ones split.
    pub split_scale: f64,
}

/// Clones small and splits large splats with a high mean positional gradient. A clone is an
/// exact copy appended at the end (optimisation then separates the pair). A split replaces the
/// splat by two children at `+-0.78 s` along its longer axis with that scale divided by 1.6 (so
/// the pair keeps the variance along the axis, `0.78^2 + 1/1.6^2 = 1`), the other scale and all
/// other parameters unchanged. Returns the origins of the new model's splats.
pub fn densify(
    model: &mut SplatModel,
    stats: &GradStats,
    params: DensifyParams,
) -> Result<Vec<Origin>, SplatError> {
    if stats.sum.len() != model.len() {
        return Err(SplatError::BadParameter(format!(
            "statistics for {} splats, model has {}",
            stats.sum.len(),
            model.len()
        )));
    }
    let valid = params.grad_threshold >= 0.0 && params.split_scale > 0.0;
    if !valid {
        return Err(SplatError::BadParameter(format!("{params:?}")));
    }
    let n = model.len();
    let mut keep = Vec::with_capacity(n);
    let mut origins = Vec::with_capacity(n);
    let mut added = SplatModel::new();
    let mut added_origins = Vec::new();
    for i in 0..n {
        if stats.mean(i) <= params.grad_threshold {
            keep.push(i);
            origins.push(Origin::Kept(i));
            continue;
        }
        let s = model.scales(i);
        if s[0].max(s[1]) <= params.split_scale {
            keep.push(i);
            origins.push(Origin::Kept(i));
            added.extend(&model.select(&[i]));
            added_origins.push(Origin::New(i));
        } else {
            let axis = if s[0] >= s[1] { 0 } else { 1 };
            let t: Vec3 = model.rotation(i).column(axis).into_owned();
            let off = t * (0.78 * s[axis]);
            for sign in [1.0, -1.0] {
                let mut c = model.select(&[i]);
                for k in 0..3 {
                    c.means[0][k] += sign * off[k];
                }
                c.log_scales[0][axis] -= 1.6f64.ln();
                added.extend(&c);
                added_origins.push(Origin::New(i));
            }
        }
    }
    let mut out = model.select(&keep);
    out.extend(&added);
    origins.extend(added_origins);
    *model = out;
    Ok(origins)
}

/// Opacity value at the `q`-quantile (nearest rank) of the model.
pub fn opacity_percentile(model: &SplatModel, q: f64) -> Option<f64> {
    if model.is_empty() {
        return None;
    }
    let mut o: Vec<f64> = (0..model.len()).map(|i| model.opacity(i)).collect();
    o.sort_by(f64::total_cmp);
    let rank = ((q.clamp(0.0, 1.0) * o.len() as f64).ceil() as usize).clamp(1, o.len());
    Some(o[rank - 1])
}

/// Opacity-percentile pruning (6DOPE-GS): while the 95th percentile of opacity does not exceed
/// `tau`, remove the `fraction` (e.g. 0.05) of splats with the lowest opacity (at least one;
/// ties broken by index), for at most `max_rounds` rounds (1 = one pruning per call, as when
/// called periodically during training). Returns the origins of the remaining splats.
pub fn prune_opacity_percentile(
    model: &mut SplatModel,
    tau: f64,
    fraction: f64,
    max_rounds: usize,
) -> Result<Vec<Origin>, SplatError> {
    let valid = fraction > 0.0 && fraction < 1.0 && tau.is_finite();
    if !valid {
        return Err(SplatError::BadParameter(format!(
            "fraction {fraction} must be in (0, 1) and tau {tau} finite"
        )));
    }
    let mut alive: Vec<usize> = (0..model.len()).collect();
    for _ in 0..max_rounds {
        let current = model.select(&alive);
        match opacity_percentile(&current, 0.95) {
            Some(p) if p <= tau => {}
            _ => break,
        }
        let mut order: Vec<usize> = (0..alive.len()).collect();
        order.sort_by(|&a, &b| {
            current.opacity_logits[a]
                .total_cmp(&current.opacity_logits[b])
                .then(a.cmp(&b))
        });
        let n_prune = ((fraction * alive.len() as f64).floor() as usize).max(1);
        let mut drop = vec![false; alive.len()];
        for &j in &order[..n_prune.min(alive.len())] {
            drop[j] = true;
        }
        alive = alive
            .iter()
            .zip(&drop)
            .filter(|(_, d)| !**d)
            .map(|(&i, _)| i)
            .collect();
    }
    *model = model.select(&alive);
    Ok(alive.into_iter().map(Origin::Kept).collect())
}

/// Removes splats whose opacity is below `min_opacity` (e.g. 1/255, invisible anyway).
pub fn prune_transparent(model: &mut SplatModel, min_opacity: f64) -> Vec<Origin> {
    let alive: Vec<usize> = (0..model.len())
        .filter(|&i| model.opacity(i) >= min_opacity)
        .collect();
    *model = model.select(&alive);
    alive.into_iter().map(Origin::Kept).collect()
}

/// Clamps every scale to at most `max_scale` metres (object-centric models keep splats small).
/// The model keeps its indices, so optimizer state needs no remap.
pub fn cap_scales(model: &mut SplatModel, max_scale: f64) -> Result<(), SplatError> {
    if !(max_scale > 0.0 && max_scale.is_finite()) {
        return Err(SplatError::BadParameter(format!("max scale {max_scale}")));
    }
    let cap = max_scale.ln();
    for s in &mut model.log_scales {
        s[0] = s[0].min(cap);
        s[1] = s[1].min(cap);
    }
    Ok(())
}

/// Keeps at most `max_count` splats, those of highest opacity (ties by index), in their
/// original order. Returns the origins.
pub fn cap_count(model: &mut SplatModel, max_count: usize) -> Vec<Origin> {
    if model.len() <= max_count {
        return (0..model.len()).map(Origin::Kept).collect();
    }
    let mut order: Vec<usize> = (0..model.len()).collect();
    order.sort_by(|&a, &b| {
        model.opacity_logits[b]
            .total_cmp(&model.opacity_logits[a])
            .then(a.cmp(&b))
    });
    let mut keep: Vec<usize> = order[..max_count].to_vec();
    keep.sort_unstable();
    *model = model.select(&keep);
    keep.into_iter().map(Origin::Kept).collect()
}
