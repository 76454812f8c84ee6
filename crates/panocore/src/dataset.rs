//! The 3D60 layout: file names, split files, and a reader that yields (top, bottom, depth, mask)
//! samples from either the real 3D60 download or `panodepth synth` output.
//!
//! (Naming API fixed; the reader is being written.)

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
