//! Rendering a [`Scene`] into equirectangular colour, depth and normal images.
//!
//! * Colour: 2×2 stratified rays per pixel (offsets ±¼ pixel), averaged in linear light, then
//!   tone-mapped (`1 − e^{−x}`) and sRGB-encoded. Shading is Lambertian with the room's fixed
//!   lights, shadows and ambient: it does not depend on the viewpoint, so all views agree.
//! * Depth and normal: from the pixel-centre ray. Depth is the radial distance from the view's own
//!   centre in metres (`+∞` where nothing is hit); normals are unit, world (= rig) frame.
//! * Rows are rendered in parallel with rayon; every pixel is a pure function of the scene and its
//!   coordinates, so the output is bitwise identical for any number of threads.
//!
//! What keeps it fast (a 512 × 256 sample has 3 × 131 072 pixels, each with five rays, four
//! texture samples and a shadow ray per light):
//! * each ray tests only the solids that a per-camera or per-light direction index
//!   ([`super::cull`]) lists for its direction;
//! * ray directions come from per-row and per-column sine tables;
//! * a view is rendered in two passes, pixel-centre rays then colour, so that a pixel whose
//!   centre ray and its eight neighbours' all hit one flat face intersects its sub-pixel rays
//!   with that face's plane instead of the scene;
//! * the shadow rays are cast once per pixel, at its centre, and the lighting shared by the
//!   sub-pixel rays on the same surface;
//! * the sRGB encoding is a table lookup.

use std::sync::OnceLock;

use rayon::prelude::*;

use super::cull::DirectionIndex;
use super::preset::Rgb;
use super::scene::{Hit, Scene};
use super::shapes::{Aabb, Ray};
use crate::dataset::View;
use crate::geometry::{Equirect, Vec3, add, scale, sub};
use crate::raster::{DepthMap, NormalMap, Plane, RgbImage};
use crate::rig::{Mat3, Rotation, apply};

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

/// Sub-pixel offsets of the colour rays, as indices into [`OFFSETS`] (column, row).
const SUBPIXELS: [(usize, usize); 4] = [(0, 0), (2, 0), (0, 2), (2, 2)];

/// The offsets (pixels) at which rays are cast along each axis: the ¼-pixel strata of the colour
/// rays and the pixel centre (index 1) for depth and normals.
const OFFSETS: [f64; 3] = [-0.25, 0.0, 0.25];

/// Index of the pixel-centre offset in [`OFFSETS`].
const CENTRE: usize = 1;

/// Renders one equirectangular view from `camera_centre` (rig frame).
pub fn render_view(scene: &Scene, size: Equirect, camera_centre: Vec3) -> ViewRender {
    Tracer::new(scene).render(size, camera_centre, None)
}

/// Renders one view from `camera_centre` with the camera turned by `rotation` (its own frame →
/// the rig frame, see [`crate::rig`]): the pixel at direction `u` shows the scene along `R·u`.
/// Depth stays the radial distance from the centre; normals stay in the rig frame. `None` or the
/// identity renders exactly what [`render_view`] does.
pub fn render_view_rotated(scene: &Scene, size: Equirect, camera_centre: Vec3, rotation: Option<&Rotation>) -> ViewRender {
    Tracer::new(scene).render(size, camera_centre, orientation(rotation))
}

/// Renders the three views of the rig in [`View::ALL`] order (`Left_Down`, `Right`, `Up`).
pub fn render_sample(scene: &Scene, size: Equirect, baseline_m: f64) -> [ViewRender; 3] {
    render_sample_rotated(scene, size, baseline_m, crate::rig::VERTICAL, &Rotation::IDENTITY)
}

/// As [`render_sample`] with the `Up` camera `baseline_m` along the unit vector
/// `baseline_direction` (see [`crate::rig`]) and turned by `top_rotation`.
pub fn render_sample_rotated(scene: &Scene, size: Equirect, baseline_m: f64, baseline_direction: Vec3, top_rotation: &Rotation) -> [ViewRender; 3] {
    let tracer = Tracer::new(scene);
    View::ALL.map(|view| {
        let (turn, centre) = match view {
            View::Up => (orientation(Some(top_rotation)), baseline_direction.map(|c| c * baseline_m)),
            _ => (None, view_centre(view, baseline_m)),
        };
        tracer.render(size, centre, turn)
    })
}

