//! Files the CLI writes for people and for numpy: `.npy` float maps, colourised depth PNGs.

use std::path::Path;

use anyhow::Context;
use panocore::raster::Plane;

/// Writes a float plane as a `H×W` float32 `.npy` file.
pub fn write_npy(path: &Path, plane: &Plane<f32>) -> anyhow::Result<()> {
    let array = ndarray::Array2::from_shape_vec((plane.height(), plane.width()), plane.data().to_vec())
        .expect("plane shape matches its data");
    ndarray_npy::write_npy(path, &array).with_context(|| format!("writing {}", path.display()))
}

/// Colourises inverse depth (near = bright yellow, far = dark blue, unknown = black) so that a
/// person can read a depth map at a glance; the range is the 2nd–98th percentile of the finite
/// values so that a few outliers do not wash the picture out.
pub fn write_depth_png(path: &Path, depth_m: &Plane<f32>) -> anyhow::Result<()> {
    let mut inv: Vec<f32> = depth_m.data().iter().filter(|d| d.is_finite() && **d > 0.0).map(|d| 1.0 / d).collect();
    inv.sort_by(f32::total_cmp);
    let (lo, hi) = if inv.is_empty() {
        (0.0, 1.0)
    } else {
        (inv[inv.len() * 2 / 100], inv[(inv.len() * 98 / 100).min(inv.len() - 1)].max(inv[inv.len() * 2 / 100] + 1e-6))
    };
    let img = image::RgbImage::from_fn(depth_m.width() as u32, depth_m.height() as u32, |x, y| {
        let d = *depth_m.get(x as usize, y as usize);
        if !(d.is_finite() && d > 0.0) {
            return image::Rgb([0, 0, 0]);
        }
        let t = ((1.0 / d - lo) / (hi - lo)).clamp(0.0, 1.0);
        image::Rgb(colormap(t))
    });
    img.save(path).with_context(|| format!("writing {}", path.display()))
}

/// A perceptually ordered ramp (dark blue → magenta → orange → yellow), close to "plasma".
fn colormap(t: f32) -> [u8; 3] {
    const STOPS: [[f32; 3]; 5] =
        [[13.0, 8.0, 135.0], [126.0, 3.0, 168.0], [204.0, 71.0, 120.0], [248.0, 149.0, 64.0], [240.0, 249.0, 33.0]];
    let s = t * (STOPS.len() - 1) as f32;
    let i = (s.floor() as usize).min(STOPS.len() - 2);
    let f = s - i as f32;
    let c = |k: usize| (STOPS[i][k] * (1.0 - f) + STOPS[i + 1][k] * f).round() as u8;
    [c(0), c(1), c(2)]
}

/// Writes the valid pixels of a depth map as a coloured point cloud (binary little-endian PLY,
/// bottom camera frame: +X at the image centre, +Z up, metres).
pub fn write_ply(path: &Path, depth_m: &Plane<f32>, colour: &image::RgbImage) -> anyhow::Result<()> {
    use std::io::Write;
    let size = depth_m.equirect()?;
    let points = panocore::geometry::back_project(size, depth_m.data());
    let mut body = Vec::with_capacity(points.len() * 15);
    for (i, p) in &points {
        for c in p {
            body.extend_from_slice(&(*c as f32).to_le_bytes());
        }
        let px = colour.get_pixel((i % size.width()) as u32, (i / size.width()) as u32);
        body.extend_from_slice(&px.0);
    }
    let header = format!(
        "ply\nformat binary_little_endian 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
        points.len()
    );
    let mut file = std::io::BufWriter::new(std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?);
    file.write_all(header.as_bytes()).and_then(|()| file.write_all(&body)).with_context(|| format!("writing {}", path.display()))
}
