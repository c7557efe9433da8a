//! Keyframe preparation (object-centric crop, downscaled targets with depth normals) and splat
//! initialisation from back-projected masked depth and colour.

use sixdope_geom::cloud::{normal_map, valid_depth, vertex_map};
use sixdope_geom::{Image, KdTree3, PointCloud, Se3, Vec3};
use sixdope_splat::model::{Splat, matrix_to_quat};
use sixdope_splat::{Roi, SplatModel};

use super::loss::Target;
use super::{FieldConfig, FieldError, Keyframe, KeyframeInput};

/// Erodes a mask by `r` pixels (square structuring element).
pub(crate) fn erode(mask: &Image<bool>, r: usize) -> Image<bool> {
    let (w, h) = mask.size();
    Image::from_fn(w, h, |x, y| {
        let (x0, x1) = (x.saturating_sub(r), (x + r).min(w - 1));
        let (y0, y1) = (y.saturating_sub(r), (y + r).min(h - 1));
        (y0..=y1).all(|yy| (x0..=x1).all(|xx| mask[(xx, yy)]))
    })
}

/// The crop of a keyframe: mask bounding box plus margin, clipped to the image, with the scale
/// that brings its larger side to at most `max_crop` pixels.
pub(crate) fn crop_roi(mask: &Image<bool>, max_crop: usize, cfg: &FieldConfig) -> Option<Roi> {
    let (x0, y0, x1, y1) = mask.bounding_box()?;
    let (w, h) = mask.size();
    let side = (x1 - x0).max(y1 - y0) as f64;
    let m = (cfg.crop_margin * side).ceil().max(4.0) as usize;
    let (ax, ay) = (x0.saturating_sub(m), y0.saturating_sub(m));
    let (bx, by) = ((x1 + m).min(w), (y1 + m).min(h));
    let (cw, ch) = (bx - ax, by - ay);
    let scale = (max_crop as f64 / cw.max(ch) as f64).min(1.0);
    Some(Roi {
        x0: ax,
        y0: ay,
        width: cw,
        height: ch,
        scale,
    })
}

/// Validates a keyframe and builds its training target at the crop resolution.
pub(crate) fn prepare_keyframe(
    kf: KeyframeInput,
    cfg: &FieldConfig,
) -> Result<Keyframe, FieldError> {
    let id = kf.id;
    let size = (kf.camera.width, kf.camera.height);
    for (name, s) in [
        ("rgb", kf.rgb.size()),
        ("depth", kf.depth.size()),
        ("mask", kf.mask.size()),
    ] {
        if s != size {
            return Err(FieldError::BadKeyframe {
                id,
                reason: format!(
                    "{name} is {}x{} but the camera is {}x{}",
                    s.0, s.1, size.0, size.1
                ),
            });
        }
    }
    if !kf.t_cam_obj.is_finite() {
        return Err(FieldError::BadKeyframe {
            id,
            reason: "T_cam_obj is not finite".into(),
        });
    }
    let valid = kf
        .mask
        .as_slice()
        .iter()
        .zip(kf.depth.as_slice())
        .filter(|(m, d)| **m && valid_depth(**d))
        .count();
    if valid < cfg.min_valid_depth_pixels {
        return Err(FieldError::NoValidDepth {
            id,
            valid,
            needed: cfg.min_valid_depth_pixels,
        });
    }
    let roi = crop_roi(&kf.mask, cfg.max_crop, cfg).ok_or(FieldError::NoValidDepth {
        id,
        valid: 0,
        needed: cfg.min_valid_depth_pixels,
    })?;
    let target = make_target(&kf, &roi);
    let fine = if cfg.align_crop > cfg.max_crop {
        crop_roi(&kf.mask, cfg.align_crop, cfg)
            .filter(|r| r.scale > roi.scale)
            .map(|r| (r, make_target(&kf, &r)))
    } else {
        None
    };
    let origin = input_origin(&roi, cfg);
    Ok(Keyframe {
        id,
        camera: kf.camera,
        roi,
        t_cam_obj: kf.t_cam_obj,
        mask_area: kf.mask.count(),
        target,
        fine,
        input_origin: origin,
        input: crop_input(kf, &roi, origin),
    })
}

/// Full-image pixel at the input crop's `(0, 0)`: `roi`'s corner moved back to a multiple of
/// [`FieldConfig::init_stride`], so that the crop's strided initialisation samples the same
/// pixels as the whole frame's.
fn input_origin(roi: &Roi, cfg: &FieldConfig) -> (usize, usize) {
    let s = cfg.init_stride.max(1);
    (roi.x0 - roi.x0 % s, roi.y0 - roi.y0 % s)
}

