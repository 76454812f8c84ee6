//! A generated room: geometry (room box, solids, recesses), lights and materials, and the exact
//! ray casting that renders it.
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

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::preset::{Preset, PresetParams, Rgb};
use super::texture::{Material, Pattern};
use crate::geometry::{Vec3, add, dot, norm, scale, sub};

/// Every camera centre of the rig keeps at least this distance (metres) from every surface, so
/// the nearest depth any view sees is ≥ 0.5 m (the SGM search range and the depth metrics'
/// lower cap assume ≥ 0.4 m).
pub const CAMERA_MARGIN_M: f64 = 0.5;

/// Rays start this far (metres) off a surface and ignore hits nearer than this.
const T_MIN: f64 = 1e-7;

/// Distance over which point lights are softened: irradiance falls as `1/(r² + r0²)` rather than
/// `1/r²`, like a lamp shade of about this size, so no surface near a light saturates to white.
const LIGHT_SOFTENING_M: f64 = 0.6;

/// A ray with its precomputed inverse direction.
#[derive(Clone, Copy, Debug)]
pub struct Ray {
    pub origin: Vec3,
    /// Unit direction.
    pub dir: Vec3,
    inv: Vec3,
}

impl Ray {
    pub fn new(origin: Vec3, dir: Vec3) -> Self {
        Self { origin, dir, inv: [1.0 / dir[0], 1.0 / dir[1], 1.0 / dir[2]] }
    }
    pub fn at(&self, t: f64) -> Vec3 {
        add(self.origin, scale(self.dir, t))
    }
}

/// An axis-aligned box `lo ≤ p ≤ hi`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    pub lo: Vec3,
    pub hi: Vec3,
}

impl Aabb {
    pub fn new(lo: Vec3, hi: Vec3) -> Self {
        debug_assert!((0..3).all(|a| lo[a] <= hi[a]), "inverted box {lo:?} {hi:?}");
        Self { lo, hi }
    }

    /// Nearest entry of a ray starting outside: distance and the axis of the face it enters, if
    /// the ray enters before `t_max`.
    pub fn entry(&self, ray: &Ray, t_max: f64) -> Option<(f64, usize)> {
        let (mut t_near, mut axis, mut t_far) = (f64::NEG_INFINITY, 0, t_max);
        for a in 0..3 {
            if ray.dir[a] == 0.0 {
                if ray.origin[a] < self.lo[a] || ray.origin[a] > self.hi[a] {
                    return None;
                }
                continue;
            }
            let t1 = (self.lo[a] - ray.origin[a]) * ray.inv[a];
            let t2 = (self.hi[a] - ray.origin[a]) * ray.inv[a];
            let (tn, tf) = if t1 < t2 { (t1, t2) } else { (t2, t1) };
            if tn > t_near {
                t_near = tn;
                axis = a;
            }
            t_far = t_far.min(tf);
        }
        (t_near > T_MIN && t_near <= t_far).then_some((t_near, axis))
    }

    /// Where a ray that is inside the box (or will be, along its line) leaves it: distance and
    /// the axis of the exit face.
    pub fn exit(&self, ray: &Ray) -> (f64, usize) {
        let (mut t_far, mut axis) = (f64::INFINITY, 0);
        for a in 0..3 {
            if ray.dir[a] == 0.0 {
                continue;
            }
            let bound = if ray.dir[a] > 0.0 { self.hi[a] } else { self.lo[a] };
            let t = (bound - ray.origin[a]) * ray.inv[a];
            if t < t_far {
                t_far = t;
                axis = a;
            }
        }
        (t_far, axis)
    }

    /// Euclidean distance from `p` to the box (0 inside).
    pub fn distance(&self, p: Vec3) -> f64 {
        let d: Vec3 = std::array::from_fn(|a| (self.lo[a] - p[a]).max(p[a] - self.hi[a]).max(0.0));
        norm(d)
    }

    /// Whether `p` is in the box, faces included (`distance(p) == 0`, without the square root).
    pub fn contains(&self, p: Vec3) -> bool {
        (0..3).all(|a| self.lo[a] <= p[a] && p[a] <= self.hi[a])
    }

    /// Distance from an inside point to the nearest face.
    pub fn inner_clearance(&self, p: Vec3) -> f64 {
        (0..3).map(|a| (p[a] - self.lo[a]).min(self.hi[a] - p[a])).fold(f64::INFINITY, f64::min)
    }

    pub fn overlaps(&self, other: &Aabb, gap: f64) -> bool {
        (0..3).all(|a| self.lo[a] < other.hi[a] + gap && other.lo[a] < self.hi[a] + gap)
    }

    fn union(&self, other: &Aabb) -> Aabb {
        Aabb::new(std::array::from_fn(|a| self.lo[a].min(other.lo[a])), std::array::from_fn(|a| self.hi[a].max(other.hi[a])))
    }

