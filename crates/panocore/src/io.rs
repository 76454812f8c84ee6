//! Reading and writing the files of the 3D60 layout: 8-bit RGB PNG colour, single-channel float EXR
//! depth (invalid = +∞), three-channel float EXR normals. Every error names the file.
//!
//! # Bounded memory
//! Both readers look at the header before decoding: a PNG/JPEG whose header claims more than
//! `max_pixels` pixels, or an EXR whose layers claim more than [`DEFAULT_MAX_PIXELS`] samples per
//! channel, is rejected with [`Error::Decode`] before any pixel buffer is allocated (a 30-byte file
//! can otherwise ask for gigabytes).
//!
//! # Which EXR channel is the depth
//! 3D60's depth files were rendered by different tools; some carry one channel (`Y`, `Z`, `R`, …),
//! some several identical ones, some several layers. [`read_depth_exr`] uses the **first layer** and,
//! within it, the first channel named `Y`, then `Z`, then `R` (case-sensitive, ignoring any
//! `layer.` prefix), and otherwise the first channel in the file's (alphabetical) order. Samples of
//! any type (f16, f32, u32) are converted to `f32`.

use std::fs::File;
use std::io::{BufWriter, Cursor, Write};
use std::path::Path;

use exr::prelude::{
    AnyChannel, AnyChannels, Blocks, Compression, Encoding, FlatSamples, Image, Layer, LayerAttributes, LineOrder,
    MetaData, ReadChannels, ReadLayers, SmallVec, WritableImage,
};
use image::{ImageFormat, ImageReader, Limits};

use crate::raster::{DepthMap, NormalMap, Plane, RgbImage};
use crate::{Error, Result};

/// The default bound on the pixels of one image (`8192 × 8192`): far above 3D60's 512 × 256 and any
/// real panorama camera, far below what would exhaust memory.
pub const DEFAULT_MAX_PIXELS: usize = 1 << 26;

/// The last 12 bytes of every complete PNG: the empty IEND chunk with its CRC.
const PNG_IEND: [u8; 12] = [0, 0, 0, 0, b'I', b'E', b'N', b'D', 0xAE, 0x42, 0x60, 0x82];

/// Reads an 8-bit RGB colour image (PNG or JPEG; other channel layouts are converted to RGB).
/// `max_pixels` bounds the size read from the header *before* decoding.
///
/// # Errors
/// [`Error::Io`] if the file cannot be read; [`Error::Decode`] (naming the file) if it is not a
/// decodable PNG/JPEG, is truncated (a JPEG whose scan data ends before the image its header
/// declares counts as truncated), or its header claims more than `max_pixels` pixels.
pub fn read_rgb(path: &Path, max_pixels: usize) -> Result<RgbImage> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    read_rgb_bytes(&bytes, max_pixels, path)
}

/// [`read_rgb`] for an encoded image already in memory (an upload, an archive member). `origin`
/// names the source in errors.
///
/// # Errors
/// As [`read_rgb`], all as [`Error::Decode`] naming `origin`.
pub fn read_rgb_bytes(bytes: &[u8], max_pixels: usize, origin: &Path) -> Result<RgbImage> {
    let reader = || -> Result<ImageReader<Cursor<&[u8]>>> {
        let mut reader = ImageReader::new(Cursor::new(bytes))
            .with_guessed_format()
            .map_err(|e| Error::decode(origin, e))?;
        match reader.format() {
            None => return Err(Error::decode(origin, "not a PNG or JPEG image (unrecognised signature)")),
            // The png decoder stops once it has the pixels and does not look at what follows, so a
            // file cut inside the trailing chunks would decode; a complete PNG always ends with IEND.
            Some(ImageFormat::Png) if !bytes.ends_with(&PNG_IEND) => {
                return Err(Error::decode(origin, "truncated PNG (the file does not end with an IEND chunk)"));
            }
            Some(_) => {}
        }
        let mut limits = Limits::default();
        // Enough for the pixels at 16 bits × 4 channels plus decoder scratch; the explicit
        // header check below is the real gate, this is a second line of defence.
        limits.max_alloc = Some((max_pixels as u64).saturating_mul(8).max(64 << 20));
        reader.limits(limits);
        Ok(reader)
    };
    let (width, height) = reader()?.into_dimensions().map_err(|e| Error::decode(origin, e))?;
    let pixels = u64::from(width) * u64::from(height);
    if pixels > max_pixels as u64 {
        return Err(Error::decode(
            origin,
            format!("header claims {width}×{height} = {pixels} pixels, more than the limit of {max_pixels}"),
        ));
    }
    // The JPEG decoder fills scan data that is missing (a cut file, a header claiming a larger
    // image than the scan encodes) with grey and succeeds; refuse such files before decoding.
    if reader()?.format() == Some(ImageFormat::Jpeg) {
        crate::jpeg::check_complete(bytes).map_err(|e| Error::decode(origin, e))?;
    }
    let decoded = reader()?.decode().map_err(|e| Error::decode(origin, e))?;
    Ok(decoded.into_rgb8())
}