/// `kf` cut to the full-resolution extent of `roi` (the mask's bounding box plus margin; the
/// corner at `(x0, y0)`, from [`input_origin`]), with the crop's intrinsics: all that
/// initialisation and the mesh's colours read of a keyframe after its targets are made. The
/// whole frame cost 2.5 MB a keyframe (640x480 colour, depth and mask), the crop a fraction of
/// that: peak memory of a 1200-frame synthetic box with 80 keyframes (`sixdope track`) 540 MiB
/// against 685, of mustard0 218 against 248, outputs unchanged (`sixdope bench
/// bench/synthetic.toml --only builtin-can --sync`: `gaussians.ply`, `mesh.ply` and the poses
/// byte for byte).
fn crop_input(kf: KeyframeInput, roi: &Roi, (x0, y0): (usize, usize)) -> KeyframeInput {
    let (w, h) = (roi.x0 + roi.width - x0, roi.y0 + roi.height - y0);
    KeyframeInput {
        id: kf.id,
        rgb: Image::from_fn(w, h, |x, y| kf.rgb[(x0 + x, y0 + y)]),
        depth: Image::from_fn(w, h, |x, y| kf.depth[(x0 + x, y0 + y)]),
        mask: Image::from_fn(w, h, |x, y| kf.mask[(x0 + x, y0 + y)]),
        camera: kf.camera.crop(x0, y0, w, h),
        t_cam_obj: kf.t_cam_obj,
    }
}

/// The training target of `kf` at the resolution of `roi`: colour averaged over each rendered
/// pixel's footprint, depth and mask sampled at its centre, normals from that depth (inside the
/// eroded mask).
pub(crate) fn make_target(kf: &KeyframeInput, roi: &Roi) -> Target {
    let size = (kf.camera.width, kf.camera.height);
    let view = kf
        .camera
        .crop(roi.x0, roi.y0, roi.width, roi.height)
        .scale(roi.scale);
    let (vw, vh) = (view.width, view.height);
    let inv = 1.0 / roi.scale;
    // Full-image pixel range covered by view pixel x: [x0 + x/s, x0 + (x+1)/s).
    let span = |v: usize, o: usize, n: usize| -> (usize, usize) {
        let a = o + ((v as f64 * inv).floor() as usize);
        let b = o + (((v + 1) as f64 * inv).ceil() as usize);
        (a.min(n - 1), b.clamp(a.min(n - 1) + 1, n))
    };
    let centre = |v: usize, o: usize, n: usize| -> usize {
        ((o as f64 + (v as f64 + 0.5) * inv - 0.5).round().max(0.0) as usize).min(n - 1)
    };
    let color = Image::from_fn(vw, vh, |x, y| {
        let (xa, xb) = span(x, roi.x0, size.0);
        let (ya, yb) = span(y, roi.y0, size.1);
        let mut acc = [0.0; 3];
        let mut n = 0.0;
        for yy in ya..yb {
            for xx in xa..xb {
                let c = kf.rgb[(xx, yy)];
                for k in 0..3 {
                    acc[k] += c[k] as f64 / 255.0;
                }
                n += 1.0;
            }
        }
        [acc[0] / n, acc[1] / n, acc[2] / n]
    });
    let mask = Image::from_fn(vw, vh, |x, y| {
        kf.mask[(centre(x, roi.x0, size.0), centre(y, roi.y0, size.1))]
    });
    let depth32 = Image::from_fn(vw, vh, |x, y| {
        let d = kf.depth[(centre(x, roi.x0, size.0), centre(y, roi.y0, size.1))];
        if valid_depth(d) && mask[(x, y)] {
            d
        } else {
            0.0
        }
    });
    let normals = normal_map(&vertex_map(&depth32, &view), 0.01);
    let inner = erode(&mask, 1);
    Target {
        color,
        depth: depth32.map(|&d| d as f64),
        normal: Image::from_fn(
            vw,
            vh,
            |x, y| {
                if inner[(x, y)] { normals[(x, y)] } else { None }
            },
        ),
        mask,
    }
}

/// Object-frame coloured cloud with normals of one keyframe (eroded mask, strided).
pub(crate) fn keyframe_cloud(k: &Keyframe, cfg: &FieldConfig) -> PointCloud {
    let mask = erode(&k.input.mask, 2);
    let c = PointCloud::from_depth(
        &k.input.depth,
        &k.input.camera,
        Some(&mask),
        Some(&k.input.rgb),
        cfg.init_stride,
    );
    c.transformed(&k.t_cam_obj.inverse())
}

/// Rotation whose third column is the unit normal `n`.
fn frame_from_normal(n: &Vec3) -> sixdope_geom::Mat3 {
    let a = if n.x.abs() < 0.9 {
        Vec3::x()
    } else {
        Vec3::y()
    };
    let u = n.cross(&a).normalize();
    let v = n.cross(&u);
    sixdope_geom::Mat3::from_columns(&[u, v, *n])
}

