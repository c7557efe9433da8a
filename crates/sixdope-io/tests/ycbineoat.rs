//! YCBInEOAT / YCB-V readers on fixtures written here, and on the shared data when
//! `SIXDOPE_DATA` is set.

#![allow(clippy::unwrap_used)] // tests unwrap freely, helpers included

use std::path::{Path, PathBuf};
use std::time::Instant;

use sixdope_geom::{Image, ObjectInCamera, PinholeCamera, Se3, Vec6};
use sixdope_io::image_io::{write_cam_k, write_depth_png_mm, write_mask_png, write_rgb_png};
use sixdope_io::pose::write_pose;
use sixdope_io::{Format, IoError, OpenOptions, open_sequence};

const W: usize = 16;
const H: usize = 12;
// Nanosecond-timestamp stems of different digit counts (numeric order != lexicographic order),
// with gaps.
const STEMS: [&str; 4] = ["999999999", "1000000000", "1000000033", "1000000100"];

fn camera() -> PinholeCamera {
    PinholeCamera::new(20.0, 21.0, 7.5, 5.5, W, H).unwrap()
}

fn pose(k: usize) -> ObjectInCamera {
    ObjectInCamera::from_se3(Se3::exp(&Vec6::new(
        0.01 * k as f64,
        0.0,
        0.5,
        0.0,
        0.1 * k as f64,
        0.0,
    )))
}

fn depth(k: usize) -> Image<f32> {
    Image::from_fn(W, H, |x, y| {
        if x == 0 {
            0.0
        } else {
            0.3 + 0.001 * (x + y + k) as f32
        }
    })
}

/// A YCBInEOAT folder: rgb as png for even frames and jpg for odd ones, depth, masks, poses.
fn fixture(dir: &Path) {
    for d in ["rgb", "depth", "masks", "annotated_poses"] {
        std::fs::create_dir_all(dir.join(d)).unwrap();
    }
    write_cam_k(&dir.join("cam_K.txt"), &camera()).unwrap();
    for (k, s) in STEMS.iter().enumerate() {
        let rgb = Image::from_fn(W, H, |x, y| [(x * 10) as u8, (y * 20) as u8, k as u8 * 50]);
        if k % 2 == 0 {
            write_rgb_png(&dir.join(format!("rgb/{s}.png")), &rgb).unwrap();
        } else {
            let buf: Vec<u8> = rgb.as_slice().iter().flatten().copied().collect();
            image::save_buffer(
                dir.join(format!("rgb/{s}.jpg")),
                &buf,
                W as u32,
                H as u32,
                image::ExtendedColorType::Rgb8,
            )
            .unwrap();
        }
        write_depth_png_mm(&dir.join(format!("depth/{s}.png")), &depth(k)).unwrap();
        let mask = Image::from_fn(W, H, |x, _| x >= 4 + k);
        write_mask_png(&dir.join(format!("masks/{s}.png")), &mask).unwrap();
        write_pose(&dir.join(format!("annotated_poses/{s}.txt")), &pose(k)).unwrap();
    }
}

#[test]
fn reads_frames_in_numeric_stem_order() {
    let t = tempfile::tempdir().unwrap();
    fixture(t.path());
    let seq = open_sequence(t.path(), &OpenOptions::default()).unwrap();
    assert_eq!(seq.len(), 4);
    assert_eq!(seq.camera(), camera());
    let stems: Vec<&str> = (0..4).map(|i| seq.stem(i).unwrap()).collect();
    assert_eq!(stems, STEMS);
    for (k, stem) in STEMS.iter().enumerate() {
        let f = seq.frame(k).unwrap();
        assert_eq!((f.index, f.stem.as_str()), (k, *stem));
        assert_eq!(f.rgb.size(), (W, H));
        if k % 2 == 0 {
            assert_eq!(f.rgb[(3, 2)], [30, 40, k as u8 * 50]);
        }
        let want = depth(k);
        for (a, b) in f.depth.as_slice().iter().zip(want.as_slice()) {
            assert!((a - b).abs() < 6e-4, "{a} {b}");
        }
        assert_eq!(f.depth[(0, 3)], 0.0);
        let m = f.mask.unwrap();
        assert_eq!(m.count(), (W - 4 - k) * H);
        let g = f.gt_pose.unwrap();
        assert!((g.to_matrix() - pose(k).to_matrix()).norm() < 1e-12);
        assert_eq!(seq.gt_pose(k), Some(g));
    }
    assert!(seq.frame(4).is_err());
}

