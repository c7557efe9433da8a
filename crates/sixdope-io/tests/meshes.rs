//! Mesh readers and writer on fixtures written here, and on the shared YCB models when
//! `SIXDOPE_DATA` is set.

#![allow(clippy::unwrap_used)] // tests unwrap freely, helpers included

use std::path::{Path, PathBuf};

use sixdope_geom::{Image, TriMesh, Vec3};
use sixdope_io::IoError;
use sixdope_io::image_io::write_rgb_png;
use sixdope_io::mesh::{
    ObjOptions, read_mesh, read_ply, read_textured_obj, read_textured_obj_with, write_ply,
};

fn same_mesh(a: &TriMesh, b: &TriMesh, tol: f64) {
    assert_eq!(a.faces, b.faces);
    assert_eq!(a.vertices.len(), b.vertices.len());
    for (p, q) in a.vertices.iter().zip(&b.vertices) {
        assert!((p - q).norm() <= tol, "{p:?} vs {q:?}");
    }
    assert_eq!(a.vertex_colors, b.vertex_colors);
}

/// A unit square (quad) plus a triangle, with negative indices and per-corner UVs.
const OBJ: &str = "# test\nmtllib m.mtl\nv 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 1 1 0 0 0 1\nv 0 1 0 1 1 1\n\
vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvn 0 0 1\nusemtl skin\nf 1/1/1 2/2/1 3/3/1 4/4/1\n\
v 0 0 1 0.5 0.5 0.5\nf -1/1 1/2 2/3\n";

fn write_obj(dir: &Path, with_texture: bool) -> PathBuf {
    let p = dir.join("a.obj");
    std::fs::write(&p, OBJ).unwrap();
    std::fs::write(
        dir.join("m.mtl"),
        "newmtl skin\nKd 1 1 1\nmap_Kd -s 1 1 1 tex/skin.png\n",
    )
    .unwrap();
    if with_texture {
        std::fs::create_dir_all(dir.join("tex")).unwrap();
        let tex = Image::from_fn(4, 2, |x, y| [x as u8 * 60, y as u8 * 200, 9]);
        write_rgb_png(&dir.join("tex/skin.png"), &tex).unwrap();
    }
    p
}

#[test]
fn obj_polygons_negative_indices_colours_and_uvs() {
    let t = tempfile::tempdir().unwrap();
    let p = write_obj(t.path(), true);
    let m = read_mesh(&p).unwrap();
    assert_eq!(m.vertices.len(), 5);
    assert_eq!(m.faces, vec![[0, 1, 2], [0, 2, 3], [4, 0, 1]]);
    assert!((m.area() - 1.5).abs() < 1e-12);
    assert_eq!(m.vertex_colors[1], [0, 255, 0]);
    assert_eq!(m.vertex_colors[4], [128, 128, 128]);
    let tm = read_textured_obj(&p).unwrap();
    assert_eq!(tm.mesh, m);
    assert_eq!(tm.uvs.len(), 9);
    assert_eq!(
        &tm.uvs[..6],
        &[[0., 0.], [1., 0.], [1., 1.], [0., 0.], [1., 1.], [0., 1.]]
    );
    assert_eq!(&tm.uvs[6..], &[[0., 0.], [1., 0.], [1., 1.]]);
    let tex = tm.texture.unwrap();
    assert_eq!(tex.size(), (4, 2));
    assert_eq!(tex[(3, 1)], [180, 200, 9]);
    assert!(tm.texture_path.unwrap().ends_with("tex/skin.png"));
}

