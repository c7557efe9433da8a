//! Truncated signed distance fusion of depth maps into a voxel grid in the object frame, and mesh
//! extraction by [`crate::marching_cubes`]: how sixdope turns depth (rendered from the object
//! field at the keyframe viewpoints, or measured) into `OUT/mesh.ply`.
//!
//! - The grid samples the box `[bounds_min, bounds_max]` (object frame, metres) at
//!   `bounds_min + voxel_m * (i, j, k)`.
//! - [`TsdfVolume::integrate`] is projective fusion (KinectFusion / Open3D style): each sample is
//!   moved into the camera, projected, and compared with the depth there (bilinear when the four
//!   neighbouring pixels are valid and continuous, else the nearest pixel). The signed distance
//!   along the pixel ray, `sdf = (depth - z) * |ray|`, is positive in front of the surface. Samples
//!   with `sdf < -truncation` (hidden behind the surface) are left alone; all others get
//!   `min(sdf / truncation, 1)` folded into a weighted running average, so free space in front of
//!   the surface is carved to `+1`. The weight of an observation is the pixel's `|cos|` of the
//!   angle between its ray and the surface normal estimated from the depth map (projective
//!   distances are worst at grazing angles; at least 0.05), falling linearly to 0 from the
//!   surface to `-truncation` behind it (the object may be thinner than that). Colours are
//!   averaged with the same weights, only within the truncation band.
//! - Pixels with depth `0`, `NaN`, infinite or negative are no measurement. With a mask, only
//!   pixels inside it measure the surface; pixels outside it carve free space (see
//!   [`TsdfVolume::with_mask_carving`]).
//! - [`TsdfVolume::extract_mesh`] runs marching cubes on the zero level set, using only cells whose
//!   eight corners were observed, and skipping the fake crossings between two truncated values
//!   (`+1` next to `-1` across a depth discontinuity). Faces point outward (towards free space);
//!   vertex colours come from the colour volume when colour was fused.

use rayon::prelude::*;
use sixdope_geom::{Image, ObjectInCamera, PinholeCamera, TriMesh, Vec3};

use crate::marching_cubes::{ScalarGrid, marching_cubes};
use crate::{EvalError, Silhouette};

/// The value [`TsdfVolume::extract_closed_mesh`] gives unobserved samples: inside, but short of
/// the truncated `-1` so that a crossing from carved free space (`+1`) to it is a surface, not
/// one of the skipped depth-edge discontinuities.
const UNOBSERVED_INSIDE: f32 = -0.5;

/// The weight [`TsdfVolume::carve_unobserved`] gives the samples it carves: next to nothing, so
/// that a depth map fused afterwards overrides the carving at once.
const CARVED_WEIGHT: f32 = 1e-3;

/// A TSDF voxel volume with optional colour, in the object frame (metres).
///
/// Typical object settings: the object's bounding box grown by 1-2 cm, 2 mm voxels, a truncation
/// of 3-4 voxels (more for noisy sensor depth). Memory: 8 bytes per sample, 24 once colour is
/// fused.
///
/// ```
/// use sixdope_eval::TsdfVolume;
/// use sixdope_geom::{Image, ObjectInCamera, PinholeCamera, Vec3};
///
/// // A wall 0.5 m in front of the camera, object frame = camera frame.
/// let cam = PinholeCamera::new(300.0, 300.0, 79.5, 59.5, 160, 120)?;
/// let mut vol = TsdfVolume::new(Vec3::new(-0.05, -0.05, 0.4), Vec3::new(0.05, 0.05, 0.6), 0.005, 0.02)?;
/// let depth = Image::filled(160, 120, 0.5f32);
/// let rgb = Image::filled(160, 120, [200u8, 100, 50]);
/// vol.integrate(&depth, Some(&rgb), None, &cam, &ObjectInCamera::identity())?;
/// let mesh = vol.extract_mesh();
/// assert!(mesh.vertices.iter().all(|p| (p.z - 0.5).abs() < 1e-4));
/// assert!(mesh.vertex_colors.iter().all(|c| *c == [200, 100, 50]));
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Debug, Clone)]
pub struct TsdfVolume {
    origin: Vec3,
    voxel_m: f64,
    truncation_m: f64,
    dims: [usize; 3],
    /// Normalised TSDF in `[-1, 1]`, `NaN` until observed.
    tsdf: Vec<f32>,
    /// Fusion weight (frames that updated the sample).
    weight: Vec<f32>,
    /// Average RGB (0-255), `NaN` until coloured; empty until a frame brings colour.
    color: Vec<[f32; 3]>,
    /// Colour weight; empty like `color`.
    color_weight: Vec<f32>,
    /// Whether pixels outside a given mask carve free space (see [`TsdfVolume::with_mask_carving`]).
    carve_outside_mask: bool,
}

impl TsdfVolume {
    /// The largest number of samples [`TsdfVolume::new`] accepts (256^3, about 400 MB with
    /// colour): beyond it the voxel size is surely wrong for an object.
    pub const MAX_VOXELS: usize = 1 << 24;

    /// An empty (all unobserved) volume over `[bounds_min, bounds_max]` in the object frame, with
    /// samples `voxel_m` apart and the TSDF truncated at `truncation_m` (metres).
    ///
    /// Fails on non-finite or empty bounds, a non-positive voxel, a truncation below one voxel
    /// (the surface would fall between observed samples), or more than [`Self::MAX_VOXELS`]
    /// samples.
    pub fn new(
        bounds_min: Vec3,
        bounds_max: Vec3,
        voxel_m: f64,
        truncation_m: f64,
    ) -> Result<Self, EvalError> {
        if !bounds_min
            .iter()
            .chain(bounds_max.iter())
            .all(|v| v.is_finite())
            || (0..3).any(|k| bounds_max[k] <= bounds_min[k])
        {
            return Err(EvalError::Invalid(format!(
                "TSDF volume: bounds must be finite with max > min, got min {:?} max {:?}",
                bounds_min.as_slice(),
                bounds_max.as_slice()
            )));
        }
        if !(voxel_m.is_finite() && voxel_m > 0.0) {
            return Err(EvalError::Invalid(format!(
                "TSDF volume: voxel size must be positive, got {voxel_m} m"
            )));
        }
        if !(truncation_m.is_finite() && truncation_m >= voxel_m) {
            return Err(EvalError::Invalid(format!(
                "TSDF volume: truncation {truncation_m} m must be at least one voxel ({voxel_m} m)"
            )));
        }
        let ext = bounds_max - bounds_min;
        let mut dims = [0usize; 3];
        let mut total: f64 = 1.0;
        for k in 0..3 {
            let n = (ext[k] / voxel_m).ceil() + 1.0;
            total *= n;
            dims[k] = n as usize;
        }
        if total > Self::MAX_VOXELS as f64 {
            return Err(EvalError::Invalid(format!(
                "TSDF volume: {:.0} samples ({:.3} x {:.3} x {:.3} m at {} m voxels) exceed the cap \
                 of {}; use larger voxels or tighter bounds",
                total,
                ext.x,
                ext.y,
                ext.z,
                voxel_m,
                Self::MAX_VOXELS
            )));
        }
        let n = dims.iter().product();
        Ok(Self {
            origin: bounds_min,
            voxel_m,
            truncation_m,
            dims,
            tsdf: vec![f32::NAN; n],
            weight: vec![0.0; n],
            color: Vec::new(),
            color_weight: Vec::new(),
            carve_outside_mask: true,
        })
    }

