//! Where a Jacobian's nonzero entries can be: rows grouped by the columns they touch.
//!
//! A constraint involves a few variables, so its rows share a short list of columns. Storing
//! each group row-major over its own columns keeps the evaluation from zeroing and copying
//! full rows, and lets the normal equations work on small dense blocks.

use std::ops::Range;

/// Consecutive rows that may be nonzero only in `columns`.
#[derive(Debug, Clone, PartialEq)]
pub struct RowGroup {
    pub rows: Range<usize>,
    /// Column of x of each stored column (distinct).
    pub columns: Vec<usize>,
    /// Where the group's `rows.len() × columns.len()` values start, row-major.
    pub offset: usize,
}

impl RowGroup {
    pub fn width(&self) -> usize {
        self.columns.len()
    }

    /// The stored entries of `row` (a row of this group) within `values`.
    pub fn row<'v>(&self, values: &'v [f64], row: usize) -> &'v [f64] {
        let w = self.width();
        let at = self.offset + (row - self.rows.start) * w;
        &values[at..at + w]
    }
}

/// The layout of a Jacobian with `n_rows` rows over `n_x` columns: every row belongs to
/// exactly one group, and entries outside a row's group columns are zero.
#[derive(Debug, Clone, PartialEq)]
pub struct Sparsity {
    n_x: usize,
    n_rows: usize,
    groups: Vec<RowGroup>,
    len: usize,
}

impl Sparsity {
    /// Checks that the groups cover every row once, name distinct columns below `n_x`, and
    /// store their values without overlap.
    pub fn new(n_x: usize, n_rows: usize, groups: Vec<RowGroup>) -> Sparsity {
        let mut covered = vec![false; n_rows];
        let mut spans: Vec<Range<usize>> = Vec::new();
        for g in &groups {
            for r in g.rows.clone() {
                assert!(r < n_rows && !covered[r], "row {r} is in no or two groups");
                covered[r] = true;
            }
            let mut seen = vec![false; n_x];
            for &c in &g.columns {
                assert!(c < n_x && !seen[c], "column {c} repeated or out of range");
                seen[c] = true;
            }
            let span = g.offset..g.offset + g.rows.len() * g.width();
            if !span.is_empty() {
                spans.push(span);
            }
        }
        assert!(covered.iter().all(|&c| c), "a row belongs to no group");
        spans.sort_by_key(|s| s.start);
        assert!(
            spans.windows(2).all(|w| w[0].end <= w[1].start),
            "groups overlap in storage"
        );
        let len = spans.last().map_or(0, |s| s.end);
        Sparsity {
            n_x,
            n_rows,
            groups,
            len,
        }
    }

    /// Every row over every column, row-major `n_rows × n_x` (the default layout).
    pub fn dense(n_rows: usize, n_x: usize) -> Sparsity {
        let group = RowGroup {
            rows: 0..n_rows,
            columns: (0..n_x).collect(),
            offset: 0,
        };
        Sparsity::new(n_x, n_rows, vec![group])
    }

    pub fn n_x(&self) -> usize {
        self.n_x
    }

    pub fn n_rows(&self) -> usize {
        self.n_rows
    }

    pub fn groups(&self) -> &[RowGroup] {
        &self.groups
    }

    /// Number of stored values.
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Widest group (columns).
    pub fn max_width(&self) -> usize {
        self.groups.iter().map(RowGroup::width).max().unwrap_or(0)
    }

    /// The full row-major `n_rows × n_x` matrix of stored `values`.
    pub fn to_dense(&self, values: &[f64], dense: &mut [f64]) {
        let n = self.n_x;
        dense.fill(0.0);
        for g in &self.groups {
            for r in g.rows.clone() {
                for (&c, &v) in g.columns.iter().zip(g.row(values, r)) {
                    dense[r * n + c] = v;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn groups_scatter_to_the_dense_matrix() {
        // rows 0-1 on columns 3 and 0; row 2 on column 1, stored first
        let s = Sparsity::new(
            4,
            3,
            vec![
                RowGroup {
                    rows: 0..2,
                    columns: vec![3, 0],
                    offset: 1,
                },
                RowGroup {
                    rows: 2..3,
                    columns: vec![1],
                    offset: 0,
                },
            ],
        );
        assert_eq!((s.len(), s.max_width()), (5, 2));
        let mut dense = vec![9.0; 12];
        s.to_dense(&[5.0, 1.0, 2.0, 3.0, 4.0], &mut dense);
        assert_eq!(
            dense,
            [2.0, 0.0, 0.0, 1.0, 4.0, 0.0, 0.0, 3.0, 0.0, 5.0, 0.0, 0.0]
        );
    }

    #[test]
    #[should_panic(expected = "no group")]
    fn a_row_outside_every_group_is_refused() {
        let g = RowGroup {
            rows: 0..1,
            columns: vec![0],
            offset: 0,
        };
        Sparsity::new(1, 2, vec![g]);
    }
}
