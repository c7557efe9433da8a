//! Area under the accuracy-threshold curve of pose errors, as the BundleTrack / BundleSDF benchmark
//! scripts compute it (their `VOCap` / `compute_auc`), plus the 1 mm-grid trapezoid variant
//! (`compute_auc_sklearn` of the FoundationPose scripts) for comparison.
//!
//! Both read a list of per-frame errors in metres (ADD or ADD-S) and return a percentage in
//! `[0, 100]`: 100 when every error is 0, 0 when none is below the threshold. Errors that are
//! `+inf` or NaN (frames with ground truth but no prediction) count in the denominator and never
//! below any threshold, i.e. as failures.

/// The field's pose AUC in percent over thresholds `[0, max_m]` metres (BundleSDF uses 0.1 m).
///
/// Steps, exactly as `compute_auc` in BundleSDF's `Utils.py` and `VOCap` in BundleTrack's
/// `eval_ycbineoat.py`:
/// 1. sort the `n` errors ascending; the accuracy ("precision") at the `k`-th is `k / n`;
/// 2. keep the errors strictly below `max_m` (none kept: the AUC is 0);
/// 3. pad the curve with `(0, 0)` in front and `(max_m, last kept accuracy)` at the end;
/// 4. take the monotone envelope by a forward running maximum (as those scripts do);
/// 5. sum `(r_i - r_{i-1}) * p_i` over the points where the error changes, divide by `max_m`.
///
/// This equals the exact area under the empirical accuracy curve plus
/// `(largest kept error) / (n * max_m)`: e.g. `n` frames that all err by `max_m / 2` score
/// `50 + 50 / n`. An empty list scores 0.
pub fn auc_voc(errors_m: &[f64], max_m: f64) -> f64 {
    let n = errors_m.len();
    if n == 0 || max_m.is_nan() || max_m <= 0.0 {
        return 0.0;
    }
    let mut sorted: Vec<f64> = errors_m
        .iter()
        .map(|&e| if e.is_nan() { f64::INFINITY } else { e })
        .collect();
    sorted.sort_by(f64::total_cmp);
    let kept = sorted.partition_point(|&e| e < max_m);
    if kept == 0 {
        return 0.0;
    }
    // mrec = [0, e_1 .. e_k, max]; mpre = [0, 1/n .. k/n, k/n]
    let mut mrec = Vec::with_capacity(kept + 2);
    let mut mpre = Vec::with_capacity(kept + 2);
    mrec.push(0.0);
    mpre.push(0.0);
    for (i, &e) in sorted[..kept].iter().enumerate() {
        mrec.push(e);
        mpre.push((i + 1) as f64 / n as f64);
    }
    mrec.push(max_m);
    mpre.push(kept as f64 / n as f64);
    for i in 1..mpre.len() {
        mpre[i] = mpre[i].max(mpre[i - 1]);
    }
    let mut area = 0.0;
    for i in 1..mrec.len() {
        if mrec[i] != mrec[i - 1] {
            area += (mrec[i] - mrec[i - 1]) * mpre[i];
        }
    }
    area / max_m * 100.0
}

/// The grid variant in percent (`compute_auc_sklearn` of the FoundationPose scripts): the
/// accuracy `#{e <= x} / n` on thresholds `x = 0, step, 2 step, .., max_m` (held at 1 once it
/// reaches 1), integrated with the trapezoid rule and divided by `max_m`.
///
/// It approximates the exact area under the empirical accuracy curve to within `step / max_m`;
/// [`auc_voc`] is the one the BundleSDF tables use and the one [`crate::PoseReport`] reports.
pub fn auc_grid(errors_m: &[f64], max_m: f64, step_m: f64) -> f64 {
    let n = errors_m.len();
    if n == 0 || max_m.is_nan() || max_m <= 0.0 || step_m.is_nan() || step_m <= 0.0 {
        return 0.0;
    }
    let mut sorted: Vec<f64> = errors_m
        .iter()
        .map(|&e| if e.is_nan() { f64::INFINITY } else { e })
        .collect();
    sorted.sort_by(f64::total_cmp);
    // numpy: arange(0, max + step, step) has ceil((max + step) / step) elements, x_i = i * step.
    let count = ((max_m + step_m) / step_m).ceil() as usize;
    let mut ys = vec![1.0; count];
    let mut xs = Vec::with_capacity(count);
    let mut done = false;
    for (i, y) in ys.iter_mut().enumerate() {
        let x = i as f64 * step_m;
        xs.push(x);
        if !done {
            *y = sorted.partition_point(|&e| e <= x) as f64 / n as f64;
            done = *y >= 1.0;
        }
    }
    let mut area = 0.0;
    for i in 1..count {
        area += (xs[i] - xs[i - 1]) * 0.5 * (ys[i] + ys[i - 1]);
    }
    area / max_m * 100.0
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Exact area under the empirical accuracy curve over [0, max], in percent.
    fn exact_area(errors: &[f64], max: f64) -> f64 {
        let n = errors.len() as f64;
        errors
            .iter()
            .map(|&e| (max - e.min(max)).max(0.0))
            .sum::<f64>()
            / n
            / max
            * 100.0
    }

    #[test]
    fn hand_computed_cases() {
        assert_eq!(auc_voc(&[0.0; 10], 0.1), 100.0);
        assert_eq!(auc_voc(&[], 0.1), 0.0);
        assert_eq!(auc_voc(&[0.1, 0.2, f64::INFINITY], 0.1), 0.0);
        // n errors of 5 cm: 50 + 50 / n.
        for n in [1usize, 4, 100] {
            let a = auc_voc(&vec![0.05; n], 0.1);
            assert!((a - (50.0 + 50.0 / n as f64)).abs() < 1e-9, "{n}: {a}");
        }
        // [0.02, 0.06, inf, inf]: mrec 0,.02,.06,.1 ; mpre 0,.25,.5,.5
        // area = .02*.25 + .04*.5 + .04*.5 = 0.045 -> 45 %.
        let a = auc_voc(&[f64::INFINITY, 0.06, f64::NAN, 0.02], 0.1);
        assert!((a - 45.0).abs() < 1e-9, "{a}");
        // Grid: constant 5 cm -> y = 0 up to 0.049, 1 from 0.05: 0.0505 / 0.1.
        let g = auc_grid(&[0.05; 7], 0.1, 0.001);
        assert!((g - 50.5).abs() < 1e-9, "{g}");
        assert!((auc_grid(&[0.0; 3], 0.1, 0.001) - 100.0).abs() < 1e-9);
        assert_eq!(auc_grid(&[f64::INFINITY], 0.1, 0.001), 0.0);
    }

    #[test]
    fn voc_is_exact_area_plus_last_kept_over_n() {
        let errors: Vec<f64> = (0..257)
            .map(|i| {
                let f = i as f64;
                if i % 17 == 0 {
                    f64::INFINITY
                } else {
                    0.13 * (f * 0.618).fract().powi(2)
                }
            })
            .collect();
        let max = 0.1;
        let exact = exact_area(&errors, max);
        let last_kept = errors
            .iter()
            .copied()
            .filter(|&e| e < max)
            .fold(0.0, f64::max);
        let voc = auc_voc(&errors, max);
        let expect = exact + last_kept / (errors.len() as f64 * max) * 100.0;
        assert!((voc - expect).abs() < 1e-9, "{voc} vs {expect}");
        // The grid variant approximates the same area to within a step.
        let grid = auc_grid(&errors, max, 0.001);
        assert!((grid - exact).abs() < 1.0, "{grid} vs {exact}");
    }
}
