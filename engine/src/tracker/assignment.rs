//! Globally optimal rectangular assignment (the Hungarian method in its shortest-
//! augmenting-path form with potentials, O(n²·m), as in Jonker–Volgenant) with a gate.
//!
//! Gating is folded into the costs: each entry is `min(cost, gate)`, and a pair whose
//! cost reaches the gate counts as unassigned. With `n ≤ m` every row is matched, so the
//! total is `Σ min(cᵢⱼ − gate, 0) + n · gate`, and minimising it is the same as the classic
//! augmented problem in which leaving a row and a column unmatched costs `gate / 2` each.
//! Greedy nearest-first matching can swap two tracks that pass close to each other; this
//! cannot, because it minimises the sum over the frame.
//!
//! All buffers are allocated once by [`Assignment::new`]; [`Assignment::solve`] allocates
//! nothing and is deterministic (ties go to the lowest column index).

/// Largest number of rows or columns.
pub const MAX_DIM: usize = 128;

/// "Not assigned".
pub const UNASSIGNED: u16 = u16::MAX;

/// A reusable assignment solver for up to [`MAX_DIM`] × [`MAX_DIM`] costs.
#[derive(Debug, Clone)]
pub struct Assignment {
    /// Row-major costs, stride [`MAX_DIM`].
    cost: Vec<f64>,
    u: Vec<f64>,
    v: Vec<f64>,
    p: Vec<usize>,
    way: Vec<usize>,
    minv: Vec<f64>,
    used: Vec<bool>,
}

impl Default for Assignment {
    fn default() -> Self {
        Self::new()
    }
}

impl Assignment {
    /// Allocates the buffers.
    pub fn new() -> Self {
        Assignment {
            cost: vec![0.0; MAX_DIM * MAX_DIM],
            u: vec![0.0; MAX_DIM + 1],
            v: vec![0.0; MAX_DIM + 1],
            p: vec![0; MAX_DIM + 1],
            way: vec![0; MAX_DIM + 1],
            minv: vec![0.0; MAX_DIM + 1],
            used: vec![false; MAX_DIM + 1],
        }
    }

    /// Sets the cost of pairing `row` with `col` (both `< MAX_DIM`; larger indices are
    /// ignored). Costs must be finite.
    pub fn set(&mut self, row: usize, col: usize, cost: f64) {
        if row < MAX_DIM && col < MAX_DIM {
            self.cost[row * MAX_DIM + col] = cost;
        }
    }

    /// Solves the `rows × cols` problem set through [`Assignment::set`] with costs clamped
    /// to `gate`; writes the column of each row (or [`UNASSIGNED`]) into
    /// `row_to_col[..rows]`, and returns the number of assigned pairs.
    pub fn solve(&mut self, rows: usize, cols: usize, gate: f64, row_to_col: &mut [u16]) -> usize {
        let rows = rows.min(MAX_DIM).min(row_to_col.len());
        let cols = cols.min(MAX_DIM);
        for r in row_to_col.iter_mut().take(rows) {
            *r = UNASSIGNED;
        }
        if rows == 0 || cols == 0 {
            return 0;
        }
        let transposed = rows > cols;
        let (n, m) = if transposed {
            (cols, rows)
        } else {
            (rows, cols)
        };
        self.hungarian(n, m, transposed, gate);
        let mut assigned = 0;
        for j in 1..=m {
            let i = self.p[j];
            if i == 0 {
                continue;
            }
            let (r, c) = if transposed {
                (j - 1, i - 1)
            } else {
                (i - 1, j - 1)
            };
            if self.cost[r * MAX_DIM + c] < gate {
                row_to_col[r] = c as u16;
                assigned += 1;
            }
        }
        assigned
    }

    fn at(&self, i: usize, j: usize, transposed: bool, gate: f64) -> f64 {
        let c = if transposed {
            self.cost[j * MAX_DIM + i]
        } else {
            self.cost[i * MAX_DIM + j]
        };
        c.min(gate)
    }

