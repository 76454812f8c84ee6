//! The dataset reader against a hand-made miniature of the real 3D60 download: a root folder with
//! `Matterport3D/` holding 16×8 samples and a Windows-written split file (`.\Matterport3D\…`, CRLF).

use std::path::{Path, PathBuf};

use image::Rgb;
use panocore::Error;
use panocore::dataset::{self, Dataset, INVALID_GRAY, Kind, View};
use panocore::geometry::VerticalRig;
use panocore::io;
use panocore::raster::{DepthMap, NormalMap, Plane, RgbImage};

const W: usize = 16;
const H: usize = 8;
/// Matterport-style scene hashes, as in 3D60's file names.
const SCENES: [&str; 2] = ["0b217f59904d4bdf85d35da2cab963471", "1pXnuDYAj8r"];

/// Pixels painted 3D60's invalid gray in the `Left_Down` colour image of every sample.
const GRAY_PIXELS: [(usize, usize); 3] = [(0, 0), (5, 3), (15, 7)];
/// Pixels whose `Left_Down` depth is `+∞` (one coincides with a gray pixel).
const INF_PIXELS: [(usize, usize); 3] = [(2, 0), (5, 3), (9, 6)];
/// A pixel with depth 0 (no return), also invalid.
const ZERO_PIXEL: (usize, usize) = (7, 1);

/// A colour image that tells the views and samples apart: red = view, green = sample, blue = position.
fn color(sample: usize, view: View, w: usize, h: usize) -> RgbImage {
    let mut img = RgbImage::from_fn(w as u32, h as u32, |x, y| {
        Rgb([10 + 80 * view as u8, 100 + sample as u8, (y * 16 + x) as u8])
    });
    if view == View::LeftDown {
        for (x, y) in GRAY_PIXELS {
            img.put_pixel(x as u32, y as u32, Rgb(INVALID_GRAY));
        }
    }
    if view == View::Up {
        // Gray in the top image must not affect the mask, which lives in the bottom camera's grid.
        img.put_pixel(3, 2, Rgb(INVALID_GRAY));
    }
    img
}

fn depth(sample: usize, view: View) -> DepthMap {
    let mut d = plane(|x, y| 1.0 + 0.25 * x as f32 + 0.5 * y as f32 + sample as f32 + 10.0 * view as usize as f32);
    if view == View::LeftDown {
        for (x, y) in INF_PIXELS {
            d.set(x, y, f32::INFINITY);
        }
        d.set(ZERO_PIXEL.0, ZERO_PIXEL.1, 0.0);
    }
    d
}

fn plane(f: impl Fn(usize, usize) -> f32) -> DepthMap {
    Plane::from_vec(W, H, (0..W * H).map(|i| f(i % W, i / W)).collect())
}

fn normals(view: View) -> NormalMap {
    Plane::filled(W, H, [0.0, view as usize as f32, 1.0])
}

struct Fixture {
    _tmp: tempfile::TempDir,
    root: PathBuf,
    split: PathBuf,
}

impl Fixture {
    fn path(&self, sample: usize, kind: Kind, view: View) -> PathBuf {
        self.root.join("Matterport3D").join(dataset::file_name(sample, SCENES[sample], kind, view))
    }
}

/// The miniature: `root/Matterport3D/` with two samples, the split in `root/splits/` (so the root
/// must be passed explicitly, as for the real download), Windows paths, CRLF, stray whitespace.
fn fixture() -> Fixture {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("3D60");
    std::fs::create_dir_all(root.join("Matterport3D")).unwrap();
    std::fs::create_dir_all(root.join("splits")).unwrap();
    let fx = Fixture { split: root.join("splits/m3d_test.txt"), root, _tmp: tmp };
    let mut split = String::from("\r\n");
    for (sample, scene) in SCENES.iter().enumerate() {
        for view in View::ALL {
            io::write_png(&fx.path(sample, Kind::Color, view), &color(sample, view, W, H)).unwrap();
            io::write_depth_exr(&fx.path(sample, Kind::Depth, view), &depth(sample, view)).unwrap();
            io::write_normal_exr(&fx.path(sample, Kind::Normal, view), &normals(view)).unwrap();
        }
        let line: Vec<String> = dataset::split_line(sample, scene)
            .split(' ')
            .map(|name| format!(r".\Matterport3D\{name}"))
            .collect();
        split += &line.join(" ");
        split += " \t\r\n";
    }
    std::fs::write(&fx.split, split).unwrap();
    fx
}

