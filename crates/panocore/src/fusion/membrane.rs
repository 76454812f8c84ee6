//! A weighted membrane on the equirectangular grid, solved by multigrid-preconditioned conjugate
//! gradients.
//!
//! The problem: find `x` minimising
//!
//! ```text
//! E(x) = Σ_p d_p (x_p − t_p)²  +  Σ_(p,q) e_pq (x_p − x_q)²
//! ```
//!
//! over a `W × H` grid whose rows wrap in longitude (cell `W − 1` is the east neighbour of cell
//! 0) and whose columns end at the poles. Every cell has an edge to its east neighbour (`east`)
//! and to the cell below it (`south`, zero on the last row). Its normal equations are the
//! symmetric positive definite system `A x = b` with `A_pp = d_p + Σ_q e_pq`, `A_pq = −e_pq`,
//! `b_p = d_p t_p`: a screened Poisson equation, positive definite as soon as one cell has
//! `d_p > 0` and the edges connect the grid.
//!
//! The coarse grids are built by **aggregation** (the Galerkin product with piecewise-constant
//! prolongation over 2 × 2 blocks): a coarse cell's data weight is the sum of its four cells',
//! and a coarse edge's weight is the sum of the fine edges it crosses. That keeps every level a
//! five-point membrane of the same form, wrapping in longitude, for any weights — the data
//! weights are zero over large holes and the edge weights vary by orders of magnitude across
//! image edges, where rediscretising would not be faithful. Piecewise-constant transfer alone
//! converges slowly as a V-cycle, but as a preconditioner of conjugate gradients it takes a
//! handful of iterations whatever the grid size.
//!
//! The smoother relaxes whole **rows** at a time (a periodic tridiagonal solve per row, factored
//! once per level). On the sphere the horizontal edges of a polar row are far stronger than its
//! vertical ones (they scale like `1/cos(latitude)` against `cos(latitude)`): point relaxation
//! would stall there, line relaxation solves each such ring exactly. The rows are relaxed in
//! **red-black** order, the even rows then the odd ones: the rows of one colour only couple to
//! rows of the other, so they are solved together, their tridiagonal recurrences interleaved,
//! where one row at a time would leave the CPU waiting on each recurrence's chain of dependent
//! operations. Red-then-black sweeps before the coarse correction and black-then-red ones after
//! it keep the preconditioner symmetric.

/// One level of the problem: weights of a `width × height` grid, row-major.
#[derive(Clone, Debug)]
pub struct Membrane {
    width: usize,
    height: usize,
    /// `d_p ≥ 0`.
    data: Vec<f64>,
    /// Weight of the edge from cell `(x, y)` to `(x + 1 mod W, y)`.
    east: Vec<f64>,
    /// Weight of the edge from cell `(x, y)` to `(x, y + 1)`; zero on the last row.
    south: Vec<f64>,
}

