//! CubeCL kernels of [`super`]: one thread per element, every tensor indexed through its own
//! shape and strides (CubeCL's allocator pads rows, and gradients may arrive as strided views).

use cubecl::prelude::*;

use crate::cube::offset;

/// One Adam step of one parameter tensor of `len` elements, Burn's arithmetic:
/// `g ← clamp(g, −c, c)` (when `clip == 1`),
/// `m ← β₁ m + (1 − β₁) g`, `v ← β₂ v + (1 − β₂) g²` (when `first == 1`: `m ← (1 − β₁) g`,
/// `v ← (1 − β₂) g²`, and `m`, `v` are not read),
/// `p ← p − lr · (m · factor) / (√v + eps_term)` with `factor = √(1 − β₂ᵗ) / (1 − β₁ᵗ)` and
/// `eps_term = ε √(1 − β₂ᵗ)`. Writes `p_out`, `m_out`, `v_out`.
#[cube(launch)]
#[allow(clippy::too_many_arguments)]
pub fn adam_step<F: Float>(
    p: &Tensor<F>,
    g: &Tensor<F>,
    m: &Tensor<F>,
    v: &Tensor<F>,
    p_out: &mut Tensor<F>,
    m_out: &mut Tensor<F>,
    v_out: &mut Tensor<F>,
    len: usize,
    first: u32,
    clip: u32,
    clamp: f32,
    beta_1: f32,
    beta_2: f32,
    factor: f32,
    eps_term: f32,
    lr: f32,
) {
    let pos = ABSOLUTE_POS;
    if pos >= len {
        terminate!();
    }
    let mut grad = g[offset::<F>(g, pos)];
    if clip == 1 {
        let c = F::cast_from(clamp);
        if grad > c {
            grad = c;
        }
        if grad < -c {
            grad = -c;
        }
    }
    let b1 = F::cast_from(beta_1);
    let b2 = F::cast_from(beta_2);
    let one = F::new(1.0);
    let mut m_new = grad * (one - b1);
    let mut v_new = grad * grad * (one - b2);
    if first == 0 {
        m_new += m[offset::<F>(m, pos)] * b1;
        v_new += v[offset::<F>(v, pos)] * b2;
    }
    let step = m_new * F::cast_from(factor) / (F::sqrt(v_new) + F::cast_from(eps_term));
    p_out[offset::<F>(p_out, pos)] = p[offset::<F>(p, pos)] - step * F::cast_from(lr);
    m_out[offset::<F>(m_out, pos)] = m_new;
    v_out[offset::<F>(v_out, pos)] = v_new;
}

/// `out = keep · a + take · b` over `len` elements (the Polyak blend with `keep = 1 − τ`,
/// `take = τ`).
#[cube(launch)]
pub fn blend<F: Float>(
    a: &Tensor<F>,
    b: &Tensor<F>,
    out: &mut Tensor<F>,
    len: usize,
    keep: f32,
    take: f32,
) {
    let pos = ABSOLUTE_POS;
    if pos >= len {
        terminate!();
    }
    out[offset::<F>(out, pos)] =
        a[offset::<F>(a, pos)] * F::cast_from(keep) + b[offset::<F>(b, pos)] * F::cast_from(take);
}
