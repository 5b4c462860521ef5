//! Small dense kernels that work in caller-provided buffers.
//!
//! Why not nalgebra's decompositions here: they take their matrix by value and return new
//! storage, which allocates on every control tick for dynamically sized matrices. The NR update
//! solves one k x k system per tick (k = number of outputs, usually 1-3), so a straightforward
//! in-place LU / Cholesky on row-major slices is both allocation-free and faster. Fits and model
//! precomputation (once per model) use nalgebra.
//!
//! Every routine reports failure as a value (`Option` / `bool`), never panics on numbers.

use nalgebra::{DMatrix, DMatrixView, Dyn};

/// Solve `a x = b` in place by LU with partial pivoting. `a` is n x n row-major and is
/// destroyed; `b` (length n) becomes `x`. Returns the ratio `min |pivot| / max |pivot|` (a cheap
/// conditioning indicator, 0 for an exactly singular matrix) or `None` if a pivot is zero or
/// non-finite.
pub fn lu_solve_in_place(a: &mut [f64], b: &mut [f64], n: usize) -> Option<f64> {
    debug_assert!(a.len() >= n * n && b.len() >= n);
    let mut pmin = f64::INFINITY;
    let mut pmax = 0.0f64;
    for k in 0..n {
        // pivot search
        let mut p = k;
        let mut best = a[k * n + k].abs();
        for i in k + 1..n {
            let v = a[i * n + k].abs();
            if v > best {
                best = v;
                p = i;
            }
        }
        if best == 0.0 || !best.is_finite() {
            return None;
        }
        if p != k {
            for j in 0..n {
                a.swap(k * n + j, p * n + j);
            }
            b.swap(k, p);
        }
        pmin = pmin.min(best);
        pmax = pmax.max(best);
        let piv = a[k * n + k];
        for i in k + 1..n {
            let l = a[i * n + k] / piv;
            if l != 0.0 {
                for j in k + 1..n {
                    a[i * n + j] -= l * a[k * n + j];
                }
                b[i] -= l * b[k];
            }
        }
    }
    for k in (0..n).rev() {
        let mut s = b[k];
        for j in k + 1..n {
            s -= a[k * n + j] * b[j];
        }
        b[k] = s / a[k * n + k];
    }
    if b[..n].iter().all(|v| v.is_finite()) {
        Some(pmin / pmax)
    } else {
        None
    }
}

/// Solve `a x = b` in place for symmetric positive definite `a` (n x n row-major, destroyed) by
/// Cholesky. Returns `false` if `a` is not numerically positive definite.
pub fn cholesky_solve_in_place(a: &mut [f64], b: &mut [f64], n: usize) -> bool {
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
    // forward: L y = b
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= a[i * n + k] * b[k];
        }
        b[i] = s / a[i * n + i];
    }
    // backward: L^T x = y
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= a[k * n + i] * b[k];
        }
        b[i] = s / a[i * n + i];
    }
    b[..n].iter().all(|v| v.is_finite())
}

/// `A^k` by repeated squaring.
pub fn matrix_power(a: &DMatrix<f64>, mut k: usize) -> DMatrix<f64> {
    let n = a.nrows();
    let mut result = DMatrix::identity(n, n);
    let mut base = a.clone();
    while k > 0 {
        if k & 1 == 1 {
            result = &result * &base;
        }
        k >>= 1;
        if k > 0 {
            base = &base * &base;
        }
    }
    result
}

