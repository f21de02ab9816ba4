//! Small dense linear algebra on preallocated row-major buffers (no allocation), and the
//! sparse normal equations of grouped Jacobians.

use std::ops::Range;

use super::sparsity::Sparsity;

/// A Jacobian layout with, per group, where each entry of its dense block (a ≤ b over its
/// columns) lands in the lower triangle of the n × n normal matrix: worked out once, so
/// adding a block into the matrix is one indexed add per entry.
#[derive(Debug, Clone, PartialEq)]
pub struct NormalLayout {
    sparsity: Sparsity,
    /// Per group, row-major over its block's upper triangle.
    targets: Vec<Vec<usize>>,
}

impl NormalLayout {
    pub fn new(sparsity: Sparsity) -> NormalLayout {
        let n = sparsity.n_x();
        let targets = sparsity
            .groups()
            .iter()
            .map(|g| {
                let c = &g.columns;
                (0..c.len())
                    .flat_map(|a| (a..c.len()).map(move |b| c[a].max(c[b]) * n + c[a].min(c[b])))
                    .collect()
            })
            .collect();
        NormalLayout { sparsity, targets }
    }
}

/// The lower triangle of `h = jᵀ j` (n × n; the strict upper triangle is left zero) and
/// `g = jᵀ r`, over the rows where `active[row]` holds; `j` holds the entries in the layout
/// `s`. Each group's rows are summed into a small dense block over its own columns first (a
/// constraint involves few variables), which is then added into `h`. `scratch` holds at
/// least w² + w values, w the widest group.
pub fn normal_equations(
    layout: &NormalLayout,
    j: &[f64],
    r: &[f64],
    active: &[bool],
    h: &mut [f64],
    g: &mut [f64],
    scratch: &mut [f64],
) {
    h.fill(0.0);
    g.fill(0.0);
    for (group, targets) in layout.sparsity.groups().iter().zip(&layout.targets) {
        let w = group.width();
        let (gram, rest) = scratch.split_at_mut(w * w);
        let gl = &mut rest[..w];
        let mut any = false;
        for row in group.rows.clone() {
            if !active[row] {
                continue;
            }
            if !any {
                gram.fill(0.0);
                gl.fill(0.0);
                any = true;
            }
            let jr = group.row(j, row);
            let ri = r[row];
            for a in 0..w {
                let ja = jr[a];
                if ja == 0.0 {
                    continue;
                }
                gl[a] += ja * ri;
                for (hb, &jb) in gram[a * w + a..(a + 1) * w].iter_mut().zip(&jr[a..]) {
                    *hb += ja * jb;
                }
            }
        }
        if !any {
            continue;
        }
        let mut t = targets.iter();
        for (a, &ga) in group.columns.iter().enumerate() {
            g[ga] += gl[a];
            for (&v, &at) in gram[a * w + a..(a + 1) * w].iter().zip(t.by_ref()) {
                h[at] += v;
            }
        }
    }
}

/// ‖J dx‖² over the active rows (J in the layout `s`): the Gauss–Newton model's curvature
/// along a step, without forming J dx for the inactive rows.
pub fn active_norm2(s: &Sparsity, j: &[f64], active: &[bool], dx: &[f64]) -> f64 {
    let mut sum = 0.0;
    for group in s.groups() {
        for row in group.rows.clone() {
            if active[row] {
                let v: f64 = group
                    .row(j, row)
                    .iter()
                    .zip(&group.columns)
                    .map(|(&jv, &c)| jv * dx[c])
                    .sum();
                sum += v * v;
            }
        }
    }
    sum
}

/// Σ aᵢ bᵢ with four accumulators, so that the loop vectorizes.
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..4 {
            acc[k] += x[k] * y[k];
        }
    }
    let tail: f64 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// The order in which the normal matrix is factored: columns grouped into blocks that are
/// eliminated together (a variable's coordinates, which every row touches alike), the
/// blocks in a fill-reducing order.
#[derive(Debug, Clone, PartialEq)]
pub struct Elimination {
    /// `order[p]` is the column of x at position p.
    pub order: Vec<usize>,
    /// Consecutive ranges of positions, one per block, in elimination order.
    pub blocks: Vec<Range<usize>>,
}

