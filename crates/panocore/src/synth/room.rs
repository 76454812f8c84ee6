//! Drawing a room from a preset's distribution: the room box and its structure (L blocks,
//! inner walls), recesses, furniture groups, materials, the rig's placement and the lights. A pure
//! function of the preset, the seed and the room's index.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::preset::{Preset, PresetParams, Rgb};
use super::scene::{LIGHT_SOFTENING_M, Light, Scene};
use super::shapes::{Aabb, Cylinder, Recess, Shape, Solid};
use super::texture::{Material, Pattern};
use crate::geometry::{Vec3, add, norm, scale, sub};

/// Every camera centre of the rig keeps at least this distance (metres) from every surface, so
/// the nearest depth any view sees is ≥ 0.5 m (the SGM search range and the depth metrics'
/// lower cap assume ≥ 0.4 m).
pub const CAMERA_MARGIN_M: f64 = 0.5;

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
