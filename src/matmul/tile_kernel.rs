//! fpmem's own tile product `c = a·b` (`Kernel::Tile` of [`super`]): one cube of 4 planes
//! (128 units) per 64 × 64 output tile, the K dimension in steps of 32 through shared memory,
//! the next step's operands prefetched into registers while the tensor cores work on the current
//! one.
//!
//! Why it exists: the products of the GRU's recurrence (`[512, 512] × [512, 1536]` per step, and
//! the backward pass's `[3, 512, 512] × [3, 512, 512]`) are too small for cubek's tile sizes: on
//! an H200 they take 36–40 µs with every cubek kernel (≈ 20 TFLOP/s, BENCHMARKS.md), because
//! their 128 × 128 stages give 48 cubes for 132 multiprocessors. 64 × 64 tiles give 192 cubes.
//!
//! Layout: cube `(x, y, z)` computes rows `64·y ..`, columns `64·x ..` of batch entry `z`; plane
//! `p` (`UNIT_POS_Y`) the 32 × 32 quarter `(p / 2, p % 2)` of it, as 2 × 2 accumulators of
//! 16 × 16. Every tensor is read through its own strides (a transposed view costs uncoalesced
//! reads on one side, not a copy); `a_k_fast` / `b_n_fast` say along which dimension
//! consecutive units read (the one whose stride is 1), so global reads stay coalesced for both
//! row-major and transposed operands.
//!
//! `mma = true` (CUDA, TF32 `m16n16k8` fragments, `S = tf32`): the shared tiles hold the
//! operands rounded to TF32, and the accumulators are f32 — the precision of CubeCL's own
//! matmul on CUDA. `mma = false` (runtimes without tensor cores, `S = F`): each unit computes 32
//! outputs of the tile with f32 FMAs from the same shared tiles — the path the WGPU tests run,
//! which checks the staging, the prefetch and the write-back that both paths share.
//!
//! Shapes: `a: [.., M, K]`, `b: [.., K, N]`, `c: [.., M, N]` (equal batch dimensions).

// `#[cube]` code has no `usize::div_ceil`; the K loops count their steps by hand.
#![allow(clippy::manual_div_ceil)]

use cubecl::prelude::*;

use crate::cube::{fragment, zero_accumulator};

/// Output tile rows and columns, and the K step.
pub(crate) const BM: usize = 64;
/// Output tile columns.
pub(crate) const BN: usize = 64;
const BK: usize = 32;
/// Row strides of the shared tiles (padded: fewer bank conflicts; multiples of 8 floats keep
/// every fragment's start 32-byte aligned, as `wmma::load_matrix_sync` requires).
const SA: usize = BK + 8;
const SB: usize = BN + 8;
const SC: usize = BN + 8;
/// Shared-memory layout: one buffer of f32, the A tile at 0 and the B tile at `B_AT` during the
/// K loop, the output tile at 0 after it (one buffer: 19 KiB, inside WGPU's limits).
const B_AT: usize = BM * SA;
const SMEM: usize = if B_AT + BK * SB > BM * SC {
    B_AT + BK * SB
} else {
    BM * SC
};
/// Units per cube.
pub(crate) const UNITS: usize = 128;
/// Operand elements each unit stages per K step (`BM · BK / UNITS`, `BK · BN / UNITS`).
const PER_UNIT: usize = 16;

/// Strides and sizes of one batch entry of the product.
#[derive(CubeType, Clone, Copy)]
struct Geometry {
    m: usize,
    n: usize,
    k: usize,
    a_off: usize,
    b_off: usize,
    c_off: usize,
    a_r: usize,
    a_k: usize,
    b_k: usize,
    b_n: usize,
    c_r: usize,
    c_n: usize,
}

#[cube]
fn geometry<F: Float>(a: &Tensor<F>, b: &Tensor<F>, c: &Tensor<F>) -> Geometry {
    let rank = c.rank();
    let mut rem = CUBE_POS_Z as usize;
    let mut a_off = 0;
    let mut b_off = 0;
    let mut c_off = 0;
    // Batch index → offsets, innermost batch dimension first.
    for i in 0..rank - 2 {
        let d = rank - 3 - i;
        let s = c.shape(d);
        let idx = rem % s;
        rem /= s;
        a_off += idx * a.stride(d);
        b_off += idx * b.stride(d);
        c_off += idx * c.stride(d);
    }
    Geometry {
        m: c.shape(rank - 2),
        n: c.shape(rank - 1),
        k: a.shape(rank - 1),
        a_off,
        b_off,
        c_off,
        a_r: a.stride(rank - 2),
        a_k: a.stride(rank - 1),
        b_k: b.stride(rank - 2),
        b_n: b.stride(rank - 1),
        c_r: c.stride(rank - 2),
        c_n: c.stride(rank - 1),
    }
}

