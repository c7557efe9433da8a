//! The `f32` per-pixel kernels of the CPU backend ([`Precision::F32`](crate::Precision)): the
//! same tiles, lists, row spans and cut-off rules as the `f64` kernels of `raster.rs`, evaluated
//! eight pixels of a tile row at a time in `f32x8` lanes.
//!
//! # Tile-local coordinates
//! `f32` cannot evaluate `h_u x h_v` at pixel coordinates of several hundred without
//! cancelling, so each splat's constants are moved into the tile's frame in `f64` first: with
//! the rows `M_0, M_1, M_2` of `M`, `h_u x h_v = p_x A + p_y B + C` where `A = M_1 x M_2`,
//! `B = M_2 x M_0`, `C = M_0 x M_1`. With the tile centre `(X0, Y0)` as origin and local
//! sample coordinates `l = p - (X0, Y0)` (in `[-7.5, 7.5]`), `h_u x h_v = l_x A + l_y B + C'`
//! with `C' = C + X0 A + Y0 B`, and the projected centre is shifted the same way. These local
//! constants, and each row's `l_y B + C'`, are computed in `f64` and rounded to `f32` once.
//!
//! # Lanes
//! Each row of a splat's footprint in a tile is covered by chunks of eight pixels that start at
//! the row span's first column (not at fixed columns), so the small splats of an object model
//! waste fewer lanes (the 20k-splat benchmark's row spans average 4.7 pixels, so even so about
//! 40% of the lanes idle); the per-tile buffers have a row stride of 24 so a
//! chunk may run past the tile's edge, where its lanes are masked. The row spans are the
//! render's [`Footprints`], shared with the `f64` kernels.
//!
//! The forward pass also puts two consecutive rows whose spans are at most four pixels long
//! into one vector (a [`Split`] chunk: lanes 0-3 on one row, 4-7 on the next). This cuts the
//! forward kernel's instructions by 19% on the 20k-splat benchmark scene (13% on the 100k one;
//! callgrind) and the 20k forward time by about 7% (criterion); in the backward pass, which
//! carries more per-row state, a first version was slower and was not kept. A lane's inputs (local
//! sample x, the row constants) are the same values in either kind of chunk, so both passes
//! still evaluate every splat-pixel pair identically.
//!
//! # Backward
//! Splat-major and back to front over each tile's list, as gsplat does: every pixel starts from
//! its final transmittance and recovers the one in front of each splat by dividing by
//! `1 - alpha`, and the suffix sums a compositing weight's gradient needs are accumulated
//! directly (no difference of two running sums, which would cancel in `f32`). The gradient with
//! respect to `M` is accumulated as gradients of `A`, `B` and `C'` (nine sums; the `B` terms per
//! row) and taken through the cross products once per tile entry, in `f64`.
//!
//! The forward and backward passes evaluate a splat at a pixel with the same function, so they
//! agree bit for bit on every cut-off decision.

use wide::{bytemuck, f32x8, i32x8};

use crate::footprint::{Footprints, clip_span};
use crate::project::{ProjGrad, Projected};
use crate::raster::{PixelGrad, PixelOut, Tiles, clip, cross};
use crate::{MAX_ALPHA, MIN_ALPHA, MIN_TRANSMITTANCE, TILE};

/// Pixels per vector.
const LANES: usize = 8;

/// Tile lists longer than this cannot be indexed exactly by the `f32` lanes.
pub(crate) const MAX_LIST: usize = 1 << 24;

#[inline(always)]
fn v(x: f32) -> f32x8 {
    f32x8::splat(x)
}

/// A splat's constants in the frame of one tile, as vectors.
struct Local {
    /// `h_u x h_v = l_x a + l_y b + c` (`b`, `c` in `f64`: the row constants are rounded once).
    a: [f32x8; 3],
    b: [f64; 3],
    c: [f64; 3],
    /// Projected centre in local sample coordinates.
    mx: f32x8,
    my: f64,
    m_cut: f32x8,
    opacity: f32x8,
    /// Row 2 of `M`: the intersection depth is `z = M20 u + M21 v + M22`.
    mz: [f32x8; 3],
    color: [f32x8; 3],
    normal: [f32x8; 3],
}

fn local(s: &Projected, planes: &[[f64; 3]; 3], x0: usize, y0: usize) -> Local {
    let [a, b, c] = planes;
    let m = &s.m;
    let (ox, oy) = origin(x0, y0);
    Local {
        a: a.map(|x| v(x as f32)),
        b: *b,
        c: [0, 1, 2].map(|k| c[k] + ox * a[k] + oy * b[k]),
        mx: v((s.mean2d[0] - ox) as f32),
        my: s.mean2d[1] - oy,
        m_cut: v(s.m_cut as f32),
        opacity: v(s.opacity as f32),
        mz: [v(m[6] as f32), v(m[7] as f32), v(m[8] as f32)],
        color: s.color.map(|x| v(x as f32)),
        normal: s.normal.map(|x| v(x as f32)),
    }
}

