//! Gaussian splats in the standard 2DGS PLY layout, so that models open in common splat viewers:
//! one `vertex` element with the float32 properties
//! `x y z nx ny nz f_dc_0 f_dc_1 f_dc_2 opacity scale_0 scale_1 rot_0 rot_1 rot_2 rot_3`, binary
//! little-endian. Opacity is stored as a logit, scales as natural logs (metres), the rotation as
//! a quaternion `(w, x, y, z)`; `f_dc_*` are degree-0 SH colour coefficients. Splats with
//! view-dependent colour also carry the nine degree-1 coefficients `f_rest_0..8` after
//! `f_dc_2`, in the 3DGS order (channel-major: `f_rest_{3 c + j}` is basis `j` of channel `c`).
//!
//! This crate does not depend on the rasterizer: [`GaussianPlyData`] is a plain structure of
//! arrays that `sixdope-splat` users convert to and from their model. Reading accepts the
//! properties in any order, `float` or `double`, and ignores extra properties (e.g.
//! `scale_2`); of a 3DGS file's `f_rest_*` of degree 2 or 3 (24 or 45 of them) it keeps the
//! degree-1 part. A missing property or a non-finite value is an error naming it.

use std::path::Path;

use crate::error::IoError;
use crate::ply_header::{Encoding, Header, Prop, Scalar};

/// Properties written, in this order (all float32).
pub const PROPERTIES: [&str; 16] = [
    "x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1",
    "rot_0", "rot_1", "rot_2", "rot_3",
];

/// Index of `f_dc_2` in [`PROPERTIES`]: the `f_rest_*` follow it.
const F_DC_2: usize = 8;

/// Splats as stored in the file (one entry per splat in every array).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GaussianPlyData {
    /// Centres `x y z`, metres.
    pub positions: Vec<[f32; 3]>,
    /// Normals `nx ny nz` (informative; viewers ignore them, readers may too).
    pub normals: Vec<[f32; 3]>,
    /// Degree-0 SH coefficients `f_dc_0..2`.
    pub f_dc: Vec<[f32; 3]>,
    /// Degree-1 SH coefficients `f_rest_0..8` (channel-major, as 3DGS stores them), or empty
    /// for view-independent colours (then no `f_rest_*` is written).
    pub f_rest: Vec<[f32; 9]>,
    /// Opacity logits.
    pub opacity: Vec<f32>,
    /// Log scales `scale_0 scale_1` (metres before the log).
    pub scales: Vec<[f32; 2]>,
    /// Quaternions `rot_0..3` = `(w, x, y, z)`.
    pub rotations: Vec<[f32; 4]>,
}

impl GaussianPlyData {
    /// Number of splats.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// `true` for no splats.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    fn check_lengths(&self) -> Result<(), String> {
        let n = self.positions.len();
        let lens = [
            ("normals", self.normals.len()),
            ("f_dc", self.f_dc.len()),
            ("opacity", self.opacity.len()),
            ("scales", self.scales.len()),
            ("rotations", self.rotations.len()),
        ];
        for (name, len) in lens {
            if len != n {
                return Err(format!("{name} has {len} entries but positions has {n}"));
            }
        }
        if !self.f_rest.is_empty() && self.f_rest.len() != n {
            return Err(format!(
                "f_rest has {} entries but positions has {n} (it must be empty or match)",
                self.f_rest.len()
            ));
        }
        Ok(())
    }

    /// The 16 values of splat `i` in [`PROPERTIES`] order.
    fn row(&self, i: usize) -> [f32; 16] {
        let (p, n, f, s, r) = (
            self.positions[i],
            self.normals[i],
            self.f_dc[i],
            self.scales[i],
            self.rotations[i],
        );
        [
            p[0],
            p[1],
            p[2],
            n[0],
            n[1],
            n[2],
            f[0],
            f[1],
            f[2],
            self.opacity[i],
            s[0],
            s[1],
            r[0],
            r[1],
            r[2],
            r[3],
        ]
    }
}

