//! A room: its geometry (room box, solids, recesses), lights and materials, and the exact ray
//! casting and shading that render it. The shapes are in [`super::shapes`]; rooms are drawn from a
//! preset by [`super::room`].
//!
//! # Geometry model
//! * The **room** is an axis-aligned box seen from the inside: a ray leaves it through one face.
//! * **Solids** are axis-aligned boxes and vertical cylinders inside the room, seen from outside:
//!   furniture, but also the room's shape — an L-shaped room is the box with a floor-to-ceiling
//!   block in one corner, an inner wall is a thin floor-to-ceiling box.
//! * **Recesses** (doors, windows, corridors) are axis-aligned boxes carved behind a wall: a ray
//!   that leaves the room through the wall inside the recess's opening continues to the face
//!   where it leaves the recess box (back face or jamb), so depth stays exact.
//!
//! Every visible surface is seen from its front side (closed solids from outside, the room and
//! recesses from inside), so normals never need flipping and are the same for every camera.
//!
//! Coordinates are the **rig frame**: the reference camera (`Left_Down`) is at the origin, axes
//! are the world axes (+Z up), so the floor is at `z = −camera_height_m`.

use super::preset::{Preset, Rgb};
use super::shapes::{Aabb, Ray, Recess, Shape, Solid, T_MIN, axis_normal};
use super::texture::Material;
use crate::geometry::{Vec3, add, dot, norm, scale, sub};

/// Distance over which point lights are softened: irradiance falls as `1/(r² + r0²)` rather than
/// `1/r²`, like a lamp shade of about this size, so no surface near a light saturates to white.
pub(crate) const LIGHT_SOFTENING_M: f64 = 0.6;

/// A softened point light fixed in the room.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Light {
    pub position: Vec3,
    /// Radiant intensity per channel (irradiance at 1 m, broadside, before softening).
    pub intensity: Rgb,
}

/// How a hit's surface coordinates are derived.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Surface {
    /// An axis-aligned face whose normal is along this axis.
    Plane(usize),
    CylinderSide { centre: [f64; 2], radius: f64 },
}

/// The nearest surface along a ray.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Distance along the (unit) ray, metres.
    pub t: f64,
    /// Unit normal, pointing to the side the surface is seen from.
    pub normal: Vec3,
    pub material: usize,
    /// The recess the hit lies in, if any (shadow rays from there must leave through its opening).
    pub recess: Option<usize>,
    /// The solid hit (index into [`Scene::solids`]), `None` for the room and recesses.
    solid: Option<usize>,
    surface: Surface,
}

impl Hit {
    /// Whether two hits lie on the same flat or curved surface piece (same material, normal and
    /// recess), so that lighting computed at one is a good estimate at the other.
    pub(crate) fn same_surface(&self, other: &Hit) -> bool {
        self.material == other.material && self.recess == other.recess && self.normal == other.normal
    }

    /// The axis of a flat hit's normal; `None` on a cylinder's side.
    pub(crate) fn plane_axis(&self) -> Option<usize> {
        match self.surface {
            Surface::Plane(axis) => Some(axis),
            Surface::CylinderSide { .. } => None,
        }
    }

    /// A number naming the flat face of one object the hit lies on (a face of one box, one
    /// cylinder cap, one face of the room or of one recess: a convex piece of a plane), so that
    /// two hits lie on the same face exactly when their keys are equal; `None` on a cylinder's
    /// side. Cheaper to store and compare per pixel than whole hits.
    pub(crate) fn face_key(&self) -> Option<u64> {
        let Surface::Plane(axis) = self.surface else { return None };
        // Which object: 0 = the room, 1 + r = recess r, 1 + 2³² + s = solid s.
        let object = match (self.recess, self.solid) {
            (Some(r), _) => 1 + r as u64,
            (None, Some(s)) => 1 + (1 << 32) + s as u64,
            (None, None) => 0,
        };
        let side = 2 * axis as u64 + u64::from(self.normal[axis] > 0.0);
        Some(object << 3 | side)
    }

