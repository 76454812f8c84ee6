//! Between images and tensors: RGB8 panoramas of any 2:1 size → the model's NCHW input at its
//! native resolution; the model's output map → the caller's resolution.

use image::imageops::{self, FilterType};
use image::RgbImage;
use ndarray::Array4;

use super::Error;

/// Packs images into one `[N, 3, height, width]` tensor of RGB / 255, resizing each to the model's
/// native size first (triangle filter: bilinear when enlarging, area-weighted when shrinking, so a
/// 1024×512 input is not aliased down to 512×256).
pub fn input_tensor(images: &[&RgbImage], width: usize, height: usize) -> Array4<f32> {
    let frames: Vec<Vec<f32>> = images.iter().map(|image| input_frame(image, width, height)).collect();
    stack_frames(&frames, width, height).expect("frames made at the tensor's size")
}

/// One image as a `[3, height, width]` frame (row-major, RGB / 255) at the given size, resized as
/// [`input_tensor`] does. The batcher's callers prepare their frame this way, each on its own
/// thread, so that only the copy into the batch happens on the batch worker.
pub fn input_frame(image: &RgbImage, width: usize, height: usize) -> Vec<f32> {
    let resized;
    let image = if image.width() as usize == width && image.height() as usize == height {
        image
    } else {
        resized = imageops::resize(image, width as u32, height as u32, FilterType::Triangle);
        &resized
    };
    let plane = width * height;
    let mut frame = vec![0.0f32; 3 * plane];
    for (i, px) in image.pixels().enumerate() {
        for c in 0..3 {
            frame[c * plane + i] = f32::from(px.0[c]) / 255.0;
        }
    }
    frame
}

/// Frames made by [`input_frame`] stacked into one `[N, 3, height, width]` tensor.
///
/// # Errors
/// A frame whose length is not `3 · width · height`.
pub fn stack_frames(frames: &[Vec<f32>], width: usize, height: usize) -> Result<Array4<f32>, Error> {
    let len = 3 * width * height;
    let mut data = Vec::with_capacity(frames.len() * len);
    for (i, frame) in frames.iter().enumerate() {
        if frame.len() != len {
            return Err(Error::Frame(format!("input frame {i} has {} values, expected 3×{height}×{width} = {len}", frame.len())));
        }
        data.extend_from_slice(frame);
    }
    Array4::from_shape_vec((frames.len(), 3, height, width), data).map_err(|e| Error::Frame(e.to_string()))
}

/// Resizes a single-channel map (row-major `height × width`) to `out_width × out_height`
/// bilinearly with pixel-centre alignment (ONNX `half_pixel`), wrapping across the longitude seam
/// and clamping at the poles; a copy when the sizes agree. Values are metric (inverse depth up to
/// 10/m), so this is done here rather than with `image`, whose float resize clamps to [0, 1].
pub fn resize_map(map: &[f32], width: usize, height: usize, out_width: usize, out_height: usize) -> Vec<f32> {
    assert_eq!(map.len(), width * height, "map does not match {width}×{height}");
    if (width, height) == (out_width, out_height) {
        return map.to_vec();
    }
    let (sx, sy) = (width as f32 / out_width as f32, height as f32 / out_height as f32);
    // Horizontal taps per output column, computed once: (left, right, weight of right).
    let columns: Vec<(usize, usize, f32)> = (0..out_width)
        .map(|x| {
            let fx = (x as f32 + 0.5) * sx - 0.5;
            let x0 = fx.floor();
            let left = (x0 as isize).rem_euclid(width as isize) as usize;
            (left, (left + 1) % width, fx - x0)
        })
        .collect();
    let mut out = Vec::with_capacity(out_width * out_height);
    for y in 0..out_height {
        let fy = ((y as f32 + 0.5) * sy - 0.5).clamp(0.0, (height - 1) as f32);
        let y0 = fy.floor() as usize;
        let y1 = (y0 + 1).min(height - 1);
        let wy = fy - y0 as f32;
        let (r0, r1) = (&map[y0 * width..(y0 + 1) * width], &map[y1 * width..(y1 + 1) * width]);
        out.extend(columns.iter().map(|&(l, r, wx)| {
            let top = r0[l] + (r0[r] - r0[l]) * wx;
            let bottom = r1[l] + (r1[r] - r1[l]) * wx;
            top + (bottom - top) * wy
        }));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packs_planar_rgb_scaled_to_unit_range() {
        let img = RgbImage::from_fn(4, 2, |x, y| image::Rgb([x as u8 * 10, y as u8 * 100, 255]));
        let t = input_tensor(&[&img, &img], 4, 2);
        assert_eq!(t.shape(), &[2, 3, 2, 4]);
        assert_eq!(t[[1, 0, 1, 3]], 30.0 / 255.0);
        assert_eq!(t[[0, 1, 1, 0]], 100.0 / 255.0);
        assert_eq!(t[[0, 2, 0, 0]], 1.0);
        // A frame is one image of that tensor; stacking frames gives the same tensor.
        let f = input_frame(&img, 4, 2);
        assert_eq!(f.len(), 3 * 4 * 2);
        assert_eq!(stack_frames(&[f.clone(), f], 4, 2).unwrap(), t);
        assert!(stack_frames(&[vec![0.0; 5]], 4, 2).unwrap_err().to_string().contains("frame 0"));
    }

    #[test]
    fn resizing_keeps_metric_values_and_interpolates_linearly() {
        // Values above 1 must survive (inverse depth reaches 10/m).
        let constant = vec![7.5f32; 8 * 4];
        assert!(resize_map(&constant, 8, 4, 16, 8).iter().all(|v| (v - 7.5).abs() < 1e-6));
        // A vertical ramp v(y) = y is reproduced exactly at half-pixel positions inside the image.
        let ramp: Vec<f32> = (0..32).map(|i| (i / 8) as f32).collect();
        let up = resize_map(&ramp, 8, 4, 16, 8);
        // Output row 3 has centre 3.5 → input coordinate 3.5·0.5 − 0.5 = 1.25.
        assert!(up[16 * 3..16 * 4].iter().all(|v| (v - 1.25).abs() < 1e-6), "{:?}", &up[48..64]);
        // Rows beyond the last input centre clamp (the poles), they do not extrapolate.
        assert!(up[16 * 7..].iter().all(|v| (v - 3.0).abs() < 1e-6));
        // Longitude wraps: output column 0 blends input columns 7 and 0.
        let mut seam = vec![0.0f32; 8 * 4];
        for y in 0..4 {
            seam[y * 8 + 7] = 4.0;
        }
        let up = resize_map(&seam, 8, 4, 16, 8);
        assert!((up[0] - 4.0 * 0.25).abs() < 1e-6, "{}", up[0]);
        // Downsampling a map to half size averages pairs.
        let down = resize_map(&ramp, 8, 4, 4, 2);
        assert!((down[0] - 0.5).abs() < 1e-6 && (down[4] - 2.5).abs() < 1e-6, "{down:?}");
    }
}