    fn translated(&self, by: Vec3) -> Aabb {
        Aabb::new(add(self.lo, by), add(self.hi, by))
    }
}

/// A vertical cylinder with flat caps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Cylinder {
    /// Axis position `(x, y)`.
    pub centre: [f64; 2],
    pub radius: f64,
    pub z_lo: f64,
    pub z_hi: f64,
}

impl Cylinder {
    /// Nearest entry of a ray starting outside, before `t_max`: distance and outward normal.
    pub fn entry(&self, ray: &Ray, t_max: f64) -> Option<(f64, Vec3)> {
        let (ox, oy) = (ray.origin[0] - self.centre[0], ray.origin[1] - self.centre[1]);
        let (dx, dy) = (ray.dir[0], ray.dir[1]);
        let mut best: Option<(f64, Vec3)> = None;
        // Side: |o + t·d|² = r² in the horizontal plane; the entry is the smaller root.
        let a = dx * dx + dy * dy;
        if a > 1e-18 {
            let b = ox * dx + oy * dy;
            let c = ox * ox + oy * oy - self.radius * self.radius;
            let disc = b * b - a * c;
            if disc >= 0.0 {
                let t = (-b - disc.sqrt()) / a;
                let z = ray.origin[2] + t * ray.dir[2];
                if t > T_MIN && t < t_max && z >= self.z_lo && z <= self.z_hi {
                    let n = [(ox + t * dx) / self.radius, (oy + t * dy) / self.radius, 0.0];
                    best = Some((t, n));
                }
            }
        }
        // Caps: the top one for a ray coming down from above, the bottom one from below.
        let caps = [(self.z_hi, ray.dir[2] < 0.0 && ray.origin[2] > self.z_hi, 1.0), (self.z_lo, ray.dir[2] > 0.0 && ray.origin[2] < self.z_lo, -1.0)];
        for (z, facing, nz) in caps {
            if !facing {
                continue;
            }
            let t = (z - ray.origin[2]) * ray.inv[2];
            let limit = best.map_or(t_max, |(tb, _)| tb);
            if t > T_MIN && t < limit {
                let (px, py) = (ox + t * dx, oy + t * dy);
                if px * px + py * py <= self.radius * self.radius {
                    best = Some((t, [0.0, 0.0, nz]));
                }
            }
        }
        best
    }

    /// Euclidean distance from `p` to the solid cylinder (0 inside).
    pub fn distance(&self, p: Vec3) -> f64 {
        let radial = ((p[0] - self.centre[0]).hypot(p[1] - self.centre[1]) - self.radius).max(0.0);
        let vertical = (self.z_lo - p[2]).max(p[2] - self.z_hi).max(0.0);
        radial.hypot(vertical)
    }

    fn bounds(&self) -> Aabb {
        let r = self.radius;
        Aabb::new([self.centre[0] - r, self.centre[1] - r, self.z_lo], [self.centre[0] + r, self.centre[1] + r, self.z_hi])
    }

    fn translated(&self, by: Vec3) -> Cylinder {
        Cylinder { centre: [self.centre[0] + by[0], self.centre[1] + by[1]], z_lo: self.z_lo + by[2], z_hi: self.z_hi + by[2], ..*self }
    }
}

/// The shape of a solid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    Box(Aabb),
    Cylinder(Cylinder),
}

impl Shape {
    pub fn distance(&self, p: Vec3) -> f64 {
        match self {
            Shape::Box(b) => b.distance(p),
            Shape::Cylinder(c) => c.distance(p),
        }
    }
    /// The axis-aligned box around the shape (what the renderer's culling index tests).
    pub(crate) fn bounds(&self) -> Aabb {
        match self {
            Shape::Box(b) => *b,
            Shape::Cylinder(c) => c.bounds(),
        }
    }
    fn translated(&self, by: Vec3) -> Shape {
        match self {
            Shape::Box(b) => Shape::Box(b.translated(by)),
            Shape::Cylinder(c) => Shape::Cylinder(c.translated(by)),
        }
    }
}

/// A closed object inside the room (furniture, pillar, the block of an L-shape, an inner wall).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Solid {
    pub shape: Shape,
    /// Index into [`Scene::materials`].
    pub material: usize,
}

/// A box carved behind one of the room's four walls (door, window, corridor stub).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Recess {
    /// The wall it opens in: `2·axis + (1 if the wall is at the room's max on that axis)`, so
    /// 0 = −X, 1 = +X, 2 = −Y, 3 = +Y.
    pub face: usize,
    /// The carved volume; its face on the wall plane is the opening.
    pub volume: Aabb,
    pub material: usize,
}

