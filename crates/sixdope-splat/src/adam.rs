//! Adam (Kingma & Ba 2015) for the splat model with one learning rate per parameter group, and
//! a plain vector version (e.g. for a camera twist). Optimizer state follows the model through
//! density control via [`SplatAdam::remap`].

use crate::SplatError;
use crate::density::Origin;
use crate::model::{SplatGrads, SplatModel};

/// Adam hyper-parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamConfig {
    /// Decay of the first moment.
    pub beta1: f64,
    /// Decay of the second moment.
    pub beta2: f64,
    /// Added to the root of the second moment.
    pub eps: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-15,
        }
    }
}

/// Adam state for a flat parameter vector.
#[derive(Debug, Clone, PartialEq)]
pub struct Adam {
    config: AdamConfig,
    m: Vec<f64>,
    v: Vec<f64>,
    t: u64,
}

impl Adam {
    /// State for `n` parameters, zero moments.
    pub fn new(n: usize, config: AdamConfig) -> Self {
        Self {
            config,
            m: vec![0.0; n],
            v: vec![0.0; n],
            t: 0,
        }
    }

    /// Number of parameters.
    pub fn len(&self) -> usize {
        self.m.len()
    }

    /// `true` for no parameters.
    pub fn is_empty(&self) -> bool {
        self.m.is_empty()
    }

    /// One descent step `params -= lr * m_hat / (sqrt(v_hat) + eps)`; `params` and `grads` must
    /// have this state's length and the gradients must be finite.
    pub fn step(&mut self, params: &mut [f64], grads: &[f64], lr: f64) -> Result<(), SplatError> {
        if params.len() != self.m.len() || grads.len() != self.m.len() {
            return Err(SplatError::BadParameter(format!(
                "Adam holds {} parameters, got {} values and {} gradients",
                self.m.len(),
                params.len(),
                grads.len()
            )));
        }
        if !lr.is_finite() || lr < 0.0 {
            return Err(SplatError::BadParameter(format!("learning rate {lr}")));
        }
        if let Some(i) = grads.iter().position(|g| !g.is_finite()) {
            return Err(SplatError::BadGradients(format!(
                "gradient {i} is not finite"
            )));
        }
        self.t += 1;
        let c = self.config;
        let bc1 = 1.0 - c.beta1.powi(self.t.min(i32::MAX as u64) as i32);
        let bc2 = 1.0 - c.beta2.powi(self.t.min(i32::MAX as u64) as i32);
        for ((p, g), (m, v)) in params
            .iter_mut()
            .zip(grads)
            .zip(self.m.iter_mut().zip(self.v.iter_mut()))
        {
            *m = c.beta1 * *m + (1.0 - c.beta1) * g;
            *v = c.beta2 * *v + (1.0 - c.beta2) * g * g;
            let mh = *m / bc1;
            let vh = *v / bc2;
            *p -= lr * mh / (vh.sqrt() + c.eps);
        }
        Ok(())
    }

    /// Rebuilds the state after the parameters were re-indexed: entry `i` of the new vector takes
    /// the moments of block `src` of size `block` when `origins[i]` is `Kept(src)`, zero when it
    /// is `New`.
    fn remap(&mut self, origins: &[Origin], block: usize) {
        let mut m = Vec::with_capacity(origins.len() * block);
        let mut v = Vec::with_capacity(origins.len() * block);
        for o in origins {
            match *o {
                Origin::Kept(src) => {
                    m.extend_from_slice(&self.m[src * block..(src + 1) * block]);
                    v.extend_from_slice(&self.v[src * block..(src + 1) * block]);
                }
                Origin::New(_) => {
                    m.extend(std::iter::repeat_n(0.0, block));
                    v.extend(std::iter::repeat_n(0.0, block));
                }
            }
        }
        self.m = m;
        self.v = v;
    }
}

/// Learning rate of each parameter group of a [`SplatModel`] (units of the parametrisation:
/// metres for means, log-units for scales, logits for opacity).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LearningRates {
    /// Centres, metres per step.
    pub means: f64,
    /// Raw quaternions.
    pub quats: f64,
    /// Log-scales.
    pub log_scales: f64,
    /// Opacity logits.
    pub opacity_logits: f64,
    /// Degree-0 SH colour coefficients.
    pub f_dc: f64,
    /// Degree-1 SH colour coefficients (used only for a model of degree 1; 0 freezes them).
    pub f_rest: f64,
}

impl Default for LearningRates {
    /// The 3DGS/2DGS defaults for a scene of about 1 m (scale `means` with the object size).
    fn default() -> Self {
        Self {
            means: 1.6e-4,
            quats: 1e-3,
            log_scales: 5e-3,
            opacity_logits: 5e-2,
            f_dc: 2.5e-3,
            f_rest: 2.5e-3 / 20.0,
        }
    }
}

