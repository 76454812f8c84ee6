//! Rendering a [`Scene`] into equirectangular colour, depth and normal images.
//!
//! * Colour: 2×2 stratified rays per pixel (offsets ±¼ pixel), averaged in linear light, then
//!   tone-mapped (`1 − e^{−x}`) and sRGB-encoded. Shading is Lambertian with the room's fixed
//!   lights, shadows and ambient: it does not depend on the viewpoint, so all views agree.
//! * Depth and normal: from the pixel-centre ray. Depth is the radial distance from the view's own
//!   centre in metres (`+∞` where nothing is hit); normals are unit, world (= rig) frame.
//! * Rows are rendered in parallel with rayon; every pixel is a pure function of the scene and its
//!   coordinates, so the output is bitwise identical for any number of threads.

use rayon::prelude::*;

use super::scene::{Ray, Scene};
use crate::dataset::View;
use crate::geometry::{Equirect, Vec3};
use crate::raster::{DepthMap, NormalMap, Plane, RgbImage};

/// The three images of one view.
#[derive(Clone, Debug, PartialEq)]
pub struct ViewRender {
    pub color: RgbImage,
    /// Radial distance from this view's centre, metres; `+∞` where invalid.
    pub depth: DepthMap,
    /// Unit normals in the world frame.
    pub normal: NormalMap,
}

/// Centre of a view's camera in the rig frame (`Left_Down` at the origin, `Up` at `(0, 0, B)`,
/// `Right` at `(0, −B, 0)`).
pub fn view_centre(view: View, baseline_m: f64) -> Vec3 {
    match view {
        View::LeftDown => [0.0, 0.0, 0.0],
        View::Right => [0.0, -baseline_m, 0.0],
        View::Up => [0.0, 0.0, baseline_m],
    }
}

/// Sub-pixel offsets of the colour rays.
const SUBPIXELS: [(f64, f64); 4] = [(-0.25, -0.25), (0.25, -0.25), (-0.25, 0.25), (0.25, 0.25)];

/// Renders one equirectangular view from `camera_centre` (rig frame).
pub fn render_view(scene: &Scene, size: Equirect, camera_centre: Vec3) -> ViewRender {
    let (w, h) = (size.width(), size.height());
    let mut color = vec![0u8; w * h * 3];
    let mut depth = vec![f32::INFINITY; w * h];
    let mut normal = vec![[0.0f32; 3]; w * h];
    color
        .par_chunks_mut(w * 3)
        .zip(depth.par_chunks_mut(w))
        .zip(normal.par_chunks_mut(w))
        .enumerate()
        .for_each(|(y, ((color_row, depth_row), normal_row))| {
            for x in 0..w {
                let ray = Ray::new(camera_centre, size.ray(x as f64, y as f64));
                let centre = scene.intersect(&ray);
                if let Some(hit) = centre {
                    depth_row[x] = hit.t as f32;
                    normal_row[x] = hit.normal.map(|c| c as f32);
                }
                // Lighting (the shadow rays: most of the cost) is computed once at the pixel
                // centre and shared by the sub-pixel rays that land on the same surface; texture
                // is still sampled per ray, so it stays anti-aliased. Rays that land elsewhere
                // (silhouettes) are lit on their own.
                let centre_light = centre.map(|hit| (hit, scene.irradiance(ray.at(hit.t), &hit)));
                let mut sum = [0.0f64; 3];
                for (dx, dy) in SUBPIXELS {
                    let ray = Ray::new(camera_centre, size.ray(x as f64 + dx, y as f64 + dy));
                    if let Some(hit) = scene.intersect(&ray) {
                        let p = ray.at(hit.t);
                        let irradiance = match centre_light {
                            Some((c, light)) if c.same_surface(&hit) => light,
                            _ => scene.irradiance(p, &hit),
                        };
                        let albedo = scene.albedo(p, &hit);
                        for c in 0..3 {
                            sum[c] += albedo[c] * irradiance[c];
                        }
                    }
                }
                for c in 0..3 {
                    color_row[3 * x + c] = encode(sum[c] / SUBPIXELS.len() as f64);
                }
            }
        });
    ViewRender {
        color: RgbImage::from_raw(w as u32, h as u32, color).expect("buffer matches the size"),
        depth: Plane::from_vec(w, h, depth),
        normal: Plane::from_vec(w, h, normal),
    }
}

/// Renders the three views of the rig in [`View::ALL`] order (`Left_Down`, `Right`, `Up`).
pub fn render_sample(scene: &Scene, size: Equirect, baseline_m: f64) -> [ViewRender; 3] {
    View::ALL.map(|view| render_view(scene, size, view_centre(view, baseline_m)))
}

