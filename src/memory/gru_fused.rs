//! The fused GRU recurrence: the hidden-side loop of one GRU layer as two launches per time
//! step (one matmul `h_{t−1} W_hh`, one element-wise gate kernel of `gru_kernel.rs`) in
//! the forward pass and two per step in the backward pass, instead of the dozen small ops per
//! step (and their autodiff nodes) of the generic implementation in [`super::gru`].
//!
//! It runs on Burn's CubeCL backends without op fusion (`CubeBackend<R, f32, …>`, with and
//! without `Autodiff`): `fpmem --backend cuda` and, in builds with the `wgpu` feature,
//! `--backend wgpu`, **on by default** there (switched off with [`set_enabled`] or
//! `FPMEM_GRU_KERNEL=generic` in the environment). Every other backend runs the generic
//! implementation, which stays the reference the tests compare against
//! (`tests/gru_kernel.rs` on WGPU/llvmpipe, `fpmem selftest --backend cuda` on a GPU).
//!
//! The backward pass is written out by hand (see `gru_step_backward` in
//! `src/memory/gru_kernel.rs`): per step one gate kernel and one batched matmul
//! `dgh_t[g] W_gᵀ` over the three gates (summed by the next gate kernel); the
//! weight gradient `dW_hh = Σ_t h_{t−1}ᵀ dgh_t` is one matmul over all `L · N` rows after the loop and
//! `db_hh = Σ_t Σ_n dgh_t`.
//!
//! Decision (the spec leaves kernel design open): the matmuls stay Burn's (CubeCL's matmul,
//! autotuned or its fixed default kernel, either of which uses TF32 tensor cores for f32 inputs
//! on CUDA); only the element-wise work is custom.
//!
//! A second fused path, **off by default** ([`set_persistent`], `FPMEM_GRU_PERSISTENT=on`), runs
//! a layer's whole recurrence as one persistent kernel per pass (`gru_persistent.rs`: `W_hh`
//! held in shared memory across the L steps, a grid-wide barrier between steps, products on the
//! FMA units in f32). It is correct on CUDA and WGPU but measured slower than this file's
//! per-step path on an H200, so it stays an option until its products use tensor cores.
//!
//! A third, **off by default** ([`set_tile`], `FPMEM_GRU_TILE=on`), makes every step one
//! launch in both passes: fpmem's own 64-row tile product with TF32 fragments and the gate math
//! on the tile while it is in shared memory (`gru_tile_kernel.rs` forward,
//! `gru_tile_backward.rs` backward). It is correct on CUDA and WGPU but measured slower than the
//! per-step path on an H100.

use burn::tensor::Tensor;
use burn::tensor::backend::Backend;

use crate::cube::Switch;

/// Inputs of one layer's recurrence: `gi: [L, N, 3H]` (time-major `x W_ih + b_ih`),
/// `h0: [N, H]`, `w_hh: [H, 3H]`, `b_hh: [3H]`.
pub(crate) type Inputs<B> = (Tensor<B, 3>, Tensor<B, 2>, Tensor<B, 2>, Tensor<B, 1>);

static SWITCH: Switch = Switch::new("FPMEM_GRU_KERNEL");

/// Turns the fused GRU kernels on or off for the whole process. Default: **on** unless the
/// environment has `FPMEM_GRU_KERNEL=generic` (or `off`). The fused ≡ generic check passes on
/// WGPU/llvmpipe in the test suite and on an H100 (2026-12-14: outputs ≤ 2.1e-5, gradients
/// ≤ 8.3e-5 relative, with TF32 matmuls; BENCHMARKS.md). Off, every backend runs the generic
/// GRU.
pub fn set_enabled(enabled: bool) {
    SWITCH.set(enabled);
}

/// Whether the fused GRU kernels are used on the backends that have them.
pub fn enabled() -> bool {
    SWITCH.get()
}

static PERSISTENT: Switch = Switch::new_off("FPMEM_GRU_PERSISTENT");

/// Turns the persistent recurrence kernels (`gru_persistent.rs`: all L steps of a layer in one
/// launch, forward and backward) on or off for the whole process. Default: **off** unless the
/// environment has `FPMEM_GRU_PERSISTENT=on` (or `fused`): on an H200 (2026-12-14, FB-GRU
/// L = 32) they measured slower than the per-step kernels — forward 2.31 ms and backward
/// 4.30 ms per layer against ≈ 1.4 and ≈ 2.0 ms — because their products run on the FMA units
/// in f32 while the per-step path's matmuls use TF32 tensor cores (BENCHMARKS.md). They
/// run only where they fit (see [`persistent_fits`]), else the per-step kernels do. Without
/// effect while [`enabled`] is off.
pub fn set_persistent(enabled: bool) {
    PERSISTENT.set(enabled);
}

/// Whether the persistent recurrence kernels are on (where they fit).
pub fn persistent() -> bool {
    PERSISTENT.get()
}

static RAW: Switch = Switch::new("FPMEM_GRU_RAW");

