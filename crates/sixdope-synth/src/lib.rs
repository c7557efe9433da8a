//! Synthetic RGB-D object sequences with exact ground truth, for testing the tracker and the
//! reconstruction on unlimited data, including the cases that break trackers: fast motion,
//! occlusion, objects symmetric in shape but not in texture, and sensor noise.
//!
//! The pieces:
//! - [`raster`]: a CPU z-buffer rasterizer for textured triangle meshes (perspective-correct UVs,
//!   bilinear texture sampling with per-triangle mip levels, Lambert + ambient shading), run over
//!   row bands with rayon. It renders colour, depth, per-pixel surface ids (the visible object
//!   mask) and normals.
//! - [`object`]: render meshes, the built-in procedural objects (`builtin:box`, `builtin:can`) and
//!   textured OBJ loading.
//! - [`scene`]: the static camera, table, wall and hand-like occluders, and the object motion.
//! - [`sensor`]: the RealSense-like depth and colour noise model.
//! - [`generate`]: [`SynthConfig`], the in-process [`Synthesizer`] / [`SynthSequence`] and
//!   [`generate()`], which writes a sequence in the YCBInEOAT layout.
//!
//! Frames: every pose is `T_cam_obj` (object-in-camera, metres), the camera is OpenCV
//! (x right, y down, z forward), and pixel `(u, v)` is sampled at continuous `(u, v)`.

pub mod error;
pub mod generate;
pub mod object;
pub mod preview;
pub mod raster;
pub(crate) mod rng;
pub mod scene;
pub mod sensor;
pub mod texture;

pub use error::SynthError;
pub use generate::{
    ModelSpec, SynthConfig, SynthFrame, SynthSequence, SynthSummary, Synthesizer, generate,
};
pub use object::{RenderMesh, SynthObject};
pub use raster::{Light, RenderItem, RenderOutput, render, render_over};
pub use scene::MotionProfile;
pub use sensor::NoiseLevel;
pub use texture::Texture;