#[test]
fn first_frame_mask_and_missing_depth_and_other_pose_dirs() {
    let t = tempfile::tempdir().unwrap();
    let d = t.path();
    fixture(d);
    // A folder with one mask: a first-frame mask, whatever its stem.
    std::fs::create_dir_all(d.join("first")).unwrap();
    std::fs::copy(
        d.join(format!("masks/{}.png", STEMS[0])),
        d.join("first/whatever.png"),
    )
    .unwrap();
    // Poses in a `poses_*` folder instead of annotated_poses/.
    std::fs::rename(d.join("annotated_poses"), d.join("poses_estimated")).unwrap();
    let opts = OpenOptions {
        masks_dir: Some(PathBuf::from("first")), // relative to the sequence folder
        ..Default::default()
    };
    let seq = open_sequence(d, &opts).unwrap();
    assert!(seq.frame(0).unwrap().mask.is_some());
    assert!(seq.frame(1).unwrap().mask.is_none());
    assert!(seq.gt_pose(3).is_some());
    // An rgb frame without depth is skipped (with a warning on stderr).
    std::fs::remove_file(d.join(format!("depth/{}.png", STEMS[1]))).unwrap();
    let seq = open_sequence(d, &opts).unwrap();
    assert_eq!(seq.len(), 3);
    assert_eq!(seq.stem(1), Some(STEMS[2]));
    // Two pose folders are ambiguous unless one is chosen.
    std::fs::create_dir_all(d.join("poses_other")).unwrap();
    let e = err(d, &opts);
    assert!(e.contains("several pose folders"), "{e}");
    let opts = OpenOptions {
        poses_dir: Some(d.join("poses_estimated")),
        ..opts
    };
    assert_eq!(open_sequence(d, &opts).unwrap().len(), 3);
}

