//! Is a JPEG's entropy-coded data complete for the image its header declares?
//!
//! The JPEG decoder behind `image` (zune-jpeg) is lenient on purpose, as browsers are: where the
//! scan data runs out — a file cut short, or a frame header (SOF) that claims a larger image than
//! the scan encodes — it fills the rest of the image with zero bits or grey and reports success.
//! For a service that is two holes: a truncated upload is answered as if it were fine, and a
//! 50 KB file that claims 2048×1024 is decoded and matched at that size. Its strict mode does
//! not close them either (a scan that ends at an EOI marker is zero-filled there too), and no
//! maintained crate offers the check on its own, so [`check_complete`] walks the Huffman codes of
//! every scan that codes each block's first coefficient — baseline scans and progressive DC-first
//! scans — counting blocks without dequantising or transforming anything, and requires the file
//! to reach its end-of-image marker.
//!
//! What it accepts is what a strict decoder accepts: a small but complete file of a large, blank
//! image passes (each block then costs a few bits); what it refuses names how far the data got.
//! The walk reads each bit at most once and visits each declared block at most once, so its cost
//! is bounded by the file's length plus the (already size-checked) block count.
//! Frames this module does not model (arithmetic coding, lossless, hierarchical; scans whose
//! Huffman tables are the implicit MJPEG ones) are left to the decoder.

use std::fmt;

/// Why a JPEG is not complete.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Incomplete(String);

impl fmt::Display for Incomplete {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Incomplete {}

fn fail<T>(message: impl Into<String>) -> Result<T, Incomplete> {
    Err(Incomplete(message.into()))
}

#[derive(Debug, Clone, Copy)]
struct Component {
    id: u8,
    h: usize,
    v: usize,
}

#[derive(Debug)]
struct Frame {
    width: usize,
    height: usize,
    components: Vec<Component>,
    /// Baseline/extended (sequential) or progressive, both Huffman-coded.
    progressive: bool,
}

/// A canonical Huffman table (ITU T.81 Annex C / F.2.2.3: MINCODE, MAXCODE, VALPTR).
#[derive(Debug, Clone)]
struct Huffman {
    mincode: [i32; 17],
    maxcode: [i32; 17],
    valptr: [usize; 17],
    values: Vec<u8>,
}

impl Huffman {
    fn new(counts: &[u8; 16], values: Vec<u8>) -> Self {
        let (mut mincode, mut maxcode, mut valptr) = ([0; 17], [-1; 17], [0; 17]);
        let (mut code, mut k) = (0i32, 0usize);
        for len in 1..=16 {
            let n = usize::from(counts[len - 1]);
            if n > 0 {
                valptr[len] = k;
                mincode[len] = code;
                code += n as i32;
                k += n;
                maxcode[len] = code - 1;
            }
            code <<= 1;
        }
        Self { mincode, maxcode, valptr, values }
    }
}

/// Reads entropy-coded bits: `FF 00` is a data byte `FF`; any other `FF xx` is a marker, where the
/// segment's bits end.
struct Bits<'a> {
    data: &'a [u8],
    pos: usize,
    byte: u8,
    left: u8,
}

/// The bits ran out: a marker (or the end of the file) came first.
struct OutOfData;

impl<'a> Bits<'a> {
    fn new(data: &'a [u8], pos: usize) -> Self {
        Self { data, pos, byte: 0, left: 0 }
    }

    fn bit(&mut self) -> Result<u32, OutOfData> {
        if self.left == 0 {
            match self.data.get(self.pos..self.pos + 2) {
                Some([0xFF, 0x00]) => {
                    self.byte = 0xFF;
                    self.pos += 2;
                }
                Some([0xFF, _]) => return Err(OutOfData),
                _ => {
                    let &b = self.data.get(self.pos).ok_or(OutOfData)?;
                    if b == 0xFF {
                        return Err(OutOfData);
                    }
                    self.byte = b;
                    self.pos += 1;
                }
            }
            self.left = 8;
        }
        self.left -= 1;
        Ok(u32::from(self.byte >> self.left) & 1)
    }

    fn skip(&mut self, n: u8) -> Result<(), OutOfData> {
        for _ in 0..n {
            self.bit()?;
        }
        Ok(())
    }

