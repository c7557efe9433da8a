//! Point clouds and depth back-projection: per-pixel vertex and normal maps from a depth image,
//! and sparse clouds (optionally masked, coloured, strided) with camera-facing normals.

use crate::{Image, PinholeCamera, Se3, Vec3};

/// Points in some frame (the caller knows which), with optional per-point normals and colours.
/// `normals` and `colors` are either empty or as long as `points`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    /// Positions, metres.
    pub points: Vec<Vec3>,
    /// Unit normals (empty when unknown).
    pub normals: Vec<Vec3>,
    /// RGB colours (empty when unknown).
    pub colors: Vec<[u8; 3]>,
}

/// `true` for a usable depth reading (finite and positive, metres).
pub fn valid_depth(z: f32) -> bool {
    z.is_finite() && z > 0.0
}

/// Back-projects every pixel: camera-frame points, `None` where depth is invalid.
pub fn vertex_map(depth: &Image<f32>, cam: &PinholeCamera) -> Image<Option<Vec3>> {
    Image::from_fn(depth.width(), depth.height(), |x, y| {
        let z = depth[(x, y)];
        valid_depth(z).then(|| cam.unproject(x as f64, y as f64, z as f64))
    })
}

/// Camera-frame unit normals from a vertex map by central differences (one-sided at borders and
/// holes), oriented towards the camera. `None` where a neighbour is missing or the depth jumps by
/// more than `max_jump` metres (depth edges).
pub fn normal_map(vertices: &Image<Option<Vec3>>, max_jump: f64) -> Image<Option<Vec3>> {
    let (w, h) = vertices.size();
    let pick = |x: usize, y: usize, c: &Vec3| -> Option<Vec3> {
        let p = vertices.get(x, y).copied().flatten()?;
        ((p - c).norm() <= max_jump).then_some(p)
    };
    Image::from_fn(w, h, |x, y| {
        let c = vertices[(x, y)]?;
        let right = if x + 1 < w { pick(x + 1, y, &c) } else { None };
        let left = if x > 0 { pick(x - 1, y, &c) } else { None };
        let down = if y + 1 < h { pick(x, y + 1, &c) } else { None };
        let up = if y > 0 { pick(x, y - 1, &c) } else { None };
        let dx = match (right, left) {
            (Some(r), Some(l)) => r - l,
            (Some(r), None) => r - c,
            (None, Some(l)) => c - l,
            _ => return None,
        };
        let dy = match (down, up) {
            (Some(d), Some(u)) => d - u,
            (Some(d), None) => d - c,
            (None, Some(u)) => c - u,
            _ => return None,
        };
        let n = dx.cross(&dy);
        let len = n.norm();
        if len.is_nan() || len <= 0.0 {
            return None;
        }
        let n = n / len;
        Some(if n.dot(&c) > 0.0 { -n } else { n })
    })
}

impl PointCloud {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// `true` when there are no points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Camera-frame cloud from depth: every `stride`-th pixel in x and y that is valid (and inside
    /// `mask` when given) and has a normal; colours taken from `rgb` when given.
    pub fn from_depth(
        depth: &Image<f32>,
        cam: &PinholeCamera,
        mask: Option<&Image<bool>>,
        rgb: Option<&Image<[u8; 3]>>,
        stride: usize,
    ) -> Self {
        let stride = stride.max(1);
        let verts = vertex_map(depth, cam);
        let normals = normal_map(&verts, 0.02);
        let mut out = PointCloud::default();
        for y in (0..depth.height()).step_by(stride) {
            for x in (0..depth.width()).step_by(stride) {
                if let Some(m) = mask
                    && !m.get(x, y).copied().unwrap_or(false)
                {
                    continue;
                }
                let (Some(p), Some(n)) = (verts[(x, y)], normals[(x, y)]) else {
                    continue;
                };
                out.points.push(p);
                out.normals.push(n);
                if let Some(c) = rgb.and_then(|im| im.get(x, y)) {
                    out.colors.push(*c);
                }
            }
        }
        if out.colors.len() != out.points.len() {
            out.colors.clear();
        }
        out
    }

    /// Mean of the points (`None` when empty).
    pub fn centroid(&self) -> Option<Vec3> {
        if self.points.is_empty() {
            return None;
        }
        Some(self.points.iter().sum::<Vec3>() / self.points.len() as f64)
    }

