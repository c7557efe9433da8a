//! Tile binning and the per-pixel forward and backward loops of the CPU backend.
//!
//! Splats are sorted once by centre depth (ties by index), then appended to the list of every
//! 16x16 tile their bounding box touches, so each tile list is depth-sorted. Tiles are processed
//! in parallel with rayon; each tile is handled by one task and all reductions run in a fixed
//! order, so results do not depend on the thread count.
//!
//! The backward pass walks each pixel's list front to back again: the suffix sums that the
//! gradient of a compositing weight needs are the final outputs minus running prefix sums, so
//! no per-pixel lists are stored.

use rayon::prelude::*;
use wide::f64x4;

use crate::footprint::Footprints;
use crate::project::{ProjGrad, Projected};
use crate::{MAX_ALPHA, MIN_ALPHA, MIN_TRANSMITTANCE, TILE};

/// Depth-sorted per-tile lists of projected splats.
#[derive(Debug, Clone)]
pub(crate) struct Tiles {
    pub tiles_x: usize,
    pub tiles_y: usize,
    pub width: usize,
    pub height: usize,
    /// `offsets[t]..offsets[t + 1]` is the range of tile `t` in `entries`.
    pub offsets: Vec<usize>,
    /// Indices into the projected-splat array.
    pub entries: Vec<u32>,
}

impl Tiles {
    pub(crate) fn build(proj: &[Projected], width: usize, height: usize) -> Self {
        let tiles_x = width.div_ceil(TILE);
        let tiles_y = height.div_ceil(TILE);
        let n_tiles = tiles_x * tiles_y;
        let mut counts = vec![0usize; n_tiles + 1];
        for p in proj {
            let (tx0, ty0, tx1, ty1) = tile_range(p);
            for ty in ty0..=ty1 {
                for tx in tx0..=tx1 {
                    counts[ty * tiles_x + tx + 1] += 1;
                }
            }
        }
        for t in 0..n_tiles {
            counts[t + 1] += counts[t];
        }
        let offsets = counts;
        let mut fill = offsets.clone();
        let mut entries = vec![0u32; offsets[n_tiles]];
        for (j, p) in proj.iter().enumerate() {
            let (tx0, ty0, tx1, ty1) = tile_range(p);
            for ty in ty0..=ty1 {
                for tx in tx0..=tx1 {
                    let t = ty * tiles_x + tx;
                    entries[fill[t]] = j as u32;
                    fill[t] += 1;
                }
            }
        }
        Self {
            tiles_x,
            tiles_y,
            width,
            height,
            offsets,
            entries,
        }
    }

    pub(crate) fn n_tiles(&self) -> usize {
        self.tiles_x * self.tiles_y
    }

    /// Pixel rectangle `[x0, x1) x [y0, y1)` of tile `t`.
    pub(crate) fn rect(&self, t: usize) -> (usize, usize, usize, usize) {
        let tx = t % self.tiles_x;
        let ty = t / self.tiles_x;
        let x0 = tx * TILE;
        let y0 = ty * TILE;
        (
            x0,
            y0,
            (x0 + TILE).min(self.width),
            (y0 + TILE).min(self.height),
        )
    }

    /// `f(list, (x0, y0, x1, y1))` for every tile (its depth-sorted list and pixel rectangle), in
    /// parallel over tiles (rayon), results in tile order: how every per-tile pass is run.
    pub(crate) fn par_map<T, F>(&self, f: F) -> Vec<T>
    where
        T: Send,
        F: Fn(&[u32], (usize, usize, usize, usize)) -> T + Sync + Send,
    {
        (0..self.n_tiles())
            .into_par_iter()
            .map(|t| {
                f(
                    &self.entries[self.offsets[t]..self.offsets[t + 1]],
                    self.rect(t),
                )
            })
            .collect()
    }
}

fn tile_range(p: &Projected) -> (usize, usize, usize, usize) {
    let [x0, y0, x1, y1] = p.bbox;
    (
        x0 as usize / TILE,
        y0 as usize / TILE,
        x1 as usize / TILE,
        y1 as usize / TILE,
    )
}

/// Everything the per-pixel math derives from one splat at one pixel (scalar reference of the
/// 4-lane kernels, used by the work counts).
#[allow(dead_code)]
struct Hit {
    /// `1 / (h_u x h_v).z`.
    inv_cz: f64,
    u: f64,
    v: f64,
    /// `true` when the ray-splat term `u^2 + v^2` is the minimum (else the 2D filter).
    use_3d: bool,
    gauss: f64,
    /// `o G` before the 0.99 cap.
    raw_alpha: f64,
    alpha: f64,
    /// Depth of the ray-splat intersection, metres.
    z: f64,
}