    /// Surface coordinates (metres) of point `p` on this surface: for walls `u` runs
    /// horizontally and `v` up; for floors and ceilings `(x, y)`; around a cylinder `u` is arc
    /// length.
    pub fn uv(&self, p: Vec3) -> (f64, f64) {
        match self.surface {
            Surface::Plane(0) => (p[1], p[2]),
            Surface::Plane(1) => (p[0], p[2]),
            Surface::Plane(_) => (p[0], p[1]),
            Surface::CylinderSide { centre, radius } => ((p[1] - centre[1]).atan2(p[0] - centre[0]) * radius, p[2]),
        }
    }
}

/// A generated room in the rig frame (see the module docs). Fields are public so tests can build
/// hand-made scenes; [`Scene::generate`] is the normal way to get one.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    pub preset: Preset,
    pub seed: u64,
    pub index: usize,
    /// The baseline the camera placement kept clear for (the `Up` and `Right` centres are at
    /// least [`CAMERA_MARGIN_M`] from every surface for this baseline).
    pub baseline_m: f64,
    /// Height of the reference camera above the floor.
    pub camera_height_m: f64,
    pub room: Aabb,
    /// Materials of the room's faces in face order −X, +X, −Y, +Y, floor, ceiling.
    pub room_materials: [usize; 6],
    pub solids: Vec<Solid>,
    pub recesses: Vec<Recess>,
    pub lights: Vec<Light>,
    /// Irradiance every surface receives regardless of lights.
    pub ambient: Rgb,
    pub materials: Vec<Material>,
}

impl Scene {
    /// A bare box room `lo..hi` (rig frame) with one material on every face and one light in
    /// the middle of the ceiling, for tests and examples.
    pub fn bare_box(lo: Vec3, hi: Vec3, material: Material) -> Scene {
        Scene {
            preset: Preset::Standard,
            seed: 0,
            index: 0,
            baseline_m: Preset::Standard.default_baseline_m(),
            camera_height_m: -lo[2],
            room: Aabb::new(lo, hi),
            room_materials: [0; 6],
            solids: Vec::new(),
            recesses: Vec::new(),
            lights: vec![Light { position: [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, hi[2] - 0.3], intensity: [8.0; 3] }],
            ambient: [0.1; 3],
            materials: vec![material],
        }
    }

    /// The nearest surface along `ray`, or `None` when the ray starts outside the room.
    pub fn intersect(&self, ray: &Ray) -> Option<Hit> {
        self.intersect_among(ray, 0..self.solids.len())
    }

    /// [`Scene::intersect`] testing only the solids `candidates` (indices into
    /// [`Scene::solids`], ascending): the renderer passes the few its culling index says the ray
    /// can meet. Any superset of the solids the ray meets gives the same hit as testing all,
    /// because solids are tried in the same order and a skipped one could not have won.
    pub(crate) fn intersect_among(&self, ray: &Ray, candidates: impl IntoIterator<Item = usize>) -> Option<Hit> {
        let (t_room, axis) = self.room.exit(ray);
        if !(t_room > T_MIN && t_room.is_finite() && self.room.contains(ray.origin)) {
            return None;
        }
        let face = 2 * axis + usize::from(ray.dir[axis] > 0.0);
        let mut best = Hit {
            t: t_room,
            normal: axis_normal(axis, -ray.dir[axis].signum()),
            material: self.room_materials[face],
            recess: None,
            solid: None,
            surface: Surface::Plane(axis),
        };
        if face < 4 {
            let p = ray.at(t_room);
            if let Some((i, r)) = self.recesses.iter().enumerate().find(|(_, r)| r.face == face && r.opening_contains(p)) {
                let (t, ax) = r.volume.exit(ray);
                best = Hit { t, normal: axis_normal(ax, -ray.dir[ax].signum()), material: r.material, recess: Some(i), solid: None, surface: Surface::Plane(ax) };
            }
        }
        for index in candidates {
            let solid = &self.solids[index];
            match solid.shape {
                Shape::Box(b) => {
                    if let Some((t, ax)) = b.entry(ray, best.t) {
                        best = Hit { t, normal: axis_normal(ax, -ray.dir[ax].signum()), material: solid.material, recess: None, solid: Some(index), surface: Surface::Plane(ax) };
                    }
                }
                Shape::Cylinder(c) => {
                    if let Some((t, n)) = c.entry(ray, best.t) {
                        let surface = if n[2] == 0.0 { Surface::CylinderSide { centre: c.centre, radius: c.radius } } else { Surface::Plane(2) };
                        best = Hit { t, normal: n, material: solid.material, recess: None, solid: Some(index), surface };
                    }
                }
            }
        }
        Some(best)
    }

