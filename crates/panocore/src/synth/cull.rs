//! Culling of the solids a ray can meet, for rays that all pass through one fixed point: the
//! primary rays of a camera (they start at its centre) and the shadow rays towards one light
//! (they end at it).
//!
//! A [`DirectionIndex`] divides the directions around its apex into the cells of a cube map
//! ([`CELLS_PER_EDGE`]² cells on each of the six faces). Every cell is a convex pyramid with its
//! tip at the apex, bounded by five planes through the apex; a solid is listed in a cell unless
//! its bounding box lies wholly outside one of those planes. A ray from the apex (or a segment
//! ending at it) with its direction in a cell stays inside that pyramid, so it can only meet
//! solids listed there: the list is a superset of what the ray meets, and testing just those
//! gives exactly the hit that testing every solid gives.
//!
//! Rooms hold up to a few dozen solids (a table alone is five); a cell lists only those in its
//! direction, so a ray tests a few instead of all.

use super::shapes::Aabb;
use crate::geometry::Vec3;

/// Cells along each edge of a cube face. 16 gives cells of about 4–6° (6–8 pixels at 512 × 256):
/// small enough that a cell sees few solids (32 per edge saved only 0.4 % of the instructions of
/// a sample), few enough (1536) to build in about a tenth of a millisecond.
const CELLS_PER_EDGE: usize = 16;

/// A box counts as outside a cell's plane only when it is outside by more than this (metres), so
/// that rounding in the cell lookup or of a shadow ray's origin can never drop a solid the ray
/// meets. Far larger than any rounding error, far smaller than any solid.
const SLACK_M: f64 = 1e-6;

/// For each major axis of a direction, the two other axes (the cube face's `s` and `t`).
const FACE_AXES: [(usize, usize); 3] = [(1, 2), (0, 2), (0, 1)];

/// The solids a ray through `apex` may meet, by the ray's direction (see the module docs).
pub(crate) struct DirectionIndex {
    /// Cell `c` lists `items[offsets[c]..offsets[c + 1]]`, solid indices in ascending order.
    offsets: Vec<u32>,
    items: Vec<u32>,
}

/// A plane through the apex, `n · (p − apex) ≥ 0` on the inside.
type Plane = Vec3;

impl DirectionIndex {
    /// Indexes the solids whose bounding boxes are `bounds` (in solid order) around `apex`.
    pub(crate) fn new(apex: Vec3, bounds: &[Aabb]) -> Self {
        // Boxes relative to the apex, so every plane test is `n · p` with no offset.
        let boxes: Vec<Aabb> = bounds.iter().map(|b| relative(b, apex)).collect();
        let n = CELLS_PER_EDGE;
        let mut offsets = Vec::with_capacity(6 * n * n + 1);
        let mut items = Vec::new();
        offsets.push(0);
        for face in 0..6 {
            let (axis, sign) = (face / 2, if face % 2 == 1 { 1.0 } else { -1.0 });
            let (a, b) = FACE_AXES[axis];
            // Narrow the candidates face → row of cells → cell, so each box is tested against
            // each plane only while it is still in the running.
            let front = unit(axis, sign);
            let in_face: Vec<usize> = (0..boxes.len()).filter(|&i| !outside(&boxes[i], front)).collect();
            for j in 0..n {
                let (t0, t1) = edges(j);
                let (lo_t, hi_t) = (edge_plane(b, axis, sign, t0, 1.0), edge_plane(b, axis, sign, t1, -1.0));
                let in_row: Vec<usize> =
                    in_face.iter().copied().filter(|&i| !outside(&boxes[i], lo_t) && !outside(&boxes[i], hi_t)).collect();
                for i in 0..n {
                    let (s0, s1) = edges(i);
                    let (lo_s, hi_s) = (edge_plane(a, axis, sign, s0, 1.0), edge_plane(a, axis, sign, s1, -1.0));
                    let in_cell = in_row.iter().filter(|&&k| !outside(&boxes[k], lo_s) && !outside(&boxes[k], hi_s));
                    items.extend(in_cell.map(|&k| k as u32));
                    offsets.push(items.len() as u32);
                }
            }
        }
        Self { offsets, items }
    }

    /// The solids a ray through the apex with direction `dir` (any length, not zero) may meet.
    pub(crate) fn candidates(&self, dir: Vec3) -> impl Iterator<Item = usize> + '_ {
        let c = cell(dir);
        self.items[self.offsets[c] as usize..self.offsets[c + 1] as usize].iter().map(|&i| i as usize)
    }
}

/// The cube-map cell of a direction: face `2·axis + (1 if positive)` of its largest component,
/// then row and column of the two others divided by it (both in `[−1, 1]`).
fn cell(d: Vec3) -> usize {
    let abs = d.map(f64::abs);
    let axis = if abs[0] >= abs[1] && abs[0] >= abs[2] {
        0
    } else if abs[1] >= abs[2] {
        1
    } else {
        2
    };
    let face = 2 * axis + usize::from(d[axis] > 0.0);
    let (a, b) = FACE_AXES[axis];
    let n = CELLS_PER_EDGE;
    // Clamped while still a float, so the one conversion is the cheap `i32` one (`v` is in
    // [−1, 1]; the clamp only catches v = 1 and rounding).
    let scale = 0.5 * n as f64 / abs[axis];
    let index = |v: f64| ((v * scale + 0.5 * n as f64).clamp(0.0, (n - 1) as f64) as i32) as usize;
    (face * n + index(d[b])) * n + index(d[a])
}