/// The mask computed from the fixture's definition, not from the files.
fn expected_mask() -> Vec<bool> {
    let mut mask = vec![true; W * H];
    for (x, y) in GRAY_PIXELS.iter().chain(&INF_PIXELS).chain([&ZERO_PIXEL]) {
        mask[y * W + x] = false;
    }
    mask
}

fn bits(d: &DepthMap) -> Vec<u32> {
    d.data().iter().map(|v| v.to_bits()).collect()
}

#[test]
fn reads_the_real_layout_with_windows_paths() {
    let fx = fixture();
    let ds = Dataset::open(&fx.split, Some(&fx.root)).unwrap();
    assert_eq!(ds.len(), 2);
    assert_eq!(ds.baseline_m(), VerticalRig::BASELINE_3D60_M);
    assert_eq!(ds.sample_files(1).path(Kind::Normal, View::Right), fx.path(1, Kind::Normal, View::Right));
    assert_eq!(ds.sample_files(1).line(), 3, "the leading blank line counts");
    for (i, s) in ds.iter().enumerate() {
        let s = s.unwrap();
        assert_eq!(s.index, i);
        assert_eq!(s.name, format!("{i}_{}", SCENES[i]));
        assert_eq!(s.top, color(i, View::Up, W, H), "top must be the Up image");
        assert_eq!(s.bottom, color(i, View::LeftDown, W, H), "bottom must be the Left_Down image");
        assert_eq!(bits(&s.depth_m), bits(&depth(i, View::LeftDown)), "depth must be Left_Down's");
        assert_eq!(s.valid.data(), expected_mask().as_slice());
        assert_eq!(s.valid.data().iter().filter(|v| **v).count(), W * H - 6);
        assert_eq!(s.size().height(), H);
    }
    // The other views and the normals.
    assert_eq!(ds.load_color(0, View::Right).unwrap(), color(0, View::Right, W, H));
    assert_eq!(bits(&ds.load_depth(1, View::Up).unwrap()), bits(&depth(1, View::Up)));
    assert_eq!(ds.load_normal(0, View::Up).unwrap(), normals(View::Up));
}

#[test]
fn unix_paths_default_root_and_rig_json() {
    let fx = fixture();
    // A `./`-prefixed LF split at the root itself: the default root is the split file's folder.
    let text = std::fs::read_to_string(&fx.split).unwrap().replace('\\', "/").replace("\r\n", "\n");
    let split = fx.root.join("test.txt");
    std::fs::write(&split, text).unwrap();
    std::fs::write(fx.root.join("rig.json"), "{ \"scene\": \"x\", \"baseline_m\" : 0.31 }\n").unwrap();
    let ds = Dataset::open(&split, None).unwrap();
    assert_eq!(ds.baseline_m(), 0.31);
    assert_eq!(ds.load(1).unwrap().top, color(1, View::Up, W, H));

    std::fs::write(fx.root.join("rig.json"), "{\"baseline_m\": -2}").unwrap();
    let err = Dataset::open(&split, None).unwrap_err().to_string();
    assert!(err.contains("rig.json") && err.contains("baseline_m") && err.contains("> 0"), "{err}");
}

fn assert_names(err: &Error, file: &Path) {
    let msg = err.to_string();
    assert!(msg.contains(&file.display().to_string()), "error should name {}: {msg}", file.display());
}

