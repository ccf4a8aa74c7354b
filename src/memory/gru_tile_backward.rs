//! One backward time step of the fused GRU recurrence ([`super::gru_fused`]) as **one launch**:
//! the hidden-side product `dgh_{t+1} W_hhᵀ` in 64-row tiles, TF32 tensor cores on CUDA, and
//! the gate-gradient math of `gru_kernel.rs` ([`unit_backward`], shared) on the product while it
//! is still in shared memory — where the per-step path launches the gate kernel and then a
//! batched matmul whose three per-gate outputs the next gate kernel reads back and sums. Used
//! while `FPMEM_GRU_TILE=on`, the counterpart of the one-launch forward step
//! (`gru_tile_kernel.rs`).
//!
//! Tiling: cube `(x, y)` owns the batch rows `64·y ..` and the 16 hidden units `16·x ..`. Its
//! product tile is `dh[n, j] = Σ_c dgh_{t+1}[n, c] · W_hhᵀ[c, j]` over all `c < 3H` (the three
//! gates at once, so no per-gate sum is left for later); plane `p` computes rows `16·p ..` as
//! one 16 × 16 accumulator. K (= 3H) runs in steps of 64 through one 24 KiB shared buffer with
//! the next step's operands prefetched into registers. `mma = false` (runtimes without tensor
//! cores; the WGPU tests): f32 FMAs from the same shared tiles.
//!
//! Layouts as in `gru_kernel.rs`: `dout: [L, N, H]`, `w_t: [3H, H]` (`W_hhᵀ`, made once per
//! backward pass), `saved: [L, N, 4H]`, `h0: [N, H]`, `out: [L, N, H]`, `carry: [N, H]`
//! (`dh_{t+1} ⊙ z_{t+1}`, zeros at the start, replaced by `dh_t ⊙ z_t`), `dgi, dgh: [L, N, 3H]`
//! (step `t` reads `dgh[t + 1]` and writes `dgi[t]`, `dgh[t]`).

// `#[cube]` code has no `usize::div_ceil`; the K loop counts its steps by hand.
#![allow(clippy::manual_div_ceil)]

use cubecl::prelude::*;

use super::gru_kernel::unit_backward;
// The forward step's tiling (rows and hidden units per cube, units per cube), so that both
// passes launch on one grid (`gru_tile_kernel::launch_dims`).
use super::gru_tile_kernel::{ROWS, UNITS, UNITS_J};
use crate::cube::{fragment, zero_accumulator};

const BK: usize = 64;
/// Padded row strides of the shared tiles (multiples of 8 floats: 32-byte aligned fragments).
const SA: usize = BK + 8;
const SB: usize = UNITS_J + 8;
const SC: usize = UNITS_J + 8;
const B_AT: usize = ROWS * SA;
const SMEM: usize = B_AT + BK * SB;
const A_PER_UNIT: usize = ROWS * BK / UNITS;
const B_PER_UNIT: usize = BK * UNITS_J / UNITS;

/// This unit's `dgh_{t+1}` and `W_hhᵀ` elements of K step `kt` into registers (zero outside,
/// and `dgh` zero at the last step, `t + 1 = L`).
#[cube]
#[allow(clippy::too_many_arguments)]
fn fetch<F: Float>(
    dgh: &Tensor<F>,
    w_t: &Tensor<F>,
    t: usize,
    len: usize,
    batch: usize,
    hidden: usize,
    kt: usize,
    ra: &mut Array<F>,
    rb: &mut Array<F>,
) {
    let u = UNIT_POS as usize;
    let row0 = CUBE_POS_Y as usize * ROWS;
    let j0 = CUBE_POS_X as usize * UNITS_J;
    let k0 = kt * BK;
    let width = 3usize * hidden;
    let (d0, d1, d2) = (dgh.stride(0), dgh.stride(1), dgh.stride(2));
    #[unroll]
    for i in 0..A_PER_UNIT {
        let e = i * UNITS + u;
        let (n, k) = (row0 + e / BK, k0 + e % BK);
        let mut v = F::new(0.0);
        if n < batch && k < width && t + 1usize < len {
            v = dgh[(t + 1usize) * d0 + n * d1 + k * d2];
        }
        ra[i] = v;
    }
    let (wr, wc) = (w_t.stride(0), w_t.stride(1));
    #[unroll]
    for i in 0..B_PER_UNIT {
        let e = i * UNITS + u;
        let (k, j) = (k0 + e / UNITS_J, j0 + e % UNITS_J);
        let mut v = F::new(0.0);
        if k < width && j < hidden {
            v = w_t[k * wr + j * wc];
        }
        rb[i] = v;
    }
}

/// The registers into the shared tiles, rounded to `S` (TF32 on the tensor-core path).
#[cube]
fn stage<F: Float, S: Float>(ra: &Array<F>, rb: &Array<F>, smem: &mut SharedMemory<F>) {
    let u = UNIT_POS as usize;
    #[unroll]
    for i in 0..A_PER_UNIT {
        let e = i * UNITS + u;
        smem[e / BK * SA + e % BK] = F::cast_from(S::cast_from(ra[i]));
    }
    #[unroll]
    for i in 0..B_PER_UNIT {
        let e = i * UNITS + u;
        smem[B_AT + e / UNITS_J * SB + e % UNITS_J] = F::cast_from(S::cast_from(rb[i]));
    }
}

