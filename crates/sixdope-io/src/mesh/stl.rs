//! STL meshes, binary and ascii (units as stored). STL repeats every corner; identical corner
//! positions are welded into shared vertices, so the mesh is indexed like the others.

use std::collections::HashMap;
use std::path::Path;

use sixdope_geom::{TriMesh, Vec3};

use super::validated;
use crate::IoError;

struct Welder {
    map: HashMap<[u64; 3], u32>,
    vertices: Vec<Vec3>,
}

impl Welder {
    fn add(&mut self, p: [f64; 3]) -> u32 {
        // +0.0 and -0.0 weld together.
        let key = p.map(|c| (c + 0.0).to_bits());
        let n = self.vertices.len() as u32;
        *self.map.entry(key).or_insert_with(|| {
            self.vertices.push(Vec3::new(p[0], p[1], p[2]));
            n
        })
    }
}

/// Reads an STL file (binary when its size is `84 + 50 * triangles`, else ascii `solid`).
pub fn read_stl(path: &Path) -> Result<TriMesh, IoError> {
    let bytes = std::fs::read(path).map_err(|e| IoError::os(path, e))?;
    let mut w = Welder {
        map: HashMap::new(),
        vertices: Vec::new(),
    };
    let mut faces = Vec::new();
    let binary_count = (bytes.len() >= 84)
        .then(|| u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as usize)
        .filter(|&n| bytes.len() == 84 + 50 * n);
    if let Some(n) = binary_count {
        for t in 0..n {
            let rec = &bytes[84 + 50 * t..84 + 50 * (t + 1)];
            let f = |k: usize| {
                let o = 12 + 4 * k;
                f32::from_le_bytes([rec[o], rec[o + 1], rec[o + 2], rec[o + 3]]) as f64
            };
            let mut tri = [0u32; 3];
            for (c, slot) in tri.iter_mut().enumerate() {
                *slot = w.add([f(3 * c), f(3 * c + 1), f(3 * c + 2)]);
            }
            faces.push(tri);
        }
    } else {
        let text = std::str::from_utf8(&bytes).map_err(|_| {
            IoError::malformed(path, "neither a binary STL (size mismatch) nor ascii text")
        })?;
        if !text.trim_start().starts_with("solid") {
            return Err(IoError::malformed(
                path,
                "not an STL file (no `solid` and not binary-sized)",
            ));
        }
        let mut corners: Vec<u32> = Vec::new();
        for (i, line) in text.lines().enumerate() {
            let t: Vec<&str> = line.split_whitespace().collect();
            match t.first().copied() {
                Some("vertex") => {
                    let v: Vec<f64> = t[1..].iter().filter_map(|s| s.parse().ok()).collect();
                    if v.len() != 3 || t.len() != 4 {
                        return Err(IoError::malformed(
                            path,
                            format!("line {}: a vertex needs 3 numbers", i + 1),
                        ));
                    }
                    corners.push(w.add([v[0], v[1], v[2]]));
                }
                Some("endfacet") => {
                    if corners.len() != 3 {
                        return Err(IoError::malformed(
                            path,
                            format!("line {}: a facet with {} vertices", i + 1, corners.len()),
                        ));
                    }
                    faces.push([corners[0], corners[1], corners[2]]);
                    corners.clear();
                }
                _ => {}
            }
        }
    }
    validated(
        path,
        TriMesh {
            vertices: w.vertices,
            faces,
            vertex_colors: Vec::new(),
        },
    )
}