/// Turns the one-task recurrence on CUDA on or off for the whole process (`gru_raw.rs`: a
/// layer's L per-step cuBLAS products and gate kernels queued as **one task** on CubeCL's
/// device thread, straight to cuBLAS and the CUDA driver, instead of 2 · L launches through
/// Burn and CubeCL). It runs only while the products are cuBLAS's
/// ([`crate::matmul::Kernel::Cublas`], TF32 on) on `--backend cuda`, with f32 tensors; elsewhere
/// the per-step path does. With `FPMEM_GRU_GRAPHS=on` each pass is captured once into a CUDA
/// graph and replayed when an identical pass (same buffers, shapes, stream) comes again. Off by
/// default: on an H200 (2026-12-24, BENCHMARKS.md) no pass was ever replayed, since a learning
/// step does not get the same buffer addresses back from CubeCL's memory pool, and the capture
/// made the FB-GRU step slower (L 32 25.8 against 21.3 ms). Default: **on** unless the environment
/// has `FPMEM_GRU_RAW=off` (or `generic`). Without effect while [`enabled`] is off.
pub fn set_raw(enabled: bool) {
    RAW.set(enabled);
}

/// Whether the one-task CUDA recurrence is on (where it can run, see [`set_raw`]).
pub fn raw() -> bool {
    RAW.get()
}

/// How many of the one-task recurrence's layer passes replayed a cached CUDA graph and how many
/// were captured into one, `(hits, misses)` (`(0, 0)` in builds without `cuda`, or with
/// `FPMEM_GRU_GRAPHS=off`).
pub fn raw_graphs() -> (usize, usize) {
    #[cfg(feature = "cuda")]
    return super::gru_raw::graph_counts();
    #[cfg(not(feature = "cuda"))]
    (0, 0)
}

/// How many layer passes this process has queued through the one-task CUDA recurrence, as
/// `(forward, backward)` (`(0, 0)` in builds without `cuda`): what the self-test and benchmarks
/// read to know which path ran.
pub fn raw_passes() -> (usize, usize) {
    #[cfg(feature = "cuda")]
    return super::gru_raw::passes();
    #[cfg(not(feature = "cuda"))]
    (0, 0)
}

static TILE: Switch = Switch::new_off("FPMEM_GRU_TILE");

/// Turns fpmem's own tile kernels for the per-step products on or off for the whole process:
/// in the forward pass each step is **one launch**, the product `h_{t−1} W_hh` and the gate
/// math together (`gru_tile_kernel.rs`: 64 rows × 16 hidden units × 3 gates per cube, TF32
/// tensor cores on CUDA), and so is each step of the backward pass, the product
/// `dgh_{t+1} W_hhᵀ` over the three gates and the gate-gradient math (`gru_tile_backward.rs`:
/// 64 rows × 16 hidden units per cube). Only while TF32 is allowed ([`crate::matmul::tf32`]);
/// with it off the per-step path runs, its products as `fpmem::matmul::Kernel::Tile` in full
/// f32. Default: **off** unless the environment has `FPMEM_GRU_TILE=on` (or `fused`): on an
/// H100 (2026-12-15, FB-GRU L = 32) it measured slower than the per-step path with the
/// process's [`crate::matmul::kernel`], 30.6 against 26.1 ms per learning step, ≈ +20 µs per
/// forward step and ≈ +16 µs per backward step (BENCHMARKS.md): the tile's K loop is latency
/// bound.
pub fn set_tile(enabled: bool) {
    TILE.set(enabled);
}

/// Whether the per-step products use the tile kernel.
pub fn tile() -> bool {
    TILE.get()
}

static TILE_FORWARD: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
static TILE_BACKWARD: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

/// How many layer passes this process has run through the one-launch tile steps, as
/// `(forward, backward)`: what tests and benchmarks check to know which path ran.
pub fn tile_passes() -> (usize, usize) {
    use std::sync::atomic::Ordering::Relaxed;
    (TILE_FORWARD.load(Relaxed), TILE_BACKWARD.load(Relaxed))
}

/// The product kernel of the per-step products.
#[cfg(any(feature = "cuda", feature = "wgpu"))]
fn step_kernel() -> crate::matmul::Kernel {
    if tile() {
        crate::matmul::Kernel::Tile
    } else {
        crate::matmul::kernel()
    }
}

static PERSISTENT_LAUNCHES: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

/// How many persistent kernels (forward or backward passes of one layer) this process has
/// launched: what tests and benchmarks check to know which path ran.
pub fn persistent_launches() -> usize {
    PERSISTENT_LAUNCHES.load(std::sync::atomic::Ordering::Relaxed)
}