/// The matrix of a rotation other than the identity.
fn orientation(rotation: Option<&Rotation>) -> Option<Mat3> {
    rotation.filter(|r| !r.is_identity()).map(Rotation::matrix)
}

/// A scene prepared for ray casting: one culling index per light for its shadow rays (shared by
/// every view), and the solids' bounding boxes for the per-camera index.
struct Tracer<'a> {
    scene: &'a Scene,
    bounds: Vec<Aabb>,
    lights: Vec<DirectionIndex>,
}

impl<'a> Tracer<'a> {
    fn new(scene: &'a Scene) -> Self {
        let bounds: Vec<Aabb> = scene.solids.iter().map(|s| s.shape.bounds()).collect();
        let lights = scene.lights.iter().map(|l| DirectionIndex::new(l.position, &bounds)).collect();
        Self { scene, bounds, lights }
    }

    /// Light arriving at `p` on `hit`, each shadow ray testing only the solids its light's index
    /// lists for the segment's direction.
    fn irradiance(&self, p: Vec3, hit: &Hit) -> Rgb {
        let scene = self.scene;
        let origin = Scene::shadow_origin(p, hit);
        scene.irradiance_with(p, hit, |i| {
            let light = scene.lights[i].position;
            let mut candidates = self.lights[i].candidates(sub(origin, light)).peekable();
            // With no solid to test only the hit's recess could block the light: skip building the ray.
            if candidates.peek().is_none() && hit.recess.is_none() {
                return false;
            }
            scene.occluded_among(p, hit, light, candidates)
        })
    }

    fn render(&self, size: Equirect, camera_centre: Vec3, orientation: Option<Mat3>) -> ViewRender {
        let view = ViewCaster {
            tracer: self,
            size,
            centre: camera_centre,
            index: DirectionIndex::new(camera_centre, &self.bounds),
            rays: RayTable::new(size),
            orientation,
        };
        let (w, h) = (size.width(), size.height());
        // Pass 1: the pixel-centre rays (depth, normals, and what pass 2 compares neighbours by).
        let mut hits: Vec<Option<Hit>> = vec![None; w * h];
        hits.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
            for (x, hit) in row.iter_mut().enumerate() {
                *hit = view.cast(x, CENTRE, y, CENTRE).1;
            }
        });
        let depth = hits.iter().map(|hit| hit.map_or(f32::INFINITY, |hit| hit.t as f32)).collect();
        let normal = hits.iter().map(|hit| hit.map_or([0.0; 3], |hit| hit.normal.map(|c| c as f32))).collect();
        let faces: Vec<Option<u64>> = hits.iter().map(|hit| hit.and_then(|hit| hit.face_key())).collect();
        // Pass 2: colour.
        let mut color = vec![0u8; w * h * 3];
        color.par_chunks_mut(w * 3).enumerate().for_each(|(y, row)| {
            for (x, rgb) in row.chunks_exact_mut(3).enumerate() {
                let inside_face = view.inside_face(&faces, x, y);
                rgb.copy_from_slice(&view.color(hits[y * w + x], inside_face, x, y).map(encode));
            }
        });
        ViewRender {
            color: RgbImage::from_raw(w as u32, h as u32, color).expect("buffer matches the size"),
            depth: Plane::from_vec(w, h, depth),
            normal: Plane::from_vec(w, h, normal),
        }
    }
}

/// One view being rendered: the camera's culling index and ray directions.
struct ViewCaster<'t, 's> {
    tracer: &'t Tracer<'s>,
    size: Equirect,
    centre: Vec3,
    index: DirectionIndex,
    rays: RayTable,
    /// The camera's rotation into the rig frame; `None`: aligned with it.
    orientation: Option<Mat3>,
}

impl ViewCaster<'_, '_> {
    /// Rig-frame direction of the ray through `(x + OFFSETS[dx], y + OFFSETS[dy])`.
    fn direction(&self, x: usize, dx: usize, y: usize, dy: usize) -> Vec3 {
        let d = self.rays.direction(x, dx, y, dy);
        self.orientation.as_ref().map_or(d, |m| apply(m, d))
    }