/// Row constants of a splat at local row coordinate `ly`: `l_y b + c` and `(m_y - l_y)^2`
/// (computed in `f64`, rounded once), and `m_y - l_y`.
#[inline(always)]
fn row_consts(l: &Local, ly: f32) -> ([f32; 3], f32, f32) {
    let ly = ly as f64;
    let rc = [0, 1, 2].map(|k| (l.b[k] * ly + l.c[k]) as f32);
    let dy = l.my - ly;
    (rc, (dy * dy) as f32, dy as f32)
}

/// Origin of the local sample coordinates of the tile at pixel `(x0, y0)`: its centre, so that
/// local coordinates lie in `[-7.5, 7.5]`.
#[inline(always)]
fn origin(x0: usize, y0: usize) -> (f64, f64) {
    ((x0 + TILE / 2) as f64, (y0 + TILE / 2) as f64)
}

/// Local sample y of tile row `ry`.
#[inline(always)]
fn local_y(ry: usize) -> f32 {
    ry as f32 + 0.5 - (TILE / 2) as f32
}

/// `exp(x)` for `x` in `[-6, 0]`: `2^k exp(r)`, `k = round(x / ln 2)`, `|r| <= ln 2 / 2`, by a
/// degree-7 Taylor polynomial (relative error a few `f32` ulps). Multiplications, additions and
/// bit operations only, so every call with the same input gives the same bits.
#[inline(always)]
fn exp8(x: f32x8) -> f32x8 {
    // Round to nearest by the 1.5 * 2^23 trick (no `roundps` needed).
    let magic = v(12_582_912.0);
    let k = x.mul_add(v(std::f32::consts::LOG2_E), magic) - magic;
    let r = k.mul_neg_add(v(0.693_359_4), x);
    let r = k.mul_neg_add(v(-2.121_944_4e-4), r);
    let p = v(1.0 / 5040.0);
    let p = p.mul_add(r, v(1.0 / 720.0));
    let p = p.mul_add(r, v(1.0 / 120.0));
    let p = p.mul_add(r, v(1.0 / 24.0));
    let p = p.mul_add(r, v(1.0 / 6.0));
    let p = p.mul_add(r, v(0.5));
    let p = p.mul_add(r, v(1.0));
    let p = p.mul_add(r, v(1.0));
    // 2^k: k + 2^23 + 127 holds 127 + k in its low mantissa bits; shift them into the exponent.
    let bits: i32x8 = bytemuck::cast::<f32x8, i32x8>(k + v(8_388_735.0)) << 23;
    p * bytemuck::cast::<i32x8, f32x8>(bits)
}

/// One splat at eight pixels of a row.
struct Eval {
    inv: f32x8,
    u: f32x8,
    v: f32x8,
    /// Lanes where the ray-splat term `u^2 + v^2` is the minimum (else the 2D filter).
    use_3d: f32x8,
    gauss: f32x8,
    /// `o G` before the 0.99 cap.
    raw: f32x8,
    alpha: f32x8,
    /// Lanes where the pair can composite (alpha at least 1/255, ray not parallel).
    ok: f32x8,
}

#[inline(always)]
fn eval(l: &Local, lx: f32x8, rc: &[f32x8; 3], dy2: f32x8) -> Eval {
    let cx = l.a[0].mul_add(lx, rc[0]);
    let cy = l.a[1].mul_add(lx, rc[1]);
    let cz = l.a[2].mul_add(lx, rc[2]);
    let inv = v(1.0) / cz;
    let u = cx * inv;
    let vv = cy * inv;
    let g3 = u.mul_add(u, vv * vv);
    let dx = l.mx - lx;
    let d2 = v(2.0) * dx.mul_add(dx, dy2);
    let use_3d = g3.simd_le(d2);
    let mm = use_3d.bitselect(g3, d2);
    let ok = mm.simd_le(l.m_cut) & cz.simd_ne(v(0.0));
    let gauss = exp8(v(-0.5) * mm.fast_min(l.m_cut));
    let raw = l.opacity * gauss;
    let alpha = raw.fast_min(v(MAX_ALPHA as f32));
    let ok = ok & alpha.simd_ge(v(MIN_ALPHA as f32));
    Eval {
        inv,
        u,
        v: vv,
        use_3d,
        gauss,
        raw,
        alpha,
        ok,
    }
}

/// Row stride of the per-tile buffers: a tile row plus room for an 8-lane chunk that starts at
/// its last pixel (chunks start where a splat's row span starts, not at fixed columns, so
/// small splats waste few lanes).
const STRIDE: usize = TILE + LANES;
/// Length of a per-tile buffer.
const LEN: usize = TILE * STRIDE;

type Buf = [f32; LEN];

#[inline(always)]
fn ld(a: &Buf, i: usize) -> f32x8 {
    let c: [f32; LANES] = a[i..i + LANES]
        .try_into()
        .expect("a slice of LANES floats converts to an array");
    f32x8::new(c)
}