/// Tile coordinates `(row, k)` of a's element `e` (`0 .. BM · BK`) of a K step.
#[cube]
fn a_coords(e: usize, #[comptime] a_k_fast: bool) -> (usize, usize) {
    if a_k_fast {
        (e / BK, e % BK)
    } else {
        (e % BM, e / BM)
    }
}

/// Tile coordinates `(k, col)` of b's element `e` (`0 .. BK · BN`) of a K step.
#[cube]
fn b_coords(e: usize, #[comptime] b_n_fast: bool) -> (usize, usize) {
    if b_n_fast {
        (e / BN, e % BN)
    } else {
        (e % BK, e / BK)
    }
}

/// Reads this unit's operand elements of K step `kt` into registers (zero outside the matrices).
#[cube]
#[allow(clippy::too_many_arguments)]
fn fetch<F: Float>(
    a: &Tensor<F>,
    b: &Tensor<F>,
    g: &Geometry,
    kt: usize,
    ra: &mut Array<F>,
    rb: &mut Array<F>,
    #[comptime] a_k_fast: bool,
    #[comptime] b_n_fast: bool,
) {
    let u = UNIT_POS as usize;
    let row0 = CUBE_POS_Y as usize * BM;
    let col0 = CUBE_POS_X as usize * BN;
    let k0 = kt * BK;
    #[unroll]
    for i in 0..PER_UNIT {
        let (r, kk) = a_coords(i * UNITS + u, a_k_fast);
        let (row, k) = (row0 + r, k0 + kk);
        let mut v = F::new(0.0);
        if row < g.m && k < g.k {
            v = a[g.a_off + row * g.a_r + k * g.a_k];
        }
        ra[i] = v;
    }
    #[unroll]
    for i in 0..PER_UNIT {
        let (kk, cc) = b_coords(i * UNITS + u, b_n_fast);
        let (k, col) = (k0 + kk, col0 + cc);
        let mut v = F::new(0.0);
        if k < g.k && col < g.n {
            v = b[g.b_off + k * g.b_k + col * g.b_n];
        }
        rb[i] = v;
    }
}

/// Writes the prefetched registers into the shared tiles, rounded to `S` (TF32 on the
/// tensor-core path: round-to-nearest here rather than the truncation the tensor cores would
/// apply to f32 bits).
#[cube]
fn stage<F: Float, S: Float>(
    ra: &Array<F>,
    rb: &Array<F>,
    smem: &mut SharedMemory<F>,
    #[comptime] a_k_fast: bool,
    #[comptime] b_n_fast: bool,
) {
    let u = UNIT_POS as usize;
    #[unroll]
    for i in 0..PER_UNIT {
        let (r, kk) = a_coords(i * UNITS + u, a_k_fast);
        smem[r * SA + kk] = F::cast_from(S::cast_from(ra[i]));
    }
    #[unroll]
    for i in 0..PER_UNIT {
        let (kk, cc) = b_coords(i * UNITS + u, b_n_fast);
        smem[B_AT + kk * SB + cc] = F::cast_from(S::cast_from(rb[i]));
    }
}

/// The K loop with TF32 tensor cores; leaves the 64 × 64 tile in `smem[.. BM · SC]`.
#[cube]
fn product_mma<F: Float, S: Float>(
    a: &Tensor<F>,
    b: &Tensor<F>,
    g: &Geometry,
    smem: &mut SharedMemory<F>,
    #[comptime] a_k_fast: bool,
    #[comptime] b_n_fast: bool,
) {
    let p = UNIT_POS_Y as usize;
    let (pr, pc) = (p / 2usize * 32usize, p % 2usize * 32usize);
    let acc00 = zero_accumulator::<F>();
    let acc01 = zero_accumulator::<F>();
    let acc10 = zero_accumulator::<F>();
    let acc11 = zero_accumulator::<F>();
    let mut ra = Array::<F>::new(PER_UNIT);
    let mut rb = Array::<F>::new(PER_UNIT);
    let steps = (g.k + BK - 1usize) / BK;
    fetch::<F>(a, b, g, 0usize, &mut ra, &mut rb, a_k_fast, b_n_fast);
    for kt in 0..steps {
        stage::<F, S>(&ra, &rb, smem, a_k_fast, b_n_fast);
        sync_cube();
        if kt + 1usize < steps {
            fetch::<F>(a, b, g, kt + 1usize, &mut ra, &mut rb, a_k_fast, b_n_fast);
        }
        #[unroll]
        for ks in 0..BK / 8usize {
            let a0 = pr * SA + ks * 8usize;
            let b0 = B_AT + ks * 8usize * SB + pc;
            let fa0 = fragment::<F, S>(smem, a0, cmma::MatrixIdent::A, SA);
            let fa1 = fragment::<F, S>(smem, a0 + 16usize * SA, cmma::MatrixIdent::A, SA);
            let fb0 = fragment::<F, S>(smem, b0, cmma::MatrixIdent::B, SB);
            let fb1 = fragment::<F, S>(smem, b0 + 16usize, cmma::MatrixIdent::B, SB);
            cmma::execute::<S, S, F, F>(&fa0, &fb0, &acc00, &acc00);
            cmma::execute::<S, S, F, F>(&fa0, &fb1, &acc01, &acc01);
            cmma::execute::<S, S, F, F>(&fa1, &fb0, &acc10, &acc10);
            cmma::execute::<S, S, F, F>(&fa1, &fb1, &acc11, &acc11);
        }
        sync_cube();
    }
    let row = cmma::MatrixLayout::RowMajor;
    let c_len = 15usize * SC + 16usize;
    let c00 = pr * SC + pc;
    let c01 = c00 + 16usize;
    let c10 = c00 + 16usize * SC;
    let c11 = c10 + 16usize;
    cmma::store(
        &mut smem.slice_mut(c00, c00 + c_len),
        &acc00,
        SC as u32,
        row,
    );
    cmma::store(
        &mut smem.slice_mut(c01, c01 + c_len),
        &acc01,
        SC as u32,
        row,
    );
    cmma::store(
        &mut smem.slice_mut(c10, c10 + c_len),
        &acc10,
        SC as u32,
        row,
    );
    cmma::store(
        &mut smem.slice_mut(c11, c11 + c_len),
        &acc11,
        SC as u32,
        row,
    );
}