#[test]
fn a_missing_file_is_an_io_error_naming_it() {
    let fx = fixture();
    let gone = fx.path(1, Kind::Color, View::Up);
    std::fs::remove_file(&gone).unwrap();
    let ds = Dataset::open(&fx.split, Some(&fx.root)).unwrap();
    assert!(ds.load(0).is_ok(), "other samples stay readable");
    let err = ds.load(1).unwrap_err();
    assert!(matches!(err, Error::Io { .. }), "{err:?}");
    assert_names(&err, &gone);

    // Forgetting the root for the real layout: the error names where it looked.
    let ds = Dataset::open(&fx.split, None).unwrap();
    let err = ds.load(0).unwrap_err();
    assert_names(&err, &fx.root.join("splits/Matterport3D").join(dataset::file_name(0, SCENES[0], Kind::Color, View::LeftDown)));

    let err = Dataset::open(&fx.root.join("nope.txt"), None).unwrap_err();
    assert!(matches!(err, Error::Io { .. }));
    assert_names(&err, &fx.root.join("nope.txt"));
    let err = ds.load(2).unwrap_err().to_string();
    assert!(err.contains("sample 2") && err.contains("2 samples"), "{err}");
}

#[test]
fn a_truncated_exr_is_a_decode_error_naming_it() {
    let fx = fixture();
    let exr = fx.path(0, Kind::Depth, View::LeftDown);
    let bytes = std::fs::read(&exr).unwrap();
    std::fs::write(&exr, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let ds = Dataset::open(&fx.split, Some(&fx.root)).unwrap();
    let err = ds.load(0).unwrap_err();
    assert!(matches!(err, Error::Decode { .. }), "{err:?}");
    assert_names(&err, &exr);
}

#[test]
fn wrong_sizes_are_errors_naming_the_file_and_size() {
    let fx = fixture();
    let up = fx.path(0, Kind::Color, View::Up);
    io::write_png(&up, &color(0, View::Up, 18, 9)).unwrap();
    let ld = fx.path(1, Kind::Color, View::LeftDown);
    io::write_png(&ld, &color(1, View::LeftDown, 16, 16)).unwrap();
    let ds = Dataset::open(&fx.split, Some(&fx.root)).unwrap();

    let err = ds.load(0).unwrap_err();
    assert_names(&err, &up);
    assert!(err.to_string().contains("18×9") && err.to_string().contains("16×8"), "{err}");

    let err = ds.load(1).unwrap_err();
    assert_names(&err, &ld);
    assert!(err.to_string().contains("16×16") && err.to_string().contains("width = 2 × height"), "{err}");

    // A depth map of another size.
    let d = fx.path(1, Kind::Depth, View::LeftDown);
    io::write_png(&ld, &color(1, View::LeftDown, W, H)).unwrap();
    io::write_depth_exr(&d, &Plane::filled(8, 4, 1.0)).unwrap();
    let err = ds.load(1).unwrap_err();
    assert_names(&err, &d);
    assert!(err.to_string().contains("8×4"), "{err}");

    // The pixel limit applies to every image.
    let err = Dataset::open(&fx.split, Some(&fx.root)).unwrap().with_max_pixels(100).load(1).unwrap_err();
    assert!(err.to_string().contains("limit of 100"), "{err}");
}

#[test]
fn a_short_split_line_is_a_format_error_naming_file_and_line() {
    let fx = fixture();
    let mut text = std::fs::read_to_string(&fx.split).unwrap();
    let line = dataset::split_line(7, "x");
    text += &line[..line.rfind(' ').unwrap()]; // 8 columns on line 4
    text += "\r\n";
    std::fs::write(&fx.split, text).unwrap();
    let err = Dataset::open(&fx.split, Some(&fx.root)).unwrap_err();
    assert!(matches!(err, Error::Format { line: 4, .. }), "{err:?}");
    let msg = err.to_string();
    assert!(msg.starts_with(&format!("{}:4:", fx.split.display())) && msg.contains("found 8"), "{msg}");

    std::fs::write(&fx.split, "\r\n  \r\n").unwrap();
    let err = Dataset::open(&fx.split, Some(&fx.root)).unwrap_err().to_string();
    assert!(err.contains("no samples"), "{err}");
}