impl Recess {
    /// Whether a point on the recess's wall plane lies inside the opening.
    fn opening_contains(&self, p: Vec3) -> bool {
        let along = 1 - self.face / 2;
        p[along] > self.volume.lo[along] && p[along] < self.volume.hi[along] && p[2] > self.volume.lo[2] && p[2] < self.volume.hi[2]
    }
}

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
    /// The room number `index` of the stream `seed` in `preset`'s distribution, with the camera
    /// placed for the preset's default baseline. Pure function of its arguments.
    pub fn generate(preset: Preset, seed: u64, index: usize) -> Scene {
        Self::generate_for_baseline(preset, seed, index, preset.default_baseline_m())
    }

    /// Like [`Scene::generate`], with the camera placed so that a rig of `baseline_m` keeps the
    /// margin (the room itself does not depend on the baseline). `baseline_m` must be in
    /// `(0, 1]` (the CLI validates this).
    pub fn generate_for_baseline(preset: Preset, seed: u64, index: usize, baseline_m: f64) -> Scene {
        assert!(baseline_m > 0.0 && baseline_m <= 1.0, "baseline {baseline_m} m outside (0, 1]");
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(index as u64);
        Builder::new(preset, preset.params(), &mut rng).build(seed, index, baseline_m)
    }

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

fn axis_normal(axis: usize, sign: f64) -> Vec3 {
    let mut n = [0.0; 3];
    n[axis] = sign;
    n
}

/// What a material is for: decides the mix of patterns.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Use {
    Wall,
    Floor,
    Ceiling,
    Furniture,
    /// The outside seen through a window.
    Outside,
}

/// A set of solids placed together (a table and its legs), with its bounding box.
struct Group {
    bounds: Aabb,
    solids: Vec<Solid>,
}

/// Draws one room. World frame while building: floor at z = 0, room `[0, sx] × [0, sy]`.
struct Builder<'a> {
    preset: Preset,
    p: &'static PresetParams,
    rng: &'a mut ChaCha8Rng,
    room: Aabb,
    materials: Vec<Material>,
    /// Structural solids (L block, inner walls) — never dropped.
    structure: Vec<Solid>,
    recesses: Vec<Recess>,
    /// Boxes in front of openings that furniture must leave free.
    doorways: Vec<Aabb>,
    furniture: Vec<Group>,
}

impl<'a> Builder<'a> {
    fn new(preset: Preset, p: &'static PresetParams, rng: &'a mut ChaCha8Rng) -> Self {
        Self {
            preset,
            p,
            rng,
            room: Aabb::new([0.0; 3], [1.0; 3]),
            materials: Vec::new(),
            structure: Vec::new(),
            recesses: Vec::new(),
            doorways: Vec::new(),
            furniture: Vec::new(),
        }
    }

    fn uniform(&mut self, (lo, hi): (f64, f64)) -> f64 {
        self.rng.random_range(lo..=hi)
    }

    fn build(mut self, seed: u64, index: usize, baseline_m: f64) -> Scene {
        let p = self.p;
        let sx = self.uniform(p.room_side_m);
        let sy = (sx * self.uniform((0.5, 2.0))).clamp(p.room_side_m.0, p.room_side_m.1);
        let sz = self.uniform(p.ceiling_m);
        self.room = Aabb::new([0.0; 3], [sx, sy, sz]);
        let room_materials = [Use::Wall, Use::Wall, Use::Wall, Use::Wall, Use::Floor, Use::Ceiling].map(|u| self.material(u));
        self.add_structure();
        self.add_recesses();
        let target = self.rng.random_range(p.furniture.0..=p.furniture.1);
        for _ in 0..target {
            self.add_furniture();
        }
        let camera = self.place_camera(baseline_m);
        let lights = self.place_lights(camera, baseline_m);
        self.cap_plain_surfaces();

        // Move everything into the rig frame: the reference camera at the origin.
        let by = scale(camera, -1.0);
        let solids = self.structure.iter().chain(self.furniture.iter().flat_map(|g| g.solids.iter())).map(|s| Solid { shape: s.shape.translated(by), material: s.material }).collect();
        let ambient_level = self.uniform((0.06, 0.14));
        Scene {
            preset: self.preset,
            seed,
            index,
            baseline_m,
            camera_height_m: camera[2],
            room: self.room.translated(by),
            room_materials,
            solids,
            recesses: self.recesses.iter().map(|r| Recess { volume: r.volume.translated(by), ..*r }).collect(),
            lights: lights.into_iter().map(|l| Light { position: add(l.position, by), ..l }).collect(),
            ambient: p.light_tint.map(|c| c * ambient_level),
            materials: self.materials,
        }
    }

    fn pick_color(&mut self, palette: &'static [Rgb]) -> Rgb {
        palette[self.rng.random_range(0..palette.len())]
    }

