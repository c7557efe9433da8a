//! Ground truth of the synthesizer against closed forms: depth of a plane and a sphere, analytic
//! silhouettes, visible model vertices inside the mask, the full-occlusion window, determinism and
//! the written files read back.

#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns unwrap freely too

use std::sync::Arc;

use sixdope_geom::{Image, PinholeCamera, Se3, Vec3};
use sixdope_synth::raster::{Light, NO_SURFACE, RenderItem, render};
use sixdope_synth::scene::ID_OBJECT;
use sixdope_synth::{NoiseLevel, RenderMesh, SynthConfig, Synthesizer, Texture};

fn cam() -> PinholeCamera {
    PinholeCamera::new(600.0, 600.0, 319.5, 239.5, 640, 480).unwrap()
}

fn clean(model: &str, frames: usize) -> SynthConfig {
    SynthConfig {
        model: model.parse().unwrap(),
        frames,
        noise: NoiseLevel::None,
        speed_deg: 7.0,
        ..Default::default()
    }
}

#[test]
fn plane_depth_is_analytic() {
    // A tilted plane n . p = d through (0, 0, 0.7) with normal tilted 40 degrees.
    let c = cam();
    let n = Vec3::new(0.0, 40f64.to_radians().sin(), -40f64.to_radians().cos());
    let p0 = Vec3::new(0.0, 0.0, 0.7);
    let d = n.dot(&p0);
    let (a, b) = (Vec3::x(), n.cross(&Vec3::x()).normalize());
    let mesh = RenderMesh::grid(3, 3, Arc::new(Texture::solid([128; 3])), |s, t| {
        (
            p0 + a * (s - 0.5) * 1.2 + b * (t - 0.5) * 1.2,
            -n,
            [s as f32, t as f32],
        )
    });
    let out = render(
        &c,
        &[RenderItem {
            mesh: &mesh,
            pose: Se3::identity(),
            id: 9,
        }],
        &Light::default(),
    );
    let mut max_err: f64 = 0.0;
    let mut n_hit = 0;
    for v in 0..480 {
        for u in 0..640 {
            if out.ids[(u, v)] != 9 {
                continue;
            }
            let r = c.ray(u as f64, v as f64);
            let z = d / n.dot(&r);
            max_err = max_err.max((out.depth[(u, v)] as f64 - z).abs());
            n_hit += 1;
        }
    }
    println!("plane: {n_hit} pixels, max depth error {max_err:.3e} m");
    assert!(n_hit > 200_000, "{n_hit}");
    assert!(max_err < 0.5e-3, "max depth error {max_err} m");
    assert!(
        max_err < 1e-5,
        "planes should be exact to float precision: {max_err}"
    );
}

#[test]
fn sphere_depth_and_silhouette_are_analytic() {
    let c = cam();
    let (centre, r) = (Vec3::new(0.03, -0.02, 0.6), 0.08);
    let mesh = RenderMesh::sphere(r, 128, 256, Arc::new(Texture::solid([200; 3])));
    let out = render(
        &c,
        &[RenderItem {
            mesh: &mesh,
            pose: Se3::from_translation(centre),
            id: 1,
        }],
        &Light::default(),
    );
    let mut analytic = Image::filled(640, 480, false);
    let (mut checked, mut max_err) = (0usize, 0.0f64);
    for v in 0..480 {
        for u in 0..640 {
            // Ray p = s * dir: |s dir - c|^2 = r^2.
            let dir = c.ray(u as f64, v as f64);
            let (aa, bb, cc) = (
                dir.dot(&dir),
                -2.0 * dir.dot(&centre),
                centre.dot(&centre) - r * r,
            );
            let disc = bb * bb - 4.0 * aa * cc;
            if disc < 0.0 {
                continue;
            }
            analytic[(u, v)] = true;
            let s = (-bb - disc.sqrt()) / (2.0 * aa);
            let p = dir * s;
            // Away from the rim (normal within 85 degrees of the view ray) depth must match.
            let nrm = (p - centre).normalize();
            if nrm.dot(&(-p.normalize())) > 85f64.to_radians().cos() {
                assert_eq!(out.ids[(u, v)], 1, "{u},{v}");
                max_err = max_err.max((out.depth[(u, v)] as f64 - p.z).abs());
                checked += 1;
            }
        }
    }
    let mask = out.mask(1);
    let iou = mask.iou(&analytic);
    println!(
        "sphere: {checked} pixels checked, max depth error {max_err:.3e} m, silhouette IoU {iou:.5}"
    );
    assert!(
        checked as f64 > 0.95 * analytic.count() as f64,
        "{checked} of {}",
        analytic.count()
    );
    assert!(max_err < 0.5e-3, "max depth error {max_err} m");
    assert!(iou > 0.99, "IoU {iou}");
    assert_eq!(out.ids[(0, 0)], NO_SURFACE);
}