    /// 1-based shortest augmenting path with potentials; `n ≤ m`.
    fn hungarian(&mut self, n: usize, m: usize, transposed: bool, gate: f64) {
        self.u[..=n].fill(0.0);
        self.v[..=m].fill(0.0);
        self.p[..=m].fill(0);
        self.way[..=m].fill(0);
        for i in 1..=n {
            self.p[0] = i;
            let mut j0 = 0;
            self.minv[..=m].fill(f64::INFINITY);
            self.used[..=m].fill(false);
            loop {
                self.used[j0] = true;
                let i0 = self.p[j0];
                let mut delta = f64::INFINITY;
                let mut j1 = 0;
                for j in 1..=m {
                    if self.used[j] {
                        continue;
                    }
                    let cur = self.at(i0 - 1, j - 1, transposed, gate) - self.u[i0] - self.v[j];
                    if cur < self.minv[j] {
                        self.minv[j] = cur;
                        self.way[j] = j0;
                    }
                    if self.minv[j] < delta {
                        delta = self.minv[j];
                        j1 = j;
                    }
                }
                if j1 == 0 {
                    // Only possible with non-finite costs; leave the row unmatched.
                    break;
                }
                for j in 0..=m {
                    if self.used[j] {
                        self.u[self.p[j]] += delta;
                        self.v[j] -= delta;
                    } else {
                        self.minv[j] -= delta;
                    }
                }
                j0 = j1;
                if self.p[j0] == 0 {
                    break;
                }
            }
            if self.p[j0] != 0 {
                continue;
            }
            loop {
                let j1 = self.way[j0];
                self.p[j0] = self.p[j1];
                j0 = j1;
                if j0 == 0 {
                    break;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute(c: &[Vec<f64>], gate: f64) -> f64 {
        // Best total of Σ min(c, gate) over injective row→column maps (rows ≤ cols), or
        // column→row maps when rows > cols.
        let rows = c.len();
        let cols = c[0].len();
        fn rec(
            c: &[Vec<f64>],
            gate: f64,
            i: usize,
            used: &mut Vec<bool>,
            t: bool,
            best: &mut f64,
            acc: f64,
        ) {
            let (n, m) = if t {
                (c[0].len(), c.len())
            } else {
                (c.len(), c[0].len())
            };
            if i == n {
                *best = best.min(acc);
                return;
            }
            for j in 0..m {
                if !used[j] {
                    used[j] = true;
                    let v = if t { c[j][i] } else { c[i][j] };
                    rec(c, gate, i + 1, used, t, best, acc + v.min(gate));
                    used[j] = false;
                }
            }
        }
        let t = rows > cols;
        let mut best = f64::INFINITY;
        let mut used = vec![false; rows.max(cols)];
        rec(c, gate, 0, &mut used, t, &mut best, 0.0);
        best
    }

    #[test]
    fn beats_greedy_on_the_classic_case() {
        // Greedy takes (0,0) = 1 and is left with (1,1) = 10: 11. Optimal is 2 + 3 = 5.
        let mut a = Assignment::new();
        a.set(0, 0, 1.0);
        a.set(0, 1, 2.0);
        a.set(1, 0, 3.0);
        a.set(1, 1, 10.0);
        let mut out = [0u16; 2];
        assert_eq!(a.solve(2, 2, 100.0, &mut out), 2);
        assert_eq!(out, [1, 0]);
    }

    #[test]
    fn gate_leaves_rows_unassigned() {
        let mut a = Assignment::new();
        a.set(0, 0, 50.0);
        a.set(1, 0, 1.0);
        a.set(2, 0, 2.0);
        let mut out = [0u16; 3];
        assert_eq!(a.solve(3, 1, 16.0, &mut out), 1);
        assert_eq!(out, [UNASSIGNED, 0, UNASSIGNED]);
        a.set(0, 0, 20.0);
        assert_eq!(a.solve(1, 1, 16.0, &mut out), 0);
        assert_eq!(out[0], UNASSIGNED);
    }

    #[test]
    fn matches_brute_force_on_random_rectangles() {
        let mut rng = ocellus_testkit::Rng::xorshift64(0x9e37_79b9_7f4a_7c15);
        let mut rnd = || rng.uniform();
        let mut a = Assignment::new();
        for trial in 0..300 {
            let rows = 1 + trial % 6;
            let cols = 1 + (trial / 6) % 6;
            let gate = 0.3 + rnd();
            let c: Vec<Vec<f64>> = (0..rows)
                .map(|_| (0..cols).map(|_| rnd()).collect())
                .collect();
            for (i, row) in c.iter().enumerate() {
                for (j, &v) in row.iter().enumerate() {
                    a.set(i, j, v);
                }
            }
            let mut out = [0u16; 8];
            a.solve(rows, cols, gate, &mut out);
            let mut total = 0.0;
            let mut seen = [false; 8];
            let mut n_assigned = 0;
            for (i, &j) in out.iter().take(rows).enumerate() {
                if j != UNASSIGNED {
                    assert!(!seen[j as usize], "column used twice");
                    seen[j as usize] = true;
                    assert!(c[i][j as usize] < gate);
                    total += c[i][j as usize];
                    n_assigned += 1;
                }
            }
            total += (rows.min(cols) - n_assigned) as f64 * gate;
            let best = brute(&c, gate);
            assert!(
                (total - best).abs() < 1e-9,
                "trial {trial}: {total} vs {best}"
            );
        }
    }
}
