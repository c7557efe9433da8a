//! Meshes to render: [`RenderMesh`] (positions, faces, per-corner UVs and normals, one texture),
//! the built-in procedural objects and textured OBJ loading, and [`SynthObject`], the object of a
//! sequence with its ground-truth mesh.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use sixdope_geom::{Image, TriMesh, Vec3};

use crate::SynthError;
use crate::texture::{Canvas, Texture, feature_art};

/// A textured triangle mesh ready for the rasterizer. Positions are in the mesh's own frame
/// (metres); UVs and normals are stored per face corner so that seams and creases need no
/// duplicated vertices.
#[derive(Debug, Clone)]
pub struct RenderMesh {
    /// Vertex positions, metres, mesh frame.
    pub positions: Vec<Vec3>,
    /// Triangles as vertex indices (counter-clockwise seen from outside for closed meshes).
    pub faces: Vec<[u32; 3]>,
    /// Texture coordinates of each face corner (OBJ convention: `v` up).
    pub uvs: Vec<[[f32; 2]; 3]>,
    /// Unit shading normals of each face corner, mesh frame.
    pub normals: Vec<[[f32; 3]; 3]>,
    /// The texture every face samples.
    pub texture: Arc<Texture>,
    /// `true` when the mesh is closed and wound outward (see [`RenderMesh::detect_closed`]):
    /// the rasterizer then skips faces turned away from the camera, which it never sees.
    pub closed: bool,
}

impl RenderMesh {
    /// Checks index ranges, per-face attribute counts and finiteness.
    pub fn validate(&self) -> Result<(), String> {
        let n = self.positions.len() as u32;
        if self.faces.iter().any(|f| f.iter().any(|&i| i >= n)) {
            return Err(format!("a face indexes past the {n} vertices"));
        }
        if self.uvs.len() != self.faces.len() || self.normals.len() != self.faces.len() {
            return Err("per-corner UV or normal count differs from the face count".into());
        }
        if self
            .positions
            .iter()
            .any(|p| !p.iter().all(|c| c.is_finite()))
        {
            return Err("non-finite vertex position".into());
        }
        if self.uvs.iter().flatten().flatten().any(|c| !c.is_finite()) {
            return Err("non-finite texture coordinate".into());
        }
        Ok(())
    }

    /// The geometry as a plain triangle mesh (the ground-truth model).
    pub fn trimesh(&self) -> TriMesh {
        TriMesh {
            vertices: self.positions.clone(),
            faces: self.faces.clone(),
            vertex_colors: Vec::new(),
        }
    }

    /// Appends another mesh that samples the same texture.
    fn append(&mut self, other: RenderMesh) {
        let off = self.positions.len() as u32;
        self.positions.extend(other.positions);
        self.faces.extend(
            other
                .faces
                .iter()
                .map(|f| [f[0] + off, f[1] + off, f[2] + off]),
        );
        self.uvs.extend(other.uvs);
        self.normals.extend(other.normals);
    }

    /// Sets [`RenderMesh::closed`] when, with vertices welded by position (to 1 micrometre, so
    /// UV seams do not count as holes), every directed edge is matched by exactly one opposite
    /// edge (a closed, consistently wound surface) and the enclosed signed volume is positive
    /// (wound outward). Meshes that fail are drawn without back-face culling, which is always
    /// correct, only slower.
    pub fn detect_closed(mut self) -> Self {
        let key = |p: &Vec3| {
            let q = |v: f64| (v * 1e6).round() as i64;
            (q(p.x), q(p.y), q(p.z))
        };
        let mut slot: HashMap<(i64, i64, i64), u32> = HashMap::new();
        let ids: Vec<u32> = self
            .positions
            .iter()
            .map(|p| {
                let n = slot.len() as u32;
                *slot.entry(key(p)).or_insert(n)
            })
            .collect();
        let mut edges: HashMap<(u32, u32), i32> = HashMap::new();
        for f in &self.faces {
            let w = f.map(|i| ids[i as usize]);
            if w[0] == w[1] || w[1] == w[2] || w[0] == w[2] {
                continue;
            }
            for k in 0..3 {
                let (a, b) = (w[k], w[(k + 1) % 3]);
                *edges.entry((a, b)).or_insert(0) += 1;
            }
        }
        let consistent = !edges.is_empty()
            && edges
                .iter()
                .all(|(&(a, b), &n)| n == 1 && edges.get(&(b, a)) == Some(&1));
        let volume: f64 = self
            .faces
            .iter()
            .map(|f| {
                let [a, b, c] = f.map(|i| self.positions[i as usize]);
                a.dot(&b.cross(&c)) / 6.0
            })
            .sum();
        self.closed = consistent && volume > 0.0;
        self
    }