/// Convex hull test of the box silhouette: a box's image is the convex hull of its corners.
fn hull_mask(c: &PinholeCamera, pts: &[[f64; 2]]) -> Image<bool> {
    // Monotone chain hull.
    let mut p: Vec<[f64; 2]> = pts.to_vec();
    p.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut hull: Vec<[f64; 2]> = Vec::new();
    for pass in 0..2 {
        let start = hull.len();
        let it: Vec<[f64; 2]> = if pass == 0 {
            p.clone()
        } else {
            p.iter().rev().cloned().collect()
        };
        for q in it {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], q) <= 0.0
            {
                hull.pop();
            }
            hull.push(q);
        }
        hull.pop();
    }
    Image::from_fn(c.width, c.height, |u, v| {
        let q = [u as f64, v as f64];
        (0..hull.len()).all(|i| cross(hull[i], hull[(i + 1) % hull.len()], q) >= 0.0)
    })
}

#[test]
fn box_masks_match_analytic_silhouettes() {
    let s = Synthesizer::new(&clean("builtin:box", 40)).unwrap();
    let c = s.camera();
    let h = Vec3::new(0.08, 0.105, 0.035);
    for i in [0, 13, 27, 39] {
        let f = s.frame(i);
        let corners: Vec<[f64; 2]> = (0..8)
            .map(|k| {
                let p = Vec3::new(
                    if k & 1 == 0 { -h.x } else { h.x },
                    if k & 2 == 0 { -h.y } else { h.y },
                    if k & 4 == 0 { -h.z } else { h.z },
                );
                c.project(&f.pose.transform_point(&p)).unwrap()
            })
            .collect();
        let analytic = hull_mask(&c, &corners);
        let iou = f.mask.iou(&analytic);
        println!("box frame {i}: silhouette IoU {iou:.5}");
        assert!(iou > 0.99, "frame {i}: IoU {iou}");
        assert!(f.mask.count() > 5000, "frame {i}: {}", f.mask.count());
    }
}

/// Fraction of the visible mesh vertices (their depth matches the rendered depth within 3 mm)
/// that project into the mask, and how many were visible.
fn visible_vertices_in_mask(s: &Synthesizer, i: usize) -> (f64, usize) {
    let f = s.frame(i);
    let c = s.camera();
    let (mut vis, mut inside) = (0usize, 0usize);
    for v in &s.model_mesh().vertices {
        let p = f.pose.transform_point(v);
        let Some(uv) = c.project(&p) else { continue };
        let (x, y) = (uv[0].round(), uv[1].round());
        if x < 0.0 || y < 0.0 || x >= c.width as f64 || y >= c.height as f64 {
            continue;
        }
        let (x, y) = (x as usize, y as usize);
        let z = f.depth[(x, y)] as f64;
        if (z - p.z).abs() < 0.003 {
            vis += 1;
            inside += f.mask[(x, y)] as usize;
        }
    }
    (inside as f64 / vis.max(1) as f64, vis)
}

#[test]
fn gt_pose_projects_visible_vertices_into_the_mask() {
    let mut models = vec!["builtin:box".to_string(), "builtin:can".to_string()];
    match std::env::var("SIXDOPE_DATA") {
        Ok(d) => models.push(format!("{d}/models/005_tomato_soup_can/textured.obj")),
        Err(_) => eprintln!("SIXDOPE_DATA unset: skipping the YCB textured model"),
    }
    for m in models {
        let s = Synthesizer::new(&SynthConfig {
            occluders: 2,
            ..clean(&m, 60)
        })
        .unwrap();
        for i in [0, 20, 45] {
            let (frac, vis) = visible_vertices_in_mask(&s, i);
            println!(
                "{m} frame {i}: {vis} visible vertices, {:.2} % in the mask",
                100.0 * frac
            );
            assert!(vis > 50, "{m} frame {i}: only {vis} visible vertices");
            assert!(frac > 0.99, "{m} frame {i}: {frac} of {vis} inside");
        }
    }
}

