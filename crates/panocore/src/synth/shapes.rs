//! The room's geometry: rays, axis-aligned boxes and vertical cylinders with their exact ray
//! intersections, and the solids and recesses built from them (see [`super::scene`] for the
//! geometry model).

use crate::geometry::{Vec3, add, norm, scale};

/// Rays start this far (metres) off a surface and ignore hits nearer than this.
pub(crate) const T_MIN: f64 = 1e-7;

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

    pub(crate) fn union(&self, other: &Aabb) -> Aabb {
        Aabb::new(std::array::from_fn(|a| self.lo[a].min(other.lo[a])), std::array::from_fn(|a| self.hi[a].max(other.hi[a])))
    }

    pub(crate) fn translated(&self, by: Vec3) -> Aabb {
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

    pub(crate) fn bounds(&self) -> Aabb {
        let r = self.radius;
        Aabb::new([self.centre[0] - r, self.centre[1] - r, self.z_lo], [self.centre[0] + r, self.centre[1] + r, self.z_hi])
    }

    pub(crate) fn translated(&self, by: Vec3) -> Cylinder {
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
    pub(crate) fn translated(&self, by: Vec3) -> Shape {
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
    pub(crate) fn opening_contains(&self, p: Vec3) -> bool {
        let along = 1 - self.face / 2;
        p[along] > self.volume.lo[along] && p[along] < self.volume.hi[along] && p[2] > self.volume.lo[2] && p[2] < self.volume.hi[2]
    }
}

pub(crate) fn axis_normal(axis: usize, sign: f64) -> Vec3 {
    let mut n = [0.0; 3];
    n[axis] = sign;
    n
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
}
