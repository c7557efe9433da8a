//! PLY meshes, ascii and binary (little and big endian): the `vertex` element's `x y z` and
//! optional `red green blue` (integer 0..255, or float 0..1), and the `face` element's first
//! list property (`vertex_indices` or `vertex_index`), polygons fan-triangulated. Other elements
//! and properties are skipped. [`write_ply`] writes binary little endian.

use std::io::Write;
use std::path::Path;

use sixdope_geom::{TriMesh, Vec3};

use super::{colour_channel, validated};
use crate::IoError;
use crate::ply_header::{Element, Encoding, Header, Prop, Scalar};

/// Reads values one by one from an ascii or binary body.
struct Body<'a> {
    bytes: &'a [u8],
    pos: usize,
    enc: Encoding,
    path: &'a Path,
}

impl Body<'_> {
    fn err(&self, what: &str) -> IoError {
        IoError::malformed(self.path, format!("{what} (at byte {})", self.pos))
    }

    fn next(&mut self, ty: Scalar) -> Result<f64, IoError> {
        if self.enc == Encoding::Ascii {
            while self.pos < self.bytes.len() && self.bytes[self.pos].is_ascii_whitespace() {
                self.pos += 1;
            }
            let start = self.pos;
            while self.pos < self.bytes.len() && !self.bytes[self.pos].is_ascii_whitespace() {
                self.pos += 1;
            }
            if start == self.pos {
                return Err(self.err("file ends before all elements were read"));
            }
            let tok = std::str::from_utf8(&self.bytes[start..self.pos]).unwrap_or("");
            return tok
                .parse::<f64>()
                .map_err(|_| self.err(&format!("`{tok}` is not a number")));
        }
        let n = ty.size();
        let Some(b) = self.bytes.get(self.pos..self.pos + n) else {
            return Err(self.err("file ends before all elements were read"));
        };
        self.pos += n;
        let mut a = [0u8; 8];
        a[..n].copy_from_slice(b);
        if self.enc == Encoding::Be {
            a[..n].reverse();
        }
        Ok(ty.decode_le(&a))
    }
}

fn parse_header(path: &Path, bytes: &[u8]) -> Result<(Encoding, Vec<Element>, usize), IoError> {
    let h = Header::parse(bytes).map_err(|r| IoError::malformed(path, r))?;
    Ok((h.encoding, h.elements, h.body))
}