/// Principal matrix logarithm by inverse scaling and squaring: take square roots (Denman-Beavers)
/// until `X` is close to `I`, then sum the series of `log(I + E)`, and scale back.
/// Returns `None` when no real principal logarithm is found (eigenvalues on the closed negative
/// real axis or iteration failure): the matrix log of a real matrix need not be real.
pub fn logm(a: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let n = a.nrows();
    if n != a.ncols() || !a.iter().all(|v| v.is_finite()) {
        return None;
    }
    let eye = DMatrix::<f64>::identity(n, n);
    let mut x = a.clone();
    let mut s = 0u32;
    while (&x - &eye).norm() > 0.25 {
        x = sqrtm_db(&x)?;
        s += 1;
        if s > 60 {
            return None;
        }
    }
    // log(I + E) = E - E^2/2 + E^3/3 - ...,  ||E|| <= 0.25 so 40 terms reach 1e-24.
    let e = &x - &eye;
    let mut term = e.clone();
    let mut sum = e.clone();
    for k in 2..60 {
        term = &term * &e;
        let sign = if k % 2 == 0 { -1.0 } else { 1.0 };
        let add = &term * (sign / k as f64);
        let small = add.norm() <= 1e-18 * sum.norm().max(1e-300);
        sum += add;
        if small {
            break;
        }
    }
    let out = sum * 2f64.powi(s as i32);
    out.iter().all(|v| v.is_finite()).then_some(out)
}

/// Principal square root by the Denman-Beavers iteration; `None` if it does not converge.
fn sqrtm_db(a: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let n = a.nrows();
    let mut y = a.clone();
    let mut z = DMatrix::<f64>::identity(n, n);
    for _ in 0..100 {
        let yi = y.clone().try_inverse()?;
        let zi = z.clone().try_inverse()?;
        let y_next = (&y + &zi) * 0.5;
        let z_next = (&z + &yi) * 0.5;
        let delta = (&y_next - &y).norm() / y_next.norm().max(1e-300);
        y = y_next;
        z = z_next;
        if delta < 1e-14 {
            let check = (&y * &y - a).norm() / a.norm().max(1e-300);
            return (check < 1e-8).then_some(y);
        }
    }
    None
}

/// 2-norm condition number from singular values; infinity if singular.
pub fn condition_number(a: &DMatrix<f64>) -> f64 {
    let sv = a.clone().singular_values();
    let max = sv.iter().cloned().fold(0.0, f64::max);
    let min = sv.iter().cloned().fold(f64::INFINITY, f64::min);
    if min > 0.0 {
        max / min
    } else {
        f64::INFINITY
    }
}

/// The sum of outer products of rows, `S = sum_k r_k r_k^T` (q x q), built a block of rows at a
/// time as one matrix product: nalgebra's `gemm` on dynamically sized matrices is
/// matrixmultiply's, which picks AVX / FMA kernels at run time. One rank-one update per row,
/// as the fit did before, was 7% of the crane's offline KNR run; a block's product is a few
/// tenths of that. A block (`BLOCK` rows) is the only buffer, so memory does not grow with
/// the data.
pub struct Gram {
    q: usize,
    /// Rows of the current block, row `k` at `[k q, (k + 1) q)`.
    rows: Vec<f64>,
    /// Rows in the current block.
    len: usize,
    sum: DMatrix<f64>,
}

impl Gram {
    /// Rows per block.
    const BLOCK: usize = 256;

    /// An empty sum of rows of length `q`.
    pub fn new(q: usize) -> Self {
        Self {
            q,
            rows: vec![0.0; Self::BLOCK * q],
            len: 0,
            sum: DMatrix::zeros(q, q),
        }
    }

    /// The next row to fill (length q); it counts in the sum from now on.
    pub fn next_row(&mut self) -> &mut [f64] {
        if self.len == Self::BLOCK {
            self.flush();
        }
        let q = self.q;
        self.len += 1;
        &mut self.rows[(self.len - 1) * q..self.len * q]
    }

    fn flush(&mut self) {
        let (q, len) = (self.q, self.len);
        if len == 0 {
            return;
        }
        let data = &self.rows[..len * q];
        // the block as q x len (column k is row k) and as its transpose, len x q, both views
        // of the same rows
        let r = DMatrixView::<f64, Dyn, Dyn>::from_slice_with_strides(data, q, len, 1, q);
        let rt = DMatrixView::<f64, Dyn, Dyn>::from_slice_with_strides(data, len, q, q, 1);
        self.sum.gemm(1.0, &r, &rt, 1.0);
        self.len = 0;
    }