/// `a x b`.
#[inline(always)]
pub(crate) fn cross(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// The part of the per-pixel math that is constant along an image row: with
/// `h_v = p_y M_row2 - M_row1` fixed, `h_u x h_v = p_x (M_row2 x h_v) - (M_row0 x h_v)`.
struct Row {
    py: f64,
    hv: [f64; 3],
    a: [f64; 3],
    b: [f64; 3],
    dy2: f64,
}

/// Columns `[lo, hi]` of row `y` (clipped to `[xa, xb]`) where splat `s` can reach alpha 1/255:
/// the hull of the cut-off conic's chord and the 2D filter circle's chord. Scalar reference of
/// the kernels' four-rows-at-a-time [`Footprints`] (tests and [`count_work`]).
pub(crate) fn row_span(s: &Projected, y: usize, xa: usize, xb: usize) -> Option<(usize, usize)> {
    let Some(q) = s.conic else {
        return Some((xa, xb));
    };
    let py = y as f64 + 0.5;
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    // Filter circle: 2 |p - pi|^2 <= m_cut.
    let dy = s.mean2d[1] - py;
    let r2 = 0.5 * s.m_cut - dy * dy;
    if r2 >= 0.0 {
        let r = r2.sqrt();
        lo = s.mean2d[0] - r;
        hi = s.mean2d[0] + r;
    }
    // Conic: a px^2 + b px + c <= 0.
    let a = q[0];
    let b = 2.0 * (q[1] * py + q[2]);
    let c = q[3] * py * py + 2.0 * q[4] * py + q[5];
    let disc = b * b - 4.0 * a * c;
    if disc >= 0.0 {
        let sq = disc.sqrt();
        lo = lo.min((-b - sq) * s.inv_2q00);
        hi = hi.max((-b + sq) * s.inv_2q00);
    }
    let nonempty = lo <= hi;
    if !nonempty {
        return None;
    }
    // Column x is sampled at x + 0.5; the chords are exact up to rounding, so a margin of
    // 1e-3 pixel keeps the span conservative.
    // Clamping before rounding gives the same integers (the bounds are integers) and keeps the
    // values non-negative, so truncating casts replace `ceil`/`floor` (library calls on the
    // baseline x86-64 target, which lacks SSE4.1 `roundsd`).
    let lf = (lo - 0.5 - 1e-3).max(xa as f64);
    let hf = (hi - 0.5 + 1e-3).min(xb as f64);
    let nonempty = lf <= hf;
    if !nonempty {
        return None;
    }
    let t = lf as usize;
    let l = if (t as f64) < lf { t + 1 } else { t };
    let h = hf as usize;
    if l > h {
        return None;
    }
    Some((l, h))
}

#[inline(always)]
fn row(s: &Projected, y: usize) -> Row {
    let m = &s.m;
    let py = y as f64 + 0.5;
    let hv = [py * m[6] - m[3], py * m[7] - m[4], py * m[8] - m[5]];
    let a = cross(&[m[6], m[7], m[8]], &hv);
    let b = cross(&[m[0], m[1], m[2]], &hv);
    let dy = s.mean2d[1] - py;
    Row {
        py,
        hv,
        a,
        b,
        dy2: dy * dy,
    }
}

/// `e^{-3/16}`, the centre of the polynomial in [`exp_neg`].
const EXP_C: f64 = 0.829_029_118_180_400_4;

/// `exp(x)` for `x` in `[-6, 0]` (the range of the 2DGS kernel above the 1/255 cut-off):
/// `exp(x / 16)^16`, with `exp(y) = e^{-3/16} exp(r)`, `r = y + 3/16`, `|r| <= 3/16`, by its
/// degree-10 Taylor polynomial (Estrin's scheme); relative error below 1e-12. It uses only
/// multiplications and additions, so the scalar version and the 4-lane [`exp_neg4`] give
/// bit-identical results (the forward and backward passes must agree on every cut-off).
fn exp_neg(x: f64) -> f64 {
    let r = x * 0.0625 + 0.1875;
    let r2 = r * r;
    let r4 = r2 * r2;
    let r8 = r4 * r4;
    let q0 = 1.0 + r;
    let q1 = 0.5 + r * (1.0 / 6.0);
    let q2 = 1.0 / 24.0 + r * (1.0 / 120.0);
    let q3 = 1.0 / 720.0 + r * (1.0 / 5040.0);
    let q4 = 1.0 / 40320.0 + r * (1.0 / 362_880.0);
    let q5 = 1.0 / 3_628_800.0 + r * (1.0 / 39_916_800.0);
    let p = ((q0 + q1 * r2) + (q2 + q3 * r2) * r4 + (q4 + q5 * r2) * r8) * EXP_C;
    let p2 = p * p;
    let p4 = p2 * p2;
    let p8 = p4 * p4;
    p8 * p8
}

/// [`exp_neg`] on four lanes, with the same operations in the same order.
#[inline(always)]
fn exp_neg4(x: f64x4) -> f64x4 {
    let c = f64x4::splat;
    let r = x * c(0.0625) + c(0.1875);
    let r2 = r * r;
    let r4 = r2 * r2;
    let r8 = r4 * r4;
    let q0 = c(1.0) + r;
    let q1 = c(0.5) + r * c(1.0 / 6.0);
    let q2 = c(1.0 / 24.0) + r * c(1.0 / 120.0);
    let q3 = c(1.0 / 720.0) + r * c(1.0 / 5040.0);
    let q4 = c(1.0 / 40320.0) + r * c(1.0 / 362_880.0);
    let q5 = c(1.0 / 3_628_800.0) + r * c(1.0 / 39_916_800.0);
    let p = ((q0 + q1 * r2) + (q2 + q3 * r2) * r4 + (q4 + q5 * r2) * r8) * c(EXP_C);
    let p2 = p * p;
    let p4 = p2 * p2;
    let p8 = p4 * p4;
    p8 * p8
}

/// Evaluates splat `s` at the pixel of column `x` on row `r`; `None` when it does not
/// contribute (ray parallel to the splat, or alpha below 1/255).
fn hit(s: &Projected, r: &Row, x: usize) -> Option<Hit> {
    let px = x as f64 + 0.5;
    let dx = s.mean2d[0] - px;
    let d2 = 2.0 * (dx * dx + r.dy2);
    let cz = px * r.a[2] - r.b[2];
    if cz == 0.0 {
        return None;
    }
    let inv = 1.0 / cz;
    let u = (px * r.a[0] - r.b[0]) * inv;
    let v = (px * r.a[1] - r.b[1]) * inv;
    let g3 = u * u + v * v;
    let use_3d = g3 <= d2;
    let mm = if use_3d { g3 } else { d2 };
    if mm > s.m_cut {
        return None;
    }
    let gauss = exp_neg(-0.5 * mm);
    let raw_alpha = s.opacity * gauss;
    let alpha = raw_alpha.min(MAX_ALPHA);
    if alpha < MIN_ALPHA {
        return None;
    }
    let m = &s.m;
    Some(Hit {
        inv_cz: inv,
        u,
        v,
        use_3d,
        gauss,
        raw_alpha,
        alpha,
        z: m[6] * u + m[7] * v + m[8],
    })
}

/// Per-pixel result of the forward pass.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct PixelOut {
    pub color: [f64; 3],
    pub alpha: f64,
    pub depth: f64,
    pub normal: [f64; 3],
    pub median: f64,
    pub dist: f64,
    /// Number of tile-list entries visited (every composited splat lies before it).
    pub count: u32,
    /// Tile-list position of the median-depth splat, `u32::MAX` if none.
    pub median_idx: u32,
}

