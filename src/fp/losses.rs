//! The losses and closed-form inferences of FB and HILP, written as the spec writes them
//! (`algorithms.md` §5.2, §7, §8), as free functions so they can be checked by hand.

use burn::tensor::Tensor;
use burn::tensor::backend::Backend;

/// Mean over the off-diagonal entries of a square matrix `m: [N, N]` (`N(N−1)` entries).
pub fn offdiag_mean<B: Backend>(m: Tensor<B, 2>) -> Tensor<B, 1> {
    let [n, _] = m.dims();
    let eye = Tensor::<B, 2>::eye(n, &m.device());
    let off = eye.neg().add_scalar(1.0);
    (m * off).sum().div_scalar((n * (n - 1)) as f64)
}

/// Mean of the diagonal of `m: [N, N]`.
pub fn diag_mean<B: Backend>(m: Tensor<B, 2>) -> Tensor<B, 1> {
    let [n, _] = m.dims();
    let eye = Tensor::<B, 2>::eye(n, &m.device());
    (m * eye).sum().div_scalar(n as f64)
}

/// The parts of the FB loss of one head.
#[derive(Debug, Clone)]
pub struct FbLossTerms<B: Backend> {
    /// `½ · mean_{i≠j} (M_ij − γ_i·M̄_ij)²`.
    pub offdiag: Tensor<B, 1>,
    /// `mean_i M_ii`.
    pub diag: Tensor<B, 1>,
}

/// One head's FB loss terms (§5.2): `M = F Bᵀ` with `f: [N, d]`, `b: [N, d]`, the target
/// `m_target: [N, N]` (no gradient) and per-row discounts `gamma: [N, 1]` (`0.98·discount_i`).
/// The head's loss is `offdiag − diag`.
pub fn fb_head_terms<B: Backend>(
    f: Tensor<B, 2>,
    b: Tensor<B, 2>,
    m_target: Tensor<B, 2>,
    gamma: Tensor<B, 2>,
) -> FbLossTerms<B> {
    let m = f.matmul(b.transpose());
    let diff = m.clone() - m_target * gamma;
    FbLossTerms {
        offdiag: offdiag_mean(diff.powi_scalar(2)).mul_scalar(0.5),
        diag: diag_mean(m),
    }
}

/// The orthonormality loss of B (§5.2): `mean_{i≠j} (B_iᵀB_j)² − 2·mean_i B_iᵀB_i`, `b: [N, d]`.
pub fn ortho_loss<B: Backend>(b: Tensor<B, 2>) -> Tensor<B, 1> {
    let cov = b.clone().matmul(b.transpose());
    offdiag_mean(cov.clone().powi_scalar(2)) - diag_mean(cov).mul_scalar(2.0)
}

/// Scales every row of `x: [N, d]` to norm `√d` (rows of norm below 1e-12 are divided by
/// 1e-12, as PyTorch's `F.normalize`).
pub fn sphere_normalize<B: Backend>(x: Tensor<B, 2>) -> Tensor<B, 2> {
    let [_, d] = x.dims();
    let norm = x.clone().powi_scalar(2).sum_dim(1).sqrt().clamp_min(1e-12);
    x.div(norm).mul_scalar((d as f64).sqrt())
}

/// FB's z-inference from reward-labelled goals (§8): `z = √d · normalise(mean_i r_i·B(g_i))`,
/// with `b: [n, d]` the backward embeddings of the goals and `r: [n, 1]` their rewards.
/// Returns `[1, d]`.
pub fn fb_infer_z<B: Backend>(b: Tensor<B, 2>, r: Tensor<B, 2>) -> Tensor<B, 2> {
    sphere_normalize((b * r).mean_dim(0))
}

/// HILP's least-squares z-inference (§7.3): `z = argmin ‖Φ z − r‖²` with `phi: [n, d]` and
/// `r: [n, 1]`, solved through the normal equations `(ΦᵀΦ + εI) z = Φᵀr` (ε = 1e-6·trace/d for
/// conditioning) on the CPU in f64, then `z ← √d·z/‖z‖`. Returns `[1, d]`.
pub fn hilp_infer_z<B: Backend>(phi: Tensor<B, 2>, r: Tensor<B, 2>) -> Tensor<B, 2> {
    let [n, d] = phi.dims();
    let device = phi.device();
    let p: Vec<f32> = phi
        .into_data()
        .convert::<f32>()
        .into_vec()
        .unwrap_or_default();
    let rv: Vec<f32> = r
        .into_data()
        .convert::<f32>()
        .into_vec()
        .unwrap_or_default();
    let z = least_squares(&p, &rv, n, d);
    let t = Tensor::<B, 1>::from_floats(z.as_slice(), &device).reshape([1, d]);
    sphere_normalize(t)
}

/// Solves `min ‖A z − r‖²` for `A: [n, d]` row-major by Cholesky on the regularised normal
/// equations, in f64.
pub fn least_squares(a: &[f32], r: &[f32], n: usize, d: usize) -> Vec<f32> {
    let mut ata = vec![0.0f64; d * d];
    let mut atr = vec![0.0f64; d];
    for i in 0..n {
        let row = &a[i * d..(i + 1) * d];
        for j in 0..d {
            atr[j] += row[j] as f64 * r[i] as f64;
            for k in 0..=j {
                ata[j * d + k] += row[j] as f64 * row[k] as f64;
            }
        }
    }
    let trace: f64 = (0..d).map(|j| ata[j * d + j]).sum();
    let eps = 1e-9 * (trace / d as f64).max(1e-30);
    for j in 0..d {
        ata[j * d + j] += eps;
        for k in 0..j {
            ata[k * d + j] = ata[j * d + k];
        }
    }
    // Cholesky: ata = L Lᵀ.
    let mut l = vec![0.0f64; d * d];
    for j in 0..d {
        let mut s = ata[j * d + j];
        for k in 0..j {
            s -= l[j * d + k] * l[j * d + k];
        }
        let djj = s.max(1e-300).sqrt();
        l[j * d + j] = djj;
        for i in j + 1..d {
            let mut s = ata[i * d + j];
            for k in 0..j {
                s -= l[i * d + k] * l[j * d + k];
            }
            l[i * d + j] = s / djj;
        }
    }
    let mut y = vec![0.0f64; d];
    for i in 0..d {
        let mut s = atr[i];
        for k in 0..i {
            s -= l[i * d + k] * y[k];
        }
        y[i] = s / l[i * d + i];
    }
    let mut z = vec![0.0f64; d];
    for i in (0..d).rev() {
        let mut s = y[i];
        for k in i + 1..d {
            s -= l[k * d + i] * z[k];
        }
        z[i] = s / l[i * d + i];
    }
    z.into_iter().map(|v| v as f32).collect()
}
