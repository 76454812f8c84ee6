//! A stereo pair checked once, where it enters: both images the same size, and that size an
//! equirectangular grid ([`Equirect`]: 2:1, large enough). Every stage after that takes the pair
//! and relies on these rules instead of checking them again.

use crate::geometry::Equirect;
use crate::raster::{Plane, RgbImage};
use crate::{Error, Result};

/// An image whose size a [`StereoPair`] checks.
pub trait Dims {
    /// `(width, height)` in pixels.
    fn dims(&self) -> (usize, usize);
}

impl<T> Dims for Plane<T> {
    fn dims(&self) -> (usize, usize) {
        (self.width(), self.height())
    }
}

impl Dims for RgbImage {
    fn dims(&self) -> (usize, usize) {
        (self.width() as usize, self.height() as usize)
    }
}

impl<I: Dims> Dims for &I {
    fn dims(&self) -> (usize, usize) {
        (**self).dims()
    }
}

/// The top and bottom panoramas of one rig, the same equirectangular size. `I` is the image (or a
/// reference to it: `StereoPair<&RgbImage>` borrows the caller's images).
#[derive(Clone, Copy, Debug)]
pub struct StereoPair<I> {
    top: I,
    bottom: I,
    size: Equirect,
}

impl<I: Dims> StereoPair<I> {
    /// # Errors
    /// [`Error::InvalidInput`] when the images differ in size; [`Error::Geometry`] when the size
    /// is not an equirectangular grid.
    pub fn new(top: I, bottom: I) -> Result<Self> {
        let ((tw, th), (bw, bh)) = (top.dims(), bottom.dims());
        if (tw, th) != (bw, bh) {
            return Err(Error::invalid(format!("top image is {tw}×{th} but bottom image is {bw}×{bh}: the pair must have the same size")));
        }
        let size = Equirect::new(bw, bh)?;
        Ok(Self { top, bottom, size })
    }
}

impl<I> StereoPair<I> {
    pub fn top(&self) -> &I {
        &self.top
    }
    pub fn bottom(&self) -> &I {
        &self.bottom
    }
    /// The grid both images share.
    pub fn size(&self) -> Equirect {
        self.size
    }
    pub fn into_parts(self) -> (I, I) {
        (self.top, self.bottom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_are_checked_once_here() {
        let p = |w, h| Plane::from_vec(w, h, vec![0u8; w * h]);
        let pair = StereoPair::new(p(64, 32), p(64, 32)).unwrap();
        assert_eq!((pair.size().width(), pair.size().height()), (64, 32));
        let msg = StereoPair::new(p(64, 32), p(32, 16)).unwrap_err().to_string();
        assert!(msg.contains("64×32") && msg.contains("32×16") && msg.contains("same size"), "{msg}");
        assert!(matches!(StereoPair::new(p(60, 32), p(60, 32)), Err(Error::Geometry(_))));
        let (a, b) = (p(64, 32), p(64, 32));
        let borrowed = StereoPair::new(&a, &b).unwrap();
        assert!(std::ptr::eq(*borrowed.top(), &a));
    }
}
