//! The 3D60 layout: file names, split files, and a reader that yields (top, bottom, depth, mask)
//! samples from either the real 3D60 download or `panodepth synth` output.
//!
//! # Split files
//! One sample per line, nine whitespace-separated paths in the order colour `Left_Down Right Up`,
//! depth `Left_Down Right Up`, normal `Left_Down Right Up`. The real 3D60 splits were written on
//! Windows and use paths like `.\Matterport3D\0_xxx_color_0_Left_Down_0.0.png`; `panodepth synth`
//! writes `./0_synth_color_0_Left_Down_0.0.png`. Both are read unchanged: `\` becomes `/`, a leading
//! `./` is dropped, and the path is taken relative to the data set root (by default the split
//! file's own folder; for the real 3D60 download, the folder that holds `Matterport3D/`,
//! `Stanford2D3D/`, `SunCG/`). Blank lines, `#` comment lines, CRLF line endings and trailing
//! whitespace are tolerated. A file name that follows 3D60's naming but sits in the wrong column
//! (a depth map where the `Up` colour image belongs) is an error rather than a silent mix-up.
//!
//! # Samples
//! [`Dataset::load`] gives the stereo pair the project works on: `top` = the `Up` colour image,
//! `bottom` = the `Left_Down` colour image (the reference camera), the `Left_Down` depth in metres,
//! and a validity mask: finite depth > 0 **and** a `Left_Down` colour pixel that is not 3D60's
//! invalid-region gray [`INVALID_GRAY`] (3D60 paints pixels where the scanned mesh has holes with
//! exactly (64, 64, 64)).
//!
//! # Baseline
//! 3D60's vertical baseline is [`VerticalRig::BASELINE_3D60_M`] (0.26 m). `panodepth synth` writes
//! `rig.json` ([`RigFile`]) next to `split.txt`; if that file exists in the split file's folder (or
//! the root), its rig is used (`"baseline_m"`, `"top_rotation_deg"`, `"baseline_direction"`),
//! otherwise 0.26 m and an aligned, vertical rig.

use std::path::{Path, PathBuf};

use crate::geometry::{Equirect, VerticalRig};
use crate::io;
use crate::raster::{DepthMap, NormalMap, Plane, RgbImage};
use crate::rig::{Rig, RigFile, Rotation};
use crate::{Error, Result};

/// The three views of a 3D60 sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum View {
    /// The centre (reference, bottom) camera.
    LeftDown,
    /// The horizontal partner, `B` to the right of `LeftDown`.
    Right,
    /// The vertical partner, `B` above `LeftDown`.
    Up,
}

impl View {
    pub const ALL: [View; 3] = [View::LeftDown, View::Right, View::Up];
    pub fn name(self) -> &'static str {
        match self {
            View::LeftDown => "Left_Down",
            View::Right => "Right",
            View::Up => "Up",
        }
    }
}

/// The three kinds of file per view.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Kind {
    Color,
    Depth,
    Normal,
}

impl Kind {
    pub const ALL: [Kind; 3] = [Kind::Color, Kind::Depth, Kind::Normal];
    pub fn name(self) -> &'static str {
        match self {
            Kind::Color => "color",
            Kind::Depth => "depth",
            Kind::Normal => "normal",
        }
    }
    pub fn extension(self) -> &'static str {
        match self {
            Kind::Color => "png",
            Kind::Depth | Kind::Normal => "exr",
        }
    }
}

/// 3D60's file name: `{idx}_{scene}_{color|depth|normal}_0_{Left_Down|Right|Up}_0.0.{png|exr}`.
pub fn file_name(idx: usize, scene: &str, kind: Kind, view: View) -> String {
    format!("{idx}_{scene}_{}_0_{}_0.0.{}", kind.name(), view.name(), kind.extension())
}

/// One split-file line: 9 space-separated paths, colour LD R Up, depth LD R Up, normal LD R Up.
pub fn split_line(idx: usize, scene: &str) -> String {
    Kind::ALL
        .iter()
        .flat_map(|&k| View::ALL.iter().map(move |&v| file_name(idx, scene, k, v)))
        .collect::<Vec<_>>()
        .join(" ")
}

/// The colour 3D60 paints where its meshes have holes; such pixels are masked out.
pub const INVALID_GRAY: [u8; 3] = [64, 64, 64];

/// The split file [`Dataset::open_dir`] reads.
pub const SPLIT_FILE_NAME: &str = "split.txt";

/// The rig description `panodepth synth` writes next to the split file.
pub const RIG_FILE_NAME: &str = RigFile::FILE_NAME;

