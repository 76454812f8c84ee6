//! The two scene distributions: `standard` (what the models train on) and `shifted` (a different
//! domain for the paper's cross-dataset experiment, Table 2): other baseline, larger halls, other
//! camera heights, other palettes and light colour.

use std::fmt;
use std::str::FromStr;

use crate::Error;

/// Which distribution of rooms to draw from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Preset {
    /// Training distribution: 3D60-like rooms (2.5–12 m across, 2.4–4 m high), camera 1.0–1.7 m
    /// above the floor, baseline 0.26 m (3D60's), warm neutral palettes.
    #[default]
    Standard,
    /// Shifted domain: halls 8–24 m across and 3.5–7 m high, camera 1.8–2.6 m above the floor,
    /// baseline 0.20 m, cool saturated palettes, more pillars.
    Shifted,
}

impl Preset {
    pub const ALL: [Preset; 2] = [Preset::Standard, Preset::Shifted];

    /// The name used on the command line and in `rig.json`.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Standard => "standard",
            Preset::Shifted => "shifted",
        }
    }

    /// The rig baseline (metres) this preset renders with unless told otherwise.
    pub fn default_baseline_m(self) -> f64 {
        self.params().baseline_m
    }

    pub(crate) fn params(self) -> &'static PresetParams {
        match self {
            Preset::Standard => &STANDARD,
            Preset::Shifted => &SHIFTED,
        }
    }
}

impl fmt::Display for Preset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Preset {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self, Error> {
        match s.to_ascii_lowercase().as_str() {
            "standard" => Ok(Preset::Standard),
            "shifted" => Ok(Preset::Shifted),
            _ => Err(Error::invalid(format!("unknown preset {s:?}: use `standard` or `shifted`"))),
        }
    }
}

/// Linear-RGB colour in `[0, 1]`.
pub(crate) type Rgb = [f64; 3];

/// Everything a preset changes. Ranges are `(min, max)`, uniform.
pub(crate) struct PresetParams {
    pub baseline_m: f64,
    /// Side lengths of the room's bounding box.
    pub room_side_m: (f64, f64),
    pub ceiling_m: (f64, f64),
    /// Height of the bottom (reference) camera above the floor; clamped so that every camera
    /// keeps [`super::room::CAMERA_MARGIN_M`] from floor and ceiling.
    pub camera_height_m: (f64, f64),
    /// Number of furniture groups attempted (some are dropped when they do not fit).
    pub furniture: (usize, usize),
    pub l_shape_probability: f64,
    pub inner_wall_probability: f64,
    /// Probability that a furniture group is a floor-to-ceiling pillar.
    pub pillar_probability: f64,
    pub door_width_m: (f64, f64),
    /// Colours for painted / papered / patterned surfaces.
    pub palette: &'static [Rgb],
    /// Colours for wood (floors, tables, cabinets).
    pub wood: &'static [Rgb],
    /// Colour of the lights (multiplies irradiance).
    pub light_tint: Rgb,
    /// Multiplies every texture's feature size.
    pub texture_scale: f64,
}

static STANDARD: PresetParams = PresetParams {
    baseline_m: 0.26,
    room_side_m: (2.5, 12.0),
    ceiling_m: (2.4, 4.0),
    camera_height_m: (1.0, 1.7),
    furniture: (3, 10),
    l_shape_probability: 0.35,
    inner_wall_probability: 0.3,
    pillar_probability: 0.05,
    door_width_m: (0.8, 1.0),
    palette: &[
        [0.85, 0.83, 0.78], // off-white
        [0.78, 0.70, 0.58], // beige
        [0.62, 0.62, 0.60], // light grey
        [0.55, 0.62, 0.50], // sage
        [0.70, 0.42, 0.30], // terracotta
        [0.22, 0.28, 0.45], // navy
        [0.80, 0.72, 0.45], // ochre
        [0.45, 0.35, 0.40], // plum
        [0.30, 0.30, 0.32], // charcoal
        [0.65, 0.55, 0.50], // taupe
    ],
    wood: &[[0.55, 0.36, 0.20], [0.70, 0.52, 0.32], [0.40, 0.25, 0.14], [0.78, 0.64, 0.45]],
    light_tint: [1.0, 0.94, 0.84],
    texture_scale: 1.0,
};

static SHIFTED: PresetParams = PresetParams {
    baseline_m: 0.20,
    room_side_m: (8.0, 24.0),
    ceiling_m: (3.5, 7.0),
    camera_height_m: (1.8, 2.6),
    furniture: (6, 16),
    l_shape_probability: 0.3,
    inner_wall_probability: 0.4,
    pillar_probability: 0.3,
    door_width_m: (1.0, 2.2),
    palette: &[
        [0.10, 0.50, 0.55], // teal
        [0.15, 0.25, 0.70], // cobalt
        [0.70, 0.15, 0.45], // magenta
        [0.85, 0.70, 0.10], // mustard
        [0.50, 0.50, 0.52], // concrete
        [0.15, 0.15, 0.17], // near-black
        [0.35, 0.65, 0.25], // green
        [0.90, 0.90, 0.92], // cold white
    ],
    wood: &[[0.30, 0.28, 0.26], [0.45, 0.40, 0.36], [0.60, 0.45, 0.38]],
    light_tint: [0.84, 0.92, 1.0],
    texture_scale: 1.6,
};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_names_and_has_per_preset_baselines() {
        assert_eq!("standard".parse::<Preset>().unwrap(), Preset::Standard);
        assert_eq!("Shifted".parse::<Preset>().unwrap(), Preset::Shifted);
        let err = "hall".parse::<Preset>().unwrap_err().to_string();
        assert!(err.contains("hall") && err.contains("standard"), "{err}");
        assert_eq!(Preset::Standard.default_baseline_m(), 0.26);
        assert_eq!(Preset::Shifted.default_baseline_m(), 0.20);
        for p in Preset::ALL {
            assert_eq!(p.name().parse::<Preset>().unwrap(), p);
        }
    }
}
