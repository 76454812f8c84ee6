//! Deterministic synthetic stereo rooms with exact depth: the project's own ground truth, rendered
//! as a 3D60-style trinocular rig.
//!
//! * [`Scene::generate`]`(preset, seed, index)` draws a room (random size, L-shapes and inner walls,
//!   furniture boxes and cylinders, doors/windows as recesses, procedural textures, fixed lights)
//!   and places the rig so every camera centre keeps [`CAMERA_MARGIN_M`] from every surface.
//! * [`render_view`] / [`render_sample`] ray-cast colour (2×2 anti-aliased), radial depth and
//!   world normals for `Left_Down` (origin), `Right` (`(0, −B, 0)`) and `Up` (`(0, 0, B)`).
//! * [`write_dataset`] writes `count` samples in the 3D60 layout (see [`crate::dataset`]) plus
//!   `split.txt` and `rig.json` (see [`RigInfo`]).
//!
//! Everything is a pure function of `(preset, seed, index, size, baseline)`: the same arguments
//! give byte-identical files on any machine and any number of threads.
//!
//! | module | holds |
//! |---|---|
//! | `shapes` | rays, boxes, cylinders, solids and recesses with their exact intersections |
//! | `scene` | a room ([`Scene`]): ray casting, shadows and shading |
//! | `room` | drawing a room from a preset ([`Scene::generate`]) and placing the rig |
//! | `preset`, `texture` | the presets' distributions; procedural materials |
//! | `render`, `cull` | rendering views (anti-aliasing, sensor model); per-view culling of what a ray can hit |

mod cull;
mod preset;
mod render;
mod room;
mod scene;
mod shapes;
mod texture;

use std::path::{Path, PathBuf};

use rayon::prelude::*;

pub use preset::Preset;
pub use render::{ViewRender, apply_sensor_model, render_sample, render_sample_rotated, render_view, render_view_rotated, view_centre};
pub use room::CAMERA_MARGIN_M;
pub use scene::{Hit, Light, Scene};
pub use shapes::{Aabb, Cylinder, Ray, Recess, Shape, Solid};
pub use texture::{Material, Pattern};

use crate::dataset::{self, Kind, View};
use crate::geometry::{Equirect, Vec3};
use crate::rig::Rotation;
use crate::{Error, Result, io};

/// The scene name used in every synthetic file name (`{idx}_synth_color_0_Up_0.0.png`). 3D60
/// file names use `_` as the separator, so a scene name must not contain one.
pub const SCENE_NAME: &str = "synth";

/// The largest width `write_dataset` accepts (8192 × 4096 is ~400 MiB of buffers per sample).
pub const MAX_WIDTH: usize = 8192;

/// The largest baseline accepted, metres (the camera placement needs room for the whole rig).
pub const MAX_BASELINE_M: f64 = 1.0;

/// What [`write_dataset`] writes. Build with [`SynthOptions::new`], which validates.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthOptions {
    pub out: PathBuf,
    pub count: usize,
    pub seed: u64,
    pub size: Equirect,
    pub baseline_m: f64,
    pub preset: Preset,
    /// Apply [`apply_sensor_model`] per view (gain 1 ± 3 %, noise σ = 1 grey level). Off by
    /// default: the views then agree photometrically exactly up to anti-aliasing.
    pub sensor_noise: bool,
    /// The `Up` camera's rotation (its frame → the rig frame). Default: the identity (aligned).
    pub top_rotation: Rotation,
    /// Unit vector from the `Left_Down` camera to the `Up` one. Default: vertical.
    pub baseline_direction: Vec3,
}

impl SynthOptions {
    /// Validated options; `baseline_m = None` takes the preset's default.
    ///
    /// # Errors
    /// [`Error::InvalidInput`] naming the argument: `count` must be ≥ 1; `width` even, ≥ 8 and
    /// ≤ [`MAX_WIDTH`]; the baseline finite and in `(0, MAX_BASELINE_M]`.
    pub fn new(out: impl Into<PathBuf>, count: usize, seed: u64, width: usize, baseline_m: Option<f64>, preset: Preset) -> Result<Self> {
        if count == 0 {
            return Err(Error::invalid("--count must be at least 1"));
        }
        if width < 8 || width % 2 != 0 || width > MAX_WIDTH {
            return Err(Error::invalid(format!("--width {width}: must be even and between 8 and {MAX_WIDTH} (height = width / 2)")));
        }
        let baseline_m = baseline_m.unwrap_or(preset.default_baseline_m());
        if !(baseline_m.is_finite() && baseline_m > 0.0 && baseline_m <= MAX_BASELINE_M) {
            return Err(Error::invalid(format!("--baseline {baseline_m}: must be a distance in metres in (0, {MAX_BASELINE_M}]")));
        }
        let size = Equirect::new(width, width / 2)?;
        Ok(Self { out: out.into(), count, seed, size, baseline_m, preset, sensor_noise: false, top_rotation: Rotation::IDENTITY, baseline_direction: crate::rig::VERTICAL })
    }