/// Adam over every parameter group of a splat model.
#[derive(Debug, Clone, PartialEq)]
pub struct SplatAdam {
    /// Learning rates used by [`SplatAdam::step`]; change them between steps to schedule.
    pub lr: LearningRates,
    means: Adam,
    quats: Adam,
    log_scales: Adam,
    opacity_logits: Adam,
    f_dc: Adam,
    f_rest: Adam,
}

impl SplatAdam {
    /// Fresh state for a model of `n` splats.
    pub fn new(n: usize, lr: LearningRates, config: AdamConfig) -> Self {
        Self {
            lr,
            means: Adam::new(3 * n, config),
            quats: Adam::new(4 * n, config),
            log_scales: Adam::new(2 * n, config),
            opacity_logits: Adam::new(n, config),
            f_dc: Adam::new(3 * n, config),
            f_rest: Adam::new(0, config),
        }
    }

    /// One step on every group (a zero learning rate freezes a group).
    pub fn step(&mut self, model: &mut SplatModel, grads: &SplatGrads) -> Result<(), SplatError> {
        let n = model.len();
        if grads.len() != n || self.opacity_logits.len() != n {
            return Err(SplatError::BadParameter(format!(
                "optimizer for {} splats, model {n}, gradients {}",
                self.opacity_logits.len(),
                grads.len()
            )));
        }
        self.means.step(
            model.means.as_flattened_mut(),
            grads.means.as_flattened(),
            self.lr.means,
        )?;
        self.quats.step(
            model.quats.as_flattened_mut(),
            grads.quats.as_flattened(),
            self.lr.quats,
        )?;
        self.log_scales.step(
            model.log_scales.as_flattened_mut(),
            grads.log_scales.as_flattened(),
            self.lr.log_scales,
        )?;
        self.opacity_logits.step(
            &mut model.opacity_logits,
            &grads.opacity_logits,
            self.lr.opacity_logits,
        )?;
        self.f_dc.step(
            model.f_dc.as_flattened_mut(),
            grads.f_dc.as_flattened(),
            self.lr.f_dc,
        )?;
        // Degree 1 only; its state starts with the first step that has the coefficients.
        if !model.f_rest.is_empty() && self.lr.f_rest > 0.0 {
            if grads.f_rest.len() != n {
                return Err(SplatError::BadParameter(format!(
                    "the model has degree-1 SH but {} of its {n} gradients",
                    grads.f_rest.len()
                )));
            }
            if self.f_rest.len() != 9 * n {
                self.f_rest = Adam::new(9 * n, self.f_rest.config);
            }
            self.f_rest.step(
                model.f_rest.as_flattened_mut(),
                grads.f_rest.as_flattened(),
                self.lr.f_rest,
            )?;
        }
        Ok(())
    }

    /// Follows a density-control edit: kept splats keep their moments, new ones start at zero.
    pub fn remap(&mut self, origins: &[Origin]) {
        self.means.remap(origins, 3);
        self.quats.remap(origins, 4);
        self.log_scales.remap(origins, 2);
        self.opacity_logits.remap(origins, 1);
        self.f_dc.remap(origins, 3);
        if !self.f_rest.is_empty() {
            self.f_rest.remap(origins, 9);
        }
    }

    /// Number of splats the state is for.
    pub fn len(&self) -> usize {
        self.opacity_logits.len()
    }

    /// `true` for no splats.
    pub fn is_empty(&self) -> bool {
        self.opacity_logits.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adam_minimises_a_quadratic_and_checks_input() {
        // f(x) = sum (x_i - c_i)^2 with very different curvatures.
        let c = [1.0, -2.0, 0.5];
        let a = [1.0, 100.0, 0.01];
        let mut x = vec![0.0; 3];
        let mut opt = Adam::new(3, AdamConfig::default());
        for it in 0..3000 {
            let g: Vec<f64> = (0..3).map(|i| 2.0 * a[i] * (x[i] - c[i])).collect();
            let lr = if it < 2000 { 0.05 } else { 0.005 };
            opt.step(&mut x, &g, lr).unwrap();
        }
        for i in 0..3 {
            assert!((x[i] - c[i]).abs() < 1e-2, "{x:?}");
        }
        assert!(opt.step(&mut x, &[0.0; 2], 0.1).is_err());
        assert!(opt.step(&mut x, &[f64::NAN, 0.0, 0.0], 0.1).is_err());
        assert!(opt.step(&mut x, &[0.0; 3], f64::NAN).is_err());
    }

    #[test]
    fn first_step_moves_by_learning_rate_and_remap_keeps_state() {
        let mut x = vec![0.0, 0.0];
        let mut opt = Adam::new(2, AdamConfig::default());
        opt.step(&mut x, &[3.0, -1e-6], 0.1).unwrap();
        // Bias-corrected first step is lr * sign(g).
        assert!(
            (x[0] + 0.1).abs() < 1e-9 && (x[1] - 0.1).abs() < 1e-6,
            "{x:?}"
        );
        let before = opt.m[1];
        opt.remap(&[Origin::Kept(1), Origin::New(0), Origin::Kept(1)], 1);
        assert_eq!(opt.m, vec![before, 0.0, before]);
    }
}
