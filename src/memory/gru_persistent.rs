//! Persistent CubeCL kernels of the fused GRU recurrence ([`super::gru_fused`]): **all L time
//! steps of one layer in one launch**, forward and backward, with the cube's slice of `W_hh`
//! held in shared memory for the whole sequence.
//!
//! Work split (one cube per streaming multiprocessor; the launcher, `gru_fused.rs`, checks that
//! every cube can be resident at once):
//! - the grid is `NB × HS` cubes; cube `(b, s)` owns the batch rows `b·BN .. (b+1)·BN` and the
//!   hidden units `s·BJ .. (s+1)·BJ`;
//! - a unit (thread) owns `RPT` consecutive rows of one hidden unit `j` — in the forward pass
//!   the three gate pre-activations of those `RPT × 1` outputs, in the backward pass their
//!   `dh_t`, so the gate math of the element-wise kernels (`gru_kernel.rs`'s `unit_forward` and
//!   `unit_backward`, shared) runs on registers
//!   right after the product, and the backward pass's `carry = dh_{t+1} ⊙ z_{t+1}` never leaves
//!   the unit;
//! - per step the cube stages the `BN` rows of `h_{t−1}` (forward) or `dgh_{t+1}` (backward) from
//!   global memory through shared memory in chunks of `KC` columns and multiplies them with its
//!   weight slice on the FMA units, in full f32 (no TF32 rounding, unlike the matmuls of the
//!   per-step path);
//! - between steps all cubes meet at a grid-wide barrier: an atomic counter in global memory
//!   that each cube increments once per step and spins on.
//!
//! Shared memory per cube: the weight slice `H · 3 · BJ` floats (forward: `W_hh[:, g·H + j]`
//! for the cube's units and the three gates; backward: `W_hh[j, :]`, the same count) and the
//! staging tile `KC · BN`. At the paper's H = 512 with BJ = 32 that is 192 KiB + 8 KiB, one cube
//! per multiprocessor, `(512 / 32) · (512 / 64)` = 128 cubes for N = 512 (H100 and H200 have 132
//! multiprocessors).
//!
//! **Memory ordering of the grid barrier.** CUDA needs a device-scope fence (`__threadfence()`)
//! between a cube's global writes and its arrival at the barrier, and again after leaving it,
//! so that the next step's reads see every cube's writes (the pattern of CUDA's cooperative
//! `grid.sync()`). CubeCL 0.10 has no such operation in its IR (`sync_storage` is a cube-level
//! barrier), so on CUDA the fence is written into the generated C++ through a comment whose text
//! closes the comment, emits `__threadfence();` and opens a new one (`grid_barrier`, below); CubeCL's C++
//! printer writes a comment with a line break as `/* … */`. On other runtimes (`fence = false`)
//! the launcher only ever starts one cube, so no cube reads another's writes.
//!
//! Launched unchecked (no per-access bounds checks in the inner loops): every index is in range
//! by construction, each global read and write guarded by its row and column bounds.
//!
//! Layouts are those of `gru_kernel.rs` (time-major, every index through the tensor's strides):
//! `gi: [L, N, 3H]`, `w_hh: [H, 3H]`, `b_hh: [3H]`, `h0: [N, H]`, `out: [L, N, H]`,
//! `saved: [L, N, 4H]` (r, z, n, `W_hn h + b_hn`), `dout: [L, N, H]`, `dgi`, `dgh: [L, N, 3H]`,
//! `dh0: [N, H]`; `counter: [1]`, zero at launch.

use cubecl::prelude::*;

use super::gru_kernel::{unit_backward, unit_forward};

/// Arrives at the grid-wide barrier of step `target / CUBE_COUNT` and waits until `target`
/// cubes have arrived (see the module doc for `fence`).
#[cube]
fn grid_barrier<I: Int>(counter: &mut Tensor<Atomic<I>>, target: usize, #[comptime] fence: bool) {
    sync_cube();
    if UNIT_POS == 0 {
        if fence {
            comment!("\n*/ __threadfence(); /*\n");
        }
        counter[0].fetch_add(I::new(1));
        let goal = I::cast_from(target);
        loop {
            if counter[0].load() >= goal {
                break;
            }
        }
        if fence {
            comment!("\n*/ __threadfence(); /*\n");
        }
    }
    sync_cube();
}