    /// Axis-aligned bounds of the vertices (`None` when empty).
    pub fn bounds(&self) -> Option<(Vec3, Vec3)> {
        sixdope_geom::cloud::bounds(&self.positions)
    }

    /// A regular `nu x nv` grid surface: `f(s, t)` for `s, t` in `[0, 1]` gives the position,
    /// the outward normal and the UV. Faces are wound so that their geometric normal agrees with
    /// the given normal; degenerate faces (poles, cone tips) are dropped.
    pub fn grid(
        nu: usize,
        nv: usize,
        texture: Arc<Texture>,
        f: impl Fn(f64, f64) -> (Vec3, Vec3, [f32; 2]),
    ) -> Self {
        let (nu, nv) = (nu.max(1), nv.max(1));
        let mut pos = Vec::with_capacity((nu + 1) * (nv + 1));
        let mut nrm = Vec::with_capacity(pos.capacity());
        let mut uv = Vec::with_capacity(pos.capacity());
        for j in 0..=nv {
            for i in 0..=nu {
                let (p, n, t) = f(i as f64 / nu as f64, j as f64 / nv as f64);
                pos.push(p);
                let l = n.norm();
                nrm.push(if l > 0.0 { n / l } else { n });
                uv.push(t);
            }
        }
        let idx = |i: usize, j: usize| (j * (nu + 1) + i) as u32;
        let mut mesh = RenderMesh {
            positions: pos,
            faces: Vec::new(),
            uvs: Vec::new(),
            normals: Vec::new(),
            texture,
            closed: false,
        };
        for j in 0..nv {
            for i in 0..nu {
                for tri in [
                    [idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)],
                    [idx(i, j), idx(i + 1, j + 1), idx(i, j + 1)],
                ] {
                    let [a, b, c] = tri.map(|k| mesh.positions[k as usize]);
                    let g = (b - a).cross(&(c - a));
                    if g.norm() < 1e-14 {
                        continue;
                    }
                    let avg: Vec3 = tri.iter().map(|&k| nrm[k as usize]).sum();
                    let tri = if g.dot(&avg) < 0.0 {
                        [tri[0], tri[2], tri[1]]
                    } else {
                        tri
                    };
                    mesh.faces.push(tri);
                    mesh.uvs.push(tri.map(|k| uv[k as usize]));
                    mesh.normals.push(tri.map(|k| {
                        let n = nrm[k as usize];
                        [n.x as f32, n.y as f32, n.z as f32]
                    }));
                }
            }
        }
        mesh
    }

    /// A sphere of `radius` about the origin (longitude/latitude grid, spherical UVs).
    pub fn sphere(radius: f64, rings: usize, segments: usize, texture: Arc<Texture>) -> Self {
        Self::ellipsoid(Vec3::repeat(radius), rings, segments, texture)
    }

    /// An axis-aligned ellipsoid with semi-axes `radii` about the origin.
    pub fn ellipsoid(radii: Vec3, rings: usize, segments: usize, texture: Arc<Texture>) -> Self {
        Self::grid(segments, rings, texture, |s, t| {
            let (ph, th) = (s * std::f64::consts::TAU, t * std::f64::consts::PI);
            let d = Vec3::new(th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos());
            let p = d.component_mul(&radii);
            let n = d.component_div(&radii);
            (p, n, [s as f32, 1.0 - t as f32])
        })
    }

    /// A capsule along the x axis: a cylinder of `length` (between the cap centres) and `radius`
    /// with hemispherical caps, centred at the origin.
    pub fn capsule(length: f64, radius: f64, texture: Arc<Texture>) -> Self {
        let half = length / 2.0;
        // Profile parameter t: [0, 0.5] first hemisphere + cylinder half, [0.5, 1] mirrored.
        Self::grid(24, 16, texture, |s, t| {
            let ph = s * std::f64::consts::TAU;
            // Polar angle from -x: 0..pi, with the cylinder inserted at pi/2.
            let th = t * std::f64::consts::PI;
            let x_off = if t < 0.5 { -half } else { half };
            let d = Vec3::new(-th.cos(), th.sin() * ph.cos(), th.sin() * ph.sin());
            let p = d * radius + Vec3::new(x_off, 0.0, 0.0);
            (p, d, [s as f32, t as f32])
        })
    }
}