/// The persistent kernels' tiling for a layer of batch `batch` and hidden width `hidden` on a
/// device with `sms` multiprocessors (`None`: unknown), `max_shared` bytes of shared memory per
/// cube and at most `max_units` units per cube, or `None` where they do not fit; `multi_cube`
/// says whether the grid-wide barrier may span several cubes (CUDA, where the kernels write a
/// device-scope fence; elsewhere only a single-cube grid is allowed).
///
/// Decision (the spec leaves kernel design open): 8 rows × 1 hidden unit per unit, 8 row groups
/// (64 rows per cube), 32 hidden units per cube, columns staged 32 at a time; the hidden units
/// per cube are halved until the weight slice fits in shared memory. Every cube must be resident
/// at once (the barrier spins), so the grid may not exceed the multiprocessor count: at most one
/// cube per multiprocessor is assumed, which needs no occupancy query. On a single-cube runtime
/// the cube takes every unit (`hidden ≤ 64`) and every row (`batch ≤ 8 · 256 / hidden`, rounded).
pub fn persistent_fits(
    batch: usize,
    hidden: usize,
    sms: Option<u32>,
    max_shared: usize,
    max_units: u32,
    multi_cube: bool,
) -> Option<PersistentPlan> {
    const RPT: usize = 8;
    const KC: usize = 32;
    let bytes = |bj: usize, groups: usize| (3 * hidden * bj + KC * groups * RPT) * 4;
    if batch == 0 || hidden == 0 {
        return None;
    }
    let plan = if multi_cube {
        let groups = 8;
        let mut bj = 32;
        while bytes(bj, groups) > max_shared {
            bj /= 2;
            if bj < 4 {
                return None;
            }
        }
        let slices = hidden.div_ceil(bj);
        let blocks = batch.div_ceil(groups * RPT);
        let cubes = slices * blocks;
        if cubes > sms? as usize || (groups * bj) as u32 > max_units {
            return None;
        }
        PersistentPlan {
            bj,
            groups,
            rpt: RPT,
            kc: KC,
            slices,
            cubes,
            fence: true,
        }
    } else {
        let bj = hidden;
        let groups = batch.div_ceil(RPT);
        if hidden > 64 || (groups * bj) as u32 > max_units || bytes(bj, groups) > max_shared {
            return None;
        }
        PersistentPlan {
            bj,
            groups,
            rpt: RPT,
            kc: KC,
            slices: 1,
            cubes: 1,
            fence: false,
        }
    };
    Some(plan)
}

/// Tiling of the persistent kernels (see [`persistent_fits`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PersistentPlan {
    /// Hidden units per cube.
    pub bj: usize,
    /// Row groups per cube (units per cube: `groups · bj`).
    pub groups: usize,
    /// Rows per unit.
    pub rpt: usize,
    /// Columns staged through shared memory at a time.
    pub kc: usize,
    /// Cubes along the hidden units, `ceil(hidden / bj)`.
    pub slices: usize,
    /// Cubes in the grid.
    pub cubes: usize,
    /// Whether the kernels write the device-scope fence of their grid barrier (CUDA).
    pub fence: bool,
}

#[cfg(any(feature = "cuda", feature = "wgpu"))]
mod persistent {
    use super::{PersistentPlan, persistent, persistent_fits};
    use burn::tensor::backend::Backend;
    use burn::tensor::{Int, Tensor};
    use burn_cubecl::CubeRuntime;
    use cubecl::client::ComputeClient;
    use cubecl::{CubeCount, CubeDim};
    use std::sync::OnceLock;
    use std::thread::ThreadId;

    /// The one thread of this process that may launch the persistent kernels. Two of them in
    /// flight at once on different streams (CubeCL gives each thread its own) could each hold
    /// part of the multiprocessors while spinning for cubes that never start; the kernels of
    /// every other thread take the per-step path instead.
    static OWNER: OnceLock<ThreadId> = OnceLock::new();

    impl PersistentPlan {
        pub(super) fn cube_count(&self) -> CubeCount {
            CubeCount::new_1d(self.cubes as u32)
        }

        pub(super) fn cube_dim(&self) -> CubeDim {
            CubeDim::new_1d((self.groups * self.bj) as u32)
        }
    }

    /// The plan for a layer of `[batch, hidden]` on `client`'s device, if the persistent
    /// kernels are on, fit, and this thread owns them.
    pub(super) fn plan<R: CubeRuntime>(
        client: &ComputeClient<R>,
        batch: usize,
        hidden: usize,
    ) -> Option<PersistentPlan> {
        if !persistent()
            || *OWNER.get_or_init(|| std::thread::current().id()) != std::thread::current().id()
        {
            return None;
        }
        let hw = &client.properties().hardware;
        let plan = persistent_fits(
            batch,
            hidden,
            hw.num_streaming_multiprocessors,
            hw.max_shared_memory_size,
            hw.max_units_per_cube,
            is_cuda::<R>(),
        );
        if plan.is_some() {
            super::PERSISTENT_LAUNCHES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
        plan
    }

    #[allow(clippy::extra_unused_type_parameters)]
    fn is_cuda<R: 'static>() -> bool {
        #[cfg(feature = "cuda")]
        if std::any::TypeId::of::<R>() == std::any::TypeId::of::<cubecl::cuda::CudaRuntime>() {
            return true;
        }
        false
    }