impl Elimination {
    /// Blocks are the runs of consecutive columns that lie in the same row groups; they are
    /// ordered by greedy minimum degree (the summed size of the coupled blocks, each group
    /// coupling all its columns), ties to the lower column, so a dense layout keeps its order.
    pub fn new(s: &Sparsity) -> Elimination {
        let n = s.n_x();
        let mut member: Vec<Vec<usize>> = vec![Vec::new(); n];
        for (k, g) in s.groups().iter().enumerate() {
            for &c in &g.columns {
                member[c].push(k);
            }
        }
        let mut spans: Vec<Range<usize>> = Vec::new();
        for c in 0..n {
            match spans.last_mut() {
                Some(b) if member[b.start] == member[c] => b.end = c + 1,
                _ => spans.push(c..c + 1),
            }
        }
        let nb = spans.len();
        let block_of: Vec<usize> = spans
            .iter()
            .enumerate()
            .flat_map(|(b, r)| r.clone().map(move |_| b))
            .collect();
        let mut adj = vec![false; nb * nb];
        for g in s.groups() {
            for &a in &g.columns {
                for &c in &g.columns {
                    adj[block_of[a] * nb + block_of[c]] = true;
                }
            }
        }
        let mut done = vec![false; nb];
        let mut order = Vec::with_capacity(n);
        let mut blocks = Vec::with_capacity(nb);
        for _ in 0..nb {
            let degree = |v: usize| -> usize {
                (0..nb)
                    .filter(|&u| u != v && !done[u] && adj[v * nb + u])
                    .map(|u| spans[u].len())
                    .sum()
            };
            let v = (0..nb)
                .filter(|&v| !done[v])
                .min_by_key(|&v| (degree(v), v))
                .expect("a block is left");
            done[v] = true;
            blocks.push(order.len()..order.len() + spans[v].len());
            order.extend(spans[v].clone());
            // eliminating v couples all its remaining neighbours
            let nb_of_v: Vec<usize> = (0..nb).filter(|&u| !done[u] && adj[v * nb + u]).collect();
            for &a in &nb_of_v {
                for &c in &nb_of_v {
                    adj[a * nb + c] = true;
                }
            }
        }
        Elimination { order, blocks }
    }

    /// Where each column of x sits in the order.
    pub fn positions(&self) -> Vec<usize> {
        let mut pos = vec![0; self.order.len()];
        for (p, &c) in self.order.iter().enumerate() {
            pos[c] = p;
        }
        pos
    }
}

/// Where the Cholesky factor of a normal matrix can be nonzero: for each column, the runs of
/// consecutive rows below the diagonal, and each row's first column. Worked out once from
/// the row groups (symbolic elimination, fill included), so the numeric factorization
/// computes only entries that can be nonzero, each as one dot product over contiguous
/// memory: a constraint's coordinates sit side by side, so the runs are few and long.
#[derive(Debug, Clone, PartialEq)]
pub struct FactorPattern {
    /// `below[j]`: the rows i > j where L[i][j] may be nonzero.
    below: Vec<Vec<Range<usize>>>,
    /// `first[i]`: the first column where row i of L may be nonzero (i when none is).
    first: Vec<usize>,
}

impl FactorPattern {
    /// The pattern of the factor of `Σ jᵀ j` over `s`'s groups (columns as they are stored,
    /// so a layout in elimination positions gives the factor in that order).
    pub fn of(s: &Sparsity) -> FactorPattern {
        let n = s.n_x();
        let mut nz = vec![false; n * n];
        for g in s.groups() {
            for &a in &g.columns {
                for &b in &g.columns {
                    nz[a.max(b) * n + a.min(b)] = true;
                }
            }
        }
        let mut below = Vec::with_capacity(n);
        let mut rows = Vec::with_capacity(n);
        for k in 0..n {
            rows.clear();
            rows.extend((k + 1..n).filter(|&i| nz[i * n + k]));
            // eliminating k couples every pair of rows below it (the fill)
            for (p, &i) in rows.iter().enumerate() {
                for &j in &rows[..p] {
                    nz[i * n + j] = true;
                }
            }
            let mut runs: Vec<Range<usize>> = Vec::new();
            for &i in &rows {
                match runs.last_mut() {
                    Some(r) if r.end == i => r.end = i + 1,
                    _ => runs.push(i..i + 1),
                }
            }
            below.push(runs);
        }
        let first = (0..n)
            .map(|i| (0..i).find(|&j| nz[i * n + j]).unwrap_or(i))
            .collect();
        FactorPattern { below, first }
    }

    /// Every entry below the diagonal: the pattern of a dense n × n matrix.
    #[cfg(test)]
    pub fn dense(n: usize) -> FactorPattern {
        FactorPattern {
            below: (0..n)
                .map(|j| std::iter::once(j + 1..n).collect())
                .collect(),
            first: vec![0; n],
        }
    }

