//! The rig that took a pair, checked once where it enters the program: baseline, nearest depth,
//! the orientation of the top camera relative to the bottom one and the direction of the baseline;
//! and `rig.json`, the one file that describes a rig (written by `synth` and `calibrate`, read by
//! every command that takes `--rig`).
//!
//! # Rotation convention
//! [`Rotation`] takes directions in the top camera's frame to the bottom camera's frame. It is
//! given as yaw (about +Z, up), pitch (about +Y) and roll (about +X), intrinsic Z-Y-X, right-handed:
//! `R = Rz(yaw) · Ry(pitch) · Rx(roll)`. With yaw +1° a scene point appears in the top image at a
//! longitude 1° lower than in the bottom one (2.84 columns to the left at width 1024).
//!
//! # Baseline direction
//! The direction from the bottom camera's centre to the top one's, in the bottom camera's frame
//! (+Z up, +X towards longitude 0, +Y towards longitude 90°): `[0, 0, 1]` for a vertical
//! baseline. A tilted baseline bends the epipolar curves away from the columns of both images, so
//! both are resampled into a frame whose vertical is the baseline ([`crate::rectify`]).

use std::path::Path;

use crate::geometry::{Vec3, VerticalRig};
use crate::{Error, Result};

/// A 3×3 rotation matrix, row-major.
pub type Mat3 = [[f64; 3]; 3];

/// Largest angle accepted per axis, degrees: a rig off by more than this is not a stereo rig to
/// rectify but a mounting error to fix.
pub const MAX_ROTATION_DEG: f64 = 30.0;

/// Largest angle accepted between the baseline and the bottom camera's vertical, degrees (the
/// same reasoning as [`MAX_ROTATION_DEG`]).
pub const MAX_BASELINE_TILT_DEG: f64 = 30.0;

/// The baseline of a vertically stacked rig: straight up from the bottom camera.
pub const VERTICAL: Vec3 = [0.0, 0.0, 1.0];

/// The top camera's orientation in the bottom camera's frame (see the module's convention).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Rotation {
    pub yaw_deg: f64,
    pub pitch_deg: f64,
    pub roll_deg: f64,
}

impl Rotation {
    pub const IDENTITY: Self = Self { yaw_deg: 0.0, pitch_deg: 0.0, roll_deg: 0.0 };

    /// # Errors
    /// [`Error::InvalidInput`] naming the axis when an angle is not finite or beyond
    /// ±[`MAX_ROTATION_DEG`].
    pub fn new(yaw_deg: f64, pitch_deg: f64, roll_deg: f64) -> Result<Self> {
        for (name, v) in [("yaw", yaw_deg), ("pitch", pitch_deg), ("roll", roll_deg)] {
            if !(v.is_finite() && v.abs() <= MAX_ROTATION_DEG) {
                return Err(Error::invalid(format!(
                    "top rotation {name} = {v}°: must be a finite angle within ±{MAX_ROTATION_DEG}°"
                )));
            }
        }
        Ok(Self { yaw_deg, pitch_deg, roll_deg })
    }

    /// Parses `YAW,PITCH,ROLL` in degrees (the CLI's `--top-rotation`).
    ///
    /// # Errors
    /// As [`Rotation::new`], and text that is not three comma-separated numbers.
    pub fn parse(text: &str) -> Result<Self> {
        let parts: Vec<&str> = text.split(',').map(str::trim).collect();
        let bad = || Error::invalid(format!("top rotation {text:?}: give YAW,PITCH,ROLL in degrees, e.g. 1.0,-0.5,0.2"));
        if parts.len() != 3 {
            return Err(bad());
        }
        let v: Vec<f64> = parts.iter().map(|p| p.parse::<f64>().map_err(|_| bad())).collect::<Result<_>>()?;
        Self::new(v[0], v[1], v[2])
    }

    pub fn degrees(&self) -> [f64; 3] {
        [self.yaw_deg, self.pitch_deg, self.roll_deg]
    }

