//! Indexed triangle meshes: areas, normals, bounds, simple primitives, and area-uniform surface
//! sampling (used for ADD model points and Chamfer distance).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::{GeomError, Se3, Vec3};

/// An indexed triangle mesh (counter-clockwise faces seen from outside).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TriMesh {
    /// Vertex positions, metres.
    pub vertices: Vec<Vec3>,
    /// Triangles as vertex indices.
    pub faces: Vec<[u32; 3]>,
    /// Optional per-vertex RGB colours (empty when unknown).
    pub vertex_colors: Vec<[u8; 3]>,
}

impl TriMesh {
    /// Builds a mesh and checks that every face index is in range.
    pub fn new(vertices: Vec<Vec3>, faces: Vec<[u32; 3]>) -> Result<Self, GeomError> {
        let m = Self {
            vertices,
            faces,
            vertex_colors: Vec::new(),
        };
        m.validate()?;
        Ok(m)
    }

    /// Checks face indices, finiteness and colour count.
    pub fn validate(&self) -> Result<(), GeomError> {
        let n = self.vertices.len() as u32;
        if let Some(f) = self.faces.iter().find(|f| f.iter().any(|&i| i >= n)) {
            return Err(GeomError::Empty(format!(
                "face {f:?} indexes past the {n} vertices"
            )));
        }
        if self
            .vertices
            .iter()
            .any(|v| !v.iter().all(|c| c.is_finite()))
        {
            return Err(GeomError::Empty("mesh has a non-finite vertex".into()));
        }
        if !self.vertex_colors.is_empty() && self.vertex_colors.len() != self.vertices.len() {
            return Err(GeomError::Empty(
                "vertex colour count differs from vertex count".into(),
            ));
        }
        Ok(())
    }

    /// Corner positions of face `i`.
    pub fn triangle(&self, i: usize) -> [Vec3; 3] {
        let f = self.faces[i];
        [
            self.vertices[f[0] as usize],
            self.vertices[f[1] as usize],
            self.vertices[f[2] as usize],
        ]
    }

    /// Area of face `i`, square metres.
    pub fn face_area(&self, i: usize) -> f64 {
        let [a, b, c] = self.triangle(i);
        0.5 * (b - a).cross(&(c - a)).norm()
    }

    /// Total surface area, square metres.
    pub fn area(&self) -> f64 {
        (0..self.faces.len()).map(|i| self.face_area(i)).sum()
    }

    /// Unit normal of face `i` (zero for a degenerate face).
    pub fn face_normal(&self, i: usize) -> Vec3 {
        let [a, b, c] = self.triangle(i);
        let n = (b - a).cross(&(c - a));
        let l = n.norm();
        if l > 0.0 { n / l } else { Vec3::zeros() }
    }

    /// Area-weighted vertex normals.
    pub fn vertex_normals(&self) -> Vec<Vec3> {
        let mut n = vec![Vec3::zeros(); self.vertices.len()];
        for (i, f) in self.faces.iter().enumerate() {
            let [a, b, c] = self.triangle(i);
            let w = (b - a).cross(&(c - a));
            for &k in f {
                n[k as usize] += w;
            }
        }
        n.into_iter()
            .map(|v| {
                let l = v.norm();
                if l > 0.0 { v / l } else { v }
            })
            .collect()
    }

    /// Axis-aligned bounds `(min, max)` of the vertices (`None` when empty).
    pub fn bounds(&self) -> Option<(Vec3, Vec3)> {
        crate::cloud::bounds(&self.vertices)
    }

    /// The mesh moved by `t`.
    pub fn transformed(&self, t: &Se3) -> Self {
        Self {
            vertices: self.vertices.iter().map(|v| t.transform_point(v)).collect(),
            ..self.clone()
        }
    }

