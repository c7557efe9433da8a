//! Regularizers on the splats' own parameters, added to a render's gradients before the
//! optimizer step.
//!
//! [`opacity_entropy`] pushes each opacity towards 0 or 1. An object surface is opaque, but the
//! photometric loss alone is content to leave front surfels partly transparent and blend in
//! splats behind them: the object field's model renders its depth (`depth / alpha`, and even the
//! median depth) behind the true surface, and poses aligned to it move towards their cameras.
//! The term lessens that (the object field's `FieldConfig::opacity_entropy` documents the
//! measurements).

use crate::SplatError;
use crate::model::{SplatGrads, SplatModel, sigmoid};

/// Adds `weight * sum_i H(o_i)` over the splats seen in the render to the loss whose gradients
/// are `grads` (for `model`), and returns that term. `H(o) = -o ln o - (1 - o) ln(1 - o)` (nats)
/// is the binary entropy of opacity `o = sigmoid(logit)`; its gradient with respect to the logit
/// `l` is `-l o (1 - o)`, so a gradient step moves every logit away from 0. A splat counts as
/// seen when its image-plane positional gradient ([`SplatGrads::mean2d_norm`]) is non-zero, as in
/// [`crate::density::GradStats`]: the term acts on the splats the view trains and leaves the rest
/// (hidden, or out of the crop) as they are.
///
/// `weight` is per splat and per nat, to be compared with the gradients of the image loss a
/// view gives a splat's logit (on the order of 1e-6 for the object field's crops, whose loss is
/// a mean over pixels).
pub fn opacity_entropy(
    model: &SplatModel,
    grads: &mut SplatGrads,
    weight: f64,
) -> Result<f64, SplatError> {
    if grads.len() != model.len() {
        return Err(SplatError::BadGradients(format!(
            "gradients of {} splats for a model of {}",
            grads.len(),
            model.len()
        )));
    }
    if weight == 0.0 {
        return Ok(0.0);
    }
    if !weight.is_finite() || weight < 0.0 {
        return Err(SplatError::BadParameter(format!(
            "opacity entropy weight {weight} is not a finite non-negative number"
        )));
    }
    let mut total = 0.0;
    for ((&l, g), &seen) in model
        .opacity_logits
        .iter()
        .zip(grads.opacity_logits.iter_mut())
        .zip(&grads.mean2d_norm)
    {
        if seen.is_nan() || seen <= 0.0 {
            continue;
        }
        let o = sigmoid(l);
        // H = ln(1 + e^-l) + l (1 - o): the same as -o ln o - (1 - o) ln(1 - o), without the
        // logarithms of 0 that saturated opacities would give.
        total += softplus(-l) + l * (1.0 - o);
        *g += -weight * l * o * (1.0 - o);
    }
    Ok(weight * total)
}

/// `ln(1 + e^x)` without overflow for large `x`.
fn softplus(x: f64) -> f64 {
    if x > 30.0 { x } else { x.exp().ln_1p() }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::logit;

    /// `n` splats with these opacities; only the arrays `opacity_entropy` reads (the logits, and
    /// the means for the count) are filled.
    fn model(opacities: &[f64]) -> SplatModel {
        SplatModel {
            means: vec![[0.0; 3]; opacities.len()],
            opacity_logits: opacities.iter().map(|&o| logit(o)).collect(),
            ..SplatModel::default()
        }
    }

    /// The binary entropy in its textbook form, the reference for the logit form above.
    fn h(o: f64) -> f64 {
        -o * o.ln() - (1.0 - o) * (1.0 - o).ln()
    }

    fn seen_all(n: usize) -> SplatGrads {
        let mut g = SplatGrads::zeros(n);
        g.mean2d_norm.iter_mut().for_each(|x| *x = 1.0);
        g
    }

    #[test]
    fn entropy_matches_its_closed_form_and_finite_differences() {
        let ops = [1e-6, 0.05, 0.3, 0.5, 0.7, 0.95, 1.0 - 1e-6];
        let m = model(&ops);
        let w = 0.7;
        let mut g = seen_all(m.len());
        let loss = opacity_entropy(&m, &mut g, w).unwrap();
        let closed: f64 = ops.iter().map(|&o| h(o)).sum();
        assert!((loss - w * closed).abs() < 1e-9, "{loss} vs {}", w * closed);
        let h = 1e-6;
        for i in 0..ops.len() {
            let at = |d: f64| {
                let mut mm = m.clone();
                mm.opacity_logits[i] += d;
                let mut gg = seen_all(mm.len());
                opacity_entropy(&mm, &mut gg, w).unwrap()
            };
            let fd = (at(h) - at(-h)) / (2.0 * h);
            assert!(
                (fd - g.opacity_logits[i]).abs() < 1e-6 * (1.0 + fd.abs()),
                "splat {i}: finite difference {fd}, analytic {}",
                g.opacity_logits[i]
            );
        }
        // Opacity 0.5 is the maximum: no gradient there; below it the step lowers the logit,
        // above it raises it.
        assert!(g.opacity_logits[3].abs() < 1e-12);
        assert!(g.opacity_logits[1] > 0.0 && g.opacity_logits[5] < 0.0);
    }

    #[test]
    fn unseen_splats_are_left_alone_and_bad_input_is_an_error() {
        let m = model(&[0.3, 0.6]);
        let mut g = SplatGrads::zeros(2);
        g.mean2d_norm[1] = 0.5;
        let loss = opacity_entropy(&m, &mut g, 1.0).unwrap();
        assert_eq!(g.opacity_logits[0], 0.0);
        assert!(g.opacity_logits[1] < 0.0);
        assert!((loss - h(0.6)).abs() < 1e-12);
        assert!(opacity_entropy(&m, &mut SplatGrads::zeros(3), 1.0).is_err());
        assert!(opacity_entropy(&m, &mut g, f64::NAN).is_err());
        assert!(opacity_entropy(&m, &mut g, -1.0).is_err());
        let before = g.clone();
        assert_eq!(opacity_entropy(&m, &mut g, 0.0).unwrap(), 0.0);
        assert_eq!(g, before);
        // Saturated opacities give finite values.
        let sat = SplatModel {
            opacity_logits: vec![800.0, -800.0],
            ..model(&[0.5, 0.5])
        };
        let mut gs = seen_all(2);
        let l = opacity_entropy(&sat, &mut gs, 1.0).unwrap();
        assert!(l.is_finite() && l.abs() < 1e-12, "{l}");
        assert!(gs.opacity_logits.iter().all(|x| x.is_finite()));
    }
}