    /// The grid barrier's counter, `[1]`, zero.
    pub(super) fn counter<B: Backend>(device: &B::Device) -> burn::tensor::ops::IntTensor<B> {
        Tensor::<B, 1, Int>::zeros([1], device).into_primitive()
    }
}

/// Whether backend `B` has the fused recurrence (independent of [`enabled`]).
pub fn available<B: Backend>() -> bool {
    crate::cube::is_raw_cube::<B>()
}

/// Runs the recurrence of one layer with the fused kernels if `B` has them and they are
/// enabled: `Ok(out: [L, N, H])` with `out[t] = h_t`; otherwise gives the inputs back.
pub(crate) fn try_recurrence<B: Backend>(inputs: Inputs<B>) -> Result<Tensor<B, 3>, Inputs<B>> {
    if !enabled() {
        return Err(inputs);
    }
    #[cfg(any(feature = "cuda", feature = "wgpu"))]
    {
        imp::dispatch(inputs)
    }
    #[cfg(not(any(feature = "cuda", feature = "wgpu")))]
    {
        Err(inputs)
    }
}

#[cfg(any(feature = "cuda", feature = "wgpu"))]
mod imp {
    use super::super::gru_kernel::{gru_step_backward, gru_step_forward};
    use super::super::gru_persistent::{gru_persistent_backward, gru_persistent_forward};
    use super::{Inputs, persistent};
    #[cfg(feature = "cuda")]
    use crate::cube::CudaRaw;
    #[cfg(feature = "wgpu")]
    use crate::cube::WgpuRaw;
    use crate::cube::{elementwise_dims, prim, run_as, wrap};
    use burn::backend::Autodiff;
    use burn::backend::autodiff::checkpoint::base::Checkpointer;
    use burn::backend::autodiff::checkpoint::strategy::{CheckpointStrategy, NoCheckpointing};
    use burn::backend::autodiff::grads::Gradients;
    use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
    use burn::tensor::Tensor;
    use burn::tensor::backend::Backend;
    use burn::tensor::ops::FloatTensor;
    use burn_cubecl::tensor::CubeTensor;
    use burn_cubecl::{BoolElement, CubeBackend, CubeRuntime, FloatElement, IntElement};

    pub(super) fn dispatch<B: Backend>(inputs: Inputs<B>) -> Result<Tensor<B, 3>, Inputs<B>> {
        #[cfg(feature = "cuda")]
        let inputs = match try_on::<B, CudaRaw>(inputs) {
            Ok(out) => return Ok(out),
            Err(inputs) => inputs,
        };
        #[cfg(feature = "wgpu")]
        let inputs = match try_on::<B, WgpuRaw>(inputs) {
            Ok(out) => return Ok(out),
            Err(inputs) => inputs,
        };
        Err(inputs)
    }

    /// The recurrence when `B` is `Raw` or `Autodiff<Raw>`.
    fn try_on<B: Backend, Raw: Fused>(inputs: Inputs<B>) -> Result<Tensor<B, 3>, Inputs<B>> {
        let inputs = match run_as::<_, Inputs<Raw>, _, Tensor<Raw, 3>>(inputs, |(gi, h0, w, b)| {
            wrap(Raw::forward(prim(gi), prim(h0), prim(w), prim(b)).0)
        }) {
            Ok(out) => return Ok(out),
            Err(inputs) => inputs,
        };
        run_as::<_, Inputs<Autodiff<Raw>>, _, Tensor<Autodiff<Raw>, 3>>(inputs, |(gi, h0, w, b)| {
            wrap(autodiff_recurrence::<Raw, NoCheckpointing>(
                prim(gi),
                prim(h0),
                prim(w),
                prim(b),
            ))
        })
    }

    /// The two passes on one CubeCL backend.
    pub(super) trait Fused: Backend {
        /// → (`out: [L, N, H]`, `saved: [L, N, 4H]`).
        fn forward(
            gi: FloatTensor<Self>,
            h0: FloatTensor<Self>,
            w_hh: FloatTensor<Self>,
            b_hh: FloatTensor<Self>,
        ) -> (FloatTensor<Self>, FloatTensor<Self>);

        /// `dout: [L, N, H]` → (`dgi: [L, N, 3H]`, `dh0: [N, H]`, `dw_hh: [H, 3H]`,
        /// `db_hh: [3H]`).
        fn backward(state: State<Self>, dout: FloatTensor<Self>) -> Grads<Self>;
    }

    /// What the backward pass keeps: `h0`, `w_hh`, `out`, `saved`.
    pub(super) type State<B> = (
        FloatTensor<B>,
        FloatTensor<B>,
        FloatTensor<B>,
        FloatTensor<B>,
    );
    pub(super) type Grads<B> = State<B>;

