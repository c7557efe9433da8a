//! Measured object silhouettes, kept small, for carving the free space around the object
//! ([`crate::TsdfVolume::carve_unobserved`]): where no depth ever saw the object (its back, the
//! side a hand covered), the views' outlines still say where it is *not*, so a closed mesh can
//! follow the object's visual hull there instead of a guess.
//!
//! A [`Silhouette`] is one frame's object mask and depth reduced by an integer factor: a reduced
//! pixel is *object* when any pixel of its block is in the mask, and its depth is the nearest
//! valid depth of the block's other pixels (what lies in front of the object there: a hand, a
//! gripper, or the background behind it). Both reductions err towards not carving.

use sixdope_geom::{Image, PinholeCamera};

use crate::EvalError;

/// One frame's silhouette at reduced resolution, with the intrinsics of that resolution.
#[derive(Debug, Clone)]
pub struct Silhouette {
    camera: PinholeCamera,
    /// Per reduced pixel (row-major): some pixel of its block is in the object mask.
    object: Vec<bool>,
    /// Per reduced pixel: nearest valid depth of its block outside the mask, millimetres
    /// (rounded down, at least 1; 0 = none).
    depth_mm: Vec<u16>,
}

impl Silhouette {
    /// Reduces `mask` and `depth` (metres; 0 or non-finite = invalid) of a frame seen by
    /// `camera` by `factor` (1 keeps the full resolution; an image size that is not a multiple
    /// of it drops the last partial blocks). Depth beyond 65.5 m counts as none.
    ///
    /// Fails when the sizes differ from the camera's, or `factor` is 0 or leaves no pixel.
    pub fn from_frame(
        mask: &Image<bool>,
        depth: &Image<f32>,
        camera: &PinholeCamera,
        factor: usize,
    ) -> Result<Self, EvalError> {
        let (w, h) = (camera.width, camera.height);
        for (what, s) in [("mask", mask.size()), ("depth", depth.size())] {
            if s != (w, h) {
                return Err(EvalError::Invalid(format!(
                    "silhouette: {what} is {}x{} but the camera is {w}x{h}",
                    s.0, s.1
                )));
            }
        }
        if factor == 0 || w / factor == 0 || h / factor == 0 {
            return Err(EvalError::Invalid(format!(
                "silhouette: reduction factor {factor} does not fit a {w}x{h} image"
            )));
        }
        let (sw, sh) = (w / factor, h / factor);
        // Block (bx, by) covers full pixels factor * bx .. factor * bx + factor - 1, whose
        // centre is at factor * bx + (factor - 1) / 2 (OpenCV pixel centres).
        let off = (factor as f64 - 1.0) / 2.0;
        let f = factor as f64;
        let reduced = PinholeCamera::new(
            camera.fx / f,
            camera.fy / f,
            (camera.cx - off) / f,
            (camera.cy - off) / f,
            sw,
            sh,
        )?;
        let (m, d) = (mask.as_slice(), depth.as_slice());
        let mut object = vec![false; sw * sh];
        let mut depth_mm = vec![0u16; sw * sh];
        for by in 0..sh {
            for bx in 0..sw {
                let mut any = false;
                let mut nearest = f32::INFINITY;
                for y in factor * by..factor * (by + 1) {
                    for x in factor * bx..factor * (bx + 1) {
                        let i = x + w * y;
                        if m[i] {
                            any = true;
                        } else if d[i].is_finite() && d[i] > 0.0 {
                            nearest = nearest.min(d[i]);
                        }
                    }
                }
                object[bx + sw * by] = any;
                let mm = (nearest * 1000.0).floor();
                depth_mm[bx + sw * by] = if mm.is_finite() && mm < 65_535.0 {
                    mm.max(1.0) as u16
                } else {
                    0
                };
            }
        }
        Ok(Self {
            camera: reduced,
            object,
            depth_mm,
        })
    }

    /// Intrinsics of the reduced image.
    pub fn camera(&self) -> &PinholeCamera {
        &self.camera
    }

    /// Number of object pixels (reduced).
    pub fn object_pixels(&self) -> usize {
        self.object.iter().filter(|o| **o).count()
    }

