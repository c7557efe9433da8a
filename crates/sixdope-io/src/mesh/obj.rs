//! Wavefront OBJ: `v x y z [r g b]`, `vt u v`, `f` with `v`, `v/vt`, `v//vn` or `v/vt/vn`
//! corners (1-based, negative indices count back from the last vertex), polygons
//! fan-triangulated `(0, i, i + 1)`; `mtllib`/`usemtl` resolve the `map_Kd` texture of a
//! textured mesh. Normals, groups, lines and points are ignored.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use sixdope_geom::{Image, TriMesh, Vec3};

use super::{colour_channel, validated};
use crate::IoError;
use crate::error::read_text;
use crate::image_io::read_rgb;

/// An OBJ mesh with per-corner texture coordinates and its texture image.
#[derive(Debug, Clone)]
pub struct TexturedMesh {
    /// Positions (as stored, metres for the YCB models) and triangles.
    pub mesh: TriMesh,
    /// Texture coordinates, one per face corner (`uvs[3 * f + k]` is corner `k` of face `f`),
    /// in the OBJ convention kept as in the file: `u` to the right, `v` UP from the bottom row
    /// of the image; texel of `(u, v)` is at pixel `(u * width, (1 - v) * height)`. Empty when
    /// the file has no texture coordinates (only allowed with [`ObjOptions::allow_untextured`]).
    pub uvs: Vec<[f32; 2]>,
    /// The `map_Kd` image of the material, row 0 at the top as stored in the image file.
    pub texture: Option<Image<[u8; 3]>>,
    /// Where `texture` was read from.
    pub texture_path: Option<PathBuf>,
}

/// Options of [`read_textured_obj_with`].
#[derive(Debug, Clone, Copy, Default)]
pub struct ObjOptions {
    /// Accept a mesh without texture: no `mtllib`, a missing `.mtl` or texture file, no
    /// `map_Kd`, or no texture coordinates give `texture: None` (and maybe empty `uvs`) instead
    /// of an error. Off by default, so a texture that fails to load is never silently dropped.
    pub allow_untextured: bool,
}

struct Parsed {
    mesh: TriMesh,
    /// Per corner: index into `vts`, when the corner has one.
    corner_vt: Vec<Option<usize>>,
    vts: Vec<[f32; 2]>,
    mtllibs: Vec<String>,
    /// Materials named by `usemtl` before faces, in order of first use.
    used_materials: Vec<String>,
}

fn resolve(idx: &str, count: usize, what: &str, path: &Path, ln: usize) -> Result<usize, IoError> {
    let bad = |why: String| IoError::malformed(path, format!("line {ln}: {why}"));
    let i: i64 = idx
        .parse()
        .map_err(|_| bad(format!("`{idx}` is not a {what} index")))?;
    let r = if i > 0 {
        i - 1
    } else if i < 0 {
        count as i64 + i
    } else {
        return Err(bad(format!("{what} index 0 (OBJ indices start at 1)")));
    };
    if r < 0 || r as usize >= count {
        return Err(bad(format!(
            "{what} index {i} is out of range ({count} defined so far)"
        )));
    }
    Ok(r as usize)
}