/// Linear radiance → 8-bit sRGB, with a soft shoulder so highlights do not clip abruptly.
fn encode(linear: f64) -> u8 {
    let mapped = 1.0 - (-linear).exp();
    let srgb = if mapped <= 0.003_130_8 { 12.92 * mapped } else { 1.055 * mapped.powf(1.0 / 2.4) - 0.055 };
    (srgb * 255.0 + 0.5).clamp(0.0, 255.0) as u8
}

/// Optional per-camera sensor model (off by default): a gain and Gaussian-like noise, both
/// drawn deterministically from `seed`, applied to a rendered colour image. Models the small
/// exposure and noise differences of real rigs.
pub fn apply_sensor_model(image: &mut RgbImage, gain: f64, noise_sigma: f64, seed: u32) {
    for (i, v) in image.as_mut().iter_mut().enumerate() {
        // Sum of four uniforms: a cheap, smooth approximation of a Gaussian (variance 4/12).
        let n: f64 = (0..4).map(|k| super::texture::hash01(i as i64, k, seed)).sum::<f64>() - 2.0;
        let noisy = f64::from(*v) * gain + n * noise_sigma * 3f64.sqrt();
        *v = noisy.round().clamp(0.0, 255.0) as u8;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{dot, norm};
    use crate::synth::{Material, Pattern, Preset};

    #[test]
    fn depth_of_a_known_wall_is_the_analytic_distance() {
        let m = Material { pattern: Pattern::Noise, colors: [[0.8; 3], [0.2; 3], [0.5; 3]], scale_m: 0.2, transposed: false, seed: 9 };
        // The camera 1.5 m from the +X wall, 2.5 m from −X, 2 m from ±Y, 1.2 m above the floor.
        let scene = crate::synth::Scene::bare_box([-2.5, -2.0, -1.2], [1.5, 2.0, 1.6], m);
        let size = Equirect::with_height(64);
        for view in View::ALL {
            let c = view_centre(view, 0.26);
            let r = render_view(&scene, size, c);
            for y in 0..64 {
                for x in 0..128 {
                    let d = size.ray(x as f64, y as f64);
                    // Distance to each plane along the ray; the nearest positive is the wall hit.
                    let lo = [-2.5, -2.0, -1.2];
                    let hi = [1.5, 2.0, 1.6];
                    let t = (0..3)
                        .map(|a| if d[a] > 0.0 { (hi[a] - c[a]) / d[a] } else { (lo[a] - c[a]) / d[a] })
                        .fold(f64::INFINITY, f64::min);
                    let got = *r.depth.get(x, y) as f64;
                    assert!((got - t).abs() < 1e-5 * t, "{view:?} ({x},{y}): {got} vs {t}");
                    let n = r.normal.get(x, y).map(f64::from);
                    assert!((norm(n) - 1.0).abs() < 1e-6 && dot(n, d) < 0.0);
                }
            }
        }
    }

    #[test]
    fn rendering_is_deterministic_and_thread_count_independent() {
        let scene = crate::synth::Scene::generate(Preset::Standard, 5, 2);
        let size = Equirect::with_height(32);
        let a = render_sample(&scene, size, 0.26);
        let single = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let b = single.install(|| render_sample(&scene, size, 0.26));
        let three = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap();
        let c = three.install(|| render_sample(&scene, size, 0.26));
        assert_eq!(a, b);
        assert_eq!(a, c);
        assert_ne!(a[0].color, a[2].color, "views must differ");
    }

    #[test]
    fn generated_views_have_sane_depths_and_exposure() {
        let size = Equirect::with_height(48);
        for preset in Preset::ALL {
            for index in 0..6 {
                let scene = crate::synth::Scene::generate(preset, 11, index);
                for r in render_sample(&scene, size, preset.default_baseline_m()) {
                    let d = r.depth.data();
                    assert!(d.iter().all(|v| v.is_finite()), "closed rooms have no holes");
                    let min = d.iter().copied().fold(f32::INFINITY, f32::min);
                    let max = d.iter().copied().fold(0.0, f32::max);
                    assert!(min >= 0.49 && max < 60.0, "{preset} #{index}: depth {min}..{max}");
                    let mean = r.color.as_raw().iter().map(|&v| f64::from(v)).sum::<f64>() / r.color.as_raw().len() as f64;
                    assert!((40.0..220.0).contains(&mean), "{preset} #{index}: mean grey {mean}");
                }
            }
        }
    }

    #[test]
    fn sensor_model_is_deterministic_and_small() {
        let mut a = RgbImage::from_pixel(16, 8, image::Rgb([100, 150, 200]));
        let mut b = a.clone();
        apply_sensor_model(&mut a, 1.02, 1.0, 3);
        apply_sensor_model(&mut b, 1.02, 1.0, 3);
        assert_eq!(a, b);
        let mean = a.as_raw().iter().map(|&v| f64::from(v)).sum::<f64>() / a.as_raw().len() as f64;
        assert!((mean - 153.0).abs() < 1.0, "{mean}");
    }
}