/// Writes an 8-bit RGB PNG.
///
/// # Errors
/// [`Error::Io`] naming the file if it cannot be created or written.
pub fn write_png(path: &Path, image: &RgbImage) -> Result<()> {
    let file = File::create(path).map_err(|e| Error::io(path, e))?;
    let mut out = BufWriter::new(file);
    image.write_to(&mut out, ImageFormat::Png).map_err(|e| match e {
        image::ImageError::IoError(io) => Error::io(path, io),
        other => Error::io(path, std::io::Error::other(other)),
    })?;
    out.flush().map_err(|e| Error::io(path, e))
}

/// Reads a single-channel float EXR depth map (the first channel of the first layer if there are
/// several, as real 3D60 files may carry; see the module docs for the exact rule).
///
/// # Errors
/// [`Error::Io`] if the file cannot be read; [`Error::Decode`] naming the file if it is not a valid
/// EXR (truncated, deep data, no channels) or claims more than [`DEFAULT_MAX_PIXELS`] pixels.
pub fn read_depth_exr(path: &Path) -> Result<DepthMap> {
    read_depth_exr_limited(path, DEFAULT_MAX_PIXELS)
}

/// [`read_depth_exr`] with an explicit bound on the pixels per layer.
///
/// # Errors
/// As [`read_depth_exr`].
pub fn read_depth_exr_limited(path: &Path, max_pixels: usize) -> Result<DepthMap> {
    let layer = read_first_layer(path, max_pixels)?;
    let channels = &layer.channel_data.list;
    let index = depth_channel_index(channels.iter().map(|c| c.name.to_string()))
        .ok_or_else(|| Error::decode(path, "EXR has no channels"))?;
    let (width, height) = (layer.size.0, layer.size.1);
    let data = samples_f32(path, &channels[index], width * height)?;
    Ok(Plane::from_vec(width, height, data))
}

/// Depth EXRs: ZIP, 16 scan lines per block. Depth varies smoothly, so only deflate shrinks it
/// (to about 40 %; RLE does not shrink it at all), for a few per cent of a sample's rendering
/// time.
const DEPTH_COMPRESSION: Compression = Compression::ZIP16;

/// Normal EXRs: RLE. Normals are constant over each face, so run lengths alone shrink them
/// five-fold (1540 → 296 KiB per view) at ≈ 40 % of ZIP's CPU time; ZIP (which reaches 15 KiB)
/// would cost ≈ 4 % more CPU time per synthetic sample.
const NORMAL_COMPRESSION: Compression = Compression::RLE;

/// Writes a single-channel 32-bit float EXR depth map (channel `Y`), losslessly compressed.
/// Every value, `+∞` and NaN included, reads back bit for bit.
///
/// # Errors
/// [`Error::Io`] naming the file if it cannot be created or written.
pub fn write_depth_exr(path: &Path, depth: &DepthMap) -> Result<()> {
    let channel = AnyChannel::new("Y", FlatSamples::F32(depth.data().to_vec()));
    write_channels(path, depth.width(), depth.height(), DEPTH_COMPRESSION, vec![channel])
}

