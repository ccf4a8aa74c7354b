//! CubeCL kernels of the fused GRU recurrence ([`super::gru_fused`]): the element-wise gate
//! math of one time step, forward and backward, each a single launch over `N × H` threads.
//!
//! Layouts (all contiguous, time-major):
//! - `gi: [L, N, 3H]` input-side pre-activations `x W_ih + b_ih`, gates (r, z, n);
//! - `gh: [N, 3H]` the hidden-side product `h_{t−1} W_hh` of the current step (no bias);
//! - `b_hh: [3H]`;
//! - `h0: [N, H]`, `out: [L, N, H]` (`out[t]` = `h_t`; `h_{t−1}` is `h0` at `t = 0`);
//! - `saved: [L, N, 4H]` per step (r, z, n, W_hn h + b_hn), what the backward pass needs.
//!
//! Gate semantics are PyTorch's (see [`super::gru`]):
//! `h_t = n + z ⊙ (h_{t−1} − n)`, `n = tanh(gi_n + r ⊙ (gh_n + b_hn))`.

use cubecl::prelude::*;

/// `σ(x) = 1 / (1 + e^{−x})`.
#[cube]
fn sigmoid<F: Float>(x: F) -> F {
    F::new(1.0) / (F::new(1.0) + F::exp(-x))
}

/// One forward step `t`: reads `gi[t]`, `gh`, `b_hh`, `h_{t−1}`; writes `out[t]`, `saved[t]`
/// and a copy of `h_t` into the fresh `h_next: [N, H]` that the next step's matmul reads (a
/// view into `out` at offset `t·N·H` is not aligned for every matmul kernel on CUDA). One thread per `(n, j)`, `j < H`.
#[cube(launch)]
pub fn gru_step_forward<F: Float>(
    gi: &Tensor<F>,
    gh: &Tensor<F>,
    b_hh: &Tensor<F>,
    h0: &Tensor<F>,
    out: &mut Tensor<F>,
    h_next: &mut Tensor<F>,
    saved: &mut Tensor<F>,
    t: usize,
    batch: usize,
    hidden: usize,
) {
    let pos = ABSOLUTE_POS;
    if pos >= batch * hidden {
        terminate!();
    }
    let n = pos / hidden;
    let j = pos % hidden;
    let g3 = 3 * hidden;
    let gi_base = (t * batch + n) * g3;
    let gh_base = n * g3;
    let a_r = gi[gi_base + j] + gh[gh_base + j] + b_hh[j];
    let a_z = gi[gi_base + hidden + j] + gh[gh_base + hidden + j] + b_hh[hidden + j];
    let hn = gh[gh_base + 2 * hidden + j] + b_hh[2 * hidden + j];
    let r = sigmoid::<F>(a_r);
    let z = sigmoid::<F>(a_z);
    let nn = F::tanh(gi[gi_base + 2 * hidden + j] + r * hn);
    let h_prev = if t == 0 {
        h0[pos]
    } else {
        out[((t - 1) * batch + n) * hidden + j]
    };
    let h_t = nn + z * (h_prev - nn);
    out[(t * batch + n) * hidden + j] = h_t;
    h_next[pos] = h_t;
    let s_base = (t * batch + n) * 4 * hidden;
    saved[s_base + j] = r;
    saved[s_base + hidden + j] = z;
    saved[s_base + 2 * hidden + j] = nn;
    saved[s_base + 3 * hidden + j] = hn;
}

/// One backward step `t`. `dh_t = dout[t] + m + carry`, where `m = dgh_{t+1} W_hhᵀ` (zeros at
/// `t = L − 1`) and `carry = dh_{t+1} ⊙ z_{t+1}` (zeros at the start); writes the gate
/// gradients `dgi[t] = (da_r, da_z, da_n)` and `dgh[t] = (da_r, da_z, da_n ⊙ r)` (both
/// `[L, N, 3H]`), `dgh[t]` again into the fresh `dgh_next: [N, 3H]` (the next matmul's input,
/// for the alignment reason of [`gru_step_forward`]), and replaces `carry` by `dh_t ⊙ z_t`.
#[cube(launch)]
pub fn gru_step_backward<F: Float>(
    dout: &Tensor<F>,
    m: &Tensor<F>,
    saved: &Tensor<F>,
    h0: &Tensor<F>,
    out: &Tensor<F>,
    carry: &mut Tensor<F>,
    dgi: &mut Tensor<F>,
    dgh: &mut Tensor<F>,
    dgh_next: &mut Tensor<F>,
    t: usize,
    batch: usize,
    hidden: usize,
) {
    let pos = ABSOLUTE_POS;
    if pos >= batch * hidden {
        terminate!();
    }
    let n = pos / hidden;
    let j = pos % hidden;
    let dh = dout[(t * batch + n) * hidden + j] + m[pos] + carry[pos];
    let s_base = (t * batch + n) * 4 * hidden;
    let r = saved[s_base + j];
    let z = saved[s_base + hidden + j];
    let nn = saved[s_base + 2 * hidden + j];
    let hn = saved[s_base + 3 * hidden + j];
    let h_prev = if t == 0 {
        h0[pos]
    } else {
        out[((t - 1) * batch + n) * hidden + j]
    };
    let one = F::new(1.0);
    let dn = dh * (one - z);
    let dz = dh * (h_prev - nn);
    let da_n = dn * (one - nn * nn);
    let dr = da_n * hn;
    let da_z = dz * z * (one - z);
    let da_r = dr * r * (one - r);
    let g_base = (t * batch + n) * 3 * hidden;
    dgi[g_base + j] = da_r;
    dgi[g_base + hidden + j] = da_z;
    dgi[g_base + 2 * hidden + j] = da_n;
    dgh[g_base + j] = da_r;
    dgh[g_base + hidden + j] = da_z;
    dgh[g_base + 2 * hidden + j] = da_n * r;
    let g_row = n * 3 * hidden;
    dgh_next[g_row + j] = da_r;
    dgh_next[g_row + hidden + j] = da_z;
    dgh_next[g_row + 2 * hidden + j] = da_n * r;
    carry[pos] = dh * z;
}
