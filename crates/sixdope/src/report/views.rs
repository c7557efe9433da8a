//! Six-view renders of the run's final object model for the report: the splats of
//! `OUT/gaussians.ply` (2DGS CPU rasterizer) and the fused mesh `OUT/mesh.ply` (a small z-buffer
//! rasterizer with vertex colours and Lambert shading), both from the same six cameras looking at
//! the object's centre along `-x, +x, -y, +y, -z, +z` of the object frame.

use sixdope_geom::{Image, Mat3, PinholeCamera, Se3, TriMesh, Vec3};
use sixdope_splat::{Backend as _, CpuBackend, RenderCamera, SplatModel};

/// Background of the renders (light grey, so that white and black objects both show).
pub const BACKGROUND: [u8; 3] = [235, 235, 235];

/// One of the six viewpoints: its name and the camera's pose.
#[derive(Debug, Clone)]
pub struct View {
    /// Where the camera sits relative to the object centre, e.g. `+x`.
    pub name: &'static str,
    /// `T_cam_obj`: maps object-frame points into the (OpenCV) view camera.
    pub t_cam_obj: Se3,
}

/// A square pinhole camera of `size` pixels whose view of a sphere of `radius` at distance
/// [`view_distance`] fills about 80 % of the image.
pub fn view_camera(size: usize) -> anyhow::Result<PinholeCamera> {
    let s = size as f64;
    Ok(PinholeCamera::new(
        1.2 * s,
        1.2 * s,
        (s - 1.0) / 2.0,
        (s - 1.0) / 2.0,
        size,
        size,
    )?)
}

/// Distance of the view cameras from the object centre for an object of bounding `radius`
/// (metres): the sphere's projected radius is `f * r / d = 0.4 * size` with `f = 1.2 * size`.
pub fn view_distance(radius: f64) -> f64 {
    3.0 * radius
}

/// The six cameras around `centre` (object frame) at `distance` metres, each looking at the
/// centre. Image "down" is the object's `+z` for the four side views and `+y` for the two
/// views along `z`, so the side views share an up direction.
pub fn six_views(centre: &Vec3, distance: f64) -> Vec<View> {
    let dirs: [(&'static str, Vec3); 6] = [
        ("+x", Vec3::x()),
        ("-x", -Vec3::x()),
        ("+y", Vec3::y()),
        ("-y", -Vec3::y()),
        ("+z", Vec3::z()),
        ("-z", -Vec3::z()),
    ];
    dirs.into_iter()
        .map(|(name, dir)| {
            let eye = centre + dir * distance;
            let z_c = -dir;
            let down = if dir.z.abs() > 0.5 {
                Vec3::y()
            } else {
                Vec3::z()
            };
            let x_c = down.cross(&z_c).normalize();
            let y_c = z_c.cross(&x_c);
            // Columns: camera axes in the object frame (R_obj_cam).
            let r_obj_cam = Mat3::from_columns(&[x_c, y_c, z_c]);
            let t_obj_cam = Se3::new(r_obj_cam, eye);
            View {
                name,
                t_cam_obj: t_obj_cam.inverse(),
            }
        })
        .collect()
}

/// Centre and radius (metres) of the bulk of `points`: the per-axis median and the 98th
/// percentile of the distances to it, grown by 10 % (a few stray splats do not shrink the
/// object in the views). `None` for no (finite) points.
pub fn robust_bounds(points: &[Vec3]) -> Option<(Vec3, f64)> {
    let pts: Vec<&Vec3> = points
        .iter()
        .filter(|p| p.iter().all(|v| v.is_finite()))
        .collect();
    if pts.is_empty() {
        return None;
    }
    let median = |k: usize| {
        let mut v: Vec<f64> = pts.iter().map(|p| p[k]).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let c = Vec3::new(median(0), median(1), median(2));
    let mut d: Vec<f64> = pts.iter().map(|p| (*p - c).norm()).collect();
    d.sort_by(f64::total_cmp);
    let r = d[((d.len() - 1) as f64 * 0.98).round() as usize] * 1.1;
    Some((c, r.max(1e-3)))
}

/// The splats rendered from `view`, composited over [`BACKGROUND`].
pub fn render_splats(
    model: &SplatModel,
    camera: &PinholeCamera,
    view: &View,
) -> anyhow::Result<Image<[u8; 3]>> {
    let cam = RenderCamera::new(*camera, view.t_cam_obj)?;
    let out = CpuBackend.forward(model, &cam)?.output;
    Ok(Image::from_fn(camera.width, camera.height, |x, y| {
        let c = out.color[(x, y)];
        let a = out.alpha[(x, y)].clamp(0.0, 1.0);
        let mut px = [0u8; 3];
        for k in 0..3 {
            // `color` is premultiplied by alpha.
            let v = c[k] * 255.0 + (1.0 - a) * BACKGROUND[k] as f64;
            px[k] = v.round().clamp(0.0, 255.0) as u8;
        }
        px
    }))
}

/// What [`render_mesh`] produces: the shaded image and the depth along the optical axis
/// (metres, 0 where nothing was hit).
pub struct MeshRender {
    /// Shaded colour over [`BACKGROUND`].
    pub rgb: Image<[u8; 3]>,
    /// Depth of the nearest face, metres; 0 where none.
    #[cfg_attr(
        not(test),
        expect(
            dead_code,
            reason = "the report shows only the colour; tests check the depth"
        )
    )]
    pub depth: Image<f32>,
}

