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

    fn n_tiles(&self) -> usize {
        self.tiles_x * self.tiles_y
    }

    /// Pixel rectangle `[x0, x1) x [y0, y1)` of tile `t`.
    fn rect(&self, t: usize) -> (usize, usize, usize, usize) {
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

/// Everything the per-pixel math derives from one splat at one pixel.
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

#[inline(always)]
fn cross(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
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
/// the hull of the cut-off conic's chord and the 2D filter circle's chord.
#[inline(always)]
fn row_span(s: &Projected, y: usize, xa: usize, xb: usize) -> Option<(usize, usize)> {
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
    let l = (lo - 0.5 - 1e-3).ceil().max(xa as f64);
    let h = (hi - 0.5 + 1e-3).floor().min(xb as f64);
    let nonempty = l <= h;
    if !nonempty {
        return None;
    }
    Some((l as usize, h as usize))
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
#[inline(always)]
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
#[inline(always)]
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
fn clip(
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
pub(crate) fn forward(proj: &[Projected], tiles: &Tiles) -> Vec<Vec<PixelOut>> {
    (0..tiles.n_tiles())
        .into_par_iter()
        .map(|t| {
            let (x0, y0, x1, y1) = tiles.rect(t);
            let list = &tiles.entries[tiles.offsets[t]..tiles.offsets[t + 1]];
            forward_tile(proj, list, x0, y0, x1, y1)
        })
        .collect()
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
            let Some((xl, xh)) = row_span(s, y, xa, xb) else {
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
                if !ok.any() {
                    continue;
                }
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
#[cfg(test)]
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
pub(crate) fn backward<F>(proj: &[Projected], tiles: &Tiles, pix: F) -> Vec<Vec<ProjGrad>>
where
    F: Fn(usize, usize) -> (PixelOut, PixelGrad) + Sync,
{
    (0..tiles.n_tiles())
        .into_par_iter()
        .map(|t| {
            let (x0, y0, x1, y1) = tiles.rect(t);
            let list = &tiles.entries[tiles.offsets[t]..tiles.offsets[t + 1]];
            backward_tile(proj, list, x0, y0, x1, y1, &pix)
        })
        .collect()
}

/// Running state and constants of one pixel in the backward pass.
#[derive(Clone, Copy)]
struct BwdState {
    out: PixelOut,
    g: PixelGrad,
    phi_total: f64,
    t: f64,
    phi_pre: f64,
    acc_w: f64,
    acc_wz: f64,
    e_pre: f64,
}

#[inline(always)]
fn dot3(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Splat-major backward over one tile, front to back like the forward pass: the suffix sums a
/// compositing weight's gradient needs are the final outputs minus running prefix sums.
fn backward_tile<F>(
    proj: &[Projected],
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
    let tw = x1 - x0;
    let mut st = Vec::with_capacity(tw * (y1 - y0));
    let mut max_count = 0usize;
    for y in y0..y1 {
        for x in x0..x1 {
            let (out, g) = pix(x, y);
            let phi_total = dot3(&g.color, &out.color)
                + g.alpha * out.alpha
                + g.depth * out.depth
                + dot3(&g.normal, &out.normal);
            max_count = max_count.max(out.count as usize);
            st.push(BwdState {
                out,
                g,
                phi_total,
                t: 1.0,
                phi_pre: 0.0,
                acc_w: 0.0,
                acc_wz: 0.0,
                e_pre: 0.0,
            });
        }
    }
    let mut grads = vec![ProjGrad::default(); list.len()];
    for (j, &e) in list[..max_count.min(list.len())].iter().enumerate() {
        let s = &proj[e as usize];
        let Some((xa, xb, ya, yb)) = clip(s, x0, y0, x1, y1) else {
            continue;
        };
        let m = &s.m;
        let mut acc = ProjGrad::default();
        for y in ya..=yb {
            let Some((xl, xh)) = row_span(s, y, xa, xb) else {
                continue;
            };
            let r = row(s, y);
            let py = r.py;
            let base = (y - y0) * tw;
            for x in xl..=xh {
                let ps = &mut st[base + x - x0];
                if j >= ps.out.count as usize {
                    continue;
                }
                let Some(h) = hit(s, &r, x) else { continue };
                let px = x as f64 + 0.5;
                let g = &ps.g;
                let w = h.alpha * ps.t;
                let one_m = 1.0 - h.alpha;
                let inv_one_m = 1.0 / one_m;
                let phi =
                    dot3(&g.color, &s.color) + g.alpha + g.depth * h.z + dot3(&g.normal, &s.normal);
                ps.phi_pre += w * phi;
                let mut g_alpha = ps.t * phi - (ps.phi_total - ps.phi_pre) * inv_one_m;
                let mut g_z = w * g.depth;
                if g.dist != 0.0 {
                    let a_after = ps.out.alpha - ps.acc_w - w;
                    let d_after = ps.out.depth - ps.acc_wz - w * h.z;
                    let e_m = 2.0 * (h.z * ps.acc_w - ps.acc_wz) + 2.0 * (d_after - h.z * a_after);
                    ps.e_pre += e_m * w;
                    g_alpha += g.dist * (e_m * ps.t - (2.0 * ps.out.dist - ps.e_pre) * inv_one_m);
                    g_z += g.dist * 2.0 * w * (ps.acc_w - a_after);
                }
                if j as u32 == ps.out.median_idx {
                    g_z += g.median;
                }
                ps.acc_w += w;
                ps.acc_wz += w * h.z;
                ps.t *= one_m;

                for k in 0..3 {
                    acc.color[k] += w * g.color[k];
                    acc.normal[k] += w * g.normal[k];
                }
                // alpha = min(0.99, o G): no gradient through the cap.
                let (g_o, g_m) = if h.raw_alpha <= MAX_ALPHA {
                    (g_alpha * h.gauss, -0.5 * g_alpha * h.raw_alpha)
                } else {
                    (0.0, 0.0)
                };
                acc.opacity += g_o;
                // z = M20 u + M21 v + M22.
                let mut g_u = g_z * m[6];
                let mut g_v = g_z * m[7];
                acc.m[6] += g_z * h.u;
                acc.m[7] += g_z * h.v;
                acc.m[8] += g_z;
                if h.use_3d {
                    g_u += g_m * 2.0 * h.u;
                    g_v += g_m * 2.0 * h.v;
                } else {
                    // m = 2 |pi - p|^2, pi = (M02 / M22, M12 / M22).
                    let gpx = g_m * 4.0 * (s.mean2d[0] - px);
                    let gpy = g_m * 4.0 * (s.mean2d[1] - py);
                    let inv_z = 1.0 / m[8];
                    acc.m[2] += gpx * inv_z;
                    acc.m[5] += gpy * inv_z;
                    acc.m[8] -= (gpx * s.mean2d[0] + gpy * s.mean2d[1]) * inv_z;
                }
                // (u, v) = c.xy / c.z, c = h_u x h_v.
                let gc = [
                    g_u * h.inv_cz,
                    g_v * h.inv_cz,
                    -(g_u * h.u + g_v * h.v) * h.inv_cz,
                ];
                let hu = [px * m[6] - m[0], px * m[7] - m[1], px * m[8] - m[2]];
                let g_hu = cross(&r.hv, &gc);
                let g_hv = cross(&gc, &hu);
                for k in 0..3 {
                    acc.m[k] -= g_hu[k];
                    acc.m[3 + k] -= g_hv[k];
                    acc.m[6 + k] += px * g_hu[k] + py * g_hv[k];
                }
            }
        }
        grads[j] = acc;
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
