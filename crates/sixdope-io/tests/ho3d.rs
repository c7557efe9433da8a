//! The pickle reader on pickles assembled here byte by byte the way CPython and numpy write
//! them (Python 3 protocols 2 and 4, Python 2 protocol 2), and the HO3D_v3 reader on a fixture.

#![allow(clippy::unwrap_used)] // tests unwrap freely, helpers included

use std::path::Path;

use sixdope_geom::Image;
use sixdope_io::image_io::write_rgb_png;
use sixdope_io::pickle::{Value, parse_pickle};
use sixdope_io::sequence::ho3d::read_ho3d_meta;
use sixdope_io::{Format, OpenOptions, open_sequence};

/// `pickle.dumps(numpy.array([1.0, 2.0]), protocol=2)` under Python 3 / numpy 1.x, written out
/// opcode by opcode (memo gets included).
const ARRAY_PY3_P2: &[u8] = b"\x80\x02cnumpy.core.multiarray\n_reconstruct\nq\x00cnumpy\nndarray\nq\x01\
K\x00\x85q\x02c_codecs\nencode\nq\x03X\x01\x00\x00\x00bq\x04X\x06\x00\x00\x00latin1q\x05\x86q\x06\
Rq\x07\x87q\x08Rq\x09(K\x01K\x02\x85q\x0acnumpy\ndtype\nq\x0bX\x02\x00\x00\x00f8q\x0c\x89\x88\x87q\x0d\
Rq\x0e(K\x03X\x01\x00\x00\x00<q\x0fNNNJ\xff\xff\xff\xffJ\xff\xff\xff\xffK\x00tq\x10b\x89h\x03\
X\x11\x00\x00\x00\x00\x00\x00\x00\x00\x00\xc3\xb0?\x00\x00\x00\x00\x00\x00\x00@q\x11h\x05\x86q\x12\
Rq\x13tq\x14b.";

#[test]
fn literal_numpy_protocol2_array() {
    let v = parse_pickle(ARRAY_PY3_P2).unwrap();
    let Value::Array(a) = v else { panic!("{v:?}") };
    assert_eq!(
        (a.shape, a.data, a.dtype.as_str()),
        (vec![2], vec![1.0, 2.0], "f8")
    );
    // Every truncation is an error, never a panic.
    for n in 0..ARRAY_PY3_P2.len() {
        assert!(parse_pickle(&ARRAY_PY3_P2[..n]).is_err(), "prefix {n}");
    }
}

#[derive(Clone, Copy, PartialEq)]
enum Style {
    Py3P2,
    Py3P4,
    Py2P2,
}

/// Writes pickles opcode by opcode as CPython's pickler does for these types.
struct W {
    b: Vec<u8>,
    style: Style,
    memo: u32,
    numpy2: bool,
}