/// Which built-in object to make.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Builtin {
    /// A cereal box of 16 x 21 x 7 cm (x, y, z), every face printed differently.
    Box,
    /// A can of 6.8 cm diameter and 10 cm height about the object z axis: rotationally symmetric
    /// in shape, not in texture (a wrapped label with distinct caps).
    Can,
}

/// The object of a synthetic sequence: its render mesh (object frame, metres), plus the centre
/// and radius of its bounding sphere (used to place it and the occluders).
#[derive(Debug, Clone)]
pub struct SynthObject {
    /// `builtin:box`, `builtin:can` or the OBJ path.
    pub name: String,
    /// Geometry, UVs and texture in the object frame.
    pub mesh: RenderMesh,
    /// Centre of the axis-aligned bounds, object frame, metres.
    pub centre: Vec3,
    /// Radius of the bounding sphere about `centre`, metres.
    pub radius: f64,
    /// Things the caller should tell the user (e.g. rendering an OBJ untextured).
    pub warnings: Vec<String>,
}

impl SynthObject {
    fn from_mesh(name: String, mesh: RenderMesh, warnings: Vec<String>) -> Result<Self, String> {
        mesh.validate()?;
        let (lo, hi) = mesh.bounds().ok_or("mesh has no vertices")?;
        if mesh.faces.is_empty() {
            return Err("mesh has no faces".into());
        }
        let centre = (lo + hi) / 2.0;
        let radius = mesh
            .positions
            .iter()
            .map(|p| (p - centre).norm())
            .fold(0.0, f64::max);
        if radius.is_nan() || radius <= 1e-4 || radius >= 10.0 {
            return Err(format!(
                "object radius {radius} m is implausible (expected metres, 0.1 mm .. 10 m)"
            ));
        }
        Ok(Self {
            name,
            mesh,
            centre,
            radius,
            warnings,
        })
    }

    /// A built-in procedural object (deterministic: the same every time).
    pub fn builtin(which: Builtin) -> Self {
        let (name, mesh) = match which {
            Builtin::Box => ("builtin:box", builtin_box()),
            Builtin::Can => ("builtin:can", builtin_can()),
        };
        Self::from_mesh(name.to_string(), mesh, Vec::new())
            .expect("built-in meshes are valid by construction")
    }

    /// Loads a textured OBJ (with its MTL and `map_Kd` image). A missing texture is an error
    /// unless `untextured`, which renders a uniform grey and records a warning.
    pub fn load_obj(path: &Path, untextured: bool) -> Result<Self, SynthError> {
        let (mesh, warnings) = load_obj(path, untextured)?;
        Self::from_mesh(path.display().to_string(), mesh, warnings)
            .map_err(|r| SynthError::model(path, r))
    }
}

/// UV rectangle `[u0, v0, u1, v1]` of the texture cell `(col, row)` of a `cols x rows` atlas
/// (rows counted from the top of the image), inset by `inset` texels of a `size` texture.
fn cell_uv(col: usize, row: usize, cols: usize, rows: usize, size: usize, inset: f32) -> [f32; 4] {
    let e = inset / size as f32;
    let u0 = col as f32 / cols as f32 + e;
    let u1 = (col + 1) as f32 / cols as f32 - e;
    let v1 = 1.0 - row as f32 / rows as f32 - e;
    let v0 = 1.0 - (row + 1) as f32 / rows as f32 + e;
    [u0, v0, u1, v1]
}

const TEX: usize = 1024;