    /// Entries of the factor below the diagonal that may be nonzero.
    #[cfg(test)]
    pub fn len(&self) -> usize {
        self.below.iter().flatten().map(|r| r.len()).sum()
    }

    fn n(&self) -> usize {
        self.below.len()
    }
}

/// In-place Cholesky factorization of the symmetric positive definite n × n `a` (the lower
/// triangle is read, and holds L afterwards), whose factor's nonzeros lie in `pattern`;
/// `inv` receives the reciprocals of L's diagonal. False when `a` is not positive definite.
///
/// Column by column (left-looking): each entry of the pattern is its matrix entry less one
/// dot product of two finished row prefixes of L. The entries of one column do not depend
/// on each other, so their dot products overlap in the pipeline. Entries outside the
/// pattern are left as they are (zero in a matrix of that pattern).
pub fn cholesky(a: &mut [f64], n: usize, inv: &mut [f64], pattern: &FactorPattern) -> bool {
    assert_eq!(pattern.n(), n, "the pattern is for another size");
    for j in 0..n {
        let fj = pattern.first[j];
        let (head, tail) = a.split_at_mut((j + 1) * n);
        let row_j = &mut head[j * n..];
        let d = row_j[j] - dot(&row_j[fj..j], &row_j[fj..j]);
        if d <= 0.0 || !d.is_finite() {
            return false;
        }
        let d = d.sqrt();
        row_j[j] = d;
        inv[j] = 1.0 / d;
        let (row_j, ij) = (&row_j[..j], inv[j]);
        for r in &pattern.below[j] {
            for i in r.clone() {
                let lo = fj.max(pattern.first[i]);
                let row_i = &mut tail[(i - j - 1) * n..(i - j) * n];
                row_i[j] = (row_i[j] - dot(&row_i[lo..j], &row_j[lo..])) * ij;
            }
        }
    }
    true
}