    /// Sets what a mask's outside means (on by default). On: a pixel outside the mask says there
    /// is no object along its ray, so the samples that project there are free space (`+1`,
    /// weight 1) unless the pixel has a depth in front of them (then they are hidden and left
    /// alone). This closes the surface at silhouettes where nothing behind the object gave depth
    /// (rendered depth with an alpha mask, sensor dropouts). Off: pixels outside the mask are
    /// ignored, as for a mask that may miss parts of the object.
    pub fn with_mask_carving(mut self, on: bool) -> Self {
        self.carve_outside_mask = on;
        self
    }

    /// Samples along x, y, z.
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }

    /// Object-frame position of sample `(0, 0, 0)` (= `bounds_min`), metres.
    pub fn origin(&self) -> Vec3 {
        self.origin
    }

    /// Distance between samples, metres.
    pub fn voxel_m(&self) -> f64 {
        self.voxel_m
    }

    /// Truncation distance, metres.
    pub fn truncation_m(&self) -> f64 {
        self.truncation_m
    }

    /// Number of samples observed at least once.
    pub fn observed_voxels(&self) -> usize {
        self.weight.par_iter().filter(|&&w| w > 0.0).count()
    }

    /// Normalised TSDF (`sdf / truncation` in `[-1, 1]`) and weight of sample `(i, j, k)`;
    /// `None` outside the grid or when unobserved.
    pub fn sample(&self, i: usize, j: usize, k: usize) -> Option<(f32, f32)> {
        let [nx, ny, nz] = self.dims;
        if i >= nx || j >= ny || k >= nz {
            return None;
        }
        let idx = i + nx * (j + ny * k);
        (self.weight[idx] > 0.0).then(|| (self.tsdf[idx], self.weight[idx]))
    }

    /// Fuses one depth map (metres along the optical axis), optionally with its colour and an
    /// object mask, seen by `camera` with the object at `t_cam_obj`. Returns how many samples it
    /// updated (0 for a frame without usable depth, which then leaves the volume as it was).
    ///
    /// Fails when an image size differs from the camera's or the pose is not finite.
    pub fn integrate(
        &mut self,
        depth: &Image<f32>,
        rgb: Option<&Image<[u8; 3]>>,
        mask: Option<&Image<bool>>,
        camera: &PinholeCamera,
        t_cam_obj: &ObjectInCamera,
    ) -> Result<usize, EvalError> {
        let size = (camera.width, camera.height);
        let check = |what: &str, s: (usize, usize)| {
            if s == size {
                Ok(())
            } else {
                Err(EvalError::Invalid(format!(
                    "TSDF integrate: {what} is {}x{} but the camera is {}x{}",
                    s.0, s.1, size.0, size.1
                )))
            }
        };
        check("depth", depth.size())?;
        if let Some(c) = rgb {
            check("colour image", c.size())?;
        }
        if let Some(m) = mask {
            check("mask", m.size())?;
        }
        let (rot, trans) = pose_parts(t_cam_obj, "TSDF integrate")?;
        if rgb.is_some() && self.color.is_empty() {
            let n = self.tsdf.len();
            self.color = vec![[f32::NAN; 3]; n];
            self.color_weight = vec![0.0; n];
        }
        let frame = FrameView {
            depth,
            rgb,
            mask,
            camera,
            incidence: incidence_weights(depth, mask, camera, self.truncation_m),
            surface: surface_depth(depth, mask),
            rot,
            trans,
            trunc: self.truncation_m,
            carve_outside_mask: self.carve_outside_mask,
        };
        let [nx, ny, _] = self.dims;
        let slice = nx * ny;
        let (origin, voxel) = (self.origin, self.voxel_m);
        // Empty colour buffers (no colour fused yet) give no chunks, so every slab gets `None`.
        let mut color_iter = self
            .color
            .chunks_mut(slice)
            .zip(self.color_weight.chunks_mut(slice));
        let slabs: Vec<Slab<'_>> = self
            .tsdf
            .chunks_mut(slice)
            .zip(self.weight.chunks_mut(slice))
            .enumerate()
            .map(|(z, (tsdf, weight))| Slab {
                z,
                tsdf,
                weight,
                color: color_iter.next(),
            })
            .collect();
        let updated = slabs
            .into_par_iter()
            .map(|slab| frame.integrate_slab(slab, origin, voxel, nx, ny))
            .sum();
        Ok(updated)
    }

    /// Carves by a measured silhouette ([`Silhouette`]): every sample that no fusion observed
    /// so far, that projects into the silhouette's image more than `margin_px` (reduced) pixels
    /// from every object pixel (Chebyshev), and that lies in front of the depth measured at its
    /// pixel (or the pixel has none), becomes free space (`+1`, a token weight). Only unobserved
    /// samples change, so the fused surface stays exactly as it was: this only tells
    /// [`Self::extract_closed_mesh`] where the object is *not* on the sides no depth saw (its
    /// visual hull), instead of counting all of them as inside. Call it after the depth maps.
    /// Whatever is in front of the object at a pixel (a hand, a gripper) has depth in front of
    /// the samples behind it, which are then left alone. Returns how many samples it carved.
    ///
    /// Fails when the pose is not finite.
    pub fn carve_unobserved(
        &mut self,
        silhouette: &Silhouette,
        margin_px: usize,
        t_cam_obj: &ObjectInCamera,
    ) -> Result<usize, EvalError> {
        let (rot, trans) = pose_parts(t_cam_obj, "TSDF carve")?;
        let camera = silhouette.camera();
        let w = camera.width;
        let near_object = silhouette.dilated_object(margin_px);
        let [nx, ny, _] = self.dims;
        let (origin, voxel) = (self.origin, self.voxel_m);
        let carved = self
            .tsdf
            .par_chunks_mut(nx * ny)
            .zip(self.weight.par_chunks_mut(nx * ny))
            .enumerate()
            .map(|(z, (tsdf, weight))| {
                let mut n = 0;
                for (i, (t, wt)) in tsdf.iter_mut().zip(weight.iter_mut()).enumerate() {
                    if !t.is_nan() {
                        continue;
                    }
                    let (x, y) = (i % nx, i / nx);
                    let p =
                        rot * (origin + voxel * Vec3::new(x as f64, y as f64, z as f64)) + trans;
                    if p.z <= 1e-6 {
                        continue;
                    }
                    let Some((xn, yn)) = nearest_pixel(
                        camera,
                        camera.fx * p.x / p.z + camera.cx,
                        camera.fy * p.y / p.z + camera.cy,
                    ) else {
                        continue;
                    };
                    let px = xn + w * yn;
                    if near_object[px] || silhouette.depth_m(px).is_some_and(|d| d <= p.z) {
                        continue;
                    }
                    *t = 1.0;
                    *wt = CARVED_WEIGHT;
                    n += 1;
                }
                n
            })
            .sum();
        Ok(carved)
    }

    /// The zero level set as an indexed, outward-oriented mesh in the object frame (metres), with
    /// vertex colours when colour was fused (black where neither sample of a vertex's grid edge
    /// got colour); empty when nothing was observed. Write it with `sixdope_io::mesh::write_ply`.
    pub fn extract_mesh(&self) -> TriMesh {
        self.polygonise(&self.tsdf, Some(0.999))
    }

    /// Marching cubes over `values` (one per sample, on this volume's grid) with this volume's
    /// colours.
    fn polygonise(&self, values: &[f32], discontinuity_abs: Option<f32>) -> TriMesh {
        let grid = ScalarGrid {
            dims: self.dims,
            origin: self.origin,
            spacing: self.voxel_m,
            values,
            colors: (!self.color.is_empty()).then_some(&self.color[..]),
            discontinuity_abs,
        };
        // The buffers match the dims by construction, so this cannot fail.
        marching_cubes(&grid).unwrap_or_default()
    }

    /// Like [`Self::extract_mesh`], but a closed surface: unobserved samples count as inside
    /// the object (every view that saw them saw something in front of them, or none saw them
    /// at all), the grid's outer faces as outside (so a surface that reaches them is capped
    /// there), and every sign change is a surface (no depth-edge discontinuities are skipped:
    /// closed, a truncated `-1` next to carved `+1` is the object's boundary). The observed surface
    /// comes out as before; where no view measured surface, the mesh closes along the boundary
    /// of the carved free space (the visual hull of the views), so a part of the object no
    /// view faced is bridged instead of left open. Fill at least the views' silhouettes for
    /// this to be tight (carving outside masks, [`Self::with_mask_carving`], or by measured
    /// silhouettes where no depth saw the object, [`Self::carve_unobserved`]). Free space that
    /// the outside cannot reach (a bubble inside the object, carved by a ray through a gap of
    /// the fused surface) counts as inside too, so the mesh has no closed shells within it.
    pub fn extract_closed_mesh(&self) -> TriMesh {
        let values: Vec<f32> = self
            .tsdf
            .par_iter()
            .enumerate()
            .map(|(i, &v)| {
                if on_outer_face(i, self.dims) {
                    // Also where observed inside: the surface closes at the grid's faces.
                    1.0
                } else if v.is_nan() {
                    UNOBSERVED_INSIDE
                } else {
                    v
                }
            })
            .collect();
        let values = fill_enclosed(values, self.dims);
        // Closed, every sign change is a surface: a truncated `-1` next to carved `+1` is the
        // object's boundary where a view's depth ended and another's silhouette began.
        self.polygonise(&values, None)
    }
}