impl Membrane {
    /// A grid with no data and no edges, to be filled with [`Membrane::set`].
    ///
    /// # Panics
    /// If `width < 3` or `height < 1`: the ring of a row needs three cells to be a cycle.
    pub fn zeros(width: usize, height: usize) -> Self {
        assert!(width >= 3 && height >= 1, "membrane grid {width}×{height} is too small");
        let n = width * height;
        Self { width, height, data: vec![0.0; n], east: vec![0.0; n], south: vec![0.0; n] }
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    /// Sets cell `i`'s data weight and its east and south edge weights (the south one is ignored
    /// on the last row).
    pub fn set(&mut self, i: usize, data: f64, east: f64, south: f64) {
        self.data[i] = data;
        self.east[i] = east;
        self.south[i] = if i / self.width + 1 < self.height { south } else { 0.0 };
    }

    /// The data weights.
    pub fn data(&self) -> &[f64] {
        &self.data
    }

    /// The aggregated grid: `⌈W/2⌉ × ⌈H/2⌉`, each cell the sum of (up to) four.
    pub fn coarsen(&self) -> Membrane {
        let (w, h) = (self.width, self.height);
        let (cw, ch) = (w.div_ceil(2), h.div_ceil(2));
        let mut c = Membrane { width: cw, height: ch, data: vec![0.0; cw * ch], east: vec![0.0; cw * ch], south: vec![0.0; cw * ch] };
        for y in 0..h {
            let cy = y / 2;
            // The south edges of a block's last row cross into the next block row.
            let crosses_south = y % 2 == 1 || y + 1 == h;
            for x in 0..w {
                let (i, ci) = (y * w + x, cy * cw + x / 2);
                c.data[ci] += self.data[i];
                if x % 2 == 1 || x + 1 == w {
                    c.east[ci] += self.east[i];
                }
                if crosses_south && cy + 1 < ch {
                    c.south[ci] += self.south[i];
                }
            }
        }
        c
    }

    /// The rows that hold row `y`'s vertical neighbours: `(row of the north edge's weights, row
    /// above, row below)`. At the poles the missing neighbour is the row itself, reached through
    /// an edge of weight zero (the last row's `south`, zero by construction), so the formulas
    /// need no special case.
    fn neighbours(&self, y: usize) -> (usize, usize, usize) {
        let h = self.height;
        if y > 0 { (y - 1, y - 1, (y + 1).min(h - 1)) } else { (h - 1, 0, 1.min(h - 1)) }
    }

    /// Row `y` of `A x`.
    fn apply_row(&self, y: usize, x: &[f64], o: &mut [f64]) {
        let w = self.width;
        let (north, up, down) = self.neighbours(y);
        let row = |v, r| row(v, w, r);
        let (xr, xu, xd) = (row(x, y), row(x, up), row(x, down));
        let (data, east, sn, ss) = (row(&self.data, y), row(&self.east, y), row(&self.south, north), row(&self.south, y));
        let o = &mut o[..w];
        for cx in 0..w {
            o[cx] = data[cx] * xr[cx] + sn[cx] * (xr[cx] - xu[cx]) + ss[cx] * (xr[cx] - xd[cx]);
        }
        for cx in 1..w - 1 {
            o[cx] += east[cx] * (xr[cx] - xr[cx + 1]) + east[cx - 1] * (xr[cx] - xr[cx - 1]);
        }
        o[0] += east[0] * (xr[0] - xr[1]) + east[w - 1] * (xr[0] - xr[w - 1]);
        o[w - 1] += east[w - 1] * (xr[w - 1] - xr[0]) + east[w - 2] * (xr[w - 1] - xr[w - 2]);
    }

    /// `A x`.
    fn apply(&self, x: &[f64], out: &mut [f64]) {
        let w = self.width;
        for (y, o) in out.chunks_exact_mut(w).enumerate() {
            self.apply_row(y, x, o);
        }
    }
}

/// How many rows are relaxed together. Each row's tridiagonal solve is a chain of dependent
/// multiply-adds, so one row alone leaves the CPU waiting on latency; the rows of one colour are
/// independent, and interleaving a few of them lane by lane (`[cx][lane]` storage) overlaps
/// their chains and lets the compiler vectorise across them.
const LANES: usize = 4;
type Lanes = [f64; LANES];

/// The periodic tridiagonal systems of up to [`LANES`] rows of one colour, factored for repeated
/// solves (Thomas' algorithm on each system with its corners removed, and the Sherman–Morrison
/// correction that puts them back).
#[derive(Clone, Debug)]
struct RowGroup {
    /// The row of each lane, and the rows of its `(north edge weights, row above, row below)`
    /// (see [`Membrane::neighbours`]). Lanes past `count` repeat the last row: computed
    /// alongside, never stored.
    rows: [usize; LANES],
    neighbours: [(usize, usize, usize); LANES],
    count: usize,
    /// Per cell and lane: the forward-elimination factor `e_{cx−1} / pivot_cx`, the reciprocal
    /// pivot, the back-substitution multiplier `c'_cx`, and `z_cx`, the solution of the
    /// corner-free system for the rank-one vector `u = [γ, 0, …, 0, α]`.
    cells: Vec<[Lanes; 4]>,
    /// `β / γ` and `1 / (1 + z_0 + (β/γ) z_{W−1})`.
    beta_over_gamma: Lanes,
    inv_denominator: Lanes,
}

/// Values this small are flushed to zero: `z` decays geometrically away from the ring's ends, and
/// its far entries would become subnormal numbers, which cost the CPU a hundred cycles per
/// operation, for no effect on the result.
const FLUSH: f64 = 1e-200;

fn factor_group(m: &Membrane, rows: &[usize]) -> RowGroup {
    let w = m.width;
    let last = *rows.last().expect("a group has a row");
    let lane_rows: [usize; LANES] = std::array::from_fn(|l| rows.get(l).copied().unwrap_or(last));
    let neighbours = lane_rows.map(|y| m.neighbours(y));
    let at = |v: &[f64], r: usize, cx: usize| v[r * w + cx];
    // The diagonal and the off-diagonal `−e_cx = A[cx][cx+1]` (`A[W−1][0]` for `cx = W−1`).
    let mut main = vec![[0.0; LANES]; w];
    let mut east = vec![[0.0; LANES]; w];
    for l in 0..LANES {
        let (y, (north, _, _)) = (lane_rows[l], neighbours[l]);
        for cx in 0..w {
            let west = if cx == 0 { w - 1 } else { cx - 1 };
            east[cx][l] = at(&m.east, y, cx);
            main[cx][l] = at(&m.data, y, cx) + at(&m.east, y, cx) + at(&m.east, y, west) + at(&m.south, north, cx) + at(&m.south, y, cx);
        }
    }
    // Corners: A[0][W−1] = β = A[W−1][0] = α = −e_{W−1}; γ = −diag(0) keeps it stable.
    let alpha: Lanes = std::array::from_fn(|l| -east[w - 1][l]);
    let gamma: Lanes = std::array::from_fn(|l| -main[0][l]);
    for l in 0..LANES {
        main[0][l] -= gamma[l];
        main[w - 1][l] -= alpha[l] * alpha[l] / gamma[l];
    }
    let mut cells = vec![[[0.0; LANES]; 4]; w];
    let mut upper = [0.0; LANES];
    for cx in 0..w {
        let sub = if cx == 0 { [0.0; LANES] } else { east[cx - 1] };
        let c = &mut cells[cx];
        for l in 0..LANES {
            let inv_pivot = 1.0 / (main[cx][l] + sub[l] * upper[l]);
            upper[l] = if cx + 1 < w { -east[cx][l] * inv_pivot } else { 0.0 };
            c[0][l] = sub[l] * inv_pivot;
            c[1][l] = inv_pivot;
            c[2][l] = upper[l];
        }
    }
    let mut prev = [0.0; LANES];
    for cx in 0..w {
        let c = &mut cells[cx];
        for l in 0..LANES {
            let u = if cx == 0 { gamma[l] } else if cx == w - 1 { alpha[l] } else { 0.0 };
            let v = u * c[1][l] + c[0][l] * prev[l];
            prev[l] = if v.abs() < FLUSH { 0.0 } else { v };
            c[3][l] = prev[l];
        }
    }
    for cx in (0..w - 1).rev() {
        for l in 0..LANES {
            let v = cells[cx][3][l] - cells[cx][2][l] * prev[l];
            prev[l] = if v.abs() < FLUSH { 0.0 } else { v };
            cells[cx][3][l] = prev[l];
        }
    }
    let beta_over_gamma: Lanes = std::array::from_fn(|l| alpha[l] / gamma[l]);
    let inv_denominator = std::array::from_fn(|l| 1.0 / (1.0 + cells[0][3][l] + beta_over_gamma[l] * cells[w - 1][3][l]));
    RowGroup { rows: lane_rows, neighbours, count: rows.len(), cells, beta_over_gamma, inv_denominator }
}

/// The even rows, then the odd ones: each colour's rows only couple to the other colour's.
const RED: usize = 0;
const BLACK: usize = 1;

/// A level with its row factorisations, grouped by colour.
#[derive(Clone, Debug)]
struct Level {
    membrane: Membrane,
    groups: [Vec<RowGroup>; 2],
}

impl Level {
    fn new(membrane: Membrane) -> Self {
        let colour = |c: usize| {
            let rows: Vec<usize> = (c..membrane.height).step_by(2).collect();
            rows.chunks(LANES).map(|rows| factor_group(&membrane, rows)).collect()
        };
        let groups = [colour(RED), colour(BLACK)];
        Self { membrane, groups }
    }