    impl<R: CubeRuntime, F: FloatElement, I: IntElement, BT: BoolElement> Fused
        for CubeBackend<R, F, I, BT>
    {
        fn forward(
            gi: CubeTensor<R>,
            h0: CubeTensor<R>,
            w_hh: CubeTensor<R>,
            b_hh: CubeTensor<R>,
        ) -> (CubeTensor<R>, CubeTensor<R>) {
            let gi_view: Tensor<Self, 3> = wrap(gi.clone());
            let [l, n, g3] = gi_view.dims();
            let h = g3 / 3;
            let device = gi_view.device();
            #[cfg(feature = "cuda")]
            if let Some(done) = raw_forward::<R>(&gi, &h0, &w_hh, &b_hh) {
                return done;
            }
            let w_hh: Tensor<Self, 2> = wrap(w_hh);
            let out: CubeTensor<R> = prim(Tensor::<Self, 3>::empty([l, n, h], &device));
            let saved: CubeTensor<R> = prim(Tensor::<Self, 3>::empty([l, n, 4 * h], &device));
            let client = out.client.clone();
            if let Some(plan) = persistent::plan::<R>(&client, n, h) {
                let counter = persistent::counter::<Self>(&device);
                // SAFETY: every index of the kernel is in bounds by construction (its doc).
                unsafe {
                    gru_persistent_forward::launch_unchecked::<F, I, R>(
                        &client,
                        plan.cube_count(),
                        plan.cube_dim(),
                        gi.into_tensor_arg(),
                        prim(w_hh).into_tensor_arg(),
                        b_hh.into_tensor_arg(),
                        h0.into_tensor_arg(),
                        out.clone().into_tensor_arg(),
                        saved.clone().into_tensor_arg(),
                        counter.into_tensor_arg(),
                        l,
                        n,
                        plan.slices,
                        h,
                        plan.bj,
                        plan.groups,
                        plan.rpt,
                        plan.kc,
                        plan.fence,
                    );
                }
                return (out, saved);
            }
            if super::tile() && crate::matmul::tf32() && gi.dtype == burn::tensor::DType::F32 {
                // One launch per step: the product and the gate math (`gru_tile_kernel.rs`).
                super::TILE_FORWARD.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let mma = crate::matmul::tf32_fragments(&client);
                let w: CubeTensor<R> = prim(w_hh);
                let tensors = [&gi, &w, &b_hh, &h0, &out, &saved];
                for t in 0..l {
                    if mma {
                        tile_step::<R, F, cubecl::tf32>(tensors, t, n, h, true);
                    } else {
                        tile_step::<R, F, F>(tensors, t, n, h, false);
                    }
                }
                return (out, saved);
            }
            let (count, dim) = elementwise_dims(&client, n * h);
            let mut h_prev: Tensor<Self, 2> = wrap(h0.clone());
            for t in 0..l {
                let gh: CubeTensor<R> = prim(crate::matmul::matmul_with(
                    super::step_kernel(),
                    h_prev,
                    w_hh.clone(),
                ));
                let h_next: CubeTensor<R> = prim(Tensor::<Self, 2>::empty([n, h], &device));
                gru_step_forward::launch::<F, R>(
                    &client,
                    count.clone(),
                    dim,
                    gi.clone().into_tensor_arg(),
                    gh.into_tensor_arg(),
                    b_hh.clone().into_tensor_arg(),
                    h0.clone().into_tensor_arg(),
                    out.clone().into_tensor_arg(),
                    h_next.clone().into_tensor_arg(),
                    saved.clone().into_tensor_arg(),
                    t,
                    n,
                    h,
                );
                h_prev = wrap(h_next);
            }
            (out, saved)
        }

        fn backward(state: State<Self>, dout: CubeTensor<R>) -> Grads<Self> {
            let (h0, w_hh, out, saved) = state;
            let out_view: Tensor<Self, 3> = wrap(out.clone());
            let [l, n, h] = out_view.dims();
            let device = out_view.device();
            let client = out.client.clone();
            // The gate gradients of every step, `dgi` and `dgh`: `[L, N, 3H]`.
            #[cfg(feature = "cuda")]
            if let Some((dgi, dh0, dgh)) = raw_backward::<R>(&h0, &w_hh, &out, &saved, &dout) {
                let (dw, db) = weight_grads::<Self>(wrap(h0), wrap(out), wrap(dgh));
                return (dgi, dh0, prim(dw), prim(db));
            }
            let dgi_p: CubeTensor<R> = prim(Tensor::<Self, 3>::empty([l, n, 3 * h], &device));
            let dgh_p: CubeTensor<R> = prim(Tensor::<Self, 3>::empty([l, n, 3 * h], &device));
            if let Some(plan) = persistent::plan::<R>(&client, n, h) {
                let dh0: CubeTensor<R> = prim(Tensor::<Self, 2>::empty([n, h], &device));
                let counter = persistent::counter::<Self>(&device);
                // SAFETY: as in the forward pass.
                unsafe {
                    gru_persistent_backward::launch_unchecked::<F, I, R>(
                        &client,
                        plan.cube_count(),
                        plan.cube_dim(),
                        dout.into_tensor_arg(),
                        w_hh.into_tensor_arg(),
                        saved.into_tensor_arg(),
                        h0.clone().into_tensor_arg(),
                        out.clone().into_tensor_arg(),
                        dgi_p.clone().into_tensor_arg(),
                        dgh_p.clone().into_tensor_arg(),
                        dh0.clone().into_tensor_arg(),
                        counter.into_tensor_arg(),
                        l,
                        n,
                        plan.slices,
                        h,
                        plan.bj,
                        plan.groups,
                        plan.rpt,
                        plan.kc,
                        plan.fence,
                    );
                }
                let (dw, db) = weight_grads::<Self>(wrap(h0), wrap(out), wrap(dgh_p));
                return (dgi_p, dh0, prim(dw), prim(db));
            }
            if super::tile() && crate::matmul::tf32() && out.dtype == burn::tensor::DType::F32 {
                // One launch per step: the product `dgh_{t+1} W_hhᵀ` and the gate-gradient
                // math (`gru_tile_backward.rs`), with `W_hhᵀ: [3H, H]` made contiguous once.
                let w_t: CubeTensor<R> =
                    burn_cubecl::kernel::into_contiguous(prim(wrap::<Self, 2>(w_hh).transpose()));
                super::TILE_BACKWARD.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let carry: CubeTensor<R> = prim(Tensor::<Self, 2>::zeros([n, h], &device));
                let mma = crate::matmul::tf32_fragments(&client);
                let tensors = [&dout, &w_t, &saved, &h0, &out, &carry, &dgi_p, &dgh_p];
                for t in (0..l).rev() {
                    if mma {
                        tile_backward_step::<R, F, cubecl::tf32>(tensors, t, l, n, h, true);
                    } else {
                        tile_backward_step::<R, F, F>(tensors, t, l, n, h, false);
                    }
                }
                // `dh_0 = dgh_0 W_hhᵀ + carry`, the product as the loop's were.
                let dgh_0 = wrap::<Self, 3>(dgh_p.clone())
                    .narrow(0, 0, 1)
                    .reshape([n, 3 * h]);
                let dh0 = crate::matmul::matmul_with(crate::matmul::Kernel::Tile, dgh_0, wrap(w_t))
                    + wrap::<Self, 2>(carry);
                let (dw, db) = weight_grads::<Self>(wrap(h0), wrap(out), wrap(dgh_p));
                return (dgi_p, prim(dh0), prim(dw), prim(db));
            }
            // `W_hhᵀ` split by gate, `[3, H, H]`: `w_g[g][j][i] = W_hh[i][g·H + j]`, made
            // contiguous once per backward pass. Each step's `Σ_g dgh_t[g] W_gᵀ` is then one
            // batched matmul with three N × H outputs instead of one, so it fills the GPU
            // as the forward pass's `[N, H] × [H, 3H]` does (the gate kernel sums the three).
            let w_g: Tensor<Self, 3> = wrap(burn_cubecl::kernel::into_contiguous(prim(
                wrap::<Self, 2>(w_hh).reshape([h, 3, h]).permute([1, 2, 0]),
            )));
            // Not read at the first step (`t = L − 1`), so no zero fill (unless `L = 0`, where
            // they are the result).
            let (carry, mut m): (CubeTensor<R>, CubeTensor<R>) = if l > 0 {
                (
                    prim(Tensor::<Self, 2>::empty([n, h], &device)),
                    prim(Tensor::<Self, 3>::empty([3, n, h], &device)),
                )
            } else {
                (
                    prim(Tensor::<Self, 2>::zeros([n, h], &device)),
                    prim(Tensor::<Self, 3>::zeros([3, n, h], &device)),
                )
            };
            let (count, dim) = elementwise_dims(&client, n * h);
            let dgh_t: Tensor<Self, 3> = wrap(dgh_p.clone());
            for t in (0..l).rev() {
                let dgh_next: CubeTensor<R> = prim(Tensor::<Self, 3>::empty([3, n, h], &device));
                gru_step_backward::launch::<F, R>(
                    &client,
                    count.clone(),
                    dim,
                    dout.clone().into_tensor_arg(),
                    m.into_tensor_arg(),
                    saved.clone().into_tensor_arg(),
                    h0.clone().into_tensor_arg(),
                    out.clone().into_tensor_arg(),
                    carry.clone().into_tensor_arg(),
                    dgi_p.clone().into_tensor_arg(),
                    dgh_p.clone().into_tensor_arg(),
                    dgh_next.clone().into_tensor_arg(),
                    t,
                    l,
                    n,
                    h,
                );
                m = prim(crate::matmul::matmul_with(
                    super::step_kernel(),
                    wrap::<Self, 3>(dgh_next),
                    w_g.clone(),
                ));
            }
            // After the loop `Σ_g m[g] = dgh_0 W_hhᵀ` and `carry = dh_0 ⊙ z_0`.
            let dh0 = wrap::<Self, 3>(m).sum_dim(0).reshape([n, h]) + wrap::<Self, 2>(carry);
            let (dw, db) = weight_grads::<Self>(wrap(h0), wrap(out), dgh_t);
            (dgi_p, prim(dh0), prim(dw), prim(db))
        }
    }

