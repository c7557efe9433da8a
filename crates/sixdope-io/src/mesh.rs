//! Meshes and model points, in the units stored in the file (the YCB models are in metres):
//!
//! - [`read_mesh`] picks the reader from the extension: Wavefront OBJ ([`obj`]), PLY in ascii
//!   and binary little/big endian ([`ply`], vertex colours kept when present) and STL ascii and
//!   binary ([`stl`], identical corners welded into shared vertices);
//! - [`read_textured_obj`] keeps an OBJ's texture coordinates and its `map_Kd` texture image;
//! - [`write_ply`] writes binary little-endian PLY (with vertex colours when the mesh has them);
//! - [`read_points_xyz`] reads `points.xyz` (one `x y z` per line), the ADD model points.

use std::path::Path;

use sixdope_geom::{TriMesh, Vec3};

use crate::IoError;
use crate::error::read_float_rows;

pub mod obj;
pub mod ply;
pub mod stl;

pub use obj::{ObjOptions, TexturedMesh, read_obj, read_textured_obj, read_textured_obj_with};
pub use ply::{read_ply, write_ply};
pub use stl::read_stl;

/// Reads a triangle mesh, choosing the format from the extension (`.obj`, `.ply`, `.stl`,
/// case-insensitive). Polygons are fan-triangulated; a file without faces is an error.
pub fn read_mesh(path: &Path) -> Result<TriMesh, IoError> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let mesh = match ext.as_str() {
        "obj" => read_obj(path)?,
        "ply" => read_ply(path)?,
        "stl" => read_stl(path)?,
        _ => {
            return Err(IoError::Invalid(format!(
                "{}: unknown mesh format (expected .obj, .ply or .stl)",
                path.display()
            )));
        }
    };
    if mesh.faces.is_empty() {
        return Err(IoError::malformed(path, "the mesh has no faces"));
    }
    Ok(mesh)
}

/// Checks a freshly read mesh (indices in range, finite vertices, colour count), naming the file.
pub(crate) fn validated(path: &Path, mesh: TriMesh) -> Result<TriMesh, IoError> {
    mesh.validate()
        .map_err(|e| IoError::malformed(path, e.to_string()))?;
    Ok(mesh)
}

/// Colour channel from a file value: floats in `[0, 1]` are scaled by 255, larger values are
/// taken as 0..255.
pub(crate) fn colour_channel(v: f64, unit_range: bool) -> u8 {
    let s = if unit_range { v * 255.0 } else { v };
    s.round().clamp(0.0, 255.0) as u8
}

/// Reads `points.xyz`: one point per line, the first three numbers of each line (metres).
pub fn read_points_xyz(path: &Path) -> Result<Vec<Vec3>, IoError> {
    let rows = read_float_rows(path)?;
    let mut pts = Vec::with_capacity(rows.len());
    for (i, r) in rows.iter().enumerate() {
        if r.len() < 3 {
            return Err(IoError::malformed(
                path,
                format!("point {} has {} numbers, expected 3", i + 1, r.len()),
            ));
        }
        pts.push(Vec3::new(r[0], r[1], r[2]));
    }
    if pts.is_empty() {
        return Err(IoError::malformed(path, "no points"));
    }
    Ok(pts)
}
