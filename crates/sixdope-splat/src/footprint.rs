//! Per-render screen footprints of the projected splats, computed once per render and shared by
//! the forward and backward passes of both kernels and by every tile a splat reaches: the row
//! spans (on each row of a splat's box, the columns where it can reach alpha 1/255) and, for the
//! `f32` kernels, the cofactor planes of `M`.
//!
//! Computing the spans per tile entry instead repeats the square roots of a row for every tile the
//! row crosses (a splat of the 20k-splat benchmark object reaches 2.6 tiles) and was about a
//! fifth of the forward pass.

use rayon::prelude::*;
use wide::f64x4;

use crate::project::Projected;
use crate::raster::cross;

/// Row spans and cofactor planes of every projected splat (indexed like the depth-sorted
/// `Projected` list the tiles refer to).
#[derive(Debug, Clone, Default)]
pub(crate) struct Footprints {
    /// Splat `j`'s rows are `spans[offsets[j]..offsets[j + 1]]`, one per row of its box from
    /// its top row `bbox[1]` down.
    offsets: Vec<usize>,
    /// Inclusive image columns `(lo, hi)` of a row; `lo > hi` when the row is empty.
    spans: Vec<(u16, u16)>,
    /// `A = M_1 x M_2`, `B = M_2 x M_0`, `C = M_0 x M_1` (rows `M_k` of `M`): at the sample
    /// `p`, `h_u x h_v = p_x A + p_y B + C`.
    planes: Vec<[[f64; 3]; 3]>,
}

/// Largest image side the spans can index (`u16` columns).
pub(crate) const MAX_SIDE: usize = u16::MAX as usize;

impl Footprints {
    /// Footprints of `proj` (whose boxes lie inside an image of at most [`MAX_SIDE`] columns).
    pub(crate) fn build(proj: &[Projected]) -> Self {
        let mut offsets = Vec::with_capacity(proj.len() + 1);
        let mut total = 0usize;
        offsets.push(0);
        for s in proj {
            total += (s.bbox[3] - s.bbox[1]) as usize + 1;
            offsets.push(total);
        }
        let mut spans = vec![(1u16, 0u16); total];
        let mut parts = Vec::with_capacity(proj.len());
        let mut rest = &mut spans[..];
        for j in 0..proj.len() {
            let (part, tail) = rest.split_at_mut(offsets[j + 1] - offsets[j]);
            parts.push(part);
            rest = tail;
        }
        parts
            .into_par_iter()
            .zip(proj.par_iter())
            .for_each(|(out, s)| row_spans(s, out));
        let planes = proj
            .par_iter()
            .map(|s| {
                let m = &s.m;
                let r0 = [m[0], m[1], m[2]];
                let r1 = [m[3], m[4], m[5]];
                let r2 = [m[6], m[7], m[8]];
                [cross(&r1, &r2), cross(&r2, &r0), cross(&r0, &r1)]
            })
            .collect();
        Self {
            offsets,
            spans,
            planes,
        }
    }

    /// The row spans of splat `j` (`s` its projection) on the rows `ya..=yb` of its box (image
    /// columns, unclipped).
    #[inline(always)]
    pub(crate) fn rows(&self, j: usize, s: &Projected, ya: usize, yb: usize) -> &[(u16, u16)] {
        let top = s.bbox[1] as usize;
        let first = self.offsets[j];
        &self.spans[first + (ya - top)..=first + (yb - top)]
    }

    /// Reads a word of each cache line the `f32` kernels use of splat `j`'s footprint (its
    /// offset, first row span and planes) and folds them into the result: see
    /// [`crate::raster32`]'s `touch_ahead`.
    #[inline(always)]
    pub(crate) fn touch(&self, j: usize) -> u64 {
        let o = self.offsets[j];
        let [a, _, c] = &self.planes[j];
        let span = self.spans.get(o).map_or(0, |s| s.0 as u64);
        o as u64 ^ span ^ a[0].to_bits() ^ c[2].to_bits()
    }

    /// The cofactor planes `[A, B, C]` of splat `j`.
    #[inline(always)]
    pub(crate) fn planes(&self, j: usize) -> &[[f64; 3]; 3] {
        &self.planes[j]
    }

    /// Columns `(lo, hi)` (inclusive) of row `y` of splat `j` (`s` its projection) clipped to
    /// `[xa, xb]`; `None` when empty. `y` must lie in the splat's box.
    #[inline(always)]
    pub(crate) fn span(
        &self,
        j: usize,
        s: &Projected,
        y: usize,
        xa: usize,
        xb: usize,
    ) -> Option<(usize, usize)> {
        clip_span(self.rows(j, s, y, y)[0], xa, xb)
    }
}

/// A row span `(lo, hi)` (inclusive image columns) clipped to `[xa, xb]`; `None` when empty.
#[inline(always)]
pub(crate) fn clip_span((lo, hi): (u16, u16), xa: usize, xb: usize) -> Option<(usize, usize)> {
    let (lo, hi) = ((lo as usize).max(xa), (hi as usize).min(xb));
    (lo <= hi).then_some((lo, hi))
}