#[inline(always)]
fn st(a: &mut Buf, i: usize, x: f32x8) {
    a[i..i + LANES].copy_from_slice(&x.to_array());
}

/// Where the eight lanes of a chunk lie in a per-tile buffer.
trait Lanes: Copy {
    fn ld(self, a: &Buf) -> f32x8;
    fn st(self, a: &mut Buf, x: f32x8);
    /// Buffer index of lane `k`.
    fn at(self, k: usize) -> usize;
    /// `a[lanes] = f(a[lanes])`.
    #[inline(always)]
    fn upd(self, a: &mut Buf, f: impl FnOnce(f32x8) -> f32x8) {
        let x = self.ld(a);
        self.st(a, f(x));
    }
}

/// Eight consecutive pixels of one row, from buffer index `.0`.
#[derive(Clone, Copy)]
struct Run(usize);

impl Lanes for Run {
    #[inline(always)]
    fn ld(self, a: &Buf) -> f32x8 {
        ld(a, self.0)
    }
    #[inline(always)]
    fn st(self, a: &mut Buf, x: f32x8) {
        st(a, self.0, x)
    }
    #[inline(always)]
    fn at(self, k: usize) -> usize {
        self.0 + k
    }
}

/// Four consecutive pixels of one row from buffer index `.0` (lanes 0-3) and four of the next
/// row from `.1` (lanes 4-7): two rows of a small splat in one vector.
#[derive(Clone, Copy)]
struct Split(usize, usize);

/// Lanes per row of a [`Split`] chunk.
const HALF: usize = LANES / 2;

impl Lanes for Split {
    #[inline(always)]
    fn ld(self, a: &Buf) -> f32x8 {
        let mut c = [0.0f32; LANES];
        c[..HALF].copy_from_slice(&a[self.0..self.0 + HALF]);
        c[HALF..].copy_from_slice(&a[self.1..self.1 + HALF]);
        f32x8::new(c)
    }
    #[inline(always)]
    fn st(self, a: &mut Buf, x: f32x8) {
        let c = x.to_array();
        a[self.0..self.0 + HALF].copy_from_slice(&c[..HALF]);
        a[self.1..self.1 + HALF].copy_from_slice(&c[HALF..]);
    }
    #[inline(always)]
    fn at(self, k: usize) -> usize {
        if k < HALF {
            self.0 + k
        } else {
            self.1 + k - HALF
        }
    }
}

/// Lane values of a chunk: `a` in lanes 0-3 and `b` in lanes 4-7.
#[inline(always)]
fn halves(a: f32, b: f32) -> f32x8 {
    f32x8::new([a, a, a, a, b, b, b, b])
}

/// What a chunk's lanes need of their rows: local sample x and the last column reached (per
/// lane), and the row constants of [`row_consts`] (per lane).
struct Geom {
    lx: f32x8,
    hi: f32x8,
    rc: [f32x8; 3],
    dy2: f32x8,
}

impl Geom {
    /// The lanes of a [`Run`] that starts at tile column `cx` of a row whose span ends at
    /// column `xh`; `r` the row's constants ([`row_consts`]).
    #[inline(always)]
    fn run(cx: usize, xh: usize, r: &([f32; 3], f32, f32)) -> Self {
        Self {
            lx: lane_x(cx),
            hi: v(local_x(xh)),
            rc: r.0.map(v),
            dy2: v(r.1),
        }
    }

    /// The lanes of a [`Split`] over rows `ry` (span `(xl, xh)`) and `ry + 1` (span
    /// `(xl1, xh1)`).
    #[inline(always)]
    fn split(l: &Local, ry: usize, (xl, xh): (usize, usize), (xl1, xh1): (usize, usize)) -> Self {
        let (ly0, ly1) = (local_y(ry), local_y(ry + 1));
        let (r0, r1) = (row_consts(l, ly0), row_consts(l, ly1));
        let base = halves(local_x(xl), local_x(xl1));
        Self {
            lx: f32x8::new([0.0, 1.0, 2.0, 3.0, 0.0, 1.0, 2.0, 3.0]) + base,
            hi: halves(local_x(xh), local_x(xh1)),
            rc: [0, 1, 2].map(|k| halves(r0.0[k], r1.0[k])),
            dy2: halves(r0.1, r1.1),
        }
    }
}