#[test]
fn full_occlusion_window_hides_the_object() {
    let cfg = SynthConfig {
        full_occlusion: Some((20, 30)),
        ..clean("builtin:box", 45)
    };
    let s = Synthesizer::new(&cfg).unwrap();
    for i in 20..30 {
        assert_eq!(s.frame(i).mask.count(), 0, "frame {i}");
    }
    // Partly hidden while it slides in and out, free before and after.
    for i in [10, 13, 37, 40] {
        assert!(s.frame(i).mask.count() > 3000, "frame {i}");
    }
    let ramp_in = s.frame(17).mask.count();
    assert!(ramp_in < s.frame(13).mask.count(), "{ramp_in}");
}

#[test]
fn can_is_symmetric_in_shape_not_in_texture() {
    let s = Synthesizer::new(&clean("builtin:can", 1)).unwrap();
    let c = s.camera();
    let base = Se3::new(
        sixdope_geom::so3::exp(&Vec3::new(1.2, 0.0, 0.0)),
        Vec3::new(0.0, 0.0, 0.55),
    );
    let spin = Se3::new(
        sixdope_geom::so3::exp(&Vec3::new(0.0, 0.0, 1.7)),
        Vec3::zeros(),
    );
    let light = Light::default();
    let a = render(
        &c,
        &[RenderItem {
            mesh: &s.object().mesh,
            pose: base,
            id: 1,
        }],
        &light,
    );
    let b = render(
        &c,
        &[RenderItem {
            mesh: &s.object().mesh,
            pose: base * spin,
            id: 1,
        }],
        &light,
    );
    let (ma, mb) = (a.mask(1), b.mask(1));
    assert!(ma.iou(&mb) > 0.99, "{}", ma.iou(&mb));
    let mut diff = 0.0;
    let mut n = 0;
    for (k, (&x, &y)) in ma.as_slice().iter().zip(mb.as_slice()).enumerate() {
        if x && y {
            let (p, q) = (a.color.as_slice()[k], b.color.as_slice()[k]);
            diff += (0..3).map(|i| (p[i] - q[i]).abs()).sum::<f32>() / 3.0;
            n += 1;
        }
    }
    let mean = diff / n as f32;
    assert!(mean > 20.0, "texture looks the same after a spin: {mean}");
}

#[test]
fn motion_covers_the_view_sphere_and_speed_is_as_asked() {
    let cfg = SynthConfig {
        frames: 400,
        speed_deg: 3.0,
        noise: NoiseLevel::None,
        ..Default::default()
    };
    let s = Synthesizer::new(&cfg).unwrap();
    let cov = s.view_coverage();
    println!(
        "400 frames at 3 deg/frame: view-sphere coverage (25 deg) {:.1} %",
        100.0 * cov
    );
    assert!(cov > 0.85, "coverage {cov}");
    for i in 1..400 {
        let (a, b) = (s.pose(i - 1).unwrap(), s.pose(i).unwrap());
        let ang =
            sixdope_geom::so3::angle_between(&a.se3().rotation, &b.se3().rotation).to_degrees();
        assert!((ang - 3.0).abs() < 1e-6, "frame {i}: {ang}");
        let z = b.translation().norm();
        assert!(z > 0.5 && z < 0.8, "distance {z}");
    }
    // Pause-and-jerk: pauses (no motion) and jerks (4x).
    let pj = Synthesizer::new(&SynthConfig {
        motion: "pause-jerk".parse().unwrap(),
        ..cfg
    })
    .unwrap();
    let steps: Vec<f64> = (1..400)
        .map(|i| {
            let (a, b) = (pj.pose(i - 1).unwrap(), pj.pose(i).unwrap());
            sixdope_geom::so3::angle_between(&a.se3().rotation, &b.se3().rotation).to_degrees()
        })
        .collect();
    assert!(steps.iter().filter(|&&x| x < 1e-9).count() > 40);
    assert!(steps.iter().filter(|&&x| (x - 12.0).abs() < 1e-6).count() > 20);
}