    /// One symbol (T.81 F.2.2.3, DECODE). A code longer than 16 bits cannot be in the table.
    fn symbol(&mut self, table: &Huffman) -> Result<Option<u8>, OutOfData> {
        let mut code = self.bit()? as i32;
        for len in 1..=16 {
            if code <= table.maxcode[len] {
                let index = table.valptr[len] + (code - table.mincode[len]) as usize;
                return Ok(table.values.get(index).copied());
            }
            code = (code << 1) | self.bit()? as i32;
        }
        Ok(None)
    }

    /// Drops the rest of the current byte and steps over the restart marker that must follow.
    fn restart(&mut self) -> bool {
        self.left = 0;
        match self.data.get(self.pos..self.pos + 2) {
            Some([0xFF, 0xD0..=0xD7]) => {
                self.pos += 2;
                true
            }
            _ => false,
        }
    }
}

fn u16_at(data: &[u8], pos: usize) -> Result<usize, Incomplete> {
    match data.get(pos..pos + 2) {
        Some(&[a, b]) => Ok(usize::from(a) << 8 | usize::from(b)),
        _ => fail("the file ends inside a marker segment"),
    }
}

/// Checks that every scan of `data` (a JPEG file) holds all the blocks its frame declares and that
/// the file reaches its end-of-image marker.
///
/// # Errors
/// [`Incomplete`] saying what is missing: the end-of-image marker, or how many of a scan's blocks
/// the data holds.
pub fn check_complete(data: &[u8]) -> Result<(), Incomplete> {
    if !data.starts_with(&[0xFF, 0xD8]) {
        return fail("not a JPEG file (no start-of-image marker)");
    }
    let mut pos = 2;
    let mut frame: Option<Frame> = None;
    let (mut dc, mut ac): ([Option<Huffman>; 4], [Option<Huffman>; 4]) = Default::default();
    let mut restart_interval = 0usize;
    loop {
        // Markers may be preceded by fill bytes 0xFF.
        while data.get(pos) == Some(&0xFF) && data.get(pos + 1) == Some(&0xFF) {
            pos += 1;
        }
        let marker = match data.get(pos..pos + 2) {
            Some(&[0xFF, m]) => m,
            Some(_) => return fail(format!("expected a marker at byte {pos} of {}: the file is corrupt", data.len())),
            None => return fail(format!("truncated JPEG: the {} bytes end before the end-of-image marker", data.len())),
        };
        pos += 2;
        match marker {
            0xD9 => return Ok(()),
            0xD0..=0xD7 | 0x01 => continue,
            _ => {}
        }
        let len = u16_at(data, pos)?;
        if len < 2 || pos + len > data.len() {
            return fail(format!("truncated JPEG: a segment at byte {pos} runs past the end of the {} bytes", data.len()));
        }
        let seg = &data[pos + 2..pos + len];
        pos += len;
        match marker {
            0xC0..=0xC2 => frame = Some(parse_frame(seg, marker == 0xC2)?),
            // Lossless, hierarchical and arithmetic-coded frames: the decoder refuses or handles them.
            0xC3 | 0xC5..=0xC7 | 0xC9..=0xCB | 0xCD..=0xCF => return Ok(()),
            0xC4 => parse_tables(seg, &mut dc, &mut ac)?,
            0xDD => restart_interval = u16_at(seg, 0)?,
            0xDA => {
                let Some(f) = &frame else { return fail("a scan comes before the frame header (SOF)") };
                pos = scan(data, pos, seg, f, &dc, &ac, restart_interval)?;
            }
            _ => {}
        }
    }
}

fn parse_frame(seg: &[u8], progressive: bool) -> Result<Frame, Incomplete> {
    let height = u16_at(seg, 1)?;
    let width = u16_at(seg, 3)?;
    let n = usize::from(*seg.get(5).ok_or(Incomplete("the frame header is cut short".into()))?);
    let mut components = Vec::with_capacity(n);
    for i in 0..n {
        let Some(&[id, hv, _]) = seg.get(6 + 3 * i..9 + 3 * i) else { return fail("the frame header is cut short") };
        let (h, v) = (usize::from(hv >> 4), usize::from(hv & 15));
        if !(1..=4).contains(&h) || !(1..=4).contains(&v) {
            return fail(format!("component {id} has sampling factors {h}×{v}, outside 1…4"));
        }
        components.push(Component { id, h, v });
    }
    if width == 0 || height == 0 || components.is_empty() {
        return fail(format!("the frame header declares {width}×{height} with {n} components"));
    }
    Ok(Frame { width, height, components, progressive })
}