    /// Relaxes every row of one colour exactly given the rows of the other.
    fn relax(&self, colour: usize, x: &mut [f64], b: &[f64], t: &mut Vec<Lanes>) {
        let m = &self.membrane;
        let w = m.width;
        t.resize(w, [0.0; LANES]);
        let t = &mut t[..w];
        for g in &self.groups[colour] {
            // Forward elimination, gathering each lane's right-hand side as it goes.
            {
                let row = |v, r| row(v, w, r);
                let br: [&[f64]; LANES] = std::array::from_fn(|l| row(b, g.rows[l]));
                let ss: [&[f64]; LANES] = std::array::from_fn(|l| row(&m.south, g.rows[l]));
                let sn: [&[f64]; LANES] = std::array::from_fn(|l| row(&m.south, g.neighbours[l].0));
                let xu: [&[f64]; LANES] = std::array::from_fn(|l| row(x, g.neighbours[l].1));
                let xd: [&[f64]; LANES] = std::array::from_fn(|l| row(x, g.neighbours[l].2));
                let mut prev = [0.0; LANES];
                for cx in 0..w {
                    let c = &g.cells[cx];
                    let mut s = [0.0; LANES];
                    for l in 0..LANES {
                        s[l] = br[l][cx] + sn[l][cx] * xu[l][cx] + ss[l][cx] * xd[l][cx];
                    }
                    for l in 0..LANES {
                        prev[l] = s[l] * c[1][l] + c[0][l] * prev[l];
                    }
                    t[cx] = prev;
                }
            }
            let mut next = t[w - 1];
            for cx in (0..w - 1).rev() {
                let c = &g.cells[cx];
                for l in 0..LANES {
                    next[l] = t[cx][l] - c[2][l] * next[l];
                }
                t[cx] = next;
            }
            let k: Lanes = std::array::from_fn(|l| (t[0][l] + g.beta_over_gamma[l] * t[w - 1][l]) * g.inv_denominator[l]);
            for l in 0..g.count {
                let out = &mut x[g.rows[l] * w..(g.rows[l] + 1) * w];
                for cx in 0..w {
                    out[cx] = t[cx][l] - k[l] * g.cells[cx][3][l];
                }
            }
        }
    }
}

/// How far to solve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SolveOptions {
    /// Stop when `‖b − A x‖ ≤ tolerance · ‖b‖`.
    pub tolerance: f64,
    pub max_iterations: usize,
}