/// Composites list entry `j` (constants `l`) over its rows `ya..=yb` (spans `sp`) of a tile:
/// each row in chunks of eight lanes from the start of its span, except that two consecutive
/// rows whose spans are at most four pixels long share one [`Split`] chunk (the 20k-splat
/// benchmark's spans average 4.7 pixels).
#[inline(always)]
fn composite_entry(f: &mut Fwd, l: &Local, ya: usize, yb: usize, sp: &Spans, j: usize) {
    let mut ry = ya;
    while ry <= yb {
        let (xl, xh) = (sp[ry].0 as usize, sp[ry].1 as usize);
        if xl > xh {
            ry += 1;
            continue;
        }
        if xh - xl < HALF && ry < yb {
            let (xl1, xh1) = (sp[ry + 1].0 as usize, sp[ry + 1].1 as usize);
            if xl1 <= xh1 && xh1 - xl1 < HALF {
                let g = Geom::split(l, ry, (xl, xh), (xl1, xh1));
                let at = Split(ry * STRIDE + xl, (ry + 1) * STRIDE + xl1);
                composite(f, l, at, &g, j);
                ry += 2;
                continue;
            }
        }
        let mut g = Geom::run(xl, xh, &row_consts(l, local_y(ry)));
        let mut cx = xl;
        while cx <= xh {
            composite(f, l, Run(ry * STRIDE + cx), &g, j);
            cx += LANES;
            g.lx = lane_x(cx);
        }
        ry += 1;
    }
}

/// Local sample x of the lanes of a chunk that starts at tile column `cx`.
#[inline(always)]
fn lane_x(cx: usize) -> f32x8 {
    f32x8::new([0.5, 1.5, 2.5, 3.5, 4.5, 5.5, 6.5, 7.5]) + v(cx as f32 - (TILE / 2) as f32)
}

/// Local sample x of tile column `cx`.
#[inline(always)]
fn local_x(cx: usize) -> f32 {
    cx as f32 + 0.5 - (TILE / 2) as f32
}

/// Per tile row `(lo, hi)`: the inclusive tile columns a splat reaches (`lo > hi`: none).
type Spans = [(u8, u8); TILE];

/// The rows and row spans of one tile entry: the first and last tile rows `ya..=yb` (relative
/// to the tile) of the splat's box and its spans, from the render's [`Footprints`]; `None` when
/// its footprint misses the tile (the box may touch the tile while the footprint does not).
/// Integer work only, so the forward and backward passes get the same entries and lanes.
#[inline(always)]
fn entry(
    fp: &Footprints,
    e: usize,
    s: &Projected,
    (x0, y0, x1, y1): (usize, usize, usize, usize),
) -> Option<(usize, usize, Spans)> {
    let (xa, xb, ya, yb) = clip(s, x0, y0, x1, y1)?;
    let mut out = [(1u8, 0u8); TILE];
    let mut any = false;
    for (o, &span) in out[ya - y0..=yb - y0].iter_mut().zip(fp.rows(e, s, ya, yb)) {
        if let Some((lo, hi)) = clip_span(span, xa, xb) {
            *o = ((lo - x0) as u8, (hi - x0) as u8);
            any = true;
        }
    }
    any.then_some((ya - y0, yb - y0, out))
}

/// List entries read ahead of the kernels by [`touch_ahead`].
const AHEAD: usize = 16;

/// Reads a word of each cache line the kernels will use of list entries `from..from + AHEAD`
/// (their `Projected` record and footprint) and folds them into the result, which the caller
/// hands to `black_box`. The depth-sorted records of a large model do not fit in L2 (the 100k
/// scene's visible splats take 12 MB), and a tile's entries are scattered through them: without
/// this the hottest instructions of the forward kernel were the first loads of an entry's row
/// spans and record (`perf annotate`: 10 % and 7 % of it at 100k, 5 % and 3 % at 20k). These
/// independent loads are issued together and overlap (a software prefetch without `unsafe`).
/// Measured with `perf stat` task-clock of `raster_timing 40 20k f32` on 1 thread: 2556-2624
/// ms against 2664-2737 without (three pairs), about 3.5 %; `raster_timing 6 100k f32`:
/// 3481-3527 against 3552-3599 ms, scene set-up included.
#[inline(always)]
fn touch_ahead(proj: &[Projected], fp: &Footprints, list: &[u32], from: usize) -> u64 {
    let mut acc = 0u64;
    for &e in list.iter().skip(from).take(AHEAD) {
        let s = &proj[e as usize];
        acc ^= fp.touch(e as usize)
            ^ s.bbox[1] as u64
            ^ s.m[8].to_bits()
            ^ s.mean2d[0].to_bits()
            ^ s.m_cut.to_bits()
            ^ s.color[0].to_bits()
            ^ s.normal[2].to_bits();
    }
    acc
}

/// Forward pass of all tiles; returns per tile its pixels (row-major).
pub(crate) fn forward(proj: &[Projected], fp: &Footprints, tiles: &Tiles) -> Vec<Vec<PixelOut>> {
    tiles.par_map(|list, rect| forward_tile(proj, fp, list, rect))
}

/// Per-pixel state of the forward pass over one tile (rows `STRIDE` apart).
struct Fwd {
    /// Transmittance; negated once the pixel has stopped compositing (it is at least
    /// MIN_TRANSMITTANCE > 0 while it composites), so one load tells both.
    t: Buf,
    /// Sum of w z so far (the sum of w is 1 - T).
    acc_wz: Buf,
    color: [Buf; 3],
    normal: [Buf; 3],
    depth: Buf,
    dist: Buf,
    median: Buf,
    median_j: Buf,
    /// List entries a pixel visited (the list length until it saturates).
    count: [u32; LEN],
    /// Pixels of the tile still compositing.
    remaining: usize,
}