/// Rotation and translation of `T_cam_obj`; `what` names the caller in the error for a pose
/// that is not finite.
fn pose_parts(
    t_cam_obj: &ObjectInCamera,
    what: &str,
) -> Result<(sixdope_geom::Mat3, Vec3), EvalError> {
    let m = t_cam_obj.to_matrix();
    if !m.iter().all(|v| v.is_finite()) {
        return Err(EvalError::Invalid(format!(
            "{what}: non-finite object-in-camera pose"
        )));
    }
    Ok((
        m.fixed_view::<3, 3>(0, 0).into_owned(),
        m.fixed_view::<3, 1>(0, 3).into_owned(),
    ))
}

/// The pixel of `camera`'s image nearest to continuous coordinates `(u, v)`, when inside it.
fn nearest_pixel(camera: &PinholeCamera, u: f64, v: f64) -> Option<(usize, usize)> {
    let (w, h) = (camera.width as f64, camera.height as f64);
    let (xr, yr) = (u.round(), v.round());
    (xr >= 0.0 && yr >= 0.0 && xr < w && yr < h).then_some((xr as usize, yr as usize))
}

/// Whether sample `i` (x fastest) of a grid of `dims` lies on one of its six outer faces.
fn on_outer_face(i: usize, dims: [usize; 3]) -> bool {
    let [nx, ny, nz] = dims;
    let (x, y, z) = (i % nx, (i / nx) % ny, i / (nx * ny));
    x == 0 || y == 0 || z == 0 || x + 1 == nx || y + 1 == ny || z + 1 == nz
}

/// `values` (on a grid of `dims`, x fastest) with every pocket of free space (`> 0`) that is
/// not connected to the grid's outer faces through free space (6-neighbours) set to
/// [`UNOBSERVED_INSIDE`]: a bubble inside the object is a view's mistake (a ray through a gap in
/// the rendered surface), not a cavity anything could have seen from outside. Without this,
/// each bubble becomes a small closed surface inside the mesh: on mustard0 (`--watertight`)
/// filling them took the Chamfer accuracy from 0.509 to 0.486 cm and the Chamfer distance after
/// ICP from 0.318 to 0.303 cm (one run each).
fn fill_enclosed(mut values: Vec<f32>, dims: [usize; 3]) -> Vec<f32> {
    let [nx, ny, nz] = dims;
    let mut outside = vec![false; values.len()];
    let mut stack: Vec<usize> = Vec::new();
    for (i, v) in values.iter().enumerate() {
        if *v > 0.0 && on_outer_face(i, dims) {
            outside[i] = true;
            stack.push(i);
        }
    }
    while let Some(i) = stack.pop() {
        let (x, y, z) = (i % nx, (i / nx) % ny, i / (nx * ny));
        let mut visit = |j: usize| {
            if !outside[j] && values[j] > 0.0 {
                outside[j] = true;
                stack.push(j);
            }
        };
        if x > 0 {
            visit(i - 1);
        }
        if x + 1 < nx {
            visit(i + 1);
        }
        if y > 0 {
            visit(i - nx);
        }
        if y + 1 < ny {
            visit(i + nx);
        }
        if z > 0 {
            visit(i - nx * ny);
        }
        if z + 1 < nz {
            visit(i + nx * ny);
        }
    }
    for (v, o) in values.iter_mut().zip(&outside) {
        if *v > 0.0 && !o {
            *v = UNOBSERVED_INSIDE;
        }
    }
    values
}

/// The depth map with `NaN` wherever a pixel does not measure the surface (no valid depth, or
/// outside the mask).
fn surface_depth(depth: &Image<f32>, mask: Option<&Image<bool>>) -> Vec<f32> {
    let d = depth.as_slice();
    (0..d.len())
        .into_par_iter()
        .map(|i| {
            let v = d[i];
            let inside = mask.is_none_or(|m| m.as_slice()[i]);
            if v.is_finite() && v > 0.0 && inside {
                v
            } else {
                f32::NAN
            }
        })
        .collect()
}

/// The smallest per-pixel weight: pixels seen edge-on, or without neighbours to tell.
const MIN_INCIDENCE: f32 = 0.05;

/// Per-pixel weight `|cos|` of the angle between the pixel ray and the surface normal estimated
/// from the depth map (central differences of back-projected neighbours that are usable and within
/// a quarter truncation in depth), at least [`MIN_INCIDENCE`]. Projective distances are most
/// wrong where the surface is seen at a grazing angle, so those pixels count least.
fn incidence_weights(
    depth: &Image<f32>,
    mask: Option<&Image<bool>>,
    camera: &PinholeCamera,
    trunc: f64,
) -> Vec<f32> {
    let (w, h) = (camera.width, camera.height);
    let d = depth.as_slice();
    let ok = |x: usize, y: usize| {
        let v = d[x + w * y];
        v.is_finite() && v > 0.0 && mask.is_none_or(|m| m.as_slice()[x + w * y])
    };
    let point = |x: usize, y: usize| camera.unproject(x as f64, y as f64, d[x + w * y] as f64);
    (0..w * h)
        .into_par_iter()
        .map(|i| {
            let (x, y) = (i % w, i / w);
            if !ok(x, y) {
                return 0.0;
            }
            let p = point(x, y);
            let near = |xn: usize, yn: usize| {
                (ok(xn, yn) && (d[xn + w * yn] as f64 - p.z).abs() < 0.25 * trunc)
                    .then(|| point(xn, yn))
            };
            let diff = |a: Option<Vec3>, b: Option<Vec3>| match (a, b) {
                (Some(a), Some(b)) => Some(b - a),
                (Some(a), None) => Some(p - a),
                (None, Some(b)) => Some(b - p),
                (None, None) => None,
            };
            let left = (x > 0).then(|| near(x - 1, y)).flatten();
            let right = (x + 1 < w).then(|| near(x + 1, y)).flatten();
            let up = (y > 0).then(|| near(x, y - 1)).flatten();
            let down = (y + 1 < h).then(|| near(x, y + 1)).flatten();
            let (Some(dx), Some(dy)) = (diff(left, right), diff(up, down)) else {
                return MIN_INCIDENCE;
            };
            let n = dx.cross(&dy);
            let c = (n.dot(&p).abs() / (n.norm() * p.norm()).max(1e-30)) as f32;
            c.max(MIN_INCIDENCE)
        })
        .collect()
}

