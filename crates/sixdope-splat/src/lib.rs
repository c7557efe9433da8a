//! Differentiable 2D Gaussian Splatting (2DGS, Huang et al. 2024) for sixdope: a surfel model
//! stored as structure of arrays, a tile-based CPU rasterizer whose backward pass reaches every
//! splat parameter **and** the camera pose (a left twist on `T_cam_world`), an Adam optimizer
//! with per-parameter learning rates, the density-control primitives of the object field
//! (clone/split by positional gradient, opacity-percentile pruning, scale and count caps), and
//! regularizers on the splats' own parameters ([`regularize`]: opacity entropy).
//!
//! The crate is pure computation: no file IO and no threads of its own (rayon's pool is used for
//! the per-tile work). Gaussian PLY files are read and written by `sixdope-io`.
//!
//! # Forward model (per pixel)
//! For the view intrinsics `K` (see [`RenderCamera`]) and a splat with centre `mu`, unit
//! quaternion `q`, scales `s_u, s_v`: `R_c = R_cw R(q)`, `mu_c = R_cw mu + t_cw`,
//! `M = K [R_c e_u s_u, R_c e_v s_v, mu_c]`. At pixel `(x, y)` the renderer samples
//! `p = (x + 0.5, y + 0.5)`, `h_u = -M_row0 + p_x M_row2`, `h_v = -M_row1 + p_y M_row2`,
//! `(u, v) = (h_u x h_v).xy / (h_u x h_v).z`, `G = exp(-min(u^2 + v^2, 2 |p - pi(mu_c)|^2) / 2)`,
//! `alpha = min(0.99, o G)` (skipped below 1/255), composited front to back by centre depth,
//! stopping before the splat that would take the transmittance below `1e-4`.
//!
//! A splat's colour is spherical harmonics of degree 0 or 1 evaluated once per splat and view
//! (as 3DGS does) at the unit direction `d` from the camera centre to the splat centre, world
//! frame: `max(0, 0.5 + SH_C0 f_dc + SH_C1 (-d_y f_1 + d_z f_2 - d_x f_3))` per channel
//! ([`SplatModel::f_rest`], empty for degree 0: a view-independent colour). Degree 1 lets a splat
//! follow shading that changes with the viewpoint, e.g. a light that moves with the camera.
//! With a [`CameraLight`] on the camera ([`RenderCamera::with_light`]), that colour is then
//! multiplied by `1 + max(0, n_c . w)`, `n_c` the splat's camera-facing normal in the camera
//! frame: Lambertian shading by a light fixed to the camera while the object turns; its gradient
//! reaches `w` ([`Gradients::light`]), the splat's rotation and the camera rotation.
//!
//! # Pixel convention
//! sixdope's cameras are OpenCV (the centre of pixel `(u, v)` is at continuous `(u, v)`), while
//! the 2DGS formula samples at `x + 0.5`. [`RenderCamera`] takes OpenCV intrinsics and handles
//! this **inside**: the matrix used in the formula is that of
//! [`PinholeCamera::with_half_pixel_centres`](sixdope_geom::PinholeCamera::with_half_pixel_centres)
//! of the view, so the sample of pixel `(x, y)` lies exactly on its OpenCV centre. Callers never
//! shift intrinsics themselves.
//!
//! # Precision
//! [`CpuBackend`] is `f64` throughout and is the reference. [`CpuBackendF32`] (or
//! [`CpuBackendWith`] with [`Precision::F32`]) runs the same rasterizer with `f32` per-pixel
//! kernels, eight pixels per AVX vector, in tile-local coordinates (see the `raster32` module);
//! projection, binning, sorting and the chain rule to the parameters stay `f64`. Its outputs
//! match the brute-force `f64` renderer within 1e-5 (colour, alpha, normal) and 5e-5 relative
//! (depths, which near grazing incidence carry `f32` rounding amplified by the angle), and its
//! gradients match the `f64` ones to better than 1e-2 relative (typically 1e-4).
//!
//! In the `f64` kernels, the camera gradient is a sum over every pixel-splat pair (millions of
//! terms) and the tests compare it with central finite differences; `f32` accumulation made those
//! checks noisy, and the per-pair math (`(h_u x h_v).xy / (h_u x h_v).z` at `p_x` of a few
//! hundred pixels) cancels badly in `f32`.
//!
//! # Performance
//! Work is proportional to the number of composited splat-pixel pairs: per tile, splats are
//! visited in depth order and each only over the pixels of its exact cut-off span (the chord of
//! the `alpha = 1/255` conic and of the 2D filter circle on every row, computed once per splat
//! and render, four rows at a time, and shared by every tile the splat reaches), so almost every visit composites ([`CpuSaved::work`] counts them: the 20k-splat
//! benchmark object has 1.13 M candidate visits and 0.89 M composited pairs, about 48 splats per
//! covered pixel; the 100k-splat 640x480 scene 16.0 M and 13.9 M). The inner loops run a row's
//! pixels in SIMD lanes of the safe crate `wide` (AVX2 + FMA in the workspace's x86-64-v3
//! build): four `f64` lanes in [`CpuBackend`], eight `f32` lanes in [`CpuBackendF32`], branch-free
//! within a chunk: lanes that do not composite are masked (forward) or neutralised to zero
//! weight and gradient (backward). Each kernel's `exp` uses only multiplications, additions and
//! bit operations, so its forward and backward passes agree bit for bit on every cut-off
//! decision. `benches/raster.rs` (criterion) and `examples/raster_timing.rs` (wall and CPU time
//! per iteration, work counts) time the two reference scenes with both kernels.
//!
//! Measured on the 2-core development machine with nothing else running (criterion,
//! `cargo bench -p sixdope-splat --bench raster -- forward_backward`, wall time of forward +
//! backward on two threads): 20k object crop 33.5 ms (`f64`) and 27.0 ms (`f32`, forward alone
//! 12.6 ms); 100k scene 320 ms and 226 ms. (Under a load average of 11-13 from other jobs the
//! CPU time per iteration was 110 / 83 ms and 990 / 610 ms.) The `f32` kernels execute about 84
//! instructions per composited pair forward and 150 backward (callgrind, 20k scene: 75 M and
//! 133 M per pass for 0.89 M pairs in 267 k eight-lane chunks). Of the backward's roughly 340
//! instructions per chunk, about 150 are arithmetic; most of the rest move its 18 per-splat
//! gradient sums and temporaries between the 16 AVX2 registers and the stack. The forward loses
//! to lane waste (the object's row spans average 4.7 px, so only 3.3 of 8 lanes composite per
//! chunk), per-row and per-entry set-up and the loads and stores of the per-pixel state. The
//! goals (10 ms and 150 ms wall on two cores) need about 2.7x (20k) and 1.5x (100k) more
//! throughput than this; a GPU backend behind the same [`Backend`] trait is the way there.