/// The product tile with tensor cores, left in `smem[.. ROWS · SC]`.
#[cube]
#[allow(clippy::too_many_arguments)]
fn product_mma<F: Float, S: Float>(
    dgh: &Tensor<F>,
    w_t: &Tensor<F>,
    t: usize,
    len: usize,
    batch: usize,
    hidden: usize,
    smem: &mut SharedMemory<F>,
) {
    let pr = UNIT_POS_Y as usize * 16usize;
    let acc = zero_accumulator::<F>();
    let mut ra = Array::<F>::new(A_PER_UNIT);
    let mut rb = Array::<F>::new(B_PER_UNIT);
    let steps = (3usize * hidden + BK - 1usize) / BK;
    fetch::<F>(dgh, w_t, t, len, batch, hidden, 0usize, &mut ra, &mut rb);
    for kt in 0..steps {
        stage::<F, S>(&ra, &rb, smem);
        sync_cube();
        if kt + 1usize < steps {
            fetch::<F>(
                dgh,
                w_t,
                t,
                len,
                batch,
                hidden,
                kt + 1usize,
                &mut ra,
                &mut rb,
            );
        }
        #[unroll]
        for ks in 0..BK / 8usize {
            let fa = fragment::<F, S>(smem, pr * SA + ks * 8usize, cmma::MatrixIdent::A, SA);
            let fb = fragment::<F, S>(smem, B_AT + ks * 8usize * SB, cmma::MatrixIdent::B, SB);
            cmma::execute::<S, S, F, F>(&fa, &fb, &acc, &acc);
        }
        sync_cube();
    }
    let c0 = pr * SC;
    cmma::store(
        &mut smem.slice_mut(c0, c0 + 15usize * SC + 16usize),
        &acc,
        SC as u32,
        cmma::MatrixLayout::RowMajor,
    );
}

/// The product tile on the FMA units (unit `u`: row `u / 2`, columns `8 · (u % 2) ..`), left in
/// `smem[.. ROWS · SC]`.
#[cube]
#[allow(clippy::too_many_arguments)]
fn product_fma<F: Float, S: Float>(
    dgh: &Tensor<F>,
    w_t: &Tensor<F>,
    t: usize,
    len: usize,
    batch: usize,
    hidden: usize,
    smem: &mut SharedMemory<F>,
) {
    let u = UNIT_POS as usize;
    let (r, c0) = (u / 2usize, u % 2usize * 8usize);
    let mut acc = Array::<F>::new(8usize);
    #[unroll]
    for j in 0..8usize {
        acc[j] = F::new(0.0);
    }
    let mut ra = Array::<F>::new(A_PER_UNIT);
    let mut rb = Array::<F>::new(B_PER_UNIT);
    let steps = (3usize * hidden + BK - 1usize) / BK;
    fetch::<F>(dgh, w_t, t, len, batch, hidden, 0usize, &mut ra, &mut rb);
    for kt in 0..steps {
        stage::<F, S>(&ra, &rb, smem);
        sync_cube();
        if kt + 1usize < steps {
            fetch::<F>(
                dgh,
                w_t,
                t,
                len,
                batch,
                hidden,
                kt + 1usize,
                &mut ra,
                &mut rb,
            );
        }
        for kk in 0..BK {
            let av = smem[r * SA + kk];
            #[unroll]
            for j in 0..8usize {
                acc[j] += av * smem[B_AT + kk * SB + c0 + j];
            }
        }
        sync_cube();
    }
    #[unroll]
    for j in 0..8usize {
        smem[r * SC + c0 + j] = acc[j];
    }
}

/// Backward step `t` of one layer: `dh_t = dout[t] + dgh_{t+1} W_hhᵀ + carry` for the cube's
/// tile, then [`unit_backward`] for its `64 × 16` units (writes `dgi[t]`, `dgh[t]`, replaces
/// `carry` by `dh_t ⊙ z_t`). Launch with cube dimension `(32, 4, 1)` and cube count
/// `(⌈H / 16⌉, ⌈N / 64⌉, 1)`, for `t = L − 1` down to 0.
#[cube(launch_unchecked)]
#[allow(clippy::too_many_arguments)]
pub fn gru_tile_backward<F: Float, S: Float>(
    dout: &Tensor<F>,
    w_t: &Tensor<F>,
    saved: &Tensor<F>,
    h0: &Tensor<F>,
    out: &Tensor<F>,
    carry: &mut Tensor<F>,
    dgi: &mut Tensor<F>,
    dgh: &mut Tensor<F>,
    t: usize,
    len: usize,
    batch: usize,
    hidden: usize,
    #[comptime] mma: bool,
) {
    let mut smem = SharedMemory::<F>::new_aligned(SMEM, 128usize);
    if mma {
        product_mma::<F, S>(dgh, w_t, t, len, batch, hidden, &mut smem);
    } else {
        product_fma::<F, S>(dgh, w_t, t, len, batch, hidden, &mut smem);
    }
    sync_cube();
    let u = UNIT_POS as usize;
    let row0 = CUBE_POS_Y as usize * ROWS;
    let j0 = CUBE_POS_X as usize * UNITS_J;
    #[unroll]
    for i in 0..ROWS * UNITS_J / UNITS {
        let e = i * UNITS + u;
        let (r, jj) = (e / UNITS_J, e % UNITS_J);
        let (n, j) = (row0 + r, j0 + jj);
        if n < batch && j < hidden {
            let c_idx = n * carry.stride(0) + j * carry.stride(1);
            let dh = dout[t * dout.stride(0) + n * dout.stride(1) + j * dout.stride(2)]
                + smem[r * SC + jj]
                + carry[c_idx];
            let g = unit_backward::<F>(dh, saved, h0, out, dgi, dgh, t, n, j, hidden);
            carry[c_idx] = dh * g.z;
        }
    }
}