impl W {
    fn new(style: Style, numpy2: bool) -> Self {
        let proto = if style == Style::Py3P4 { 4 } else { 2 };
        let mut b = vec![0x80, proto];
        if style == Style::Py3P4 {
            // FRAME with a length (readers must skip it).
            b.push(0x95);
            b.extend_from_slice(&0u64.to_le_bytes());
        }
        W {
            b,
            style,
            memo: 0,
            numpy2,
        }
    }
    fn put(&mut self) {
        if self.style == Style::Py3P4 {
            self.b.push(0x94);
        } else if self.memo < 256 {
            self.b.extend_from_slice(&[b'q', self.memo as u8]);
        } else {
            self.b.push(b'r');
            self.b.extend_from_slice(&self.memo.to_le_bytes());
        }
        self.memo += 1;
    }
    fn str(&mut self, s: &str) {
        match self.style {
            Style::Py2P2 => self.raw_str8(s.as_bytes()),
            Style::Py3P4 if s.len() < 256 => {
                self.b.extend_from_slice(&[0x8c, s.len() as u8]);
                self.b.extend_from_slice(s.as_bytes());
            }
            _ => {
                self.b.push(b'X');
                self.b.extend_from_slice(&(s.len() as u32).to_le_bytes());
                self.b.extend_from_slice(s.as_bytes());
            }
        }
        self.put();
    }
    fn raw_str8(&mut self, s: &[u8]) {
        if s.len() < 256 {
            self.b.extend_from_slice(&[b'U', s.len() as u8]);
        } else {
            self.b.push(b'T');
            self.b.extend_from_slice(&(s.len() as u32).to_le_bytes());
        }
        self.b.extend_from_slice(s);
    }
    fn global(&mut self, m: &str, n: &str) {
        if self.style == Style::Py3P4 {
            self.str(m);
            self.str(n);
            self.b.push(0x93);
        } else {
            self.b.extend_from_slice(format!("c{m}\n{n}\n").as_bytes());
        }
        self.put();
    }
    fn bytes(&mut self, data: &[u8]) {
        match self.style {
            Style::Py2P2 => {
                self.raw_str8(data);
                self.put();
            }
            Style::Py3P2 => {
                self.global("_codecs", "encode");
                let latin1: String = data.iter().map(|&c| c as char).collect();
                self.str(&latin1);
                self.str("latin1");
                self.b.push(0x86);
                self.put();
                self.b.push(b'R');
                self.put();
            }
            Style::Py3P4 => {
                if data.len() < 256 {
                    self.b.extend_from_slice(&[b'C', data.len() as u8]);
                } else {
                    self.b.push(b'B');
                    self.b.extend_from_slice(&(data.len() as u32).to_le_bytes());
                }
                self.b.extend_from_slice(data);
                self.put();
            }
        }
    }
    fn int(&mut self, i: i32) {
        if (0..256).contains(&i) {
            self.b.extend_from_slice(&[b'K', i as u8]);
        } else {
            self.b.push(b'J');
            self.b.extend_from_slice(&i.to_le_bytes());
        }
    }
    fn boolean(&mut self, v: bool) {
        self.b.push(if v { 0x88 } else { 0x89 });
    }
    fn none(&mut self) {
        self.b.push(b'N');
    }
    fn tuple_of_ints(&mut self, v: &[usize]) {
        match v.len() {
            0 => self.b.push(b')'),
            1..=3 => {
                for &x in v {
                    self.int(x as i32);
                }
                self.b.push(0x84 + v.len() as u8);
            }
            _ => {
                self.b.push(b'(');
                for &x in v {
                    self.int(x as i32);
                }
                self.b.push(b't');
            }
        }
        self.put();
    }
    /// A numpy array: `_reconstruct(ndarray, (0,), b'b')`, then BUILD with
    /// `(1, shape, dtype, is_fortran, raw)`; `dtype` is `f4` or `f8`, little endian.
    fn array(&mut self, shape: &[usize], dtype: &str, c_order: &[f64], fortran: bool) {
        let core = if self.numpy2 {
            "numpy._core.multiarray"
        } else {
            "numpy.core.multiarray"
        };
        self.global(core, "_reconstruct");
        self.global("numpy", "ndarray");
        self.int(0);
        self.b.push(0x85);
        self.put();
        self.bytes(b"b");
        self.b.push(0x87);
        self.put();
        self.b.push(b'R');
        self.put();
        self.b.push(b'(');
        self.int(1);
        self.tuple_of_ints(shape);
        self.global("numpy", "dtype");
        self.str(dtype);
        if self.style == Style::Py2P2 {
            self.int(0);
            self.int(1);
        } else {
            self.boolean(false);
            self.boolean(true);
        }
        self.b.push(0x87);
        self.put();
        self.b.push(b'R');
        self.put();
        self.b.push(b'(');
        self.int(3);
        self.str("<");
        self.none();
        self.none();
        self.none();
        self.int(-1);
        self.int(-1);
        self.int(0);
        self.b.push(b't');
        self.put();
        self.b.push(b'b');
        self.boolean(fortran);
        let order: Vec<f64> = if fortran && shape.len() == 2 {
            let (r, c) = (shape[0], shape[1]);
            (0..r * c).map(|k| c_order[(k % r) * c + k / r]).collect()
        } else {
            c_order.to_vec()
        };
        let mut raw = Vec::new();
        for x in order {
            if dtype == "f4" {
                raw.extend_from_slice(&(x as f32).to_le_bytes());
            } else {
                raw.extend_from_slice(&x.to_le_bytes());
            }
        }
        self.bytes(&raw);
        self.b.push(b't');
        self.put();
        self.b.push(b'b');
    }
    fn finish(mut self) -> Vec<u8> {
        self.b.push(b'.');
        self.b
    }
}