/// One z-slice of the volume's buffers.
struct Slab<'a> {
    z: usize,
    tsdf: &'a mut [f32],
    weight: &'a mut [f32],
    color: Option<(&'a mut [[f32; 3]], &'a mut [f32])>,
}

/// One frame's inputs, shared by the slices.
struct FrameView<'a> {
    depth: &'a Image<f32>,
    rgb: Option<&'a Image<[u8; 3]>>,
    mask: Option<&'a Image<bool>>,
    camera: &'a PinholeCamera,
    /// Per-pixel observation weight from the viewing angle (see [`incidence_weights`]).
    incidence: Vec<f32>,
    /// Depth where it measures the object surface (valid, inside the mask), else `NaN`.
    surface: Vec<f32>,
    rot: sixdope_geom::Mat3,
    trans: Vec3,
    trunc: f64,
    carve_outside_mask: bool,
}

impl FrameView<'_> {
    fn usable(&self, x: usize, y: usize) -> Option<f64> {
        let d = self.surface[x + self.camera.width * y];
        (!d.is_nan()).then_some(d as f64)
    }

    /// Depth at continuous pixel `(u, v)`: bilinear over the four neighbours when they are all
    /// usable and within a quarter truncation of each other, else `dn`, the nearest pixel's.
    fn depth_at(&self, u: f64, v: f64, dn: f64) -> f64 {
        let (w, h) = (self.camera.width as f64, self.camera.height as f64);
        let (x0, y0) = (u.floor(), v.floor());
        if x0 >= 0.0 && y0 >= 0.0 && x0 + 1.0 < w && y0 + 1.0 < h {
            let (xi, yi) = (x0 as usize, y0 as usize);
            if let (Some(d00), Some(d10), Some(d01), Some(d11)) = (
                self.usable(xi, yi),
                self.usable(xi + 1, yi),
                self.usable(xi, yi + 1),
                self.usable(xi + 1, yi + 1),
            ) {
                let lo = d00.min(d10).min(d01).min(d11);
                let hi = d00.max(d10).max(d01).max(d11);
                if hi - lo < 0.25 * self.trunc {
                    let (fx, fy) = (u - x0, v - y0);
                    let top = d00 + (d10 - d00) * fx;
                    let bot = d01 + (d11 - d01) * fx;
                    return top + (bot - top) * fy;
                }
            }
        }
        dn
    }

    fn integrate_slab(
        &self,
        slab: Slab<'_>,
        origin: Vec3,
        voxel: f64,
        nx: usize,
        ny: usize,
    ) -> usize {
        let Slab {
            z,
            tsdf,
            weight,
            mut color,
        } = slab;
        let cam = self.camera;
        let step = self.rot.column(0) * voxel;
        let mut updated = 0;
        for y in 0..ny {
            let p0 = origin + voxel * Vec3::new(0.0, y as f64, z as f64);
            let mut pc = self.rot * p0 + self.trans;
            for x in 0..nx {
                let i = x + nx * y;
                let p = pc;
                pc += step;
                if p.z <= 1e-6 {
                    continue;
                }
                let (rx, ry) = (p.x / p.z, p.y / p.z);
                let (u, v) = (cam.fx * rx + cam.cx, cam.fy * ry + cam.cy);
                let Some((xn, yn)) = nearest_pixel(cam, u, v) else {
                    continue;
                };
                let ray_len = (1.0 + rx * rx + ry * ry).sqrt();
                if let Some(m) = self.mask
                    && !m.as_slice()[xn + cam.width * yn]
                {
                    // Not the object along this ray: free space, unless hidden behind
                    // whatever the depth saw there.
                    if !self.carve_outside_mask {
                        continue;
                    }
                    let d = self.depth.as_slice()[xn + cam.width * yn] as f64;
                    if d.is_finite() && d > 0.0 && d <= p.z {
                        continue;
                    }
                    let w = weight[i];
                    tsdf[i] = if w > 0.0 {
                        (tsdf[i] * w + 1.0) / (w + 1.0)
                    } else {
                        1.0
                    };
                    weight[i] = w + 1.0;
                    updated += 1;
                    continue;
                }
                let Some(dn) = self.usable(xn, yn) else {
                    continue;
                };
                // Far from the surface the nearest pixel decides (bilinear differs from it by
                // less than a quarter truncation); near it, interpolate.
                let sdf_near = (dn - p.z) * ray_len;
                let sdf = if sdf_near > 1.5 * self.trunc {
                    sdf_near
                } else if sdf_near < -1.5 * self.trunc {
                    continue;
                } else {
                    (self.depth_at(u, v, dn) - p.z) * ray_len
                };
                if sdf < -self.trunc {
                    continue;
                }
                // Behind the surface the measurement says less (the object may be thinner than
                // the distance): the weight falls linearly to 0 at -truncation.
                let behind = if sdf < 0.0 {
                    1.0 + sdf / self.trunc
                } else {
                    1.0
                };
                let wo = (self.incidence[xn + cam.width * yn] as f64 * behind) as f32;
                if wo <= 0.0 {
                    continue;
                }
                let val = (sdf / self.trunc).min(1.0) as f32;
                let w = weight[i];
                tsdf[i] = if w > 0.0 {
                    (tsdf[i] * w + val * wo) / (w + wo)
                } else {
                    val
                };
                weight[i] = w + wo;
                updated += 1;
                if let (Some((col, cw)), Some(rgb)) = (color.as_mut(), self.rgb)
                    && sdf < self.trunc
                {
                    let c = rgb.as_slice()[xn + cam.width * yn];
                    let w = cw[i];
                    let cur = &mut col[i];
                    for k in 0..3 {
                        let ck = c[k] as f32;
                        cur[k] = if w > 0.0 {
                            (cur[k] * w + ck * wo) / (w + wo)
                        } else {
                            ck
                        };
                    }
                    cw[i] = w + wo;
                }
            }
        }
        updated
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::chamfer_cm;
    use crate::marching_cubes::{edge_report, signed_volume};
    use sixdope_geom::{Mat3, Se3};

    /// The camera at `eye` (object frame) looking at the object origin.
    fn look_at(eye: Vec3) -> ObjectInCamera {
        let z = (-eye).normalize();
        let hint = if z.z.abs() < 0.9 {
            Vec3::z()
        } else {
            Vec3::x()
        };
        let x = z.cross(&hint).normalize();
        let y = z.cross(&x);
        let r_obj_cam = Mat3::from_columns(&[x, y, z]);
        ObjectInCamera::from_se3(Se3::new(r_obj_cam, eye).inverse())
    }

    /// The 12 icosahedron vertex directions, scaled to `dist`.
    fn icosahedron_views(dist: f64) -> Vec<Vec3> {
        let phi = (1.0 + 5f64.sqrt()) / 2.0;
        let mut v = Vec::new();
        for a in [-1.0, 1.0] {
            for b in [-phi, phi] {
                v.push(Vec3::new(0.0, a, b));
                v.push(Vec3::new(a, b, 0.0));
                v.push(Vec3::new(b, 0.0, a));
            }
        }
        v.into_iter().map(|d| d.normalize() * dist).collect()
    }

    /// Ray-casts `hit(origin, dir) -> (ray parameter, colour)` (object frame, `dir` with unit
    /// camera z) into a depth map (metres, 0 = miss) and a colour image.
    fn render(
        cam: &PinholeCamera,
        t_cam_obj: &ObjectInCamera,
        hit: &dyn Fn(Vec3, Vec3) -> Option<(f64, [u8; 3])>,
    ) -> (Image<f32>, Image<[u8; 3]>) {
        let t_obj_cam = t_cam_obj.inverse();
        let o = t_obj_cam.translation();
        let mut depth = Image::filled(cam.width, cam.height, 0.0f32);
        let mut rgb = Image::filled(cam.width, cam.height, [0u8; 3]);
        for y in 0..cam.height {
            for x in 0..cam.width {
                let d = t_obj_cam.transform_vector(&cam.ray(x as f64, y as f64));
                if let Some((s, c)) = hit(o, d) {
                    *depth.get_mut(x, y).unwrap() = s as f32;
                    *rgb.get_mut(x, y).unwrap() = c;
                }
            }
        }
        (depth, rgb)
    }

    const RED: [u8; 3] = [220, 40, 30];
    const BLUE: [u8; 3] = [20, 50, 210];

    /// A sphere of radius `r` at the origin, red for z > 0 and blue below.
    fn sphere_hit(r: f64) -> impl Fn(Vec3, Vec3) -> Option<(f64, [u8; 3])> {
        move |o: Vec3, d: Vec3| {
            let (a, b, c) = (d.dot(&d), 2.0 * o.dot(&d), o.dot(&o) - r * r);
            let disc = b * b - 4.0 * a * c;
            if disc < 0.0 {
                return None;
            }
            let s = (-b - disc.sqrt()) / (2.0 * a);
            let p = o + s * d;
            (s > 0.0).then_some((s, if p.z > 0.0 { RED } else { BLUE }))
        }
    }

    /// An axis-aligned box of half extents `h` at the origin (slab test), grey.
    fn box_hit(h: Vec3) -> impl Fn(Vec3, Vec3) -> Option<(f64, [u8; 3])> {
        move |o: Vec3, d: Vec3| {
            let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
            for k in 0..3 {
                let (a, b) = ((-h[k] - o[k]) / d[k], (h[k] - o[k]) / d[k]);
                t0 = t0.max(a.min(b));
                t1 = t1.min(a.max(b));
            }
            (t1 >= t0 && t0 > 0.0).then_some((t0, [128, 128, 128]))
        }
    }

    fn camera() -> PinholeCamera {
        PinholeCamera::new(500.0, 500.0, 159.5, 119.5, 320, 240).unwrap()
    }

    /// Fuses the 12 icosahedron views at 0.3 m of `hit` into a volume over `[-half, half]^3`.
    fn fuse(
        hit: &dyn Fn(Vec3, Vec3) -> Option<(f64, [u8; 3])>,
        half: f64,
        voxel: f64,
        spoil: &dyn Fn(&mut Image<f32>),
        with_mask: bool,
    ) -> TsdfVolume {
        let cam = camera();
        let mut vol =
            TsdfVolume::new(Vec3::repeat(-half), Vec3::repeat(half), voxel, 4.0 * voxel).unwrap();
        for eye in icosahedron_views(0.3) {
            let t = look_at(eye);
            let (mut depth, rgb) = render(&cam, &t, hit);
            // The mask of a rendering: where the object was hit.
            let mask = depth.map(|&d| d > 0.0);
            spoil(&mut depth);
            let mask = with_mask.then_some(&mask);
            let n = vol.integrate(&depth, Some(&rgb), mask, &cam, &t).unwrap();
            assert!(n > 0);
        }
        vol
    }

    #[test]
    fn sphere_from_twelve_views() {
        let r = 0.05;
        let vol = fuse(&sphere_hit(r), 0.07, 0.0025, &|_| {}, false);
        let t0 = std::time::Instant::now();
        let m = vol.extract_mesh();
        let t_mc = t0.elapsed();
        m.validate().unwrap();
        let worst = m
            .vertices
            .iter()
            .map(|p| (p.norm() - r).abs())
            .fold(0.0, f64::max);
        let area = m.area() / (4.0 * std::f64::consts::PI * r * r);
        let vol_ratio = signed_volume(&m) / (4.0 / 3.0 * std::f64::consts::PI * r.powi(3));
        let outward = (0..m.faces.len())
            .filter(|&i| {
                let [a, b, c] = m.triangle(i);
                m.face_normal(i).dot(&((a + b + c) / 3.0)) > 0.0
            })
            .count() as f64
            / m.faces.len() as f64;
        let gt = TriMesh::uv_sphere(r, 96, 192);
        let id = ObjectInCamera::identity();
        let cd = chamfer_cm(&gt, &m, &id, &id, false, 30_000, 3).unwrap();
        let topo = edge_report(&m);
        eprintln!(
            "TSDF sphere r=5cm, voxel 2.5mm, 12 views: {} verts {} faces, worst |r - 5cm| {:.3} mm, \
             area ratio {area:.4}, volume ratio {vol_ratio:.4}, outward {:.4}, CD {cd:.4} cm, \
             (boundary, non-manifold, misoriented) edges {topo:?}, extract {t_mc:?}",
            m.vertices.len(),
            m.faces.len(),
            worst * 1e3,
            outward
        );
        assert!(worst < 1e-3, "{worst}");
        assert!((area - 1.0).abs() < 0.03, "{area}");
        assert!((vol_ratio - 1.0).abs() < 0.03, "{vol_ratio}");
        assert!(outward > 0.99, "{outward}");
        assert!(cd < 0.1, "{cd}");
        assert_eq!(topo, (0, 0, 0), "the sphere should come out closed");
        // Colours follow the hemispheres.
        assert_eq!(m.vertex_colors.len(), m.vertices.len());
        let (mut right, mut total) = (0, 0);
        for (p, c) in m.vertices.iter().zip(&m.vertex_colors) {
            if p.z.abs() > 0.003 {
                total += 1;
                let red = c[0] > c[2];
                if red == (p.z > 0.0) {
                    right += 1;
                }
            }
        }
        eprintln!("hemisphere colours right on {right} of {total} vertices");
        assert!(right as f64 > 0.99 * total as f64, "{right}/{total}");
        // What `OUT/mesh.ply` gets: a binary PLY with the colours, read back the same.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("mesh.ply");
        sixdope_io::mesh::write_ply(&path, &m).unwrap();
        let back = sixdope_io::mesh::read_mesh(&path).unwrap();
        assert_eq!(back.faces, m.faces);
        assert_eq!(back.vertex_colors, m.vertex_colors);
        let moved = back
            .vertices
            .iter()
            .zip(&m.vertices)
            .map(|(a, b)| (a - b).norm())
            .fold(0.0, f64::max);
        assert!(moved < 1e-7, "{moved}");
    }

    #[test]
    fn closed_mesh_bridges_the_side_no_view_measured() {
        // A sphere whose depth only the upper views measured; the lower views give only its
        // silhouette (no depth, as the field's silhouettes of the sides no keyframe faced).
        let r = 0.05;
        let cam = camera();
        let hit = sphere_hit(r);
        let mut vol =
            TsdfVolume::new(Vec3::repeat(-0.07), Vec3::repeat(0.07), 0.0025, 0.01).unwrap();
        for eye in icosahedron_views(0.3) {
            let t = look_at(eye);
            let (depth, rgb) = render(&cam, &t, &hit);
            let mask = depth.map(|&d| d > 0.0);
            let depth = if eye.z > 0.0 {
                depth
            } else {
                Image::filled(cam.width, cam.height, 0.0)
            };
            vol.integrate(&depth, Some(&rgb), Some(&mask), &cam, &t)
                .unwrap();
        }
        let gt = TriMesh::uv_sphere(r, 96, 192);
        let id = ObjectInCamera::identity();
        let open = vol.extract_mesh();
        let closed = vol.extract_closed_mesh();
        closed.validate().unwrap();
        let (b_open, b_closed) = (edge_report(&open).0, edge_report(&closed));
        let cd_open = chamfer_cm(&gt, &open, &id, &id, false, 30_000, 3).unwrap();
        let cd_closed = chamfer_cm(&gt, &closed, &id, &id, false, 30_000, 3).unwrap();
        let worst = closed
            .vertices
            .iter()
            .map(|p| (p.norm() - r).abs())
            .fold(0.0, f64::max);
        let vol_ratio = signed_volume(&closed) / (4.0 / 3.0 * std::f64::consts::PI * r.powi(3));
        eprintln!(
            "upper half measured: open mesh {b_open} boundary edges, CD {cd_open:.3} cm; closed \
             mesh (boundary, non-manifold, misoriented) {b_closed:?}, CD {cd_closed:.3} cm, \
             worst |r - 5 cm| {:.2} mm, volume ratio {vol_ratio:.3}",
            worst * 1e3
        );
        assert!(b_open > 100, "the measured half alone is open: {b_open}");
        assert_eq!(b_closed, (0, 0, 0), "the closed mesh has no boundary");
        assert!(cd_closed < 0.5 * cd_open, "{cd_closed} vs {cd_open}");
        // The closure lies on the silhouettes' hull: outside the sphere, within a few voxels.
        assert!(worst < 0.012, "{worst}");
        assert!((0.95..1.25).contains(&vol_ratio), "{vol_ratio}");
        // The measured surface is unchanged: its vertices are where the open mesh had them.
        let measured_same = open
            .vertices
            .iter()
            .filter(|p| p.z > 0.01)
            .all(|p| closed.vertices.iter().any(|q| (p - q).norm() < 1e-9));
        assert!(measured_same);
    }

    #[test]
    fn measured_silhouettes_close_the_unseen_side_and_spare_what_is_hidden() {
        // A sphere whose depth only the upper views measured; the lower views give only their
        // masks, as `Silhouette`s at half resolution.
        let r = 0.05;
        let cam = camera();
        let hit = sphere_hit(r);
        let mut vol =
            TsdfVolume::new(Vec3::repeat(-0.07), Vec3::repeat(0.07), 0.0025, 0.01).unwrap();
        let mut lower = Vec::new();
        for eye in icosahedron_views(0.3) {
            let t = look_at(eye);
            let (depth, rgb) = render(&cam, &t, &hit);
            let mask = depth.map(|&d| d > 0.0);
            if eye.z > 0.0 {
                vol.integrate(&depth, Some(&rgb), Some(&mask), &cam, &t)
                    .unwrap();
            } else {
                let none = Image::filled(cam.width, cam.height, 0.0f32);
                lower.push((Silhouette::from_frame(&mask, &none, &cam, 2).unwrap(), t));
            }
        }
        let before = vol.clone();
        // Something in front of the object everywhere outside its mask (a wall 0.1 m from the
        // camera): nothing behind it may be carved.
        let (s0, t0) = &lower[0];
        let wall = Image::filled(cam.width, cam.height, 0.1f32);
        let (depth0, _) = render(&cam, t0, &hit);
        let hidden = Silhouette::from_frame(&depth0.map(|&d| d > 0.0), &wall, &cam, 2).unwrap();
        assert_eq!(vol.carve_unobserved(&hidden, 1, t0).unwrap(), 0);
        assert!(s0.object_pixels() > 0);
        let mut carved = 0;
        for (s, t) in &lower {
            carved += vol.carve_unobserved(s, 1, t).unwrap();
        }
        assert!(carved > 1000, "{carved}");
        // Observed samples are untouched.
        let [nx, ny, nz] = vol.dims();
        for k in 0..nz {
            for j in 0..ny {
                for i in 0..nx {
                    if let Some(b) = before.sample(i, j, k) {
                        assert_eq!(vol.sample(i, j, k), Some(b));
                    }
                }
            }
        }
        let gt = TriMesh::uv_sphere(r, 96, 192);
        let id = ObjectInCamera::identity();
        let cd_without = chamfer_cm(
            &gt,
            &before.extract_closed_mesh(),
            &id,
            &id,
            false,
            30_000,
            3,
        )
        .unwrap();
        let closed = vol.extract_closed_mesh();
        assert_eq!(edge_report(&closed), (0, 0, 0), "closed");
        let cd_with = chamfer_cm(&gt, &closed, &id, &id, false, 30_000, 3).unwrap();
        let worst = closed
            .vertices
            .iter()
            .map(|p| (p.norm() - r).abs())
            .fold(0.0, f64::max);
        eprintln!(
            "closed mesh, upper half measured: CD {cd_without:.3} cm without the lower \
             silhouettes, {cd_with:.3} cm carved by them ({carved} samples), worst |r - 5 cm| \
             {:.2} mm",
            worst * 1e3
        );
        assert!(cd_with < 0.5 * cd_without, "{cd_with} vs {cd_without}");
        // The closure lies on the silhouettes' hull: within about a voxel and a half (2.5 mm) of
        // the sphere (3.7 mm when written).
        assert!(worst < 0.006, "{worst}");
    }

    #[test]
    fn enclosed_free_space_is_filled_and_open_free_space_kept() {
        // 11^3 grid: free space outside a cube shell of truncated -1 (|c| = 3 from the centre),
        // a free bubble inside it (|c| <= 1) and, in a second copy, a channel that joins the
        // bubble to the outside through the shell along +x.
        let n = 11;
        let grid = |channel: bool| -> Vec<f32> {
            (0..n * n * n)
                .map(|i| {
                    let c = [i % n, (i / n) % n, i / (n * n)].map(|v| v as i64 - 5);
                    let cheb = c.iter().map(|v| v.abs()).max().unwrap_or(0);
                    let in_channel = channel && c[1] == 0 && c[2] == 0 && c[0] > 0;
                    if cheb >= 4 || cheb <= 1 || in_channel {
                        1.0
                    } else {
                        -1.0
                    }
                })
                .collect()
        };
        let centre = 5 + n * 5 + n * n * 5;
        let filled = fill_enclosed(grid(false), [n; 3]);
        assert_eq!(filled[centre], UNOBSERVED_INSIDE, "the bubble is inside");
        assert_eq!(filled[0], 1.0, "the outside stays free");
        let changed = filled.iter().filter(|v| **v == UNOBSERVED_INSIDE).count();
        assert_eq!(changed, 27, "exactly the 3x3x3 bubble");
        let open = fill_enclosed(grid(true), [n; 3]);
        assert_eq!(
            open,
            grid(true),
            "a bubble reached from outside is a cavity, kept"
        );
    }

    #[test]
    fn box_from_twelve_views() {
        let ext = Vec3::new(0.08, 0.06, 0.04);
        let h = 0.5 * ext;
        // Distance of a point to the box surface.
        let dist = |p: &Vec3| {
            let q = p.abs() - h;
            let outside = q.map(|v| v.max(0.0)).norm();
            (outside + q.max().min(0.0)).abs()
        };
        let gt = TriMesh::cuboid(ext);
        let id = ObjectInCamera::identity();
        for with_mask in [false, true] {
            let vol = fuse(&box_hit(h), 0.06, 0.0025, &|_| {}, with_mask);
            let m = vol.extract_mesh();
            let mut d: Vec<f64> = m.vertices.iter().map(dist).collect();
            d.sort_by(f64::total_cmp);
            let (median, p99, worst) = (d[d.len() / 2], d[d.len() * 99 / 100], d[d.len() - 1]);
            let area = m.area() / gt.area();
            let cd = chamfer_cm(&gt, &m, &id, &id, false, 30_000, 3).unwrap();
            let topo = edge_report(&m);
            eprintln!(
                "TSDF box 8x6x4 cm, voxel 2.5mm, mask {with_mask}: {} faces, vertex distance median \
                 {:.3} mm p99 {:.3} mm max {:.3} mm, area ratio {area:.4}, CD {cd:.4} cm, \
                 (boundary, non-manifold, misoriented) edges {topo:?}",
                m.faces.len(),
                median * 1e3,
                p99 * 1e3,
                worst * 1e3,
            );
            // Marching cubes cuts the sharp edges by up to about half a voxel.
            assert!(
                median < 2e-4 && p99 < 1.25e-3 && worst < 2e-3,
                "{median} {p99} {worst}"
            );
            // Cut edges lose area (72 cm of edges, ~1.5 mm legs: ~3 %).
            assert!((area - 1.0).abs() < 0.045, "{area}");
            assert!(cd < 0.1, "{cd}");
            assert_eq!((topo.1, topo.2), (0, 0));
            if with_mask {
                // The mask carves the space just outside the corners, which no ray with depth
                // passes through: the box comes out closed.
                assert_eq!(topo, (0, 0, 0));
                let vol_ratio = signed_volume(&m) / (ext.x * ext.y * ext.z);
                assert!((vol_ratio - 1.0).abs() < 0.03, "{vol_ratio}");
            }
        }
    }

    #[test]
    fn holes_nan_and_garbage_depth_do_not_break_fusion() {
        // Every fifth row NaN, a block of zeros, some inf and negative values: the sphere still
        // comes out (less complete, but on the surface).
        let r = 0.05;
        let spoil = |d: &mut Image<f32>| {
            let (w, h) = d.size();
            for y in 0..h {
                for x in 0..w {
                    let v = d.get_mut(x, y).unwrap();
                    if y % 5 == 0 {
                        *v = f32::NAN;
                    } else if (100..140).contains(&x) && (80..120).contains(&y) {
                        *v = 0.0;
                    } else if (x + y) % 97 == 0 {
                        *v = f32::INFINITY;
                    } else if (x * 7 + y) % 89 == 0 {
                        *v = -1.0;
                    }
                }
            }
        };
        let vol = fuse(&sphere_hit(r), 0.07, 0.0025, &spoil, false);
        let m = vol.extract_mesh();
        m.validate().unwrap();
        let worst = m
            .vertices
            .iter()
            .map(|p| (p.norm() - r).abs())
            .fold(0.0, f64::max);
        let area = m.area() / (4.0 * std::f64::consts::PI * r * r);
        eprintln!(
            "TSDF sphere with NaN rows / holes / inf: {} faces, worst {:.3} mm, area ratio {area:.4}",
            m.faces.len(),
            worst * 1e3
        );
        // Garbage pixels cost a little accuracy and the holes some surface, nothing more.
        assert!(worst < 1.5e-3 && area > 0.9, "{worst} {area}");
        // A frame with no usable depth at all updates nothing.
        let cam = camera();
        let mut vol =
            TsdfVolume::new(Vec3::repeat(-0.07), Vec3::repeat(0.07), 0.0025, 0.01).unwrap();
        let t = look_at(Vec3::new(0.0, 0.0, 0.3));
        for bad in [0.0f32, f32::NAN, -2.0] {
            let depth = Image::filled(cam.width, cam.height, bad);
            assert_eq!(vol.integrate(&depth, None, None, &cam, &t).unwrap(), 0);
        }
        assert_eq!(vol.observed_voxels(), 0);
        assert!(vol.extract_mesh().faces.is_empty());
    }

    #[test]
    fn nothing_observed_gives_an_empty_mesh() {
        let vol = TsdfVolume::new(Vec3::repeat(-0.1), Vec3::repeat(0.1), 0.005, 0.02).unwrap();
        assert_eq!(vol.dims(), [41, 41, 41]);
        assert_eq!(vol.observed_voxels(), 0);
        assert_eq!(vol.sample(3, 3, 3), None);
        let m = vol.extract_mesh();
        assert!(m.vertices.is_empty() && m.faces.is_empty() && m.vertex_colors.is_empty());
        // The object behind the camera: nothing projects, nothing changes.
        let cam = camera();
        let mut vol = vol;
        let t = ObjectInCamera::from_se3(Se3::from_translation(Vec3::new(0.0, 0.0, -1.0)));
        let depth = Image::filled(cam.width, cam.height, 0.5f32);
        assert_eq!(vol.integrate(&depth, None, None, &cam, &t).unwrap(), 0);
        assert!(vol.extract_mesh().faces.is_empty());
    }

    #[test]
    fn bad_arguments_are_clear_errors() {
        let (lo, hi) = (Vec3::repeat(-0.1), Vec3::repeat(0.1));
        let e = |r: Result<TsdfVolume, EvalError>| r.unwrap_err().to_string();
        assert!(e(TsdfVolume::new(hi, lo, 0.01, 0.03)).contains("bounds"));
        assert!(
            e(TsdfVolume::new(
                lo,
                Vec3::new(f64::NAN, 0.1, 0.1),
                0.01,
                0.03
            ))
            .contains("bounds")
        );
        assert!(e(TsdfVolume::new(lo, hi, 0.0, 0.03)).contains("voxel size"));
        assert!(e(TsdfVolume::new(lo, hi, 0.01, 0.005)).contains("truncation"));
        let msg = e(TsdfVolume::new(lo, hi, 0.0005, 0.002));
        assert!(msg.contains("exceed the cap"), "{msg}");
        // Just under the cap is fine: 256^3 samples.
        assert!(TsdfVolume::new(Vec3::zeros(), Vec3::repeat(0.255), 0.001, 0.004).is_ok());
        let cam = camera();
        let mut vol = TsdfVolume::new(lo, hi, 0.01, 0.03).unwrap();
        let t = look_at(Vec3::new(0.0, 0.0, 0.5));
        let small = Image::filled(10, 10, 0.5f32);
        let msg = vol
            .integrate(&small, None, None, &cam, &t)
            .unwrap_err()
            .to_string();
        assert!(msg.contains("depth is 10x10"), "{msg}");
        let depth = Image::filled(cam.width, cam.height, 0.5f32);
        let rgb = Image::filled(4, 4, [0u8; 3]);
        assert!(vol.integrate(&depth, Some(&rgb), None, &cam, &t).is_err());
        let mask = Image::filled(4, 4, true);
        assert!(vol.integrate(&depth, None, Some(&mask), &cam, &t).is_err());
        let mut m = t.to_matrix();
        m[(0, 3)] = f64::NAN;
        let bad = ObjectInCamera::from_se3(Se3::new(
            m.fixed_view::<3, 3>(0, 0).into_owned(),
            m.fixed_view::<3, 1>(0, 3).into_owned(),
        ));
        assert!(vol.integrate(&depth, None, None, &cam, &bad).is_err());
        assert_eq!(vol.observed_voxels(), 0);
    }

    #[test]
    fn single_plane_view_matches_the_closed_form_tsdf() {
        // A fronto-parallel wall at z = 0.5 m, the object frame = the camera frame: along the
        // optical axis the stored value is (0.5 - z) / truncation, clamped to 1, and nothing
        // farther than the truncation behind the wall is touched.
        let cam = camera();
        let (voxel, trunc) = (0.01, 0.04);
        let mut vol = TsdfVolume::new(
            Vec3::new(-0.05, -0.05, 0.3),
            Vec3::new(0.05, 0.05, 0.7),
            voxel,
            trunc,
        )
        .unwrap();
        let depth = Image::filled(cam.width, cam.height, 0.5f32);
        let id = ObjectInCamera::identity();
        assert!(vol.integrate(&depth, None, None, &cam, &id).unwrap() > 0);
        let [nx, ny, nz] = vol.dims();
        let (i, j) = (nx / 2, ny / 2);
        for k in 0..nz {
            let z = 0.3 + voxel * k as f64;
            let p = vol.origin() + voxel * Vec3::new(i as f64, j as f64, k as f64);
            let ray = (1.0 + (p.x / p.z).powi(2) + (p.y / p.z).powi(2)).sqrt();
            let sdf = (0.5 - z) * ray;
            match vol.sample(i, j, k) {
                Some((v, w)) => {
                    assert!(sdf > -trunc, "k {k}: behind the band but updated");
                    assert!(
                        (v as f64 - (sdf / trunc).min(1.0)).abs() < 1e-5,
                        "k {k}: {v} vs {sdf}"
                    );
                    // A frontal wall: full weight in front, falling behind.
                    let want = if sdf < 0.0 { 1.0 + sdf / trunc } else { 1.0 };
                    assert!((w as f64 - want).abs() < 1e-3, "k {k}: weight {w}");
                }
                None => assert!(sdf <= -trunc + 1e-9, "k {k}: sdf {sdf} not updated"),
            }
        }
        let m = vol.extract_mesh();
        assert!(!m.faces.is_empty());
        assert!(m.vertices.iter().all(|p| (p.z - 0.5).abs() < 1e-4));
        assert!(
            (0..m.faces.len()).all(|f| m.face_normal(f).z < -0.999),
            "faces the camera"
        );
    }

    #[test]
    #[ignore = "timing: cargo test --release -p sixdope-eval --lib tsdf_timing -- --ignored --nocapture"]
    fn tsdf_timing_640x480_into_128_cubed() {
        let cam = PinholeCamera::new(600.0, 600.0, 319.5, 239.5, 640, 480).unwrap();
        let r = 0.05;
        // 128^3 samples over a 12.7 cm cube (1 mm voxels).
        let half = 0.0635;
        let mut vol =
            TsdfVolume::new(Vec3::repeat(-half), Vec3::repeat(half), 0.001, 0.004).unwrap();
        assert_eq!(vol.dims(), [128, 128, 128]);
        let views = icosahedron_views(0.35);
        let frames: Vec<_> = views
            .iter()
            .map(|&eye| {
                let t = look_at(eye);
                let (d, c) = render(&cam, &t, &sphere_hit(r));
                (t, d, c)
            })
            .collect();
        let mut times = Vec::new();
        for (t, d, c) in &frames {
            let mask = d.map(|&v| v > 0.0);
            let t0 = std::time::Instant::now();
            vol.integrate(d, Some(c), Some(&mask), &cam, t).unwrap();
            times.push(t0.elapsed().as_secs_f64() * 1e3);
        }
        let t0 = std::time::Instant::now();
        let m = vol.extract_mesh();
        let mc = t0.elapsed().as_secs_f64() * 1e3;
        times.sort_by(f64::total_cmp);
        eprintln!(
            "integrate 640x480 rgb+mask into 128^3: median {:.1} ms (min {:.1}, max {:.1}) over {} frames, \
             {} threads; extract_mesh {:.1} ms ({} vertices, {} faces, worst |r - 5cm| {:.3} mm)",
            times[times.len() / 2],
            times[0],
            times[times.len() - 1],
            times.len(),
            rayon::current_num_threads(),
            mc,
            m.vertices.len(),
            m.faces.len(),
            m.vertices
                .iter()
                .map(|p| (p.norm() - r).abs())
                .fold(0.0, f64::max)
                * 1e3
        );
    }

    #[test]
    fn mustard0_real_depth_fused_with_pseudo_gt_poses() {
        let Ok(data) = std::env::var("SIXDOPE_DATA") else {
            eprintln!("skipped: set SIXDOPE_DATA to the shared data folder to fuse mustard0");
            return;
        };
        let data = std::path::PathBuf::from(data);
        let seq_dir = data.join("mustard0");
        let opts = sixdope_io::sequence::OpenOptions {
            poses_dir: Some(seq_dir.join("poses_foundationpose")),
            masks_dir: Some(seq_dir.join("masks")),
            ..Default::default()
        };
        let seq = sixdope_io::open_sequence(&seq_dir, &opts).unwrap();
        let gt = sixdope_io::mesh::read_mesh(&data.join("models/006_mustard_bottle/geometry.obj"))
            .unwrap();
        let (lo, hi) = gt.bounds().unwrap();
        let margin = Vec3::repeat(0.02);
        let n_frames = 10;
        let picks: Vec<usize> = (0..n_frames)
            .map(|i| i * (seq.len() - 1) / (n_frames - 1))
            .collect();
        let frames: Vec<_> = picks.iter().map(|&i| seq.frame(i).unwrap()).collect();
        let id = ObjectInCamera::identity();
        for carve in [true, false] {
            let mut vol = TsdfVolume::new(lo - margin, hi + margin, 0.002, 0.008)
                .unwrap()
                .with_mask_carving(carve);
            let t0 = std::time::Instant::now();
            for f in &frames {
                let pose = f
                    .gt_pose
                    .expect("poses_foundationpose gives every frame a pose");
                vol.integrate(&f.depth, Some(&f.rgb), f.mask.as_ref(), &f.camera, &pose)
                    .unwrap();
            }
            let t_int = t0.elapsed();
            let m = vol.extract_mesh();
            let r = crate::chamfer(
                &gt,
                &m,
                &id,
                &id,
                &crate::ChamferOptions {
                    n_samples: 50_000,
                    ..Default::default()
                },
            )
            .unwrap();
            eprintln!(
                "mustard0, {n_frames} frames {picks:?}, masks/, poses_foundationpose, voxel 2 mm, \
                 truncation 8 mm, mask carving {carve}: {} vertices {} faces, CD {:.4} cm \
                 (gt->pred {:.2} mm, pred->gt {:.2} mm), fusion {t_int:?}",
                m.vertices.len(),
                m.faces.len(),
                r.chamfer_cm,
                r.gt_to_pred_m * 1e3,
                r.pred_to_gt_m * 1e3
            );
            assert!(r.chamfer_cm < 1.5, "{r:?}");
            assert_eq!(m.vertex_colors.len(), m.vertices.len());
        }
    }
}
