//! Exact nearest-neighbour search over 3D points, a thin wrapper over `kiddo`'s immutable k-d tree.

use kiddo::{ImmutableKdTree, SquaredEuclidean};

use crate::{GeomError, Vec3};

/// An immutable k-d tree over 3D points; indices refer to the slice it was built from.
pub struct KdTree3 {
    tree: ImmutableKdTree<f64, 3>,
    len: usize,
}

impl KdTree3 {
    /// Builds the tree; fails on an empty set.
    pub fn new(points: &[Vec3]) -> Result<Self, GeomError> {
        if points.is_empty() {
            return Err(GeomError::Empty("k-d tree over no points".into()));
        }
        let entries: Vec<[f64; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
        let tree = ImmutableKdTree::new_from_slice(&entries)
            .map_err(|e| GeomError::Empty(format!("k-d tree construction failed: {e:?}")))?;
        Ok(Self {
            tree,
            len: points.len(),
        })
    }

    /// Number of points in the tree.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Always `false`: an empty tree cannot be built.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Index of and Euclidean distance (metres) to the nearest point.
    pub fn nearest(&self, p: &Vec3) -> (usize, f64) {
        let r = self
            .tree
            .query(&[p.x, p.y, p.z])
            .nearest_one::<SquaredEuclidean<f64>>()
            .execute();
        (r.item as usize, r.distance.sqrt())
    }

    /// Nearest-point distances for many queries, in parallel.
    pub fn nearest_distances(&self, queries: &[Vec3]) -> Vec<f64> {
        use rayon::prelude::*;
        queries.par_iter().map(|q| self.nearest(q).1).collect()
    }

    /// Indices of the points within `radius` metres of `p` (unsorted).
    pub fn within(&self, p: &Vec3, radius: f64) -> Vec<usize> {
        self.tree
            .query(&[p.x, p.y, p.z])
            .within::<SquaredEuclidean<f64>>(radius * radius)
            .execute()
            .into_iter()
            .map(|r| r.item as usize)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_matches_brute_force() {
        let pts: Vec<Vec3> = (0..500)
            .map(|i| {
                let f = i as f64;
                Vec3::new((f * 0.37).sin(), (f * 0.91).cos(), (f * 0.13).sin() * 0.5)
            })
            .collect();
        let tree = KdTree3::new(&pts).expect("non-empty");
        for q in [Vec3::new(0.1, 0.2, 0.3), Vec3::new(-2.0, 0.0, 1.0)] {
            let (i, d) = tree.nearest(&q);
            let best = pts
                .iter()
                .map(|p| (p - q).norm())
                .fold(f64::INFINITY, f64::min);
            assert!((d - best).abs() < 1e-12);
            assert!(((pts[i] - q).norm() - best).abs() < 1e-12);
            let within = tree.within(&q, 0.5);
            let brute = pts.iter().filter(|p| (*p - q).norm() <= 0.5).count();
            assert_eq!(within.len(), brute);
        }
        assert!(KdTree3::new(&[]).is_err());
    }
}