    pub fn rig_info(&self) -> RigInfo {
        RigInfo {
            format: 1,
            baseline_m: self.baseline_m,
            top_rotation_deg: self.top_rotation.degrees(),
            baseline_direction: self.baseline_direction,
            preset: self.preset,
            seed: self.seed,
            count: self.count,
            width: self.size.width(),
            height: self.size.height(),
            scene: SCENE_NAME.to_string(),
            sensor_noise: self.sensor_noise,
        }
    }
}

/// What a reader needs to know about a synthetic data set; written as `{out}/rig.json`, one JSON
/// object whose `baseline_m` and `top_rotation_deg` are the rig's ([`crate::rig::RigFile`], the
/// schema every command reads), followed by the render settings, e.g.
/// `{"format":1,"baseline_m":0.26,"top_rotation_deg":[0.0,0.0,0.0],"preset":"standard","seed":1,"count":8,"width":512,"height":256,"scene":"synth","sensor_noise":false}`.
/// `baseline_m` is the `Left_Down`–`Up` (and `Left_Down`–`Right`) distance in metres;
/// `top_rotation_deg` the `Up` camera's yaw, pitch and roll, `baseline_direction` the unit
/// vector towards it (see [`crate::rig`]).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RigInfo {
    pub format: u32,
    pub baseline_m: f64,
    pub top_rotation_deg: [f64; 3],
    /// Absent in files written before it was recorded: vertical.
    #[serde(default = "vertical")]
    pub baseline_direction: [f64; 3],
    #[serde(with = "preset_name")]
    pub preset: Preset,
    pub seed: u64,
    pub count: usize,
    pub width: usize,
    pub height: usize,
    pub scene: String,
    pub sensor_noise: bool,
}

fn vertical() -> [f64; 3] {
    crate::rig::VERTICAL
}

/// A preset as its name in JSON.
mod preset_name {
    use super::Preset;
    pub fn serialize<S: serde::Serializer>(p: &Preset, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(p)
    }
    pub fn deserialize<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Preset, D::Error> {
        let name = <String as serde::Deserialize>::deserialize(d)?;
        name.parse().map_err(serde::de::Error::custom)
    }
}

impl RigInfo {
    pub const FILE_NAME: &'static str = crate::rig::RigFile::FILE_NAME;

    pub fn to_json(&self) -> String {
        // serde_json writes an f64 as the shortest string that reads back to the same value.
        serde_json::to_string(self).expect("plain data serialises") + "\n"
    }

    /// Reads `dir/rig.json`.
    ///
    /// # Errors
    /// [`Error::Io`] if it cannot be read, [`Error::Decode`] naming the missing or malformed key.
    pub fn read(dir: &Path) -> Result<RigInfo> {
        let path = dir.join(Self::FILE_NAME);
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
        Self::parse(&text).map_err(|m| Error::decode(&path, m))
    }

    fn parse(text: &str) -> std::result::Result<RigInfo, String> {
        serde_json::from_str(text).map_err(|e| e.to_string())
    }
}

/// The split-file line of sample `idx`: its nine paths, each prefixed with `./`.
pub fn split_entry(idx: usize) -> String {
    dataset::split_line(idx, SCENE_NAME).split(' ').map(|p| format!("./{p}")).collect::<Vec<_>>().join(" ")
}

