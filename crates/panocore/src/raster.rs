//! Image types shared by every module: colour is `image::RgbImage`; single- and multi-channel float
//! maps are [`Plane`]s in row-major order.

pub use image::RgbImage;

use crate::geometry::Equirect;

/// A row-major `height × width` grid of `T` (depth in metres, confidence, normals, …).
#[derive(Clone, Debug, PartialEq)]
pub struct Plane<T> {
    width: usize,
    height: usize,
    data: Vec<T>,
}

impl<T: Clone> Plane<T> {
    pub fn filled(width: usize, height: usize, value: T) -> Self {
        Self { width, height, data: vec![value; width * height] }
    }
}

impl<T> Plane<T> {
    /// # Panics
    /// If `data.len() != width·height` (a programming error, not an input error).
    pub fn from_vec(width: usize, height: usize, data: Vec<T>) -> Self {
        assert_eq!(data.len(), width * height, "plane data does not match {width}×{height}");
        Self { width, height, data }
    }
    pub fn width(&self) -> usize {
        self.width
    }
    pub fn height(&self) -> usize {
        self.height
    }
    pub fn data(&self) -> &[T] {
        &self.data
    }
    pub fn data_mut(&mut self) -> &mut [T] {
        &mut self.data
    }
    pub fn into_vec(self) -> Vec<T> {
        self.data
    }
    pub fn get(&self, x: usize, y: usize) -> &T {
        &self.data[y * self.width + x]
    }
    pub fn set(&mut self, x: usize, y: usize, value: T) {
        self.data[y * self.width + x] = value;
    }
    pub fn row(&self, y: usize) -> &[T] {
        &self.data[y * self.width..(y + 1) * self.width]
    }
    /// The equirectangular size, if this plane has one.
    pub fn equirect(&self) -> Result<Equirect, crate::geometry::GeometryError> {
        Equirect::new(self.width, self.height)
    }
}

/// Radial depth in metres (`+∞` or NaN where unknown).
pub type DepthMap = Plane<f32>;
/// Unit surface normals in the world frame of the camera that saw them.
pub type NormalMap = Plane<[f32; 3]>;
