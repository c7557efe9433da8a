//! CPU z-buffer rasterizer for textured triangle meshes.
//!
//! Triangles are clipped against a near plane, projected with the pinhole model (pixel `(u, v)`
//! is sampled at continuous `(u, v)`, the OpenCV convention), binned into bands of rows, and each
//! band is rasterized and shaded on its own rayon task. Depth is exact for planar faces: `1 / z`
//! is affine in screen space, so it is interpolated linearly and inverted per pixel. Shading is
//! deferred (one texture lookup per visible pixel): perspective-correct UVs and normals, bilinear
//! sampling of the mip level matched to each triangle's texel-to-pixel ratio, Lambert + ambient.

use rayon::prelude::*;
use sixdope_geom::{Image, PinholeCamera, Se3, Vec3};

use crate::object::RenderMesh;

/// Rows per rasterization band (one rayon task each).
const BAND: usize = 8;
/// Near clipping plane, metres.
const Z_NEAR: f64 = 0.01;
/// Barycentric tolerance of the inside test, so pixels on a shared edge are never missed.
const INSIDE_EPS: f64 = 1e-9;

/// Surface id of pixels that no surface covers.
pub const NO_SURFACE: u8 = 0;

/// One mesh placed in the camera.
#[derive(Debug, Clone, Copy)]
pub struct RenderItem<'a> {
    /// The mesh (its own frame).
    pub mesh: &'a RenderMesh,
    /// `T_cam_mesh`: maps mesh coordinates into the camera frame (metres).
    pub pose: Se3,
    /// Id written to [`RenderOutput::ids`] where this mesh is the nearest surface (not
    /// [`NO_SURFACE`]).
    pub id: u8,
}

/// Directional light plus ambient term.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Light {
    /// Ambient factor (fraction of the albedo seen everywhere).
    pub ambient: f32,
    /// Diffuse factor at normal incidence.
    pub diffuse: f32,
    /// Unit direction from the surface towards the light, camera frame.
    pub direction: [f32; 3],
}

impl Default for Light {
    /// Light from above, left and behind the camera: the look of a lab ceiling light.
    fn default() -> Self {
        let d = Vec3::new(-0.35, -0.75, -0.56).normalize();
        Self {
            ambient: 0.4,
            diffuse: 0.7,
            direction: [d.x as f32, d.y as f32, d.z as f32],
        }
    }
}

/// What [`render`] produces, all images of the camera's size.
#[derive(Debug, Clone)]
pub struct RenderOutput {
    /// Shaded colour, RGB in `[0, 255]` (not yet quantized or noised).
    pub color: Image<[f32; 3]>,
    /// Depth along the optical axis, metres; 0 where nothing was hit.
    pub depth: Image<f32>,
    /// Id of the nearest surface at each pixel ([`NO_SURFACE`] where none).
    pub ids: Image<u8>,
    /// Unit shading normal in the camera frame, turned to face the camera; zero where nothing.
    pub normals: Image<[f32; 3]>,
}

impl RenderOutput {
    /// The mask of pixels whose nearest surface has id `id`.
    pub fn mask(&self, id: u8) -> Image<bool> {
        self.ids.map(|&i| i == id)
    }
}

/// A projected (possibly clipped) triangle with its screen-space interpolation planes.
struct Tri {
    /// Barycentric planes of corners 0 and 1: `b(x, y) = p[0] x + p[1] y + p[2]`.
    b0: [f64; 3],
    b1: [f64; 3],
    /// `1 / z` plane.
    wz: [f64; 3],
    /// `1 / z` at the three corners.
    w: [f64; 3],
    /// Inclusive pixel bounds clipped to the image.
    x0: i32,
    x1: i32,
    y0: i32,
    y1: i32,
    item: u32,
    face: u32,
    /// Barycentric coordinates, in the original face, of this triangle's corners.
    corner_bary: [[f32; 3]; 3],
    /// Mip level to sample.
    lod: u8,
}