/// Encodes splats as a binary little-endian PLY file (header plus float32 records).
pub fn encode_gaussian_ply(data: &GaussianPlyData) -> Result<Vec<u8>, String> {
    data.check_lengths()?;
    let sh1 = !data.f_rest.is_empty();
    let mut out = Vec::with_capacity(600 + data.len() * 100);
    out.extend_from_slice(b"ply\nformat binary_little_endian 1.0\n");
    out.extend_from_slice(b"comment sixdope 2D Gaussian splats (2DGS layout)\n");
    out.extend_from_slice(format!("element vertex {}\n", data.len()).as_bytes());
    for (k, p) in PROPERTIES.iter().enumerate() {
        out.extend_from_slice(format!("property float {p}\n").as_bytes());
        if sh1 && k == F_DC_2 {
            for j in 0..9 {
                out.extend_from_slice(format!("property float f_rest_{j}\n").as_bytes());
            }
        }
    }
    out.extend_from_slice(b"end_header\n");
    for i in 0..data.len() {
        for (k, v) in data.row(i).into_iter().enumerate() {
            out.extend_from_slice(&v.to_le_bytes());
            if sh1 && k == F_DC_2 {
                for r in data.f_rest[i] {
                    out.extend_from_slice(&r.to_le_bytes());
                }
            }
        }
    }
    Ok(out)
}

/// Writes splats to `path` in the 2DGS PLY layout.
pub fn write_gaussian_ply(path: &Path, data: &GaussianPlyData) -> Result<(), IoError> {
    let bytes = encode_gaussian_ply(data)
        .map_err(|r| IoError::Invalid(format!("{}: {r}", path.display())))?;
    std::fs::write(path, bytes).map_err(|e| IoError::os(path, e))
}

/// Reads a Gaussian PLY file (see the module docs for what is accepted).
pub fn read_gaussian_ply(path: &Path) -> Result<GaussianPlyData, IoError> {
    let bytes = std::fs::read(path).map_err(|e| IoError::os(path, e))?;
    decode_gaussian_ply(&bytes).map_err(|r| IoError::malformed(path, r))
}