fn parse(path: &Path) -> Result<Parsed, IoError> {
    let text = read_text(path)?;
    let mut vertices = Vec::new();
    let mut colours: Vec<Option<[f64; 3]>> = Vec::new();
    let mut vts = Vec::new();
    let mut faces = Vec::new();
    let mut corner_vt = Vec::new();
    let mut mtllibs = Vec::new();
    let mut used_materials: Vec<String> = Vec::new();
    let mut current_mtl: Option<String> = None;
    let mut poly: Vec<(usize, Option<usize>)> = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let ln = i + 1;
        let line = line.split('#').next().unwrap_or("").trim();
        let mut toks = line.split_whitespace();
        let Some(kw) = toks.next() else { continue };
        let nums = |toks: std::str::SplitWhitespace<'_>| -> Result<Vec<f64>, IoError> {
            toks.map(|t| {
                t.parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| {
                        IoError::malformed(path, format!("line {ln}: `{t}` is not a finite number"))
                    })
            })
            .collect()
        };
        match kw {
            "v" => {
                let v = nums(toks)?;
                if v.len() < 3 {
                    return Err(IoError::malformed(
                        path,
                        format!("line {ln}: a vertex needs 3 coordinates, found {}", v.len()),
                    ));
                }
                vertices.push(Vec3::new(v[0], v[1], v[2]));
                colours.push((v.len() >= 6).then(|| [v[3], v[4], v[5]]));
            }
            "vt" => {
                let v = nums(toks)?;
                if v.len() < 2 {
                    return Err(IoError::malformed(
                        path,
                        format!("line {ln}: a texture coordinate needs u and v"),
                    ));
                }
                vts.push([v[0] as f32, v[1] as f32]);
            }
            "f" => {
                poly.clear();
                for t in toks {
                    let mut parts = t.split('/');
                    let v = resolve(
                        parts.next().unwrap_or(""),
                        vertices.len(),
                        "vertex",
                        path,
                        ln,
                    )?;
                    let vt = match parts.next() {
                        Some(s) if !s.is_empty() => {
                            Some(resolve(s, vts.len(), "texture coordinate", path, ln)?)
                        }
                        _ => None,
                    };
                    poly.push((v, vt));
                }
                if poly.len() < 3 {
                    return Err(IoError::malformed(
                        path,
                        format!(
                            "line {ln}: a face needs at least 3 corners, found {}",
                            poly.len()
                        ),
                    ));
                }
                if let Some(m) = &current_mtl
                    && !used_materials.contains(m)
                {
                    used_materials.push(m.clone());
                }
                for k in 1..poly.len() - 1 {
                    let tri = [poly[0], poly[k], poly[k + 1]];
                    faces.push(tri.map(|c| c.0 as u32));
                    corner_vt.extend(tri.iter().map(|c| c.1));
                }
            }
            "mtllib" => mtllibs.push(line["mtllib".len()..].trim().to_string()),
            "usemtl" => current_mtl = Some(line["usemtl".len()..].trim().to_string()),
            _ => {}
        }
    }
    if vertices.len() > u32::MAX as usize {
        return Err(IoError::malformed(path, "too many vertices"));
    }
    let vertex_colors = if !colours.is_empty() && colours.iter().all(Option::is_some) {
        let c: Vec<[f64; 3]> = colours.into_iter().flatten().collect();
        let unit = c.iter().flatten().all(|&x| x <= 1.0);
        c.iter()
            .map(|v| v.map(|x| colour_channel(x, unit)))
            .collect()
    } else {
        Vec::new()
    };
    let mesh = validated(
        path,
        TriMesh {
            vertices,
            faces,
            vertex_colors,
        },
    )?;
    Ok(Parsed {
        mesh,
        corner_vt,
        vts,
        mtllibs,
        used_materials,
    })
}

/// Reads an OBJ as a plain mesh (texture coordinates and materials ignored; `v x y z r g b`
/// colours kept when every vertex has them, 0..1 floats scaled to 0..255).
pub fn read_obj(path: &Path) -> Result<TriMesh, IoError> {
    Ok(parse(path)?.mesh)
}

/// Reads a textured OBJ; any missing piece (texture coordinates, `.mtl`, `map_Kd`, texture
/// image) is an error naming the file. See [`read_textured_obj_with`] to accept untextured meshes.
pub fn read_textured_obj(path: &Path) -> Result<TexturedMesh, IoError> {
    read_textured_obj_with(path, &ObjOptions::default())
}

