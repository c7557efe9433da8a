//! The boundary between callers and rasterizer implementations: the [`Backend`] trait (forward
//! and backward), its inputs and outputs, and the CPU implementation [`CpuBackend`]. A GPU
//! backend implements the same trait with its own saved state and slots in without touching
//! callers.

use rayon::prelude::*;
use sixdope_geom::{Image, Vec3, Vec6};

use crate::SplatError;
use crate::camera::RenderCamera;
use crate::footprint::{self, Footprints};
use crate::model::{SplatGrads, SplatModel};
use crate::project::{self, ParamGrad, Projected};
use crate::raster::{self, PixelGrad, PixelOut, Tiles};
use crate::raster32;

/// Per-pixel outputs of a render, each `width x height` of [`RenderCamera::view`].
#[derive(Debug, Clone, PartialEq)]
pub struct RenderOutput {
    /// Alpha-blended RGB colour (premultiplied: no background is added), `[0, 1]` units.
    pub color: Image<[f64; 3]>,
    /// Accumulated opacity `1 - T` in `[0, 1]`.
    pub alpha: Image<f64>,
    /// Alpha-blended, unnormalised depth (metres) of the ray-splat intersections; divide by
    /// `alpha` for an expected depth.
    pub depth: Image<f64>,
    /// Alpha-blended camera-frame normal (each splat's normal faces the camera), unnormalised.
    pub normal: Image<[f64; 3]>,
    /// Depth (metres) of the splat that takes the accumulated opacity past 0.5 (the last one
    /// composited while the transmittance was above 0.5); 0 where no splat contributes.
    pub median_depth: Image<f64>,
    /// 2DGS depth distortion `sum_i sum_{j<i} 2 w_i w_j (z_i - z_j)` over the composited splats
    /// (`= sum_{i,j} w_i w_j |z_i - z_j|` when the intersection depths increase), metres.
    pub distortion: Image<f64>,
}

impl RenderOutput {
    /// A `width x height` render with nothing drawn (every output zero): what a renderer starts
    /// from, or a hand-made fixture.
    pub fn zeros(width: usize, height: usize) -> Self {
        Self {
            color: Image::filled(width, height, [0.0; 3]),
            alpha: Image::filled(width, height, 0.0),
            depth: Image::filled(width, height, 0.0),
            normal: Image::filled(width, height, [0.0; 3]),
            median_depth: Image::filled(width, height, 0.0),
            distortion: Image::filled(width, height, 0.0),
        }
    }
}

/// Upstream gradients `dL/d(output)` for every output of a render (same sizes). Outputs a loss
/// does not use stay zero.
#[derive(Debug, Clone, PartialEq)]
pub struct OutputGrads {
    /// `dL/d colour`.
    pub color: Image<[f64; 3]>,
    /// `dL/d alpha`.
    pub alpha: Image<f64>,
    /// `dL/d depth`.
    pub depth: Image<f64>,
    /// `dL/d normal`.
    pub normal: Image<[f64; 3]>,
    /// `dL/d median depth`.
    pub median_depth: Image<f64>,
    /// `dL/d distortion`.
    pub distortion: Image<f64>,
}

impl OutputGrads {
    /// All-zero gradients for a `width x height` render.
    pub fn zeros(width: usize, height: usize) -> Self {
        Self {
            color: Image::filled(width, height, [0.0; 3]),
            alpha: Image::filled(width, height, 0.0),
            depth: Image::filled(width, height, 0.0),
            normal: Image::filled(width, height, [0.0; 3]),
            median_depth: Image::filled(width, height, 0.0),
            distortion: Image::filled(width, height, 0.0),
        }
    }

    fn check(&self, width: usize, height: usize) -> Result<(), SplatError> {
        let sizes = [
            ("color", self.color.size()),
            ("alpha", self.alpha.size()),
            ("depth", self.depth.size()),
            ("normal", self.normal.size()),
            ("median_depth", self.median_depth.size()),
            ("distortion", self.distortion.size()),
        ];
        for (name, s) in sizes {
            if s != (width, height) {
                return Err(SplatError::BadGradients(format!(
                    "{name} is {}x{} but the render is {width}x{height}",
                    s.0, s.1
                )));
            }
        }
        let fin3 = |im: &Image<[f64; 3]>| im.as_slice().iter().flatten().all(|v| v.is_finite());
        let fin = |im: &Image<f64>| im.as_slice().iter().all(|v| v.is_finite());
        let ok = [
            ("color", fin3(&self.color)),
            ("alpha", fin(&self.alpha)),
            ("depth", fin(&self.depth)),
            ("normal", fin3(&self.normal)),
            ("median_depth", fin(&self.median_depth)),
            ("distortion", fin(&self.distortion)),
        ];
        for (name, good) in ok {
            if !good {
                return Err(SplatError::BadGradients(format!(
                    "{name} holds non-finite values"
                )));
            }
        }
        Ok(())
    }
}