    /// Whether all three angles are exactly zero (then nothing is resampled).
    pub fn is_identity(&self) -> bool {
        self.degrees() == [0.0; 3]
    }

    /// `Rz(yaw) · Ry(pitch) · Rx(roll)`.
    pub fn matrix(&self) -> Mat3 {
        let (sy, cy) = self.yaw_deg.to_radians().sin_cos();
        let (sp, cp) = self.pitch_deg.to_radians().sin_cos();
        let (sr, cr) = self.roll_deg.to_radians().sin_cos();
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    }

    /// The angles of a rotation matrix (the inverse of [`Rotation::matrix`] for |pitch| < 90°).
    pub fn from_matrix(m: &Mat3) -> Self {
        let pitch = (-m[2][0]).clamp(-1.0, 1.0).asin();
        let yaw = m[1][0].atan2(m[0][0]);
        let roll = m[2][1].atan2(m[2][2]);
        Self { yaw_deg: yaw.to_degrees(), pitch_deg: pitch.to_degrees(), roll_deg: roll.to_degrees() }
    }
}

/// The angle of the unit direction `unit` from the vertical (+Z), degrees.
pub fn tilt_deg(unit: Vec3) -> f64 {
    unit[2].clamp(-1.0, 1.0).acos().to_degrees()
}

/// The unit baseline direction along `direction` (any length).
///
/// # Errors
/// [`Error::InvalidInput`] naming `baseline_direction` when it is not a finite non-zero vector
/// within [`MAX_BASELINE_TILT_DEG`] of the vertical.
pub fn baseline_direction(direction: Vec3) -> Result<Vec3> {
    let length = crate::geometry::norm(direction);
    let bad = |why: &str| Error::invalid(format!("baseline_direction {direction:?}: {why}"));
    if !(length.is_finite() && length > 0.0) {
        return Err(bad("must be a finite, non-zero vector (bottom camera's frame, +Z up)"));
    }
    // A unit vector (as written to rig.json) is kept as it is, so that it reads back bit for bit.
    let unit = if (length - 1.0).abs() <= 4.0 * f64::EPSILON { direction } else { direction.map(|c| c / length) };
    let tilt = tilt_deg(unit);
    if tilt > MAX_BASELINE_TILT_DEG {
        return Err(bad(&format!("tilted {tilt:.1}° from the vertical; at most {MAX_BASELINE_TILT_DEG}° is accepted")));
    }
    // Exactly vertical stays exactly vertical, so that an aligned rig resamples nothing.
    Ok(if unit[0] == 0.0 && unit[1] == 0.0 { VERTICAL } else { unit })
}

/// Parses `X,Y,Z` (the CLI's `--baseline-direction`) into the unit baseline direction.
///
/// # Errors
/// As [`baseline_direction`], and text that is not three comma-separated numbers.
pub fn parse_baseline_direction(text: &str) -> Result<Vec3> {
    let bad = || Error::invalid(format!("baseline direction {text:?}: give X,Y,Z (bottom camera's frame, +Z up), e.g. 0,0.05,1"));
    let v: Vec<f64> = text.split(',').map(|p| p.trim().parse::<f64>().map_err(|_| bad())).collect::<Result<_>>()?;
    baseline_direction(v.try_into().map_err(|_| bad())?)
}

/// `m · v`.
pub fn apply(m: &Mat3, v: Vec3) -> Vec3 {
    [0, 1, 2].map(|i| m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2])
}

/// `mᵀ · v` (the inverse rotation).
pub fn apply_transpose(m: &Mat3, v: Vec3) -> Vec3 {
    [0, 1, 2].map(|i| m[0][i] * v[0] + m[1][i] * v[1] + m[2][i] * v[2])
}

/// `a · b`.
pub fn mat_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut out = [[0.0; 3]; 3];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    out
}

/// `mᵀ` (for a rotation, its inverse).
pub fn transpose(m: &Mat3) -> Mat3 {
    [0, 1, 2].map(|i| [0, 1, 2].map(|j| m[j][i]))
}