    /// Casts the ray through `(x + OFFSETS[dx], y + OFFSETS[dy])` against the whole scene.
    fn cast(&self, x: usize, dx: usize, y: usize, dy: usize) -> (Ray, Option<Hit>) {
        let ray = Ray::new(self.centre, self.direction(x, dx, y, dy));
        (ray, self.tracer.scene.intersect_among(&ray, self.index.candidates(ray.dir)))
    }

    /// Whether pixel `(x, y)`'s centre ray and those of its eight neighbours (wrapping in
    /// longitude; the first and last rows have no row beyond) all hit one flat face: then its
    /// sub-pixel rays, which point between those rays, hit that face too (see
    /// [`Scene::hit_on_face`]) and need not be cast against the whole scene.
    /// `faces` holds the [`Hit::face_key`] of every pixel's centre hit.
    fn inside_face(&self, faces: &[Option<u64>], x: usize, y: usize) -> bool {
        let (w, h) = (self.size.width(), self.size.height());
        let centre = faces[y * w + x];
        if centre.is_none() || y == 0 || y + 1 == h {
            return false;
        }
        let (left, right) = (if x == 0 { w - 1 } else { x - 1 }, if x + 1 == w { 0 } else { x + 1 });
        [y - 1, y, y + 1].iter().all(|&ny| [left, x, right].iter().all(|&nx| faces[ny * w + nx] == centre))
    }

    /// Linear-RGB colour of pixel `(x, y)`, whose centre ray hit `centre`: the mean radiance of
    /// the [`SUBPIXELS`] rays.
    ///
    /// Lighting (the shadow rays) is computed once at the pixel centre and shared by the
    /// sub-pixel rays that land on the same surface; texture is sampled per ray, so it stays
    /// anti-aliased. Inside a face ([`Self::inside_face`]) a sub-pixel ray's hit is its
    /// intersection with the face's plane; elsewhere it is cast against the whole scene, and
    /// lit on its own where it lands on another surface (silhouettes).
    fn color(&self, centre: Option<Hit>, inside_face: bool, x: usize, y: usize) -> Rgb {
        let scene = self.tracer.scene;
        let lit = centre.map(|hit| {
            let p = add(self.centre, scale(self.direction(x, CENTRE, y, CENTRE), hit.t));
            (hit, self.tracer.irradiance(p, &hit), p)
        });
        let mut sum = [0.0f64; 3];
        for (dx, dy) in SUBPIXELS {
            let dir = self.direction(x, dx, y, dy);
            // Inside a face the ray meets the face's plane, through the centre's point.
            let on_face = lit.as_ref().filter(|_| inside_face).and_then(|(hit, light, p)| {
                let t = scene.distance_on_face(self.centre, dir, hit, p[hit.plane_axis()?])?;
                Some(times(scene.albedo(add(self.centre, scale(dir, t)), hit), *light))
            });
            let radiance =
                on_face.unwrap_or_else(|| self.radiance(x, dx, y, dy, lit.as_ref().map(|(hit, light, _)| (hit, *light))));
            for c in 0..3 {
                sum[c] += radiance[c];
            }
        }
        sum.map(|v| v / SUBPIXELS.len() as f64)
    }

    /// Radiance along the sub-pixel ray `(dx, dy)` of pixel `(x, y)`, cast against the whole
    /// scene; `centre` is the centre ray's hit and irradiance, reused on the same surface.
    fn radiance(&self, x: usize, dx: usize, y: usize, dy: usize, centre: Option<(&Hit, Rgb)>) -> Rgb {
        let (ray, hit) = self.cast(x, dx, y, dy);
        let Some(hit) = hit else { return [0.0; 3] };
        let p = ray.at(hit.t);
        let irradiance = match centre {
            Some((c, light)) if c.same_surface(&hit) => light,
            _ => self.tracer.irradiance(p, &hit),
        };
        times(self.tracer.scene.albedo(p, &hit), irradiance)
    }
}

/// Channel-wise product: albedo × irradiance = radiance of a Lambertian surface (up to 1/π).
fn times(a: Rgb, b: Rgb) -> Rgb {
    [a[0] * b[0], a[1] * b[1], a[2] * b[2]]
}