    /// `gru_raw::forward` when `R` is CUDA: `Some((out, saved))` if it queued the pass.
    #[cfg(feature = "cuda")]
    fn raw_forward<R: CubeRuntime>(
        gi: &CubeTensor<R>,
        h0: &CubeTensor<R>,
        w_hh: &CubeTensor<R>,
        b_hh: &CubeTensor<R>,
    ) -> Option<(CubeTensor<R>, CubeTensor<R>)> {
        use crate::cube::as_cuda as c;
        use cubecl::cuda::CudaRuntime;
        let (out, saved) = super::super::gru_raw::forward(c(gi)?, c(h0)?, c(w_hh)?, c(b_hh)?)?;
        let back = |t| crate::cube::cast::<CubeTensor<CudaRuntime>, CubeTensor<R>>(t).ok();
        Some((back(out)?, back(saved)?))
    }

    /// `gru_raw::backward` when `R` is CUDA: `Some((dgi, dh0, dgh))` if it queued the pass.
    #[cfg(feature = "cuda")]
    fn raw_backward<R: CubeRuntime>(
        h0: &CubeTensor<R>,
        w_hh: &CubeTensor<R>,
        out: &CubeTensor<R>,
        saved: &CubeTensor<R>,
        dout: &CubeTensor<R>,
    ) -> Option<(CubeTensor<R>, CubeTensor<R>, CubeTensor<R>)> {
        use crate::cube::as_cuda as c;
        use cubecl::cuda::CudaRuntime;
        let (dgi, dh0, dgh) =
            super::super::gru_raw::backward(c(h0)?, c(w_hh)?, c(out)?, c(saved)?, c(dout)?)?;
        let back = |t| crate::cube::cast::<CubeTensor<CudaRuntime>, CubeTensor<R>>(t).ok();
        Some((back(dgi)?, back(dh0)?, back(dgh)?))
    }

