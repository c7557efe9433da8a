//! Shading by one distant light fixed in the camera frame, for objects that move in front of a
//! camera whose lights stay where they are (a robot or a hand turning the object before a static
//! RGB-D camera, as in YCBInEOAT and HO3D): a surface point's brightness then changes with the
//! object's pose, which colour fixed to the splats cannot follow.

use sixdope_geom::Vec3;

/// Lambertian shading by a distant light fixed in the camera frame, relative to the ambient
/// light: in a view, a splat's colour (its albedo under the ambient light, what the model stores)
/// is multiplied by `1 + max(0, n_c . w)`, `n_c` the splat's unit normal in the camera frame
/// turned to face the camera. `w` is the light's diffuse-to-ambient ratio times the unit
/// direction from the surface towards the light, camera frame (a light of diffuse factor 0.7 and
/// ambient 0.4 above and behind the camera: `w = 1.75 * l`). The default, `w = 0`, shades
/// nothing.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CameraLight {
    /// Diffuse-to-ambient ratio times the unit direction towards the light, camera frame.
    pub w: Vec3,
}

impl CameraLight {
    /// A light of direction-times-strength `w` (camera frame).
    pub fn new(w: Vec3) -> Self {
        Self { w }
    }

    /// Whether it shades at all (`w` non-zero).
    pub fn is_on(&self) -> bool {
        self.w != Vec3::zeros()
    }

    /// The factor `1 + max(0, n . w)` for the camera-frame unit normal `n` (facing the camera).
    pub fn shade(&self, n: &Vec3) -> f64 {
        1.0 + n.dot(&self.w).max(0.0)
    }

    /// Whether the diffuse term is active at `n` (`n . w >= 0`), so that the shade's derivative
    /// is `n` with respect to `w` and `w` with respect to `n`. At `w = 0` every normal counts, so
    /// that a light starting at zero receives a gradient.
    pub fn lit(&self, n: &Vec3) -> bool {
        n.dot(&self.w) >= 0.0
    }
}