/// Gradients of a loss with respect to the splats and to the camera pose.
#[derive(Debug, Clone, PartialEq)]
pub struct Gradients {
    /// Per-splat parameter gradients.
    pub splats: SplatGrads,
    /// `dL/d xi` for the left twist `T' = exp(xi) T_cam_world`, `xi = [rho; phi]` in the camera
    /// frame (per metre, per radian).
    pub camera: Vec6,
    /// `dL/dw` of the camera's [`crate::CameraLight`] (also when it is off: at `w = 0` every
    /// splat facing the camera counts as lit, so a light learnt from zero gets a gradient).
    pub light: Vec3,
}

/// A forward result plus the backend's saved state for the backward pass.
#[derive(Debug, Clone)]
pub struct Rendered<S> {
    /// The images.
    pub output: RenderOutput,
    /// Whatever the backend needs to differentiate this render.
    pub saved: S,
}

/// A differentiable 2DGS rasterizer.
pub trait Backend {
    /// State kept from forward to backward.
    type Saved: Send + Sync;

    /// Renders `model` from `camera` (validates both).
    fn forward(
        &self,
        model: &SplatModel,
        camera: &RenderCamera,
    ) -> Result<Rendered<Self::Saved>, SplatError>;

    /// Gradients of a loss given its per-pixel gradients `grads`, for the `model` and `camera`
    /// that produced `rendered` (the caller must pass the same ones).
    fn backward(
        &self,
        model: &SplatModel,
        camera: &RenderCamera,
        rendered: &Rendered<Self::Saved>,
        grads: &OutputGrads,
    ) -> Result<Gradients, SplatError>;
}

/// The CPU backend: 16x16 tiles, rayon over tiles, `f64` throughout, deterministic. The
/// reference implementation; [`CpuBackendF32`] is the same rasterizer with `f32` per-pixel
/// kernels.
#[derive(Debug, Clone, Copy, Default)]
pub struct CpuBackend;

/// The CPU backend with `f32` per-pixel kernels ([`Precision::F32`]): same tiles, lists,
/// cut-off rules, outputs and gradients as [`CpuBackend`] (projection, sorting and the chain
/// rule to the parameters stay `f64`), eight pixels per AVX vector instead of four: about 1.3x
/// (20k-splat object crop) to 1.6x (100k splats at 640x480) less CPU time per forward +
/// backward than [`CpuBackend`] on the benchmark scenes. Outputs agree with the `f64` reference
/// to about `1e-6` (depths to about `1e-5` relative near grazing incidence); deterministic for a
/// fixed thread count. A render must be differentiated by the backend that made it.
#[derive(Debug, Clone, Copy, Default)]
pub struct CpuBackendF32;

/// Arithmetic of the CPU backend's per-pixel kernels.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum Precision {
    /// `f64` throughout, four pixels per vector ([`CpuBackend`], the reference).
    #[default]
    F64,
    /// `f32` per-pixel math in tile-local coordinates, eight pixels per vector
    /// ([`CpuBackendF32`]).
    F32,
}

/// The CPU backend with its kernel precision chosen at run time (for callers that pick it from
/// a setting); behaves exactly like [`CpuBackend`] or [`CpuBackendF32`].
#[derive(Debug, Clone, Copy, Default)]
pub struct CpuBackendWith {
    /// Kernel precision of forward and backward.
    pub precision: Precision,
}

/// Saved state of [`CpuBackend`]: projected splats, tile lists and per-pixel bookkeeping.
#[derive(Debug, Clone)]
pub struct CpuSaved {
    proj: Vec<Projected>,
    tiles: Tiles,
    /// Row spans and cofactor planes of the projected splats.
    footprints: Footprints,
    /// Per pixel (row-major over the view): list entries visited and the median splat.
    count: Vec<u32>,
    median_idx: Vec<u32>,
    n_splats: usize,
    precision: Precision,
}

impl CpuSaved {
    /// Kernel precision this render was made with (its backward pass must use the same).
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// Number of splats that survived culling.
    pub fn visible(&self) -> usize {
        self.proj.len()
    }