    /// One launch of `gru_tile_kernel::gru_tile_forward` (forward step `t`) with fragment element
    /// type `S`; `tensors` are `gi`, `w_hh`, `b_hh`, `h0`, `out`, `saved`.
    fn tile_step<R: CubeRuntime, F: FloatElement, S: cubecl::prelude::Float>(
        tensors: [&CubeTensor<R>; 6],
        t: usize,
        n: usize,
        h: usize,
        mma: bool,
    ) {
        use super::super::gru_tile_kernel::{gru_tile_forward, launch_dims};
        let client = tensors[0].client.clone();
        let (count, dim) = launch_dims(n, h);
        let [gi, w_hh, b_hh, h0, out, saved] = tensors.map(|x| x.clone().into_tensor_arg());
        // SAFETY: every global access of the kernel is guarded by the batch and hidden bounds;
        // shared-memory indices are in range by construction.
        unsafe {
            gru_tile_forward::launch_unchecked::<F, S, R>(
                &client, count, dim, gi, w_hh, b_hh, h0, out, saved, t, n, h, mma,
            );
        }
    }

    /// One launch of `gru_tile_backward::gru_tile_backward` (backward step `t` of `l`) with
    /// fragment element type `S`; `tensors` are `dout`, `w_t`, `saved`, `h0`, `out`, `carry`,
    /// `dgi`, `dgh`.
    fn tile_backward_step<R: CubeRuntime, F: FloatElement, S: cubecl::prelude::Float>(
        tensors: [&CubeTensor<R>; 8],
        t: usize,
        l: usize,
        n: usize,
        h: usize,
        mma: bool,
    ) {
        use super::super::gru_tile_backward::gru_tile_backward;
        use super::super::gru_tile_kernel::launch_dims;
        let client = tensors[0].client.clone();
        let (count, dim) = launch_dims(n, h);
        let [dout, w_t, saved, h0, out, carry, dgi, dgh] =
            tensors.map(|x| x.clone().into_tensor_arg());
        // SAFETY: every global access of the kernel is guarded by the batch, hidden and length
        // bounds; shared-memory indices are in range by construction.
        unsafe {
            gru_tile_backward::launch_unchecked::<F, S, R>(
                &client, count, dim, dout, w_t, saved, h0, out, carry, dgi, dgh, t, l, n, h, mma,
            );
        }
    }

    /// `dW_hh = Σ_t h_{t−1}ᵀ dgh_t` (one matmul over all `L · N` rows) and
    /// `db_hh = Σ_t Σ_n dgh_t`, from `h0: [N, H]`, `out: [L, N, H]`, `dgh: [L, N, 3H]`.
    fn weight_grads<B: Backend>(
        h0: Tensor<B, 2>,
        out: Tensor<B, 3>,
        dgh: Tensor<B, 3>,
    ) -> (Tensor<B, 2>, Tensor<B, 1>) {
        let [l, n, h] = out.dims();
        let h_prev = if l > 1 {
            Tensor::cat(vec![h0.unsqueeze_dim(0), out.narrow(0, 0, l - 1)], 0)
        } else {
            h0.unsqueeze_dim(0)
        };
        let dgh_rows = dgh.reshape([l * n, 3 * h]);
        let dw = crate::matmul::matmul(h_prev.reshape([l * n, h]).transpose(), dgh_rows.clone());
        // Two-stage sum: a plain `sum_dim(0)` over the L · N rows took 2 ms here (`crate::rows`).
        let db = crate::rows::sum_rows(dgh_rows);
        (dw, db)
    }