/// Intersection of a splat's box with a tile rectangle, inclusive; `None` if empty.
#[inline(always)]
pub(crate) fn clip(
    s: &Projected,
    x0: usize,
    y0: usize,
    x1: usize,
    y1: usize,
) -> Option<(usize, usize, usize, usize)> {
    let [bx0, by0, bx1, by1] = s.bbox;
    let xa = x0.max(bx0 as usize);
    let xb = (x1 - 1).min(bx1 as usize);
    let ya = y0.max(by0 as usize);
    let yb = (y1 - 1).min(by1 as usize);
    if xa > xb || ya > yb {
        None
    } else {
        Some((xa, xb, ya, yb))
    }
}

/// Forward pass of all tiles; returns per-tile pixel results (row-major within the tile).
pub(crate) fn forward(proj: &[Projected], fp: &Footprints, tiles: &Tiles) -> Vec<Vec<PixelOut>> {
    tiles.par_map(|list, (x0, y0, x1, y1)| forward_tile(proj, fp, list, x0, y0, x1, y1))
}

/// Row stride of the per-tile structure-of-arrays buffers: a tile row plus room for a
/// 4-lane chunk that starts at its last pixel.
const STRIDE: usize = TILE + 4;

#[inline(always)]
fn ld(a: &[f64], i: usize) -> f64x4 {
    let c: [f64; 4] = a[i..i + 4]
        .try_into()
        .expect("a slice of length 4 converts to [f64; 4]");
    f64x4::new(c)
}

