//! One forward time step of the fused GRU recurrence ([`super::gru_fused`]) as **one launch**:
//! the hidden-side product `h_{t−1} W_hh` in 64-row tiles, TF32 tensor cores on CUDA, and the
//! gate math of `gru_kernel.rs` ([`unit_forward`], shared) on the product while it is still in
//! shared memory — where the per-step path launches a matmul and then a gate kernel that reads
//! the product back from global memory. Used while `FPMEM_GRU_TILE=on`.
//!
//! Tiling: cube `(x, y)` owns the batch rows `64·y ..` and the 16 hidden units `16·x ..`; its
//! 48 product columns are those units' three gates (`W_hh[:, g·H + j]`, g = r, z, n), so every
//! unit of the gate math finds its `gh_r`, `gh_z`, `gh_n` in the cube's tile. Plane `p` computes
//! rows `16·p ..` of the tile as three 16 × 16 accumulators (one per gate). K (= H) runs in steps
//! of 32 through one shared buffer with the next step's operands prefetched into registers, as in
//! `crate::matmul`'s tile kernel. `mma = false` (runtimes without tensor cores; the WGPU tests):
//! f32 FMAs from the same shared tiles.
//!
//! Layouts as in `gru_kernel.rs`: `gi: [L, N, 3H]`, `w_hh: [H, 3H]`, `b_hh: [3H]`, `h0: [N, H]`,
//! `out: [L, N, H]` (`h_{t−1}` is read from `h0` or `out[t − 1]`), `saved: [L, N, 4H]`.

// `#[cube]` code has no `usize::div_ceil`; the K loop counts its steps by hand.
#![allow(clippy::manual_div_ceil)]

use cubecl::prelude::*;

use super::gru_kernel::{previous_hidden, unit_forward};
use crate::cube::{fragment, zero_accumulator};

/// Batch rows per cube.
pub(super) const ROWS: usize = 64;
/// Hidden units per cube (× 3 gates = the tile's 48 columns).
pub(super) const UNITS_J: usize = 16;
const COLS: usize = 3 * UNITS_J;
const BK: usize = 32;
/// Padded row strides of the shared tiles (multiples of 8 floats: 32-byte aligned fragments).
const SA: usize = BK + 8;
const SB: usize = COLS + 8;
const SC: usize = COLS + 8;
const B_AT: usize = ROWS * SA;
const SMEM: usize = if B_AT + BK * SB > ROWS * SC {
    B_AT + BK * SB
} else {
    ROWS * SC
};
/// Units per cube (4 planes of 32).
pub(super) const UNITS: usize = 128;
const A_PER_UNIT: usize = ROWS * BK / UNITS;

/// Cube count and cube dimension of a launch of [`gru_tile_forward`] (and of the backward step
/// in `gru_tile_backward.rs`, which shares the tiling) for batch `n` and hidden width `h`.
pub(super) fn launch_dims(n: usize, h: usize) -> (cubecl::CubeCount, cubecl::CubeDim) {
    (
        cubecl::CubeCount::Static(h.div_ceil(UNITS_J) as u32, n.div_ceil(ROWS) as u32, 1),
        cubecl::CubeDim::new_2d(32, (UNITS / 32) as u32),
    )
}
const B_PER_UNIT: usize = BK * COLS / UNITS;