impl Default for SolveOptions {
    fn default() -> Self {
        Self { tolerance: 1e-4, max_iterations: 30 }
    }
}

/// What a solve did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SolveReport {
    pub iterations: usize,
    /// `‖b − A x‖ / ‖b‖` at the end.
    pub relative_residual: f64,
}

/// The grid hierarchy of one problem, built once and solved for any right-hand side.
#[derive(Clone, Debug)]
pub struct Multigrid {
    levels: Vec<Level>,
}

/// Coarsening stops at a grid this small (or when a ring would get shorter than 4 cells); the
/// coarsest level is relaxed, not solved exactly, which keeps the preconditioner a fixed
/// symmetric operator.
const COARSEST_CELLS: usize = 64;
const COARSEST_SWEEPS: usize = 8;
/// Red-black sweeps before the coarse correction, and as many black-red ones after it.
const SWEEPS: usize = 2;
/// The factor on the coarse correction. Piecewise-constant prolongation makes the coarse grid
/// too stiff for smooth errors (a field stepped at every block face has more edge energy than
/// the smooth one it stands for), so the plain correction falls short of them; any factor in
/// (0, 2) keeps the V-cycle a contraction, hence the preconditioner positive definite.
const OVER_CORRECTION: f64 = 1.5;

/// The buffers of the V-cycle: the right-hand side and correction of each coarse level, a row of
/// residual, and the lanes of the row solves.
struct Scratch {
    coarse: Vec<(Vec<f64>, Vec<f64>)>,
    residual: Vec<f64>,
    lanes: Vec<Lanes>,
}

impl Multigrid {
    pub fn new(finest: Membrane) -> Self {
        let mut levels = vec![Level::new(finest)];
        loop {
            let m = &levels.last().expect("one level").membrane;
            if m.width * m.height <= COARSEST_CELLS || m.width < 8 || m.height < 2 {
                break;
            }
            let c = m.coarsen();
            levels.push(Level::new(c));
        }
        Self { levels }
    }

    pub fn finest(&self) -> &Membrane {
        &self.levels[0].membrane
    }

    fn scratch(&self) -> Scratch {
        let n = |l: &Level| l.membrane.width * l.membrane.height;
        let coarse = self.levels[1..].iter().map(|l| (vec![0.0; n(l)], vec![0.0; n(l)])).collect();
        Scratch { coarse, residual: vec![0.0; self.levels[0].membrane.width], lanes: Vec::new() }
    }