/// The determinant of `m`.
pub(crate) fn det3(m: &Mat3) -> f64 {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

/// `m⁻¹`, or `None` where `m` is singular.
pub(crate) fn invert3(m: &Mat3) -> Option<Mat3> {
    let det = det3(m);
    if !(det.abs() > 1e-300) || !det.is_finite() {
        return None;
    }
    let c = |i: usize, j: usize| {
        let (r0, r1) = ((i + 1) % 3, (i + 2) % 3);
        let (c0, c1) = ((j + 1) % 3, (j + 2) % 3);
        m[r0][c0] * m[r1][c1] - m[r0][c1] * m[r1][c0]
    };
    Some([0, 1, 2].map(|i| [0, 1, 2].map(|j| c(j, i) / det)))
}

/// The `x` with `m · x = b`, or `None` where `m` is singular.
pub(crate) fn solve3(m: &Mat3, b: &Vec3) -> Option<Vec3> {
    let inv = invert3(m)?;
    Some(apply(&inv, *b))
}

/// The rotation by angle |w| about axis w (radians; Rodrigues' formula).
pub fn axis_angle(w: Vec3) -> Mat3 {
    let theta = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
    if theta < 1e-15 {
        return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    }
    let k = w.map(|c| c / theta);
    let (s, c) = theta.sin_cos();
    let t = 1.0 - c;
    [
        [c + k[0] * k[0] * t, k[0] * k[1] * t - k[2] * s, k[0] * k[2] * t + k[1] * s],
        [k[1] * k[0] * t + k[2] * s, c + k[1] * k[1] * t, k[1] * k[2] * t - k[0] * s],
        [k[2] * k[0] * t - k[1] * s, k[2] * k[1] * t + k[0] * s, c + k[2] * k[2] * t],
    ]
}

/// A checked rig: the baseline and nearest depth are finite and positive, the rotation within
/// bounds. Build it with [`Rig::new`]; every stage after that relies on these rules.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rig {
    baseline_m: f64,
    min_depth_m: f64,
    top_rotation: Rotation,
    /// A unit vector (see the module's convention).
    baseline_direction: Vec3,
}

impl Rig {
    /// Nearest depth SGM resolves unless told otherwise.
    pub const DEFAULT_MIN_DEPTH_M: f64 = 0.5;

    /// An aligned rig (identity rotation).
    ///
    /// # Errors
    /// [`Error::InvalidInput`] naming `baseline_m` or `min_depth_m` when one is not a finite
    /// number of metres > 0.
    pub fn new(baseline_m: f64, min_depth_m: f64) -> Result<Self> {
        if !(baseline_m.is_finite() && baseline_m > 0.0) {
            return Err(Error::invalid(format!("baseline_m = {baseline_m}: must be a finite number of metres > 0")));
        }
        if !(min_depth_m.is_finite() && min_depth_m > 0.0) {
            return Err(Error::invalid(format!("min_depth_m = {min_depth_m}: must be a finite number of metres > 0")));
        }
        Ok(Self { baseline_m, min_depth_m, top_rotation: Rotation::IDENTITY, baseline_direction: VERTICAL })
    }

    /// The same rig with its baseline along `direction` (bottom camera's frame; any length, it is
    /// normalised).
    ///
    /// # Errors
    /// [`Error::InvalidInput`] naming `baseline_direction` when it is not a finite non-zero
    /// vector within [`MAX_BASELINE_TILT_DEG`] of the vertical.
    pub fn with_baseline_direction(self, direction: Vec3) -> Result<Self> {
        Ok(Self { baseline_direction: baseline_direction(direction)?, ..self })
    }

    /// The same rig with the top camera turned by `rotation` (checked by [`Rotation::new`]).
    pub fn with_top_rotation(self, rotation: Rotation) -> Self {
        Self { top_rotation: rotation, ..self }
    }