/// Row spans of splat `s` over every row of its box, into `out` (one per row): the columns
/// where it can reach alpha 1/255, the hull of the chords of the cut-off conic and of the 2D
/// filter circle, clipped to the box. The same math as the scalar `raster::row_span`, four rows
/// per `f64x4`, with the same conservative margin of 1e-3 pixel.
fn row_spans(s: &Projected, out: &mut [(u16, u16)]) {
    let [xa, ya, xb, yb] = s.bbox.map(|v| v as usize);
    let Some(q) = s.conic else {
        out.fill((xa as u16, xb as u16));
        return;
    };
    let c = f64x4::splat;
    let (my, mx) = (c(s.mean2d[1]), c(s.mean2d[0]));
    let half_cut = c(0.5 * s.m_cut);
    let inv_2a = c(s.inv_2q00);
    let (xaf, xbf) = (c(xa as f64), c(xb as f64));
    let mut y = ya;
    while y <= yb {
        let py = f64x4::new([0.5, 1.5, 2.5, 3.5]) + c(y as f64);
        // Filter circle: 2 |p - pi|^2 <= m_cut.
        let dy = my - py;
        let r2 = half_cut - dy * dy;
        let circle = r2.simd_ge(c(0.0));
        let r = r2.fast_max(c(0.0)).sqrt();
        let mut lo = circle.bitselect(mx - r, c(f64::INFINITY));
        let mut hi = circle.bitselect(mx + r, c(f64::NEG_INFINITY));
        // Conic: a px^2 + b px + c <= 0.
        let b = c(2.0) * (c(q[1]) * py + c(q[2]));
        let cc = c(q[3]) * py * py + c(2.0 * q[4]) * py + c(q[5]);
        let disc = b * b - c(4.0 * q[0]) * cc;
        let chord = disc.simd_ge(c(0.0));
        let sq = disc.fast_max(c(0.0)).sqrt();
        lo = chord.bitselect(lo.fast_min((-b - sq) * inv_2a), lo);
        hi = chord.bitselect(hi.fast_max((-b + sq) * inv_2a), hi);
        // Column x is sampled at x + 0.5.
        let lf = (lo - c(0.5 + 1e-3)).fast_max(xaf).ceil().to_array();
        let hf = (hi - c(0.5 - 1e-3)).fast_min(xbf).floor().to_array();
        for k in 0..4 {
            let yy = y + k;
            if yy > yb {
                break;
            }
            if lf[k] <= hf[k] {
                out[yy - ya] = (lf[k] as u16, hf[k] as u16);
            }
        }
        y += 4;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::raster::{Tiles, clip, row_span};

    #[test]
    fn vector_spans_equal_the_scalar_row_spans() {
        use crate::model::{Splat, SplatModel};
        use rand::{Rng, SeedableRng};
        use sixdope_geom::{Mat3, Vec3, so3};
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut m = SplatModel::new();
        for _ in 0..400 {
            let rot = so3::exp(&Vec3::new(
                r.random_range(-3.0..3.0),
                r.random_range(-3.0..3.0),
                r.random_range(-3.0..3.0),
            ));
            m.push(Splat {
                mean: [
                    r.random_range(-0.3..0.3),
                    r.random_range(-0.3..0.3),
                    r.random_range(0.2..1.5),
                ],
                quat: crate::model::matrix_to_quat(&rot),
                scales: [r.random_range(0.001..0.02), r.random_range(0.0001..0.02)],
                opacity: r.random_range(0.05..0.99),
                color: [0.5; 3],
            });
        }
        let k = Mat3::new(500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0);
        let light = crate::CameraLight::default();
        let proj: Vec<Projected> = crate::project::project_all(
            &m,
            &k,
            &Mat3::identity(),
            &Vec3::zeros(),
            &light,
            640,
            480,
        )
        .into_iter()
        .flatten()
        .collect();
        let fp = Footprints::build(&proj);
        let tiles = Tiles::build(&proj, 640, 480);
        let (mut rows, mut empty) = (0, 0);
        for t in 0..tiles.n_tiles() {
            let (x0, y0, x1, y1) = tiles.rect(t);
            for &e in &tiles.entries[tiles.offsets[t]..tiles.offsets[t + 1]] {
                let s = &proj[e as usize];
                let Some((xa, xb, ya, yb)) = clip(s, x0, y0, x1, y1) else {
                    continue;
                };
                for y in ya..=yb {
                    let got = fp.span(e as usize, s, y, xa, xb);
                    assert_eq!(got, row_span(s, y, xa, xb), "splat {e} row {y}");
                    if got.is_some() {
                        rows += 1;
                    } else {
                        empty += 1;
                    }
                }
            }
        }
        assert!(rows > 1000 && empty > 10, "{rows} {empty}");
        // The planes are the cofactor form of h_u x h_v.
        let s = &proj[0];
        let [a, b, c] = *fp.planes(0);
        let (px, py) = (s.mean2d[0] + 1.5, s.mean2d[1] - 2.5);
        let m = &s.m;
        let hu = [px * m[6] - m[0], px * m[7] - m[1], px * m[8] - m[2]];
        let hv = [py * m[6] - m[3], py * m[7] - m[4], py * m[8] - m[5]];
        let want = cross(&hu, &hv);
        for k in 0..3 {
            let got = px * a[k] + py * b[k] + c[k];
            assert!((got - want[k]).abs() < 1e-9 * want[k].abs().max(1.0), "{k}");
        }
    }
}
