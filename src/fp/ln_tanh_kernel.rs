//! CubeCL kernels of [`super::ln_tanh`]: `y = tanh(LayerNorm(x))` over the last axis, one
//! thread per row (rows `R`, width `D`; every index through the tensor's strides).
//!
//! Layouts: `x, y, dy, dx, du, dux: [R, D]`, `gamma, beta: [D]`, `mean, rstd: [R]`.

use cubecl::prelude::*;

/// Forward: per row `μ = mean(x)`, `σ² = mean((x − μ)²)` (two passes, as Burn's
/// `layer_norm`), `ρ = 1 / √(σ² + ε)`, `y = tanh((x − μ) ρ γ + β)`; saves `μ`, `ρ`.
#[cube(launch)]
#[allow(clippy::too_many_arguments)]
pub fn ln_tanh_forward<F: Float>(
    x: &Tensor<F>,
    gamma: &Tensor<F>,
    beta: &Tensor<F>,
    y: &mut Tensor<F>,
    mean: &mut Tensor<F>,
    rstd: &mut Tensor<F>,
    rows: usize,
    width: usize,
    eps: f32,
) {
    let r = ABSOLUTE_POS;
    if r >= rows {
        terminate!();
    }
    let xr = r * x.stride(0);
    let xc = x.stride(1);
    let mut sum = F::new(0.0);
    for j in 0..width {
        sum += x[xr + j * xc];
    }
    let mu = sum / F::cast_from(width);
    let mut sq = F::new(0.0);
    for j in 0..width {
        let c = x[xr + j * xc] - mu;
        sq += c * c;
    }
    let rho = F::new(1.0) / F::sqrt(sq / F::cast_from(width) + F::cast_from(eps));
    let yr = r * y.stride(0);
    let yc = y.stride(1);
    for j in 0..width {
        let a = (x[xr + j * xc] - mu) * rho * gamma[j * gamma.stride(0)] + beta[j * beta.stride(0)];
        y[yr + j * yc] = F::tanh(a);
    }
    mean[r * mean.stride(0)] = mu;
    rstd[r * rstd.stride(0)] = rho;
}

/// Backward: with `u = dy (1 − y²)` (the gradient at the LayerNorm output), `x̂ = (x − μ) ρ`,
/// `g = u γ`: `dx = ρ (g − mean(g) − x̂ mean(g x̂))`; writes `du = u` and `dux = u x̂`, whose sums
/// over rows are `dβ` and `dγ`.
#[cube(launch)]
#[allow(clippy::too_many_arguments)]
pub fn ln_tanh_backward<F: Float>(
    x: &Tensor<F>,
    gamma: &Tensor<F>,
    y: &Tensor<F>,
    mean: &Tensor<F>,
    rstd: &Tensor<F>,
    dy: &Tensor<F>,
    dx: &mut Tensor<F>,
    du: &mut Tensor<F>,
    dux: &mut Tensor<F>,
    rows: usize,
    width: usize,
) {
    let r = ABSOLUTE_POS;
    if r >= rows {
        terminate!();
    }
    let mu = mean[r * mean.stride(0)];
    let rho = rstd[r * rstd.stride(0)];
    let one = F::new(1.0);
    let mut sum_g = F::new(0.0);
    let mut sum_gx = F::new(0.0);
    for j in 0..width {
        let yv = y[r * y.stride(0) + j * y.stride(1)];
        let u = dy[r * dy.stride(0) + j * dy.stride(1)] * (one - yv * yv);
        let xh = (x[r * x.stride(0) + j * x.stride(1)] - mu) * rho;
        let g = u * gamma[j * gamma.stride(0)];
        sum_g += g;
        sum_gx += g * xh;
        du[r * du.stride(0) + j * du.stride(1)] = u;
        dux[r * dux.stride(0) + j * dux.stride(1)] = u * xh;
    }
    let w = F::cast_from(width);
    let mg = sum_g / w;
    let mgx = sum_gx / w;
    for j in 0..width {
        let u = du[r * du.stride(0) + j * du.stride(1)];
        let xh = (x[r * x.stride(0) + j * x.stride(1)] - mu) * rho;
        let g = u * gamma[j * gamma.stride(0)];
        dx[r * dx.stride(0) + j * dx.stride(1)] = rho * (g - mg - xh * mgx);
    }
}