    /// Solves `A x = b` by preconditioned conjugate gradients from the start `x`.
    pub fn solve(&self, b: &[f64], x: &mut [f64], opts: &SolveOptions) -> SolveReport {
        let a = &self.levels[0].membrane;
        let n = a.width * a.height;
        assert!(b.len() == n && x.len() == n, "right-hand side and solution must have {n} cells");
        let norm_b = dot(b, b).sqrt();
        if norm_b == 0.0 {
            x.fill(0.0);
            return SolveReport { iterations: 0, relative_residual: 0.0 };
        }
        let mut scratch = self.scratch();
        let mut r = vec![0.0; n];
        a.apply(x, &mut r);
        for (ri, bi) in r.iter_mut().zip(b) {
            *ri = bi - *ri;
        }
        let mut z = vec![0.0; n];
        self.vcycle(0, &r, &mut z, &mut scratch.coarse, &mut scratch.residual, &mut scratch.lanes);
        let mut p = z.clone();
        let mut ap = vec![0.0; n];
        let mut rz = dot(&r, &z);
        let mut rel = dot(&r, &r).sqrt() / norm_b;
        let mut it = 0;
        while rel > opts.tolerance && it < opts.max_iterations {
            a.apply(&p, &mut ap);
            let alpha = rz / dot(&p, &ap);
            for i in 0..n {
                x[i] += alpha * p[i];
                r[i] -= alpha * ap[i];
            }
            it += 1;
            rel = dot(&r, &r).sqrt() / norm_b;
            if rel <= opts.tolerance {
                break;
            }
            self.vcycle(0, &r, &mut z, &mut scratch.coarse, &mut scratch.residual, &mut scratch.lanes);
            let rz_new = dot(&r, &z);
            let beta = rz_new / rz;
            rz = rz_new;
            for i in 0..n {
                p[i] = z[i] + beta * p[i];
            }
        }
        SolveReport { iterations: it, relative_residual: rel }
    }

    /// One symmetric V-cycle from zero, `x ≈ A⁻¹ b`: red then black rows on the way down, black
    /// then red on the way up (the same sweeps transposed).
    fn vcycle(
        &self,
        l: usize,
        b: &[f64],
        x: &mut [f64],
        coarse: &mut [(Vec<f64>, Vec<f64>)],
        residual: &mut [f64],
        lanes: &mut Vec<Lanes>,
    ) {
        let level = &self.levels[l];
        x.fill(0.0);
        let Some(((bc, xc), coarser)) = coarse.split_first_mut() else {
            // Symmetric Gauss–Seidel sweeps, red-black-black-red each; relaxing a colour twice in
            // a row changes nothing, so they collapse to red, then black-red pairs.
            level.relax(RED, x, b, lanes);
            for _ in 0..COARSEST_SWEEPS {
                level.relax(BLACK, x, b, lanes);
                level.relax(RED, x, b, lanes);
            }
            return;
        };
        for _ in 0..SWEEPS {
            level.relax(RED, x, b, lanes);
            level.relax(BLACK, x, b, lanes);
        }
        // The black rows were just solved exactly, so their residual is zero: only the red
        // (even) rows' residual reaches the coarse grid, each red row into its own coarse row.
        let m = &level.membrane;
        let (w, cw) = (m.width, self.levels[l + 1].membrane.width);
        let residual = &mut residual[..w];
        for (cy, rc) in bc.chunks_exact_mut(cw).enumerate() {
            let y = 2 * cy;
            m.apply_row(y, x, residual);
            let br = &b[y * w..(y + 1) * w];
            for (c, pair) in rc.iter_mut().zip(residual.chunks(2).zip(br.chunks(2))) {
                *c = match pair {
                    ([r0, r1], [b0, b1]) => (b0 - r0) + (b1 - r1),
                    (r, b) => b[0] - r[0],
                };
            }
        }
        self.vcycle(l + 1, bc, xc, coarser, residual, lanes);
        for (y, row) in x.chunks_exact_mut(w).enumerate() {
            let xr = &xc[(y / 2) * cw..(y / 2 + 1) * cw];
            for (pair, v) in row.chunks_mut(2).zip(xr) {
                for p in pair {
                    *p += OVER_CORRECTION * v;
                }
            }
        }
        for _ in 0..SWEEPS {
            level.relax(BLACK, x, b, lanes);
            level.relax(RED, x, b, lanes);
        }
    }
}