/// Decodes the bytes of a Gaussian PLY file; the error says what is wrong (without the path).
pub fn decode_gaussian_ply(bytes: &[u8]) -> Result<GaussianPlyData, String> {
    let header = Header::parse(bytes)?;
    let body = header.body;
    match header.encoding {
        Encoding::Le => {}
        other => {
            let name = if other == Encoding::Ascii {
                "ascii"
            } else {
                "binary_big_endian"
            };
            return Err(format!(
                "format `{name}` is not supported (Gaussian PLY files are binary_little_endian)"
            ));
        }
    }
    let vertex = match header.elements.first() {
        Some(e) if e.name == "vertex" => e,
        Some(e) => {
            return Err(format!(
                "element `{}` comes before `vertex`; only vertex data is supported",
                e.name
            ));
        }
        None => return Err("no `element vertex` in the header".into()),
    };
    let mut props: Vec<(String, Scalar)> = Vec::with_capacity(vertex.props.len());
    for p in &vertex.props {
        match p {
            Prop::Scalar(name, ty) => props.push((name.clone(), *ty)),
            Prop::List(name, ..) => {
                return Err(format!("list property `{name}` in the vertex element"));
            }
        }
    }
    let n = vertex.count;
    // Byte offset in a record and type of the property `want`.
    let offset_of = |want: &str| -> Result<(usize, Scalar), String> {
        let mut off = 0;
        for (name, ty) in &props {
            if name == want {
                return Ok((off, *ty));
            }
            off += ty.size();
        }
        Err(format!("missing vertex property `{want}`"))
    };
    let offsets = PROPERTIES
        .iter()
        .map(|want| offset_of(want))
        .collect::<Result<Vec<_>, _>>()?;
    // Degree-1 SH: f_rest_{c K + j}, j < 3, of the K coefficients per channel present.
    let n_rest = props
        .iter()
        .filter(|(name, _)| name.starts_with("f_rest_"))
        .count();
    let mut rest_offsets = Vec::new();
    if n_rest > 0 {
        if !matches!(n_rest, 9 | 24 | 45) {
            return Err(format!(
                "{n_rest} `f_rest_*` properties: SH of degree 1, 2 or 3 have 9, 24 or 45"
            ));
        }
        let per_channel = n_rest / 3;
        for c in 0..3 {
            for j in 0..3 {
                let name = format!("f_rest_{}", c * per_channel + j);
                let o = offset_of(&name)?;
                rest_offsets.push((name, o));
            }
        }
    }
    let stride: usize = props.iter().map(|(_, t)| t.size()).sum();
    let need = n.checked_mul(stride).ok_or("vertex count too large")?;
    if bytes.len() - body < need {
        return Err(format!(
            "truncated: {n} vertices of {stride} bytes need {need} bytes, file has {}",
            bytes.len() - body
        ));
    }
    let data = &bytes[body..body + need];
    let read =
        |rec: &[u8], off: usize, ty: Scalar| -> f64 { ty.decode_le(&rec[off..off + ty.size()]) };
    let mut out = GaussianPlyData {
        positions: Vec::with_capacity(n),
        normals: Vec::with_capacity(n),
        f_dc: Vec::with_capacity(n),
        f_rest: Vec::with_capacity(if rest_offsets.is_empty() { 0 } else { n }),
        opacity: Vec::with_capacity(n),
        scales: Vec::with_capacity(n),
        rotations: Vec::with_capacity(n),
    };
    for (i, rec) in data.chunks_exact(stride.max(1)).take(n).enumerate() {
        let mut v = [0f32; 16];
        for (k, &(off, ty)) in offsets.iter().enumerate() {
            let x = read(rec, off, ty) as f32;
            if !x.is_finite() {
                return Err(format!(
                    "vertex {i}: property `{}` is not finite ({x})",
                    PROPERTIES[k]
                ));
            }
            v[k] = x;
        }
        out.positions.push([v[0], v[1], v[2]]);
        out.normals.push([v[3], v[4], v[5]]);
        out.f_dc.push([v[6], v[7], v[8]]);
        out.opacity.push(v[9]);
        out.scales.push([v[10], v[11]]);
        out.rotations.push([v[12], v[13], v[14], v[15]]);
        if !rest_offsets.is_empty() {
            let mut r = [0f32; 9];
            for (k, (name, (off, ty))) in rest_offsets.iter().enumerate() {
                let x = read(rec, *off, *ty) as f32;
                if !x.is_finite() {
                    return Err(format!("vertex {i}: property `{name}` is not finite ({x})"));
                }
                r[k] = x;
            }
            out.f_rest.push(r);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(n: usize) -> GaussianPlyData {
        let mut d = GaussianPlyData::default();
        for i in 0..n {
            let f = i as f32;
            d.positions.push([f * 0.1, -f, 0.5 + f]);
            d.normals.push([0.0, 0.0, 1.0]);
            d.f_dc.push([f * 0.01, 0.2, -0.3]);
            d.opacity.push(1.5 - f);
            d.scales.push([-4.0, -5.0 + f * 0.1]);
            d.rotations.push([1.0, 0.1 * f, 0.0, -0.2]);
        }
        d
    }

    #[test]
    fn round_trip_through_a_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("splats.ply");
        let d = sample(7);
        write_gaussian_ply(&p, &d).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        let text = String::from_utf8_lossy(&bytes[..bytes.len().min(600)]);
        assert!(text.contains("format binary_little_endian 1.0"));
        assert!(text.contains("element vertex 7"));
        assert!(text.contains("property float scale_1\nproperty float rot_0"));
        // 16 float32 per splat after the header.
        let header_len = bytes
            .windows(11)
            .position(|w| w == b"end_header\n")
            .unwrap()
            + 11;
        assert_eq!(bytes.len() - header_len, 7 * 16 * 4);
        assert_eq!(read_gaussian_ply(&p).unwrap(), d);
        assert_eq!(
            read_gaussian_ply(&dir.path().join("none.ply"))
                .unwrap_err()
                .to_string(),
            format!("{} does not exist", dir.path().join("none.ply").display())
        );
    }

    /// Builds a file with the given properties (float unless a `double ` prefix) and values.
    fn custom(props: &[&str], rows: &[Vec<f64>]) -> Vec<u8> {
        let mut h = format!(
            "ply\nformat binary_little_endian 1.0\nelement vertex {}\n",
            rows.len()
        );
        for p in props {
            if let Some(name) = p.strip_prefix("double ") {
                h += &format!("property double {name}\n");
            } else {
                h += &format!("property float {p}\n");
            }
        }
        h += "element face 0\nproperty list uchar int vertex_indices\nend_header\n";
        let mut b = h.into_bytes();
        for r in rows {
            for (p, v) in props.iter().zip(r) {
                if p.starts_with("double ") {
                    b.extend_from_slice(&v.to_le_bytes());
                } else {
                    b.extend_from_slice(&(*v as f32).to_le_bytes());
                }
            }
        }
        b
    }

    #[test]
    fn accepts_other_orders_doubles_and_extra_properties() {
        let mut props: Vec<&str> = PROPERTIES.iter().rev().copied().collect();
        props.insert(3, "label");
        props.insert(0, "double scale_2");
        props[1] = "double rot_3";
        let row: Vec<f64> = (0..props.len()).map(|i| i as f64 * 0.5).collect();
        let d = decode_gaussian_ply(&custom(&props, std::slice::from_ref(&row))).unwrap();
        let val = |name: &str| {
            row[props
                .iter()
                .position(|p| p.trim_start_matches("double ") == name)
                .unwrap()] as f32
        };
        assert_eq!(d.rotations[0][3], val("rot_3"));
        assert_eq!(d.scales[0], [val("scale_0"), val("scale_1")]);
        assert_eq!(d.positions[0][0], val("x"));
        assert_eq!(d.opacity[0], val("opacity"));
    }

    #[test]
    fn degree_one_sh_round_trip_and_higher_degrees_keep_degree_one() {
        let mut d = sample(4);
        d.f_rest = (0..4)
            .map(|i| std::array::from_fn(|k| (i * 9 + k) as f32 * 0.01 - 0.1))
            .collect();
        let b = encode_gaussian_ply(&d).unwrap();
        let text = String::from_utf8_lossy(&b[..b.len().min(900)]);
        assert!(text.contains("f_dc_2\nproperty float f_rest_0\n"), "{text}");
        assert!(
            text.contains("f_rest_8\nproperty float opacity\n"),
            "{text}"
        );
        assert_eq!(decode_gaussian_ply(&b).unwrap(), d);
        // A degree-3 3DGS file: 15 coefficients per channel, degree 1 is the first 3 of each.
        let mut props: Vec<String> = PROPERTIES.iter().map(|p| p.to_string()).collect();
        props.extend((0..45).map(|j| format!("f_rest_{j}")));
        let names: Vec<&str> = props.iter().map(|p| p.as_str()).collect();
        let row: Vec<f64> = (0..names.len()).map(|i| i as f64).collect();
        let d3 = decode_gaussian_ply(&custom(&names, std::slice::from_ref(&row))).unwrap();
        let at = |j: usize| (16 + j) as f32;
        assert_eq!(
            d3.f_rest[0],
            [
                at(0),
                at(1),
                at(2),
                at(15),
                at(16),
                at(17),
                at(30),
                at(31),
                at(32)
            ]
        );
        // A count that is no SH layout, a non-finite coefficient, a length mismatch.
        let e = decode_gaussian_ply(&custom(&names[..21], &[vec![0.0; 21]])).unwrap_err();
        assert!(e.contains("5 `f_rest_*`"), "{e}");
        let mut bad = row.clone();
        bad[16 + 15] = f64::NAN;
        let e = decode_gaussian_ply(&custom(&names, &[bad])).unwrap_err();
        assert!(e.contains("`f_rest_15`"), "{e}");
        d.f_rest.pop();
        assert!(encode_gaussian_ply(&d).unwrap_err().contains("f_rest"));
    }

    #[test]
    fn missing_property_nan_and_truncation_are_named() {
        let props: Vec<&str> = PROPERTIES
            .iter()
            .copied()
            .filter(|p| *p != "scale_1")
            .collect();
        let e = decode_gaussian_ply(&custom(&props, &[vec![0.0; 15]])).unwrap_err();
        assert!(e.contains("missing vertex property `scale_1`"), "{e}");
        let mut row = vec![0.0; 16];
        row[9] = f64::NAN;
        let e = decode_gaussian_ply(&custom(&PROPERTIES, &[vec![0.0; 16], row])).unwrap_err();
        assert!(e.contains("vertex 1") && e.contains("`opacity`"), "{e}");
        let mut b = encode_gaussian_ply(&sample(3)).unwrap();
        b.truncate(b.len() - 5);
        assert!(decode_gaussian_ply(&b).unwrap_err().contains("truncated"));
        let ascii = b"ply\nformat ascii 1.0\nelement vertex 0\nend_header\n";
        assert!(decode_gaussian_ply(ascii).unwrap_err().contains("ascii"));
        assert!(decode_gaussian_ply(b"hello").is_err());
        // Through the file API the error names the file and the property.
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bad.ply");
        std::fs::write(&p, custom(&props, &[vec![0.0; 15]])).unwrap();
        let msg = read_gaussian_ply(&p).unwrap_err().to_string();
        assert!(msg.contains("bad.ply") && msg.contains("scale_1"), "{msg}");
        let mut d = sample(2);
        d.opacity.pop();
        assert!(write_gaussian_ply(&p, &d).is_err());
    }
}