    /// `n` points sampled uniformly by area (deterministic for a seed), with their face indices.
    pub fn sample_surface(&self, n: usize, seed: u64) -> Result<Vec<(Vec3, usize)>, GeomError> {
        let mut cdf = Vec::with_capacity(self.faces.len());
        let mut acc = 0.0;
        for i in 0..self.faces.len() {
            acc += self.face_area(i);
            cdf.push(acc);
        }
        if acc.is_nan() || acc <= 0.0 {
            return Err(GeomError::Empty("mesh has no area to sample".into()));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        Ok((0..n)
            .map(|_| {
                let r = rng.random::<f64>() * acc;
                let i = cdf.partition_point(|&c| c < r).min(cdf.len() - 1);
                let [a, b, c] = self.triangle(i);
                let (r1, r2): (f64, f64) = (rng.random(), rng.random());
                let s = r1.sqrt();
                (a * (1.0 - s) + b * (s * (1.0 - r2)) + c * (s * r2), i)
            })
            .collect())
    }

    /// An axis-aligned box centred at the origin with the given full extents (metres).
    pub fn cuboid(extents: Vec3) -> Self {
        let h = extents * 0.5;
        let vertices = (0..8)
            .map(|i| {
                Vec3::new(
                    if i & 1 == 0 { -h.x } else { h.x },
                    if i & 2 == 0 { -h.y } else { h.y },
                    if i & 4 == 0 { -h.z } else { h.z },
                )
            })
            .collect();
        let faces = vec![
            [0, 2, 3],
            [0, 3, 1], // z-
            [4, 5, 7],
            [4, 7, 6], // z+
            [0, 1, 5],
            [0, 5, 4], // y-
            [2, 6, 7],
            [2, 7, 3], // y+
            [0, 4, 6],
            [0, 6, 2], // x-
            [1, 3, 7],
            [1, 7, 5], // x+
        ];
        Self {
            vertices,
            faces,
            vertex_colors: Vec::new(),
        }
    }

    /// A UV sphere of `radius` metres with `rings` latitude bands and `segments` longitudes.
    pub fn uv_sphere(radius: f64, rings: usize, segments: usize) -> Self {
        let rings = rings.max(2);
        let segments = segments.max(3);
        let mut vertices = vec![Vec3::new(0.0, 0.0, radius)];
        for r in 1..rings {
            let th = std::f64::consts::PI * r as f64 / rings as f64;
            for s in 0..segments {
                let ph = std::f64::consts::TAU * s as f64 / segments as f64;
                vertices.push(Vec3::new(
                    radius * th.sin() * ph.cos(),
                    radius * th.sin() * ph.sin(),
                    radius * th.cos(),
                ));
            }
        }
        vertices.push(Vec3::new(0.0, 0.0, -radius));
        let south = (vertices.len() - 1) as u32;
        let idx = |r: usize, s: usize| (1 + (r - 1) * segments + s % segments) as u32;
        let mut faces = Vec::new();
        for s in 0..segments {
            faces.push([0, idx(1, s), idx(1, s + 1)]);
            faces.push([south, idx(rings - 1, s + 1), idx(rings - 1, s)]);
        }
        for r in 1..rings - 1 {
            for s in 0..segments {
                let (a, b, c, d) = (idx(r, s), idx(r, s + 1), idx(r + 1, s), idx(r + 1, s + 1));
                faces.push([a, c, d]);
                faces.push([a, d, b]);
            }
        }
        Self {
            vertices,
            faces,
            vertex_colors: Vec::new(),
        }
    }

    /// A closed cylinder about the z axis, centred at the origin.
    pub fn cylinder(radius: f64, height: f64, segments: usize) -> Self {
        let segments = segments.max(3);
        let h = height * 0.5;
        let mut vertices = Vec::new();
        for s in 0..segments {
            let ph = std::f64::consts::TAU * s as f64 / segments as f64;
            vertices.push(Vec3::new(radius * ph.cos(), radius * ph.sin(), -h));
            vertices.push(Vec3::new(radius * ph.cos(), radius * ph.sin(), h));
        }
        let bottom = vertices.len() as u32;
        vertices.push(Vec3::new(0.0, 0.0, -h));
        vertices.push(Vec3::new(0.0, 0.0, h));
        let top = bottom + 1;
        let mut faces = Vec::new();
        for s in 0..segments {
            let a = (2 * s) as u32;
            let b = (2 * ((s + 1) % segments)) as u32;
            faces.push([a, b, b + 1]);
            faces.push([a, b + 1, a + 1]);
            faces.push([bottom, b, a]);
            faces.push([top, a + 1, b + 1]);
        }
        Self {
            vertices,
            faces,
            vertex_colors: Vec::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn areas_of_primitives() {
        let b = TriMesh::cuboid(Vec3::new(1.0, 2.0, 3.0));
        assert!((b.area() - 2.0 * (2.0 + 3.0 + 6.0)).abs() < 1e-12);
        // Outward normals: face normal points away from the centre.
        for i in 0..b.faces.len() {
            let [p, q, r] = b.triangle(i);
            assert!(b.face_normal(i).dot(&((p + q + r) / 3.0)) > 0.0, "face {i}");
        }
        let s = TriMesh::uv_sphere(1.0, 64, 128);
        assert!((s.area() - 4.0 * std::f64::consts::PI).abs() < 0.01);
        let c = TriMesh::cylinder(0.5, 2.0, 256);
        let expect = std::f64::consts::TAU * 0.5 * 2.0 + 2.0 * std::f64::consts::PI * 0.25;
        assert!((c.area() - expect).abs() < 0.01);
        for i in 0..c.faces.len() {
            let [p, q, r] = c.triangle(i);
            assert!(c.face_normal(i).dot(&((p + q + r) / 3.0)) > 0.0, "face {i}");
        }
    }

    #[test]
    fn sampling_is_uniform_by_area_and_on_surface() {
        let b = TriMesh::cuboid(Vec3::new(1.0, 1.0, 4.0));
        let pts = b.sample_surface(20000, 7).expect("area");
        // Side faces (x or y = +-0.5) hold 16 of the 18 square metres.
        let side = pts
            .iter()
            .filter(|(p, _)| (p.x.abs() - 0.5).abs() < 1e-9 || (p.y.abs() - 0.5).abs() < 1e-9)
            .count() as f64
            / pts.len() as f64;
        assert!((side - 16.0 / 18.0).abs() < 0.01, "{side}");
        assert_eq!(pts, b.sample_surface(20000, 7).expect("area"));
        assert!(TriMesh::default().sample_surface(10, 0).is_err());
        assert!(TriMesh::new(vec![Vec3::zeros()], vec![[0, 0, 1]]).is_err());
    }
}