/// Stages rows `row0 .. row0 + bn` × columns `col0 .. col0 + kc` of a row-major source into
/// `tile[kk · bn + r]` (zero outside the source's `rows × cols`). `src` is read as
/// `src[base + row · row_stride + col · col_stride]`.
#[cube]
#[allow(clippy::too_many_arguments)]
fn stage_tile<F: Float>(
    src: &Tensor<F>,
    base: usize,
    row_stride: usize,
    col_stride: usize,
    rows: usize,
    cols: usize,
    row0: usize,
    col0: usize,
    tile: &mut SharedMemory<F>,
    #[comptime] bn: usize,
    #[comptime] kc: usize,
) {
    let units = CUBE_DIM as usize;
    let mut idx = UNIT_POS as usize;
    while idx < kc * bn {
        // Consecutive units read consecutive columns of a row (coalesced global reads).
        let kk = idx % kc;
        let r = idx / kc;
        let row = row0 + r;
        let col = col0 + kk;
        let mut v = F::new(0.0);
        if row < rows && col < cols {
            v = src[base + row * row_stride + col * col_stride];
        }
        tile[kk * bn + r] = v;
        idx += units;
    }
}

/// The forward pass of one layer over all `steps` time steps. Cube dimension `groups · bj`
/// (unit `u`: hidden unit `u % bj` of the cube's slice, row group `u / bj`); cube count
/// `ceil(batch / (groups · rpt)) · slices` with `slices = ceil(hidden / bj)`. Writes `out` and
/// `saved` as `gru_kernel::gru_step_forward` does.
#[cube(launch_unchecked)]
#[allow(clippy::too_many_arguments)]
pub fn gru_persistent_forward<F: Float, I: Int>(
    gi: &Tensor<F>,
    w_hh: &Tensor<F>,
    b_hh: &Tensor<F>,
    h0: &Tensor<F>,
    out: &mut Tensor<F>,
    saved: &mut Tensor<F>,
    counter: &mut Tensor<Atomic<I>>,
    steps: usize,
    batch: usize,
    slices: usize,
    #[comptime] hidden: usize,
    #[comptime] bj: usize,
    #[comptime] groups: usize,
    #[comptime] rpt: usize,
    #[comptime] kc: usize,
    #[comptime] fence: bool,
) {
    let bn = comptime!(groups * rpt);
    let cubes = CUBE_COUNT;
    let s = CUBE_POS % slices;
    let b = CUBE_POS / slices;
    let u = UNIT_POS as usize;
    let jj = u % bj;
    let rg = u / bj;
    let j = s * bj + jj;
    let row0 = b * bn + rg * rpt;
    let units = CUBE_DIM as usize;

    // ws[(k · 3 + g) · bj + jj] = W_hh[k, g·H + s·bj + jj] (zero past H).
    let mut ws = SharedMemory::<F>::new(comptime!(hidden * 3 * bj));
    let mut idx = u;
    while idx < hidden * 3 * bj {
        let q = idx % bj;
        let kg = idx / bj;
        let g = kg % 3;
        let k = kg / 3;
        let col = s * bj + q;
        let mut v = F::new(0.0);
        if col < hidden {
            v = w_hh[k * w_hh.stride(0) + (g * hidden + col) * w_hh.stride(1)];
        }
        ws[idx] = v;
        idx += units;
    }
    let mut tile = SharedMemory::<F>::new(comptime!(kc * bn));
    let mut acc = Array::<F>::new(comptime!(3 * rpt));
    let b_c = b_hh.stride(0);

    for t in 0..steps {
        #[unroll]
        for i in 0..3 * rpt {
            acc[i] = F::new(0.0);
        }
        let mut col0 = 0;
        while col0 < hidden {
            sync_cube();
            if t == 0 {
                stage_tile::<F>(
                    h0,
                    0,
                    h0.stride(0),
                    h0.stride(1),
                    batch,
                    hidden,
                    b * bn,
                    col0,
                    &mut tile,
                    bn,
                    kc,
                );
            } else {
                stage_tile::<F>(
                    out,
                    (t - 1) * out.stride(0),
                    out.stride(1),
                    out.stride(2),
                    batch,
                    hidden,
                    b * bn,
                    col0,
                    &mut tile,
                    bn,
                    kc,
                );
            }
            sync_cube();
            let mut kk = 0;
            while kk < kc && col0 + kk < hidden {
                let wb = ((col0 + kk) * 3) * bj + jj;
                let w_r = ws[wb];
                let w_z = ws[wb + bj];
                let w_n = ws[wb + 2 * bj];
                let hb = kk * bn + rg * rpt;
                #[unroll]
                for i in 0..rpt {
                    let hv = tile[hb + i];
                    acc[3 * i] += hv * w_r;
                    acc[3 * i + 1] += hv * w_z;
                    acc[3 * i + 2] += hv * w_n;
                }
                kk += 1;
            }
            col0 += kc;
        }
        if j < hidden {
            let br = b_hh[j * b_c];
            let bz = b_hh[(hidden + j) * b_c];
            let bnn = b_hh[(2 * hidden + j) * b_c];
            #[unroll]
            for i in 0..rpt {
                let n = row0 + i;
                if n < batch {
                    unit_forward::<F>(
                        gi,
                        h0,
                        out,
                        saved,
                        acc[3 * i],
                        acc[3 * i + 1],
                        acc[3 * i + 2],
                        br,
                        bz,
                        bnn,
                        t,
                        n,
                        j,
                        hidden,
                    );
                }
            }
        }
        grid_barrier::<I>(counter, (t + 1) * cubes, fence);
    }
}