    /// Draws a material for a use and returns its index.
    fn material(&mut self, purpose: Use) -> usize {
        use Pattern::*;
        let choices: &[(Pattern, f64)] = match purpose {
            Use::Wall => &[(Wallpaper, 0.25), (Plain, 0.15), (Stripes, 0.15), (Noise, 0.25), (Tiles, 0.1), (Wood, 0.1)],
            Use::Floor => &[(Wood, 0.45), (Tiles, 0.35), (Noise, 0.2)],
            Use::Ceiling => &[(Plain, 0.45), (Noise, 0.35), (Tiles, 0.2)],
            Use::Furniture => &[(Wood, 0.35), (Noise, 0.25), (Stripes, 0.15), (Wallpaper, 0.1), (Tiles, 0.05), (Plain, 0.1)],
            Use::Outside => &[(Noise, 1.0)],
        };
        let mut x = self.rng.random::<f64>() * choices.iter().map(|c| c.1).sum::<f64>();
        let mut pattern = choices[0].0;
        for &(pat, w) in choices {
            pattern = pat;
            if x < w {
                break;
            }
            x -= w;
        }
        let p = self.p;
        let colors = if purpose == Use::Outside {
            [[0.75, 0.85, 0.95], [0.35, 0.5, 0.3], [0.9, 0.9, 0.85]]
        } else if pattern == Wood {
            let c0 = self.pick_color(p.wood);
            let c1 = self.pick_color(p.wood);
            [c0, c1.map(|c| c * 0.85), c0.map(|c| c * 0.5)]
        } else {
            let c0 = self.pick_color(p.palette);
            let other = self.pick_color(p.palette);
            let t = self.uniform((0.3, 0.8));
            let c1: Rgb = std::array::from_fn(|c| c0[c] + (other[c] - c0[c]) * t);
            let c2 = if self.rng.random_bool(0.5) { c0.map(|c| c * 0.35) } else { self.pick_color(p.palette) };
            [c0, c1, c2]
        };
        let base_scale = match pattern {
            Plain => 1.0,
            Wood => self.uniform((0.08, 0.22)),
            Tiles => self.uniform((0.15, 0.6)),
            Wallpaper => self.uniform((0.1, 0.35)),
            Noise => self.uniform((0.08, 0.5)),
            Stripes => self.uniform((0.05, 0.3)),
        };
        let material = Material { pattern, colors, scale_m: base_scale * p.texture_scale, transposed: self.rng.random_bool(0.5), seed: self.rng.random() };
        self.materials.push(material);
        self.materials.len() - 1
    }

    /// At most one surface in five is plainly painted: extra plain ones become noise (plaster).
    fn cap_plain_surfaces(&mut self) {
        let allowed = self.materials.len() / 5;
        let mut seen = 0;
        for m in &mut self.materials {
            if m.pattern == Pattern::Plain {
                seen += 1;
                if seen > allowed {
                    m.pattern = Pattern::Noise;
                    m.scale_m = 0.3 * self.p.texture_scale;
                }
            }
        }
    }

    /// An L-shape (floor-to-ceiling corner block) and/or an inner wall with a passage.
    fn add_structure(&mut self) {
        let [sx, sy, sz] = self.room.hi;
        if self.rng.random_bool(self.p.l_shape_probability) && sx.min(sy) > 3.0 {
            let (wx, wy) = (sx * self.uniform((0.3, 0.55)), sy * self.uniform((0.3, 0.55)));
            let x0 = if self.rng.random_bool(0.5) { 0.0 } else { sx - wx };
            let y0 = if self.rng.random_bool(0.5) { 0.0 } else { sy - wy };
            let material = self.material(Use::Wall);
            self.structure.push(Solid { shape: Shape::Box(Aabb::new([x0, y0, 0.0], [x0 + wx, y0 + wy, sz])), material });
        }
        if self.rng.random_bool(self.p.inner_wall_probability) && sx.max(sy) > 4.0 {
            let thick = self.uniform((0.1, 0.2));
            let along_x = sx > sy; // the wall runs across the longer dimension
            let (long, short) = if along_x { (sx, sy) } else { (sy, sx) };
            let at = long * self.uniform((0.35, 0.65));
            let reach = short * self.uniform((0.35, 0.65));
            let from_low = self.rng.random_bool(0.5);
            let (s0, s1) = if from_low { (0.0, reach) } else { (short - reach, short) };
            let b = if along_x { Aabb::new([at, s0, 0.0], [at + thick, s1, sz]) } else { Aabb::new([s0, at, 0.0], [s1, at + thick, sz]) };
            let material = self.material(Use::Wall);
            self.structure.push(Solid { shape: Shape::Box(b), material });
        }
    }

    /// Box against wall `face` (0 = −X … 3 = +Y): `[t0, t1]` along the wall, `depth` into the
    /// room (negative: behind the wall), `[z0, z1]` high. `inset` moves it away from the wall.
    fn wall_box(&self, face: usize, t0: f64, t1: f64, inset: f64, depth: f64, z0: f64, z1: f64) -> Aabb {
        let axis = face / 2;
        let (plane, into) = if face % 2 == 0 { (self.room.lo[axis], 1.0) } else { (self.room.hi[axis], -1.0) };
        let (a, b) = (plane + into * inset, plane + into * (inset + depth));
        let (n0, n1) = (a.min(b), a.max(b));
        if axis == 0 { Aabb::new([n0, t0, z0], [n1, t1, z1]) } else { Aabb::new([t0, n0, z0], [t1, n1, z1]) }
    }

