//! CubeCL kernels of [`super::relu`]: one thread per element, every tensor indexed through its
//! own shape and strides.

use cubecl::prelude::*;

use crate::cube::offset;

/// `y = x` where `x > 0`, else 0 — Burn's `relu` (`x ≤ 0` is masked, so NaN stays NaN).
#[cube(launch)]
pub fn relu_forward<F: Float>(x: &Tensor<F>, y: &mut Tensor<F>, len: usize) {
    let pos = ABSOLUTE_POS;
    if pos >= len {
        terminate!();
    }
    let v = x[offset::<F>(x, pos)];
    y[offset::<F>(y, pos)] = select(v <= F::new(0.0), F::new(0.0), v);
}

/// `dx = dy` where the output `y > 0`, else 0 — Burn's `relu_backward` (masks `y ≤ 0`).
#[cube(launch)]
pub fn relu_backward<F: Float>(y: &Tensor<F>, dy: &Tensor<F>, dx: &mut Tensor<F>, len: usize) {
    let pos = ABSOLUTE_POS;
    if pos >= len {
        terminate!();
    }
    let g = dy[offset::<F>(dy, pos)];
    dx[offset::<F>(dx, pos)] = select(y[offset::<F>(y, pos)] <= F::new(0.0), F::new(0.0), g);
}

/// `y = relu(x + b)` with the bias `b: [W]` broadcast over the last axis of `x` (width
/// `width`): [`relu_forward`] of the biased value, the bias add of the `Linear` before it folded
/// into the same pass.
#[cube(launch)]
pub fn bias_relu_forward<F: Float>(
    x: &Tensor<F>,
    b: &Tensor<F>,
    y: &mut Tensor<F>,
    len: usize,
    width: usize,
) {
    let pos = ABSOLUTE_POS;
    if pos >= len {
        terminate!();
    }
    let v = x[offset::<F>(x, pos)] + b[(pos % width) * b.stride(0)];
    y[offset::<F>(y, pos)] = select(v <= F::new(0.0), F::new(0.0), v);
}