/// Solves L Lᵀ x = b with the factor and `inv` from [`cholesky`] (of `pattern`); `b` is
/// overwritten by x.
pub fn cholesky_solve(l: &[f64], n: usize, inv: &[f64], pattern: &FactorPattern, b: &mut [f64]) {
    for i in 0..n {
        let lo = pattern.first[i];
        let row = &l[i * n + lo..i * n + i];
        b[i] = (b[i] - dot(row, &b[lo..i])) * inv[i];
    }
    for i in (0..n).rev() {
        b[i] *= inv[i];
        let (xi, lo) = (b[i], pattern.first[i]);
        for (bk, &lik) in b[lo..i].iter_mut().zip(&l[i * n + lo..i * n + i]) {
            *bk -= lik * xi;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::sparsity::RowGroup;
    use super::*;

    /// The full symmetric matrix from the lower triangle `normal_equations` fills.
    fn symmetric(h: &mut [f64], n: usize) {
        for a in 0..n {
            for b in a + 1..n {
                h[a * n + b] = h[b * n + a];
            }
        }
    }

    fn factor_and_solve(a: &mut [f64], n: usize, b: &mut [f64]) -> bool {
        let pattern = FactorPattern::dense(n);
        let mut inv = vec![0.0; n];
        if !cholesky(a, n, &mut inv, &pattern) {
            return false;
        }
        cholesky_solve(a, n, &inv, &pattern, b);
        true
    }

    #[test]
    fn cholesky_solves_a_spd_system() {
        // a = mᵀ m + I for a fixed m
        let m = [1.0, 2.0, 0.5, -1.0, 0.3, 2.0, 0.0, 1.0, -0.7];
        let n = 3;
        let mut a = [0.0; 9];
        let mut g = [0.0; 3];
        let s = Sparsity::dense(3, n);
        let mut scratch = vec![0.0; n * n + n];
        normal_equations(
            &NormalLayout::new(s),
            &m,
            &[1.0, 0.0, 0.0],
            &[true; 3],
            &mut a,
            &mut g,
            &mut scratch,
        );
        symmetric(&mut a, n);
        for i in 0..n {
            a[i * n + i] += 1.0;
        }
        let a0 = a;
        let x_true = [0.3, -1.2, 2.0];
        let mut b = [0.0; 3];
        for i in 0..n {
            b[i] = (0..n).map(|k| a0[i * n + k] * x_true[k]).sum();
        }
        assert!(factor_and_solve(&mut a, n, &mut b));
        for i in 0..n {
            assert!((b[i] - x_true[i]).abs() < 1e-12, "{b:?}");
        }
        // g = mᵀ e1 = first row of m
        assert_eq!(g, [1.0, 2.0, 0.5]);
    }

    #[test]
    fn cholesky_matches_nalgebra_on_a_sparse_28_by_28_system() {
        // rows with a few nonzeros, like constraint Jacobians
        let (n, rows) = (28, 60);
        let mut m = vec![0.0; rows * n];
        for r in 0..rows {
            for k in 0..5 {
                let c = (r * 7 + k * 3) % n;
                m[r * n + c] = ((r * 31 + k * 17) % 23) as f64 / 7.0 - 1.5;
            }
        }
        let res: Vec<f64> = (0..rows).map(|r| (r % 5) as f64 - 2.0).collect();
        let (mut h, mut g) = (vec![0.0; n * n], vec![0.0; n]);
        let s = Sparsity::dense(rows, n);
        let mut scratch = vec![0.0; n * n + n];
        normal_equations(
            &NormalLayout::new(s),
            &m,
            &res,
            &vec![true; rows],
            &mut h,
            &mut g,
            &mut scratch,
        );
        symmetric(&mut h, n);
        let jm = nalgebra::DMatrix::from_row_slice(rows, n, &m);
        let h_ref = jm.transpose() * &jm + nalgebra::DMatrix::identity(n, n) * 0.1;
        let g_ref = jm.transpose() * nalgebra::DVector::from_vec(res);
        for a in 0..n {
            h[a * n + a] += 0.1;
            assert!((g[a] - g_ref[a]).abs() < 1e-12);
            for b in 0..n {
                assert!((h[a * n + b] - h_ref[(a, b)]).abs() < 1e-12);
            }
        }
        let mut x = g.clone();
        assert!(factor_and_solve(&mut h, n, &mut x));
        let x_ref = h_ref.cholesky().unwrap().solve(&g_ref);
        for a in 0..n {
            assert!(
                (x[a] - x_ref[a]).abs() < 1e-10,
                "{a}: {} vs {}",
                x[a],
                x_ref[a]
            );
        }
    }

    #[test]
    fn cholesky_rejects_an_indefinite_matrix() {
        let mut a = [1.0, 2.0, 2.0, 1.0];
        assert!(!factor_and_solve(&mut a, 2, &mut [0.0; 2]));
    }

    /// Rows in three groups over columns {0, 1, 5}, {2, 3} and {5, 4, 2}, stored out of order.
    fn grouped() -> (Sparsity, Vec<f64>, usize) {
        let groups = vec![
            RowGroup {
                rows: 0..3,
                columns: vec![0, 1, 5],
                offset: 4,
            },
            RowGroup {
                rows: 3..5,
                columns: vec![2, 3],
                offset: 0,
            },
            RowGroup {
                rows: 5..7,
                columns: vec![5, 4, 2],
                offset: 13,
            },
        ];
        let s = Sparsity::new(6, 7, groups);
        let values: Vec<f64> = (0..s.len())
            .map(|k| ((k * 37) % 11) as f64 / 3.0 - 1.6)
            .collect();
        (s, values, 6)
    }

    /// The normal equations of every row of `grouped()`, with residuals −1, 0, 1, −1, ….
    fn grouped_normal(s: &Sparsity, values: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let n = s.n_x();
        let r: Vec<f64> = (0..s.n_rows()).map(|k| (k % 3) as f64 - 1.0).collect();
        let (mut h, mut g) = (vec![0.0; n * n], vec![0.0; n]);
        let mut scratch = vec![0.0; 12];
        let all = vec![true; s.n_rows()];
        let layout = NormalLayout::new(s.clone());
        normal_equations(&layout, values, &r, &all, &mut h, &mut g, &mut scratch);
        (h, g)
    }

    #[test]
    fn grouped_normal_equations_match_the_dense_ones_over_active_rows() {
        let (s, values, n) = grouped();
        let rows = s.n_rows();
        let mut dense = vec![0.0; rows * n];
        s.to_dense(&values, &mut dense);
        let r: Vec<f64> = (0..rows).map(|k| k as f64 - 2.5).collect();
        let active = [true, false, true, true, true, false, true];
        let (mut h, mut g) = (vec![0.0; n * n], vec![0.0; n]);
        let mut scratch = vec![0.0; s.max_width().pow(2) + s.max_width()];
        normal_equations(
            &NormalLayout::new(s.clone()),
            &values,
            &r,
            &active,
            &mut h,
            &mut g,
            &mut scratch,
        );
        let dx: Vec<f64> = (0..n).map(|c| c as f64 * 0.3 - 0.7).collect();
        let mut norm2 = 0.0;
        for k in (0..rows).filter(|&k| active[k]) {
            let v: f64 = (0..n).map(|c| dense[k * n + c] * dx[c]).sum();
            norm2 += v * v;
        }
        assert!((active_norm2(&s, &values, &active, &dx) - norm2).abs() < 1e-12);
        for a in 0..n {
            let ga: f64 = (0..rows)
                .filter(|&k| active[k])
                .map(|k| dense[k * n + a] * r[k])
                .sum();
            assert!((g[a] - ga).abs() < 1e-12, "g[{a}] {} vs {ga}", g[a]);
            for b in 0..n {
                let hab: f64 = (0..rows)
                    .filter(|&k| active[k])
                    .map(|k| dense[k * n + a] * dense[k * n + b])
                    .sum();
                let want = if b <= a { hab } else { 0.0 };
                assert!((h[a * n + b] - want).abs() < 1e-12, "h[{a}][{b}]");
            }
        }
    }

    #[test]
    fn the_factor_pattern_holds_every_nonzero_and_factors_like_the_dense_one() {
        let (s, values, n) = grouped();
        let (mut h, _) = grouped_normal(&s, &values);
        for a in 0..n {
            h[a * n + a] += 0.5;
        }
        let pattern = FactorPattern::of(&s);
        // columns {0, 1, 5}, {2, 3}, {5, 4, 2}: 1-0, 5-0, 5-1, 3-2, 5-2, 4-2, 5-4, and the
        // fill 4-3 and 5-3 from eliminating 2
        assert_eq!(pattern.len(), 9);
        let (mut sparse, mut dense) = (h.clone(), h.clone());
        let mut inv = vec![0.0; n];
        assert!(cholesky(&mut sparse, n, &mut inv, &pattern));
        assert!(cholesky(&mut dense, n, &mut inv, &FactorPattern::dense(n)));
        for i in 0..n {
            for j in 0..=i {
                let (a, b) = (sparse[i * n + j], dense[i * n + j]);
                assert!((a - b).abs() < 1e-12, "L[{i}][{j}]: {a} vs {b}");
                let listed = i == j || pattern.below[j].iter().any(|r| r.contains(&i));
                assert!(
                    listed || b == 0.0,
                    "L[{i}][{j}] = {b} lies outside the pattern"
                );
            }
        }
    }

    #[test]
    fn factoring_in_the_elimination_order_solves_the_system() {
        let (s, values, n) = grouped();
        let e = Elimination::new(&s);
        let mut sorted = e.order.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..n).collect::<Vec<_>>());
        let pos = e.positions();
        assert!((0..n).all(|c| e.order[pos[c]] == c));
        let (mut h, g) = grouped_normal(&s, &values);
        symmetric(&mut h, n);
        let mut l = vec![0.0; n * n];
        for a in 0..n {
            for b in 0..n {
                l[a * n + b] = h[e.order[a] * n + e.order[b]] + if a == b { 0.1 } else { 0.0 };
            }
        }
        let mut y: Vec<f64> = e.order.iter().map(|&c| g[c]).collect();
        assert!(factor_and_solve(&mut l, n, &mut y));
        let hm =
            nalgebra::DMatrix::from_row_slice(n, n, &h) + nalgebra::DMatrix::identity(n, n) * 0.1;
        let x_ref = hm
            .cholesky()
            .unwrap()
            .solve(&nalgebra::DVector::from_vec(g.clone()));
        for (k, &c) in e.order.iter().enumerate() {
            assert!((y[k] - x_ref[c]).abs() < 1e-10, "column {c}");
        }
    }

    #[test]
    fn minimum_degree_eliminates_the_leaves_of_a_star_first() {
        let group = |c: usize| RowGroup {
            rows: c - 1..c,
            columns: vec![0, c],
            offset: 2 * (c - 1),
        };
        let s = Sparsity::new(4, 3, vec![group(1), group(2), group(3)]);
        let e = Elimination::new(&s);
        // the hub (degree 3) waits until it ties with the last leaf
        assert_eq!(e.order, [1, 2, 0, 3]);
        assert_eq!(e.blocks, [0..1, 1..2, 2..3, 3..4]);
        // a dense layout is one block in its own order
        let e = Elimination::new(&Sparsity::dense(2, 4));
        assert_eq!(e.order, [0, 1, 2, 3]);
        assert_eq!((e.blocks.len(), e.blocks[0].clone()), (1, 0..4));
    }
}