/// Lower and upper edge of cell `k` along a face axis, in `[−1, 1]` (exact for a power-of-two
/// cell count, like the lookup in [`cell`]).
fn edges(k: usize) -> (f64, f64) {
    let step = 2.0 / CELLS_PER_EDGE as f64;
    (-1.0 + step * k as f64, -1.0 + step * (k + 1) as f64)
}

/// The plane through the apex containing the directions of face (`axis`, `sign`) whose component
/// along `other` (divided by the major one) equals `edge`; `inside = 1` keeps the side above the
/// edge, `−1` the side below. For `d = sign·e_axis + s·e_other + …`, `n · d = inside·(s − edge)`.
fn edge_plane(other: usize, axis: usize, sign: f64, edge: f64, inside: f64) -> Plane {
    let mut n = [0.0; 3];
    n[other] = inside;
    n[axis] = -inside * edge * sign;
    n
}

fn unit(axis: usize, sign: f64) -> Vec3 {
    let mut n = [0.0; 3];
    n[axis] = sign;
    n
}

/// Whether the whole box lies outside plane `n` (its corner furthest along `n` is behind it).
fn outside(b: &Aabb, n: Plane) -> bool {
    let furthest: f64 = (0..3).map(|k| (n[k] * b.lo[k]).max(n[k] * b.hi[k])).sum();
    furthest < -SLACK_M
}

fn relative(b: &Aabb, apex: Vec3) -> Aabb {
    Aabb { lo: std::array::from_fn(|k| b.lo[k] - apex[k]), hi: std::array::from_fn(|k| b.hi[k] - apex[k]) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{normalize, sub};
    use crate::synth::{Preset, Ray, Scene};

    /// Directions spread over the sphere, including the cube map's seams and corners.
    fn directions() -> Vec<Vec3> {
        let mut dirs: Vec<Vec3> = (0..20_000)
            .map(|k| {
                let z = 1.0 - 2.0 * (k as f64 + 0.5) / 20_000.0;
                let lon = k as f64 * 2.399_963_229_728_653;
                let r = (1.0 - z * z).sqrt();
                [r * lon.cos(), r * lon.sin(), z]
            })
            .collect();
        for x in [-1.0, -0.125, 0.0, 0.5, 1.0] {
            for y in [-1.0, 0.0, 0.25, 1.0] {
                for z in [-1.0, 0.0, 1.0] {
                    if x != 0.0 || y != 0.0 || z != 0.0 {
                        dirs.push(normalize([x, y, z]));
                    }
                }
            }
        }
        dirs
    }

    #[test]
    fn every_solid_a_ray_meets_is_a_candidate() {
        for index in 0..12 {
            let scene = Scene::generate(Preset::Standard, 21, index);
            let bounds: Vec<Aabb> = scene.solids.iter().map(|s| s.shape.bounds()).collect();
            for apex in [[0.0; 3], [0.0, 0.0, scene.baseline_m], scene.lights[0].position] {
                let grid = DirectionIndex::new(apex, &bounds);
                let mut listed = 0;
                for d in directions() {
                    let ray = Ray::new(apex, d);
                    let candidates: Vec<usize> = grid.candidates(d).collect();
                    listed += candidates.len();
                    for (i, s) in scene.solids.iter().enumerate() {
                        let meets = match s.shape {
                            crate::synth::Shape::Box(b) => b.entry(&ray, f64::INFINITY).is_some(),
                            crate::synth::Shape::Cylinder(c) => c.entry(&ray, f64::INFINITY).is_some(),
                        };
                        assert!(!meets || candidates.contains(&i), "#{index} apex {apex:?} dir {d:?}: solid {i} missed");
                    }
                    assert_eq!(scene.intersect(&ray), scene.intersect_among(&ray, grid.candidates(d)));
                }
                // The point of the index: far fewer tests than all solids.
                let mean = listed as f64 / directions().len() as f64;
                assert!(mean < 0.5 * scene.solids.len().max(2) as f64, "#{index}: {mean} of {}", scene.solids.len());
            }
        }
    }

    #[test]
    fn cells_cover_the_sphere_consistently() {
        // The lookup lands each direction in the face of its largest component.
        for d in directions() {
            let c = cell(d);
            assert!(c < 6 * CELLS_PER_EDGE * CELLS_PER_EDGE);
            let face = c / (CELLS_PER_EDGE * CELLS_PER_EDGE);
            let axis = face / 2;
            assert!((0..3).all(|k| d[axis].abs() >= d[k].abs()), "{d:?} in face {face}");
        }
        // A box straight ahead along +X is listed there and not behind.
        let grid = DirectionIndex::new([1.0, 2.0, 3.0], &[Aabb::new([3.0, 1.5, 2.5], [4.0, 2.5, 3.5])]);
        assert_eq!(grid.candidates([1.0, 0.0, 0.0]).count(), 1);
        assert_eq!(grid.candidates([-1.0, 0.0, 0.0]).count(), 0);
        assert_eq!(grid.candidates(sub([0.0; 3], [0.0, 1.0, 0.0])).count(), 0);
    }
}
