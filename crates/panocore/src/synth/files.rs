//! Writing one rendered view as the three files of the 3D60 layout: colour PNG (through
//! [`crate::io::write_png`]), depth EXR and normal EXR.
//!
//! The EXRs are written here rather than through [`crate::io`] to choose the compression per map
//! ([`DEPTH_COMPRESSION`], [`NORMAL_COMPRESSION`]), for speed, while keeping files any OpenEXR
//! reader opens; both choices are lossless, so every value, `+∞` included, reads back bit for bit.
//!
//! Blocks are compressed on the calling thread (`non_parallel`): the exr crate would otherwise
//! start a thread pool for every file; [`super::write_dataset`] writes the files of the three
//! views in parallel instead.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use exr::prelude::{
    AnyChannel, AnyChannels, Blocks, Compression, Encoding, FlatSamples, Image, Layer, LayerAttributes, LineOrder, SmallVec,
    WritableImage,
};

use crate::raster::{DepthMap, NormalMap};
use crate::{Error, Result};

/// Depth: ZIP, 16 scan lines per block, as [`crate::io::write_depth_exr`] writes it. Depth varies
/// smoothly, so only deflate shrinks it (516 → 209 KiB at 512 × 256; RLE does not shrink it at
/// all). Measured at 512 × 256, release build: `Uncompressed` would save ≈ 11 % of the
/// instructions of a whole sample (≈ 7 % of its CPU time) for 2.5 times the depth files.
const DEPTH_COMPRESSION: Compression = Compression::ZIP16;

/// Normals: RLE. They are constant over each face, so run lengths alone shrink them five-fold
/// (1540 → 296 KiB per view) at ≈ 40 % of ZIP's CPU time; ZIP (which reaches 15 KiB) would
/// cost ≈ 8 % more instructions per sample (≈ 4 % more CPU time).
const NORMAL_COMPRESSION: Compression = Compression::RLE;

/// Depth: single channel `Y`, f32 (read by [`crate::io::read_depth_exr`]).
pub(crate) fn write_depth_exr(path: &Path, depth: &DepthMap) -> Result<()> {
    let channel = AnyChannel::new("Y", FlatSamples::F32(depth.data().to_vec()));
    write(path, (depth.width(), depth.height()), DEPTH_COMPRESSION, vec![channel])
}

/// Normals: channels `R`, `G`, `B` = x, y, z, f32 (read by [`crate::io::read_normal_exr`]).
pub(crate) fn write_normal_exr(path: &Path, normals: &NormalMap) -> Result<()> {
    let component = |i: usize| FlatSamples::F32(normals.data().iter().map(|n| n[i]).collect());
    let channels = vec![AnyChannel::new("R", component(0)), AnyChannel::new("G", component(1)), AnyChannel::new("B", component(2))];
    write(path, (normals.width(), normals.height()), NORMAL_COMPRESSION, channels)
}

fn write(path: &Path, size: (usize, usize), compression: Compression, channels: Vec<AnyChannel<FlatSamples>>) -> Result<()> {
    let encoding = Encoding { compression, blocks: Blocks::ScanLines, line_order: LineOrder::Increasing };
    let layer = Layer::new(size, LayerAttributes::default(), encoding, AnyChannels::sort(SmallVec::from_vec(channels)));
    let file = File::create(path).map_err(|e| Error::io(path, e))?;
    let mut out = BufWriter::new(file);
    Image::from_layer(layer).write().non_parallel().to_buffered(&mut out).map_err(|e| match e {
        exr::error::Error::Io(io) => Error::io(path, io),
        other => Error::io(path, std::io::Error::other(other)),
    })?;
    out.flush().map_err(|e| Error::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::raster::Plane;

    #[test]
    fn maps_read_back_bit_for_bit_through_io() {
        let dir = tempfile::tempdir().unwrap();
        let (w, h) = (40, 20);
        let depth = Plane::from_vec(w, h, (0..w * h).map(|i| if i % 7 == 0 { f32::INFINITY } else { 0.5 + i as f32 * 0.013 }).collect());
        let normals =
            Plane::from_vec(w, h, (0..w * h).map(|i| if i % 3 == 0 { [0.0, 0.0, 1.0] } else { [0.6, -0.8, i as f32 * 1e-4] }).collect());
        let (dp, np) = (dir.path().join("d.exr"), dir.path().join("n.exr"));
        write_depth_exr(&dp, &depth).unwrap();
        write_normal_exr(&np, &normals).unwrap();
        let back = crate::io::read_depth_exr(&dp).unwrap();
        assert!(back.data().iter().zip(depth.data()).all(|(a, b)| a.to_bits() == b.to_bits()));
        assert_eq!(crate::io::read_normal_exr(&np).unwrap(), normals);
        let err = write_depth_exr(&dir.path().join("no-such-dir").join("d.exr"), &depth).unwrap_err();
        assert!(err.to_string().contains("no-such-dir"), "{err}");
    }
}