#[inline(always)]
fn st(a: &mut [f64], i: usize, v: f64x4) {
    a[i..i + 4].copy_from_slice(&v.to_array());
}

#[inline(always)]
fn add(a: &mut [f64], i: usize, v: f64x4) {
    let x = ld(a, i) + v;
    st(a, i, x);
}

/// Per-pixel forward state and outputs of one tile, one array per quantity, rows `STRIDE` apart.
struct FwdSoa {
    t: Vec<f64>,
    acc_w: Vec<f64>,
    acc_wz: Vec<f64>,
    /// 1 once the pixel has stopped compositing, else 0.
    done: Vec<f64>,
    color: [Vec<f64>; 3],
    normal: [Vec<f64>; 3],
    depth: Vec<f64>,
    dist: Vec<f64>,
    median: Vec<f64>,
    /// Tile-list position of the median splat, -1 if none.
    median_j: Vec<f64>,
    count: Vec<u32>,
}

/// Splat-major loop over one tile: splats in depth order, each over the pixels of its box (four
/// pixels of a row at a time), so a pixel sees its splats in the same order as a per-pixel loop
/// would. The lane math is the scalar [`hit`] operation for operation, so the backward pass
/// (which uses [`hit`]) makes the same decisions.
fn forward_tile(
    proj: &[Projected],
    fp: &Footprints,
    list: &[u32],
    x0: usize,
    y0: usize,
    x1: usize,
    y1: usize,
) -> Vec<PixelOut> {
    let tw = x1 - x0;
    let th = y1 - y0;
    let len = STRIDE * th;
    let z = || vec![0.0f64; len];
    let mut b = FwdSoa {
        t: vec![1.0; len],
        acc_w: z(),
        acc_wz: z(),
        done: z(),
        color: [z(), z(), z()],
        normal: [z(), z(), z()],
        depth: z(),
        dist: z(),
        median: z(),
        median_j: vec![-1.0; len],
        count: vec![list.len() as u32; len],
    };
    let c = f64x4::splat;
    let lane = f64x4::new([0.0, 1.0, 2.0, 3.0]);
    let mut remaining = tw * th;
    for (j, &e) in list.iter().enumerate() {
        if remaining == 0 {
            break;
        }
        let s = &proj[e as usize];
        let Some((xa, xb, ya, yb)) = clip(s, x0, y0, x1, y1) else {
            continue;
        };
        let jf = c(j as f64);
        let (mx, m_cut, opacity) = (c(s.mean2d[0]), c(s.m_cut), c(s.opacity));
        let (m6, m7, m8) = (c(s.m[6]), c(s.m[7]), c(s.m[8]));
        let col = s.color.map(c);
        let nrm = s.normal.map(c);
        for y in ya..=yb {
            let Some((xl, xh)) = fp.span(e as usize, s, y, xa, xb) else {
                continue;
            };
            let r = row(s, y);
            let (a0, a1, a2) = (c(r.a[0]), c(r.a[1]), c(r.a[2]));
            let (b0, b1, b2) = (c(r.b[0]), c(r.b[1]), c(r.b[2]));
            let dy2 = c(r.dy2);
            let hi = c(xh as f64 + 0.5);
            let base = (y - y0) * STRIDE;
            let mut x = xl;
            while x <= xh {
                let i = base + x - x0;
                x += 4;
                let px = c((x - 4) as f64 + 0.5) + lane;
                let live = px.simd_le(hi) & ld(&b.done, i).simd_eq(c(0.0));
                if !live.any() {
                    continue;
                }
                let dx = mx - px;
                let d2 = c(2.0) * (dx * dx + dy2);
                let cz = px * a2 - b2;
                let inv = c(1.0) / cz;
                let u = (px * a0 - b0) * inv;
                let v = (px * a1 - b1) * inv;
                let g3 = u * u + v * v;
                let mm = g3.simd_le(d2).bitselect(g3, d2);
                let ok = live & mm.simd_le(m_cut) & cz.simd_ne(c(0.0));
                let gauss = exp_neg4(c(-0.5) * mm.fast_min(m_cut));
                let alpha = (opacity * gauss).fast_min(c(MAX_ALPHA));
                let ok = ok & alpha.simd_ge(c(MIN_ALPHA));
                if !ok.any() {
                    continue;
                }
                let t = ld(&b.t, i);
                let next_t = t * (c(1.0) - alpha);
                let comp = ok & next_t.simd_ge(c(MIN_TRANSMITTANCE));
                let sat = ok & next_t.simd_lt(c(MIN_TRANSMITTANCE));
                let sat_bits = sat.to_bitmask();
                if sat_bits != 0 {
                    for k in 0..4 {
                        if sat_bits & (1 << k) != 0 {
                            b.done[i + k] = 1.0;
                            b.count[i + k] = j as u32;
                            remaining -= 1;
                        }
                    }
                }
                if !comp.any() {
                    continue;
                }
                let zero = c(0.0);
                let w = comp.bitselect(alpha * t, zero);
                let hz = comp.bitselect(m6 * u + m7 * v + m8, zero);
                for k in 0..3 {
                    add(&mut b.color[k], i, w * col[k]);
                    add(&mut b.normal[k], i, w * nrm[k]);
                }
                add(&mut b.depth, i, w * hz);
                let acc_w = ld(&b.acc_w, i);
                let acc_wz = ld(&b.acc_wz, i);
                add(&mut b.dist, i, c(2.0) * w * (hz * acc_w - acc_wz));
                st(&mut b.acc_w, i, acc_w + w);
                st(&mut b.acc_wz, i, acc_wz + w * hz);
                let med = comp & t.simd_gt(c(0.5));
                let old = ld(&b.median, i);
                st(&mut b.median, i, med.bitselect(hz, old));
                let old = ld(&b.median_j, i);
                st(&mut b.median_j, i, med.bitselect(jf, old));
                st(&mut b.t, i, comp.bitselect(next_t, t));
            }
        }
    }
    let mut out = Vec::with_capacity(tw * th);
    for yy in 0..th {
        for xx in 0..tw {
            let i = yy * STRIDE + xx;
            let mj = b.median_j[i];
            out.push(PixelOut {
                color: [b.color[0][i], b.color[1][i], b.color[2][i]],
                alpha: 1.0 - b.t[i],
                depth: b.depth[i],
                normal: [b.normal[0][i], b.normal[1][i], b.normal[2][i]],
                median: b.median[i],
                dist: b.dist[i],
                count: b.count[i],
                median_idx: if mj < 0.0 { u32::MAX } else { mj as u32 },
            });
        }
    }
    out
}

