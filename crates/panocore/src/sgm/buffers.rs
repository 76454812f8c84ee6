//! Growable buffers with a chosen alignment or page offset, for the sweeps and the workspace.
//! A leaf: it imports no other stage.

/// 64 bytes aligned to 64 (one cache line, one `zmm`).
#[derive(Clone, Copy, Default)]
#[repr(C, align(64))]
pub(crate) struct Line(pub [u64; 8]);

/// A growable buffer of `T` (`u8`, `u16`, `u32` or `u64`) whose start is 64-byte aligned, so that
/// vector loads of whole chunks never split a cache line.
#[derive(Default)]
pub(crate) struct Aligned<T> {
    lines: Vec<Line>,
    len: usize,
    _t: std::marker::PhantomData<T>,
}

/// One page, page-aligned.
#[derive(Clone, Copy)]
#[repr(C, align(4096))]
struct Page([u8; PAGE]);

const PAGE: usize = 4096;

/// A growable buffer of `T` whose start is `line` cache lines past a page boundary, whatever
/// the allocator.
///
/// Loops that walk several buffers at the same index (the sweeps' path rows and costs) give each
/// its own offset ([`line_offsets`]). At equal offsets within a page — which jemalloc, the
/// service's allocator, gives two large buffers by chance (it starts each at a random multiple of
/// 64 bytes within its page, drawn anew per allocation, so which buffers collide changes from
/// process to process) — a load from one buffer and an older store to another match in the
/// address bits the CPU compares first for store-to-load forwarding (4K aliasing), and the load
/// waits for the store: one pixel's path steps then wait for the previous pixel's stores.
#[derive(Default)]
pub(crate) struct Placed<T> {
    pages: Vec<Page>,
    line: usize,
    len: usize,
    _t: std::marker::PhantomData<T>,
}

impl<T: Plain> Placed<T> {
    /// Makes the buffer `n` elements long, starting `line` (< 64) lines into its first page
    /// (reusing the allocation), with every element `value`.
    pub fn fit_fill(&mut self, line: usize, n: usize, value: T) {
        self.fit(line, n);
        self.as_mut_slice().fill(value);
    }

    /// As [`Placed::fit_fill`], leaving the contents as they are (zero where newly allocated;
    /// shifted where the offset changed).
    pub fn fit(&mut self, line: usize, n: usize) {
        assert!(line < PAGE / 64);
        let pages = (line * 64 + n * size_of::<T>()).div_ceil(PAGE);
        if self.pages.len() < pages {
            self.pages.resize(pages, Page([0; PAGE]));
        }
        self.line = line;
        self.len = n;
    }

    pub fn as_slice(&self) -> &[T] {
        if self.len == 0 {
            return &[];
        }
        // SAFETY: `fit` made `pages` hold `line · 64 + len · size_of::<T>()` initialised
        // bytes; the start is 64-byte aligned (≥ align_of::<T>()); `T` is valid for any bits.
        unsafe { std::slice::from_raw_parts(self.pages.as_ptr().cast::<u8>().add(self.line * 64).cast::<T>(), self.len) }
    }

    pub fn as_mut_slice(&mut self) -> &mut [T] {
        if self.len == 0 {
            return &mut [];
        }
        // SAFETY: as in `as_slice`, with unique access through `&mut self`.
        unsafe { std::slice::from_raw_parts_mut(self.pages.as_mut_ptr().cast::<u8>().add(self.line * 64).cast::<T>(), self.len) }
    }
}

impl<T: Plain> std::ops::Deref for Placed<T> {
    type Target = [T];
    fn deref(&self) -> &[T] {
        self.as_slice()
    }
}

impl<T: Plain> std::ops::DerefMut for Placed<T> {
    fn deref_mut(&mut self) -> &mut [T] {
        self.as_mut_slice()
    }
}

/// Element types an [`Aligned`] or a [`Placed`] may hold: plain integers, valid for every bit pattern.
pub(crate) trait Plain: Copy {}
impl Plain for u8 {}
impl Plain for u16 {}
impl Plain for u32 {}
impl Plain for u64 {}

impl<T: Plain> Aligned<T> {
    /// Makes the buffer `n` elements long (reusing the allocation) with every element `value`.
    pub fn fit_fill(&mut self, n: usize, value: T) {
        let bytes = n * size_of::<T>();
        let lines = bytes.div_ceil(64);
        if self.lines.len() < lines {
            self.lines.resize(lines, Line::default());
        }
        self.len = n;
        self.as_mut_slice().fill(value);
    }

    /// Makes the buffer at least `n` elements long, keeping the contents of what existed.
    pub fn grow(&mut self, n: usize) {
        let lines = (n * size_of::<T>()).div_ceil(64);
        if self.lines.len() < lines {
            self.lines.resize(lines, Line::default());
        }
        self.len = self.len.max(n);
    }

    pub fn as_slice(&self) -> &[T] {
        // SAFETY: `lines` holds at least `len · size_of::<T>()` initialised bytes, aligned to 64
        // (≥ align_of::<T>()), and `T` is a plain integer valid for any bit pattern.
        unsafe { std::slice::from_raw_parts(self.lines.as_ptr().cast::<T>(), self.len) }
    }

    pub fn as_mut_slice(&mut self) -> &mut [T] {
        // SAFETY: as in `as_slice`, with unique access through `&mut self`.
        unsafe { std::slice::from_raw_parts_mut(self.lines.as_mut_ptr().cast::<T>(), self.len) }
    }
}

/// The [`Placed`] line offsets (cache lines past a page boundary) of the buffers the sweeps walk at
/// the same pixel index, 5 lines (320 bytes) apart so that the neighbouring pixels' lanes
/// (±`dp` lanes, 64 bytes at D = 64) do not meet either.
pub(crate) mod line_offsets {
    /// The vertical path and the two diagonals, previous and current row: 6 offsets from here.
    pub const PATHS: usize = 0;
    /// The row's matching costs.
    pub const COST_ROW: usize = 30;
    /// The stored costs of both halves (`Workspace::costs`).
    pub const COSTS: usize = 35;
    /// The small per-pixel buffers: the horizontal chain, the sum, the penalty tables (a line or
    /// two each at D = 64; their own pages).
    pub const HPREV: usize = 40;
    pub const HCUR: usize = 42;
    pub const SUM: usize = 44;
    pub const P1L: usize = 46;
    pub const P1R: usize = 48;
    pub const PAD: usize = 50;
    /// The top winners in progress.
    pub const RING: usize = 52;
    /// The row's horizontal path.
    pub const HROW: usize = 57;
}

#[cfg(test)]
mod tests {
    use super::{PAGE, Placed};

    /// The start lands `line` lines past a page boundary, the contents are what was filled,
    /// and refitting (larger, other line, without a fill) keeps both rules.
    #[test]
    fn placed_starts_at_its_line() {
        let mut b = Placed::<u16>::default();
        assert!(b.is_empty());
        for (line, n) in [(0, 10), (5, 3000), (63, 1), (30, 70_000), (2, 5)] {
            b.fit_fill(line, n, 7);
            assert_eq!(b.len(), n);
            assert_eq!(b.as_ptr() as usize % PAGE, line * 64, "line {line}");
            assert!(b.iter().all(|&v| v == 7));
            b[n - 1] = 9;
            b.fit(line, n);
            assert_eq!(b[n - 1], 9, "fit keeps the contents");
        }
    }
}