    /// The sum over every row given.
    pub fn finish(mut self) -> DMatrix<f64> {
        self.flush();
        self.sum
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The blocked sum is the plain sum of outer products (to rounding), for counts below,
    /// at and across the block size, and an empty sum is zero.
    #[test]
    fn gram_by_blocks_is_the_sum_of_outer_products() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for (q, count) in [(1, 1), (3, 255), (7, 256), (19, 257), (10, 2000), (4, 0)] {
            let rows: Vec<Vec<f64>> = (0..count)
                .map(|_| (0..q).map(|_| rng.random_range(-2.0..2.0)).collect())
                .collect();
            let mut gram = Gram::new(q);
            for r in &rows {
                gram.next_row().copy_from_slice(r);
            }
            let got = gram.finish();
            for i in 0..q {
                for j in 0..q {
                    let want: f64 = rows.iter().map(|r| r[i] * r[j]).sum();
                    let tol = 1e-12 * (1.0 + rows.iter().map(|r| (r[i] * r[j]).abs()).sum::<f64>());
                    assert!(
                        (got[(i, j)] - want).abs() <= tol,
                        "q {q} count {count} ({i}, {j})"
                    );
                }
            }
        }
    }

    #[test]
    fn lu_and_cholesky_solve_random_systems() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for n in 1..7 {
            for _ in 0..50 {
                let m = DMatrix::<f64>::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0));
                let spd = &m * m.transpose() + DMatrix::identity(n, n) * 0.1;
                let x = DMatrix::<f64>::from_fn(n, 1, |_, _| rng.random_range(-1.0..1.0));
                for (mat, chol) in [(&m, false), (&spd, true)] {
                    let b = mat * &x;
                    let mut a: Vec<f64> = (0..n * n).map(|k| mat[(k / n, k % n)]).collect();
                    let mut bb: Vec<f64> = b.iter().copied().collect();
                    let ok = if chol {
                        cholesky_solve_in_place(&mut a, &mut bb, n)
                    } else {
                        lu_solve_in_place(&mut a, &mut bb, n).is_some()
                    };
                    assert!(ok);
                    let cond = condition_number(mat);
                    for i in 0..n {
                        assert!((bb[i] - x[i]).abs() < 1e-12 * cond.max(1.0));
                    }
                }
            }
        }
    }

    #[test]
    fn singular_systems_are_reported() {
        let mut a = vec![1.0, 2.0, 2.0, 4.0];
        let mut b = vec![1.0, 2.0];
        assert!(lu_solve_in_place(&mut a, &mut b, 2).is_none());
        let mut a = vec![1.0, 2.0, 2.0, 4.0];
        assert!(!cholesky_solve_in_place(&mut a, &mut b, 2));
        let mut a = vec![f64::NAN, 0.0, 0.0, 1.0];
        assert!(lu_solve_in_place(&mut a, &mut b, 2).is_none());
    }

    #[test]
    fn logm_inverts_exp() {
        let a = DMatrix::from_row_slice(3, 3, &[-0.5, 1.0, 0.0, -1.0, -0.2, 0.3, 0.0, 0.1, -1.0])
            * 0.01;
        let e = a.clone().exp();
        let l = logm(&e).unwrap();
        assert!((l - a).norm() < 1e-12);
        // negative real eigenvalue: no real log
        let neg = DMatrix::from_row_slice(2, 2, &[-1.0, 0.0, 0.0, 2.0]);
        assert!(logm(&neg).is_none());
    }

    #[test]
    fn matrix_power_matches_repeated_product() {
        let a = DMatrix::from_row_slice(2, 2, &[0.9, 0.1, -0.2, 1.01]);
        let mut p = DMatrix::identity(2, 2);
        for k in 0..20 {
            assert!((matrix_power(&a, k) - &p).norm() < 1e-12);
            p = &p * &a;
        }
    }
}
