//! Reading and writing the files of this field: RGB-D sequences (YCBInEOAT, the shared YCB-V
//! layout, HO3D_v3, BOP), meshes (OBJ with textures, PLY, STL), model points (`points.xyz`),
//! pose files (4x4 text, object-in-camera) and Gaussian splats in the standard 3DGS/2DGS PLY layout.

pub mod error;
pub mod gaussian_ply;
pub mod image_io;
pub mod mesh;
pub mod pickle;
pub mod pose;
pub mod sequence;

pub use error::IoError;
pub use sequence::{Format, Frame, OpenOptions, Sequence, open_sequence};
