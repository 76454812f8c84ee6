//! The sweeps of [`super`] written with AVX-512 intrinsics (F + BW + VPOPCNTDQ), for
//! `dp = 32·N` lanes per pixel with `N ≤ 8` (D ≤ 256). Same schedule, same arithmetic, same
//! results bit for bit; only the way each row is computed differs.
//!
//! | module | holds |
//! |---|---|
//! | [`columns`] | the top census's column-major layout the kernels read |
//! | [`vector`] | what both lane types share: a sweep's constants, loads and stores, the per-pixel finish |
//! | [`schedule`] | the row schedule, written once over the lane arithmetic ([`schedule::Lanes`]) |
//! | [`u16_paths`] | the `u16` path lanes (any P2) |
//! | [`u8_paths`] | the `u8` path lanes (half the arithmetic where every path cost fits a byte) |
//!
//! Each imports only the modules above it in this table (and the leaves `kernel`, `buffers`).
//! What the kernels do:
//!
//! * **costs in registers**: the top census is stored column-major with a padded stride
//!   ([`columns()`]), so the candidates of one pixel are contiguous: per chunk of 32, four
//!   8-descriptor loads, XOR with the bottom descriptor, `vpopcntq`, and two `vpermt2w` + a blend
//!   give the 32 `u16` costs in natural order;
//! * **one pixel = `N` `zmm`** per path: the vertical and diagonal paths read the previous row with
//!   unaligned loads at lane offsets −1/0/+1; the horizontal path keeps its state in registers and
//!   shifts it by one lane with `vpermt2w`; `min L` of a path is a `vpminuw` tree plus
//!   `vphminposuw`;
//! * **horizontal paths software-pipelined**: while row `y` is aggregated, the horizontal chain of
//!   the next row (and its costs) is computed in the same loop, so that the chain's latency hides
//!   behind independent work. With the default full warm-up lap (K = W), that pipelined pass is the
//!   warm-up lap; the recorded lap then only runs until its state equals the warm-up lap's at the
//!   same column (from there on the two laps are identical, the step being a function of the
//!   state and the column), typically a few dozen columns instead of W;
//! * **the volume around the caches**: phase 1 writes its 4-path sums with non-temporal stores
//!   (read back only in phase 2, long after), so they neither evict the rows' working set from L2
//!   nor cost a read-for-ownership per line; phase 2 prefetches them a few pixels ahead;
//! * **winner-take-all and the top winners in registers**: the best cost is a `vpminuw` tree, its
//!   first lane a compare mask + `tzcnt`; the top image's running winner of each column is a
//!   vector of `D` (cost, bottom row) pairs shifted by one lane per row (the candidate `d` of
//!   bottom row `y` belongs to top row `y + d`), updated with one compare and two selects.

pub(crate) mod columns;
pub(crate) mod schedule;
pub(crate) mod u16_paths;
pub(crate) mod u8_paths;
pub(crate) mod vector;

pub(crate) use columns::{column_stride, columns};