/// Composites list entry `j` (constants `l`) over the lanes `at` of one chunk (`g`).
#[inline(always)]
fn composite(f: &mut Fwd, l: &Local, at: impl Lanes, g: &Geom, j: usize) {
    let zero = v(0.0);
    let tt = at.ld(&f.t);
    let live = g.lx.simd_le(g.hi) & tt.simd_gt(zero);
    if !live.any() {
        return;
    }
    let ev = eval(l, g.lx, &g.rc, g.dy2);
    let ok = ev.ok & live;
    if !ok.any() {
        return;
    }
    let next_t = tt * (v(1.0) - ev.alpha);
    let comp = ok & next_t.simd_ge(v(MIN_TRANSMITTANCE as f32));
    let sat = ok & next_t.simd_lt(v(MIN_TRANSMITTANCE as f32));
    let sat_bits = sat.to_bitmask();
    if sat_bits != 0 {
        for k in 0..LANES {
            if sat_bits & (1 << k) != 0 {
                let i = at.at(k);
                f.t[i] = -f.t[i];
                f.count[i] = j as u32;
                f.remaining -= 1;
            }
        }
    }
    if !comp.any() {
        return;
    }
    let w = comp.bitselect(ev.alpha * tt, zero);
    let hz = comp.bitselect(l.mz[0].mul_add(ev.u, l.mz[1].mul_add(ev.v, l.mz[2])), zero);
    for k in 0..3 {
        at.upd(&mut f.color[k], |x| w.mul_add(l.color[k], x));
        at.upd(&mut f.normal[k], |x| w.mul_add(l.normal[k], x));
    }
    let wz = w * hz;
    at.upd(&mut f.depth, |x| x + wz);
    let aw = v(1.0) - tt;
    let awz = at.ld(&f.acc_wz);
    at.upd(&mut f.dist, |x| x + v(2.0) * w * hz.mul_sub(aw, awz));
    at.st(&mut f.acc_wz, awz + wz);
    let med = comp & tt.simd_gt(v(0.5));
    at.upd(&mut f.median, |x| med.bitselect(hz, x));
    let jf = v(j as f32);
    at.upd(&mut f.median_j, |x| med.bitselect(jf, x));
    // Lanes that saturated here keep their (negated) transmittance.
    at.st(&mut f.t, comp.bitselect(next_t, sat.bitselect(-tt, tt)));
}

/// Splat-major loop over one tile, splats in depth order, each over its row spans in chunks of
/// eight pixels; lanes past the span's end are masked.
#[inline(never)]
fn forward_tile(
    proj: &[Projected],
    fp: &Footprints,
    list: &[u32],
    rect: (usize, usize, usize, usize),
) -> Vec<PixelOut> {
    let (x0, y0, x1, y1) = rect;
    let tw = x1 - x0;
    let th = y1 - y0;
    let mut f = Fwd {
        t: [1.0; LEN],
        acc_wz: [0.0; LEN],
        color: [[0.0; LEN]; 3],
        normal: [[0.0; LEN]; 3],
        depth: [0.0; LEN],
        dist: [0.0; LEN],
        median: [0.0; LEN],
        median_j: [-1.0; LEN],
        count: [list.len() as u32; LEN],
        remaining: tw * th,
    };
    let mut touched = 0u64;
    for (j, &e) in list.iter().enumerate() {
        if f.remaining == 0 {
            break;
        }
        if j % AHEAD == 0 {
            touched ^= touch_ahead(proj, fp, list, j + AHEAD);
        }
        let e = e as usize;
        let s = &proj[e];
        let Some((ya, yb, sp)) = entry(fp, e, s, rect) else {
            continue;
        };
        let l = local(s, fp.planes(e), x0, y0);
        composite_entry(&mut f, &l, ya, yb, &sp, j);
    }
    std::hint::black_box(touched);
    let Fwd {
        t,
        color,
        normal,
        depth,
        dist,
        median,
        median_j,
        count,
        ..
    } = f;
    let mut out = Vec::with_capacity(tw * th);
    for ry in 0..th {
        for xx in 0..tw {
            let i = ry * STRIDE + xx;
            let f = |b: &Buf| b[i] as f64;
            let mj = median_j[i];
            out.push(PixelOut {
                color: [0, 1, 2].map(|k| f(&color[k])),
                alpha: 1.0 - f(&t).abs(),
                depth: f(&depth),
                normal: [0, 1, 2].map(|k| f(&normal[k])),
                median: f(&median),
                dist: f(&dist),
                count: count[i],
                median_idx: if mj < 0.0 { u32::MAX } else { mj as u32 },
            });
        }
    }
    out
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
    tiles.par_map(|list, rect| backward_tile(proj, fp, list, rect, &pix))
}