/// `map_Kd` of each material of a `.mtl` file (the last token of the line, so options such as
/// `-s 1 1 1` are skipped; file names with spaces are not supported).
fn read_mtl(path: &Path) -> Result<HashMap<String, String>, IoError> {
    let text = read_text(path)?;
    let mut out = HashMap::new();
    let mut current: Option<String> = None;
    for line in text.lines() {
        let line = line.split('#').next().unwrap_or("").trim();
        if let Some(name) = line.strip_prefix("newmtl") {
            current = Some(name.trim().to_string());
        } else if let Some(rest) = line.strip_prefix("map_Kd")
            && let (Some(m), Some(file)) = (&current, rest.split_whitespace().last())
        {
            out.insert(m.clone(), file.to_string());
        }
    }
    Ok(out)
}

/// Reads a textured OBJ. The texture is the `map_Kd` of the materials used by the faces,
/// resolved relative to the `.mtl` file, itself relative to the OBJ; several different
/// textures are not supported (error). With `opts.allow_untextured`, a missing texture gives
/// `texture: None` instead of an error; a corrupt texture image is always an error.
pub fn read_textured_obj_with(path: &Path, opts: &ObjOptions) -> Result<TexturedMesh, IoError> {
    let p = parse(path)?;
    let untextured = |why: String| -> Result<(), IoError> {
        if opts.allow_untextured {
            Ok(())
        } else {
            Err(IoError::malformed(
                path,
                format!("{why} (read it as an untextured mesh to go on without texture)"),
            ))
        }
    };
    let with_vt = p.corner_vt.iter().filter(|c| c.is_some()).count();
    let uvs = if with_vt == p.corner_vt.len() && !p.corner_vt.is_empty() {
        p.corner_vt
            .iter()
            .map(|c| c.map(|i| p.vts[i]).unwrap_or([0.0, 0.0]))
            .collect()
    } else if with_vt == 0 {
        untextured("no face has texture coordinates".into())?;
        Vec::new()
    } else {
        return Err(IoError::malformed(
            path,
            format!(
                "{} of {} face corners have no texture coordinate",
                p.corner_vt.len() - with_vt,
                p.corner_vt.len()
            ),
        ));
    };
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut maps: Vec<PathBuf> = Vec::new();
    if p.mtllibs.is_empty() {
        untextured("no mtllib line".into())?;
    }
    for lib in &p.mtllibs {
        let lib_path = dir.join(lib);
        let mtl = match read_mtl(&lib_path) {
            Ok(m) => m,
            Err(IoError::Missing { .. }) => {
                untextured(format!(
                    "material file {} does not exist",
                    lib_path.display()
                ))?;
                continue;
            }
            Err(e) => return Err(e),
        };
        let lib_dir = lib_path.parent().unwrap_or(dir);
        for m in &p.used_materials {
            if let Some(f) = mtl.get(m) {
                let t = lib_dir.join(f);
                if !maps.contains(&t) {
                    maps.push(t);
                }
            }
        }
        if p.used_materials.is_empty() {
            // Faces before any usemtl: take the library's only texture, if it has one.
            let mut all: Vec<&String> = mtl.values().collect();
            all.sort();
            all.dedup();
            if let [one] = all.as_slice() {
                maps.push(lib_dir.join(one));
            }
        }
    }
    if maps.len() > 1 {
        return Err(IoError::malformed(
            path,
            format!(
                "uses {} texture images ({}); only one is supported",
                maps.len(),
                maps.iter()
                    .map(|m| m.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        ));
    }
    let (texture, texture_path) = match maps.pop() {
        Some(t) if t.is_file() => (Some(read_rgb(&t)?), Some(t)),
        Some(t) => {
            untextured(format!("texture image {} does not exist", t.display()))?;
            (None, None)
        }
        None => {
            if !p.mtllibs.is_empty() {
                untextured("its materials have no map_Kd texture".into())?;
            }
            (None, None)
        }
    };
    Ok(TexturedMesh {
        mesh: p.mesh,
        uvs,
        texture,
        texture_path,
    })
}