/// Work counts of a forward pass (for profiling): candidate pixel visits inside the row spans,
/// visits to pixels not yet saturated, and splat-pixel pairs that were composited.
pub(crate) fn count_work(proj: &[Projected], tiles: &Tiles) -> (usize, usize, usize) {
    let (mut cand, mut live, mut hits) = (0, 0, 0);
    for t in 0..tiles.n_tiles() {
        let (x0, y0, x1, y1) = tiles.rect(t);
        let list = &tiles.entries[tiles.offsets[t]..tiles.offsets[t + 1]];
        let tw = x1 - x0;
        let mut tr = vec![1.0f64; tw * (y1 - y0)];
        let mut done = vec![false; tw * (y1 - y0)];
        for &e in list {
            let s = &proj[e as usize];
            let Some((xa, xb, ya, yb)) = clip(s, x0, y0, x1, y1) else {
                continue;
            };
            for y in ya..=yb {
                let Some((xl, xh)) = row_span(s, y, xa, xb) else {
                    continue;
                };
                let r = row(s, y);
                for x in xl..=xh {
                    cand += 1;
                    let p = (y - y0) * tw + x - x0;
                    if done[p] {
                        continue;
                    }
                    live += 1;
                    if let Some(h) = hit(s, &r, x) {
                        if tr[p] * (1.0 - h.alpha) < MIN_TRANSMITTANCE {
                            done[p] = true;
                        } else {
                            hits += 1;
                            tr[p] *= 1.0 - h.alpha;
                        }
                    }
                }
            }
        }
    }
    (cand, live, hits)
}

