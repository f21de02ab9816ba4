//! Small dense linear algebra on preallocated row-major buffers (no allocation).

/// `h = jᵀ j` (n × n, upper and lower filled) and `g = jᵀ r`, over the rows where
/// `active[row]` holds. `j` is row-major rows × n. Each row touches only the span between
/// its first and last nonzero entry (a constraint involves few variables).
pub fn normal_equations(
    j: &[f64],
    r: &[f64],
    active: &[bool],
    n: usize,
    h: &mut [f64],
    g: &mut [f64],
) {
    h.fill(0.0);
    g.fill(0.0);
    for (jr, (&ri, &on)) in j.chunks_exact(n).zip(r.iter().zip(active)) {
        if !on {
            continue;
        }
        let Some(lo) = jr.iter().position(|&v| v != 0.0) else {
            continue;
        };
        let hi = n - jr.iter().rev().position(|&v| v != 0.0).unwrap_or(0);
        for a in lo..hi {
            let ja = jr[a];
            if ja == 0.0 {
                continue;
            }
            g[a] += ja * ri;
            let ha = &mut h[a * n + a..a * n + hi];
            for (hb, &jb) in ha.iter_mut().zip(&jr[a..hi]) {
                *hb += ja * jb;
            }
        }
    }
    for a in 0..n {
        for b in 0..a {
            h[a * n + b] = h[b * n + a];
        }
    }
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

/// In-place Cholesky factorization of the symmetric positive definite n × n `a` (lower
/// triangle holds L afterwards). False when `a` is not positive definite.
///
/// Right-looking: after each pivot the trailing rows are updated by independent axpys, which
/// keeps the divisions and square roots off the critical path.
pub fn cholesky(a: &mut [f64], n: usize) -> bool {
    let mut col = [0.0f64; 64];
    let mut col_heap = Vec::new();
    let col: &mut [f64] = if n <= col.len() {
        &mut col[..n]
    } else {
        col_heap.resize(n, 0.0);
        &mut col_heap
    };
    for k in 0..n {
        let d = a[k * n + k];
        if d <= 0.0 || !d.is_finite() {
            return false;
        }
        let d = d.sqrt();
        a[k * n + k] = d;
        let inv = 1.0 / d;
        for i in k + 1..n {
            a[i * n + k] *= inv;
            col[i] = a[i * n + k];
        }
        for i in k + 1..n {
            let lik = col[i];
            if lik == 0.0 {
                continue; // no coupling (yet) between these variables
            }
            let row = &mut a[i * n + k + 1..i * n + i + 1];
            for (v, &c) in row.iter_mut().zip(&col[k + 1..=i]) {
                *v -= lik * c;
            }
        }
    }
    true
}

/// Solves L Lᵀ x = b with the factor from [`cholesky`]; `b` is overwritten by x.
pub fn cholesky_solve(l: &[f64], n: usize, b: &mut [f64]) {
    for i in 0..n {
        let row = &l[i * n..i * n + i];
        b[i] = (b[i] - dot(row, &b[..i])) / l[i * n + i];
    }
    for i in (0..n).rev() {
        b[i] /= l[i * n + i];
        let xi = b[i];
        for (bk, &lik) in b[..i].iter_mut().zip(&l[i * n..i * n + i]) {
            *bk -= lik * xi;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_solves_a_spd_system() {
        // a = mᵀ m + I for a fixed m
        let m = [1.0, 2.0, 0.5, -1.0, 0.3, 2.0, 0.0, 1.0, -0.7];
        let n = 3;
        let mut a = [0.0; 9];
        let mut g = [0.0; 3];
        normal_equations(&m, &[1.0, 0.0, 0.0], &[true; 3], n, &mut a, &mut g);
        for i in 0..n {
            a[i * n + i] += 1.0;
        }
        let a0 = a;
        let x_true = [0.3, -1.2, 2.0];
        let mut b = [0.0; 3];
        for i in 0..n {
            b[i] = (0..n).map(|k| a0[i * n + k] * x_true[k]).sum();
        }
        assert!(cholesky(&mut a, n));
        cholesky_solve(&a, n, &mut b);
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
        normal_equations(&m, &res, &vec![true; rows], n, &mut h, &mut g);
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
        assert!(cholesky(&mut h, n));
        cholesky_solve(&h, n, &mut x);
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
        assert!(!cholesky(&mut a, 2));
    }
}
