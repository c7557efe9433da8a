//! Dynamic keyframe selection (paper Sec. 3.3): anchor directions from an icosahedron (vertices
//! and face centres, optionally subdivided), keyframes clustered by their viewing direction in
//! the object frame, the largest-mask keyframe per anchor; and the median + k MAD outlier test on
//! per-view losses.

use sixdope_geom::{Se3, Vec3};

/// Unit anchor directions: the vertices and face centres of an icosahedron subdivided `level`
/// times (each triangle into four, new vertices pushed to the unit sphere). Level 0 gives
/// 12 + 20 = 32 anchors, level 1 gives 42 + 80 = 122.
pub fn icosahedron_anchors(level: usize) -> Vec<Vec3> {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let mut verts: Vec<Vec3> = [
        [-1.0, t, 0.0],
        [1.0, t, 0.0],
        [-1.0, -t, 0.0],
        [1.0, -t, 0.0],
        [0.0, -1.0, t],
        [0.0, 1.0, t],
        [0.0, -1.0, -t],
        [0.0, 1.0, -t],
        [t, 0.0, -1.0],
        [t, 0.0, 1.0],
        [-t, 0.0, -1.0],
        [-t, 0.0, 1.0],
    ]
    .iter()
    .map(|v| Vec3::new(v[0], v[1], v[2]).normalize())
    .collect();
    let mut faces: Vec<[usize; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for _ in 0..level {
        let mut mid = std::collections::HashMap::new();
        let mut midpoint = |a: usize, b: usize, verts: &mut Vec<Vec3>| -> usize {
            let key = (a.min(b), a.max(b));
            *mid.entry(key).or_insert_with(|| {
                verts.push(((verts[a] + verts[b]) / 2.0).normalize());
                verts.len() - 1
            })
        };
        let mut next = Vec::with_capacity(faces.len() * 4);
        for f in &faces {
            let ab = midpoint(f[0], f[1], &mut verts);
            let bc = midpoint(f[1], f[2], &mut verts);
            let ca = midpoint(f[2], f[0], &mut verts);
            next.push([f[0], ab, ca]);
            next.push([f[1], bc, ab]);
            next.push([f[2], ca, bc]);
            next.push([ab, bc, ca]);
        }
        faces = next;
    }
    let centres: Vec<Vec3> = faces
        .iter()
        .map(|f| (verts[f[0]] + verts[f[1]] + verts[f[2]]).normalize())
        .collect();
    verts.extend(centres);
    verts
}

/// Unit direction from the object centre `centre` (object frame) to the camera centre of
/// `t_cam_obj`; `None` when the camera sits on the centre.
pub fn view_direction(t_cam_obj: &Se3, centre: &Vec3) -> Option<Vec3> {
    let cam_in_obj = -(t_cam_obj.rotation.transpose() * t_cam_obj.translation);
    let d = cam_in_obj - centre;
    let n = d.norm();
    (n > 1e-12 && n.is_finite()).then(|| d / n)
}

/// Indices of the selected keyframes (ascending): each view `(direction, mask_area)` goes to its
/// nearest anchor (largest dot product), and per anchor the one with the largest mask wins
/// (ties: the earlier one). Views without a direction are never selected.
pub fn select_keyframes(views: &[(Option<Vec3>, usize)], anchors: &[Vec3]) -> Vec<usize> {
    let mut best: Vec<Option<(usize, usize)>> = vec![None; anchors.len()];
    for (i, (dir, area)) in views.iter().enumerate() {
        let Some(d) = dir else { continue };
        let Some(a) = anchors
            .iter()
            .enumerate()
            .max_by(|x, y| x.1.dot(d).total_cmp(&y.1.dot(d)))
            .map(|(j, _)| j)
        else {
            continue;
        };
        match best[a] {
            Some((_, ba)) if ba >= *area => {}
            _ => best[a] = Some((i, *area)),
        }
    }
    let mut out: Vec<usize> = best.into_iter().flatten().map(|(i, _)| i).collect();
    out.sort_unstable();
    out
}

/// Median of finite values (`None` when there are none).
pub fn median(values: &[f64]) -> Option<f64> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

/// The outlier threshold `median + k * max(MAD, floor * median)` of per-view losses (`None` with
/// fewer than 3 values: too few to tell an outlier).
pub fn mad_threshold(losses: &[f64], k: f64, floor: f64) -> Option<f64> {
    if losses.iter().filter(|x| x.is_finite()).count() < 3 {
        return None;
    }
    let med = median(losses)?;
    let dev: Vec<f64> = losses.iter().map(|x| (x - med).abs()).collect();
    let mad = median(&dev)?;
    Some(med + k * mad.max(floor * med.abs()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn anchors_are_unit_distinct_and_counted() {
        for (level, n) in [(0, 32), (1, 42 + 80), (2, 162 + 320)] {
            let a = icosahedron_anchors(level);
            assert_eq!(a.len(), n, "level {level}");
            for v in &a {
                assert!((v.norm() - 1.0).abs() < 1e-12);
            }
            // Evenly spread: nearest-neighbour angles within a factor 2.5.
            let nn: Vec<f64> = a
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    a.iter()
                        .enumerate()
                        .filter(|(j, _)| *j != i)
                        .map(|(_, q)| p.dot(q).clamp(-1.0, 1.0).acos())
                        .fold(f64::INFINITY, f64::min)
                })
                .collect();
            let (lo, hi) = nn
                .iter()
                .fold((f64::INFINITY, 0.0f64), |(l, h), &x| (l.min(x), h.max(x)));
            assert!(lo > 1e-3 && hi / lo < 2.5, "level {level}: {lo} {hi}");
        }
    }

    #[test]
    fn largest_mask_wins_per_anchor() {
        let anchors = icosahedron_anchors(0);
        let d0 = anchors[0];
        let near0 = (d0 + Vec3::new(0.01, 0.0, 0.0)).normalize();
        let d5 = anchors[5];
        let views = vec![
            (Some(d0), 100),
            (Some(near0), 300),
            (Some(d5), 50),
            (None, 10_000),
            (Some(d0), 300),
        ];
        assert_eq!(select_keyframes(&views, &anchors), vec![1, 2]);
    }

    #[test]
    fn view_direction_points_to_the_camera() {
        let t = Se3::from_translation(Vec3::new(0.0, 0.0, 0.5));
        let d = view_direction(&t, &Vec3::zeros()).unwrap();
        assert!((d - Vec3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
    }

    #[test]
    fn mad_threshold_flags_only_the_outlier() {
        let l = [1.0, 1.1, 0.9, 1.05, 0.95, 5.0];
        let t = mad_threshold(&l, 3.0, 0.0).unwrap();
        let flagged: Vec<usize> = (0..l.len()).filter(|&i| l[i] > t).collect();
        assert_eq!(flagged, vec![5]);
        assert!(mad_threshold(&[1.0, 2.0], 3.0, 0.1).is_none());
        // With identical losses the floor keeps tiny differences from being outliers.
        let t = mad_threshold(&[1.0, 1.0, 1.0, 1.001], 3.0, 0.1).unwrap();
        assert!(t > 1.2);
    }
}