#[cfg(test)]
mod tests {
    #[test]
    fn exp_neg_is_accurate_on_the_kernel_range() {
        let mut worst = 0.0f64;
        for i in 0..=60_000 {
            let x = -6.0 * i as f64 / 60_000.0;
            let e = x.exp();
            worst = worst.max((super::exp_neg(x) - e).abs() / e);
        }
        assert!(worst < 1e-12, "{worst:e}");
    }

    #[test]
    fn exp_neg4_matches_the_scalar_version_bit_for_bit() {
        for i in 0..=15_000 {
            let x = [0.0, 1.0, 2.0, 3.0].map(|k: f64| -6.0 * (4 * i) as f64 / 60_000.0 - 1e-4 * k);
            let v = super::exp_neg4(wide::f64x4::new(x)).to_array();
            for k in 0..4 {
                assert_eq!(v[k].to_bits(), super::exp_neg(x[k]).to_bits(), "{}", x[k]);
            }
        }
    }
}

/// Upstream gradient of one pixel.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct PixelGrad {
    pub color: [f64; 3],
    pub alpha: f64,
    pub depth: f64,
    pub normal: [f64; 3],
    pub median: f64,
    pub dist: f64,
}

/// Backward pass of all tiles: for each tile, the gradient of each of its list entries.
/// `pix(x, y)` gives the forward result and the upstream gradient of a pixel.
pub(crate) fn backward<F>(
    proj: &[Projected],
    fp: &Footprints,
    tiles: &Tiles,
    pix: F,
) -> Vec<Vec<ProjGrad>>
where
    F: Fn(usize, usize) -> (PixelOut, PixelGrad) + Sync,
{
    tiles.par_map(|list, (x0, y0, x1, y1)| backward_tile(proj, fp, list, x0, y0, x1, y1, &pix))
}