    /// The distance at which the ray from `origin` along unit `dir` meets the plane of `face`, a
    /// planar hit whose plane is at coordinate `plane` on its axis; `None` if the plane is not
    /// ahead of the ray or the point falls into an opening of a room wall.
    ///
    /// The renderer uses this for the sub-pixel rays of a pixel whose own and neighbouring
    /// centre rays all hit the same face: the sub-pixel rays point between those rays, and a
    /// face is convex, so they land on it too — unless something thinner than the pixel spacing
    /// stands in front, which the depth map (from centre rays) does not show either. The room's
    /// walls are not convex (openings are cut into them), hence the opening check.
    pub(crate) fn distance_on_face(&self, origin: Vec3, dir: Vec3, face: &Hit, plane: f64) -> Option<f64> {
        let Surface::Plane(axis) = face.surface else { return None };
        let t = (plane - origin[axis]) / dir[axis];
        if !(t > T_MIN && t.is_finite()) {
            return None;
        }
        if face.solid.is_none() && face.recess.is_none() && axis < 2 {
            let wall = 2 * axis + usize::from(dir[axis] > 0.0);
            let p = add(origin, scale(dir, t));
            if self.recesses.iter().any(|r| r.face == wall && r.opening_contains(p)) {
                return None;
            }
        }
        Some(t)
    }

    /// Where the shadow ray of surface point `p` (of `hit`) starts: just off the surface, so it
    /// does not hit the surface itself.
    pub(crate) fn shadow_origin(p: Vec3, hit: &Hit) -> Vec3 {
        add(p, scale(hit.normal, 1e-6))
    }

    /// Whether the segment from surface point `p` (of `hit`) to `light` is blocked.
    #[cfg(test)]
    pub(crate) fn occluded(&self, p: Vec3, hit: &Hit, light: Vec3) -> bool {
        self.occluded_among(p, hit, light, 0..self.solids.len())
    }

    /// [`Scene::occluded`] testing only the solids `candidates` (any superset of the solids that
    /// meet the segment from [`Scene::shadow_origin`] to the light gives the same answer).
    pub(crate) fn occluded_among(&self, p: Vec3, hit: &Hit, light: Vec3, candidates: impl IntoIterator<Item = usize>) -> bool {
        let origin = Self::shadow_origin(p, hit);
        let to_light = sub(light, origin);
        let dist = norm(to_light);
        let ray = Ray::new(origin, scale(to_light, 1.0 / dist));
        if let Some(r) = hit.recess {
            // Inside a recess the light (in the room) is reachable only through the opening,
            // which is the recess box's side facing the room: the opposite of the wall's face
            // index (the −X wall's recess opens through its +X side).
            let recess = &self.recesses[r];
            let (_, ax) = recess.volume.exit(&ray);
            if 2 * ax + usize::from(ray.dir[ax] > 0.0) != recess.face ^ 1 {
                return true;
            }
        }
        candidates.into_iter().any(|i| match self.solids[i].shape {
            Shape::Box(b) => b.entry(&ray, dist).is_some(),
            Shape::Cylinder(c) => c.entry(&ray, dist).is_some(),
        })
    }