fn parse_tables(mut seg: &[u8], dc: &mut [Option<Huffman>; 4], ac: &mut [Option<Huffman>; 4]) -> Result<(), Incomplete> {
    while let Some((&tc_th, rest)) = seg.split_first() {
        let Some(counts) = rest.get(..16) else { return fail("a Huffman table is cut short") };
        let counts: [u8; 16] = counts.try_into().expect("16 bytes");
        let total: usize = counts.iter().map(|&c| usize::from(c)).sum();
        let Some(values) = rest.get(16..16 + total) else { return fail("a Huffman table is cut short") };
        let (class, id) = (tc_th >> 4, usize::from(tc_th & 15));
        if id > 3 || class > 1 {
            return fail(format!("Huffman table class {class} id {id} is outside the JPEG range"));
        }
        let table = Some(Huffman::new(&counts, values.to_vec()));
        if class == 0 { dc[id] = table } else { ac[id] = table }
        seg = &rest[16 + total..];
    }
    Ok(())
}

/// Walks one scan starting at `pos` (its entropy-coded data) and returns where its data ends.
fn scan(
    data: &[u8],
    pos: usize,
    header: &[u8],
    frame: &Frame,
    dc: &[Option<Huffman>; 4],
    ac: &[Option<Huffman>; 4],
    restart_interval: usize,
) -> Result<usize, Incomplete> {
    let ns = usize::from(*header.first().ok_or(Incomplete("a scan header is cut short".into()))?);
    let Some(spectral) = header.get(1 + 2 * ns..4 + 2 * ns) else { return fail("a scan header is cut short") };
    let (ss, se, ah) = (spectral[0], spectral[1], spectral[2] >> 4);
    // Scans that do not code every block's first coefficient (progressive AC and refinement
    // scans, with their end-of-band runs) are stepped over to the next marker.
    let walked = ss == 0 && ah == 0 && (frame.progressive || se == 63);
    let mut members = Vec::with_capacity(ns);
    for i in 0..ns {
        let (id, tables) = (header[1 + 2 * i], header[2 + 2 * i]);
        let Some(c) = frame.components.iter().find(|c| c.id == id) else {
            return fail(format!("a scan names component {id}, which the frame does not declare"));
        };
        let (td, ta) = (usize::from(tables >> 4), usize::from(tables & 15));
        let (Some(Some(d)), a) = (dc.get(td), ac.get(ta).and_then(Option::as_ref)) else {
            // Implicit (MJPEG) tables or a table defined nowhere: the decoder's call.
            return Ok(skip_entropy(data, pos));
        };
        if se > 0 && a.is_none() {
            return Ok(skip_entropy(data, pos));
        }
        members.push((*c, d, a));
    }
    if !walked {
        return Ok(skip_entropy(data, pos));
    }
    let hmax = frame.components.iter().map(|c| c.h).max().unwrap_or(1);
    let vmax = frame.components.iter().map(|c| c.v).max().unwrap_or(1);
    // One component: its own blocks, in raster order; several: interleaved MCUs.
    let (mcus, per_mcu): (usize, Vec<usize>) = if let [(c, _, _)] = members[..] {
        let cw = (frame.width * c.h).div_ceil(hmax);
        let ch = (frame.height * c.v).div_ceil(vmax);
        (cw.div_ceil(8) * ch.div_ceil(8), vec![1])
    } else {
        let mx = frame.width.div_ceil(8 * hmax);
        let my = frame.height.div_ceil(8 * vmax);
        (mx * my, members.iter().map(|(c, _, _)| c.h * c.v).collect())
    };
    let blocks_per_mcu: usize = per_mcu.iter().sum();
    let mut bits = Bits::new(data, pos);
    let short = |done: usize| -> Incomplete {
        Incomplete(format!(
            "truncated JPEG: a scan holds {} of the {} blocks that the {}×{} frame header declares \
             (the file is cut short or its header claims a larger image than it encodes)",
            done,
            mcus * blocks_per_mcu,
            frame.width,
            frame.height
        ))
    };
    for mcu in 0..mcus {
        if restart_interval > 0 && mcu > 0 && mcu % restart_interval == 0 && !bits.restart() {
            return Err(short(mcu * blocks_per_mcu));
        }
        for (k, &(_, dc_table, ac_table)) in members.iter().enumerate() {
            for b in 0..per_mcu[k] {
                let done = mcu * blocks_per_mcu + per_mcu[..k].iter().sum::<usize>() + b;
                block(&mut bits, dc_table, ac_table, se).map_err(|e| match e {
                    BlockError::OutOfData => short(done),
                    BlockError::BadCode => Incomplete(format!(
                        "corrupt JPEG: an invalid Huffman code in block {done} of {}",
                        mcus * blocks_per_mcu
                    )),
                })?;
            }
        }
    }
    Ok(skip_entropy(data, bits.pos))
}