    /// Work counts of this render, for profiling: (candidate pixel visits inside the splats'
    /// row spans, visits to pixels not yet saturated, composited splat-pixel pairs). Recomputed
    /// by the scalar `f64` reference loop (single-threaded, slower than a render).
    pub fn work(&self) -> (usize, usize, usize) {
        raster::count_work(&self.proj, &self.tiles)
    }

    /// Total number of splat-tile pairs (the size of the tile lists).
    pub fn intersections(&self) -> usize {
        self.tiles.entries.len()
    }
}

/// The three CPU backend types run the same code and differ only in the kernel precision they
/// pass on (`$precision`, an expression of `$self`).
macro_rules! cpu_backend {
    ($ty:ty, |$self:ident| $precision:expr) => {
        impl Backend for $ty {
            type Saved = CpuSaved;

            fn forward(
                &self,
                model: &SplatModel,
                camera: &RenderCamera,
            ) -> Result<Rendered<CpuSaved>, SplatError> {
                let $self = self;
                cpu_forward($precision, model, camera)
            }

            fn backward(
                &self,
                model: &SplatModel,
                camera: &RenderCamera,
                rendered: &Rendered<CpuSaved>,
                grads: &OutputGrads,
            ) -> Result<Gradients, SplatError> {
                let $self = self;
                cpu_backward($precision, model, camera, rendered, grads)
            }
        }
    };
}

cpu_backend!(CpuBackend, |_b| Precision::F64);
cpu_backend!(CpuBackendF32, |_b| Precision::F32);
cpu_backend!(CpuBackendWith, |b| b.precision);

fn cpu_forward(
    precision: Precision,
    model: &SplatModel,
    camera: &RenderCamera,
) -> Result<Rendered<CpuSaved>, SplatError> {
    model.validate()?;
    let view = camera.view();
    let (w, h) = (view.width, view.height);
    if w > footprint::MAX_SIDE || h > footprint::MAX_SIDE {
        return Err(SplatError::BadCamera(format!(
            "the view is {w}x{h}; the rasterizer renders views of at most {0}x{0} pixels \
             (render a region of interest)",
            footprint::MAX_SIDE
        )));
    }
    let k = camera.render_matrix();
    let pose = camera.t_cam_world();
    let all = project::project_all(
        model,
        &k,
        &pose.rotation,
        &pose.translation,
        camera.light(),
        w,
        h,
    );
    // Depth order (ties by index: a total order, so the result is unique): sort small keys,
    // then gather, rather than moving the large `Projected` records around.
    // Visible depths are at least NEAR_PLANE > 0, and the bits of positive finite floats order
    // as the floats do, so integer keys give the same order as comparing the depths.
    // Sort and gather on every core (a tenth of a 20k-splat forward pass when sequential).
    let mut keys: Vec<(u64, u32)> = Vec::with_capacity(all.len());
    keys.extend(all.iter().flatten().map(|p| (p.depth.to_bits(), p.idx)));
    keys.par_sort_unstable();
    // Every key names a projected splat (the default is never used); an indexed map writes the
    // records in place, where a `filter_map` would grow and concatenate per-job vectors.
    let proj: Vec<Projected> = keys
        .par_iter()
        .map(|&(_, idx)| all[idx as usize].unwrap_or_default())
        .collect();
    let tiles = Tiles::build(&proj, w, h);
    let footprints = Footprints::build(&proj);
    let per_tile = match precision {
        Precision::F64 => raster::forward(&proj, &footprints, &tiles),
        Precision::F32 => {
            let longest = (0..tiles.n_tiles())
                .map(|t| tiles.offsets[t + 1] - tiles.offsets[t])
                .max()
                .unwrap_or(0);
            if longest >= raster32::MAX_LIST {
                return Err(SplatError::BadModel(format!(
                    "a tile holds {longest} splats, more than the f32 kernel indexes \
                     exactly ({}); use the f64 backend",
                    raster32::MAX_LIST
                )));
            }
            raster32::forward(&proj, &footprints, &tiles)
        }
    };
    let (output, count, median_idx) = assemble(&per_tile, &tiles);
    Ok(Rendered {
        output,
        saved: CpuSaved {
            proj,
            tiles,
            footprints,
            count,
            median_idx,
            n_splats: model.len(),
            precision,
        },
    })
}

