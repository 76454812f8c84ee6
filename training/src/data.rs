//! Training data: stereo samples from a data set in 3D60 layout (real 3D60 or `panodepth synth`
//! output), resized to the training resolution, augmented in ways that keep the vertical-stereo
//! geometry exact, and batched as flat NCHW buffers by a background loader.
//!
//! Augmentations (all applied identically to the top view, the bottom view and the depth, so the
//! pair stays a valid vertical stereo pair):
//! - **longitude roll**: a yaw rotation of the rig is a circular shift of columns on a 360° image;
//! - **horizontal flip**: a mirror about a vertical plane through the rig's axis, also exact;
//! - **colour jitter**: brightness, contrast and saturation, the same for both views (a
//!   photometric loss compares the two views, so a per-view jitter would be noise to it).
//!
//! The loader runs on its own thread with a bounded queue (two batches ahead): decoding PNG/EXR
//! and augmenting overlap with the network step, which uses the rayon pool.

use std::path::Path;
use std::sync::mpsc;
use std::thread;

use panocore::dataset::{Dataset, StereoSample};
use panocore::raster::Plane;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// How samples are altered for training (validation uses [`Augment::none`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Augment {
    /// Random circular shift of the columns (yaw rotation).
    pub roll: bool,
    /// Mirror the columns with probability 1/2.
    pub flip: bool,
    /// Maximum relative change of brightness, contrast and saturation (0 = off).
    pub jitter: f32,
}

impl Augment {
    /// Training default: roll, flip and ±20 % colour jitter.
    pub fn training() -> Self {
        Self { roll: true, flip: true, jitter: 0.2 }
    }

    /// No augmentation (validation, evaluation).
    pub fn none() -> Self {
        Self { roll: false, flip: false, jitter: 0.0 }
    }
}

/// One sample at the training resolution, as planar float data.
#[derive(Clone, Debug, PartialEq)]
pub struct Prepared {
    /// Width and height.
    pub size: [usize; 2],
    /// Bottom (reference) view, RGB/255, planar `[3][h][w]`.
    pub bottom: Vec<f32>,
    /// Top view, same layout.
    pub top: Vec<f32>,
    /// Ground-truth inverse depth of the bottom view in 1/m, 0 where invalid, `[h][w]`.
    pub inv_depth: Vec<f32>,
    /// 1 where the ground truth is valid, else 0.
    pub valid: Vec<f32>,
}

/// A batch: `[batch, 3, h, w]` images and `[batch, 1, h, w]` targets, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Batch {
    /// Number of samples.
    pub len: usize,
    /// Width and height.
    pub size: [usize; 2],
    /// Bottom views.
    pub bottom: Vec<f32>,
    /// Top views.
    pub top: Vec<f32>,
    /// Ground-truth inverse depth (1/m, 0 where invalid).
    pub inv_depth: Vec<f32>,
    /// Validity of the ground truth (1/0).
    pub valid: Vec<f32>,
}

impl Batch {
    fn collate(items: Vec<Prepared>) -> Self {
        let size = items[0].size;
        let mut batch = Batch {
            len: items.len(),
            size,
            bottom: Vec::new(),
            top: Vec::new(),
            inv_depth: Vec::new(),
            valid: Vec::new(),
        };
        for p in items {
            debug_assert_eq!(p.size, size);
            batch.bottom.extend(p.bottom);
            batch.top.extend(p.top);
            batch.inv_depth.extend(p.inv_depth);
            batch.valid.extend(p.valid);
        }
        batch
    }
}

/// Errors of the training data path.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// The data set could not be read.
    #[error(transparent)]
    Dataset(#[from] panocore::Error),
    /// A sample cannot be brought to the training resolution.
    #[error("{name}: {message}")]
    Size {
        /// The sample's name.
        name: String,
        /// What is wrong.
        message: String,
    },
}

/// Opens a data set folder (`split.txt` + files), as written by `panodepth synth`.
///
/// # Errors
/// The reader's errors, naming the file.
pub fn open(dir: &Path) -> Result<Dataset, DataError> {
    Ok(Dataset::open_dir(dir)?)
}