/// The `_{kind}_0_{view}_0.0.{ext}` ending of a 3D60 file name.
fn name_suffix(kind: Kind, view: View) -> String {
    format!("_{}_0_{}_0.0.{}", kind.name(), view.name(), kind.extension())
}

/// The nine files of one sample, resolved against the data set root.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SampleFiles {
    /// Indexed `[kind][view]` in the order of [`Kind::ALL`] and [`View::ALL`].
    paths: [[PathBuf; 3]; 3],
    /// 1-based line of the split file this sample came from.
    line: usize,
}

impl SampleFiles {
    pub fn path(&self, kind: Kind, view: View) -> &Path {
        &self.paths[kind as usize][view as usize]
    }

    /// The split-file line (1-based) this sample was read from.
    pub fn line(&self) -> usize {
        self.line
    }

    /// A short name: the `Left_Down` colour file name without its 3D60 suffix
    /// (`0_synth`, `12_9f9b3b0f1b0b4fd7a3fa8d6e3c1b4a1e`), else the file stem.
    pub fn name(&self) -> String {
        let path = self.path(Kind::Color, View::LeftDown);
        let file = path.file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or_default();
        match file.strip_suffix(&name_suffix(Kind::Color, View::LeftDown)) {
            Some(stem) => stem.to_owned(),
            None => path.file_stem().map(|f| f.to_string_lossy().into_owned()).unwrap_or(file),
        }
    }
}

/// One stereo sample in the bottom (reference, `Left_Down`) camera's grid.
#[derive(Clone, Debug, PartialEq)]
pub struct StereoSample {
    /// Position in the split file (0-based).
    pub index: usize,
    /// See [`SampleFiles::name`].
    pub name: String,
    /// The `Up` colour image (top camera).
    pub top: RgbImage,
    /// The `Left_Down` colour image (bottom, reference camera).
    pub bottom: RgbImage,
    /// `Left_Down` radial depth, metres.
    pub depth_m: DepthMap,
    /// Finite depth > 0 and a bottom pixel that is not [`INVALID_GRAY`].
    pub valid: Plane<bool>,
}

impl StereoSample {
    pub fn size(&self) -> Equirect {
        Equirect::new(self.depth_m.width(), self.depth_m.height()).expect("checked when loaded")
    }
}

/// A split file resolved against a root folder, plus the rig's baseline.
#[derive(Clone, Debug)]
pub struct Dataset {
    split_file: PathBuf,
    root: PathBuf,
    samples: Vec<SampleFiles>,
    /// At [`Rig::DEFAULT_MIN_DEPTH_M`]; see [`Dataset::rig_at`].
    rig: Rig,
    max_pixels: usize,
}

impl Dataset {
    /// Reads a split file; paths in it are relative to `root` (default: the split file's folder).
    ///
    /// # Errors
    /// [`Error::Io`] if the split file (or an existing `rig.json`) cannot be read;
    /// [`Error::Format`] naming the split file and line for a line without exactly 9 paths or with
    /// a 3D60 file name in the wrong column; [`Error::Decode`] for a split file without samples or
    /// a `rig.json` without a usable `baseline_m`.
    pub fn open(split_file: &Path, root: Option<&Path>) -> Result<Self> {
        let text = std::fs::read_to_string(split_file).map_err(|e| Error::io(split_file, e))?;
        let split_dir = split_file.parent().map(Path::to_path_buf).unwrap_or_default();
        let root = root.map(Path::to_path_buf).unwrap_or_else(|| split_dir.clone());
        let samples = parse_split(&text, split_file, &root)?;
        if samples.is_empty() {
            return Err(Error::decode(split_file, "the split file lists no samples"));
        }
        let mut rig = Rig::new(VerticalRig::BASELINE_3D60_M, Rig::DEFAULT_MIN_DEPTH_M)?;
        for dir in [&split_dir, &root] {
            let file = dir.join(RIG_FILE_NAME);
            if file.is_file() {
                rig = read_rig(&file)?;
                break;
            }
        }
        Ok(Self { split_file: split_file.to_path_buf(), root, samples, rig, max_pixels: io::DEFAULT_MAX_PIXELS })
    }

    /// Opens a `panodepth synth` output folder: `{dir}/split.txt`, paths relative to `dir`.
    ///
    /// # Errors
    /// As [`Dataset::open`].
    pub fn open_dir(dir: &Path) -> Result<Self> {
        Self::open(&dir.join(SPLIT_FILE_NAME), None)
    }