    fn wall_length(&self, face: usize) -> f64 {
        self.room.hi[1 - face / 2]
    }

    /// Doors, windows and corridor stubs carved behind the four walls.
    fn add_recesses(&mut self) {
        let sz = self.room.hi[2];
        for face in 0..4 {
            let length = self.wall_length(face);
            let count = self.rng.random_range(0..=2) + usize::from(length > 6.0);
            for _ in 0..count {
                let door = self.rng.random_bool(0.45);
                let width = if door { self.uniform(self.p.door_width_m) } else { self.uniform((0.6, 2.0)) };
                if width > length - 0.8 {
                    continue;
                }
                let t0 = self.uniform((0.4, length - 0.4 - width));
                let (z0, z1) = if door {
                    (0.0, self.uniform((2.0, 2.3)).min(sz - 0.15))
                } else {
                    let sill = self.uniform((0.6, 1.1));
                    (sill, (sill + self.uniform((0.8, 1.6))).min(sz - 0.15))
                };
                let depth = if door && self.rng.random_bool(0.3) { self.uniform((1.0, 3.0)) } else { self.uniform((0.12, 0.45)) };
                let volume = self.wall_box(face, t0, t0 + width, 0.0, -depth, z0, z1);
                let doorway = self.wall_box(face, t0, t0 + width, 0.0, if door { 0.8 } else { 0.3 }, z0, z1);
                let clashes = self.recesses.iter().any(|r| r.face == face && r.volume.overlaps(&volume, 0.3))
                    || self.structure.iter().any(|s| s.shape.bounds().overlaps(&doorway, 0.05));
                if clashes {
                    continue;
                }
                let purpose = if door || self.rng.random_bool(0.3) { Use::Wall } else { Use::Outside };
                let material = self.material(purpose);
                self.recesses.push(Recess { face, volume, material });
                self.doorways.push(doorway);
            }
        }
    }

    /// Tries a few times to place one furniture group that overlaps nothing.
    fn add_furniture(&mut self) {
        for _ in 0..20 {
            let group = self.draw_group();
            let inside = (0..3).all(|a| group.bounds.lo[a] >= self.room.lo[a] - 1e-9 && group.bounds.hi[a] <= self.room.hi[a] + 1e-9);
            let free = !self.structure.iter().any(|s| s.shape.bounds().overlaps(&group.bounds, 0.02))
                && !self.furniture.iter().any(|g| g.bounds.overlaps(&group.bounds, 0.05))
                && !self.doorways.iter().any(|d| d.overlaps(&group.bounds, 0.0));
            if inside && free {
                self.furniture.push(group);
                return;
            }
            // The materials drawn for the rejected group stay unused; harmless.
        }
    }

    fn group(&mut self, parts: Vec<(Shape, usize)>) -> Group {
        let solids: Vec<Solid> = parts.into_iter().map(|(shape, material)| Solid { shape, material }).collect();
        let bounds = solids.iter().skip(1).fold(solids[0].shape.bounds(), |b, s| b.union(&s.shape.bounds()));
        Group { bounds, solids }
    }

