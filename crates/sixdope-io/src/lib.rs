//! Reading and writing the files of this field, with one error type ([`IoError`]) whose every
//! message names the file at fault (bad input never panics).
//!
//! - [`sequence`]: RGB-D sequences behind the [`Sequence`] trait, opened by [`open_sequence`]
//!   with layout autodetection ([`Format`]): YCBInEOAT (and `sixdope synth` output), the shared
//!   YCB-V layout (one pose/mask folder per object, [`OpenOptions::object`]), HO3D_v3
//!   (colour-encoded depth, pickled meta) and BOP scenes. Frames decode lazily: colour as
//!   `Image<[u8; 3]>`, depth in metres as `Image<f32>` (0 = no reading), masks as
//!   `Image<bool>`, ground truth as object-in-camera poses in OpenCV camera axes.
//! - [`image_io`]: the per-frame files (rgb PNG/JPEG, 16-bit millimetre depth PNG, HO3D depth,
//!   masks, `cam_K.txt`), read and write.
//! - [`mesh`]: OBJ (and textured OBJ with UVs and its `map_Kd` image), PLY (ascii, binary little
//!   and big endian), STL (ascii and binary), binary PLY output, `points.xyz` model points.
//! - [`pose`]: pose files (one 4x4 object-in-camera text matrix per frame stem, metres).
//! - [`pickle`]: a safe reader of Python pickles with numpy arrays (HO3D meta files).
//! - [`source`]: live frame sources ([`source::Source`]): recorded sequences replayed in order
//!   or released at a wall-clock rate as a camera would, dropping what the consumer misses.
//! - [`gaussian_ply`]: Gaussian splats in the standard 3DGS/2DGS PLY layout.

pub mod error;
pub mod gaussian_ply;
pub mod image_io;
pub mod mesh;
pub mod pickle;
mod ply_header;
pub mod pose;
pub mod sequence;
pub mod source;

pub use error::IoError;
pub use sequence::{Format, Frame, OpenOptions, Sequence, open_sequence};