#[inline(always)]
fn dot3(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline(always)]
fn cross4(a: &[f64x4; 3], b: &[f64x4; 3]) -> [f64x4; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Per-pixel constants (forward outputs, upstream gradients) and running state of the backward
/// pass over one tile, one array per quantity, rows `STRIDE` apart.
struct BwdSoa {
    g_color: [Vec<f64>; 3],
    g_alpha: Vec<f64>,
    g_depth: Vec<f64>,
    g_normal: [Vec<f64>; 3],
    g_median: Vec<f64>,
    g_dist: Vec<f64>,
    alpha: Vec<f64>,
    depth: Vec<f64>,
    dist: Vec<f64>,
    /// Number of list entries the pixel visited (0 in the padding).
    count: Vec<f64>,
    /// List position of the median splat, -1 if none.
    median_j: Vec<f64>,
    phi_total: Vec<f64>,
    t: Vec<f64>,
    phi_pre: Vec<f64>,
    acc_w: Vec<f64>,
    acc_wz: Vec<f64>,
    e_pre: Vec<f64>,
}

/// Splat-major backward over one tile, front to back like the forward pass (four pixels of a
/// row at a time): the suffix sums a compositing weight's gradient needs are the final outputs
/// minus running prefix sums. Lanes that do not composite the splat are neutralised (zero
/// weight and gradient), so the running state only changes where the forward pass composited.
#[allow(clippy::too_many_arguments)]
fn backward_tile<F>(
    proj: &[Projected],
    fp: &Footprints,
    list: &[u32],
    x0: usize,
    y0: usize,
    x1: usize,
    y1: usize,
    pix: &F,
) -> Vec<ProjGrad>
where
    F: Fn(usize, usize) -> (PixelOut, PixelGrad),
{
    let th = y1 - y0;
    let len = STRIDE * th;
    let z = || vec![0.0f64; len];
    let mut b = BwdSoa {
        g_color: [z(), z(), z()],
        g_alpha: z(),
        g_depth: z(),
        g_normal: [z(), z(), z()],
        g_median: z(),
        g_dist: z(),
        alpha: z(),
        depth: z(),
        dist: z(),
        count: z(),
        median_j: vec![-1.0; len],
        phi_total: z(),
        t: vec![1.0; len],
        phi_pre: z(),
        acc_w: z(),
        acc_wz: z(),
        e_pre: z(),
    };
    let mut max_count = 0usize;
    for y in y0..y1 {
        for x in x0..x1 {
            let i = (y - y0) * STRIDE + x - x0;
            let (out, g) = pix(x, y);
            b.phi_total[i] = dot3(&g.color, &out.color)
                + g.alpha * out.alpha
                + g.depth * out.depth
                + dot3(&g.normal, &out.normal);
            max_count = max_count.max(out.count as usize);
            for k in 0..3 {
                b.g_color[k][i] = g.color[k];
                b.g_normal[k][i] = g.normal[k];
            }
            b.g_alpha[i] = g.alpha;
            b.g_depth[i] = g.depth;
            b.g_median[i] = g.median;
            b.g_dist[i] = g.dist;
            b.alpha[i] = out.alpha;
            b.depth[i] = out.depth;
            b.dist[i] = out.dist;
            b.count[i] = out.count as f64;
            b.median_j[i] = if out.median_idx == u32::MAX {
                -1.0
            } else {
                out.median_idx as f64
            };
        }
    }
    let c = f64x4::splat;
    let zero = c(0.0);
    let lane = f64x4::new([0.0, 1.0, 2.0, 3.0]);
    let mut grads = vec![ProjGrad::default(); list.len()];
    for (j, &e) in list[..max_count.min(list.len())].iter().enumerate() {
        let s = &proj[e as usize];
        let Some((xa, xb, ya, yb)) = clip(s, x0, y0, x1, y1) else {
            continue;
        };
        let m = s.m.map(c);
        let jf = c(j as f64);
        let (mx, my) = (c(s.mean2d[0]), c(s.mean2d[1]));
        let (m_cut, opacity) = (c(s.m_cut), c(s.opacity));
        let inv_z = c(1.0 / s.m[8]);
        let col = s.color.map(c);
        let nrm = s.normal.map(c);
        let mut a_color = [zero; 3];
        let mut a_normal = [zero; 3];
        let mut a_opacity = zero;
        let mut a_m = [zero; 9];
        for y in ya..=yb {
            let Some((xl, xh)) = fp.span(e as usize, s, y, xa, xb) else {
                continue;
            };
            let r = row(s, y);
            let (a0, a1, a2) = (c(r.a[0]), c(r.a[1]), c(r.a[2]));
            let (b0, b1, b2) = (c(r.b[0]), c(r.b[1]), c(r.b[2]));
            let dy2 = c(r.dy2);
            let py = c(r.py);
            let hv = r.hv.map(c);
            let hi = c(xh as f64 + 0.5);
            let base = (y - y0) * STRIDE;
            let mut x = xl;
            while x <= xh {
                let i = base + x - x0;
                x += 4;
                let px = c((x - 4) as f64 + 0.5) + lane;
                let live = px.simd_le(hi) & jf.simd_lt(ld(&b.count, i));
                if !live.any() {
                    continue;
                }
                // The per-pixel math of `hit`, operation for operation.
                let dx = mx - px;
                let d2 = c(2.0) * (dx * dx + dy2);
                let cz = px * a2 - b2;
                let inv = c(1.0) / cz;
                let u = (px * a0 - b0) * inv;
                let v = (px * a1 - b1) * inv;
                let g3 = u * u + v * v;
                let use_3d = g3.simd_le(d2);
                let mm = use_3d.bitselect(g3, d2);
                let ok = live & mm.simd_le(m_cut) & cz.simd_ne(zero);
                let gauss = exp_neg4(c(-0.5) * mm.fast_min(m_cut));
                let raw = opacity * gauss;
                let alpha = raw.fast_min(c(MAX_ALPHA));
                let ok = ok & alpha.simd_ge(c(MIN_ALPHA));
                if !ok.any() {
                    continue;
                }
                // Neutralise the lanes that do not composite this splat.
                let inv = ok.bitselect(inv, zero);
                let u = ok.bitselect(u, zero);
                let v = ok.bitselect(v, zero);
                let gauss = ok.bitselect(gauss, zero);
                let raw = ok.bitselect(raw, zero);
                let alpha = ok.bitselect(alpha, zero);
                let hz = ok.bitselect(m[6] * u + m[7] * v + m[8], zero);

                let gcol = [
                    ld(&b.g_color[0], i),
                    ld(&b.g_color[1], i),
                    ld(&b.g_color[2], i),
                ];
                let gnrm = [
                    ld(&b.g_normal[0], i),
                    ld(&b.g_normal[1], i),
                    ld(&b.g_normal[2], i),
                ];
                let g_depth = ld(&b.g_depth, i);
                let g_dist = ld(&b.g_dist, i);
                let t = ld(&b.t, i);
                let acc_w = ld(&b.acc_w, i);
                let acc_wz = ld(&b.acc_wz, i);
                let w = alpha * t;
                let one_m = c(1.0) - alpha;
                let inv_one_m = c(1.0) / one_m;
                let phi = (gcol[0] * col[0] + gcol[1] * col[1] + gcol[2] * col[2])
                    + ld(&b.g_alpha, i)
                    + g_depth * hz
                    + (gnrm[0] * nrm[0] + gnrm[1] * nrm[1] + gnrm[2] * nrm[2]);
                let phi_pre = ld(&b.phi_pre, i) + w * phi;
                st(&mut b.phi_pre, i, phi_pre);
                let mut g_alpha = t * phi - (ld(&b.phi_total, i) - phi_pre) * inv_one_m;
                let mut g_z = w * g_depth;
                let a_after = ld(&b.alpha, i) - acc_w - w;
                let d_after = ld(&b.depth, i) - acc_wz - w * hz;
                let e_m = c(2.0) * (hz * acc_w - acc_wz) + c(2.0) * (d_after - hz * a_after);
                let e_pre = ld(&b.e_pre, i) + e_m * w;
                st(&mut b.e_pre, i, e_pre);
                g_alpha += g_dist * (e_m * t - (c(2.0) * ld(&b.dist, i) - e_pre) * inv_one_m);
                g_z += g_dist * c(2.0) * w * (acc_w - a_after);
                g_z += ld(&b.median_j, i)
                    .simd_eq(jf)
                    .bitselect(ld(&b.g_median, i), zero);
                let g_alpha = ok.bitselect(g_alpha, zero);
                let g_z = ok.bitselect(g_z, zero);
                st(&mut b.acc_w, i, acc_w + w);
                st(&mut b.acc_wz, i, acc_wz + w * hz);
                st(&mut b.t, i, t * one_m);

                for k in 0..3 {
                    a_color[k] += w * gcol[k];
                    a_normal[k] += w * gnrm[k];
                }
                // alpha = min(0.99, o G): no gradient through the cap.
                let cap = raw.simd_le(c(MAX_ALPHA));
                let g_o = cap.bitselect(g_alpha * gauss, zero);
                let g_m = cap.bitselect(c(-0.5) * g_alpha * raw, zero);
                a_opacity += g_o;
                // z = M20 u + M21 v + M22.
                let mut g_u = g_z * m[6];
                let mut g_v = g_z * m[7];
                a_m[6] += g_z * u;
                a_m[7] += g_z * v;
                a_m[8] += g_z;
                let g_m3 = use_3d.bitselect(g_m, zero);
                let g_m2 = g_m - g_m3;
                g_u += g_m3 * c(2.0) * u;
                g_v += g_m3 * c(2.0) * v;
                // m = 2 |pi - p|^2, pi = (M02 / M22, M12 / M22).
                let gpx = g_m2 * c(4.0) * (mx - px);
                let gpy = g_m2 * c(4.0) * (my - py);
                a_m[2] += gpx * inv_z;
                a_m[5] += gpy * inv_z;
                a_m[8] -= (gpx * mx + gpy * my) * inv_z;
                // (u, v) = c.xy / c.z, c = h_u x h_v.
                let gc = [g_u * inv, g_v * inv, -(g_u * u + g_v * v) * inv];
                let hu = [px * m[6] - m[0], px * m[7] - m[1], px * m[8] - m[2]];
                let g_hu = cross4(&hv, &gc);
                let g_hv = cross4(&gc, &hu);
                for k in 0..3 {
                    a_m[k] -= g_hu[k];
                    a_m[3 + k] -= g_hv[k];
                    a_m[6 + k] += px * g_hu[k] + py * g_hv[k];
                }
            }
        }
        let g = &mut grads[j];
        for k in 0..3 {
            g.color[k] = a_color[k].reduce_add();
            g.normal[k] = a_normal[k].reduce_add();
        }
        g.opacity = a_opacity.reduce_add();
        g.m = a_m.map(|v| v.reduce_add());
    }
    grads
}

/// Reduces per-tile entry gradients to one gradient per projected splat, in a fixed order.
pub(crate) fn reduce(tiles: &Tiles, per_tile: &[Vec<ProjGrad>], n_proj: usize) -> Vec<ProjGrad> {
    let mut out = vec![ProjGrad::default(); n_proj];
    for (t, grads) in per_tile.iter().enumerate() {
        let list = &tiles.entries[tiles.offsets[t]..tiles.offsets[t + 1]];
        for (&e, g) in list.iter().zip(grads) {
            out[e as usize].add(g);
        }
    }
    out
}