    /// The object pixels dilated by `margin` reduced pixels (Chebyshev distance), row-major.
    pub(crate) fn dilated_object(&self, margin: usize) -> Vec<bool> {
        let (w, h) = (self.camera.width, self.camera.height);
        let m = &self.object;
        // Separable: rows first, then columns.
        let rows: Vec<bool> = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                (x.saturating_sub(margin)..(x + margin + 1).min(w)).any(|xx| m[xx + w * y])
            })
            .collect();
        (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                (y.saturating_sub(margin)..(y + margin + 1).min(h)).any(|yy| rows[x + w * yy])
            })
            .collect()
    }

    /// Depth (metres) measured in front of the object's place at reduced pixel index `i`.
    pub(crate) fn depth_m(&self, i: usize) -> Option<f64> {
        let mm = self.depth_mm[i];
        (mm > 0).then_some(mm as f64 * 1e-3)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reduction_keeps_object_blocks_and_the_nearest_other_depth() {
        let cam = PinholeCamera::new(100.0, 100.0, 3.5, 1.5, 8, 4).unwrap();
        let mask = Image::from_fn(8, 4, |x, y| x == 5 && y == 2);
        let depth = Image::from_fn(8, 4, |x, _| if x < 2 { 0.0 } else { 0.5 + x as f32 * 0.1 });
        let s = Silhouette::from_frame(&mask, &depth, &cam, 2).unwrap();
        assert_eq!((s.camera().width, s.camera().height), (4, 2));
        // Block (2, 1) holds pixel (5, 2).
        assert_eq!(
            s.object,
            vec![false, false, false, false, false, false, true, false]
        );
        // Block (0, 0) has no valid depth; block (1, 0) the nearer of x = 2, 3; block (2, 1)
        // ignores its mask pixel (5, 2) but keeps x = 4.
        assert_eq!(s.depth_m(0), None);
        assert_eq!(s.depth_mm[1], 700);
        assert_eq!(s.depth_mm[6], 900);
        assert_eq!(s.object_pixels(), 1);
        // A ray through a block's centre lands on its reduced pixel: block (2, 1) covers full
        // pixels x = 4, 5 and y = 2, 3, whose centre (4.5, 2.5) must map to reduced (2, 1).
        let c = s.camera();
        assert!(((4.5 - 3.5) / 100.0 * c.fx + c.cx - 2.0).abs() < 1e-12);
        assert!(((2.5 - 1.5) / 100.0 * c.fy + c.cy - 1.0).abs() < 1e-12);
    }

    #[test]
    fn dilation_is_chebyshev() {
        let cam = PinholeCamera::new(100.0, 100.0, 2.0, 2.0, 5, 5).unwrap();
        let mask = Image::from_fn(5, 5, |x, y| x == 2 && y == 2);
        let depth = Image::filled(5, 5, 0.0f32);
        let s = Silhouette::from_frame(&mask, &depth, &cam, 1).unwrap();
        let d = s.dilated_object(1);
        for y in 0..5usize {
            for x in 0..5usize {
                let near = x.abs_diff(2) <= 1 && y.abs_diff(2) <= 1;
                assert_eq!(d[x + 5 * y], near, "({x}, {y})");
            }
        }
        assert_eq!(s.dilated_object(0), s.object);
    }

    #[test]
    fn bad_sizes_and_factors_are_errors() {
        let cam = PinholeCamera::new(100.0, 100.0, 2.0, 2.0, 4, 4).unwrap();
        let mask = Image::filled(4, 4, false);
        let depth = Image::filled(4, 4, 1.0f32);
        let small = Image::filled(3, 4, 1.0f32);
        assert!(Silhouette::from_frame(&mask, &small, &cam, 1).is_err());
        assert!(Silhouette::from_frame(&mask, &depth, &cam, 0).is_err());
        assert!(Silhouette::from_frame(&mask, &depth, &cam, 5).is_err());
        assert!(Silhouette::from_frame(&mask, &depth, &cam, 4).is_ok());
    }
}