/// Per-pixel constants of the backward pass over one tile (forward outputs and upstream
/// gradients), rows `STRIDE` apart.
struct BwdConst {
    g_color: [Buf; 3],
    g_normal: [Buf; 3],
    g_alpha: Buf,
    g_depth: Buf,
    g_median: Buf,
    g_dist: Buf,
    depth: Buf,
    /// Number of list entries the pixel visited (0 outside the view).
    count: Buf,
    /// List position of the median splat, -1 if none.
    median_j: Buf,
    /// Whether any pixel of the tile has a median-depth gradient (losses seldom use it, and
    /// the backward pass then skips it).
    any_median: bool,
}

/// Loads one tile's pixels; returns the constants, the final transmittances and the largest
/// count.
fn load_tile<F>(x0: usize, y0: usize, x1: usize, y1: usize, pix: &F) -> (Box<BwdConst>, Buf, usize)
where
    F: Fn(usize, usize) -> (PixelOut, PixelGrad),
{
    let z = [0.0f32; LEN];
    let mut b = Box::new(BwdConst {
        g_color: [z; 3],
        g_normal: [z; 3],
        g_alpha: z,
        g_depth: z,
        g_median: z,
        g_dist: z,
        depth: z,
        count: z,
        median_j: [-1.0; LEN],
        any_median: false,
    });
    let mut t = [1.0f32; LEN];
    let mut max_count = 0usize;
    for y in y0..y1 {
        for x in x0..x1 {
            let i = (y - y0) * STRIDE + x - x0;
            let (o, g) = pix(x, y);
            for k in 0..3 {
                b.g_color[k][i] = g.color[k] as f32;
                b.g_normal[k][i] = g.normal[k] as f32;
            }
            b.g_alpha[i] = g.alpha as f32;
            b.g_depth[i] = g.depth as f32;
            b.g_median[i] = g.median as f32;
            b.any_median |= b.g_median[i] != 0.0;
            b.g_dist[i] = g.dist as f32;
            // The forward pass stored 1 - T in f64 from an f32 T: this recovers T exactly.
            t[i] = (1.0 - o.alpha) as f32;
            b.depth[i] = o.depth as f32;
            b.count[i] = o.count as f32;
            max_count = max_count.max(o.count as usize);
            if o.median_idx != u32::MAX {
                b.median_j[i] = o.median_idx as f32;
            }
        }
    }
    (b, t, max_count)
}