/// Splats for the points of `cloud` (object frame): one per voxel, scale
/// [`FieldConfig::init_scale_factor`] times the distance to the nearest other point,
/// orientation from the depth normal, colour from the pixel (degree-1 SH zero with
/// [`FieldConfig::sh_degree`] 1).
pub(crate) fn splats_from_cloud(cloud: &PointCloud, cfg: &FieldConfig) -> SplatModel {
    let ds = cloud.voxel_downsample(cfg.init_voxel);
    let mut model = SplatModel::new();
    if ds.is_empty() {
        return model;
    }
    let tree = KdTree3::new(&ds.points).ok();
    for i in 0..ds.len() {
        let p = ds.points[i];
        let nn = tree
            .as_ref()
            .map(|t| {
                t.within(&p, 3.0 * cfg.init_voxel)
                    .into_iter()
                    .filter(|&j| j != i)
                    .map(|j| (ds.points[j] - p).norm())
                    .fold(f64::INFINITY, f64::min)
            })
            .unwrap_or(f64::INFINITY);
        let s = if nn.is_finite() && nn > 0.0 {
            nn.clamp(0.25 * cfg.init_voxel, 2.0 * cfg.init_voxel)
        } else {
            cfg.init_voxel
        };
        let n = ds.normals.get(i).copied().unwrap_or_else(Vec3::z);
        let c = ds.colors.get(i).copied().unwrap_or([128, 128, 128]);
        model.push(Splat {
            mean: [p.x, p.y, p.z],
            quat: matrix_to_quat(&frame_from_normal(&n)),
            scales: [cfg.init_scale_factor * s, cfg.init_scale_factor * s],
            opacity: cfg.init_opacity,
            color: [
                c[0] as f64 / 255.0,
                c[1] as f64 / 255.0,
                c[2] as f64 / 255.0,
            ],
        });
    }
    model.set_sh_degree(cfg.sh_degree);
    model
}

/// New splats from the keyframes `which` for the surface that `existing` does not cover yet
/// (points farther than one voxel from every existing splat), all of them when it is empty.
pub(crate) fn grow(
    existing: &SplatModel,
    keyframes: &[Keyframe],
    which: &[usize],
    cfg: &FieldConfig,
) -> SplatModel {
    let mut cloud = PointCloud::default();
    for &i in which {
        let c = keyframe_cloud(&keyframes[i], cfg);
        cloud.points.extend(c.points);
        cloud.normals.extend(c.normals);
        cloud.colors.extend(c.colors);
    }
    if cloud.colors.len() != cloud.points.len() {
        cloud.colors.clear();
    }
    if !existing.is_empty() {
        let pts: Vec<Vec3> = existing
            .means
            .iter()
            .map(|m| Vec3::new(m[0], m[1], m[2]))
            .collect();
        if let Ok(tree) = KdTree3::new(&pts) {
            let keep: Vec<bool> = cloud
                .points
                .iter()
                .map(|p| tree.nearest(p).1 > cfg.init_voxel)
                .collect();
            fn pick<T>(v: &mut Vec<T>, keep: &[bool]) {
                let mut it = keep.iter();
                v.retain(|_| *it.next().unwrap_or(&false));
            }
            pick(&mut cloud.points, &keep);
            pick(&mut cloud.normals, &keep);
            if !cloud.colors.is_empty() {
                pick(&mut cloud.colors, &keep);
            }
        }
    }
    splats_from_cloud(&cloud, cfg)
}

/// Robust centre (median per axis) and radius (90th percentile distance) of points.
pub(crate) fn centre_radius(points: &[[f64; 3]]) -> Option<(Vec3, f64)> {
    if points.is_empty() {
        return None;
    }
    let med = |k: usize| {
        let v: Vec<f64> = points.iter().map(|p| p[k]).collect();
        super::selection::median(&v).unwrap_or(0.0)
    };
    let c = Vec3::new(med(0), med(1), med(2));
    let mut d: Vec<f64> = points
        .iter()
        .map(|p| (Vec3::new(p[0], p[1], p[2]) - c).norm())
        .collect();
    d.sort_by(f64::total_cmp);
    let r = d[((d.len() as f64 * 0.9) as usize).min(d.len() - 1)];
    Some((c, r.max(1e-3)))
}

/// The pose `exp(delta) * t` (left twist).
pub(crate) fn apply_delta(t: &Se3, delta: &[f64; 6]) -> Se3 {
    let xi = sixdope_geom::Vec6::from_column_slice(delta);
    Se3::exp(&xi) * *t
}
