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
    hu: [f64; 3],
    hv: [f64; 3],
    cz: f64,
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

/// Evaluates splat `s` at pixel `(x, y)`; `None` when it does not contribute (outside its box,
/// ray parallel to the splat, or alpha below 1/255).
#[inline(always)]
fn hit(s: &Projected, x: usize, y: usize) -> Option<Hit> {
    let [bx0, by0, bx1, by1] = s.bbox;
    let (xu, yu) = (x as u32, y as u32);
    if xu < bx0 || xu > bx1 || yu < by0 || yu > by1 {
        return None;
    }
    let px = x as f64 + 0.5;
    let py = y as f64 + 0.5;
    let m = &s.m;
    let d2 = {
        let dx = s.mean2d[0] - px;
        let dy = s.mean2d[1] - py;
        2.0 * (dx * dx + dy * dy)
    };
    let hu = [px * m[6] - m[0], px * m[7] - m[1], px * m[8] - m[2]];
    let hv = [py * m[6] - m[3], py * m[7] - m[4], py * m[8] - m[5]];
    let c = cross(&hu, &hv);
    if c[2] == 0.0 {
        return None;
    }
    let u = c[0] / c[2];
    let v = c[1] / c[2];
    let g3 = u * u + v * v;
    let use_3d = g3 <= d2;
    let mm = if use_3d { g3 } else { d2 };
    if mm > s.m_cut {
        return None;
    }
    let gauss = (-0.5 * mm).exp();
    let raw_alpha = s.opacity * gauss;
    let alpha = raw_alpha.min(MAX_ALPHA);
    if alpha < MIN_ALPHA {
        return None;
    }
    Some(Hit {
        hu,
        hv,
        cz: c[2],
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

/// Forward pass of all tiles; returns per-tile pixel results (row-major within the tile).
pub(crate) fn forward(proj: &[Projected], tiles: &Tiles) -> Vec<Vec<PixelOut>> {
    (0..tiles.n_tiles())
        .into_par_iter()
        .map(|t| {
            let (x0, y0, x1, y1) = tiles.rect(t);
            let list = &tiles.entries[tiles.offsets[t]..tiles.offsets[t + 1]];
            let mut out = Vec::with_capacity((x1 - x0) * (y1 - y0));
            for y in y0..y1 {
                for x in x0..x1 {
                    out.push(forward_pixel(proj, list, x, y));
                }
            }
            out
        })
        .collect()
}

fn forward_pixel(proj: &[Projected], list: &[u32], x: usize, y: usize) -> PixelOut {
    let mut o = PixelOut {
        median_idx: u32::MAX,
        ..Default::default()
    };
    let mut t = 1.0f64;
    let mut acc_w = 0.0f64;
    let mut acc_wz = 0.0f64;
    for (j, &e) in list.iter().enumerate() {
        let s = &proj[e as usize];
        let Some(h) = hit(s, x, y) else { continue };
        let next_t = t * (1.0 - h.alpha);
        if next_t < MIN_TRANSMITTANCE {
            o.count = j as u32;
            return finish(o, t);
        }
        let w = h.alpha * t;
        for k in 0..3 {
            o.color[k] += w * s.color[k];
            o.normal[k] += w * s.normal[k];
        }
        o.depth += w * h.z;
        o.dist += 2.0 * w * (h.z * acc_w - acc_wz);
        acc_w += w;
        acc_wz += w * h.z;
        if t > 0.5 {
            o.median = h.z;
            o.median_idx = j as u32;
        }
        t = next_t;
    }
    o.count = list.len() as u32;
    finish(o, t)
}

fn finish(mut o: PixelOut, t: f64) -> PixelOut {
    o.alpha = 1.0 - t;
    o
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
            let mut grads = vec![ProjGrad::default(); list.len()];
            for y in y0..y1 {
                for x in x0..x1 {
                    let (po, pg) = pix(x, y);
                    backward_pixel(proj, list, x, y, &po, &pg, &mut grads);
                }
            }
            grads
        })
        .collect()
}

fn backward_pixel(
    proj: &[Projected],
    list: &[u32],
    x: usize,
    y: usize,
    out: &PixelOut,
    g: &PixelGrad,
    grads: &mut [ProjGrad],
) {
    let count = out.count as usize;
    if count == 0 {
        return;
    }
    let px = x as f64 + 0.5;
    let py = y as f64 + 0.5;
    // Total of the linear outputs weighted by their upstream gradients.
    let dot3 = |a: &[f64; 3], b: &[f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let phi_total = dot3(&g.color, &out.color)
        + g.alpha * out.alpha
        + g.depth * out.depth
        + dot3(&g.normal, &out.normal);
    let with_dist = g.dist != 0.0;
    let (a_tot, d_tot, e_tot) = (out.alpha, out.depth, 2.0 * out.dist);
    let mut t = 1.0f64;
    let mut phi_pre = 0.0f64;
    let mut acc_w = 0.0f64;
    let mut acc_wz = 0.0f64;
    let mut e_pre = 0.0f64;
    for (j, &e) in list[..count].iter().enumerate() {
        let s = &proj[e as usize];
        let Some(h) = hit(s, x, y) else { continue };
        let w = h.alpha * t;
        let one_m = 1.0 - h.alpha;
        let phi = dot3(&g.color, &s.color) + g.alpha + g.depth * h.z + dot3(&g.normal, &s.normal);
        phi_pre += w * phi;
        let mut g_alpha = t * phi - (phi_total - phi_pre) / one_m;
        let mut g_z = w * g.depth;
        if with_dist {
            let a_after = a_tot - acc_w - w;
            let d_after = d_tot - acc_wz - w * h.z;
            let e_m = 2.0 * (h.z * acc_w - acc_wz) + 2.0 * (d_after - h.z * a_after);
            e_pre += e_m * w;
            g_alpha += g.dist * (e_m * t - (e_tot - e_pre) / one_m);
            g_z += g.dist * 2.0 * w * (acc_w - a_after);
        }
        if j as u32 == out.median_idx {
            g_z += g.median;
        }
        acc_w += w;
        acc_wz += w * h.z;
        t *= one_m;

        let pg = &mut grads[j];
        for k in 0..3 {
            pg.color[k] += w * g.color[k];
            pg.normal[k] += w * g.normal[k];
        }
        // alpha = min(0.99, o G): no gradient through the cap.
        let (g_o, g_m) = if h.raw_alpha <= MAX_ALPHA {
            (g_alpha * h.gauss, -0.5 * g_alpha * h.raw_alpha)
        } else {
            (0.0, 0.0)
        };
        pg.opacity += g_o;
        let m = &s.m;
        // z = M20 u + M21 v + M22.
        let mut g_u = g_z * m[6];
        let mut g_v = g_z * m[7];
        let mut gm = [0.0f64; 9];
        gm[6] += g_z * h.u;
        gm[7] += g_z * h.v;
        gm[8] += g_z;
        if h.use_3d {
            g_u += g_m * 2.0 * h.u;
            g_v += g_m * 2.0 * h.v;
        } else {
            // m = 2 |pi - p|^2, pi = (M02 / M22, M12 / M22).
            let gpx = g_m * 4.0 * (s.mean2d[0] - px);
            let gpy = g_m * 4.0 * (s.mean2d[1] - py);
            gm[2] += gpx / m[8];
            gm[5] += gpy / m[8];
            gm[8] -= (gpx * s.mean2d[0] + gpy * s.mean2d[1]) / m[8];
        }
        // (u, v) = c.xy / c.z, c = h_u x h_v.
        let gc = [g_u / h.cz, g_v / h.cz, -(g_u * h.u + g_v * h.v) / h.cz];
        let g_hu = cross(&h.hv, &gc);
        let g_hv = cross(&gc, &h.hu);
        for k in 0..3 {
            gm[k] -= g_hu[k];
            gm[3 + k] -= g_hv[k];
            gm[6 + k] += px * g_hu[k] + py * g_hv[k];
        }
        for k in 0..9 {
            pg.m[k] += gm[k];
        }
    }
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