    pub fn baseline_m(&self) -> f64 {
        self.baseline_m
    }
    pub fn min_depth_m(&self) -> f64 {
        self.min_depth_m
    }
    pub fn top_rotation(&self) -> Rotation {
        self.top_rotation
    }
    /// The unit vector from the bottom camera's centre to the top one's, bottom camera's frame.
    pub fn baseline_direction(&self) -> Vec3 {
        self.baseline_direction
    }
    /// The top camera's centre in the bottom camera's frame, metres: the baseline along its
    /// direction.
    pub fn top_centre(&self) -> Vec3 {
        self.baseline_direction.map(|c| c * self.baseline_m)
    }
    /// Whether the baseline is exactly vertical.
    pub fn is_vertical(&self) -> bool {
        self.baseline_direction == VERTICAL
    }
    /// This rig after rectification: the same baseline and nearest depth, the top camera turned
    /// into the bottom camera's orientation and the baseline vertical (what
    /// [`crate::sgm::Sgm::compute`] matches).
    pub fn aligned(&self) -> Self {
        Self { top_rotation: Rotation::IDENTITY, baseline_direction: VERTICAL, ..*self }
    }
    /// The aligned geometry the matcher works in (after rectification).
    pub fn vertical(&self) -> VerticalRig {
        VerticalRig::new(self.baseline_m)
    }
}

/// `rig.json`: `{"baseline_m": B, "top_rotation_deg": [yaw, pitch, roll], "baseline_direction":
/// [x, y, z]}`, plus whatever the writer adds (`synth`: its render settings; `calibrate`: residual
/// and confidence). Readers take the rig keys and ignore the rest, so one schema serves every
/// command.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RigFile {
    pub baseline_m: f64,
    /// Absent in a file: the aligned rig.
    #[serde(default)]
    pub top_rotation_deg: [f64; 3],
    /// Absent in a file: a vertical baseline, `[0, 0, 1]`.
    #[serde(default = "vertical")]
    pub baseline_direction: [f64; 3],
}

fn vertical() -> [f64; 3] {
    VERTICAL
}

impl RigFile {
    pub const FILE_NAME: &'static str = "rig.json";

    pub fn of(rig: &Rig) -> Self {
        Self { baseline_m: rig.baseline_m, top_rotation_deg: rig.top_rotation.degrees(), baseline_direction: rig.baseline_direction }
    }

    /// The checked rig this file describes, with `min_depth_m` from the command line.
    ///
    /// # Errors
    /// As [`Rig::new`], [`Rotation::new`] and [`Rig::with_baseline_direction`].
    pub fn rig(&self, min_depth_m: f64) -> Result<Rig> {
        let [y, p, r] = self.top_rotation_deg;
        Rig::new(self.baseline_m, min_depth_m)?.with_top_rotation(Rotation::new(y, p, r)?).with_baseline_direction(self.baseline_direction)
    }