/// Brings a sample to `width` × `width/2` (an integer downscale of the stored size: box filter
/// for colour, mean of the valid depths for depth) and applies `augment`.
///
/// # Errors
/// [`DataError::Size`] when the stored width is not a multiple of `width`.
pub fn prepare(sample: &StereoSample, width: usize, augment: &Augment, rng: &mut impl Rng) -> Result<Prepared, DataError> {
    let (sw, sh) = (sample.depth_m.width(), sample.depth_m.height());
    if width == 0 || sw % width != 0 || sw / width != sh / (width / 2) || (width / 2) * (sw / width) != sh {
        return Err(DataError::Size {
            name: sample.name.clone(),
            message: format!("is {sw}×{sh}; the training width {width} must divide it (an integer downscale)"),
        });
    }
    let f = sw / width;
    let (w, h) = (width, width / 2);
    let mut bottom = downscale_rgb(&sample.bottom, f);
    let mut top = downscale_rgb(&sample.top, f);
    let (mut inv_depth, mut valid) = downscale_inverse_depth(&sample.depth_m, &sample.valid, f);

    let shift = if augment.roll { rng.random_range(0..w) } else { 0 };
    let flip = augment.flip && rng.random_bool(0.5);
    if shift != 0 || flip {
        for plane in bottom.chunks_mut(w * h).chain(top.chunks_mut(w * h)) {
            roll_flip(plane, w, shift, flip);
        }
        roll_flip(&mut inv_depth, w, shift, flip);
        roll_flip(&mut valid, w, shift, flip);
    }
    if augment.jitter > 0.0 {
        let j = augment.jitter;
        let brightness = 1.0 + rng.random_range(-j..=j);
        let contrast = 1.0 + rng.random_range(-j..=j);
        let saturation = 1.0 + rng.random_range(-j..=j);
        // One mean for both views keeps their photometric relation intact.
        let mean = bottom.iter().sum::<f32>() / bottom.len() as f32;
        for img in [&mut bottom, &mut top] {
            jitter(img, w * h, brightness, contrast, saturation, mean);
        }
    }
    Ok(Prepared { size: [w, h], bottom, top, inv_depth, valid })
}

/// Box-filter downscale by `f` into planar RGB/255.
fn downscale_rgb(img: &image::RgbImage, f: usize) -> Vec<f32> {
    let (sw, sh) = (img.width() as usize, img.height() as usize);
    let (w, h) = (sw / f, sh / f);
    let raw = img.as_raw();
    let norm = 1.0 / (255.0 * (f * f) as f32);
    let mut out = vec![0.0; 3 * w * h];
    for y in 0..h {
        for x in 0..w {
            let mut acc = [0u32; 3];
            for sy in y * f..(y + 1) * f {
                for sx in x * f..(x + 1) * f {
                    let p = &raw[3 * (sy * sw + sx)..3 * (sy * sw + sx) + 3];
                    for c in 0..3 {
                        acc[c] += u32::from(p[c]);
                    }
                }
            }
            for c in 0..3 {
                out[c * w * h + y * w + x] = acc[c] as f32 * norm;
            }
        }
    }
    out
}

/// Downscale depth by `f`, as inverse depth: the mean of the valid pixels' inverse depths in each
/// block (averaging in inverse depth keeps the target the network predicts); a block with no
/// valid pixel is invalid.
fn downscale_inverse_depth(depth_m: &Plane<f32>, valid: &Plane<bool>, f: usize) -> (Vec<f32>, Vec<f32>) {
    let (sw, sh) = (depth_m.width(), depth_m.height());
    let (w, h) = (sw / f, sh / f);
    let mut inv = vec![0.0; w * h];
    let mut ok = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            let (mut sum, mut n) = (0.0f32, 0u32);
            for sy in y * f..(y + 1) * f {
                for sx in x * f..(x + 1) * f {
                    let d = *depth_m.get(sx, sy);
                    if *valid.get(sx, sy) && d.is_finite() && d > 0.0 {
                        sum += 1.0 / d;
                        n += 1;
                    }
                }
            }
            if n > 0 {
                inv[y * w + x] = sum / n as f32;
                ok[y * w + x] = 1.0;
            }
        }
    }
    (inv, ok)
}

/// Circular shift of every row by `shift` columns, then an optional mirror of the columns.
fn roll_flip(plane: &mut [f32], w: usize, shift: usize, flip: bool) {
    for row in plane.chunks_mut(w) {
        row.rotate_right(shift);
        if flip {
            row.reverse();
        }
    }
}

/// Saturation about the per-pixel grey, contrast about `mean`, then brightness; clamped to [0,1].
fn jitter(img: &mut [f32], plane: usize, brightness: f32, contrast: f32, saturation: f32, mean: f32) {
    let (r, rest) = img.split_at_mut(plane);
    let (g, b) = rest.split_at_mut(plane);
    for i in 0..plane {
        let grey = (r[i] + g[i] + b[i]) / 3.0;
        for c in [&mut r[i], &mut g[i], &mut b[i]] {
            let v = grey + (*c - grey) * saturation;
            let v = mean + (v - mean) * contrast;
            *c = (v * brightness).clamp(0.0, 1.0);
        }
    }
}

