//! `mask::mask_from_box` on analytically ray-cast depth frames: a box standing on a tilted table,
//! a second object behind it reaching into the prompt box, sensor noise and dropouts. The mask
//! must match the exact silhouette.

#![allow(clippy::unwrap_used)]

use nalgebra::Vector3;
use sixdope_geom::{Image, PinholeCamera};
use sixdope_track::mask::{BoxMaskConfig, BoxMaskError, mask_from_box};

/// An oriented box: centre, unit axes, half sizes (metres, camera frame).
struct Obb {
    c: Vector3<f64>,
    axes: [Vector3<f64>; 3],
    half: [f64; 3],
}

impl Obb {
    /// Ray parameter of the first hit of the ray `t * r` from the camera centre (slab method).
    fn hit(&self, r: &Vector3<f64>) -> Option<f64> {
        let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
        for (a, &hs) in self.axes.iter().zip(&self.half) {
            let o = -a.dot(&self.c);
            let d = a.dot(r);
            if d.abs() < 1e-12 {
                if o.abs() > hs {
                    return None;
                }
                continue;
            }
            let (mut ta, mut tb) = ((-hs - o) / d, (hs - o) / d);
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            t0 = t0.max(ta);
            t1 = t1.min(tb);
        }
        (t0 <= t1 && t0 > 0.0).then_some(t0)
    }
}

/// Small deterministic hash in [0, 1).
fn hash(x: usize, y: usize, s: u64) -> f64 {
    let mut v = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ s.wrapping_mul(0x1656_67B1_9E37_79F9);
    v ^= v >> 33;
    v = v.wrapping_mul(0xFF51_AFD7_ED55_8CCD);
    v ^= v >> 33;
    (v >> 11) as f64 / (1u64 << 53) as f64
}

/// Depth image, the target's exact mask, and the target's tight bounding box.
fn scene(noise_m: f64, dropout: f64, yaw: f64) -> (Image<f32>, Image<bool>, PinholeCamera) {
    let cam = PinholeCamera::new(600.0, 600.0, 319.5, 239.5, 640, 480).unwrap();
    // Table: camera 0.5 m above it, looking down 35 degrees; `up` is the table normal.
    let tilt = 35f64.to_radians();
    let up = Vector3::new(0.0, -tilt.cos(), -tilt.sin());
    // Where the optical axis meets the table, and a horizontal direction along the table.
    let on_table = Vector3::new(0.0, 0.0, 0.5 / tilt.sin());
    let table_off = up.dot(&on_table);
    let side = Vector3::new(1.0, 0.0, 0.0);
    let (cy, sy) = (yaw.cos(), yaw.sin());
    let a0 = side * cy + up.cross(&side) * sy;
    let a0 = a0.normalize();
    let a2 = a0.cross(&up).normalize();
    let target = Obb {
        c: on_table + up * 0.09,
        axes: [a0, up, a2],
        half: [0.04, 0.09, 0.03],
    };
    // A second object behind and to the right, reaching into the prompt box.
    let other = Obb {
        c: on_table + up * 0.06 + side * 0.09 + up.cross(&side).normalize() * -0.15,
        axes: [side, up, up.cross(&side).normalize()],
        half: [0.05, 0.06, 0.05],
    };
    let mut depth = Image::filled(640, 480, 0.0f32);
    let mut mask = Image::filled(640, 480, false);
    for y in 0..480 {
        for x in 0..640 {
            let r = Vector3::new(
                (x as f64 - cam.cx) / cam.fx,
                (y as f64 - cam.cy) / cam.fy,
                1.0,
            );
            let tt = {
                let d = up.dot(&r);
                (d.abs() > 1e-12)
                    .then(|| table_off / d)
                    .filter(|t| *t > 0.0)
            };
            let ht = target.hit(&r);
            let ho = other.hit(&r);
            let mut best = f64::INFINITY;
            for t in [tt, ho].into_iter().flatten() {
                best = best.min(t);
            }
            if let Some(t) = ht
                && t <= best
            {
                best = t;
                *mask.get_mut(x, y).unwrap() = true;
            }
            if best.is_finite() && best < 5.0 && hash(x, y, 1) >= dropout {
                let n = (hash(x, y, 2) + hash(x, y, 3) - 1.0) * noise_m * best * best;
                *depth.get_mut(x, y).unwrap() = (best + n) as f32;
            }
        }
    }
    (depth, mask, cam)
}

fn grow(
    b: (usize, usize, usize, usize),
    m: usize,
    w: usize,
    h: usize,
) -> (usize, usize, usize, usize) {
    (
        b.0.saturating_sub(m),
        b.1.saturating_sub(m),
        (b.2 + m).min(w),
        (b.3 + m).min(h),
    )
}

#[test]
fn box_prompt_recovers_the_object_on_a_table() {
    let cfg = BoxMaskConfig::default();
    for (noise, dropout, yaw, margin) in [
        (0.0, 0.0, 0.3, 10),
        (0.004, 0.02, 0.3, 10),
        (0.004, 0.02, -0.6, 25),
    ] {
        let (depth, truth, cam) = scene(noise, dropout, yaw);
        let bb = truth.bounding_box().expect("target visible");
        let m = mask_from_box(&depth, &cam, grow(bb, margin, 640, 480), &cfg).unwrap();
        let iou = m.iou(&truth);
        println!(
            "noise {noise} dropout {dropout} yaw {yaw} margin {margin}: IoU {iou:.4}, {} px vs {}",
            m.count(),
            truth.count()
        );
        assert!(iou > 0.9, "IoU {iou}");
        // Nothing outside the prompt box.
        let (x0, y0, x1, y1) = grow(bb, margin, 640, 480);
        let mb = m.bounding_box().unwrap();
        assert!(mb.0 >= x0 && mb.1 >= y0 && mb.2 <= x1 && mb.3 <= y1);
    }
}

#[test]
fn without_plane_removal_the_table_leaks_in() {
    // The plane step matters: with an impossible plane share the grown region takes table.
    let (depth, truth, cam) = scene(0.0, 0.0, 0.3);
    let bb = grow(truth.bounding_box().unwrap(), 25, 640, 480);
    let with = mask_from_box(&depth, &cam, bb, &BoxMaskConfig::default())
        .unwrap()
        .iou(&truth);
    let cfg = BoxMaskConfig {
        plane_min_share: 2.0,
        ..BoxMaskConfig::default()
    };
    let without = mask_from_box(&depth, &cam, bb, &cfg).unwrap().iou(&truth);
    println!("IoU with plane removal {with:.4}, without {without:.4}");
    assert!(with > without + 0.1, "{with} vs {without}");
}

#[test]
fn bad_prompts_are_errors() {
    let (depth, _, cam) = scene(0.0, 0.0, 0.3);
    let cfg = BoxMaskConfig::default();
    assert!(matches!(
        mask_from_box(&depth, &cam, (10, 10, 10, 50), &cfg),
        Err(BoxMaskError::BadBox(..))
    ));
    assert!(matches!(
        mask_from_box(&depth, &cam, (700, 10, 800, 50), &cfg),
        Err(BoxMaskError::BadBox(..))
    ));
    let empty = Image::filled(640, 480, 0.0f32);
    assert_eq!(
        mask_from_box(&empty, &cam, (100, 100, 200, 200), &cfg),
        Err(BoxMaskError::NoDepth)
    );
    let small = Image::filled(64, 48, 1.0f32);
    assert!(matches!(
        mask_from_box(&small, &cam, (1, 1, 20, 20), &cfg),
        Err(BoxMaskError::SizeMismatch(..))
    ));
}