#[test]
fn missing_texture_is_an_error_unless_allowed() {
    let t = tempfile::tempdir().unwrap();
    let p = write_obj(t.path(), false);
    let e = read_textured_obj(&p).unwrap_err().to_string();
    assert!(
        e.contains("a.obj") && e.contains("skin.png") && e.contains("does not exist"),
        "{e}"
    );
    let allow = ObjOptions {
        allow_untextured: true,
    };
    let tm = read_textured_obj_with(&p, &allow).unwrap();
    assert!(tm.texture.is_none() && tm.uvs.len() == 9);
    std::fs::remove_file(t.path().join("m.mtl")).unwrap();
    let e = read_textured_obj(&p).unwrap_err().to_string();
    assert!(e.contains("m.mtl") && e.contains("does not exist"), "{e}");
    assert!(
        read_textured_obj_with(&p, &allow)
            .unwrap()
            .texture
            .is_none()
    );
    // The plain reader never needs the material file.
    assert_eq!(read_mesh(&p).unwrap().faces.len(), 3);
    // No texture coordinates at all.
    let q = t.path().join("plain.obj");
    std::fs::write(&q, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    let e = read_textured_obj(&q).unwrap_err().to_string();
    assert!(
        e.contains("plain.obj") && e.contains("texture coordinates"),
        "{e}"
    );
    let tm = read_textured_obj_with(&q, &allow).unwrap();
    assert!(tm.uvs.is_empty() && tm.texture.is_none());
}

#[test]
fn malformed_obj_names_file_and_line() {
    let t = tempfile::tempdir().unwrap();
    let p = t.path().join("bad.obj");
    for (text, want) in [
        (
            "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n",
            "line 4: vertex index 4 is out of range",
        ),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", "index 0"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -4 1 2\n", "out of range"),
        ("v 0 0 nan\n", "line 1"),
        ("v 0 0\n", "3 coordinates"),
        ("v 0 0 0\nv 1 0 0\nf 1 2\n", "at least 3 corners"),
        ("v 0 0 0\n", "no faces"),
    ] {
        std::fs::write(&p, text).unwrap();
        let e = read_mesh(&p).unwrap_err().to_string();
        assert!(e.contains("bad.obj") && e.contains(want), "{text:?}: {e}");
    }
    let e = read_mesh(&t.path().join("x.3ds")).unwrap_err().to_string();
    assert!(
        e.contains("x.3ds") && e.contains("unknown mesh format"),
        "{e}"
    );
    let e = read_mesh(&t.path().join("none.ply"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("none.ply") && e.contains("does not exist"),
        "{e}"
    );
}

#[test]
fn ply_binary_round_trip_with_and_without_colours() {
    let t = tempfile::tempdir().unwrap();
    let mut m = TriMesh::uv_sphere(0.05, 6, 8);
    let p = t.path().join("s.ply");
    write_ply(&p, &m).unwrap();
    same_mesh(&read_mesh(&p).unwrap(), &m, 1e-8);
    m.vertex_colors = (0..m.vertices.len())
        .map(|i| [i as u8, 255 - i as u8, 7])
        .collect();
    write_ply(&p, &m).unwrap();
    same_mesh(&read_mesh(&p).unwrap(), &m, 1e-8);
    // Truncated body.
    let bytes = std::fs::read(&p).unwrap();
    std::fs::write(&p, &bytes[..bytes.len() - 5]).unwrap();
    let e = read_mesh(&p).unwrap_err().to_string();
    assert!(e.contains("s.ply") && e.contains("ends before"), "{e}");
    // Out-of-range face index.
    let mut bad = m.clone();
    bad.faces[0][0] = 999;
    assert!(write_ply(&p, &bad).is_err());
}

#[test]
fn ply_ascii_and_big_endian_with_extra_elements() {
    let t = tempfile::tempdir().unwrap();
    let p = t.path().join("a.ply");
    std::fs::write(
        &p,
        "ply\nformat ascii 1.0\ncomment x\nelement vertex 4\nproperty float x\nproperty float y\n\
         property float z\nproperty float nx\nproperty uchar red\nproperty uchar green\n\
         property uchar blue\nelement face 1\nproperty list uchar int vertex_indices\n\
         property int flags\nelement edge 1\nproperty int a\nproperty int b\nend_header\n\
         0 0 0 9 1 2 3\n1 0 0 9 4 5 6\n1 1 0 9 7 8 9\n0 1 0 9 10 11 12\n4 0 1 2 3 77\n0 1\n",
    )
    .unwrap();
    let m = read_mesh(&p).unwrap();
    assert_eq!(m.faces, vec![[0, 1, 2], [0, 2, 3]]);
    assert_eq!(m.vertex_colors[3], [10, 11, 12]);
    assert!((m.area() - 1.0).abs() < 1e-12);
    // The same square, binary big endian, double positions and float colours in 0..1.
    let mut b = b"ply\nformat binary_big_endian 1.0\nelement vertex 4\nproperty double x\n\
property double y\nproperty double z\nproperty float red\nproperty float green\n\
property float blue\nelement face 1\nproperty list uchar uint vertex_index\nend_header\n"
        .to_vec();
    for v in [[0., 0., 0.], [1., 0., 0.], [1., 1., 0.], [0., 1., 0.]] {
        for c in v {
            b.extend_from_slice(&f64::to_be_bytes(c));
        }
        for c in [1.0f32, 0.5, 0.0] {
            b.extend_from_slice(&c.to_be_bytes());
        }
    }
    b.push(4);
    for i in [0u32, 1, 2, 3] {
        b.extend_from_slice(&i.to_be_bytes());
    }
    let q = t.path().join("b.ply");
    std::fs::write(&q, &b).unwrap();
    let n = read_ply(&q).unwrap();
    assert_eq!(n.faces, m.faces);
    assert_eq!(n.vertices, m.vertices);
    assert_eq!(n.vertex_colors, vec![[255, 128, 0]; 4]);
    std::fs::write(&q, b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\nend_header\n\0\0\0\0")
        .unwrap();
    let e = read_ply(&q).unwrap_err().to_string();
    assert!(e.contains("b.ply") && e.contains("x, y or z"), "{e}");
}

fn stl_binary(tris: &[[Vec3; 3]]) -> Vec<u8> {
    let mut b = vec![0u8; 80];
    b.extend_from_slice(&(tris.len() as u32).to_le_bytes());
    for t in tris {
        b.extend_from_slice(&[0u8; 12]);
        for v in t {
            for c in v.iter() {
                b.extend_from_slice(&(*c as f32).to_le_bytes());
            }
        }
        b.extend_from_slice(&[0, 0]);
    }
    b
}

#[test]
fn stl_binary_and_ascii_weld_corners() {
    let t = tempfile::tempdir().unwrap();
    let cube = TriMesh::cuboid(Vec3::new(0.1, 0.2, 0.3));
    let tris: Vec<[Vec3; 3]> = (0..cube.faces.len()).map(|i| cube.triangle(i)).collect();
    let p = t.path().join("c.stl");
    std::fs::write(&p, stl_binary(&tris)).unwrap();
    let m = read_mesh(&p).unwrap();
    assert_eq!((m.vertices.len(), m.faces.len()), (8, 12));
    assert!((m.area() - cube.area()).abs() < 1e-6);
    let mut text = String::from("solid cube\n");
    for tri in &tris {
        text.push_str("facet normal 0 0 0\nouter loop\n");
        for v in tri {
            text.push_str(&format!("vertex {} {} {}\n", v.x, v.y, v.z));
        }
        text.push_str("endloop\nendfacet\n");
    }
    text.push_str("endsolid cube\n");
    let q = t.path().join("c_ascii.STL");
    std::fs::write(&q, &text).unwrap();
    let a = read_mesh(&q).unwrap();
    assert_eq!((a.vertices.len(), a.faces.len()), (8, 12));
    assert!((a.area() - cube.area()).abs() < 1e-12);
    std::fs::write(&q, "solid x\nfacet\nouter loop\nvertex 0 0 0\nvertex 1 0\n").unwrap();
    let e = read_mesh(&q).unwrap_err().to_string();
    assert!(e.contains("c_ascii.STL") && e.contains("line 5"), "{e}");
    std::fs::write(&q, [1u8, 2, 3]).unwrap();
    assert!(matches!(read_mesh(&q), Err(IoError::Malformed { .. })));
}

#[test]
fn shared_ycb_models() {
    let Some(data) = std::env::var_os("SIXDOPE_DATA").map(PathBuf::from) else {
        eprintln!("skipping: SIXDOPE_DATA is not set");
        return;
    };
    let models = data.join("models");
    let mut textured = 0;
    for e in std::fs::read_dir(&models).unwrap() {
        let dir = e.unwrap().path();
        let g = read_mesh(&dir.join("geometry.obj")).unwrap();
        assert!(
            g.vertices.len() > 100 && g.faces.len() > 100,
            "{}",
            dir.display()
        );
        let (lo, hi) = g.bounds().unwrap();
        let ext = hi - lo;
        assert!(
            ext.max() > 0.03 && ext.max() < 0.5 && ext.min() > 0.005,
            "{}: {ext:?}",
            dir.display()
        );
        assert!(g.area() > 1e-3, "{}", dir.display());
        let tp = dir.join("textured.obj");
        if !tp.exists() {
            continue;
        }
        textured += 1;
        let tm = read_textured_obj(&tp).unwrap();
        assert!(tm.mesh.faces.len() > 100);
        assert_eq!(tm.uvs.len(), 3 * tm.mesh.faces.len());
        assert!(tm.uvs.iter().flatten().all(|c| (-0.01..=1.01).contains(c)));
        let tex = tm.texture.unwrap();
        assert!(tex.width() >= 64 && tex.height() >= 64);
        // Both meshes are in the YCB-Video model frame: same box to a few millimetres.
        let (tlo, thi) = tm.mesh.bounds().unwrap();
        assert!(
            (tlo - lo).norm() < 0.01 && (thi - hi).norm() < 0.01,
            "{}",
            dir.display()
        );
        // Round trip through PLY.
        let t = tempfile::tempdir().unwrap();
        let p = t.path().join("m.ply");
        write_ply(&p, &g).unwrap();
        same_mesh(&read_mesh(&p).unwrap(), &g, 1e-6);
    }
    assert_eq!(textured, 10);
}