enum BlockError {
    OutOfData,
    BadCode,
}

impl From<OutOfData> for BlockError {
    fn from(_: OutOfData) -> Self {
        Self::OutOfData
    }
}

/// One block: the DC difference, then (for `se` > 0) run/size AC codes up to `se` or end-of-block.
fn block(bits: &mut Bits<'_>, dc: &Huffman, ac: Option<&Huffman>, se: u8) -> Result<(), BlockError> {
    let s = bits.symbol(dc)?.ok_or(BlockError::BadCode)?;
    if s > 16 {
        return Err(BlockError::BadCode);
    }
    bits.skip(s)?;
    let Some(ac) = ac.filter(|_| se > 0) else { return Ok(()) };
    let mut k = 1u32;
    while k <= u32::from(se) {
        let rs = bits.symbol(ac)?.ok_or(BlockError::BadCode)?;
        let (run, size) = (u32::from(rs >> 4), rs & 15);
        if size == 0 {
            if run != 15 {
                break;
            }
            k += 16;
        } else {
            k += run + 1;
            bits.skip(size)?;
        }
    }
    Ok(())
}

/// The position of the first marker at or after `pos` that is not a restart marker.
fn skip_entropy(data: &[u8], mut pos: usize) -> usize {
    while pos + 1 < data.len() {
        if data[pos] == 0xFF && !matches!(data[pos + 1], 0x00 | 0xD0..=0xD7 | 0xFF) {
            return pos;
        }
        pos += 1;
    }
    data.len()
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::codecs::jpeg::JpegEncoder;
    use image::{ImageEncoder, RgbImage};

    fn jpeg(image: &RgbImage) -> Vec<u8> {
        let mut out = Vec::new();
        JpegEncoder::new_with_quality(&mut out, 90)
            .write_image(image.as_raw(), image.width(), image.height(), image::ExtendedColorType::Rgb8)
            .unwrap();
        out
    }

    fn textured(w: u32, h: u32) -> RgbImage {
        RgbImage::from_fn(w, h, |x, y| {
            let v = (x.wrapping_mul(2_654_435_761) ^ y.wrapping_mul(40_503)).rotate_left(x % 13) as u8;
            image::Rgb([v, v.wrapping_mul(3), v ^ 0x5a])
        })
    }

    #[test]
    fn complete_files_pass_and_cut_ones_fail() {
        let file = jpeg(&textured(64, 32));
        check_complete(&file).unwrap();
        for cut in [file.len() / 10, file.len() / 2, file.len() - 3, file.len() - 1] {
            let err = check_complete(&file[..cut]).unwrap_err();
            assert!(err.to_string().contains("truncated JPEG"), "cut at {cut}: {err}");
        }
    }

    #[test]
    fn a_large_blank_image_in_few_bytes_is_complete() {
        let file = jpeg(&RgbImage::new(2048, 1024));
        assert!(file.len() < 200_000, "{} bytes", file.len());
        check_complete(&file).unwrap();
    }

    #[test]
    fn a_header_claiming_a_larger_image_fails() {
        let mut file = jpeg(&textured(64, 32));
        let sof = file.windows(2).position(|w| w == [0xFF, 0xC0]).unwrap();
        file[sof + 5..sof + 9].copy_from_slice(&[0x01, 0x00, 0x02, 0x00]); // 512×256
        let err = check_complete(&file).unwrap_err().to_string();
        assert!(err.contains("of the") && err.contains("512×256"), "{err}");
    }
}