    /// One random piece of furniture (not yet checked for overlaps).
    fn draw_group(&mut self) -> Group {
        let [sx, sy, sz] = self.room.hi;
        let face = self.rng.random_range(0..4);
        let length = self.wall_length(face);
        if self.rng.random_bool(self.p.pillar_probability) {
            let m = self.material(Use::Wall);
            let (x, y) = (self.uniform((0.5, sx - 0.5)), self.uniform((0.5, sy - 0.5)));
            let r = self.uniform((0.15, 0.4));
            let shape = if self.rng.random_bool(0.6) {
                Shape::Cylinder(Cylinder { centre: [x, y], radius: r, z_lo: 0.0, z_hi: sz })
            } else {
                Shape::Box(Aabb::new([x - r, y - r, 0.0], [x + r, y + r, sz]))
            };
            return self.group(vec![(shape, m)]);
        }
        match self.rng.random_range(0..7) {
            0 => {
                // Cabinet, wardrobe or sideboard against a wall.
                let m = self.material(Use::Furniture);
                let w = self.uniform((0.5, 2.0)).min(length - 0.2);
                let t0 = self.uniform((0.0, length - w));
                let h = self.uniform((0.4, 2.2)).min(sz - 0.1);
                let d = self.uniform((0.35, 0.6));
                let b = self.wall_box(face, t0, t0 + w, 0.0, d, 0.0, h);
                self.group(vec![(Shape::Box(b), m)])
            }
            1 => {
                // Rectangular table: top and four legs.
                let (top_m, leg_m) = (self.material(Use::Furniture), self.material(Use::Furniture));
                let (w, d) = (self.uniform((0.8, 2.0)), self.uniform((0.6, 1.0)));
                let (x, y) = (self.uniform((0.0, sx - w)), self.uniform((0.0, sy - d)));
                let h = self.uniform((0.7, 0.78));
                let (thick, leg) = (self.uniform((0.03, 0.06)), self.uniform((0.04, 0.07)));
                let mut parts = vec![(Shape::Box(Aabb::new([x, y, h - thick], [x + w, y + d, h])), top_m)];
                for (lx, ly) in [(x, y), (x + w - leg, y), (x, y + d - leg), (x + w - leg, y + d - leg)] {
                    parts.push((Shape::Box(Aabb::new([lx, ly, 0.0], [lx + leg, ly + leg, h - thick])), leg_m));
                }
                self.group(parts)
            }
            2 => {
                // Round table on a pedestal.
                let (top_m, foot_m) = (self.material(Use::Furniture), self.material(Use::Furniture));
                let r = self.uniform((0.3, 0.6));
                let (x, y) = (self.uniform((r, sx - r)), self.uniform((r, sy - r)));
                let h = self.uniform((0.65, 0.78));
                let top = Cylinder { centre: [x, y], radius: r, z_lo: h - 0.04, z_hi: h };
                let foot = Cylinder { centre: [x, y], radius: self.uniform((0.04, 0.09)), z_lo: 0.0, z_hi: h - 0.04 };
                self.group(vec![(Shape::Cylinder(top), top_m), (Shape::Cylinder(foot), foot_m)])
            }
            3 => {
                // Sofa or bed: seat and back against a wall.
                let (seat_m, back_m) = (self.material(Use::Furniture), self.material(Use::Furniture));
                let w = self.uniform((1.2, 2.4)).min(length - 0.2);
                let t0 = self.uniform((0.0, length - w));
                let d = self.uniform((0.8, 2.0));
                let seat_h = self.uniform((0.35, 0.55));
                let back_d = self.uniform((0.12, 0.25));
                let back_h = seat_h + self.uniform((0.3, 0.6));
                let seat = self.wall_box(face, t0, t0 + w, back_d, d - back_d, 0.0, seat_h);
                let back = self.wall_box(face, t0, t0 + w, 0.0, back_d, 0.0, back_h);
                self.group(vec![(Shape::Box(seat), seat_m), (Shape::Box(back), back_m)])
            }
            4 => {
                // Stool, bin or plant pot.
                let m = self.material(Use::Furniture);
                let r = self.uniform((0.15, 0.35));
                let (x, y) = (self.uniform((r, sx - r)), self.uniform((r, sy - r)));
                let h = self.uniform((0.3, 0.8));
                self.group(vec![(Shape::Cylinder(Cylinder { centre: [x, y], radius: r, z_lo: 0.0, z_hi: h }), m)])
            }
            5 => {
                // Picture frame or panel on a wall.
                let m = self.material(Use::Furniture);
                let w = self.uniform((0.3, 1.4)).min(length - 0.2);
                let t0 = self.uniform((0.0, length - w));
                let z0 = self.uniform((0.9, 1.6));
                let z1 = (z0 + self.uniform((0.3, 1.0))).min(sz - 0.1);
                let depth = self.uniform((0.02, 0.06));
                let b = self.wall_box(face, t0, t0 + w, 0.0, depth, z0, z1);
                self.group(vec![(Shape::Box(b), m)])
            }
            _ => {
                // Floating shelf.
                let m = self.material(Use::Furniture);
                let w = self.uniform((0.6, 1.6)).min(length - 0.2);
                let t0 = self.uniform((0.0, length - w));
                let z0 = self.uniform((1.1, 2.0)).min(sz - 0.3);
                let (depth, thick) = (self.uniform((0.2, 0.35)), self.uniform((0.03, 0.06)));
                let b = self.wall_box(face, t0, t0 + w, 0.0, depth, z0, z0 + thick);
                self.group(vec![(Shape::Box(b), m)])
            }
        }
    }

    fn clearance(&self, p: Vec3) -> f64 {
        let room = self.room.inner_clearance(p);
        self.structure.iter().chain(self.furniture.iter().flat_map(|g| g.solids.iter())).map(|s| s.shape.distance(p)).fold(room, f64::min)
    }