    /// Linear-RGB radiance leaving the hit point (Lambertian; independent of the viewer).
    #[cfg(test)]
    pub(crate) fn shade(&self, p: Vec3, hit: &Hit) -> Rgb {
        let albedo = self.albedo(p, hit);
        let irradiance = self.irradiance(p, hit);
        std::array::from_fn(|c| albedo[c] * irradiance[c])
    }

    /// Surface colour (texture) at `p` on the hit surface.
    pub(crate) fn albedo(&self, p: Vec3, hit: &Hit) -> Rgb {
        let (u, v) = hit.uv(p);
        self.materials[hit.material].albedo(u, v)
    }

    /// Light arriving at `p` (ambient + unshadowed point lights): smooth across a surface except
    /// at shadow edges, which is why the renderer may share it between the rays of one pixel.
    /// (The renderer calls [`Scene::irradiance_with`] with culled shadow tests.)
    #[cfg(test)]
    pub(crate) fn irradiance(&self, p: Vec3, hit: &Hit) -> Rgb {
        self.irradiance_with(p, hit, |light| self.occluded(p, hit, self.lights[light].position))
    }

    /// [`Scene::irradiance`] with the shadow test supplied: `occluded(i)` says whether light `i`
    /// is blocked from `p` (asked only for lights in front of the surface).
    pub(crate) fn irradiance_with(&self, p: Vec3, hit: &Hit, occluded: impl Fn(usize) -> bool) -> Rgb {
        let mut irradiance = self.ambient;
        for (i, light) in self.lights.iter().enumerate() {
            let to_light = sub(light.position, p);
            let r2 = dot(to_light, to_light);
            let cos = dot(hit.normal, to_light) / r2.sqrt();
            if cos <= 0.0 || occluded(i) {
                continue;
            }
            let k = cos / (r2 + LIGHT_SOFTENING_M * LIGHT_SOFTENING_M);
            for c in 0..3 {
                irradiance[c] += light.intensity[c] * k;
            }
        }
        irradiance
    }