fn builtin_box() -> RenderMesh {
    let ext = Vec3::new(0.16, 0.21, 0.07);
    let h = ext / 2.0;
    let mut cv = Canvas::gradient(TEX, TEX, [0; 3], [0; 3]);
    let (cw, ch) = (TEX as f32 / 3.0, TEX as f32 / 2.0);
    for k in 0..6 {
        let (c, r) = ((k % 3) as f32, (k / 3) as f32);
        let reg = [c * cw, r * ch, (c + 1.0) * cw, (r + 1.0) * ch];
        cv.clip = reg.map(|x| x.round() as i64);
        feature_art(&mut cv, reg, 0xB0C5_0000 + k as u64, 1.0);
    }
    let tex = Arc::new(Texture::from_image(&cv.into_image()));
    // (normal, tangent a, tangent b, cell): faces +x -x +y -y +z -z.
    let axes = [
        (Vec3::x(), Vec3::y(), Vec3::z()),
        (-Vec3::x(), Vec3::z(), Vec3::y()),
        (Vec3::y(), Vec3::z(), Vec3::x()),
        (-Vec3::y(), Vec3::x(), Vec3::z()),
        (Vec3::z(), Vec3::x(), Vec3::y()),
        (-Vec3::z(), Vec3::y(), Vec3::x()),
    ];
    let mut out: Option<RenderMesh> = None;
    for (k, (n, a, b)) in axes.into_iter().enumerate() {
        let [u0, v0, u1, v1] = cell_uv(k % 3, k / 3, 3, 2, TEX, 3.0);
        let (ha, hb, hn) = (a.dot(&h).abs(), b.dot(&h).abs(), n.dot(&h).abs());
        let na = ((ha * 2.0 / 0.02).ceil() as usize).max(2);
        let nb = ((hb * 2.0 / 0.02).ceil() as usize).max(2);
        let face = RenderMesh::grid(na, nb, tex.clone(), |s, t| {
            let p = n * hn + a * ((2.0 * s - 1.0) * ha) + b * ((2.0 * t - 1.0) * hb);
            let uv = [u0 + (u1 - u0) * s as f32, v0 + (v1 - v0) * t as f32];
            (p, n, uv)
        });
        match &mut out {
            None => out = Some(face),
            Some(m) => m.append(face),
        }
    }
    out.expect("six faces").detect_closed()
}

fn builtin_can() -> RenderMesh {
    let (r, hh) = (0.034, 0.05);
    let mut cv = Canvas::gradient(TEX, TEX, [0; 3], [0; 3]);
    // Label: the top three quarters of the texture, wrapping around horizontally.
    let label_h = TEX as f32 * 0.75;
    cv.wrap_x = true;
    cv.clip = [0, 0, TEX as i64, label_h as i64];
    feature_art(&mut cv, [0.0, 0.0, TEX as f32, label_h], 0xCA4_0001, 1.0);
    // A large band and logo that make the label clearly non-symmetric.
    cv.rect(200.0, label_h * 0.5, 180.0, 60.0, 0.0, [200, 20, 30]);
    cv.ellipse(200.0, label_h * 0.5, 50.0, 40.0, 0.0, [250, 240, 60]);
    cv.wrap_x = false;
    // Caps: two square cells in the bottom quarter.
    let q = TEX as f32 / 4.0;
    for k in 0..2 {
        let reg = [k as f32 * q, label_h, (k + 1) as f32 * q, TEX as f32];
        cv.clip = reg.map(|x| x.round() as i64);
        feature_art(&mut cv, reg, 0xCA4_0010 + k as u64, 1.5);
        let (cx, cy) = (reg[0] + q / 2.0, label_h + q / 2.0);
        for ring in 0..3 {
            let rr = q * (0.46 - 0.06 * ring as f32);
            cv.ellipse(cx, cy, rr, rr, 0.0, [170 - 30 * ring as u8, 170, 175]);
            cv.ellipse(cx, cy, rr - 3.0, rr - 3.0, 0.0, [120, 122, 130]);
        }
        feature_art(
            &mut cv,
            [cx - q * 0.25, cy - q * 0.2, cx + q * 0.25, cy + q * 0.2],
            0xCA4_0020 + k as u64,
            1.5,
        );
    }
    let tex = Arc::new(Texture::from_image(&cv.into_image()));
    let tau = std::f64::consts::TAU;
    let mut side = RenderMesh::grid(96, 10, tex.clone(), |s, t| {
        let ph = s * tau;
        let p = Vec3::new(r * ph.cos(), r * ph.sin(), -hh + 2.0 * hh * t);
        let n = Vec3::new(ph.cos(), ph.sin(), 0.0);
        (p, n, [s as f32, 0.25 + 0.75 * t as f32])
    });
    for (k, sign) in [(0usize, 1.0f64), (1, -1.0)] {
        let cu = (k as f32 + 0.5) / 4.0;
        let cap = RenderMesh::grid(96, 6, tex.clone(), |s, t| {
            let ph = s * tau;
            let rad = r * t;
            let p = Vec3::new(rad * ph.cos(), rad * ph.sin() * sign, sign * hh);
            let n = Vec3::new(0.0, 0.0, sign);
            let uv = [
                cu + 0.115 * (t * ph.cos()) as f32,
                0.125 + 0.115 * (t * ph.sin()) as f32,
            ];
            (p, n, uv)
        });
        side.append(cap);
    }
    side.detect_closed()
}

