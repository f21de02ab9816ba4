//! Small dense linear algebra on preallocated row-major buffers (no allocation).

/// `h = jᵀ j` (n × n, upper and lower filled) and `g = jᵀ r`, over the rows where
/// `active[row]` holds. `j` is row-major rows × n.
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
    for (row, (&ri, &on)) in r.iter().zip(active).enumerate() {
        if !on {
            continue;
        }
        let jr = &j[row * n..(row + 1) * n];
        for a in 0..n {
            let ja = jr[a];
            if ja == 0.0 {
                continue;
            }
            g[a] += ja * ri;
            let ha = &mut h[a * n..(a + 1) * n];
            for b in a..n {
                ha[b] += ja * jr[b];
            }
        }
    }
    for a in 0..n {
        for b in 0..a {
            h[a * n + b] = h[b * n + a];
        }
    }
}

/// In-place Cholesky factorization of the symmetric positive definite n × n `a` (lower
/// triangle holds L afterwards). False when `a` is not positive definite.
pub fn cholesky(a: &mut [f64], n: usize) -> bool {
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= a[j * n + k] * a[j * n + k];
        }
        if d <= 0.0 || !d.is_finite() {
            return false;
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        for i in j + 1..n {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = s / d;
        }
    }
    true
}

/// Solves L Lᵀ x = b with the factor from [`cholesky`]; `b` is overwritten by x.
pub fn cholesky_solve(l: &[f64], n: usize, b: &mut [f64]) {
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i * n + k] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= l[k * n + i] * b[k];
        }
        b[i] = s / l[i * n + i];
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
    fn cholesky_rejects_an_indefinite_matrix() {
        let mut a = [1.0, 2.0, 2.0, 1.0];
        assert!(!cholesky(&mut a, 2));
    }
}