/// Renders `opts.count` samples (indices `0..count`) and writes, into `opts.out` (created if
/// needed): per sample and view the colour PNG, depth EXR and normal EXR named by
/// [`dataset::file_name`], then `split.txt` (one [`split_entry`] per sample) and `rig.json`.
/// `on_progress(done)` is called after each sample.
///
/// # Errors
/// [`Error::Io`] naming the file or folder that could not be written.
pub fn write_dataset(opts: &SynthOptions, on_progress: impl Fn(usize)) -> Result<()> {
    std::fs::create_dir_all(&opts.out).map_err(|e| Error::io(&opts.out, e))?;
    for idx in 0..opts.count {
        let scene = Scene::generate_for_baseline(opts.preset, opts.seed, idx, opts.baseline_m);
        let mut views = render_sample_rotated(&scene, opts.size, opts.baseline_m, opts.baseline_direction, &opts.top_rotation);
        // The three views' files are independent: write them in parallel (each file is
        // compressed on one thread, see `crate::io`); errors are reported in view order.
        let written: Vec<Result<()>> = View::ALL
            .into_par_iter()
            .zip(views.par_iter_mut())
            .map(|(view, render)| {
                if opts.sensor_noise {
                    let seed = texture::hash(opts.seed as i64, (idx * 3 + view as usize) as i64, 0x5E45) as u32;
                    let gain = 0.97 + 0.06 * texture::hash01(i64::from(seed), 1, 2);
                    apply_sensor_model(&mut render.color, gain, 1.0, seed);
                }
                let path = |kind| opts.out.join(dataset::file_name(idx, SCENE_NAME, kind, view));
                io::write_png(&path(Kind::Color), &render.color)?;
                crate::io::write_depth_exr(&path(Kind::Depth), &render.depth)?;
                crate::io::write_normal_exr(&path(Kind::Normal), &render.normal)
            })
            .collect();
        written.into_iter().collect::<Result<()>>()?;
        on_progress(idx + 1);
    }
    let split: String = (0..opts.count).map(|i| split_entry(i) + "\n").collect();
    let split_path = opts.out.join("split.txt");
    std::fs::write(&split_path, split).map_err(|e| Error::io(&split_path, e))?;
    let rig_path = opts.out.join(RigInfo::FILE_NAME);
    std::fs::write(&rig_path, opts.rig_info().to_json()).map_err(|e| Error::io(&rig_path, e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_are_validated_with_clear_messages() {
        let ok = SynthOptions::new("out", 2, 1, 64, None, Preset::Shifted).unwrap();
        assert_eq!(ok.baseline_m, 0.20);
        assert_eq!(ok.size, Equirect::with_height(32));
        let msg = |r: Result<SynthOptions>| r.unwrap_err().to_string();
        assert!(msg(SynthOptions::new("o", 0, 1, 64, None, Preset::Standard)).contains("--count"));
        assert!(msg(SynthOptions::new("o", 1, 1, 63, None, Preset::Standard)).contains("--width 63"));
        assert!(msg(SynthOptions::new("o", 1, 1, 6, None, Preset::Standard)).contains("--width 6"));
        assert!(msg(SynthOptions::new("o", 1, 1, 1 << 20, None, Preset::Standard)).contains("8192"));
        assert!(msg(SynthOptions::new("o", 1, 1, 64, Some(0.0), Preset::Standard)).contains("--baseline"));
        assert!(msg(SynthOptions::new("o", 1, 1, 64, Some(f64::NAN), Preset::Standard)).contains("--baseline"));
        assert!(msg(SynthOptions::new("o", 1, 1, 64, Some(2.0), Preset::Standard)).contains("--baseline 2"));
    }

    #[test]
    fn rig_info_round_trips_and_names_bad_keys() {
        let mut info = SynthOptions::new("o", 3, 99, 128, Some(0.3), Preset::Shifted).unwrap().rig_info();
        info.baseline_m = 0.1 + 0.2; // not exactly representable in short decimal
        assert_eq!(RigInfo::parse(&info.to_json()).unwrap(), info);
        assert!(info.to_json().starts_with("{\"format\":1,\"baseline_m\":0.30000000000000004,\"top_rotation_deg\":[0.0,0.0,0.0],"));
        let err = RigInfo::parse("{\"format\":1,\"baseline_m\":0.26,\"top_rotation_deg\":[0,0,0]}").unwrap_err();
        assert!(err.contains("preset"), "{err}");
        let err = RigInfo::parse(&info.to_json().replace("\"preset\":\"shifted\"", "\"preset\":\"x\"")).unwrap_err();
        assert!(err.contains("preset"), "{err}");
    }

    #[test]
    fn split_entries_are_dot_prefixed_3d60_lines() {
        let line = split_entry(4);
        let paths: Vec<&str> = line.split(' ').collect();
        assert_eq!(paths.len(), 9);
        assert_eq!(paths[0], "./4_synth_color_0_Left_Down_0.0.png");
        assert_eq!(paths[5], "./4_synth_depth_0_Up_0.0.exr");
        assert!(!SCENE_NAME.contains('_'));
    }
}
