//! Between images and tensors: RGB8 panoramas of any 2:1 size → the model's NCHW input at its
//! native resolution; the model's output map → the caller's resolution.

use image::imageops::{self, FilterType};
use image::{ImageBuffer, Luma, RgbImage};
use ndarray::Array4;

/// Packs images into one `[N, 3, height, width]` tensor of RGB / 255, resizing each to the model's
/// native size first (triangle filter: bilinear when enlarging, area-weighted when shrinking, so a
/// 1024×512 input is not aliased down to 512×256).
pub fn input_tensor(images: &[&RgbImage], width: usize, height: usize) -> Array4<f32> {
    let mut tensor = Array4::<f32>::zeros((images.len(), 3, height, width));
    for (n, image) in images.iter().enumerate() {
        let resized;
        let image = if image.width() as usize == width && image.height() as usize == height {
            *image
        } else {
            resized = imageops::resize(*image, width as u32, height as u32, FilterType::Triangle);
            &resized
        };
        for (x, y, px) in image.enumerate_pixels() {
            for c in 0..3 {
                tensor[[n, c, y as usize, x as usize]] = f32::from(px.0[c]) / 255.0;
            }
        }
    }
    tensor
}

/// Resizes a single-channel map (row-major `height × width`) to `out_width × out_height`
/// bilinearly; a no-op copy when the sizes agree.
pub fn resize_map(map: &[f32], width: usize, height: usize, out_width: usize, out_height: usize) -> Vec<f32> {
    if (width, height) == (out_width, out_height) {
        return map.to_vec();
    }
    let buffer: ImageBuffer<Luma<f32>, Vec<f32>> =
        ImageBuffer::from_raw(width as u32, height as u32, map.to_vec()).expect("map matches its size");
    imageops::resize(&buffer, out_width as u32, out_height as u32, FilterType::Triangle).into_raw()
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
    }

    #[test]
    fn resizing_keeps_a_constant_and_a_linear_ramp() {
        let constant = vec![2.5f32; 8 * 4];
        assert!(resize_map(&constant, 8, 4, 16, 8).iter().all(|v| (v - 2.5).abs() < 1e-6));
        // Upsampling a horizontal ramp ×2 keeps it monotone and within range.
        let ramp: Vec<f32> = (0..32).map(|i| (i % 8) as f32).collect();
        let up = resize_map(&ramp, 8, 4, 16, 8);
        let row = &up[16 * 3..16 * 4];
        assert!(row.windows(2).all(|w| w[1] >= w[0] - 1e-6), "{row:?}");
        assert!(row[0] >= 0.0 && row[15] <= 7.0);
    }
}