/// The view's images from the per-tile pixel outputs (row-major within each tile), plus each
/// pixel's count of list entries visited and its median splat; one band of tile rows per task.
fn assemble(per_tile: &[Vec<PixelOut>], tiles: &Tiles) -> (RenderOutput, Vec<u32>, Vec<u32>) {
    let (w, h) = (tiles.width, tiles.height);
    let mut color = vec![[0.0; 3]; w * h];
    let mut alpha = vec![0.0; w * h];
    let mut depth = vec![0.0; w * h];
    let mut normal = vec![[0.0; 3]; w * h];
    let mut median = vec![0.0; w * h];
    let mut dist = vec![0.0; w * h];
    let mut count = vec![0u32; w * h];
    let mut median_idx = vec![u32::MAX; w * h];
    let band = crate::TILE * w;
    (
        color.par_chunks_mut(band),
        alpha.par_chunks_mut(band),
        depth.par_chunks_mut(band),
        normal.par_chunks_mut(band),
        median.par_chunks_mut(band),
        dist.par_chunks_mut(band),
        count.par_chunks_mut(band),
        median_idx.par_chunks_mut(band),
    )
        .into_par_iter()
        .enumerate()
        .for_each(|(ty, (c, a, d, n, m, di, cn, mi))| {
            for tx in 0..tiles.tiles_x {
                let t = ty * tiles.tiles_x + tx;
                let (x0, _, x1, _) = tiles.rect(t);
                let tw = x1 - x0;
                for (i, p) in per_tile[t].iter().enumerate() {
                    let k = (i / tw) * w + x0 + i % tw;
                    c[k] = p.color;
                    a[k] = p.alpha;
                    d[k] = p.depth;
                    n[k] = p.normal;
                    m[k] = p.median;
                    di[k] = p.dist;
                    cn[k] = p.count;
                    mi[k] = p.median_idx;
                }
            }
        });
    fn image<T>(w: usize, h: usize, v: Vec<T>) -> Image<T> {
        Image::from_vec(w, h, v).expect("w * h pixels")
    }
    let output = RenderOutput {
        color: image(w, h, color),
        alpha: image(w, h, alpha),
        depth: image(w, h, depth),
        normal: image(w, h, normal),
        median_depth: image(w, h, median),
        distortion: image(w, h, dist),
    };
    (output, count, median_idx)
}