/// Splat-major backward over one tile, back to front (see the module docs). Lanes that do not
/// composite the splat are neutralised (zero alpha, weight and gradient), so the running state
/// only changes where the forward pass composited.
#[inline(never)]
fn backward_tile<F>(
    proj: &[Projected],
    fp: &Footprints,
    list: &[u32],
    rect: (usize, usize, usize, usize),
    pix: &F,
) -> Vec<ProjGrad>
where
    F: Fn(usize, usize) -> (PixelOut, PixelGrad),
{
    let (x0, y0, x1, y1) = rect;
    let (b, mut t, max_count) = load_tile(x0, y0, x1, y1, pix);
    let zero = v(0.0);
    // Suffix sums over the splats behind the current one: sum w phi, sum w, sum w z, sum w e.
    let mut s_phi = [0.0f32; LEN];
    let mut a_aft = [0.0f32; LEN];
    let mut d_aft = [0.0f32; LEN];
    let mut e_aft = [0.0f32; LEN];
    let mut grads = vec![ProjGrad::default(); list.len()];
    let n = max_count.min(list.len());
    let mut touched = 0u64;
    for j in (0..n).rev() {
        if (n - 1 - j) % AHEAD == 0 {
            touched ^= touch_ahead(proj, fp, list, j.saturating_sub(2 * AHEAD - 1));
        }
        let e = list[j] as usize;
        let s = &proj[e];
        let Some((ya, yb, sp)) = entry(fp, e, s, rect) else {
            continue;
        };
        let l = local(s, fp.planes(e), x0, y0);
        let jf = v(j as f32);
        let mut a_color = [zero; 3];
        let mut a_normal = [zero; 3];
        let mut a_opacity = zero;
        let mut a_mz = [zero; 3];
        let mut a_mean = [zero; 2];
        let mut a_a = [zero; 3];
        let mut a_b = [zero; 3];
        let mut a_c = [zero; 3];
        let mut touched = false;
        for (ry, &(xl, xh)) in sp.iter().enumerate().take(yb + 1).skip(ya) {
            let (xl, xh) = (xl as usize, xh as usize);
            if xl > xh {
                continue;
            }
            let ly = local_y(ry);
            let (rc, dy2, dy) = row_consts(&l, ly);
            let (rc, dy2, dy) = (rc.map(v), v(dy2), v(dy));
            let hi = v(local_x(xh));
            let mut row_gc = [zero; 3];
            let mut cx = xl;
            while cx <= xh {
                let i = ry * STRIDE + cx;
                let lx = lane_x(cx);
                cx += LANES;
                let live = lx.simd_le(hi) & jf.simd_lt(ld(&b.count, i));
                if !live.any() {
                    continue;
                }
                let ev = eval(&l, lx, &rc, dy2);
                let ok = ev.ok & live;
                if !ok.any() {
                    continue;
                }
                touched = true;
                let alpha = ok.bitselect(ev.alpha, zero);
                let u = ok.bitselect(ev.u, zero);
                let vv = ok.bitselect(ev.v, zero);
                let inv = ok.bitselect(ev.inv, zero);
                let gauss = ok.bitselect(ev.gauss, zero);
                let raw = ok.bitselect(ev.raw, zero);
                let hz = ok.bitselect(l.mz[0].mul_add(ev.u, l.mz[1].mul_add(ev.v, l.mz[2])), zero);

                let gcol = [0, 1, 2].map(|k| ld(&b.g_color[k], i));
                let gnrm = [0, 1, 2].map(|k| ld(&b.g_normal[k], i));
                let g_depth = ld(&b.g_depth, i);
                let g_dist = ld(&b.g_dist, i);
                let inv_one_m = v(1.0) / (v(1.0) - alpha);
                let ti = ld(&t, i) * inv_one_m;
                let w = alpha * ti;
                let phi_c = gcol[0].mul_add(
                    l.color[0],
                    gcol[1].mul_add(l.color[1], gcol[2] * l.color[2]),
                );
                let phi_n = gnrm[0].mul_add(
                    l.normal[0],
                    gnrm[1].mul_add(l.normal[1], gnrm[2] * l.normal[2]),
                );
                let phi = phi_c + g_depth.mul_add(hz, phi_n + ld(&b.g_alpha, i));
                let sp = ld(&s_phi, i);
                let mut g_alpha = ti.mul_sub(phi, sp * inv_one_m);
                let a_after = ld(&a_aft, i);
                let d_after = ld(&d_aft, i);
                // Sum of the weights in front of this splat: 1 - T_i (as the forward pass has it).
                let acc_w = v(1.0) - ti;
                let acc_wz = ld(&b.depth, i) - d_after - w * hz;
                let e_m = v(2.0) * (hz.mul_sub(acc_w, acc_wz) + hz.mul_neg_add(a_after, d_after));
                let ea = ld(&e_aft, i);
                g_alpha = g_dist.mul_add(e_m.mul_sub(ti, ea * inv_one_m), g_alpha);
                let mut g_z = w * g_depth;
                g_z = (g_dist * v(2.0) * w).mul_add(acc_w - a_after, g_z);
                if b.any_median {
                    g_z += ld(&b.median_j, i)
                        .simd_eq(jf)
                        .bitselect(ld(&b.g_median, i), zero);
                }
                let g_alpha = ok.bitselect(g_alpha, zero);
                let g_z = ok.bitselect(g_z, zero);
                st(&mut s_phi, i, w.mul_add(phi, sp));
                st(&mut a_aft, i, a_after + w);
                st(&mut d_aft, i, w.mul_add(hz, d_after));
                st(&mut e_aft, i, e_m.mul_add(w, ea));
                st(&mut t, i, ti);

                for k in 0..3 {
                    a_color[k] = w.mul_add(gcol[k], a_color[k]);
                    a_normal[k] = w.mul_add(gnrm[k], a_normal[k]);
                }
                // alpha = min(0.99, o G): no gradient through the cap.
                let cap = raw.simd_le(v(MAX_ALPHA as f32));
                a_opacity += cap.bitselect(g_alpha * gauss, zero);
                let g_m = cap.bitselect(v(-0.5) * g_alpha * raw, zero);
                // z = M20 u + M21 v + M22.
                a_mz[0] = g_z.mul_add(u, a_mz[0]);
                a_mz[1] = g_z.mul_add(vv, a_mz[1]);
                a_mz[2] += g_z;
                let g_m3 = ev.use_3d.bitselect(g_m, zero);
                let g_m2 = g_m - g_m3;
                let two_g3 = v(2.0) * g_m3;
                let g_u = g_z.mul_add(l.mz[0], two_g3 * u);
                let g_v = g_z.mul_add(l.mz[1], two_g3 * vv);
                // m = 2 |pi - l|^2.
                let f4 = v(4.0) * g_m2;
                a_mean[0] = f4.mul_add(l.mx - lx, a_mean[0]);
                a_mean[1] = f4.mul_add(dy, a_mean[1]);
                // (u, v) = c.xy / c.z, c = l_x A + l_y B + C'.
                let gc = [g_u * inv, g_v * inv, -(g_u.mul_add(u, g_v * vv)) * inv];
                for k in 0..3 {
                    a_a[k] = gc[k].mul_add(lx, a_a[k]);
                    row_gc[k] += gc[k];
                }
            }
            for k in 0..3 {
                a_b[k] = row_gc[k].mul_add(v(ly), a_b[k]);
                a_c[k] += row_gc[k];
            }
        }
        if !touched {
            // Composited nowhere in this tile: the gradient stays zero.
            continue;
        }
        grads[j] = to_proj_grad(
            s,
            x0,
            y0,
            &Accum {
                color: a_color,
                normal: a_normal,
                opacity: a_opacity,
                mz: a_mz,
                mean: a_mean,
                a: a_a,
                b: a_b,
                c: a_c,
            },
        );
    }
    std::hint::black_box(touched);
    grads
}