/// An HO3D meta dict: `{'camMat': 3x3 f8, 'objRot': (3,1) f4, 'objTrans': (3,) f4 or None,
/// 'objName': str, 'handJoints3D': None, 'objLabel': 5}`.
fn meta(
    style: Style,
    numpy2: bool,
    cam: &[f64; 9],
    rot: [f64; 3],
    trans: Option<[f64; 3]>,
) -> Vec<u8> {
    let mut w = W::new(style, numpy2);
    w.b.push(b'}');
    w.put();
    w.b.push(b'(');
    w.str("camMat");
    w.array(&[3, 3], "f8", cam, style == Style::Py2P2);
    w.str("objRot");
    w.array(&[3, 1], "f4", &rot, false);
    w.str("objTrans");
    match trans {
        Some(t) => w.array(&[3], "f4", &t, false),
        None => w.none(),
    }
    w.str("objName");
    w.str("006_mustard_bottle");
    w.str("handJoints3D");
    w.none();
    w.str("objLabel");
    w.int(5);
    w.b.push(b'u');
    w.finish()
}

const CAM: [f64; 9] = [614.6, 0.0, 4.5, 0.0, 615.2, 3.25, 0.0, 0.0, 1.0];
const HALF_PI: f64 = std::f64::consts::FRAC_PI_2;