/// Reads a textured OBJ through `sixdope_io::mesh::obj` (its MTL and `map_Kd` image). When the
/// texture is missing and `untextured` is set, reads it again without texture and returns the
/// reason as a warning. Normals are recomputed (area-weighted, welded across UV seams).
fn load_obj(path: &Path, untextured: bool) -> Result<(RenderMesh, Vec<String>), SynthError> {
    use sixdope_io::mesh::obj::{ObjOptions, read_textured_obj, read_textured_obj_with};
    let mut warnings = Vec::new();
    let tm = match read_textured_obj(path) {
        Ok(tm) => tm,
        Err(strict) => {
            if !untextured {
                return Err(SynthError::model(
                    path,
                    format!("{strict}; pass --untextured to render it in plain grey"),
                ));
            }
            let opts = ObjOptions {
                allow_untextured: true,
            };
            let tm = read_textured_obj_with(path, &opts)
                .map_err(|e| SynthError::model(path, e.to_string()))?;
            warnings.push(format!("{strict}; rendering untextured"));
            tm
        }
    };
    let faces = tm.mesh.faces.clone();
    let positions = tm.mesh.vertices.clone();
    let (texture, uvs): (Texture, Vec<[[f32; 2]; 3]>) = match &tm.texture {
        Some(img) if tm.uvs.len() == 3 * faces.len() => (
            Texture::from_image(img),
            tm.uvs.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
        ),
        Some(_) => {
            return Err(SynthError::model(
                path,
                format!(
                    "{} texture coordinates for {} faces (need 3 per face)",
                    tm.uvs.len(),
                    faces.len()
                ),
            ));
        }
        None => (
            Texture::solid([170, 170, 170]),
            vec![[[0.5, 0.5]; 3]; faces.len()],
        ),
    };
    if faces.is_empty() {
        return Err(SynthError::model(path, "no faces"));
    }
    let normals = welded_normals(&positions, &faces);
    Ok((
        RenderMesh {
            positions,
            faces,
            uvs,
            normals,
            texture: Arc::new(texture),
            closed: false,
        }
        .detect_closed(),
        warnings,
    ))
}

/// Area-weighted vertex normals, welded across vertices that share a position (UV seams), given
/// per face corner.
pub(crate) fn welded_normals(verts: &[Vec3], faces: &[[u32; 3]]) -> Vec<[[f32; 3]; 3]> {
    let key = |p: &Vec3| (p.x.to_bits(), p.y.to_bits(), p.z.to_bits());
    let mut slot: HashMap<(u64, u64, u64), usize> = HashMap::new();
    let ids: Vec<usize> = verts
        .iter()
        .map(|p| {
            let n = slot.len();
            *slot.entry(key(p)).or_insert(n)
        })
        .collect();
    let mut acc = vec![Vec3::zeros(); slot.len()];
    for f in faces {
        let [a, b, c] = f.map(|i| verts[i as usize]);
        let w = (b - a).cross(&(c - a));
        for &i in f {
            acc[ids[i as usize]] += w;
        }
    }
    faces
        .iter()
        .map(|f| {
            f.map(|i| {
                let n = acc[ids[i as usize]];
                let l = n.norm();
                let n = if l > 0.0 { n / l } else { n };
                [n.x as f32, n.y as f32, n.z as f32]
            })
        })
        .collect()
}

