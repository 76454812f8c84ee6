//! Reading and writing the files of the 3D60 layout: 8-bit RGB PNG colour, single-channel float EXR
//! depth (invalid = +∞), three-channel float EXR normals. Every error names the file.
//!
//! (Signatures fixed; bodies being written.)

use std::path::Path;

use crate::raster::{DepthMap, NormalMap, RgbImage};
use crate::Result;

/// Reads an 8-bit RGB colour image (PNG or JPEG; other channel layouts are converted to RGB).
/// `max_pixels` bounds the size read from the header *before* decoding.
pub fn read_rgb(path: &Path, max_pixels: usize) -> Result<RgbImage> {
    let _ = (path, max_pixels);
    todo!()
}

/// Writes an 8-bit RGB PNG.
pub fn write_png(path: &Path, image: &RgbImage) -> Result<()> {
    let _ = (path, image);
    todo!()
}

/// Reads a single-channel float EXR depth map (the first channel of the first layer if there are
/// several, as real 3D60 files may carry).
pub fn read_depth_exr(path: &Path) -> Result<DepthMap> {
    let _ = path;
    todo!()
}

/// Writes a single-channel 32-bit float EXR depth map (channel `Y`), losslessly compressed.
pub fn write_depth_exr(path: &Path, depth: &DepthMap) -> Result<()> {
    let _ = (path, depth);
    todo!()
}

/// Reads a three-channel float EXR normal map.
pub fn read_normal_exr(path: &Path) -> Result<NormalMap> {
    let _ = path;
    todo!()
}

/// Writes a three-channel 32-bit float EXR normal map (channels R, G, B = x, y, z).
pub fn write_normal_exr(path: &Path, normals: &NormalMap) -> Result<()> {
    let _ = (path, normals);
    todo!()
}