/// Reads a three-channel float EXR normal map: channels `R`, `G`, `B` (or `X`, `Y`, `Z`) of the
/// first layer, as the x, y, z components.
///
/// # Errors
/// As [`read_depth_exr`], and [`Error::Decode`] if the layer lacks one of the three channels.
pub fn read_normal_exr(path: &Path) -> Result<NormalMap> {
    let layer = read_first_layer(path, DEFAULT_MAX_PIXELS)?;
    let channels = &layer.channel_data.list;
    let names: Vec<String> = channels.iter().map(|c| base_name(&c.name.to_string()).to_owned()).collect();
    let find = |wanted: [&str; 2]| names.iter().position(|n| wanted.contains(&n.as_str()));
    let (Some(x), Some(y), Some(z)) = (find(["R", "X"]), find(["G", "Y"]), find(["B", "Z"])) else {
        return Err(Error::decode(
            path,
            format!("a normal map needs channels R, G, B (or X, Y, Z); this file has {names:?}"),
        ));
    };
    let (width, height) = (layer.size.0, layer.size.1);
    let n = width * height;
    let (xs, ys, zs) =
        (samples_f32(path, &channels[x], n)?, samples_f32(path, &channels[y], n)?, samples_f32(path, &channels[z], n)?);
    let data = xs.into_iter().zip(ys).zip(zs).map(|((x, y), z)| [x, y, z]).collect();
    Ok(Plane::from_vec(width, height, data))
}

/// Writes a three-channel 32-bit float EXR normal map (channels R, G, B = x, y, z).
///
/// # Errors
/// [`Error::Io`] naming the file if it cannot be created or written.
pub fn write_normal_exr(path: &Path, normals: &NormalMap) -> Result<()> {
    let component = |i: usize| FlatSamples::F32(normals.data().iter().map(|n| n[i]).collect());
    let channels = vec![
        AnyChannel::new("R", component(0)),
        AnyChannel::new("G", component(1)),
        AnyChannel::new("B", component(2)),
    ];
    write_channels(path, normals.width(), normals.height(), NORMAL_COMPRESSION, channels)
}

type FlatLayer = Layer<AnyChannels<FlatSamples>>;

/// Reads the whole file, checks every layer's size against `max_pixels` from the header alone, then
/// decodes the first layer.
fn read_first_layer(path: &Path, max_pixels: usize) -> Result<FlatLayer> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let meta = MetaData::read_from_buffered(Cursor::new(&bytes), false)
        .map_err(|e| Error::decode(path, format!("not a readable EXR header: {e}")))?;
    for header in meta.headers.iter() {
        let (w, h) = (header.layer_size.0, header.layer_size.1);
        let pixels = (w as u64).saturating_mul(h as u64);
        if pixels > max_pixels as u64 {
            return Err(Error::decode(
                path,
                format!("EXR layer claims {w}×{h} = {pixels} pixels, more than the limit of {max_pixels}"),
            ));
        }
    }
    // Data already in memory: the exr crate reports a truncated file as an I/O error of the cursor,
    // which is a decoding problem of this file, not a file-system problem.
    let image = exr::prelude::read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_buffered(Cursor::new(bytes))
        .map_err(|e| Error::decode(path, format!("invalid or truncated EXR: {e}")))?;
    Ok(image.layer_data)
}

/// The part of a channel name after the last `.` (`depth.Y` → `Y`).
fn base_name(name: &str) -> &str {
    name.rsplit('.').next().unwrap_or(name)
}

/// The channel that holds depth: `Y`, then `Z`, then `R`, else the first.
fn depth_channel_index(names: impl Iterator<Item = String>) -> Option<usize> {
    let names: Vec<String> = names.collect();
    ["Y", "Z", "R"]
        .iter()
        .find_map(|want| names.iter().position(|n| base_name(n) == *want))
        .or(if names.is_empty() { None } else { Some(0) })
}

