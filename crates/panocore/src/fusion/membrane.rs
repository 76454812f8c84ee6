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
//! would stall there, line relaxation solves each such ring exactly. A forward sweep before the
//! coarse correction and a backward sweep after it keep the preconditioner symmetric.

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

    /// `A x`.
    fn apply(&self, x: &[f64], out: &mut [f64]) {
        let (w, h) = (self.width, self.height);
        for y in 0..h {
            let r = y * w..(y + 1) * w;
            let (xr, east, data) = (&x[r.clone()], &self.east[r.clone()], &self.data[r.clone()]);
            let o = &mut out[r];
            for cx in 0..w {
                let (west, next) = (if cx == 0 { w - 1 } else { cx - 1 }, if cx + 1 == w { 0 } else { cx + 1 });
                o[cx] = data[cx] * xr[cx] + east[cx] * (xr[cx] - xr[next]) + east[west] * (xr[cx] - xr[west]);
            }
            if y > 0 {
                let (above, south) = (&x[(y - 1) * w..y * w], &self.south[(y - 1) * w..y * w]);
                for cx in 0..w {
                    o[cx] += south[cx] * (xr[cx] - above[cx]);
                }
            }
            if y + 1 < h {
                let (below, south) = (&x[(y + 1) * w..(y + 2) * w], &self.south[y * w..(y + 1) * w]);
                for cx in 0..w {
                    o[cx] += south[cx] * (xr[cx] - below[cx]);
                }
            }
        }
    }
}

/// A row's periodic tridiagonal system, factored for repeated solves (Thomas' algorithm on the
/// system with its corners removed, and the Sherman–Morrison correction that puts them back).
#[derive(Clone, Debug)]
struct RowFactor {
    /// Forward-elimination multipliers `c'_i` and reciprocal pivots, per cell.
    upper: Vec<f64>,
    inv_pivot: Vec<f64>,
    /// The solution of the corner-free system for the rank-one vector `u = [γ, 0, …, 0, α]`.
    z: Vec<f64>,
    /// `β / γ` and `1 / (1 + z_0 + (β/γ) z_{W−1})`.
    beta_over_gamma: f64,
    inv_denominator: f64,
}

/// A level with its row factorisations.
#[derive(Clone, Debug)]
struct Level {
    membrane: Membrane,
    rows: Vec<RowFactor>,
}

impl Level {
    fn new(membrane: Membrane) -> Self {
        let rows = (0..membrane.height).map(|y| factor_row(&membrane, y)).collect();
        Self { membrane, rows }
    }

    /// Relaxes row `y` exactly given the rows above and below.
    fn relax_row(&self, y: usize, x: &mut [f64], b: &[f64], scratch: &mut Vec<f64>) {
        let m = &self.membrane;
        let w = m.width;
        scratch.clear();
        scratch.extend((0..w).map(|cx| {
            let i = y * w + cx;
            let mut r = b[i];
            if y > 0 {
                r += m.south[i - w] * x[i - w];
            }
            if y + 1 < m.height {
                r += m.south[i] * x[i + w];
            }
            r
        }));
        let f = &self.rows[y];
        // Thomas' algorithm on the corner-free system, then the rank-one correction.
        let row = &mut x[y * w..(y + 1) * w];
        let mut prev = 0.0;
        for cx in 0..w {
            let sub = if cx == 0 { 0.0 } else { -m.east[y * w + cx - 1] };
            prev = (scratch[cx] - sub * prev) * f.inv_pivot[cx];
            row[cx] = prev;
        }
        for cx in (0..w - 1).rev() {
            row[cx] -= f.upper[cx] * row[cx + 1];
        }
        let k = (row[0] + f.beta_over_gamma * row[w - 1]) * f.inv_denominator;
        for (v, z) in row.iter_mut().zip(&f.z) {
            *v -= k * z;
        }
    }

    fn sweep(&self, x: &mut [f64], b: &[f64], forward: bool, scratch: &mut Vec<f64>) {
        let h = self.membrane.height;
        for k in 0..h {
            let y = if forward { k } else { h - 1 - k };
            self.relax_row(y, x, b, scratch);
        }
    }
}

