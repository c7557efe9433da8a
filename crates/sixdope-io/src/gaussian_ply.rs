//! Gaussian splats in the standard 2DGS PLY layout (to come).