    /// Bounds the pixels of every image read (default [`io::DEFAULT_MAX_PIXELS`]).
    pub fn with_max_pixels(mut self, max_pixels: usize) -> Self {
        self.max_pixels = max_pixels;
        self
    }

    pub fn len(&self) -> usize {
        self.samples.len()
    }
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }
    pub fn split_file(&self) -> &Path {
        &self.split_file
    }
    pub fn root(&self) -> &Path {
        &self.root
    }
    /// The vertical (`Left_Down`–`Up`) baseline in metres: `rig.json`'s, else 3D60's 0.26 m.
    pub fn baseline_m(&self) -> f64 {
        self.rig.baseline_m()
    }
    pub fn rig(&self) -> VerticalRig {
        VerticalRig::new(self.rig.baseline_m())
    }
    /// The top camera's rotation: `rig.json`'s `top_rotation_deg`, else the identity.
    pub fn top_rotation(&self) -> Rotation {
        self.rig.top_rotation()
    }
    /// The rig that took the samples (`rig.json`'s, else 3D60's), resolving `min_depth_m`.
    ///
    /// # Errors
    /// As [`Rig::new`] for `min_depth_m`.
    pub fn rig_at(&self, min_depth_m: f64) -> Result<Rig> {
        Rig::new(self.rig.baseline_m(), min_depth_m).and_then(|r| r.with_top_rotation(self.rig.top_rotation()).with_baseline_direction(self.rig.baseline_direction()))
    }

    /// Splits into the first `mid` samples and the rest (e.g. a held-out validation tail).
    /// `mid` is clamped to `len()`.
    pub fn split_at(&self, mid: usize) -> (Dataset, Dataset) {
        let mid = mid.min(self.samples.len());
        let mut head = self.clone();
        let tail_samples = head.samples.split_off(mid);
        let tail = Dataset { samples: tail_samples, ..self.clone() };
        (head, tail)
    }

    /// The files of sample `i`.
    ///
    /// # Panics
    /// If `i >= len()`.
    pub fn sample_files(&self, i: usize) -> &SampleFiles {
        &self.samples[i]
    }

    fn files(&self, i: usize) -> Result<&SampleFiles> {
        self.samples.get(i).ok_or_else(|| {
            Error::invalid(format!("sample {i} does not exist: {} lists {} samples", self.split_file.display(), self.len()))
        })
    }

    /// The colour image of one view.
    ///
    /// # Errors
    /// [`Error::InvalidInput`] for an index out of range; the errors of [`io::read_rgb`].
    pub fn load_color(&self, i: usize, view: View) -> Result<RgbImage> {
        io::read_rgb(self.files(i)?.path(Kind::Color, view), self.max_pixels)
    }

    /// The depth map (metres) of one view.
    ///
    /// # Errors
    /// [`Error::InvalidInput`] for an index out of range; the errors of [`io::read_depth_exr`].
    pub fn load_depth(&self, i: usize, view: View) -> Result<DepthMap> {
        io::read_depth_exr_limited(self.files(i)?.path(Kind::Depth, view), self.max_pixels)
    }

    /// The normal map of one view.
    ///
    /// # Errors
    /// [`Error::InvalidInput`] for an index out of range; the errors of [`io::read_normal_exr`].
    pub fn load_normal(&self, i: usize, view: View) -> Result<NormalMap> {
        io::read_normal_exr(self.files(i)?.path(Kind::Normal, view))
    }

    /// Loads sample `i` as a stereo pair with depth and validity mask (see the module docs).
    ///
    /// # Errors
    /// [`Error::InvalidInput`] for an index out of range; [`Error::Io`] / [`Error::Decode`] naming
    /// the file that is missing or unreadable; [`Error::Decode`] naming the file whose size is not
    /// equirectangular or differs from the `Left_Down` colour image's.
    pub fn load(&self, i: usize) -> Result<StereoSample> {
        let files = self.files(i)?;
        let bottom = self.load_color(i, View::LeftDown)?;
        let bottom_path = files.path(Kind::Color, View::LeftDown);
        let (w, h) = (bottom.width() as usize, bottom.height() as usize);
        Equirect::new(w, h).map_err(|e| Error::decode(bottom_path, e))?;
        let same_size = |path: &Path, size: (usize, usize)| -> Result<()> {
            if size == (w, h) {
                return Ok(());
            }
            Err(Error::decode(
                path,
                format!("is {}×{}, but the Left_Down colour image {} is {w}×{h}", size.0, size.1, bottom_path.display()),
            ))
        };
        let top = self.load_color(i, View::Up)?;
        same_size(files.path(Kind::Color, View::Up), (top.width() as usize, top.height() as usize))?;
        let depth_m = self.load_depth(i, View::LeftDown)?;
        same_size(files.path(Kind::Depth, View::LeftDown), (depth_m.width(), depth_m.height()))?;
        let valid = validity_mask(&bottom, &depth_m);
        Ok(StereoSample { index: i, name: files.name(), top, bottom, depth_m, valid })
    }

    /// All samples in split order, each loaded on demand.
    pub fn iter(&self) -> impl Iterator<Item = Result<StereoSample>> + '_ {
        (0..self.len()).map(|i| self.load(i))
    }
}

