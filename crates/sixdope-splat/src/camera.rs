//! The camera a render is made from: OpenCV pinhole intrinsics of the full image, the pose
//! `T_cam_world` (world/object frame to camera frame) and an optional region of interest, so that
//! only the object's crop of the image is rendered, optionally at a reduced scale; and the light of
//! the scene, fixed in the camera frame ([`CameraLight`]).

use sixdope_geom::{Mat3, PinholeCamera, Se3, Vec6};

use crate::SplatError;
use crate::light::CameraLight;

/// A crop `[x0, x0 + width) x [y0, y0 + height)` of the full image (pixels), rendered resampled
/// by `scale` (0.5 renders it at half resolution; output size `round(width * scale)` etc.).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Roi {
    /// First column of the crop in the full image, pixels.
    pub x0: usize,
    /// First row of the crop in the full image, pixels.
    pub y0: usize,
    /// Crop width, pixels of the full image.
    pub width: usize,
    /// Crop height, pixels of the full image.
    pub height: usize,
    /// Resampling factor of the rendered crop (> 0; 1 = native resolution).
    pub scale: f64,
}

/// What to render from: full-image intrinsics (OpenCV convention), the pose, the ROI and the
/// light.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderCamera {
    intrinsics: PinholeCamera,
    t_cam_world: Se3,
    roi: Option<Roi>,
    light: CameraLight,
}

impl RenderCamera {
    /// A camera rendering the whole image. `intrinsics` follow OpenCV (pixel `(u, v)` centred at
    /// `(u, v)`); `t_cam_world` maps world (object) points into the camera frame. Fails on a
    /// non-finite pose.
    pub fn new(intrinsics: PinholeCamera, t_cam_world: Se3) -> Result<Self, SplatError> {
        if !t_cam_world.is_finite() {
            return Err(SplatError::BadCamera("T_cam_world is not finite".into()));
        }
        let k = [intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy];
        if k.iter().any(|v| !v.is_finite()) || intrinsics.fx <= 0.0 || intrinsics.fy <= 0.0 {
            return Err(SplatError::BadCamera(format!(
                "bad intrinsics {intrinsics:?}"
            )));
        }
        if intrinsics.width == 0 || intrinsics.height == 0 {
            return Err(SplatError::BadCamera("image size is zero".into()));
        }
        Ok(Self {
            intrinsics,
            t_cam_world,
            roi: None,
            light: CameraLight::default(),
        })
    }

    /// The same camera rendering only `roi` (validated against the image bounds).
    pub fn with_roi(mut self, roi: Roi) -> Result<Self, SplatError> {
        if !(roi.scale.is_finite() && roi.scale > 0.0 && roi.scale <= 16.0) {
            return Err(SplatError::BadCamera(format!(
                "ROI scale {} is not in (0, 16]",
                roi.scale
            )));
        }
        if roi.width == 0
            || roi.height == 0
            || roi.x0 + roi.width > self.intrinsics.width
            || roi.y0 + roi.height > self.intrinsics.height
        {
            return Err(SplatError::BadCamera(format!(
                "ROI {roi:?} is empty or leaves the {}x{} image",
                self.intrinsics.width, self.intrinsics.height
            )));
        }
        self.roi = Some(roi);
        Ok(self)
    }

    /// The same camera with the scene lit by `light` (fixed in the camera frame); fails when its
    /// `w` is not finite.
    pub fn with_light(mut self, light: CameraLight) -> Result<Self, SplatError> {
        if !light.w.iter().all(|v| v.is_finite()) {
            return Err(SplatError::BadCamera(format!(
                "light {:?} is not finite",
                light.w
            )));
        }
        self.light = light;
        Ok(self)
    }

    /// The light of the scene (no shading unless set with [`Self::with_light`]).
    pub fn light(&self) -> &CameraLight {
        &self.light
    }

    /// The ROI (at `scale`) of the full image that covers a sphere of `radius` metres around
    /// `centre_world` (e.g. the object's bounding sphere), plus `margin` pixels, clipped to the
    /// image: object-centric rendering. Fails when the sphere is behind the camera, off the
    /// image, or the inputs are not finite / positive.
    pub fn roi_around(
        &self,
        centre_world: &sixdope_geom::Vec3,
        radius: f64,
        margin: usize,
        scale: f64,
    ) -> Result<Roi, SplatError> {
        let c = self.t_cam_world.transform_point(centre_world);
        let valid = c.iter().all(|v| v.is_finite()) && radius > 0.0 && radius.is_finite();
        if !valid {
            return Err(SplatError::BadCamera(format!(
                "ROI sphere centre {c:?} / radius {radius} is not valid"
            )));
        }
        if c.z <= radius + crate::NEAR_PLANE {
            return Err(SplatError::BadCamera(format!(
                "ROI sphere (depth {:.3} m, radius {radius} m) is not in front of the camera",
                c.z
            )));
        }
        let k = &self.intrinsics;
        // Conservative half-extent of the projected sphere: its tangent cone bounded by the
        // angle asin(r / |c|) around the centre ray.
        let dist = c.norm();
        let half_angle = (radius / dist).asin();
        let [u, v] = k.project(&c).ok_or_else(|| {
            SplatError::BadCamera("ROI sphere centre is behind the camera".into())
        })?;
        let tan_span = |a: f64| {
            let th = a.atan();
            ((th + half_angle).tan() - (th - half_angle).tan()) * 0.5
        };
        let hx = k.fx * tan_span(c.x / c.z).max(tan_span(c.y.hypot(c.x) / c.z)) + margin as f64;
        let hy = k.fy * tan_span(c.y / c.z).max(tan_span(c.y.hypot(c.x) / c.z)) + margin as f64;
        let x0 = (u - hx).floor().max(0.0);
        let y0 = (v - hy).floor().max(0.0);
        let x1 = (u + hx).ceil().min(k.width as f64);
        let y1 = (v + hy).ceil().min(k.height as f64);
        if x1 <= x0 || y1 <= y0 {
            return Err(SplatError::BadCamera(
                "ROI sphere does not overlap the image".into(),
            ));
        }
        Ok(Roi {
            x0: x0 as usize,
            y0: y0 as usize,
            width: (x1 - x0) as usize,
            height: (y1 - y0) as usize,
            scale,
        })
    }