fn factor_row(m: &Membrane, y: usize) -> RowFactor {
    let w = m.width;
    let diag = |cx: usize| {
        let i = y * w + cx;
        let mut d = m.data[i] + m.east[i] + m.east[y * w + (cx + w - 1) % w];
        if y > 0 {
            d += m.south[i - w];
        }
        if y + 1 < m.height {
            d += m.south[i];
        }
        d
    };
    let off = |cx: usize| -m.east[y * w + cx]; // A[cx][cx+1], and A[W−1][0] for cx = W−1
    // Corners: A[0][W−1] = β = A[W−1][0] = α = −east[W−1]; γ = −diag(0) keeps it stable.
    let alpha = off(w - 1);
    let beta = alpha;
    let gamma = -diag(0);
    let mut main: Vec<f64> = (0..w).map(diag).collect();
    main[0] -= gamma;
    main[w - 1] -= alpha * beta / gamma;
    let mut upper = vec![0.0; w];
    let mut inv_pivot = vec![0.0; w];
    for cx in 0..w {
        let sub = if cx == 0 { 0.0 } else { off(cx - 1) };
        let pivot = main[cx] - sub * if cx == 0 { 0.0 } else { upper[cx - 1] };
        inv_pivot[cx] = 1.0 / pivot;
        upper[cx] = if cx + 1 < w { off(cx) / pivot } else { 0.0 };
    }
    let mut z = vec![0.0; w];
    let mut prev = 0.0;
    for cx in 0..w {
        let sub = if cx == 0 { 0.0 } else { off(cx - 1) };
        let u = if cx == 0 { gamma } else if cx == w - 1 { alpha } else { 0.0 };
        prev = (u - sub * prev) * inv_pivot[cx];
        if prev.abs() < 1e-200 {
            prev = 0.0;
        }
        z[cx] = prev;
    }
    for cx in (0..w - 1).rev() {
        z[cx] -= upper[cx] * z[cx + 1];
    }
    // z decays geometrically away from the ring's ends; its far entries would become subnormal
    // numbers, which cost the CPU a hundred cycles per operation, for no effect on the result.
    for v in &mut z {
        if v.abs() < 1e-200 {
            *v = 0.0;
        }
    }
    let beta_over_gamma = beta / gamma;
    let inv_denominator = 1.0 / (1.0 + z[0] + beta_over_gamma * z[w - 1]);
    RowFactor { upper, inv_pivot, z, beta_over_gamma, inv_denominator }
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
        let mut r = vec![0.0; n];
        a.apply(x, &mut r);
        for (ri, bi) in r.iter_mut().zip(b) {
            *ri = bi - *ri;
        }
        let mut z = vec![0.0; n];
        self.precondition(&r, &mut z);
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
            self.precondition(&r, &mut z);
            let rz_new = dot(&r, &z);
            let beta = rz_new / rz;
            rz = rz_new;
            for i in 0..n {
                p[i] = z[i] + beta * p[i];
            }
        }
        SolveReport { iterations: it, relative_residual: rel }
    }

    /// One symmetric V-cycle from zero: `z ≈ A⁻¹ r`.
    fn precondition(&self, r: &[f64], z: &mut [f64]) {
        let mut scratch = Vec::new();
        self.vcycle(0, r, z, &mut scratch);
    }

    fn vcycle(&self, l: usize, b: &[f64], x: &mut [f64], scratch: &mut Vec<f64>) {
        let level = &self.levels[l];
        x.fill(0.0);
        if l + 1 == self.levels.len() {
            for _ in 0..COARSEST_SWEEPS {
                level.sweep(x, b, true, scratch);
                level.sweep(x, b, false, scratch);
            }
            return;
        }
        level.sweep(x, b, true, scratch);
        let m = &level.membrane;
        let mut residual = vec![0.0; b.len()];
        m.apply(x, &mut residual);
        for (ri, bi) in residual.iter_mut().zip(b) {
            *ri = bi - *ri;
        }
        let coarse = &self.levels[l + 1].membrane;
        let cw = coarse.width;
        let mut rc = vec![0.0; cw * coarse.height];
        for y in 0..m.height {
            for cx in 0..m.width {
                rc[(y / 2) * cw + cx / 2] += residual[y * m.width + cx];
            }
        }
        let mut xc = vec![0.0; rc.len()];
        self.vcycle(l + 1, &rc, &mut xc, scratch);
        for y in 0..m.height {
            for cx in 0..m.width {
                x[y * m.width + cx] += xc[(y / 2) * cw + cx / 2];
            }
        }
        level.sweep(x, b, false, scratch);
    }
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