/// The order of sample indices in an epoch: a shuffle seeded by `(seed, epoch)`, so a resumed
/// run sees the same order as an uninterrupted one.
pub fn epoch_order(len: usize, seed: u64, epoch: usize, shuffle: bool) -> Vec<usize> {
    let mut order: Vec<usize> = (0..len).collect();
    if shuffle {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ (epoch as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        order.shuffle(&mut rng);
    }
    order
}

/// Background loader of one epoch's batches (the last, smaller batch is kept).
pub struct Loader {
    rx: mpsc::Receiver<Result<Batch, DataError>>,
    handle: Option<thread::JoinHandle<()>>,
}

impl Loader {
    /// Starts loading `order[skip_batches * batch_size..]` in batches of `batch_size`.
    /// Augmentation randomness is seeded per sample from `(seed, epoch, index)`, so it does not
    /// depend on where a resumed run started.
    pub fn spawn(
        dataset: Dataset,
        order: Vec<usize>,
        batch_size: usize,
        skip_batches: usize,
        width: usize,
        augment: Augment,
        seed: u64,
        epoch: usize,
    ) -> Self {
        let (tx, rx) = mpsc::sync_channel(2);
        let handle = thread::spawn(move || {
            for chunk in order.chunks(batch_size.max(1)).skip(skip_batches) {
                let mut items = Vec::with_capacity(chunk.len());
                let mut failed = None;
                for &i in chunk {
                    let sample_seed = seed ^ ((epoch as u64) << 32) ^ (i as u64).wrapping_mul(0xD1B5_4A32_D192_ED03);
                    let mut rng = ChaCha8Rng::seed_from_u64(sample_seed);
                    match dataset.load(i).map_err(DataError::from).and_then(|s| prepare(&s, width, &augment, &mut rng)) {
                        Ok(p) => items.push(p),
                        Err(e) => {
                            failed = Some(e);
                            break;
                        }
                    }
                }
                let msg = match failed {
                    Some(e) => Err(e),
                    None => Ok(Batch::collate(items)),
                };
                let stop = msg.is_err();
                if tx.send(msg).is_err() || stop {
                    return;
                }
            }
        });
        Self { rx, handle: Some(handle) }
    }
}

impl Iterator for Loader {
    type Item = Result<Batch, DataError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.rx.recv().ok()
    }
}

impl Drop for Loader {
    fn drop(&mut self) {
        // Dropping the receiver makes the thread's pending or next send fail, so it returns;
        // then join it.
        if let Some(h) = self.handle.take() {
            drop(std::mem::replace(&mut self.rx, mpsc::sync_channel(1).1));
            let _ = h.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roll_then_flip_is_a_column_permutation() {
        let w = 6;
        let mut p: Vec<f32> = (0..12).map(|v| v as f32).collect();
        roll_flip(&mut p, w, 2, false);
        assert_eq!(&p[..6], &[4.0, 5.0, 0.0, 1.0, 2.0, 3.0]);
        roll_flip(&mut p, w, 0, true);
        assert_eq!(&p[6..], &[9.0, 8.0, 7.0, 6.0, 11.0, 10.0]);
    }

    #[test]
    fn inverse_depth_downscale_averages_valid_pixels_only() {
        let depth = Plane::from_vec(4, 2, vec![1.0, 2.0, 4.0, f32::INFINITY, 1.0, 2.0, 4.0, 4.0]);
        let valid = Plane::from_vec(4, 2, vec![true, true, true, false, true, true, true, true]);
        let (inv, ok) = downscale_inverse_depth(&depth, &valid, 2);
        assert_eq!(ok, vec![1.0, 1.0]);
        assert!((inv[0] - (1.0 + 0.5 + 1.0 + 0.5) / 4.0).abs() < 1e-6);
        assert!((inv[1] - 0.25).abs() < 1e-6);
    }

    #[test]
    fn epoch_order_is_a_reproducible_permutation() {
        let a = epoch_order(50, 3, 1, true);
        assert_eq!(a, epoch_order(50, 3, 1, true));
        assert_ne!(a, epoch_order(50, 3, 2, true));
        let mut sorted = a.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..50).collect::<Vec<_>>());
    }
}