fn cpu_backward(
    precision: Precision,
    model: &SplatModel,
    camera: &RenderCamera,
    rendered: &Rendered<CpuSaved>,
    grads: &OutputGrads,
) -> Result<Gradients, SplatError> {
    let s = &rendered.saved;
    if s.precision != precision {
        return Err(SplatError::BadGradients(format!(
            "the render was made with the {:?} kernels, the backward pass uses {:?}",
            s.precision, precision
        )));
    }
    let out = &rendered.output;
    let view = camera.view();
    let (w, h) = (view.width, view.height);
    if out.color.size() != (w, h) || s.count.len() != w * h {
        return Err(SplatError::BadGradients(
            "the render does not belong to this camera".into(),
        ));
    }
    if s.n_splats != model.len() {
        return Err(SplatError::BadModel(format!(
            "the render was made from {} splats, the model has {}",
            s.n_splats,
            model.len()
        )));
    }
    grads.check(w, h)?;
    let tiles = &s.tiles;
    let pix = |x: usize, y: usize| {
        let i = y * w + x;
        let po = PixelOut {
            color: out.color[(x, y)],
            alpha: out.alpha[(x, y)],
            depth: out.depth[(x, y)],
            normal: out.normal[(x, y)],
            median: out.median_depth[(x, y)],
            dist: out.distortion[(x, y)],
            count: s.count[i],
            median_idx: s.median_idx[i],
        };
        let pg = PixelGrad {
            color: grads.color[(x, y)],
            alpha: grads.alpha[(x, y)],
            depth: grads.depth[(x, y)],
            normal: grads.normal[(x, y)],
            median: grads.median_depth[(x, y)],
            dist: grads.distortion[(x, y)],
        };
        (po, pg)
    };
    let per_tile = match precision {
        Precision::F64 => raster::backward(&s.proj, &s.footprints, tiles, pix),
        Precision::F32 => raster32::backward(&s.proj, &s.footprints, tiles, pix),
    };
    let per_proj = raster::reduce(tiles, &per_tile, s.proj.len());
    let k = camera.render_matrix();
    let pose = camera.t_cam_world();
    let results: Vec<(ParamGrad, [f64; 6])> = s
        .proj
        .par_iter()
        .zip(per_proj.par_iter())
        .map(|(p, g)| {
            let mut pg = ParamGrad::default();
            let cam = project::backward_one(
                model,
                p.idx as usize,
                g,
                &k,
                &pose.rotation,
                &pose.translation,
                camera.light(),
                &mut pg,
            );
            (pg, cam)
        })
        .collect();
    // The camera twist and the light in depth order (a fixed order, whatever the thread count).
    let mut cam = Vec6::zeros();
    let mut light = Vec3::zeros();
    for (pg, c) in &results {
        for q in 0..6 {
            cam[q] += c[q];
        }
        for q in 0..3 {
            light[q] += pg.light[q];
        }
    }
    // Parameter gradients in model order, gathered in parallel through each splat's position
    // in the depth-sorted list (culled splats keep zero gradients).
    let mut slot = vec![u32::MAX; model.len()];
    for (j, p) in s.proj.iter().enumerate() {
        slot[p.idx as usize] = j as u32;
    }
    const CHUNK: usize = 4096;
    let mut sg = SplatGrads::zeros(model.len());
    (
        sg.means.par_chunks_mut(CHUNK),
        sg.quats.par_chunks_mut(CHUNK),
        sg.log_scales.par_chunks_mut(CHUNK),
        sg.opacity_logits.par_chunks_mut(CHUNK),
        sg.f_dc.par_chunks_mut(CHUNK),
        sg.mean2d_norm.par_chunks_mut(CHUNK),
        slot.par_chunks(CHUNK),
    )
        .into_par_iter()
        .for_each(
            |(means, quats, log_scales, opacity_logits, f_dc, mean2d_norm, slots)| {
                for (i, &j) in slots.iter().enumerate() {
                    let Some((pg, _)) = results.get(j as usize) else {
                        continue;
                    };
                    means[i] = pg.means;
                    quats[i] = pg.quats;
                    log_scales[i] = pg.log_scales;
                    opacity_logits[i] = pg.opacity_logit;
                    f_dc[i] = pg.f_dc;
                    mean2d_norm[i] = pg.mean2d_norm;
                }
            },
        );
    if !model.f_rest.is_empty() {
        sg.f_rest = vec![[0.0; 9]; model.len()];
        sg.f_rest
            .par_chunks_mut(CHUNK)
            .zip(slot.par_chunks(CHUNK))
            .for_each(|(f_rest, slots)| {
                for (i, &j) in slots.iter().enumerate() {
                    if let Some((pg, _)) = results.get(j as usize) {
                        f_rest[i] = pg.f_rest;
                    }
                }
            });
    }
    Ok(Gradients {
        splats: sg,
        camera: cam,
        light,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Splat, matrix_to_quat};
    use rand::{Rng, SeedableRng};
    use sixdope_geom::{Mat3, PinholeCamera, Se3, Vec3, so3};

    /// Prints the work of the 20k-splat benchmark scene (run with `--ignored --nocapture`).
    #[test]
    #[ignore]
    fn work_of_the_object_benchmark_scene() {
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut m = SplatModel::new();
        while m.len() < 20_000 {
            let d = Vec3::new(
                r.random_range(-1.0..1.0),
                r.random_range(-1.0..1.0),
                r.random_range(-1.0..1.0),
            );
            if d.norm() > 1.0 || d.norm() < 1e-3 {
                continue;
            }
            let n = d.normalize();
            let a = if n.x.abs() < 0.9 {
                Vec3::x()
            } else {
                Vec3::y()
            };
            let t1 = n.cross(&a).normalize();
            let rot = Mat3::from_columns(&[t1, n.cross(&t1), n]);
            let p = n * 0.05;
            m.push(Splat {
                mean: [p.x, p.y, p.z],
                quat: matrix_to_quat(&rot),
                scales: [
                    r.random_range(0.0008..0.0016),
                    r.random_range(0.0008..0.0016),
                ],
                opacity: r.random_range(0.5..0.95),
                color: [0.5; 3],
            });
        }
        let k = PinholeCamera::new(600.0, 600.0, 319.5, 239.5, 640, 480).unwrap();
        let pose = Se3::new(
            so3::exp(&Vec3::new(0.3, 0.2, 0.0)),
            Vec3::new(0.0, 0.0, 0.4),
        );
        let cam = RenderCamera::new(k, pose)
            .unwrap()
            .with_roi(crate::Roi {
                x0: 240,
                y0: 160,
                width: 160,
                height: 160,
                scale: 1.0,
            })
            .unwrap();
        let rr = CpuBackend.forward(&m, &cam).unwrap();
        let (cand, live, hits) = rr.saved.work();
        println!(
            "entries {}, candidate visits {cand}, unsaturated visits {live}, composited pairs {hits}",
            rr.saved.intersections()
        );
    }
}