#[inline]
fn plane_at(p: &[f64; 3], x: f64, y: f64) -> f64 {
    p[0] * x + p[1] * y + p[2]
}

/// Renders the items into a camera.
pub fn render(camera: &PinholeCamera, items: &[RenderItem<'_>], light: &Light) -> RenderOutput {
    render_impl(camera, items, light, None)
}

/// Renders the items over a pre-rendered static `background` of the same camera (its depth takes
/// part in the z-test): the scene's table and wall are rendered once per sequence, not per frame.
/// A background of another size is ignored (the items are rendered alone).
pub fn render_over(
    background: &RenderOutput,
    camera: &PinholeCamera,
    items: &[RenderItem<'_>],
    light: &Light,
) -> RenderOutput {
    let bg = (background.depth.size() == (camera.width, camera.height)).then_some(background);
    render_impl(camera, items, light, bg)
}

fn render_impl(
    camera: &PinholeCamera,
    items: &[RenderItem<'_>],
    light: &Light,
    bg: Option<&RenderOutput>,
) -> RenderOutput {
    let (w, h) = (camera.width, camera.height);
    // Camera-frame vertices of every item.
    let cam_verts: Vec<Vec<Vec3>> = items
        .par_iter()
        .map(|it| {
            it.mesh
                .positions
                .iter()
                .map(|p| it.pose.transform_point(p))
                .collect()
        })
        .collect();
    let tris: Vec<Tri> = items
        .par_iter()
        .enumerate()
        .flat_map_iter(|(ii, it)| {
            let verts = &cam_verts[ii];
            let tex = it.mesh.texture.size();
            let tex_area = (tex.0 * tex.1) as f64;
            let levels = it.mesh.texture.levels();
            it.mesh.faces.iter().enumerate().flat_map(move |(fi, f)| {
                let p = f.map(|k| verts[k as usize]);
                let uv = it.mesh.uvs[fi];
                let uv_area = 0.5
                    * (((uv[1][0] - uv[0][0]) * (uv[2][1] - uv[0][1])
                        - (uv[2][0] - uv[0][0]) * (uv[1][1] - uv[0][1]))
                        as f64)
                        .abs();
                setup_face(
                    camera,
                    &p,
                    ii as u32,
                    fi as u32,
                    uv_area * tex_area,
                    levels,
                    it.mesh.closed,
                )
            })
        })
        .collect();
    // Bin by band.
    let nbands = h.div_ceil(BAND);
    let mut bins: Vec<Vec<u32>> = vec![Vec::new(); nbands];
    for (ti, t) in tris.iter().enumerate() {
        for bin in &mut bins[(t.y0 as usize / BAND)..=(t.y1 as usize / BAND)] {
            bin.push(ti as u32);
        }
    }
    // The background (if any) is copied band by band inside the parallel loop, where the band
    // then stays in cache for rasterization.
    let mut color = vec![[0.0f32; 3]; w * h];
    let mut depth = vec![0.0f32; w * h];
    let mut ids = vec![NO_SURFACE; w * h];
    let mut normals = vec![[0.0f32; 3]; w * h];
    let (inv_fx, inv_fy) = (1.0 / camera.fx, 1.0 / camera.fy);
    let rot: Vec<nalgebra::Matrix3<f32>> = items.iter().map(|it| it.pose.rotation.cast()).collect();
    let l = nalgebra::Vector3::from(light.direction);
    color
        .par_chunks_mut(w * BAND)
        .zip(depth.par_chunks_mut(w * BAND))
        .zip(ids.par_chunks_mut(w * BAND))
        .zip(normals.par_chunks_mut(w * BAND))
        .enumerate()
        .for_each(|(band, (((col, dep), idb), nrm))| {
            let y_start = band * BAND;
            let rows = col.len() / w;
            if let Some(b) = bg {
                let r = y_start * w..y_start * w + col.len();
                col.copy_from_slice(&b.color.as_slice()[r.clone()]);
                dep.copy_from_slice(&b.depth.as_slice()[r.clone()]);
                idb.copy_from_slice(&b.ids.as_slice()[r.clone()]);
                nrm.copy_from_slice(&b.normals.as_slice()[r]);
            }
            // The background's 1/z takes part in the depth test.
            let mut best_w: Vec<f64> = dep
                .iter()
                .map(|&z| if z > 0.0 { 1.0 / z as f64 } else { 0.0 })
                .collect();
            let mut best_t = vec![u32::MAX; w * rows];
            for &ti in &bins[band] {
                let t = &tris[ti as usize];
                let ya = (t.y0 as usize).max(y_start);
                let yb = (t.y1 as usize).min(y_start + rows - 1);
                for y in ya..=yb {
                    let yf = y as f64;
                    let Some((xa, xb)) = span(t, yf) else {
                        continue;
                    };
                    let row = (y - y_start) * w;
                    for x in xa..=xb {
                        let xf = x as f64;
                        let b0 = plane_at(&t.b0, xf, yf);
                        let b1 = plane_at(&t.b1, xf, yf);
                        if b0 < -INSIDE_EPS || b1 < -INSIDE_EPS || 1.0 - b0 - b1 < -INSIDE_EPS {
                            continue;
                        }
                        let wz = plane_at(&t.wz, xf, yf);
                        let k = row + x;
                        if wz > best_w[k] {
                            best_w[k] = wz;
                            best_t[k] = ti;
                        }
                    }
                }
            }
            // Deferred shading.
            for r in 0..rows {
                let yf = (y_start + r) as f64;
                for x in 0..w {
                    let k = r * w + x;
                    let ti = best_t[k];
                    if ti == u32::MAX {
                        continue;
                    }
                    let t = &tris[ti as usize];
                    let xf = x as f64;
                    let wz = best_w[k];
                    let z = 1.0 / wz;
                    let b0 = plane_at(&t.b0, xf, yf).clamp(0.0, 1.0);
                    let b1 = plane_at(&t.b1, xf, yf).clamp(0.0, 1.0);
                    let b2 = (1.0 - b0 - b1).max(0.0);
                    // Perspective-correct weights of the (clipped) corners...
                    let s = b0 * t.w[0] + b1 * t.w[1] + b2 * t.w[2];
                    let inv_s = 1.0 / s;
                    let lam = [
                        (b0 * t.w[0] * inv_s) as f32,
                        (b1 * t.w[1] * inv_s) as f32,
                        (b2 * t.w[2] * inv_s) as f32,
                    ];
                    // ...mapped to barycentrics of the original face.
                    let mut beta = [0.0f32; 3];
                    for (c, lc) in lam.iter().enumerate() {
                        for (j, bj) in beta.iter_mut().enumerate() {
                            *bj += lc * t.corner_bary[c][j];
                        }
                    }
                    let it = &items[t.item as usize];
                    let fi = t.face as usize;
                    let uv = it.mesh.uvs[fi];
                    let u = beta[0] * uv[0][0] + beta[1] * uv[1][0] + beta[2] * uv[2][0];
                    let v = beta[0] * uv[0][1] + beta[1] * uv[1][1] + beta[2] * uv[2][1];
                    let nm = it.mesh.normals[fi];
                    let n_obj = nalgebra::Vector3::new(
                        beta[0] * nm[0][0] + beta[1] * nm[1][0] + beta[2] * nm[2][0],
                        beta[0] * nm[0][1] + beta[1] * nm[1][1] + beta[2] * nm[2][1],
                        beta[0] * nm[0][2] + beta[1] * nm[1][2] + beta[2] * nm[2][2],
                    );
                    let mut n = rot[t.item as usize] * n_obj;
                    let nl = n.norm();
                    if nl > 0.0 {
                        n /= nl;
                    }
                    // Face the camera: the view ray at this pixel is (x - cx, y - cy, f).
                    let ray = nalgebra::Vector3::new(
                        ((xf - camera.cx) * inv_fx) as f32,
                        ((yf - camera.cy) * inv_fy) as f32,
                        1.0,
                    );
                    if n.dot(&ray) > 0.0 {
                        n = -n;
                    }
                    let albedo = it.mesh.texture.sample(t.lod as usize, u, v);
                    let shade = light.ambient + light.diffuse * n.dot(&l).max(0.0);
                    col[k] = albedo.map(|a| (a * shade).min(255.0));
                    dep[k] = z as f32;
                    idb[k] = it.id;
                    nrm[k] = [n.x, n.y, n.z];
                }
            }
        });
    RenderOutput {
        color: Image::from_vec(w, h, color).expect("buffer sized to the camera"),
        depth: Image::from_vec(w, h, depth).expect("buffer sized to the camera"),
        ids: Image::from_vec(w, h, ids).expect("buffer sized to the camera"),
        normals: Image::from_vec(w, h, normals).expect("buffer sized to the camera"),
    }
}

/// The pixel columns of row `y` that may lie inside `t` (exact edge intersections, widened by
/// one pixel; the per-pixel test decides).
#[inline]
fn span(t: &Tri, y: f64) -> Option<(usize, usize)> {
    let mut lo = t.x0 as f64;
    let mut hi = t.x1 as f64;
    let b2 = [
        -t.b0[0] - t.b1[0],
        -t.b0[1] - t.b1[1],
        1.0 - t.b0[2] - t.b1[2],
    ];
    for p in [&t.b0, &t.b1, &b2] {
        let a = p[0];
        let c = p[1] * y + p[2];
        if a.abs() < 1e-300 {
            if c < -INSIDE_EPS {
                return None;
            }
            continue;
        }
        let x = -c / a;
        // One pixel of slack on each side makes truncation toward zero safe here (lo, hi >= 0
        // after clamping by the bounding box).
        if a > 0.0 {
            lo = lo.max(x - 1.0);
        } else {
            hi = hi.min(x + 1.0);
        }
    }
    let (lo, hi) = (lo.max(t.x0 as f64), hi.min(t.x1 as f64));
    (lo <= hi).then_some((lo as usize, hi as usize))
}

/// Clips a camera-frame face against the near plane, projects it, and returns its screen
/// triangles (0, 1 or 2; none for a back face of a closed mesh when `cull`).
#[allow(clippy::too_many_arguments)]
fn setup_face(
    cam: &PinholeCamera,
    p: &[Vec3; 3],
    item: u32,
    face: u32,
    texel_area: f64,
    levels: usize,
    cull: bool,
) -> impl Iterator<Item = Tri> + use<> {
    let mut out: [Option<Tri>; 2] = [None, None];
    if p.iter().all(|q| q.z >= Z_NEAR) {
        out[0] = project_tri(
            cam,
            p,
            [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            item,
            face,
            texel_area,
            levels,
            cull,
        );
    } else if p.iter().any(|q| q.z >= Z_NEAR) {
        // Sutherland-Hodgman against z = Z_NEAR, carrying barycentrics of the original face.
        let bary = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0f64]];
        let mut poly: Vec<(Vec3, [f64; 3])> = Vec::with_capacity(4);
        for i in 0..3 {
            let (a, b) = (p[i], p[(i + 1) % 3]);
            let (ba, bb) = (bary[i], bary[(i + 1) % 3]);
            let (ina, inb) = (a.z >= Z_NEAR, b.z >= Z_NEAR);
            if ina {
                poly.push((a, ba));
            }
            if ina != inb {
                let s = (Z_NEAR - a.z) / (b.z - a.z);
                let q = a + (b - a) * s;
                let bq = [0, 1, 2].map(|j| ba[j] + (bb[j] - ba[j]) * s);
                poly.push((Vec3::new(q.x, q.y, Z_NEAR), bq));
            }
        }
        for k in 1..poly.len().saturating_sub(1) {
            let (q, b) = (
                [poly[0].0, poly[k].0, poly[k + 1].0],
                [poly[0].1, poly[k].1, poly[k + 1].1],
            );
            let bf = b.map(|r| r.map(|x| x as f32));
            // The texel density of a clipped piece: scale by its share of the face's area.
            let share = {
                let a2 = |r: &[[f64; 3]; 3]| {
                    ((r[1][0] - r[0][0]) * (r[2][1] - r[0][1])
                        - (r[2][0] - r[0][0]) * (r[1][1] - r[0][1]))
                        .abs()
                };
                a2(&b)
            };
            out[k - 1] = project_tri(cam, &q, bf, item, face, texel_area * share, levels, cull);
        }
    }
    out.into_iter().flatten()
}

#[allow(clippy::too_many_arguments)]
fn project_tri(
    cam: &PinholeCamera,
    p: &[Vec3; 3],
    corner_bary: [[f32; 3]; 3],
    item: u32,
    face: u32,
    texel_area: f64,
    levels: usize,
    cull: bool,
) -> Option<Tri> {
    let s = p.map(|q| [cam.fx * q.x / q.z + cam.cx, cam.fy * q.y / q.z + cam.cy]);
    let area2 =
        (s[1][0] - s[0][0]) * (s[2][1] - s[0][1]) - (s[2][0] - s[0][0]) * (s[1][1] - s[0][1]);
    // With x right and y down, a face wound counter-clockwise seen from outside has negative
    // screen area when it faces the camera: positive area is a back face.
    if area2.is_nan() || area2.abs() <= 1e-12 || (cull && area2 > 0.0) {
        return None;
    }
    let xmin = s[0][0].min(s[1][0]).min(s[2][0]).ceil();
    let xmax = s[0][0].max(s[1][0]).max(s[2][0]).floor();
    let ymin = s[0][1].min(s[1][1]).min(s[2][1]).ceil();
    let ymax = s[0][1].max(s[1][1]).max(s[2][1]).floor();
    let x0 = xmin.max(0.0);
    let x1 = xmax.min(cam.width as f64 - 1.0);
    let y0 = ymin.max(0.0);
    let y1 = ymax.min(cam.height as f64 - 1.0);
    if x0 > x1 || y0 > y1 {
        return None;
    }
    let edge = |i: usize, j: usize| {
        let (a, b) = (s[i], s[j]);
        [
            (a[1] - b[1]) / area2,
            (b[0] - a[0]) / area2,
            (a[0] * b[1] - b[0] * a[1]) / area2,
        ]
    };
    let b0 = edge(1, 2);
    let b1 = edge(2, 0);
    let w = p.map(|q| 1.0 / q.z);
    let wz = [
        (w[0] - w[2]) * b0[0] + (w[1] - w[2]) * b1[0],
        (w[0] - w[2]) * b0[1] + (w[1] - w[2]) * b1[1],
        (w[0] - w[2]) * b0[2] + (w[1] - w[2]) * b1[2] + w[2],
    ];
    let lod = if texel_area > 0.0 {
        (0.5 * (texel_area / (0.5 * area2.abs())).log2())
            .round()
            .clamp(0.0, (levels - 1) as f64) as u8
    } else {
        (levels - 1) as u8
    };
    Some(Tri {
        b0,
        b1,
        wz,
        w,
        x0: x0 as i32,
        x1: x1 as i32,
        y0: y0 as i32,
        y1: y1 as i32,
        item,
        face,
        corner_bary,
        lod,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::texture::Texture;
    use std::sync::Arc;

    fn cam() -> PinholeCamera {
        PinholeCamera::new(600.0, 600.0, 319.5, 239.5, 640, 480).unwrap()
    }

    fn quad(z_near_side: f64, z_far_side: f64) -> RenderMesh {
        // A big tilted quad from near to far, clipped by the near plane at one end.
        RenderMesh::grid(1, 1, Arc::new(Texture::solid([200, 100, 50])), |s, t| {
            let p = Vec3::new(
                -2.0 + 4.0 * s,
                0.3,
                z_near_side + (z_far_side - z_near_side) * t,
            );
            (p, Vec3::new(0.0, -1.0, 0.0), [s as f32, t as f32])
        })
    }

    #[test]
    fn near_clipped_plane_has_exact_depth_and_no_holes() {
        let c = cam();
        let m = quad(-1.0, 3.0);
        let out = render(
            &c,
            &[RenderItem {
                mesh: &m,
                pose: Se3::identity(),
                id: 5,
            }],
            &Light::default(),
        );
        // Plane y = 0.3: a pixel at row v sees z = 0.3 fy / (v - cy), for v > cy.
        let mut hits = 0;
        for v in 0..480 {
            for u in 0..640 {
                let d = out.depth[(u, v)] as f64;
                let vf = v as f64 - c.cy;
                let expect = 0.3 * c.fy / vf;
                let inside = vf > 0.0
                    && expect <= 3.0
                    && (u as f64 - c.cx).abs() * expect / c.fx < 2.0 - 1e-6;
                if inside && expect > 0.0 {
                    // Away from the far edge, every pixel must be covered.
                    if expect < 2.99 {
                        assert_eq!(out.ids[(u, v)], 5, "hole at {u},{v}");
                    }
                    if out.ids[(u, v)] == 5 {
                        assert!(
                            (d - expect).abs() < 1e-5 * expect,
                            "{u},{v}: {d} vs {expect}"
                        );
                        hits += 1;
                    }
                } else if vf <= 0.0 {
                    assert_eq!(out.ids[(u, v)], NO_SURFACE);
                }
            }
        }
        assert!(hits > 100_000, "{hits}");
        // Normal faces the camera (plane below the camera, normal -y).
        let n = out.normals[(320, 400)];
        assert!((n[1] + 1.0).abs() < 1e-5, "{n:?}");
    }

    #[test]
    fn nearer_surface_wins_and_uvs_are_perspective_correct() {
        let c = cam();
        // A checker texture on a steeply tilted quad: the colour boundary at u = 0.5 must fall at
        // the projection of the quad's mid line, not at the screen-space midpoint.
        let img = Image::from_fn(2, 1, |x, _| if x == 0 { [0u8; 3] } else { [255u8; 3] });
        let tex = Arc::new(Texture::from_image(&img));
        let m = RenderMesh::grid(1, 1, tex, |s, t| {
            let z = 0.5 + 1.5 * s; // u = s runs from near to far
            (
                Vec3::new(-0.2 + 0.4 * s, -0.1 + 0.2 * t, z),
                Vec3::new(0.0, 0.0, -1.0),
                [s as f32, t as f32],
            )
        });
        let light = Light {
            ambient: 1.0,
            diffuse: 0.0,
            direction: [0.0, 0.0, -1.0],
        };
        let out = render(
            &c,
            &[RenderItem {
                mesh: &m,
                pose: Se3::identity(),
                id: 1,
            }],
            &light,
        );
        // Mid line s = 0.5: x = 0, z = 1.25 -> column cx. Sampled colours at u near 0.5 are grey
        // (bilinear across the two texels); left of it darker, right brighter.
        let row = 240;
        let left = out.color[(300, row)][0];
        let right = out.color[(340, row)][0];
        let mid = out.color[(320, row)][0];
        assert!(left < mid && mid < right, "{left} {mid} {right}");
        assert!((mid - 127.5).abs() < 8.0, "{mid}");
        // A second quad in front hides the first.
        let front = quad(0.0, 0.0);
        let _ = front;
        let s = RenderMesh::sphere(0.05, 16, 32, Arc::new(Texture::solid([0, 255, 0])));
        let out = render(
            &c,
            &[
                RenderItem {
                    mesh: &m,
                    pose: Se3::identity(),
                    id: 1,
                },
                RenderItem {
                    mesh: &s,
                    pose: Se3::from_translation(Vec3::new(0.0, 0.0, 0.8)),
                    id: 2,
                },
            ],
            &light,
        );
        assert_eq!(out.ids[(320, 240)], 2);
        assert!((out.depth[(320, 240)] - 0.75).abs() < 1e-3);
    }
}