    /// Reads a `rig.json` (a file, or a folder holding one).
    ///
    /// # Errors
    /// [`Error::Io`] if it cannot be read, [`Error::Decode`] naming the missing or malformed key.
    pub fn read(path: &Path) -> Result<Self> {
        let path = if path.is_dir() { path.join(Self::FILE_NAME) } else { path.to_path_buf() };
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
        serde_json::from_str(&text).map_err(|e| {
            Error::decode(&path, format!("{e} (a rig file is {{\"baseline_m\": metres, \"top_rotation_deg\": [yaw, pitch, roll], \"baseline_direction\": [x, y, z]}})"))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Equirect, lon_lat};

    fn close(a: &Mat3, b: &Mat3) -> bool {
        (0..3).all(|i| (0..3).all(|j| (a[i][j] - b[i][j]).abs() < 1e-12))
    }

    #[test]
    fn matrix_is_intrinsic_zyx_and_round_trips() {
        let r = Rotation::new(12.0, -7.0, 3.5).unwrap();
        let zyx = mat_mul(
            &mat_mul(&axis_angle([0.0, 0.0, 12f64.to_radians()]), &axis_angle([0.0, (-7f64).to_radians(), 0.0])),
            &axis_angle([3.5f64.to_radians(), 0.0, 0.0]),
        );
        assert!(close(&r.matrix(), &zyx));
        let back = Rotation::from_matrix(&r.matrix());
        for (a, b) in back.degrees().iter().zip(r.degrees()) {
            assert!((a - b).abs() < 1e-9, "{back:?} vs {r:?}");
        }
    }

    #[test]
    fn yaw_plus_one_degree_moves_the_top_image_left() {
        // A point the bottom camera sees at longitude 0 on the horizon (far away) is, in the top
        // camera's own frame, at Rᵀ·v: one degree lower in longitude, 2.84 columns left at 1024.
        let r = Rotation::new(1.0, 0.0, 0.0).unwrap().matrix();
        let (lon, _) = lon_lat(apply_transpose(&r, [1.0, 0.0, 0.0]));
        assert!((lon.to_degrees() + 1.0).abs() < 1e-12);
        let size = Equirect::new(1024, 512).unwrap();
        let dx = size.column(lon) - size.column(0.0);
        assert!((dx + 2.844).abs() < 1e-3, "{dx}");
    }

    #[test]
    fn rig_and_rotation_name_the_bad_field() {
        assert!(Rig::new(0.0, 0.5).unwrap_err().to_string().contains("baseline_m"));
        assert!(Rig::new(0.2, f64::NAN).unwrap_err().to_string().contains("min_depth_m"));
        assert!(Rotation::new(0.0, 45.0, 0.0).unwrap_err().to_string().contains("pitch"));
        assert!(Rotation::parse("1,2").is_err());
        assert_eq!(Rotation::parse(" 1, -2.5,0").unwrap().degrees(), [1.0, -2.5, 0.0]);
    }

    #[test]
    fn rig_file_reads_the_two_keys_and_ignores_the_rest() {
        let f: RigFile = serde_json::from_str(r#"{"format":1,"baseline_m":0.2,"top_rotation_deg":[1,0,-2],"seed":3}"#).unwrap();
        assert_eq!(f.rig(0.5).unwrap().top_rotation().degrees(), [1.0, 0.0, -2.0]);
        let aligned: RigFile = serde_json::from_str(r#"{"baseline_m":0.26}"#).unwrap();
        assert!(aligned.rig(0.5).unwrap().top_rotation().is_identity());
        assert!(serde_json::from_str::<RigFile>(r#"{"top_rotation_deg":[0,0,0]}"#).is_err());
        assert!(aligned.rig(0.5).unwrap().is_vertical());
        let tilted: RigFile = serde_json::from_str(r#"{"baseline_m":0.2,"baseline_direction":[0,0.1,2]}"#).unwrap();
        let d = tilted.rig(0.5).unwrap().baseline_direction();
        assert!((d[1] - 0.1 / 4.01f64.sqrt()).abs() < 1e-12 && (d.iter().map(|c| c * c).sum::<f64>() - 1.0).abs() < 1e-12, "{d:?}");
        let back = RigFile::of(&tilted.rig(0.5).unwrap());
        assert_eq!(back.rig(0.5).unwrap(), tilted.rig(0.5).unwrap());
    }

    #[test]
    fn a_bad_baseline_direction_is_named() {
        let rig = Rig::new(0.2, 0.5).unwrap();
        for bad in [[0.0; 3], [f64::NAN, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 0.0, -1.0]] {
            let e = rig.with_baseline_direction(bad).unwrap_err().to_string();
            assert!(e.contains("baseline_direction"), "{e}");
        }
        assert!(rig.with_baseline_direction([0.0, 0.0, 3.0]).unwrap().is_vertical());
        assert!(parse_baseline_direction("0,0.05").is_err() && parse_baseline_direction("0,x,1").is_err());
        assert_eq!(parse_baseline_direction(" 0, 0, 2").unwrap(), VERTICAL);
        assert!(rig.with_baseline_direction([0.01, 0.0, 1.0]).unwrap().aligned().is_vertical());
    }
}