/// Per-entry gradient sums of the backward kernel (eight lanes each).
struct Accum {
    color: [f32x8; 3],
    normal: [f32x8; 3],
    opacity: f32x8,
    /// `dL/d(M20, M21, M22)` through the intersection depth.
    mz: [f32x8; 3],
    /// `dL/d` projected centre.
    mean: [f32x8; 2],
    /// `dL/dA`, `dL/dB` (local), `dL/dC'`.
    a: [f32x8; 3],
    b: [f32x8; 3],
    c: [f32x8; 3],
}

/// Reduces the lanes and takes the `A`, `B`, `C'` and centre gradients back to `dL/dM` (in
/// `f64`).
fn to_proj_grad(s: &Projected, x0: usize, y0: usize, acc: &Accum) -> ProjGrad {
    let r = |x: &f32x8| x.reduce_add() as f64;
    let (ox, oy) = origin(x0, y0);
    let gc = acc.c.map(|x| r(&x));
    let ga = [0, 1, 2].map(|k| r(&acc.a[k]) + ox * gc[k]);
    let gb = [0, 1, 2].map(|k| r(&acc.b[k]) + oy * gc[k]);
    let m = &s.m;
    let m0 = [m[0], m[1], m[2]];
    let m1 = [m[3], m[4], m[5]];
    let m2 = [m[6], m[7], m[8]];
    // A = M1 x M2, B = M2 x M0, C = M0 x M1; d(x . (p x q)) / dp = q x x, / dq = x x p.
    let add = |a: [f64; 3], b: [f64; 3]| [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
    let g0 = add(cross(&gb, &m2), cross(&m1, &gc));
    let g1 = add(cross(&m2, &ga), cross(&gc, &m0));
    let g2 = add(cross(&ga, &m1), cross(&m0, &gb));
    let mut gm = [
        g0[0], g0[1], g0[2], g1[0], g1[1], g1[2], g2[0], g2[1], g2[2],
    ];
    for k in 0..3 {
        gm[6 + k] += r(&acc.mz[k]);
    }
    // pi = (M02 / M22, M12 / M22).
    let (gmx, gmy) = (r(&acc.mean[0]), r(&acc.mean[1]));
    let inv_z = 1.0 / m[8];
    gm[2] += gmx * inv_z;
    gm[5] += gmy * inv_z;
    gm[8] -= (gmx * s.mean2d[0] + gmy * s.mean2d[1]) * inv_z;
    ProjGrad {
        m: gm,
        opacity: r(&acc.opacity),
        color: acc.color.map(|x| r(&x)),
        normal: acc.normal.map(|x| r(&x)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp8_is_accurate_on_the_kernel_range() {
        let mut worst = 0.0f64;
        for i in 0..=8_000 {
            let x: [f32; 8] = std::array::from_fn(|k| -6.0 * (8 * i + k) as f32 / 64_000.0);
            let e = exp8(f32x8::new(x)).to_array();
            for k in 0..8 {
                let want = (x[k] as f64).exp();
                worst = worst.max((e[k] as f64 - want).abs() / want);
            }
        }
        assert!(worst < 4e-7, "{worst:e}");
    }

    #[test]
    fn cofactor_form_matches_the_cross_product_of_the_planes() {
        // h_u x h_v at a global sample p equals l_x A + l_y B + C' at the local one.
        let m = [3.0, -1.0, 420.0, 0.5, 2.0, 250.0, 0.01, -0.02, 0.9];
        let (x0, y0) = (320.0, 176.0);
        let (px, py) = (329.5, 181.5);
        let hu = [px * m[6] - m[0], px * m[7] - m[1], px * m[8] - m[2]];
        let hv = [py * m[6] - m[3], py * m[7] - m[4], py * m[8] - m[5]];
        let want = cross(&hu, &hv);
        let r0 = [m[0], m[1], m[2]];
        let r1 = [m[3], m[4], m[5]];
        let r2 = [m[6], m[7], m[8]];
        let a = cross(&r1, &r2);
        let b = cross(&r2, &r0);
        let c = cross(&r0, &r1);
        for k in 0..3 {
            let cl = c[k] + x0 * a[k] + y0 * b[k];
            let got = (px - x0) * a[k] + (py - y0) * b[k] + cl;
            assert!((got - want[k]).abs() < 1e-9 * want[k].abs().max(1.0), "{k}");
        }
    }
}
