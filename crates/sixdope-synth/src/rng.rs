//! Counter-based random numbers: every value is a hash of `(seed, frame, pixel, stream)`, so noise
//! is the same whatever the thread schedule, and any frame can be rendered on its own.

/// SplitMix64 finaliser: a strong 64-bit mix.
#[inline]
pub(crate) fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Hash of three words.
#[inline]
pub(crate) fn hash3(a: u64, b: u64, c: u64) -> u64 {
    mix64(a ^ mix64(b ^ mix64(c)))
}

/// Uniform in `[0, 1)` from the top 24 bits of `h`.
#[inline]
pub(crate) fn unit(h: u64) -> f32 {
    (h >> 40) as f32 * (1.0 / 16_777_216.0)
}

/// Approximately standard normal (sum of four 16-bit uniforms, scaled to unit variance; bounded
/// by +-3.46): cheap and good enough for sensor noise.
#[inline]
pub(crate) fn gauss(h: u64) -> f32 {
    let s = (h & 0xFFFF) + ((h >> 16) & 0xFFFF) + ((h >> 32) & 0xFFFF) + (h >> 48);
    // Mean 2 * 65535, variance 4 * (65536^2 - 1) / 12.
    (s as f32 - 131_070.0) * (1.732_050_8 / 65_536.0)
}

/// Standard normal quantiles at `(i + 0.5) / 4096`, `i` in `0..4096`: indexing it with 12 random
/// bits gives a normal deviate (to 12-bit resolution) for the price of one load.
pub(crate) fn gauss_table() -> &'static [f32; 4096] {
    static TABLE: std::sync::OnceLock<[f32; 4096]> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| std::array::from_fn(|i| normal_quantile((i as f64 + 0.5) / 4096.0) as f32))
}

/// Inverse of the standard normal CDF (Acklam's rational approximation, relative error
/// below 1.2e-9), for `p` in `(0, 1)`.
pub(crate) fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < 0.024_25 {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - 0.024_25 {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gauss_has_unit_moments_and_unit_is_uniform() {
        let n = 200_000u64;
        let (mut s1, mut s2, mut u1) = (0.0f64, 0.0f64, 0.0f64);
        let (mut t1, mut t2) = (0.0f64, 0.0f64);
        let lut = gauss_table();
        for i in 0..n {
            let g = gauss(hash3(1, 2, i)) as f64;
            s1 += g;
            s2 += g * g;
            u1 += unit(hash3(3, 4, i)) as f64;
            let t = lut[(hash3(5, 6, i) & 4095) as usize] as f64;
            t1 += t;
            t2 += t * t;
        }
        let mean = s1 / n as f64;
        let var = s2 / n as f64 - mean * mean;
        assert!(mean.abs() < 0.01, "{mean}");
        assert!((var - 1.0).abs() < 0.01, "{var}");
        let (tm, tv) = (t1 / n as f64, t2 / n as f64 - (t1 / n as f64).powi(2));
        assert!(tm.abs() < 0.01 && (tv - 1.0).abs() < 0.01, "{tm} {tv}");
        // Quantiles against known values of the normal distribution.
        assert!((normal_quantile(0.975) - 1.959_963_984_540_054).abs() < 1e-8);
        assert!((normal_quantile(0.5)).abs() < 1e-12);
        assert!((normal_quantile(0.001) + 3.090_232_306_167_813_5).abs() < 1e-7);
        assert!((u1 / n as f64 - 0.5).abs() < 0.005);
    }
}