/// Row `r` of a grid `w` cells wide.
fn row(v: &[f64], w: usize, r: usize) -> &[f64] {
    &v[r * w..(r + 1) * w]
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A membrane with random positive edges and data on a random third of the cells.
    fn random_membrane(w: usize, h: usize, seed: u64) -> Membrane {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut m = Membrane::zeros(w, h);
        for i in 0..w * h {
            let d = if rng.random::<f64>() < 0.3 { rng.random_range(0.1..2.0) } else { 0.0 };
            m.set(i, d, rng.random_range(0.01..5.0), rng.random_range(0.01..5.0));
        }
        m
    }

    /// Dense Gaussian elimination of `A x = b`, assembled from the same weights cell by cell:
    /// a second implementation of the operator and of the solve.
    fn dense_solve(m: &Membrane, b: &[f64]) -> Vec<f64> {
        let (w, h) = (m.width, m.height);
        let n = w * h;
        let mut a = vec![vec![0.0; n + 1]; n];
        let couple = |a: &mut Vec<Vec<f64>>, i: usize, j: usize, e: f64| {
            a[i][i] += e;
            a[j][j] += e;
            a[i][j] -= e;
            a[j][i] -= e;
        };
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                a[i][i] += m.data[i];
                couple(&mut a, i, y * w + (x + 1) % w, m.east[i]);
                if y + 1 < h {
                    couple(&mut a, i, i + w, m.south[i]);
                }
                a[i][n] = b[i];
            }
        }
        for c in 0..n {
            let p = (c..n).max_by(|&i, &j| a[i][c].abs().total_cmp(&a[j][c].abs())).unwrap();
            a.swap(c, p);
            for r in c + 1..n {
                let f = a[r][c] / a[c][c];
                for k in c..=n {
                    a[r][k] -= f * a[c][k];
                }
            }
        }
        let mut x = vec![0.0; n];
        for r in (0..n).rev() {
            x[r] = (a[r][n] - (r + 1..n).map(|k| a[r][k] * x[k]).sum::<f64>()) / a[r][r];
        }
        x
    }

    #[test]
    fn multigrid_matches_a_direct_solve() {
        for (w, h, seed) in [(16, 8, 1), (24, 12, 2), (13, 7, 3), (32, 16, 4)] {
            let m = random_membrane(w, h, seed);
            let mut rng = ChaCha8Rng::seed_from_u64(seed + 100);
            let b: Vec<f64> = (0..w * h).map(|i| m.data[i] * rng.random_range(-3.0..3.0)).collect();
            let exact = dense_solve(&m, &b);
            let mg = Multigrid::new(m);
            let mut x = vec![0.0; w * h];
            let report = mg.solve(&b, &mut x, &SolveOptions { tolerance: 1e-10, max_iterations: 200 });
            assert!(report.relative_residual <= 1e-10, "{w}×{h}: {report:?}");
            let worst = x.iter().zip(&exact).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            assert!(worst < 1e-6, "{w}×{h}: worst difference {worst}");
        }
    }

    #[test]
    fn conjugate_gradients_converge_in_few_iterations_on_a_large_hole() {
        // Data only on the rim rows, nothing in between: the slowest case for relaxation alone.
        let (w, h) = (256, 128);
        let mut m = Membrane::zeros(w, h);
        let mut b = vec![0.0; w * h];
        for y in 0..h {
            let lat = std::f64::consts::FRAC_PI_2 - (y as f64 + 0.5) * std::f64::consts::PI / h as f64;
            for x in 0..w {
                let i = y * w + x;
                let d = if (h / 2 - 2..h / 2 + 2).contains(&y) && x < w / 3 { lat.cos() } else { 0.0 };
                m.set(i, d, 1.0 / lat.cos(), lat.cos());
                b[i] = d * (x as f64 / w as f64);
            }
        }
        let mg = Multigrid::new(m);
        let mut x = vec![0.0; w * h];
        let r = mg.solve(&b, &mut x, &SolveOptions { tolerance: 1e-6, max_iterations: 100 });
        assert!(r.relative_residual <= 1e-6 && r.iterations <= 25, "{r:?}");
    }

    #[test]
    fn a_constant_target_is_reproduced_everywhere() {
        // Any data pattern with a constant target: the membrane's minimum is that constant.
        let m = random_membrane(40, 20, 9);
        let b: Vec<f64> = m.data.iter().map(|d| d * 2.5).collect();
        let mg = Multigrid::new(m);
        let mut x = vec![0.0; 800];
        mg.solve(&b, &mut x, &SolveOptions { tolerance: 1e-10, max_iterations: 200 });
        assert!(x.iter().all(|v| (v - 2.5).abs() < 1e-7));
    }
}