    #[derive(Debug)]
    struct GruBackward;

    impl<B: Fused> Backward<B, 4> for GruBackward {
        type State = State<B>;

        fn backward(
            self,
            ops: Ops<Self::State, 4>,
            grads: &mut Gradients,
            _checkpointer: &mut Checkpointer,
        ) {
            let [n_gi, n_h0, n_w, n_b] = ops.parents;
            let dout = grads.consume::<B>(&ops.node);
            let (dgi, dh0, dw, db) = B::backward(ops.state, dout);
            for (node, grad) in [(n_gi, dgi), (n_h0, dh0), (n_w, dw), (n_b, db)] {
                if let Some(node) = node {
                    grads.register::<B>(node.id, grad);
                }
            }
        }
    }

    fn autodiff_recurrence<B: Fused, C: CheckpointStrategy>(
        gi: FloatTensor<Autodiff<B, C>>,
        h0: FloatTensor<Autodiff<B, C>>,
        w: FloatTensor<Autodiff<B, C>>,
        b: FloatTensor<Autodiff<B, C>>,
    ) -> FloatTensor<Autodiff<B, C>> {
        let nodes = [
            gi.node.clone(),
            h0.node.clone(),
            w.node.clone(),
            b.node.clone(),
        ];
        match GruBackward.prepare::<C>(nodes).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let (out, saved) = B::forward(
                    gi.primitive,
                    h0.primitive.clone(),
                    w.primitive.clone(),
                    b.primitive,
                );
                prep.finish((h0.primitive, w.primitive, out.clone(), saved), out)
            }
            OpsKind::UnTracked(prep) => {
                let (out, _) = B::forward(gi.primitive, h0.primitive, w.primitive, b.primitive);
                prep.finish(out)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{PersistentPlan, persistent_fits};

    /// An H100's limits: 132 multiprocessors, 227 KiB of shared memory per cube, 1,024 units.
    const H100: (Option<u32>, usize, u32) = (Some(132), 232_448, 1024);

    #[test]
    fn paper_shape_fills_the_multiprocessors_of_an_h100() {
        let (sms, shared, units) = H100;
        let plan = persistent_fits(512, 512, sms, shared, units, true).unwrap();
        assert_eq!(
            plan,
            PersistentPlan {
                bj: 32,
                groups: 8,
                rpt: 8,
                kc: 32,
                slices: 16,
                cubes: 128,
                fence: true,
            }
        );
        // The weight slice and the staging tile fit in shared memory.
        assert!((3 * 512 * plan.bj + plan.kc * plan.groups * plan.rpt) * 4 <= shared);
    }

    #[test]
    fn grids_larger_than_the_device_or_unknown_devices_take_the_per_step_path() {
        let (sms, shared, units) = H100;
        // 1024 rows: 16 slices × 16 blocks = 256 cubes > 132.
        assert_eq!(persistent_fits(1024, 512, sms, shared, units, true), None);
        // Fewer multiprocessors than cubes, or a device that does not say.
        assert_eq!(
            persistent_fits(512, 512, Some(100), shared, units, true),
            None
        );
        assert_eq!(persistent_fits(512, 512, None, shared, units, true), None);
        // H = 1024 halves the slice to 16 units (its weights alone are 192 KiB), 512 cubes.
        assert_eq!(persistent_fits(512, 1024, sms, shared, units, true), None);
        assert_eq!(persistent_fits(0, 512, sms, shared, units, true), None);
    }

    #[test]
    fn shared_memory_limits_halve_the_hidden_units_per_cube() {
        // 100 KiB: 3 · 512 · 16 floats = 96 KiB + the 8 KiB tile does not fit, 8 units do.
        let plan = persistent_fits(64, 512, Some(132), 100 * 1024, 1024, true).unwrap();
        assert_eq!((plan.bj, plan.slices, plan.cubes), (8, 64, 64));
    }

    #[test]
    fn single_cube_runtimes_take_only_shapes_one_cube_covers() {
        let plan = persistent_fits(17, 40, None, 65_536, 256, false).unwrap();
        assert_eq!(
            (plan.bj, plan.groups, plan.cubes, plan.fence),
            (40, 3, 1, false)
        );
        // Wider than 64 units, or more rows than the cube's units can hold.
        assert_eq!(persistent_fits(17, 65, None, 65_536, 256, false), None);
        assert_eq!(persistent_fits(100, 40, None, 65_536, 256, false), None);
    }
}
