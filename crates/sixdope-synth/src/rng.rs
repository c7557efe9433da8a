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

/// Unit-variance, zero-mean triangular deviate from 32 random bits (sum of two 16-bit
/// uniforms): a cheaper stand-in for a Gaussian in per-pixel noise.
#[inline]
pub(crate) fn tri(x: u32) -> f32 {
    ((x & 0xFFFF) as f32 + (x >> 16) as f32 - 65_535.0) * (2.449_489_8 / 65_536.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gauss_has_unit_moments_and_unit_is_uniform() {
        let n = 200_000u64;
        let (mut s1, mut s2, mut u1) = (0.0f64, 0.0f64, 0.0f64);
        let (mut t1, mut t2) = (0.0f64, 0.0f64);
        for i in 0..n {
            let g = gauss(hash3(1, 2, i)) as f64;
            s1 += g;
            s2 += g * g;
            u1 += unit(hash3(3, 4, i)) as f64;
            let t = tri(hash3(5, 6, i) as u32) as f64;
            t1 += t;
            t2 += t * t;
        }
        let mean = s1 / n as f64;
        let var = s2 / n as f64 - mean * mean;
        assert!(mean.abs() < 0.01, "{mean}");
        assert!((var - 1.0).abs() < 0.01, "{var}");
        let (tm, tv) = (t1 / n as f64, t2 / n as f64 - (t1 / n as f64).powi(2));
        assert!(tm.abs() < 0.01 && (tv - 1.0).abs() < 0.01, "{tm} {tv}");
        assert!((u1 / n as f64 - 0.5).abs() < 0.005);
    }
}