    /// Distance from `p` to the nearest surface of the room or its solids (recesses only lie
    /// further away, behind walls).
    pub fn clearance(&self, p: Vec3) -> f64 {
        let room = if self.room.distance(p) > 0.0 { 0.0 } else { self.room.inner_clearance(p) };
        self.solids.iter().map(|s| s.shape.distance(p)).fold(room, f64::min)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::normalize;
    use crate::synth::texture::Pattern;

    fn ray(o: Vec3, d: Vec3) -> Ray {
        Ray::new(o, normalize(d))
    }

    fn plain() -> Material {
        Material { pattern: Pattern::Plain, colors: [[0.5; 3]; 3], scale_m: 1.0, transposed: false, seed: 1 }
    }

    #[test]
    fn room_recess_and_solid_hits_are_exact() {
        let mut scene = Scene::bare_box([-2.0, -3.0, -1.5], [4.0, 3.0, 1.5], plain());
        // A window recess 0.3 m deep behind the +X wall, y ∈ [−0.5, 0.5], z ∈ [−0.2, 0.6].
        scene.recesses.push(Recess { face: 1, volume: Aabb::new([4.0, -0.5, -0.2], [4.3, 0.5, 0.6]), material: 0 });
        // Straight at the opening: the back of the recess at x = 4.3.
        let h = scene.intersect(&ray([0.0; 3], [1.0, 0.0, 0.0])).unwrap();
        assert!((h.t - 4.3).abs() < 1e-12 && h.normal == [-1.0, 0.0, 0.0] && h.recess == Some(0));
        // Towards the wall outside the opening (y = 1 at x = 4): the wall itself, exact distance.
        let h = scene.intersect(&ray([0.0; 3], [4.0, 1.0, 0.0])).unwrap();
        assert!((h.t - 17f64.sqrt()).abs() < 1e-12 && h.recess.is_none());
        // Through the opening towards the jamb: direction (4, 0.45, 0) crosses x = 4 at y = 0.45
        // (inside) and reaches the jamb y = 0.5 at x = 4.444 > 4.3 → the back wall at x = 4.3.
        let h = scene.intersect(&ray([0.0; 3], [4.0, 0.45, 0.0])).unwrap();
        assert!((h.t - 4.3 * (1.0f64 + (0.45f64 / 4.0).powi(2)).sqrt()).abs() < 1e-12);
        // Direction (4, 0.48, 0): crosses the jamb y = 0.5 at x = 4.1667 < 4.3 → jamb, normal −Y.
        let h = scene.intersect(&ray([0.0; 3], [4.0, 0.48, 0.0])).unwrap();
        let t = 0.5 / 0.48 * norm([4.0, 0.48, 0.0]);
        assert!((h.t - t).abs() < 1e-12 && h.normal == [0.0, -1.0, 0.0], "{h:?}");
        // Floor below: 1.5 m, normal up.
        let h = scene.intersect(&ray([0.0; 3], [0.0, 0.0, -1.0])).unwrap();
        assert!((h.t - 1.5).abs() < 1e-12 && h.normal == [0.0, 0.0, 1.0]);
        // A box in front of the window hides it.
        scene.solids.push(Solid { shape: Shape::Box(Aabb::new([2.0, -0.2, -1.5], [2.5, 0.2, 0.5])), material: 0 });
        let h = scene.intersect(&ray([0.0; 3], [1.0, 0.0, 0.0])).unwrap();
        assert!((h.t - 2.0).abs() < 1e-12 && h.normal == [-1.0, 0.0, 0.0] && h.recess.is_none());
        // Outside the room: no hit.
        assert!(scene.intersect(&ray([10.0, 0.0, 0.0], [1.0, 0.0, 0.0])).is_none());
    }

    #[test]
    fn shadows_are_cast_by_solids_and_recess_jambs() {
        let mut scene = Scene::bare_box([-2.0, -2.0, -1.0], [2.0, 2.0, 2.0], plain());
        scene.lights = vec![Light { position: [0.0, 0.0, 1.7], intensity: [5.0; 3] }];
        let floor_hit = scene.intersect(&ray([0.0; 3], [0.0, 0.0, -1.0])).unwrap();
        let p = [0.0, 0.0, -1.0];
        let lit = scene.shade(p, &floor_hit);
        scene.solids.push(Solid { shape: Shape::Box(Aabb::new([-0.1, -0.1, 0.5], [0.1, 0.1, 0.6])), material: 0 });
        let shadowed = scene.shade(p, &floor_hit);
        // Ambient only (albedo 0.5 with ±1.5 % paint noise, ambient 0.1).
        assert!((shadowed[0] - 0.5 * 0.1).abs() < 0.002, "only ambient in the shadow: {shadowed:?}");
        assert!(lit[0] > 3.0 * shadowed[0]);
        // A deep low corridor (top at z = 0.2) behind the −X wall. From its far end at
        // (−4, 0, −0.5) the segment to the ceiling light crosses the wall plane x = −2 at
        // z = −0.5 + 2.2/2 = 0.6 (above the opening: blocked by the lintel); the segment to a
        // light at (−1, 0, 0) crosses it at z = −0.5 + 0.5·2/3 ≈ −0.17 (through the opening).
        scene.recesses.push(Recess { face: 0, volume: Aabb::new([-4.0, -0.5, -1.0], [-2.0, 0.5, 0.2]), material: 0 });
        let h = scene.intersect(&ray([0.0; 3], [-1.0, 0.0, 0.0])).unwrap();
        assert_eq!(h.recess, Some(0));
        assert!((h.t - 4.0).abs() < 1e-12);
        assert!(scene.occluded([-4.0, 0.0, -0.5], &h, [0.0, 0.0, 1.7]));
        assert!(!scene.occluded([-4.0, 0.0, -0.5], &h, [-1.0, 0.0, 0.0]));
    }
}