fn err(d: &Path, opts: &OpenOptions) -> String {
    match open_sequence(d, opts) {
        Ok(_) => panic!("expected an error"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn bad_input_gives_one_clear_error() {
    let t = tempfile::tempdir().unwrap();
    let d = t.path();
    // Missing folder.
    let e = err(&d.join("nope"), &OpenOptions::default());
    assert!(e.contains("nope") && e.contains("does not exist"), "{e}");
    fixture(d);
    let opts = OpenOptions::default();
    // Missing given mask folder.
    let e = err(
        d,
        &OpenOptions {
            masks_dir: Some(d.join("no_masks")),
            ..Default::default()
        },
    );
    assert!(
        e.contains("no_masks") && e.contains("does not exist"),
        "{e}"
    );
    // A pose file count that does not match the frames.
    let extra = d.join("annotated_poses/2000000000.txt");
    write_pose(&extra, &pose(0)).unwrap();
    let e = err(d, &opts);
    assert!(
        e.contains("annotated_poses") && e.contains("5 pose files") && e.contains("2000000000"),
        "{e}"
    );
    std::fs::remove_file(&extra).unwrap();
    let gone = d.join(format!("annotated_poses/{}.txt", STEMS[2]));
    std::fs::remove_file(&gone).unwrap();
    let e = err(d, &opts);
    assert!(
        e.contains("3 pose files for 4 frames") && e.contains(STEMS[2]),
        "{e}"
    );
    // A malformed pose file.
    std::fs::write(&gone, "1 0 0 0\n0 1 0 0\n0 0 1\n0 0 0 1\n").unwrap();
    let e = err(d, &opts);
    assert!(
        e.contains(&format!("{}.txt", STEMS[2])) && e.contains("row 3"),
        "{e}"
    );
    write_pose(&gone, &pose(2)).unwrap();
    // A malformed cam_K.txt.
    std::fs::write(d.join("cam_K.txt"), "1 0 0\n0 1 0\n").unwrap();
    let e = err(d, &opts);
    assert!(e.contains("cam_K.txt") && e.contains("3x3"), "{e}");
    std::fs::remove_file(d.join("cam_K.txt")).unwrap();
    let e = err(d, &opts);
    assert!(
        e.contains("cam_K.txt") && e.contains("does not exist"),
        "{e}"
    );
    write_cam_k(&d.join("cam_K.txt"), &camera()).unwrap();
    // An unreadable image: opening works (lazy), decoding that frame names the file.
    let bad = d.join(format!("rgb/{}.jpg", STEMS[1]));
    std::fs::write(&bad, b"\xff\xd8\xff\xe0 not really a jpeg").unwrap();
    let seq = open_sequence(d, &opts).unwrap();
    let e = seq.frame(1).unwrap_err();
    assert!(matches!(e, IoError::Image { .. }), "{e:?}");
    assert!(e.to_string().contains(&format!("{}.jpg", STEMS[1])), "{e}");
    assert!(seq.frame(2).is_ok());
    // Wrong sizes: depth smaller than rgb; a mask of another size.
    write_depth_png_mm(
        &d.join(format!("depth/{}.png", STEMS[2])),
        &Image::filled(8, 6, 0.5),
    )
    .unwrap();
    let e = seq.frame(2).unwrap_err().to_string();
    assert!(
        e.contains(&format!("depth/{}.png", STEMS[2])) && e.contains("8x6"),
        "{e}"
    );
    write_mask_png(
        &d.join(format!("masks/{}.png", STEMS[3])),
        &Image::filled(W + 1, H, true),
    )
    .unwrap();
    let e = seq.frame(3).unwrap_err().to_string();
    assert!(
        e.contains(&format!("masks/{}.png", STEMS[3])) && e.contains("17x12"),
        "{e}"
    );
    // A folder of no known layout.
    let e = err(&d.join("rgb"), &opts);
    assert!(e.contains("cannot tell the dataset layout"), "{e}");
}

#[test]
fn ycbv_layout_needs_an_object() {
    let t = tempfile::tempdir().unwrap();
    let d = t.path();
    fixture(d);
    for o in ["002_can", "003_box"] {
        std::fs::create_dir_all(d.join("annotated_poses").join(o)).unwrap();
        std::fs::create_dir_all(d.join("masks").join(o)).unwrap();
        for (k, s) in STEMS.iter().enumerate() {
            std::fs::rename(
                d.join(format!("annotated_poses/{s}.txt")),
                d.join(format!("annotated_poses/{o}/{s}.txt")),
            )
            .or_else(|_| {
                write_pose(
                    &d.join(format!("annotated_poses/{o}/{s}.txt")),
                    &pose(k + 10),
                )
                .map_err(std::io::Error::other)
            })
            .unwrap();
            let mask = Image::from_fn(W, H, |x, _| x < 2 + k);
            write_mask_png(&d.join(format!("masks/{o}/{s}.png")), &mask).unwrap();
        }
    }
    assert_eq!(Format::detect(d).unwrap(), Format::Ycbv);
    let e = err(d, &OpenOptions::default());
    assert!(
        e.contains("--object") && e.contains("002_can, 003_box"),
        "{e}"
    );
    let e = err(
        d,
        &OpenOptions {
            object: Some("004_x".into()),
            ..Default::default()
        },
    );
    assert!(e.contains("004_x") && e.contains("002_can"), "{e}");
    let seq = open_sequence(
        d,
        &OpenOptions {
            object: Some("003_box".into()),
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(seq.len(), 4);
    let f = seq.frame(1).unwrap();
    assert_eq!(f.mask.unwrap().count(), 3 * H);
    assert!((f.gt_pose.unwrap().to_matrix() - pose(11).to_matrix()).norm() < 1e-12);
}

fn data() -> Option<PathBuf> {
    match std::env::var_os("SIXDOPE_DATA") {
        Some(p) => Some(PathBuf::from(p)),
        None => {
            eprintln!("skipping: SIXDOPE_DATA is not set");
            None
        }
    }
}

#[test]
fn mustard0_real_sequence() {
    let Some(data) = data() else { return };
    let dir = data.join("mustard0");
    let opts = OpenOptions {
        poses_dir: Some(PathBuf::from("poses_foundationpose")),
        ..Default::default()
    };
    let seq = open_sequence(&dir, &opts).unwrap();
    assert_eq!(seq.len(), 737);
    let c = seq.camera();
    assert!(
        (c.fx - 319.582).abs() < 0.01 && (c.fy - 417.1187).abs() < 0.01,
        "{c:?}"
    );
    assert!(
        (c.cx - 320.215).abs() < 0.01 && (c.cy - 244.349).abs() < 0.01,
        "{c:?}"
    );
    assert_eq!((c.width, c.height), (640, 480));
    // Timestamps sort numerically and strictly increase.
    let ts: Vec<u128> = (0..seq.len())
        .map(|i| seq.stem(i).unwrap().parse().unwrap())
        .collect();
    assert!(ts.windows(2).all(|w| w[0] < w[1]));
    assert!((0..seq.len()).all(|i| seq.gt_pose(i).is_some()));
    // The single poses_* folder is also found without being named.
    let auto = open_sequence(&dir, &OpenOptions::default()).unwrap();
    assert_eq!(auto.gt_pose(5), seq.gt_pose(5));
    let mut times = Vec::new();
    for i in [0, 1, 100, 368, 736] {
        let t0 = Instant::now();
        let f = seq.frame(i).unwrap();
        times.push(t0.elapsed().as_secs_f64() * 1e3);
        let valid: Vec<f32> = f
            .depth
            .as_slice()
            .iter()
            .copied()
            .filter(|&d| d > 0.0)
            .collect();
        assert!(
            valid.len() > 640 * 480 / 5,
            "frame {i}: {} valid depths",
            valid.len()
        );
        let (lo, hi) = valid
            .iter()
            .fold((f32::MAX, 0f32), |(a, b), &d| (a.min(d), b.max(d)));
        assert!(
            lo > 0.1 && hi <= 2.0 + 1e-6,
            "frame {i}: depth {lo}..{hi} m"
        );
        let m = f.mask.unwrap();
        assert!(m.count() > 1000, "frame {i}: mask {}", m.count());
        // The object (mask) lies where depth is 0.2..2 m, and the GT pose puts it there.
        let t = f.gt_pose.unwrap().translation();
        assert!(t.z > 0.2 && t.z < 2.0, "frame {i}: {t:?}");
        let mut ds: Vec<f32> = m
            .as_slice()
            .iter()
            .zip(f.depth.as_slice())
            .filter(|(b, d)| **b && **d > 0.0)
            .map(|(_, d)| *d)
            .collect();
        ds.sort_by(f32::total_cmp);
        let med = ds[ds.len() / 2] as f64;
        assert!(
            (med - t.z).abs() < 0.1,
            "frame {i}: depth {med} vs z {}",
            t.z
        );
    }
    eprintln!("mustard0 frame() times, ms: {times:?}");
    // The real first-frame-only mask.
    let live = OpenOptions {
        masks_dir: Some(PathBuf::from("masks_first_frame")),
        ..opts
    };
    let live_seq = open_sequence(&dir, &live).unwrap();
    let real = live_seq.frame(0).unwrap().mask.unwrap();
    assert!(live_seq.frame(1).unwrap().mask.is_none());
    // The data README: the rendered masks/ have IoU 0.915 with the real first-frame mask.
    let rendered = seq.frame(0).unwrap().mask.unwrap();
    let iou = real.iou(&rendered);
    assert!((iou - 0.915).abs() < 0.01, "IoU {iou}");
}

#[test]
fn ycbv_real_scenes_each_object() {
    let Some(data) = data() else { return };
    for scene in ["0000", "0001"] {
        let dir = data.join("ycbv").join(scene);
        let e = err(&dir, &OpenOptions::default());
        assert!(e.contains("--object"), "{e}");
        let objs: Vec<String> = std::fs::read_dir(dir.join("annotated_poses"))
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        assert!(!objs.is_empty());
        for o in objs {
            let opts = OpenOptions {
                object: Some(o.clone()),
                ..Default::default()
            };
            let seq = open_sequence(&dir, &opts).unwrap();
            assert_eq!(seq.len(), 20, "{scene}/{o}");
            assert!((seq.camera().fx - 1066.778).abs() < 0.01);
            for i in [0, 19] {
                let f = seq.frame(i).unwrap();
                let m = f.mask.expect("mask");
                assert!(m.count() > 100, "{scene}/{o} frame {i}: mask {}", m.count());
                // The GT pose projects the object origin near the mask.
                let t = f.gt_pose.unwrap().translation();
                let uv = f.camera.project(&t).unwrap();
                let (x0, y0, x1, y1) = m.bounding_box().unwrap();
                let pad = 40.0;
                assert!(
                    uv[0] > x0 as f64 - pad
                        && uv[0] < x1 as f64 + pad
                        && uv[1] > y0 as f64 - pad
                        && uv[1] < y1 as f64 + pad,
                    "{scene}/{o} frame {i}: origin at {uv:?}, mask box {:?}",
                    (x0, y0, x1, y1)
                );
                // Depth at mask pixels is close to the object's distance.
                let mut ds: Vec<f32> = m
                    .as_slice()
                    .iter()
                    .zip(f.depth.as_slice())
                    .filter(|(b, d)| **b && **d > 0.0)
                    .map(|(_, d)| *d)
                    .collect();
                ds.sort_by(f32::total_cmp);
                let med = ds[ds.len() / 2] as f64;
                assert!(
                    (med - t.z).abs() < 0.15,
                    "{scene}/{o} frame {i}: depth {med} vs z {}",
                    t.z
                );
            }
        }
    }
}