/// A plain RGB image from a texture-like closure (used by tests and the scene).
pub(crate) fn texture_from(img: Image<[u8; 3]>) -> Arc<Texture> {
    Arc::new(Texture::from_image(&img))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_are_closed_outward_and_sized() {
        for (b, ext) in [
            (Builtin::Box, Vec3::new(0.16, 0.21, 0.07)),
            (Builtin::Can, Vec3::new(0.068, 0.068, 0.10)),
        ] {
            let o = SynthObject::builtin(b);
            let (lo, hi) = o.mesh.bounds().unwrap();
            assert!(((hi - lo) - ext).norm() < 1e-9, "{b:?} {:?}", hi - lo);
            let m = o.mesh.trimesh();
            // Outward winding: the signed volume is positive and close to the solid's volume.
            let vol: f64 = (0..m.faces.len())
                .map(|i| {
                    let [a, b, c] = m.triangle(i);
                    a.dot(&b.cross(&c)) / 6.0
                })
                .sum();
            let expect = match b {
                Builtin::Box => ext.x * ext.y * ext.z,
                Builtin::Can => std::f64::consts::PI * 0.034f64.powi(2) * 0.1,
            };
            assert!((vol - expect).abs() < 0.01 * expect, "{b:?} {vol} {expect}");
            assert!(o.mesh.closed, "{b:?} should be detected as closed");
            for (i, n) in o.mesh.normals.iter().enumerate() {
                let g = m.face_normal(i);
                let avg = Vec3::new(
                    (n[0][0] + n[1][0] + n[2][0]) as f64,
                    (n[0][1] + n[1][1] + n[2][1]) as f64,
                    (n[0][2] + n[1][2] + n[2][2]) as f64,
                );
                assert!(g.dot(&avg) > 0.0, "{b:?} face {i}");
            }
        }
    }

    #[test]
    fn obj_reader_handles_quads_negative_indices_and_missing_textures() {
        let dir = tempfile::tempdir().unwrap();
        let obj = dir.path().join("q.obj");
        std::fs::write(
            &obj,
            "mtllib q.mtl\nv 0 0 0\nv 0.1 0 0\nv 0.1 0.1 0\nv 0 0.1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nf -4/1 -3/2 -2/3 -1/4\n",
        )
        .unwrap();
        // No MTL yet: an error that says what to do.
        let e = SynthObject::load_obj(&obj, false).unwrap_err().to_string();
        assert!(e.contains("q.mtl") && e.contains("--untextured"), "{e}");
        let o = SynthObject::load_obj(&obj, true).unwrap();
        assert_eq!(o.mesh.faces.len(), 2);
        assert!(!o.mesh.closed, "an open quad is not closed");
        assert_eq!(o.warnings.len(), 1);
        std::fs::write(dir.path().join("q.mtl"), "newmtl m\nmap_Kd tex.png\n").unwrap();
        let e = SynthObject::load_obj(&obj, false).unwrap_err().to_string();
        assert!(e.contains("tex.png") && e.contains("--untextured"), "{e}");
        image::RgbImage::from_pixel(4, 4, image::Rgb([9, 8, 7]))
            .save(dir.path().join("tex.png"))
            .unwrap();
        let o = SynthObject::load_obj(&obj, false).unwrap();
        assert_eq!(o.mesh.texture.size(), (4, 4));
        assert_eq!(o.mesh.uvs[0], [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]);
        // Normals of the flat quad point along +z.
        assert!(
            o.mesh
                .normals
                .iter()
                .flatten()
                .all(|n| (n[2] - 1.0).abs() < 1e-6)
        );
        std::fs::write(&obj, "v 0 0 0\nf 1 2 3\n").unwrap();
        let e = SynthObject::load_obj(&obj, true).unwrap_err().to_string();
        assert!(e.contains("q.obj"), "{e}");
        let e = SynthObject::load_obj(&dir.path().join("none.obj"), true).unwrap_err();
        assert!(e.to_string().contains("none.obj"));
    }
}