    /// A reference-camera position where all three rig centres keep [`CAMERA_MARGIN_M`];
    /// furniture is dropped (last placed first) until one exists.
    fn place_camera(&mut self, baseline_m: f64) -> Vec3 {
        let [sx, sy, sz] = self.room.hi;
        let margin = CAMERA_MARGIN_M;
        let z_max = sz - margin - baseline_m;
        let (lo, hi) = self.p.camera_height_m;
        let (lo, hi) = (lo.min(z_max).max(margin), hi.min(z_max).max(margin));
        loop {
            for _ in 0..300 {
                let c = [self.uniform((margin, sx - margin)), self.uniform((margin + baseline_m, sy - margin)), self.uniform((lo, hi))];
                let rig = [c, add(c, [0.0, 0.0, baseline_m]), add(c, [0.0, -baseline_m, 0.0])];
                if rig.iter().all(|&q| self.clearance(q) >= margin) {
                    return c;
                }
            }
            if self.furniture.pop().is_none() && self.structure.pop().is_none() {
                // A bare box always has room (sides ≥ 2.5 m > 2·margin + baseline): unreachable,
                // but fall back to the centre rather than loop forever.
                return [sx / 2.0, sy / 2.0, (lo + hi) / 2.0];
            }
        }
    }

    /// One to four lights below the ceiling, outside every solid, powered for the room's size.
    fn place_lights(&mut self, camera: Vec3, baseline_m: f64) -> Vec<Light> {
        let [sx, sy, sz] = self.room.hi;
        let count = (1 + (sx * sy / 20.0) as usize).min(4);
        // Power so that a surface at the typical distance gets irradiance ~1 from all lights.
        let typical_r2 = (sx * sx + sy * sy) / 8.0 + sz * sz / 2.0 + LIGHT_SOFTENING_M * LIGHT_SOFTENING_M;
        let power = self.uniform((1.2, 2.0)) * typical_r2 / count as f64;
        let mut lights = Vec::new();
        for _ in 0..count * 50 {
            if lights.len() == count {
                break;
            }
            let pos = [self.uniform((0.3, sx - 0.3)), self.uniform((0.3, sy - 0.3)), sz - self.uniform((0.3, 0.7))];
            // Keep lights off solids and off the cameras' immediate surroundings.
            let top = add(camera, [0.0, 0.0, baseline_m]);
            if self.clearance(pos) < 0.15 || norm(sub(pos, top)) < 0.4 {
                continue;
            }
            let tint = self.p.light_tint;
            lights.push(Light { position: pos, intensity: tint.map(|c| c * power) });
        }
        if lights.is_empty() {
            lights.push(Light { position: [sx / 2.0, sy / 2.0, sz - 0.2], intensity: self.p.light_tint.map(|c| c * power) });
        }
        lights
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::normalize;

    fn ray(o: Vec3, d: Vec3) -> Ray {
        Ray::new(o, normalize(d))
    }

    #[test]
    fn box_entry_and_exit_match_hand_values() {
        let b = Aabb::new([1.0, -1.0, -1.0], [3.0, 1.0, 2.0]);
        // Straight along +X from the origin: enters at x = 1, leaves at x = 3.
        assert_eq!(b.entry(&ray([0.0; 3], [1.0, 0.0, 0.0]), f64::INFINITY), Some((1.0, 0)));
        assert_eq!(b.exit(&ray([0.0; 3], [1.0, 0.0, 0.0])), (3.0, 0));
        // Diagonal (1,1,0)/√2 from (0,-1.5,0): x = 1 at t = √2 (y = −0.5, inside) → enters the X face.
        let (t, axis) = b.entry(&ray([0.0, -1.5, 0.0], [1.0, 1.0, 0.0]), f64::INFINITY).unwrap();
        assert!((t - 2f64.sqrt()).abs() < 1e-12 && axis == 0);
        // ... and leaves through y = 1 at t = 2.5·√2.
        let (t, axis) = b.exit(&ray([0.0, -1.5, 0.0], [1.0, 1.0, 0.0]));
        assert!((t - 2.5 * 2f64.sqrt()).abs() < 1e-12 && axis == 1);
        // Misses: passes above, points away, or the box is beyond t_max.
        assert_eq!(b.entry(&ray([0.0, 0.0, 2.5], [1.0, 0.0, 0.0]), f64::INFINITY), None);
        assert_eq!(b.entry(&ray([0.0; 3], [-1.0, 0.0, 0.0]), f64::INFINITY), None);
        assert_eq!(b.entry(&ray([0.0; 3], [1.0, 0.0, 0.0]), 0.9), None);
        assert!((b.distance([0.0, 0.0, 3.0]) - 2f64.sqrt()).abs() < 1e-12);
        assert_eq!(b.distance([2.0, 0.0, 0.0]), 0.0);
    }

    #[test]
    fn cylinder_side_and_cap_hits_match_hand_values() {
        let c = Cylinder { centre: [2.0, 0.0], radius: 0.5, z_lo: 0.0, z_hi: 1.0 };
        // Horizontal ray at z = 0.5 hits the side at x = 1.5 with normal −X.
        let (t, n) = c.entry(&ray([0.0, 0.0, 0.5], [1.0, 0.0, 0.0]), f64::INFINITY).unwrap();
        assert!((t - 1.5).abs() < 1e-12 && (n[0] + 1.0).abs() < 1e-12 && n[2] == 0.0, "{t} {n:?}");
        // Off-centre by 0.3: x = 2 − √(0.25 − 0.09) = 1.6.
        let (t, _) = c.entry(&ray([0.0, 0.3, 0.5], [1.0, 0.0, 0.0]), f64::INFINITY).unwrap();
        assert!((t - 1.6).abs() < 1e-12, "{t}");
        // Straight down onto the top cap from z = 3: t = 2, normal +Z.
        let (t, n) = c.entry(&ray([2.1, 0.1, 3.0], [0.0, 0.0, -1.0]), f64::INFINITY).unwrap();
        assert!((t - 2.0).abs() < 1e-12 && n == [0.0, 0.0, 1.0]);
        // Down at 45° from (0,0,2): the side would be hit at z = 0.5 but the cap at z = 1 comes
        // first? At the side x = 1.5 ⇒ z = 0.5 (below the top): side hit at t = 1.5·√2.
        let (t, n) = c.entry(&ray([0.0, 0.0, 2.0], [1.0, 0.0, -1.0]), f64::INFINITY).unwrap();
        assert!((t - 1.5 * 2f64.sqrt()).abs() < 1e-12 && n[2] == 0.0);
        // From (0,0,3) at 45° down, reaching z = 1 at x = 2 (inside the cap) before the side.
        let (t, n) = c.entry(&ray([0.0, 0.0, 3.0], [1.0, 0.0, -1.0]), f64::INFINITY).unwrap();
        assert!((t - 2.0 * 2f64.sqrt()).abs() < 1e-12 && n == [0.0, 0.0, 1.0], "{t} {n:?}");
        assert_eq!(c.entry(&ray([0.0, 0.0, 1.5], [1.0, 0.0, 0.0]), f64::INFINITY), None);
        assert!((c.distance([0.0, 0.0, 0.5]) - 1.5).abs() < 1e-12);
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

    #[test]
    fn generated_scenes_keep_the_rig_clear_and_are_deterministic() {
        for preset in Preset::ALL {
            let b = preset.default_baseline_m();
            let mut plain = 0;
            let mut total = 0;
            for index in 0..40 {
                let s = Scene::generate(preset, 7, index);
                assert_eq!(s, Scene::generate(preset, 7, index), "not deterministic");
                assert_eq!(s.baseline_m, b);
                for c in [[0.0, 0.0, 0.0], [0.0, 0.0, b], [0.0, -b, 0.0]] {
                    assert!(s.clearance(c) >= CAMERA_MARGIN_M - 1e-9, "{preset} #{index}: centre {c:?} too close");
                }
                let size = s.room.hi.iter().zip(s.room.lo).map(|(h, l)| h - l).collect::<Vec<_>>();
                let (side, ceiling) = preset.params().room_side_m;
                let _ = ceiling;
                assert!(size[0] >= side - 1e-9 && size[1] <= preset.params().room_side_m.1 + 1e-9);
                let (zlo, zhi) = preset.params().ceiling_m;
                assert!(size[2] >= zlo && size[2] <= zhi);
                assert!(s.camera_height_m >= CAMERA_MARGIN_M && !s.lights.is_empty());
                assert!(s.lights.iter().all(|l| s.clearance(l.position) > 0.1));
                plain += s.materials.iter().filter(|m| m.pattern == Pattern::Plain).count();
                total += s.materials.len();
                assert!(s.materials.iter().filter(|m| m.pattern == Pattern::Plain).count() * 5 <= s.materials.len());
            }
            assert!(plain > 0, "{preset}: some plain walls must exist ({plain}/{total})");
        }
        assert_ne!(Scene::generate(Preset::Standard, 1, 0), Scene::generate(Preset::Standard, 2, 0));
        assert_ne!(Scene::generate(Preset::Standard, 1, 0), Scene::generate(Preset::Standard, 1, 1));
    }

    #[test]
    fn scenes_vary_in_shape() {
        let scenes: Vec<Scene> = (0..60).map(|i| Scene::generate(Preset::Standard, 3, i)).collect();
        let with_recesses = scenes.iter().filter(|s| !s.recesses.is_empty()).count();
        let with_cylinders = scenes.iter().filter(|s| s.solids.iter().any(|x| matches!(x.shape, Shape::Cylinder(_)))).count();
        let full_height = scenes.iter().filter(|s| s.solids.iter().any(|x| matches!(x.shape, Shape::Box(b) if b.hi[2] >= s.room.hi[2] - 1e-9 && b.lo[2] <= s.room.lo[2] + 1e-9))).count();
        assert!(with_recesses > 50, "{with_recesses}");
        assert!(with_cylinders > 20, "{with_cylinders}");
        assert!(full_height > 15, "L-shapes/inner walls: {full_height}");
    }
}