#[test]
fn spin_turns_about_the_model_z_axis_with_a_slow_tilt() {
    let cfg = SynthConfig {
        frames: 300,
        speed_deg: 3.0,
        noise: NoiseLevel::None,
        motion: "spin".parse().unwrap(),
        ..Default::default()
    };
    assert_eq!(cfg.motion.to_string(), "spin");
    let s = Synthesizer::new(&cfg).unwrap();
    // World up in the camera frame.
    let up_cam = s.scene().t_cam_world.rotation * sixdope_geom::Vec3::y();
    let (mut spin, mut max_tilt, mut min_tilt) = (0.0f64, 0.0f64, 90.0f64);
    for i in 1..300 {
        let (a, b) = (*s.pose(i - 1).unwrap().se3(), *s.pose(i).unwrap().se3());
        // Relative rotation in the object frame: mostly about model z.
        let rel = a.rotation.transpose() * b.rotation;
        let w = sixdope_geom::so3::log(&rel);
        assert!(
            w.norm().to_degrees() < 3.6,
            "frame {i}: step {}",
            w.norm().to_degrees()
        );
        assert!(w.z.abs().to_degrees() > 2.4, "frame {i}: spin {w:?}");
        spin += w.z.abs().to_degrees();
        let axis = b.rotation * sixdope_geom::Vec3::z();
        let tilt = axis.dot(&up_cam).clamp(-1.0, 1.0).acos().to_degrees();
        max_tilt = max_tilt.max(tilt);
        min_tilt = min_tilt.min(tilt);
    }
    println!("spin {spin:.0} deg, tilt {min_tilt:.1}..{max_tilt:.1} deg");
    assert!(spin > 850.0 && spin < 910.0, "spin {spin}");
    assert!(
        max_tilt < 35.0 && max_tilt > 15.0,
        "tilt {min_tilt}..{max_tilt}"
    );
}

fn read_dir_bytes(dir: &std::path::Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    for sub in ["", "rgb", "depth", "masks", "annotated_poses"] {
        let d = dir.join(sub);
        let mut names: Vec<_> = std::fs::read_dir(&d)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.is_file())
            .collect();
        names.sort();
        for p in names {
            out.push((
                p.strip_prefix(dir).unwrap().display().to_string(),
                std::fs::read(&p).unwrap(),
            ));
        }
    }
    out
}

#[test]
fn same_seed_same_bytes_and_files_read_back() {
    let cfg = SynthConfig {
        frames: 6,
        width: 200,
        height: 150,
        occluders: 1,
        seed: 11,
        ..Default::default()
    };
    let (a, b, c) = (
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
    );
    let mut calls = Vec::new();
    let sum = sixdope_synth::generate(&cfg, a.path(), &mut |d, n| calls.push((d, n))).unwrap();
    assert_eq!(calls, (1..=6).map(|d| (d, 6)).collect::<Vec<_>>());
    assert_eq!(sum.frames, 6);
    sixdope_synth::generate(&cfg, b.path(), &mut |_, _| {}).unwrap();
    let (fa, fb) = (read_dir_bytes(a.path()), read_dir_bytes(b.path()));
    let names: Vec<&str> = fa.iter().map(|(n, _)| n.as_str()).collect();
    for want in [
        "cam_K.txt",
        "meta.json",
        "model.ply",
        "points.xyz",
        "rgb/000005.png",
        "depth/000000.png",
        "masks/000003.png",
        "annotated_poses/000005.txt",
    ] {
        assert!(names.contains(&want), "{want} missing from {names:?}");
    }
    assert_eq!(fa, fb, "same seed, different bytes");
    sixdope_synth::generate(
        &SynthConfig {
            seed: 12,
            ..cfg.clone()
        },
        c.path(),
        &mut |_, _| {},
    )
    .unwrap();
    assert_ne!(read_dir_bytes(c.path()), fa);
    // A folder that already holds frames is refused.
    let e = sixdope_synth::generate(&cfg, a.path(), &mut |_, _| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("already holds"), "{e}");

    // The sequence reads back through the YCBInEOAT reader equal to the in-memory frames.
    let s = Synthesizer::new(&cfg).unwrap();
    let seq = sixdope_io::open_sequence(a.path(), &sixdope_io::OpenOptions::default()).unwrap();
    assert_eq!(seq.len(), 6);
    assert_eq!(seq.camera(), s.camera());
    for i in 0..6 {
        let (r, f) = (seq.frame(i).unwrap(), s.frame(i));
        assert_eq!(r.stem, format!("{i:06}"));
        // Pose files hold 19 significant digits; the reader re-orthonormalises the rotation (an
        // SVD), which moves entries by a few units in the last place, never more.
        let gt = r.gt_pose.expect("annotated pose");
        let diff = (gt.to_matrix() - f.pose.to_matrix()).abs().max();
        assert!(diff < 1e-14, "frame {i}: {diff}");
        assert_eq!(r.rgb, f.rgb, "frame {i}");
        assert_eq!(r.mask.as_ref(), Some(&f.mask), "frame {i}");
        for (k, (&z, &zf)) in r
            .depth
            .as_slice()
            .iter()
            .zip(f.depth.as_slice())
            .enumerate()
        {
            assert_eq!(
                (z * 1000.0).round(),
                (zf * 1000.0).round(),
                "frame {i} pixel {k}"
            );
        }
    }
    let poses = sixdope_io::pose::read_pose_dir(&a.path().join("annotated_poses")).unwrap();
    assert_eq!(poses.len(), 6);
    let pts = sixdope_io::mesh::read_points_xyz(&a.path().join("points.xyz")).unwrap();
    assert_eq!(pts.len(), cfg.points);
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(a.path().join("meta.json")).unwrap()).unwrap();
    assert_eq!(meta["config"]["seed"], 11);
    assert_eq!(meta["config"]["model"], "builtin:box");
    // The PLY header matches the mesh.
    let ply = std::fs::read(a.path().join("model.ply")).unwrap();
    let head = String::from_utf8_lossy(&ply[..300]).to_string();
    let mesh = s.model_mesh();
    assert!(
        head.contains(&format!("element vertex {}", mesh.vertices.len())),
        "{head}"
    );
    assert!(head.contains(&format!("element face {}", mesh.faces.len())));
    let body = ply.len() - (head.find("end_header\n").unwrap() + 11);
    assert_eq!(body, mesh.vertices.len() * 12 + mesh.faces.len() * 13);
    let _ = ID_OBJECT;
}