#[test]
fn ho3d_meta_in_every_pickle_style() {
    let t = tempfile::tempdir().unwrap();
    for (style, numpy2) in [
        (Style::Py3P2, false),
        (Style::Py3P4, false),
        (Style::Py3P4, true),
        (Style::Py2P2, false),
    ] {
        let bytes = meta(
            style,
            numpy2,
            &CAM,
            [0.0, 0.0, HALF_PI],
            Some([0.1, 0.2, -0.5]),
        );
        let v = parse_pickle(&bytes).unwrap();
        assert_eq!(
            v.get("objName"),
            Some(&Value::Str("006_mustard_bottle".into()))
        );
        assert_eq!(v.get("objLabel"), Some(&Value::Int(5)));
        assert_eq!(v.get("handJoints3D"), Some(&Value::None));
        let (shape, k) = v.get("camMat").unwrap().as_f64_array().unwrap();
        assert_eq!((shape, k.as_slice()), (vec![3, 3], CAM.as_slice()));
        let p = t.path().join("m.pkl");
        std::fs::write(&p, &bytes).unwrap();
        let m = read_ho3d_meta(&p).unwrap();
        assert_eq!(m.cam_mat[(0, 0)], 614.6);
        assert_eq!(m.cam_mat[(1, 2)], 3.25);
        // objRot = pi/2 about z: R = [[0,-1,0],[1,0,0],[0,0,1]]; OpenGL->OpenCV flips rows 1, 2.
        let want = [
            [0.0, -1.0, 0.0, 0.1],
            [-1.0, 0.0, 0.0, -0.2],
            [0.0, 0.0, -1.0, 0.5],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let g = m.gt_pose.unwrap().to_matrix();
        for (r, row) in want.iter().enumerate() {
            for (c, x) in row.iter().enumerate() {
                assert!((g[(r, c)] - x).abs() < 1e-6, "{r},{c}: {g}");
            }
        }
        let none = meta(style, numpy2, &CAM, [0.1, 0.0, 0.0], None);
        std::fs::write(&p, &none).unwrap();
        assert!(read_ho3d_meta(&p).unwrap().gt_pose.is_none());
    }
}

#[test]
fn pickle_errors_name_the_file() {
    let t = tempfile::tempdir().unwrap();
    let p = t.path().join("0003.pkl");
    std::fs::write(&p, b"\x80\x02}q\x00(X\x06\x00\x00\x00camMatq\x01").unwrap();
    let e = read_ho3d_meta(&p).unwrap_err().to_string();
    assert!(e.contains("0003.pkl") && e.contains("truncated"), "{e}");
    std::fs::write(&p, b"\x80\x02\xffx.").unwrap();
    let e = read_ho3d_meta(&p).unwrap_err().to_string();
    assert!(e.contains("0003.pkl") && e.contains("opcode 0xff"), "{e}");
    // A dict without camMat.
    std::fs::write(&p, b"\x80\x04}\x94.").unwrap();
    let e = read_ho3d_meta(&p).unwrap_err().to_string();
    assert!(e.contains("0003.pkl") && e.contains("camMat"), "{e}");
}

fn encode_ho3d_depth(m: f64) -> [u8; 3] {
    let units = (m / 0.000_124_986_647_279_001_77).round() as u32;
    [(units % 256) as u8, (units / 256) as u8, 0]
}

fn ho3d_fixture(d: &Path) {
    for s in ["rgb", "depth", "meta", "masks"] {
        std::fs::create_dir_all(d.join(s)).unwrap();
    }
    for k in 0..3 {
        let stem = format!("{k:04}");
        let rgb = Image::from_fn(10, 8, |x, y| [x as u8 * 20, y as u8 * 30, 100]);
        let buf: Vec<u8> = rgb.as_slice().iter().flatten().copied().collect();
        image::save_buffer(
            d.join(format!("rgb/{stem}.jpg")),
            &buf,
            10,
            8,
            image::ExtendedColorType::Rgb8,
        )
        .unwrap();
        let depth = Image::from_fn(10, 8, |x, _| {
            if x == 0 {
                [0, 0, 0]
            } else {
                encode_ho3d_depth(0.5 + 0.01 * k as f64)
            }
        });
        write_rgb_png(&d.join(format!("depth/{stem}.png")), &depth).unwrap();
        let trans = (k != 2).then_some([0.0, 0.0, -0.5 - 0.01 * k as f64]);
        let style = [Style::Py3P2, Style::Py3P4, Style::Py2P2][k];
        std::fs::write(
            d.join(format!("meta/{stem}.pkl")),
            meta(style, false, &CAM, [0.0, 0.0, 0.0], trans),
        )
        .unwrap();
    }
    sixdope_io::image_io::write_mask_png(
        &d.join("masks/0000.png"),
        &Image::from_fn(10, 8, |x, _| x > 4),
    )
    .unwrap();
}

#[test]
fn ho3d_sequence() {
    let t = tempfile::tempdir().unwrap();
    let d = t.path();
    ho3d_fixture(d);
    assert_eq!(Format::detect(d).unwrap(), Format::Ho3d);
    let seq = open_sequence(d, &OpenOptions::default()).unwrap();
    assert_eq!(seq.len(), 3);
    assert_eq!(seq.camera().fx, 614.6);
    for k in 0..3 {
        let f = seq.frame(k).unwrap();
        let want = 0.5 + 0.01 * k as f32;
        assert!(
            (f.depth[(5, 3)] - want).abs() < 1.3e-4,
            "{}",
            f.depth[(5, 3)]
        );
        assert_eq!(f.depth[(0, 3)], 0.0);
        match f.gt_pose {
            // Identity rotation, trans (0, 0, -z) in OpenGL: z in front of the OpenCV camera.
            Some(g) => {
                assert!(k < 2);
                let m = g.to_matrix();
                assert!((m[(2, 3)] - want as f64).abs() < 1e-6 && (m[(1, 1)] + 1.0).abs() < 1e-9);
            }
            None => assert_eq!(k, 2),
        }
        // One mask file: the first-frame mask.
        assert_eq!(f.mask.is_some(), k == 0);
    }
    // A frame without its meta file.
    std::fs::remove_file(d.join("meta/0001.pkl")).unwrap();
    let e = open_sequence(d, &OpenOptions::default())
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("0001.pkl") && e.contains("does not exist"),
        "{e}"
    );
    // A single-channel depth image is not HO3D depth.
    std::fs::write(
        d.join("meta/0001.pkl"),
        meta(Style::Py3P4, false, &CAM, [0.0; 3], None),
    )
    .unwrap();
    sixdope_io::image_io::write_mask_png(&d.join("depth/0001.png"), &Image::filled(10, 8, true))
        .unwrap();
    let seq = open_sequence(d, &OpenOptions::default()).unwrap();
    let e = seq.frame(1).unwrap_err().to_string();
    assert!(
        e.contains("depth/0001.png") && e.contains("RGB-encoded"),
        "{e}"
    );
}