    /// Full-image intrinsics (OpenCV convention).
    pub fn intrinsics(&self) -> &PinholeCamera {
        &self.intrinsics
    }

    /// The pose `T_cam_world`.
    pub fn t_cam_world(&self) -> &Se3 {
        &self.t_cam_world
    }

    /// The region of interest, if any.
    pub fn roi(&self) -> Option<Roi> {
        self.roi
    }

    /// Replaces the pose (e.g. after an optimizer step), keeping intrinsics and ROI.
    pub fn with_pose(mut self, t_cam_world: Se3) -> Self {
        self.t_cam_world = t_cam_world;
        self
    }

    /// The same camera with its pose perturbed on the left: `T' = exp(xi) T_cam_world`, twist
    /// `xi = [rho; phi]` (metres, radians) expressed in the camera frame. The camera gradient of
    /// the backward pass is the derivative with respect to this `xi` at zero.
    pub fn perturbed(&self, xi: &Vec6) -> Self {
        self.with_pose(self.t_cam_world.perturbed_left(xi))
    }

    /// Intrinsics of the rendered view (the ROI crop at its scale), OpenCV convention; its
    /// `width x height` is the size of every output image.
    pub fn view(&self) -> PinholeCamera {
        match self.roi {
            None => self.intrinsics,
            Some(r) => {
                let c = self.intrinsics.crop(r.x0, r.y0, r.width, r.height);
                if r.scale == 1.0 { c } else { c.scale(r.scale) }
            }
        }
    }

    /// The 3x3 matrix `K` used in the 2DGS formula, which samples pixel `(x, y)` at
    /// `(x + 0.5, y + 0.5)`: the view's intrinsics with half-pixel centres.
    pub fn render_matrix(&self) -> Mat3 {
        self.view().with_half_pixel_centres().matrix()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roi_view_and_validation() {
        let k = PinholeCamera::new(500.0, 500.0, 320.0, 240.0, 640, 480).unwrap();
        let cam = RenderCamera::new(k, Se3::identity()).unwrap();
        assert_eq!(cam.view(), k);
        let roi = Roi {
            x0: 100,
            y0: 50,
            width: 200,
            height: 100,
            scale: 0.5,
        };
        let c2 = cam.with_roi(roi).unwrap();
        let v = c2.view();
        assert_eq!((v.width, v.height), (100, 50));
        assert!((v.fx - 250.0).abs() < 1e-12);
        let bad = Roi { x0: 600, ..roi };
        assert!(cam.with_roi(bad).is_err());
        let bad = Roi { scale: 0.0, ..roi };
        assert!(cam.with_roi(bad).is_err());
        let mut pose = Se3::identity();
        pose.translation.x = f64::NAN;
        assert!(RenderCamera::new(k, pose).is_err());
        let km = c2.render_matrix();
        // A 5 cm sphere 0.5 m ahead: about 100 px across at f = 500, inside the ROI.
        let pose = Se3::from_translation(sixdope_geom::Vec3::new(0.0, 0.0, 0.5));
        let cam = RenderCamera::new(k, pose).unwrap();
        let centre = sixdope_geom::Vec3::new(0.05, -0.02, 0.0);
        let r = cam.roi_around(&centre, 0.05, 4, 1.0).unwrap();
        let [pu, pv] = k
            .project(&(centre + sixdope_geom::Vec3::new(0.0, 0.0, 0.5)))
            .unwrap();
        assert!(
            (r.x0 as f64) < pu - 50.0 && (r.x0 + r.width) as f64 > pu + 50.0,
            "{r:?}"
        );
        assert!(
            (r.y0 as f64) < pv - 50.0 && (r.y0 + r.height) as f64 > pv + 50.0,
            "{r:?}"
        );
        assert!(r.width < 130 && r.height < 130, "{r:?}");
        assert!(cam.with_roi(r).is_ok());
        assert!(
            cam.roi_around(&sixdope_geom::Vec3::new(0.0, 0.0, -1.0), 0.05, 0, 1.0)
                .is_err()
        );
        assert!(cam.roi_around(&centre, f64::NAN, 0, 1.0).is_err());
        assert!((km[(0, 2)] - (v.cx + 0.5)).abs() < 1e-12);
    }
}