/// The mesh rendered from `view` with a z-buffer: per-pixel barycentric vertex colours (grey
/// where the mesh has none) times a headlight Lambert term on the face normal (two-sided, so
/// the winding of the fused mesh does not matter). Faces with a vertex behind the near plane
/// (1 cm) are skipped.
pub fn render_mesh(mesh: &TriMesh, camera: &PinholeCamera, view: &View) -> MeshRender {
    let (w, h) = (camera.width, camera.height);
    let mut depth = Image::filled(w, h, f32::INFINITY);
    let mut rgb = Image::filled(w, h, BACKGROUND);
    let cam_pts: Vec<Vec3> = mesh
        .vertices
        .iter()
        .map(|p| view.t_cam_obj.transform_point(p))
        .collect();
    let has_colors = mesh.vertex_colors.len() == mesh.vertices.len();
    for f in &mesh.faces {
        let idx = f.map(|i| i as usize);
        if idx.iter().any(|&i| i >= cam_pts.len()) {
            continue;
        }
        let p = idx.map(|i| cam_pts[i]);
        // Also skips NaN vertices: a NaN is never finite.
        if p.iter()
            .any(|q| !q.iter().all(|v| v.is_finite()) || q.z <= 0.01)
        {
            continue;
        }
        let n = (p[1] - p[0]).cross(&(p[2] - p[0]));
        let nn = n.norm();
        if nn <= 0.0 {
            continue;
        }
        // Headlight: light from the camera, along the ray to the face's centroid.
        let centroid = (p[0] + p[1] + p[2]) / 3.0;
        let shade = 0.35 + 0.65 * (n.dot(&centroid).abs() / (nn * centroid.norm().max(1e-12)));
        let uv = p.map(|q| {
            [
                camera.fx * q.x / q.z + camera.cx,
                camera.fy * q.y / q.z + camera.cy,
            ]
        });
        let area = (uv[1][0] - uv[0][0]) * (uv[2][1] - uv[0][1])
            - (uv[2][0] - uv[0][0]) * (uv[1][1] - uv[0][1]);
        if area.abs() < 1e-12 {
            continue;
        }
        let lo_x = uv
            .iter()
            .map(|q| q[0])
            .fold(f64::INFINITY, f64::min)
            .ceil()
            .max(0.0);
        let hi_x = uv
            .iter()
            .map(|q| q[0])
            .fold(f64::NEG_INFINITY, f64::max)
            .floor();
        let lo_y = uv
            .iter()
            .map(|q| q[1])
            .fold(f64::INFINITY, f64::min)
            .ceil()
            .max(0.0);
        let hi_y = uv
            .iter()
            .map(|q| q[1])
            .fold(f64::NEG_INFINITY, f64::max)
            .floor();
        if hi_x < 0.0 || hi_y < 0.0 || lo_x >= w as f64 || lo_y >= h as f64 {
            continue;
        }
        let hi_x = hi_x.min(w as f64 - 1.0) as usize;
        let hi_y = hi_y.min(h as f64 - 1.0) as usize;
        let col = |i: usize| -> [f64; 3] {
            if has_colors {
                mesh.vertex_colors[idx[i]].map(f64::from)
            } else {
                [200.0, 200.0, 200.0]
            }
        };
        let c = [col(0), col(1), col(2)];
        for y in lo_y as usize..=hi_y {
            for x in lo_x as usize..=hi_x {
                let (px, py) = (x as f64, y as f64);
                let edge = |a: [f64; 2], b: [f64; 2]| {
                    (b[0] - a[0]) * (py - a[1]) - (px - a[0]) * (b[1] - a[1])
                };
                let b0 = edge(uv[1], uv[2]) / area;
                let b1 = edge(uv[2], uv[0]) / area;
                let b2 = 1.0 - b0 - b1;
                if b0 < -1e-9 || b1 < -1e-9 || b2 < -1e-9 {
                    continue;
                }
                // 1/z is affine in screen space.
                let inv_z = b0 / p[0].z + b1 / p[1].z + b2 / p[2].z;
                let z = (1.0 / inv_z) as f32;
                if z < depth[(x, y)] {
                    depth[(x, y)] = z;
                    let mut out = [0u8; 3];
                    for k in 0..3 {
                        let v = (b0 * c[0][k] + b1 * c[1][k] + b2 * c[2][k]) * shade;
                        out[k] = v.round().clamp(0.0, 255.0) as u8;
                    }
                    rgb[(x, y)] = out;
                }
            }
        }
    }
    let depth = depth.map(|d| if d.is_finite() { *d } else { 0.0 });
    MeshRender { rgb, depth }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn six_views_look_at_the_centre_from_the_right_side() {
        let c = Vec3::new(0.01, -0.02, 0.03);
        for v in six_views(&c, 0.5) {
            let r = v.t_cam_obj.rotation;
            assert!((r * r.transpose() - Mat3::identity()).norm() < 1e-12);
            assert!((r.determinant() - 1.0).abs() < 1e-12, "{}", v.name);
            // The centre is straight ahead at the distance.
            let p = v.t_cam_obj.transform_point(&c);
            assert!(
                (p - Vec3::new(0.0, 0.0, 0.5)).norm() < 1e-12,
                "{}: {p}",
                v.name
            );
            // The camera sits on the named side.
            let eye = v.t_cam_obj.inverse().translation - c;
            let axis = match &v.name[1..] {
                "x" => 0,
                "y" => 1,
                _ => 2,
            };
            let sign = if v.name.starts_with('+') { 1.0 } else { -1.0 };
            assert!((eye[axis] - sign * 0.5).abs() < 1e-12, "{}: {eye}", v.name);
        }
    }

    #[test]
    fn robust_bounds_ignore_a_stray_point() {
        let mut pts: Vec<Vec3> = (0..1000)
            .map(|i| {
                let t = i as f64 * 0.1;
                Vec3::new(t.cos(), t.sin(), (t * 0.37).sin()) * 0.05
            })
            .collect();
        pts.push(Vec3::new(10.0, 0.0, 0.0));
        pts.push(Vec3::new(f64::NAN, 0.0, 0.0));
        let (c, r) = robust_bounds(&pts).expect("points");
        assert!(c.norm() < 0.01, "{c}");
        assert!(r > 0.05 && r < 0.1, "{r}");
        assert!(robust_bounds(&[]).is_none());
    }

    #[test]
    fn mesh_render_of_a_cube_face_has_the_closed_form_depth_and_size() {
        // A 10 cm cube at the origin seen along -z from 0.3 m: the near face (z = +0.05) is at
        // 0.25 m depth and spans f * 0.1 / 0.25 pixels.
        let cube = TriMesh::cuboid(Vec3::new(0.1, 0.1, 0.1));
        let cam = view_camera(128).expect("camera");
        let views = six_views(&Vec3::zeros(), 0.3);
        let v = views.iter().find(|v| v.name == "+z").expect("+z view");
        let r = render_mesh(&cube, &cam, v);
        let centre = r.depth[(64, 64)];
        assert!((centre - 0.25).abs() < 1e-5, "{centre}");
        let covered = r.depth.as_slice().iter().filter(|d| **d > 0.0).count() as f64;
        let side = cam.fx * 0.1 / 0.25;
        assert!(
            (covered - side * side).abs() < 4.0 * side,
            "{covered} px vs {}",
            side * side
        );
        // Shaded grey inside, background outside.
        assert_ne!(r.rgb[(64, 64)], BACKGROUND);
        assert_eq!(r.rgb[(0, 0)], BACKGROUND);
    }

    #[test]
    fn splat_render_covers_the_centre_and_leaves_the_corners() {
        let mut m = SplatModel::default();
        m.push(sixdope_splat::model::Splat {
            mean: [0.0, 0.0, 0.0],
            quat: [1.0, 0.0, 0.0, 0.0],
            scales: [0.02, 0.02],
            opacity: 0.99,
            color: [1.0, 0.0, 0.0],
        });
        let cam = view_camera(64).expect("camera");
        let views = six_views(&Vec3::zeros(), 0.3);
        let v = views.iter().find(|v| v.name == "+z").expect("+z view");
        let img = render_splats(&m, &cam, v).expect("render");
        let c = img[(32, 32)];
        assert!(c[0] > 200 && c[1] < 60 && c[2] < 60, "{c:?}");
        assert_eq!(img[(0, 0)], BACKGROUND);
    }
}