/// The sines and cosines of every latitude (row) and longitude (column) a ray is cast at.
/// Directions are separable — `(cos lat·cos lon, cos lat·sin lon, sin lat)` — so the trigonometry
/// is done once per row and column rather than once per ray, and the products are bit for bit
/// what [`Equirect::ray`] computes.
struct RayTable {
    /// `(sin, cos)` of the latitude of row `y + OFFSETS[k]`, at `[y][k]`.
    rows: Vec<[(f64, f64); 3]>,
    /// `(sin, cos)` of the longitude of column `x + OFFSETS[k]`, at `[x][k]`.
    columns: Vec<[(f64, f64); 3]>,
}

impl RayTable {
    fn new(size: Equirect) -> Self {
        let rows = (0..size.height()).map(|y| OFFSETS.map(|d| size.latitude(y as f64 + d).sin_cos())).collect();
        let columns = (0..size.width()).map(|x| OFFSETS.map(|d| size.longitude(x as f64 + d).sin_cos())).collect();
        Self { rows, columns }
    }

    /// Unit direction of the ray through `(x + OFFSETS[dx], y + OFFSETS[dy])`.
    fn direction(&self, x: usize, dx: usize, y: usize, dy: usize) -> Vec3 {
        let (sin_lat, cos_lat) = self.rows[y][dy];
        let (sin_lon, cos_lon) = self.columns[x][dx];
        [cos_lat * cos_lon, cos_lat * sin_lon, sin_lat]
    }
}

/// Linear radiance → 8-bit sRGB, with a soft shoulder so highlights do not clip abruptly.
/// Looked up in [`encode_thresholds`], which gives exactly [`encode_exact`] without its `exp` and
/// `powf` per channel and pixel.
fn encode(linear: f64) -> u8 {
    // The number of thresholds ≤ `linear`, by an eight-step bisection of fixed shape (the
    // largest index it reads is 254).
    let thresholds = encode_thresholds();
    let mut level = 0;
    for step in [128, 64, 32, 16, 8, 4, 2, 1] {
        if thresholds[level + step - 1] <= linear {
            level += step;
        }
    }
    level as u8
}

/// The formula [`encode`] tabulates.
fn encode_exact(linear: f64) -> u8 {
    let mapped = 1.0 - (-linear).exp();
    let srgb = if mapped <= 0.003_130_8 { 12.92 * mapped } else { 1.055 * mapped.powf(1.0 / 2.4) - 0.055 };
    (srgb * 255.0 + 0.5).clamp(0.0, 255.0) as u8
}

/// `[k − 1]` holds the least linear radiance that [`encode_exact`] maps to `k` or more
/// (`k = 1..=255`; the map is monotonic), found by bisection on the non-negative `f64`s, whose
/// bit patterns are ordered like their values.
fn encode_thresholds() -> &'static [f64; 255] {
    static THRESHOLDS: OnceLock<[f64; 255]> = OnceLock::new();
    THRESHOLDS.get_or_init(|| {
        std::array::from_fn(|i| {
            let level = i as u8 + 1;
            // Invariant: encode_exact(lo) < level ≤ encode_exact(hi).
            let (mut lo, mut hi) = (0u64, f64::INFINITY.to_bits());
            while hi - lo > 1 {
                let mid = lo + (hi - lo) / 2;
                if encode_exact(f64::from_bits(mid)) >= level { hi = mid } else { lo = mid }
            }
            f64::from_bits(hi)
        })
    })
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
    fn tabulated_encoding_is_the_formula() {
        assert_eq!(encode(0.0), 0);
        assert_eq!(encode(f64::INFINITY), 255);
        assert_eq!(encode(f64::NAN), encode_exact(f64::NAN));
        for k in 0..200_000 {
            let linear = k as f64 * 5e-5;
            assert_eq!(encode(linear), encode_exact(linear), "{linear}");
        }
        for &t in encode_thresholds() {
            assert_eq!(encode(t), encode_exact(t));
            let below = f64::from_bits(t.to_bits() - 1);
            assert_eq!(encode(below), encode_exact(below));
        }
    }

    #[test]
    fn ray_table_gives_the_geometry_directions_exactly() {
        let size = Equirect::with_height(20);
        let table = RayTable::new(size);
        for y in 0..20 {
            for x in 0..40 {
                for (dy, oy) in OFFSETS.iter().enumerate() {
                    for (dx, ox) in OFFSETS.iter().enumerate() {
                        assert_eq!(table.direction(x, dx, y, dy), size.ray(x as f64 + ox, y as f64 + oy));
                    }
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