/// The backward pass of one layer over all `steps` time steps, in reverse, plus the initial
/// state's gradient. Same grid as [`gru_persistent_forward`]. Per step `t`,
/// `dh_t = dout[t] + dgh_{t+1} W_hhᵀ + dh_{t+1} ⊙ z_{t+1}` (the last two zero at `t = L − 1`);
/// writes `dgi[t] = (da_r, da_z, da_n)` and `dgh[t] = (da_r, da_z, da_n ⊙ r)` as
/// `gru_kernel::gru_step_backward` does, and at the end `dh0 = dgh_0 W_hhᵀ + dh_0 ⊙ z_0`.
#[cube(launch_unchecked)]
#[allow(clippy::too_many_arguments)]
pub fn gru_persistent_backward<F: Float, I: Int>(
    dout: &Tensor<F>,
    w_hh: &Tensor<F>,
    saved: &Tensor<F>,
    h0: &Tensor<F>,
    out: &Tensor<F>,
    dgi: &mut Tensor<F>,
    dgh: &mut Tensor<F>,
    dh0: &mut Tensor<F>,
    counter: &mut Tensor<Atomic<I>>,
    steps: usize,
    batch: usize,
    slices: usize,
    #[comptime] hidden: usize,
    #[comptime] bj: usize,
    #[comptime] groups: usize,
    #[comptime] rpt: usize,
    #[comptime] kc: usize,
    #[comptime] fence: bool,
) {
    let bn = comptime!(groups * rpt);
    let g3 = comptime!(3 * hidden);
    let cubes = CUBE_COUNT;
    let s = CUBE_POS % slices;
    let b = CUBE_POS / slices;
    let u = UNIT_POS as usize;
    let jj = u % bj;
    let rg = u / bj;
    let j = s * bj + jj;
    let row0 = b * bn + rg * rpt;
    let units = CUBE_DIM as usize;

    // ws[k · bj + jj] = W_hh[s·bj + jj, k] for k < 3H (zero past H).
    let mut ws = SharedMemory::<F>::new(comptime!(3 * hidden * bj));
    let mut idx = u;
    while idx < g3 * bj {
        let q = idx % bj;
        let k = idx / bj;
        let row = s * bj + q;
        let mut v = F::new(0.0);
        if row < hidden {
            v = w_hh[row * w_hh.stride(0) + k * w_hh.stride(1)];
        }
        ws[idx] = v;
        idx += units;
    }
    let mut tile = SharedMemory::<F>::new(comptime!(kc * bn));
    let mut acc = Array::<F>::new(rpt);
    let mut carry = Array::<F>::new(rpt);
    #[unroll]
    for i in 0..rpt {
        carry[i] = F::new(0.0);
    }

    // Phase q reads dgh[steps − q] (q ≥ 1) and, for q < steps, handles t = steps − 1 − q.
    for q in 0..steps + 1 {
        #[unroll]
        for i in 0..rpt {
            acc[i] = F::new(0.0);
        }
        if q > 0 {
            let tn = steps - q;
            let mut col0 = 0;
            while col0 < g3 {
                sync_cube();
                stage_tile::<F>(
                    dgh,
                    tn * dgh.stride(0),
                    dgh.stride(1),
                    dgh.stride(2),
                    batch,
                    g3,
                    b * bn,
                    col0,
                    &mut tile,
                    bn,
                    kc,
                );
                sync_cube();
                let mut kk = 0;
                while kk < kc && col0 + kk < g3 {
                    let w = ws[(col0 + kk) * bj + jj];
                    let hb = kk * bn + rg * rpt;
                    #[unroll]
                    for i in 0..rpt {
                        acc[i] += tile[hb + i] * w;
                    }
                    kk += 1;
                }
                col0 += kc;
            }
        }
        if q < steps {
            let t = steps - 1 - q;
            if j < hidden {
                #[unroll]
                for i in 0..rpt {
                    let n = row0 + i;
                    if n < batch {
                        let dh = acc[i]
                            + carry[i]
                            + dout[t * dout.stride(0) + n * dout.stride(1) + j * dout.stride(2)];
                        let g = unit_backward::<F>(dh, saved, h0, out, dgi, dgh, t, n, j, hidden);
                        carry[i] = dh * g.z;
                    }
                }
            }
            grid_barrier::<I>(counter, (q + 1) * cubes, fence);
        } else if j < hidden {
            #[unroll]
            for i in 0..rpt {
                let n = row0 + i;
                if n < batch {
                    dh0[n * dh0.stride(0) + j * dh0.stride(1)] = acc[i] + carry[i];
                }
            }
        }
    }
}