/// A channel's samples as `f32`, checking that it covers every pixel (sub-sampled channels do not).
fn samples_f32(path: &Path, channel: &AnyChannel<FlatSamples>, pixels: usize) -> Result<Vec<f32>> {
    let samples = &channel.sample_data;
    if samples.len() != pixels {
        return Err(Error::decode(
            path,
            format!(
                "channel {} has {} samples for {pixels} pixels (sub-sampled channels are not supported)",
                channel.name,
                samples.len()
            ),
        ));
    }
    Ok(match samples {
        FlatSamples::F32(v) => v.clone(),
        FlatSamples::F16(v) => v.iter().map(|s| s.to_f32()).collect(),
        FlatSamples::U32(v) => v.iter().map(|&s| s as f32).collect(),
    })
}

/// Writes `channels` as one lossless f32 layer. Blocks are compressed on the calling thread
/// (`non_parallel`): the exr crate would otherwise start a thread pool for every file, and the
/// callers that write many files (`synth`) already write them in parallel.
fn write_channels(
    path: &Path,
    width: usize,
    height: usize,
    compression: Compression,
    channels: Vec<AnyChannel<FlatSamples>>,
) -> Result<()> {
    if width == 0 || height == 0 {
        return Err(Error::invalid(format!("{}: cannot write an empty {width}×{height} EXR", path.display())));
    }
    // Both compressions are lossless on the raw bytes, so +∞ and NaN survive exactly.
    let encoding = Encoding { compression, blocks: Blocks::ScanLines, line_order: LineOrder::Increasing };
    let layer =
        Layer::new((width, height), LayerAttributes::default(), encoding, AnyChannels::sort(SmallVec::from_vec(channels)));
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

    fn depth_fixture() -> DepthMap {
        let (w, h) = (16, 8);
        let mut data: Vec<f32> = (0..w * h).map(|i| 0.25 + i as f32 * 0.137).collect();
        data[3] = f32::INFINITY;
        data[7] = f32::NAN;
        data[11] = 0.0;
        data[12] = f32::MIN_POSITIVE;
        data[13] = 1.0e-40; // subnormal
        Plane::from_vec(w, h, data)
    }

    fn bits(d: &DepthMap) -> Vec<u32> {
        d.data().iter().map(|v| v.to_bits()).collect()
    }

    #[test]
    fn depth_round_trip_is_bit_exact() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.exr");
        let depth = depth_fixture();
        write_depth_exr(&path, &depth).unwrap();
        let back = read_depth_exr(&path).unwrap();
        assert_eq!((back.width(), back.height()), (16, 8));
        assert_eq!(bits(&back), bits(&depth));
        assert!(back.data()[3].is_infinite() && back.data()[7].is_nan());
        let err = write_depth_exr(&dir.path().join("no-such-dir").join("d.exr"), &depth).unwrap_err();
        assert!(err.to_string().contains("no-such-dir"), "{err}");
    }

    #[test]
    fn normal_round_trip_is_bit_exact() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("n.exr");
        let data: Vec<[f32; 3]> =
            (0..32 * 16).map(|i| [i as f32 * 0.5, -(i as f32) / 7.0, if i == 5 { f32::NAN } else { 1.0 }]).collect();
        let normals = Plane::from_vec(32, 16, data);
        write_normal_exr(&path, &normals).unwrap();
        let back = read_normal_exr(&path).unwrap();
        assert_eq!((back.width(), back.height()), (32, 16));
        let flat = |p: &NormalMap| p.data().iter().flat_map(|n| n.map(f32::to_bits)).collect::<Vec<_>>();
        assert_eq!(flat(&back), flat(&normals));
    }

    #[test]
    fn png_round_trip_is_exact() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.png");
        let img = RgbImage::from_fn(16, 8, |x, y| image::Rgb([x as u8 * 16, y as u8 * 30, (x ^ y) as u8]));
        write_png(&path, &img).unwrap();
        assert_eq!(read_rgb(&path, 1000).unwrap(), img);
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(read_rgb_bytes(&bytes, 128, &path).unwrap(), img);
        // Exactly at the limit passes, one below fails.
        assert!(read_rgb(&path, 127).is_err());
    }

    #[test]
    fn other_colour_layouts_become_rgb() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("gray16.png");
        let gray = image::ImageBuffer::<image::Luma<u16>, _>::from_fn(4, 2, |x, _| image::Luma([x as u16 * 0x4040]));
        gray.save(&path).unwrap();
        let rgb = read_rgb(&path, 100).unwrap();
        assert_eq!(rgb.get_pixel(1, 0).0, [0x40, 0x40, 0x40]);
        let path = dir.path().join("rgba.png");
        image::RgbaImage::from_pixel(2, 1, image::Rgba([1, 2, 3, 4])).save(&path).unwrap();
        assert_eq!(read_rgb(&path, 100).unwrap().get_pixel(1, 0).0, [1, 2, 3]);
    }

    /// CRC-32 (IEEE, reflected, poly 0xEDB88320), bit by bit: independent of the png crate's.
    fn crc32(bytes: &[u8]) -> u32 {
        let mut crc = !0u32;
        for &b in bytes {
            crc ^= u32::from(b);
            for _ in 0..8 {
                crc = if crc & 1 != 0 { (crc >> 1) ^ 0xEDB8_8320 } else { crc >> 1 };
            }
        }
        !crc
    }

    fn push_chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
        out.extend_from_slice(&(data.len() as u32).to_be_bytes());
        let mut chunk = kind.to_vec();
        chunk.extend_from_slice(data);
        out.extend_from_slice(&chunk);
        out.extend_from_slice(&crc32(&chunk).to_be_bytes());
    }

    /// A PNG signature, a valid IHDR claiming `width × height` RGB8, an empty IDAT and IEND: 57 bytes
    /// whose header is valid and whose pixel data is missing.
    fn png_header(width: u32, height: u32) -> Vec<u8> {
        let mut out = vec![0x89, b'P', b'N', b'G', 0x0D, 0x0A, 0x1A, 0x0A];
        let mut ihdr = width.to_be_bytes().to_vec();
        ihdr.extend_from_slice(&height.to_be_bytes());
        ihdr.extend_from_slice(&[8, 2, 0, 0, 0]); // depth 8, colour type RGB, deflate, no filter, no interlace
        push_chunk(&mut out, b"IHDR", &ihdr);
        push_chunk(&mut out, b"IDAT", &[]);
        push_chunk(&mut out, b"IEND", &[]);
        assert_eq!(out[out.len() - 12..], PNG_IEND, "IEND CRC computed independently");
        out
    }

    #[test]
    fn crc_matches_a_known_value() {
        // The classic check value of CRC-32/ISO-HDLC.
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    }

    #[test]
    fn huge_png_header_is_rejected_before_decoding() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bomb.png");
        std::fs::write(&path, png_header(100_000, 50_000)).unwrap();
        let err = read_rgb(&path, DEFAULT_MAX_PIXELS).unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, Error::Decode { .. }), "{err:?}");
        assert!(msg.contains("bomb.png") && msg.contains("100000×50000"), "{msg}");
        // The same header at a size under the limit gets past the gate and fails as truncated.
        std::fs::write(&path, png_header(16, 8)).unwrap();
        let err = read_rgb(&path, DEFAULT_MAX_PIXELS).unwrap_err();
        assert!(matches!(err, Error::Decode { .. }) && !err.to_string().contains("limit"), "{err}");
    }

    #[test]
    fn truncated_png_is_a_decode_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.png");
        let img = RgbImage::from_fn(64, 32, |x, y| image::Rgb([(x * 7 + y) as u8, (x * y) as u8, y as u8]));
        write_png(&path, &img).unwrap();
        let full = std::fs::read(&path).unwrap();
        // Every cut in the signature, header and trailing chunks; every 17th inside the pixel data.
        let n = full.len();
        let cuts = (0..64).chain((64..n - 64).step_by(17)).chain(n - 64..n);
        for len in cuts {
            std::fs::write(&path, &full[..len]).unwrap();
            let err = read_rgb(&path, DEFAULT_MAX_PIXELS).expect_err(&format!("{len} bytes decoded"));
            assert!(matches!(err, Error::Decode { .. }), "{len}: {err:?}");
            assert!(err.to_string().contains("c.png"), "{err}");
        }
    }

    #[test]
    fn truncated_exr_is_a_decode_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.exr");
        write_depth_exr(&path, &depth_fixture()).unwrap();
        let full = std::fs::read(&path).unwrap();
        // Every cut: inside the magic number, the header, the offset table and the pixel chunks.
        for len in 0..full.len() {
            std::fs::write(&path, &full[..len]).unwrap();
            match read_depth_exr(&path) {
                Err(err @ Error::Decode { .. }) => assert!(err.to_string().contains("d.exr"), "{err}"),
                other => panic!("{len} of {} bytes: expected a decode error, got {other:?}", full.len()),
            }
        }
    }

    #[test]
    fn missing_files_are_io_errors_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("nothing-here.exr");
        for err in [
            read_depth_exr(&path).unwrap_err(),
            read_normal_exr(&path).unwrap_err(),
            read_rgb(&path, 10).unwrap_err(),
        ] {
            assert!(matches!(err, Error::Io { .. }), "{err:?}");
            assert!(err.to_string().contains("nothing-here.exr"), "{err}");
        }
        let err = write_png(&dir.path().join("no/such/dir.png"), &RgbImage::new(2, 1)).unwrap_err();
        assert!(matches!(err, Error::Io { .. }) && err.to_string().contains("dir.png"), "{err}");
    }

    #[test]
    fn depth_reader_picks_the_depth_channel_and_converts_f16() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("multi.exr");
        let f16 = exr::prelude::f16::from_f32;
        // Alphabetical order A, B, G, R: "A" comes first but "R" is the rule's choice.
        let channels = vec![
            AnyChannel::new("A", FlatSamples::F32(vec![9.0; 8])),
            AnyChannel::new("B", FlatSamples::F32(vec![8.0; 8])),
            AnyChannel::new("G", FlatSamples::F32(vec![7.0; 8])),
            AnyChannel::new("R", FlatSamples::F16((0..8).map(|i| f16(i as f32 * 0.5)).collect())),
        ];
        write_channels(&path, 4, 2, Compression::ZIP16, channels).unwrap();
        let d = read_depth_exr(&path).unwrap();
        assert_eq!(d.data(), &[0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5]);
        // No Y/Z/R: the first channel.
        let channels = vec![
            AnyChannel::new("depth", FlatSamples::U32(vec![3; 8])),
            AnyChannel::new("zz", FlatSamples::F32(vec![1.0; 8])),
        ];
        write_channels(&path, 4, 2, Compression::ZIP16, channels).unwrap();
        assert_eq!(read_depth_exr(&path).unwrap().data(), &[3.0; 8]);
        // A normal reader on a one-channel file says which channels are missing.
        write_depth_exr(&path, &Plane::filled(4, 2, 1.0)).unwrap();
        let err = read_normal_exr(&path).unwrap_err();
        assert!(err.to_string().contains("multi.exr") && err.to_string().contains("R, G, B"), "{err}");
    }

    #[test]
    fn exr_size_limit_is_checked_from_the_header() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("big.exr");
        write_depth_exr(&path, &depth_fixture()).unwrap();
        let err = read_depth_exr_limited(&path, 127).unwrap_err();
        assert!(err.to_string().contains("16×8") && err.to_string().contains("big.exr"), "{err}");
        assert!(read_depth_exr_limited(&path, 128).is_ok());
    }
}
