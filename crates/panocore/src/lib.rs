//! # panocore — the pure computation behind panodepth
//!
//! Nothing here links gRPC, ONNX Runtime or a training framework: the service (`panodepth`, the
//! root package) and the offline training crate both build on these modules.
//!
//! | module | what it holds |
//! |---|---|
//! | [`geometry`] | equirectangular pixel ↔ ray, vertical-stereo triangulation (law of sines), back-projection |
//! | [`raster`] | the image/plane types every module passes around |
//! | [`pair`] | the stereo pair checked once: same size, an equirectangular grid |
//! | [`io`] | PNG and EXR reading/writing with errors that name the file |
//! | [`jpeg`] | whether a JPEG's scan data holds every block its header declares (truncated or lying files) |
//! | [`synth`] | deterministic ray-cast stereo rooms with exact depth (3D60-style trinocular rig) |
//! | [`dataset`] | the 3D60 layout: file names, split files, a reader of (top, bottom, depth, mask) samples |
//! | [`metrics`] | the paper's seven depth metrics, per image and aggregated |
//! | [`sgm`] | semi-global matching for vertical 360° stereo, with confidence |
//! | [`fusion`] | SGM and the network combined: the anchored solve (default) and the paper's median scaling |
//! | [`rig`] | the checked rig (baseline, nearest depth, top camera's rotation) and `rig.json` |
//! | [`rectify`] | the top panorama resampled into the bottom camera's orientation |
//! | [`calibrate`] | the top camera's rotation estimated from image pairs |
//! | [`stats`] | the median, percentiles and process CPU time that metrics, fusion and the benchmarks share |

pub mod calibrate;
pub mod dataset;
pub mod error;
pub mod fusion;
pub mod geometry;
pub mod io;
pub mod jpeg;
pub mod metrics;
pub mod pair;
pub mod raster;
pub mod rectify;
pub mod rig;
pub mod sgm;
pub mod stats;
pub mod synth;

pub use error::{Error, Result};