/// `true` where the depth is finite and positive and the colour pixel is not [`INVALID_GRAY`].
/// `color` and `depth_m` must have the same size.
pub fn validity_mask(color: &RgbImage, depth_m: &DepthMap) -> Plane<bool> {
    let (w, h) = (depth_m.width(), depth_m.height());
    assert_eq!((color.width() as usize, color.height() as usize), (w, h), "colour and depth sizes differ");
    let data = color.pixels().zip(depth_m.data()).map(|(c, &d)| d.is_finite() && d > 0.0 && c.0 != INVALID_GRAY).collect();
    Plane::from_vec(w, h, data)
}

/// A split-file path as written (Windows or Unix separators, optional leading `./`), under `root`.
fn resolve(root: &Path, written: &str) -> PathBuf {
    let mut p = written.replace('\\', "/");
    while let Some(rest) = p.strip_prefix("./") {
        p = rest.trim_start_matches('/').to_owned();
    }
    root.join(p)
}

fn parse_split(text: &str, split_file: &Path, root: &Path) -> Result<Vec<SampleFiles>> {
    let mut samples = Vec::new();
    for (n, raw) in text.lines().enumerate() {
        let line = n + 1;
        let content = raw.trim();
        if content.is_empty() || content.starts_with('#') {
            continue;
        }
        let columns: Vec<&str> = content.split_whitespace().collect();
        if columns.len() != 9 {
            return Err(Error::Format {
                path: split_file.to_path_buf(),
                line,
                message: format!(
                    "expected 9 paths (colour, depth, normal × Left_Down Right Up), found {}",
                    columns.len()
                ),
            });
        }
        let mut paths: [[PathBuf; 3]; 3] = Default::default();
        for (k, kind) in Kind::ALL.into_iter().enumerate() {
            for (v, view) in View::ALL.into_iter().enumerate() {
                let written = columns[k * 3 + v];
                check_column(written, kind, view).map_err(|message| Error::Format {
                    path: split_file.to_path_buf(),
                    line,
                    message: format!("column {}: {message}", k * 3 + v + 1),
                })?;
                paths[k][v] = resolve(root, written);
            }
        }
        samples.push(SampleFiles { paths, line });
    }
    Ok(samples)
}

/// A column whose file name follows 3D60's naming must name the kind and view its position says;
/// names that follow no 3D60 pattern are taken by position.
fn check_column(written: &str, kind: Kind, view: View) -> std::result::Result<(), String> {
    if written.ends_with(&name_suffix(kind, view)) {
        return Ok(());
    }
    for other_kind in Kind::ALL {
        for other_view in View::ALL {
            if written.ends_with(&name_suffix(other_kind, other_view)) {
                return Err(format!(
                    "{written} is the {} {} file, but this column holds the {} {} file",
                    other_view.name(),
                    other_kind.name(),
                    view.name(),
                    kind.name()
                ));
            }
        }
    }
    Ok(())
}

