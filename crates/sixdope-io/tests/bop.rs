//! The BOP scene reader on a fixture written here (JSON, scaled depth, mask_visib).

#![allow(clippy::unwrap_used)] // tests unwrap freely, helpers included

use std::path::Path;

use sixdope_geom::Image;
use sixdope_io::image_io::{write_mask_png, write_rgb_png};
use sixdope_io::{Format, OpenOptions, open_sequence};

const W: u32 = 12;
const H: u32 = 9;

/// Raw depth values (units of 0.1 mm with depth_scale 0.1) written as a 16-bit PNG.
fn write_raw_depth(p: &Path, v: u16) {
    let buf: Vec<u8> = (0..W * H)
        .flat_map(|i| if i == 0 { 0u16 } else { v }.to_ne_bytes())
        .collect();
    image::save_buffer(p, &buf, W, H, image::ExtendedColorType::L16).unwrap();
}

/// Three images (ids 0, 1, 2): object 5 is instance 1 in image 0, instance 0 in image 1 and
/// absent from image 2; object 1 is in images 0 and 2.
fn fixture(d: &Path) {
    for s in ["rgb", "depth", "mask_visib"] {
        std::fs::create_dir_all(d.join(s)).unwrap();
    }
    let mut cams = serde_json::Map::new();
    let mut gts = serde_json::Map::new();
    let rz = [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0];
    let id = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    for im in 0..3u32 {
        let stem = format!("{im:06}");
        write_rgb_png(
            &d.join(format!("rgb/{stem}.png")),
            &Image::filled(W as usize, H as usize, [im as u8, 0, 0]),
        )
        .unwrap();
        write_raw_depth(&d.join(format!("depth/{stem}.png")), 5000 + 100 * im as u16);
        cams.insert(
            im.to_string(),
            serde_json::json!({"cam_K": [600.0, 0.0, 5.5, 0.0, 601.0, 4.0, 0.0, 0.0, 1.0], "depth_scale": 0.1}),
        );
        let one = serde_json::json!({"cam_R_m2c": id, "cam_t_m2c": [1.0, 2.0, 300.0], "obj_id": 1});
        let five = serde_json::json!({"cam_R_m2c": rz, "cam_t_m2c": [10.0, -20.0, 400.0 + im as f64], "obj_id": 5});
        let list = match im {
            0 => vec![one, five],
            1 => vec![five],
            _ => vec![one],
        };
        for i in 0..list.len() {
            let mask = Image::from_fn(W as usize, H as usize, |x, _| x < 1 + i + 3 * im as usize);
            write_mask_png(&d.join(format!("mask_visib/{stem}_{i:06}.png")), &mask).unwrap();
        }
        gts.insert(im.to_string(), serde_json::Value::Array(list));
    }
    std::fs::write(
        d.join("scene_camera.json"),
        serde_json::to_string(&cams).unwrap(),
    )
    .unwrap();
    std::fs::write(
        d.join("scene_gt.json"),
        serde_json::to_string(&gts).unwrap(),
    )
    .unwrap();
}

fn err(d: &Path, opts: &OpenOptions) -> String {
    open_sequence(d, opts).err().unwrap().to_string()
}

#[test]
fn bop_scene_per_object() {
    let t = tempfile::tempdir().unwrap();
    let d = t.path();
    fixture(d);
    assert_eq!(Format::detect(d).unwrap(), Format::Bop);
    let e = err(d, &OpenOptions::default());
    assert!(e.contains("--object") && e.contains("1, 5"), "{e}");
    let e = err(
        d,
        &OpenOptions {
            object: Some("7".into()),
            ..Default::default()
        },
    );
    assert!(
        e.contains("scene_gt.json") && e.contains("no object 7"),
        "{e}"
    );
    let seq = open_sequence(
        d,
        &OpenOptions {
            object: Some("obj_000005".into()),
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(seq.len(), 3);
    assert!(seq.name().ends_with("obj_000005"));
    let c = seq.camera();
    assert_eq!(
        (c.fx, c.fy, c.cx, c.cy, c.width, c.height),
        (600.0, 601.0, 5.5, 4.0, 12, 9)
    );
    for im in 0..3usize {
        let f = seq.frame(im).unwrap();
        // 5000 units of 0.1 mm = 0.5 m.
        let want = (5000 + 100 * im) as f32 * 0.1e-3;
        assert!((f.depth[(3, 3)] - want).abs() < 1e-6, "{}", f.depth[(3, 3)]);
        assert_eq!(f.depth[(0, 0)], 0.0);
        if im == 2 {
            assert!(f.gt_pose.is_none() && f.mask.is_none());
            continue;
        }
        let m = f.gt_pose.unwrap().to_matrix();
        assert!((m[(0, 3)] - 0.01).abs() < 1e-12 && (m[(1, 3)] + 0.02).abs() < 1e-12);
        assert!((m[(2, 3)] - (0.4 + 0.001 * im as f64)).abs() < 1e-12);
        assert!((m[(0, 1)] + 1.0).abs() < 1e-12 && (m[(1, 0)] - 1.0).abs() < 1e-12);
        // Object 5 is instance 1 of image 0 and instance 0 of image 1.
        let instance = if im == 0 { 1 } else { 0 };
        assert_eq!(
            f.mask.unwrap().count(),
            (1 + instance + 3 * im) * H as usize
        );
    }
    let seq = open_sequence(
        d,
        &OpenOptions {
            object: Some("1".into()),
            ..Default::default()
        },
    )
    .unwrap();
    assert!(seq.gt_pose(1).is_none());
    assert!((seq.gt_pose(2).unwrap().translation().z - 0.3).abs() < 1e-12);
}

#[test]
fn bop_bad_json_names_the_file() {
    let t = tempfile::tempdir().unwrap();
    let d = t.path();
    fixture(d);
    let opts = OpenOptions {
        object: Some("5".into()),
        ..Default::default()
    };
    let gt = std::fs::read_to_string(d.join("scene_gt.json")).unwrap();
    std::fs::write(d.join("scene_gt.json"), gt.replace("400.0", "\"x\"")).unwrap();
    let e = err(d, &opts);
    assert!(
        e.contains("scene_gt.json") && e.contains("cam_t_m2c"),
        "{e}"
    );
    std::fs::write(d.join("scene_gt.json"), &gt[..gt.len() / 2]).unwrap();
    let e = err(d, &opts);
    assert!(e.contains("scene_gt.json") && e.contains("EOF"), "{e}");
    std::fs::write(d.join("scene_gt.json"), gt).unwrap();
    let cams = std::fs::read_to_string(d.join("scene_camera.json")).unwrap();
    std::fs::write(
        d.join("scene_camera.json"),
        cams.replacen("\"1\":", "\"7\":", 1),
    )
    .unwrap();
    let e = err(d, &opts);
    assert!(
        e.contains("scene_camera.json") && e.contains("no entry for image 1"),
        "{e}"
    );
    std::fs::write(d.join("scene_camera.json"), cams.replace("0.1", "-1")).unwrap();
    let e = err(d, &opts);
    assert!(
        e.contains("scene_camera.json") && e.contains("depth_scale"),
        "{e}"
    );
}