#[test]
fn motion_blur_smears_colour_only_and_the_sequence_trait_matches() {
    let sharp = SynthConfig {
        frames: 4,
        speed_deg: 12.0,
        ..clean("builtin:box", 4)
    };
    let blurred = SynthConfig {
        blur_samples: 4,
        ..sharp.clone()
    };
    let (a, b) = (
        Synthesizer::new(&sharp).unwrap(),
        Synthesizer::new(&blurred).unwrap(),
    );
    let (fa, fb) = (a.frame(3), b.frame(3));
    assert_eq!(fa.depth, fb.depth);
    assert_eq!(fa.mask, fb.mask);
    assert_ne!(fa.rgb, fb.rgb);
    // Blur spreads the object's colour past its current silhouette (where it was a moment ago).
    let changed_outside = fa
        .mask
        .as_slice()
        .iter()
        .zip(fa.rgb.as_slice().iter().zip(fb.rgb.as_slice()))
        .filter(|(m, (p, q))| !**m && p != q)
        .count();
    assert!(changed_outside > 200, "{changed_outside}");
    // Frame 0 has no previous frame: no blur.
    assert_eq!(a.frame(0).rgb, b.frame(0).rgb);
    // The in-memory sequence is the synthesizer's frames.
    use sixdope_io::Sequence;
    let seq = sixdope_synth::SynthSequence::new(&blurred).unwrap();
    assert_eq!(seq.len(), 4);
    assert_eq!(seq.stem(3), Some("000003"));
    let f = seq.frame(3).unwrap();
    assert_eq!(f.rgb, fb.rgb);
    assert_eq!(f.gt_pose.unwrap(), fb.pose);
    assert!(seq.frame(4).is_err());
}

#[test]
fn back_face_culling_changes_nothing_visible() {
    let c = cam();
    for m in ["builtin:box", "builtin:can"] {
        let s = Synthesizer::new(&clean(m, 1)).unwrap();
        let closed = s.object().mesh.clone();
        assert!(closed.closed, "{m}");
        let open = RenderMesh {
            closed: false,
            ..closed.clone()
        };
        let pose = Se3::new(
            sixdope_geom::so3::exp(&Vec3::new(0.7, -0.4, 0.3)),
            Vec3::new(0.01, 0.02, 0.5),
        );
        let l = Light::default();
        let a = render(
            &c,
            &[RenderItem {
                mesh: &closed,
                pose,
                id: 1,
            }],
            &l,
        );
        let b = render(
            &c,
            &[RenderItem {
                mesh: &open,
                pose,
                id: 1,
            }],
            &l,
        );
        assert_eq!(a.ids, b.ids, "{m}");
        assert_eq!(a.depth, b.depth, "{m}");
        assert!(a.mask(1).count() > 5000);
    }
}