/// This unit's `h_{t−1}` and `W_hh` elements of K step `kt` into registers (zero outside).
#[cube]
#[allow(clippy::too_many_arguments)]
fn fetch<F: Float>(
    h0: &Tensor<F>,
    out: &Tensor<F>,
    w_hh: &Tensor<F>,
    t: usize,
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
    #[unroll]
    for i in 0..A_PER_UNIT {
        let e = i * UNITS + u;
        let (n, k) = (row0 + e / BK, k0 + e % BK);
        let mut v = F::new(0.0);
        if n < batch && k < hidden {
            v = previous_hidden::<F>(h0, out, t, n, k);
        }
        ra[i] = v;
    }
    let (wr, wc) = (w_hh.stride(0), w_hh.stride(1));
    #[unroll]
    for i in 0..B_PER_UNIT {
        let e = i * UNITS + u;
        let (kk, cc) = (e / COLS, e % COLS);
        let (k, j) = (k0 + kk, j0 + cc % UNITS_J);
        let mut v = F::new(0.0);
        if k < hidden && j < hidden {
            v = w_hh[k * wr + (cc / UNITS_J * hidden + j) * wc];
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
        smem[B_AT + e / COLS * SB + e % COLS] = F::cast_from(S::cast_from(rb[i]));
    }
}

/// The product tile with tensor cores, left in `smem[.. ROWS · SC]`.
#[cube]
#[allow(clippy::too_many_arguments)]
fn product_mma<F: Float, S: Float>(
    h0: &Tensor<F>,
    out: &Tensor<F>,
    w_hh: &Tensor<F>,
    t: usize,
    batch: usize,
    hidden: usize,
    smem: &mut SharedMemory<F>,
) {
    let pr = UNIT_POS_Y as usize * 16usize;
    let acc_r = zero_accumulator::<F>();
    let acc_z = zero_accumulator::<F>();
    let acc_n = zero_accumulator::<F>();
    let mut ra = Array::<F>::new(A_PER_UNIT);
    let mut rb = Array::<F>::new(B_PER_UNIT);
    let steps = (hidden + BK - 1usize) / BK;
    fetch::<F>(h0, out, w_hh, t, batch, hidden, 0usize, &mut ra, &mut rb);
    for kt in 0..steps {
        stage::<F, S>(&ra, &rb, smem);
        sync_cube();
        if kt + 1usize < steps {
            fetch::<F>(
                h0,
                out,
                w_hh,
                t,
                batch,
                hidden,
                kt + 1usize,
                &mut ra,
                &mut rb,
            );
        }
        #[unroll]
        for ks in 0..BK / 8usize {
            let b0 = B_AT + ks * 8usize * SB;
            let fa = fragment::<F, S>(smem, pr * SA + ks * 8usize, cmma::MatrixIdent::A, SA);
            let fr = fragment::<F, S>(smem, b0, cmma::MatrixIdent::B, SB);
            let fz = fragment::<F, S>(smem, b0 + 16usize, cmma::MatrixIdent::B, SB);
            let fn_ = fragment::<F, S>(smem, b0 + 32usize, cmma::MatrixIdent::B, SB);
            cmma::execute::<S, S, F, F>(&fa, &fr, &acc_r, &acc_r);
            cmma::execute::<S, S, F, F>(&fa, &fz, &acc_z, &acc_z);
            cmma::execute::<S, S, F, F>(&fa, &fn_, &acc_n, &acc_n);
        }
        sync_cube();
    }
    let row = cmma::MatrixLayout::RowMajor;
    let len = 15usize * SC + 16usize;
    let c0 = pr * SC;
    cmma::store(&mut smem.slice_mut(c0, c0 + len), &acc_r, SC as u32, row);
    cmma::store(
        &mut smem.slice_mut(c0 + 16usize, c0 + 16usize + len),
        &acc_z,
        SC as u32,
        row,
    );
    cmma::store(
        &mut smem.slice_mut(c0 + 32usize, c0 + 32usize + len),
        &acc_n,
        SC as u32,
        row,
    );
}

/// The product tile on the FMA units (unit `u`: row `u / 2`, columns `24 · (u % 2) ..`), left in
/// `smem[.. ROWS · SC]`.
#[cube]
#[allow(clippy::too_many_arguments)]
fn product_fma<F: Float, S: Float>(
    h0: &Tensor<F>,
    out: &Tensor<F>,
    w_hh: &Tensor<F>,
    t: usize,
    batch: usize,
    hidden: usize,
    smem: &mut SharedMemory<F>,
) {
    let u = UNIT_POS as usize;
    let (r, c0) = (u / 2usize, u % 2usize * 24usize);
    let mut acc = Array::<F>::new(24usize);
    #[unroll]
    for j in 0..24usize {
        acc[j] = F::new(0.0);
    }
    let mut ra = Array::<F>::new(A_PER_UNIT);
    let mut rb = Array::<F>::new(B_PER_UNIT);
    let steps = (hidden + BK - 1usize) / BK;
    fetch::<F>(h0, out, w_hh, t, batch, hidden, 0usize, &mut ra, &mut rb);
    for kt in 0..steps {
        stage::<F, S>(&ra, &rb, smem);
        sync_cube();
        if kt + 1usize < steps {
            fetch::<F>(
                h0,
                out,
                w_hh,
                t,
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
            for j in 0..24usize {
                acc[j] += av * smem[B_AT + kk * SB + c0 + j];
            }
        }
        sync_cube();
    }
    #[unroll]
    for j in 0..24usize {
        smem[r * SC + c0 + j] = acc[j];
    }
}

/// Forward step `t` of one layer: `gh = h_{t−1} W_hh` for the cube's tile, then
/// [`unit_forward`] for its `64 × 16` units (writes `out[t]`, `saved[t]`). Launch with cube
/// dimension `(32, 4, 1)` and cube count `(⌈H / 16⌉, ⌈N / 64⌉, 1)`.
#[cube(launch_unchecked)]
#[allow(clippy::too_many_arguments)]
pub fn gru_tile_forward<F: Float, S: Float>(
    gi: &Tensor<F>,
    w_hh: &Tensor<F>,
    b_hh: &Tensor<F>,
    h0: &Tensor<F>,
    out: &mut Tensor<F>,
    saved: &mut Tensor<F>,
    t: usize,
    batch: usize,
    hidden: usize,
    #[comptime] mma: bool,
) {
    let mut smem = SharedMemory::<F>::new_aligned(SMEM, 128usize);
    if mma {
        product_mma::<F, S>(h0, out, w_hh, t, batch, hidden, &mut smem);
    } else {
        product_fma::<F, S>(h0, out, w_hh, t, batch, hidden, &mut smem);
    }
    sync_cube();
    let u = UNIT_POS as usize;
    let row0 = CUBE_POS_Y as usize * ROWS;
    let j0 = CUBE_POS_X as usize * UNITS_J;
    let bc = b_hh.stride(0);
    #[unroll]
    for i in 0..ROWS * UNITS_J / UNITS {
        let e = i * UNITS + u;
        let (r, jj) = (e / UNITS_J, e % UNITS_J);
        let (n, j) = (row0 + r, j0 + jj);
        if n < batch && j < hidden {
            let c = r * SC + jj;
            unit_forward::<F>(
                gi,
                h0,
                out,
                saved,
                smem[c],
                smem[c + UNITS_J],
                smem[c + 2usize * UNITS_J],
                b_hh[j * bc],
                b_hh[(hidden + j) * bc],
                b_hh[(2usize * hidden + j) * bc],
                t,
                n,
                j,
                hidden,
            );
        }
    }
}
