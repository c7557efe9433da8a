//! Pose files: one 4x4 homogeneous object-in-camera matrix `T_cam_obj` per text file (metres),
//! as YCBInEOAT, BundleSDF and FoundationPose write them; a folder of them holds one per frame stem.

use std::io::Write;
use std::path::{Path, PathBuf};

use sixdope_geom::{Mat4, ObjectInCamera};

use crate::IoError;
use crate::error::read_float_rows;

/// Reads one pose file: 4 rows of 4 numbers (a 3x4 file gets the row `0 0 0 1` appended).
pub fn read_pose(path: &Path) -> Result<ObjectInCamera, IoError> {
    let rows = read_float_rows(path)?;
    if rows.len() != 4 && rows.len() != 3 {
        return Err(IoError::malformed(
            path,
            format!("expected a 4x4 matrix, found {} rows", rows.len()),
        ));
    }
    let mut m = Mat4::identity();
    for (r, row) in rows.iter().enumerate() {
        if row.len() != 4 {
            return Err(IoError::malformed(
                path,
                format!("row {} has {} numbers, expected 4", r + 1, row.len()),
            ));
        }
        for (c, v) in row.iter().enumerate() {
            m[(r, c)] = *v;
        }
    }
    ObjectInCamera::from_matrix(&m).map_err(|e| IoError::malformed(path, e.to_string()))
}

/// Writes one pose file (4 rows, full precision) and flushes it to disk before returning, so a
/// tracker interrupted later keeps every pose it wrote.
pub fn write_pose(path: &Path, pose: &ObjectInCamera) -> Result<(), IoError> {
    let m = pose.to_matrix();
    let mut text = String::new();
    for r in 0..4 {
        let row: Vec<String> = (0..4).map(|c| format!("{:.18e}", m[(r, c)])).collect();
        text.push_str(&row.join(" "));
        text.push('\n');
    }
    let mut f = std::fs::File::create(path).map_err(|e| IoError::os(path, e))?;
    f.write_all(text.as_bytes())
        .and_then(|_| f.sync_data())
        .map_err(|e| IoError::os(path, e))
}

/// The `*.txt` files of a folder, sorted by stem (numerically when all stems are integers, such
/// as nanosecond timestamps or zero-padded frame numbers).
pub fn list_pose_files(dir: &Path) -> Result<Vec<(String, PathBuf)>, IoError> {
    list_files_with_ext(dir, &["txt"])
}

/// Every pose of a folder as `(stem, pose)`, sorted by stem.
pub fn read_pose_dir(dir: &Path) -> Result<Vec<(String, ObjectInCamera)>, IoError> {
    list_pose_files(dir)?
        .into_iter()
        .map(|(stem, p)| read_pose(&p).map(|pose| (stem, pose)))
        .collect()
}

/// Files of `dir` with one of the extensions (case-insensitive), as `(stem, path)` sorted by stem
/// (numeric order when every stem parses as an integer, else lexicographic).
pub fn list_files_with_ext(dir: &Path, exts: &[&str]) -> Result<Vec<(String, PathBuf)>, IoError> {
    if !dir.is_dir() {
        return Err(IoError::Missing {
            path: dir.to_path_buf(),
            hint: " (expected a folder)".into(),
        });
    }
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|e| IoError::os(dir, e))? {
        let entry = entry.map_err(|e| IoError::os(dir, e))?;
        let path = entry.path();
        let Some(ext) = path.extension().and_then(|e| e.to_str()) else {
            continue;
        };
        if !exts.iter().any(|x| x.eq_ignore_ascii_case(ext)) || !path.is_file() {
            continue;
        }
        let Some(stem) = path.file_stem().and_then(|s| s.to_str()) else {
            continue;
        };
        out.push((stem.to_string(), path));
    }
    sort_by_stem(&mut out);
    Ok(out)
}

/// Sorts `(stem, value)` pairs numerically when all stems are integers, else lexicographically.
pub fn sort_by_stem<T>(items: &mut [(String, T)]) {
    if items.iter().all(|(s, _)| s.parse::<u128>().is_ok()) {
        items.sort_by_key(|(s, _)| s.parse::<u128>().unwrap_or(0));
    } else {
        items.sort_by(|a, b| a.0.cmp(&b.0));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sixdope_geom::{Se3, Vec6};

    #[test]
    fn pose_round_trip_and_errors() {
        let dir = tempfile::tempdir().expect("tmp");
        let pose = ObjectInCamera::from_se3(Se3::exp(&Vec6::new(0.1, -0.2, 0.7, 0.3, 0.2, -0.1)));
        let p = dir.path().join("000001.txt");
        write_pose(&p, &pose).expect("write");
        let back = read_pose(&p).expect("read");
        assert!((back.to_matrix() - pose.to_matrix()).norm() < 1e-12);
        let bad = dir.path().join("bad.txt");
        std::fs::write(&bad, "1 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n").expect("write");
        let e = read_pose(&bad).expect_err("short row").to_string();
        assert!(e.contains("bad.txt") && e.contains("row 1"), "{e}");
        std::fs::write(&bad, "1 0 0 x\n").expect("write");
        assert!(
            read_pose(&bad)
                .expect_err("nan")
                .to_string()
                .contains("not a number")
        );
        let e = read_pose(&dir.path().join("nope.txt")).expect_err("missing");
        assert!(e.to_string().contains("does not exist"), "{e}");
    }

    #[test]
    fn stems_sort_numerically() {
        let mut v = vec![
            ("10".to_string(), ()),
            ("9".to_string(), ()),
            ("100".to_string(), ()),
        ];
        sort_by_stem(&mut v);
        let s: Vec<&str> = v.iter().map(|(s, _)| s.as_str()).collect();
        assert_eq!(s, ["9", "10", "100"]);
    }
}