/// The K loop on the FMA units (unit `u`: row `u / 2`, columns `32 · (u % 2) ..` of the tile);
/// leaves the tile in `smem[.. BM · SC]`.
#[cube]
fn product_fma<F: Float, S: Float>(
    a: &Tensor<F>,
    b: &Tensor<F>,
    g: &Geometry,
    smem: &mut SharedMemory<F>,
    #[comptime] a_k_fast: bool,
    #[comptime] b_n_fast: bool,
) {
    let u = UNIT_POS as usize;
    let (r, c0) = (u / 2usize, u % 2usize * 32usize);
    let mut acc = Array::<F>::new(32usize);
    #[unroll]
    for j in 0..32usize {
        acc[j] = F::new(0.0);
    }
    let mut ra = Array::<F>::new(PER_UNIT);
    let mut rb = Array::<F>::new(PER_UNIT);
    let steps = (g.k + BK - 1usize) / BK;
    fetch::<F>(a, b, g, 0usize, &mut ra, &mut rb, a_k_fast, b_n_fast);
    for kt in 0..steps {
        stage::<F, S>(&ra, &rb, smem, a_k_fast, b_n_fast);
        sync_cube();
        if kt + 1usize < steps {
            fetch::<F>(a, b, g, kt + 1usize, &mut ra, &mut rb, a_k_fast, b_n_fast);
        }
        for kk in 0..BK {
            let av = smem[r * SA + kk];
            #[unroll]
            for j in 0..32usize {
                acc[j] += av * smem[B_AT + kk * SB + c0 + j];
            }
        }
        sync_cube();
    }
    #[unroll]
    for j in 0..32usize {
        smem[r * SC + c0 + j] = acc[j];
    }
}

/// `c = a·b` for one 64 × 64 tile per cube (see the module doc). Launch with cube dimension
/// `(32, 4, 1)` and cube count `(⌈N / 64⌉, ⌈M / 64⌉, batch)`.
#[cube(launch_unchecked)]
pub fn tile_matmul<F: Float, S: Float>(
    a: &Tensor<F>,
    b: &Tensor<F>,
    c: &mut Tensor<F>,
    #[comptime] mma: bool,
    #[comptime] a_k_fast: bool,
    #[comptime] b_n_fast: bool,
) {
    let g = geometry::<F>(a, b, c);
    let mut smem = SharedMemory::<F>::new_aligned(SMEM, 128usize);
    if mma {
        product_mma::<F, S>(a, b, &g, &mut smem, a_k_fast, b_n_fast);
    } else {
        product_fma::<F, S>(a, b, &g, &mut smem, a_k_fast, b_n_fast);
    }
    sync_cube();
    // Write-back: consecutive units write consecutive columns of a row.
    let u = UNIT_POS as usize;
    let row0 = CUBE_POS_Y as usize * BM;
    let col0 = CUBE_POS_X as usize * BN;
    #[unroll]
    for i in 0..BM * BN / UNITS {
        let e = i * UNITS + u;
        let (r, cc) = (e / BN, e % BN);
        let (row, col) = (row0 + r, col0 + cc);
        if row < g.m && col < g.n {
            c[g.c_off + row * g.c_r + col * g.c_n] = smem[r * SC + cc];
        }
    }
}