/// Reads a PLY mesh (metres as stored). A PLY with vertices but no `face` element reads as a
/// mesh without faces (a point cloud); [`super::read_mesh`] rejects that.
pub fn read_ply(path: &Path) -> Result<TriMesh, IoError> {
    let bytes = std::fs::read(path).map_err(|e| IoError::os(path, e))?;
    let (enc, elements, start) = parse_header(path, &bytes)?;
    let mut body = Body {
        bytes: &bytes,
        pos: start,
        enc,
        path,
    };
    let mut vertices = Vec::new();
    let mut colours = Vec::new();
    let mut faces = Vec::new();
    for el in &elements {
        let find = |n: &[&str]| {
            el.props.iter().position(|p| match p {
                Prop::Scalar(name, _) => n.contains(&name.as_str()),
                Prop::List(..) => false,
            })
        };
        let is_vertex = el.name == "vertex";
        let xyz = [find(&["x"]), find(&["y"]), find(&["z"])];
        let rgb = [
            find(&["red", "r", "diffuse_red"]),
            find(&["green", "g", "diffuse_green"]),
            find(&["blue", "b", "diffuse_blue"]),
        ];
        let has_rgb = rgb.iter().all(Option::is_some);
        let rgb_float = rgb.iter().flatten().any(|&i| match &el.props[i] {
            Prop::Scalar(_, t) => t.is_float(),
            Prop::List(..) => false,
        });
        if is_vertex && xyz.iter().any(Option::is_none) {
            return Err(IoError::malformed(path, "vertex element lacks x, y or z"));
        }
        // The face list: `vertex_indices` / `vertex_index`, else the element's first list.
        let face_list = (el.name == "face")
            .then(|| {
                let named = el.props.iter().position(|p| {
                    matches!(p, Prop::List(n, ..) if n == "vertex_indices" || n == "vertex_index")
                });
                named.or_else(|| el.props.iter().position(|p| matches!(p, Prop::List(..))))
            })
            .flatten();
        let mut vals = vec![0.0; el.props.len()];
        let mut poly: Vec<u32> = Vec::new();
        for _ in 0..el.count {
            for (k, p) in el.props.iter().enumerate() {
                match p {
                    Prop::Scalar(_, ty) => vals[k] = body.next(*ty)?,
                    Prop::List(_, cty, ity) => {
                        let n = body.next(*cty)?;
                        if !(0.0..=1e6).contains(&n) {
                            return Err(body.err(&format!("bad list length {n}")));
                        }
                        poly.clear();
                        for _ in 0..n as usize {
                            let v = body.next(*ity)?;
                            if Some(k) == face_list {
                                if v < 0.0 || v > u32::MAX as f64 || v.fract() != 0.0 {
                                    return Err(body.err(&format!("bad vertex index {v}")));
                                }
                                poly.push(v as u32);
                            }
                        }
                        if Some(k) == face_list {
                            if poly.len() < 3 {
                                return Err(body.err("a face has fewer than 3 vertices"));
                            }
                            for i in 1..poly.len() - 1 {
                                faces.push([poly[0], poly[i], poly[i + 1]]);
                            }
                        }
                    }
                }
            }
            if is_vertex {
                let [x, y, z] = xyz.map(|i| i.map(|i| vals[i]).unwrap_or(0.0));
                vertices.push(Vec3::new(x, y, z));
                if has_rgb {
                    colours.push(
                        rgb.map(|i| colour_channel(i.map(|i| vals[i]).unwrap_or(0.0), rgb_float)),
                    );
                }
            }
        }
    }
    validated(
        path,
        TriMesh {
            vertices,
            faces,
            vertex_colors: colours,
        },
    )
}

/// Writes a mesh as binary little-endian PLY: `float x y z` (metres, rounded to f32),
/// `uchar red green blue` when the mesh has vertex colours, and `list uchar int vertex_indices`.
pub fn write_ply(path: &Path, mesh: &TriMesh) -> Result<(), IoError> {
    mesh.validate()
        .map_err(|e| IoError::Invalid(format!("cannot write {}: {e}", path.display())))?;
    let colours = !mesh.vertex_colors.is_empty();
    let mut out = Vec::with_capacity(64 + mesh.vertices.len() * 15 + mesh.faces.len() * 13);
    let mut header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment written by sixdope\nelement vertex {}\n\
         property float x\nproperty float y\nproperty float z\n",
        mesh.vertices.len()
    );
    if colours {
        header.push_str("property uchar red\nproperty uchar green\nproperty uchar blue\n");
    }
    header.push_str(&format!(
        "element face {}\nproperty list uchar int vertex_indices\nend_header\n",
        mesh.faces.len()
    ));
    out.extend_from_slice(header.as_bytes());
    for (i, v) in mesh.vertices.iter().enumerate() {
        for c in v.iter() {
            out.extend_from_slice(&(*c as f32).to_le_bytes());
        }
        if colours {
            out.extend_from_slice(&mesh.vertex_colors[i]);
        }
    }
    for f in &mesh.faces {
        out.push(3);
        for &i in f {
            let i = i32::try_from(i).map_err(|_| {
                IoError::Invalid(format!(
                    "cannot write {}: vertex index {i} too large",
                    path.display()
                ))
            })?;
            out.extend_from_slice(&i.to_le_bytes());
        }
    }
    let mut file = std::fs::File::create(path).map_err(|e| IoError::os(path, e))?;
    file.write_all(&out).map_err(|e| IoError::os(path, e))
}