    /// Axis-aligned bounds `(min, max)` (`None` when empty).
    pub fn bounds(&self) -> Option<(Vec3, Vec3)> {
        bounds(&self.points)
    }

    /// The cloud moved by `t` (normals rotated).
    pub fn transformed(&self, t: &Se3) -> Self {
        Self {
            points: self.points.iter().map(|p| t.transform_point(p)).collect(),
            normals: self.normals.iter().map(|n| t.transform_vector(n)).collect(),
            colors: self.colors.clone(),
        }
    }

    /// One point per occupied voxel of side `voxel` metres (the point closest to the voxel's mean,
    /// so normals and colours stay those of a real sample). Deterministic.
    pub fn voxel_downsample(&self, voxel: f64) -> Self {
        use std::collections::HashMap;
        if voxel <= 0.0 || self.points.is_empty() {
            return self.clone();
        }
        let mut cells: HashMap<(i64, i64, i64), Vec<usize>> = HashMap::new();
        let mut order = Vec::new();
        for (i, p) in self.points.iter().enumerate() {
            let key = (
                (p.x / voxel).floor() as i64,
                (p.y / voxel).floor() as i64,
                (p.z / voxel).floor() as i64,
            );
            let e = cells.entry(key).or_default();
            if e.is_empty() {
                order.push(key);
            }
            e.push(i);
        }
        let mut out = PointCloud::default();
        for key in order {
            let idx = &cells[&key];
            let mean = idx.iter().map(|&i| self.points[i]).sum::<Vec3>() / idx.len() as f64;
            let best = idx
                .iter()
                .copied()
                .min_by(|&a, &b| {
                    (self.points[a] - mean)
                        .norm_squared()
                        .total_cmp(&(self.points[b] - mean).norm_squared())
                })
                .unwrap_or(idx[0]);
            out.points.push(self.points[best]);
            if !self.normals.is_empty() {
                out.normals.push(self.normals[best]);
            }
            if !self.colors.is_empty() {
                out.colors.push(self.colors[best]);
            }
        }
        out
    }
}

/// Axis-aligned bounds `(min, max)` of points (`None` when empty).
pub fn bounds(points: &[Vec3]) -> Option<(Vec3, Vec3)> {
    let first = points.first()?;
    Some(
        points
            .iter()
            .fold((*first, *first), |(lo, hi), p| (lo.inf(p), hi.sup(p))),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plane_depth_gives_plane_normals() {
        let cam = PinholeCamera::new(100.0, 100.0, 32.0, 24.0, 64, 48).expect("valid");
        // Plane z = 1 + 0.5 x (tilted about y). Depth at pixel: z = 1 / (1 - 0.5 (u-cx)/fx).
        let depth = Image::from_fn(64, 48, |x, _| {
            let a = (x as f64 - 32.0) / 100.0;
            (1.0 / (1.0 - 0.5 * a)) as f32
        });
        let cloud = PointCloud::from_depth(&depth, &cam, None, None, 4);
        assert!(!cloud.is_empty());
        let expect = Vec3::new(0.5, 0.0, -1.0).normalize();
        for (p, n) in cloud.points.iter().zip(&cloud.normals) {
            assert!((p.z - (1.0 + 0.5 * p.x)).abs() < 1e-5);
            assert!((n - expect).norm() < 1e-3, "{n:?}");
        }
        let mut holes = depth.clone();
        holes[(10, 10)] = 0.0;
        holes[(11, 10)] = f32::NAN;
        let c2 = PointCloud::from_depth(&holes, &cam, None, None, 1);
        assert!(c2.points.iter().all(|p| p.z.is_finite()));
        assert_eq!(c2.len(), 64 * 48 - 2);
    }

    #[test]
    fn voxel_downsample_keeps_one_per_cell() {
        let pts: Vec<Vec3> = (0..1000)
            .map(|i| Vec3::new((i % 10) as f64 * 0.001, (i / 10 % 10) as f64 * 0.001, 0.0))
            .collect();
        let c = PointCloud {
            points: pts,
            ..Default::default()
        };
        let d = c.voxel_downsample(0.005);
        assert_eq!(d.len(), 4);
    }
}
