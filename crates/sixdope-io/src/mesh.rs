//! Meshes and model points: `points.xyz` (one `x y z` per line, metres), and (to come) OBJ with
//! UVs and texture, PLY (ascii and binary) and STL.

use std::path::Path;

use sixdope_geom::Vec3;

use crate::IoError;
use crate::error::read_float_rows;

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