/// The rig of a `rig.json` ([`RigFile`]): a positive baseline, a rotation and a baseline direction
/// within bounds. Other keys are ignored, so any tool can write the file.
fn read_rig(path: &Path) -> Result<Rig> {
    RigFile::read(path)?.rig(Rig::DEFAULT_MIN_DEPTH_M).map_err(|e| Error::decode(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_lines_follow_3d60_naming() {
        let line = split_line(3, "abc");
        let cols: Vec<&str> = line.split(' ').collect();
        assert_eq!(cols.len(), 9);
        assert_eq!(cols[2], "3_abc_color_0_Up_0.0.png");
        assert_eq!(cols[3], "3_abc_depth_0_Left_Down_0.0.exr");
        assert_eq!(cols[7], "3_abc_normal_0_Right_0.0.exr");
    }

    #[test]
    fn windows_and_dot_paths_resolve_under_the_root() {
        let root = Path::new("/data/3d60");
        assert_eq!(resolve(root, r".\Matterport3D\0_x_color_0_Up_0.0.png"), root.join("Matterport3D/0_x_color_0_Up_0.0.png"));
        assert_eq!(resolve(root, "./a/b.png"), root.join("a/b.png"));
        assert_eq!(resolve(root, "a/b.png"), root.join("a/b.png"));
        assert_eq!(resolve(root, "/abs/b.png"), PathBuf::from("/abs/b.png"));
    }

    #[test]
    fn split_parsing_counts_lines_and_checks_columns() {
        let split = Path::new("/s/split.txt");
        let good = split_line(0, "a");
        let text = format!("\r\n# comment\r\n{good}  \r\n\r\n{}\r\n", split_line(1, "a"));
        let samples = parse_split(&text, split, Path::new("/r")).unwrap();
        assert_eq!(samples.len(), 2);
        assert_eq!(samples[0].line(), 3);
        assert_eq!(samples[1].line(), 5);
        assert_eq!(samples[1].path(Kind::Depth, View::Up), Path::new("/r/1_a_depth_0_Up_0.0.exr"));
        assert_eq!(samples[1].name(), "1_a");

        let short = format!("{good}\n{}\n", split_line(1, "a").rsplit_once(' ').unwrap().0);
        let err = parse_split(&short, split, Path::new("/r")).unwrap_err();
        assert!(matches!(err, Error::Format { line: 2, .. }), "{err:?}");
        assert!(err.to_string().starts_with("/s/split.txt:2: expected 9 paths"), "{err}");

        let swapped = good.replacen("0_a_color_0_Up_0.0.png", "0_a_depth_0_Up_0.0.exr", 1);
        let err = parse_split(&swapped, split, Path::new("/r")).unwrap_err().to_string();
        assert!(err.contains(":1: column 3:") && err.contains("Up depth"), "{err}");

        // Names outside the 3D60 pattern are taken by position.
        let plain = (1..=9).map(|i| format!("f{i}.bin")).collect::<Vec<_>>().join("\t");
        let samples = parse_split(&plain, split, Path::new("/r")).unwrap();
        assert_eq!(samples[0].path(Kind::Color, View::Up), Path::new("/r/f3.bin"));
        assert_eq!(samples[0].name(), "f1");
    }

    #[test]
    fn rig_is_read_from_any_object_with_its_keys() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(RIG_FILE_NAME);
        let read = |text: &str| {
            std::fs::write(&path, text).unwrap();
            read_rig(&path).map_err(|e| e.to_string())
        };
        assert_eq!(read("{\"baseline_m\": 0.3}"), Ok(Rig::new(0.3, Rig::DEFAULT_MIN_DEPTH_M).unwrap()));
        let rig = read("{\"format\":1,\"baseline_m\":0.30000000000000004,\"top_rotation_deg\":[1.5,0,-2],\"baseline_direction\":[0,0.1,1],\"seed\":2}\n").unwrap();
        assert_eq!((rig.baseline_m(), rig.top_rotation().degrees()), (0.1 + 0.2, [1.5, 0.0, -2.0]));
        assert!((rig.baseline_direction()[1] - 0.1 / 1.01f64.sqrt()).abs() < 1e-12);
        assert!(read("{\"baseline_m\": 0.2, \"baseline_direction\": [1, 0, 0]}").unwrap_err().contains("baseline_direction"));
        assert!(read("{\"base\": 1}").unwrap_err().contains("baseline_m"));
        assert!(read("{\"baseline_m\": \"x\"}").unwrap_err().contains("baseline_m"));
        assert!(read("{\"baseline_m\": -1}").unwrap_err().contains("baseline_m"));
        assert!(read("{\"baseline_m\": 0.2, \"top_rotation_deg\": [0, 90, 0]}").unwrap_err().contains("pitch"));
        assert!(read("0.26").is_err());
    }

    #[test]
    fn mask_drops_gray_and_non_finite_depth() {
        let mut color = RgbImage::from_pixel(4, 2, image::Rgb([10, 20, 30]));
        color.put_pixel(1, 0, image::Rgb(INVALID_GRAY));
        color.put_pixel(2, 0, image::Rgb([64, 64, 65]));
        let depth = Plane::from_vec(4, 2, vec![1.0, 1.0, 1.0, f32::INFINITY, f32::NAN, 0.0, -1.0, 2.5]);
        let mask = validity_mask(&color, &depth);
        assert_eq!(mask.data(), &[true, false, true, false, false, false, false, true]);
    }
}
