//! Pinhole camera intrinsics (OpenCV convention: the centre of pixel `(u, v)` is at continuous
//! coordinates `(u, v)`), with projection, back-projection, cropping and scaling.

use crate::{GeomError, Mat3, Vec3};

/// Pinhole intrinsics in pixels plus the image size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PinholeCamera {
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
}

impl PinholeCamera {
    /// Builds and validates intrinsics (finite, positive focal lengths, non-zero size).
    pub fn new(
        fx: f64,
        fy: f64,
        cx: f64,
        cy: f64,
        width: usize,
        height: usize,
    ) -> Result<Self, GeomError> {
        if ![fx, fy, cx, cy].iter().all(|v| v.is_finite()) || fx <= 0.0 || fy <= 0.0 {
            return Err(GeomError::BadIntrinsics(format!(
                "fx={fx} fy={fy} cx={cx} cy={cy}"
            )));
        }
        if width == 0 || height == 0 {
            return Err(GeomError::BadIntrinsics(format!(
                "image size {width}x{height}"
            )));
        }
        Ok(Self {
            fx,
            fy,
            cx,
            cy,
            width,
            height,
        })
    }

    /// From a 3x3 matrix `K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]` (skew must be ~0).
    pub fn from_matrix(k: &Mat3, width: usize, height: usize) -> Result<Self, GeomError> {
        if k[(0, 1)].abs() > 1e-6
            || k[(1, 0)].abs() > 1e-9
            || k[(2, 0)].abs() > 1e-9
            || k[(2, 1)].abs() > 1e-9
            || (k[(2, 2)] - 1.0).abs() > 1e-9
        {
            return Err(GeomError::BadIntrinsics(format!(
                "K is not of the form [[fx,0,cx],[0,fy,cy],[0,0,1]]: {k:?}"
            )));
        }
        Self::new(k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)], width, height)
    }

    /// The 3x3 matrix `K`.
    pub fn matrix(&self) -> Mat3 {
        Mat3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// Projects a camera-frame point to continuous pixel coordinates; `None` when `z <= 0`.
    pub fn project(&self, p: &Vec3) -> Option<[f64; 2]> {
        if p.z <= 0.0 || !p.z.is_finite() {
            return None;
        }
        Some([self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy])
    }

    /// Back-projects pixel coordinates `(u, v)` at depth `z` (metres, along the optical axis).
    pub fn unproject(&self, u: f64, v: f64, z: f64) -> Vec3 {
        Vec3::new((u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z)
    }

    /// Unit-depth ray direction (z = 1) through pixel coordinates `(u, v)`.
    pub fn ray(&self, u: f64, v: f64) -> Vec3 {
        self.unproject(u, v, 1.0)
    }

    /// `true` when continuous coordinates fall inside the image.
    pub fn contains(&self, uv: [f64; 2]) -> bool {
        uv[0] >= -0.5
            && uv[1] >= -0.5
            && uv[0] < self.width as f64 - 0.5
            && uv[1] < self.height as f64 - 0.5
    }

    /// Intrinsics of the sub-image `[x0, x0 + width) x [y0, y0 + height)` of this image.
    pub fn crop(&self, x0: usize, y0: usize, width: usize, height: usize) -> Self {
        Self {
            cx: self.cx - x0 as f64,
            cy: self.cy - y0 as f64,
            width: width.max(1),
            height: height.max(1),
            ..*self
        }
    }

    /// Intrinsics of this image resampled by `s` (e.g. 0.5 halves the resolution), keeping the
    /// OpenCV pixel-centre convention.
    pub fn scale(&self, s: f64) -> Self {
        Self {
            fx: self.fx * s,
            fy: self.fy * s,
            cx: (self.cx + 0.5) * s - 0.5,
            cy: (self.cy + 0.5) * s - 0.5,
            width: ((self.width as f64 * s).round() as usize).max(1),
            height: ((self.height as f64 * s).round() as usize).max(1),
        }
    }

    /// The same camera for renderers that sample pixel `(x, y)` at `(x + 0.5, y + 0.5)`
    /// (gsplat / 2DGS convention): the principal point moves by +0.5 pixel.
    pub fn with_half_pixel_centres(&self) -> Self {
        Self {
            cx: self.cx + 0.5,
            cy: self.cy + 0.5,
            ..*self
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn project_unproject_round_trip() {
        let c = PinholeCamera::new(600.0, 610.0, 320.0, 240.0, 640, 480).expect("valid");
        let p = Vec3::new(0.1, -0.05, 0.8);
        let uv = c.project(&p).expect("in front");
        let q = c.unproject(uv[0], uv[1], p.z);
        assert!((p - q).norm() < 1e-12);
        assert!(c.project(&Vec3::new(0.0, 0.0, -1.0)).is_none());
        let k = c.matrix();
        assert_eq!(PinholeCamera::from_matrix(&k, 640, 480).expect("valid"), c);
    }

    #[test]
    fn crop_and_scale_are_consistent() {
        let c = PinholeCamera::new(600.0, 600.0, 320.0, 240.0, 640, 480).expect("valid");
        let p = Vec3::new(0.02, 0.03, 0.5);
        let uv = c.project(&p).expect("in front");
        let cr = c.crop(100, 50, 200, 200);
        let uv2 = cr.project(&p).expect("in front");
        assert!((uv2[0] - (uv[0] - 100.0)).abs() < 1e-12);
        assert!((uv2[1] - (uv[1] - 50.0)).abs() < 1e-12);
        // Halving: pixel 0 and 1 merge into pixel 0, whose centre is at original 0.5.
        let h = c.scale(0.5);
        assert_eq!((h.width, h.height), (320, 240));
        let uvh = h.project(&p).expect("in front");
        assert!(((uvh[0] + 0.5) * 2.0 - 0.5 - uv[0]).abs() < 1e-9);
    }

    #[test]
    fn rejects_bad_intrinsics() {
        assert!(PinholeCamera::new(0.0, 1.0, 0.0, 0.0, 10, 10).is_err());
        assert!(PinholeCamera::new(f64::NAN, 1.0, 0.0, 0.0, 10, 10).is_err());
        assert!(PinholeCamera::new(1.0, 1.0, 0.0, 0.0, 0, 10).is_err());
        let mut k = Mat3::identity();
        k[(2, 0)] = 1.0;
        assert!(PinholeCamera::from_matrix(&k, 10, 10).is_err());
    }
}