pub mod adam;
pub mod backend;
pub mod camera;
pub mod density;
mod footprint;
pub mod light;
pub mod model;
mod project;
mod raster;
mod raster32;
pub mod regularize;

pub use adam::{Adam, AdamConfig, LearningRates, SplatAdam};
pub use backend::{
    Backend, CpuBackend, CpuBackendF32, CpuBackendWith, CpuSaved, Gradients, OutputGrads,
    Precision, RenderOutput, Rendered,
};
pub use camera::{RenderCamera, Roi};
pub use light::CameraLight;
pub use model::{SplatGrads, SplatModel};

/// Tile edge in pixels (tiles are `TILE x TILE`).
pub const TILE: usize = 16;
/// Splats whose centre is closer than this to the camera plane (metres, `mu_c.z`) are culled.
pub const NEAR_PLANE: f64 = 0.01;
/// Largest per-splat alpha.
pub const MAX_ALPHA: f64 = 0.99;
/// Splat-pixel pairs with alpha below this are skipped.
pub const MIN_ALPHA: f64 = 1.0 / 255.0;
/// Compositing stops before the splat that would take the transmittance below this.
pub const MIN_TRANSMITTANCE: f64 = 1e-4;
/// Degree-0 spherical-harmonic constant: colour = `max(0, 0.5 + SH_C0 * f_dc)`.
pub const SH_C0: f64 = 0.282_094_79;
/// Degree-1 spherical-harmonic constant (`sqrt(3 / (4 pi))`): the degree-1 terms of a channel
/// are `SH_C1 * (-d_y f_1 + d_z f_2 - d_x f_3)` for the unit viewing direction `d`, as in 3DGS.
pub const SH_C1: f64 = 0.488_602_511_902_919_9;

/// Errors of the rasterizer and its helpers: always bad input, never an internal failure.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SplatError {
    /// The model's arrays disagree in length or hold non-finite / degenerate values.
    #[error("invalid splat model: {0}")]
    BadModel(String),
    /// The camera (pose, intrinsics or region of interest) cannot be used.
    #[error("invalid camera: {0}")]
    BadCamera(String),
    /// Per-pixel gradients whose size does not match the render, or non-finite values.
    #[error("invalid output gradients: {0}")]
    BadGradients(String),
    /// A parameter of an optimizer or density-control call is out of range.
    #[error("invalid parameter: {0}")]
    BadParameter(String),
}
