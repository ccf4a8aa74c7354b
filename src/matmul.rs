//! Matrix products of a chosen precision: TF32 tensor cores (the default) or full f32.
//!
//! On CUDA, CubeCL's f32 matmul (what `Tensor::matmul` runs on `--backend cuda`) feeds the
//! tensor cores TF32 inputs: 10 mantissa bits, so each input is rounded by up to 2⁻¹¹ ≈ 4.9e-4
//! of its size and a product of two such matrices differs from the f32 product by ≈ 1e-4
//! relative. That is harmless for learning (the PyTorch reference runs cuDNN's TF32 as well) but
//! it is larger than the 1e-4 at which the memory models' step and sequence modes are compared:
//! S4D's sequence mode convolves with a Toeplitz matmul where its step mode runs the recurrence
//! in element-wise f32 (`fpmem selftest --backend cuda` measured 2.4e-4 with TF32).
//!
//! [`matmul`] is `Tensor::matmul` unless TF32 is switched off — `FPMEM_TF32=off` in the
//! environment, or [`set_tf32`]`(false)` — on a raw CubeCL backend (`src/cube.rs`), where it
//! runs cubek's register-tiled unit matmul (`Strategy::SimpleUnit`: f32 FMAs, no tensor cores),
//! forward and backward (`dA = dC·Bᵀ`, `dB = Aᵀ·dC`, both f32 as well). The memory models use it
//! for the products whose two modes compute differently: S4D's kernel convolution, initial-state
//! response and final state (`src/memory/s4d.rs`), and the Transformer's attention scores and
//! weighted values (`src/memory/transformer.rs`), and the GRU's hidden-side products (the generic
//! cell's `h W_hh`, the fused path's per-step products and its `dW_hh`; `src/memory/gru.rs`,
//! `gru_fused.rs`), so that with TF32 off the fused kernels are compared against an f32 reference
//! (the persistent kernels compute in f32 throughout). `Linear` layers stay on Burn's matmul (they
//! compute the same rows in both modes). On every other backend — ndarray, the fusion backends,
//! or operands whose batch dimensions differ (broadcast) — [`matmul`] is `Tensor::matmul`.
//!
//! Decision: TF32 stays the default (speed; §14 of `algorithms.md` counts on tensor cores) and
//! `fpmem selftest` switches it off for the conformance checks, which compare functions, not
//! roundings; the TF32 differences are reported beside them.
//!
//! ```
//! use burn::backend::NdArray;
//! use burn::tensor::Tensor;
//!
//! let dev = Default::default();
//! let a = Tensor::<NdArray, 3>::ones([2, 3, 4], &dev);
//! let b = Tensor::<NdArray, 3>::ones([2, 4, 5], &dev);
//! fpmem::matmul::set_tf32(false); // full f32 where the backend has it (not ndarray: no-op)
//! let c = fpmem::matmul::matmul(a, b); // [2, 3, 5], every entry 4
//! assert_eq!(c.dims(), [2, 3, 5]);
//! fpmem::matmul::set_tf32(true);
//! ```

use burn::tensor::Tensor;
use burn::tensor::backend::Backend;

use crate::cube::Switch;

static TF32: Switch = Switch::new("FPMEM_TF32");

/// TF32 tensor cores on (`true`, the default unless the environment has `FPMEM_TF32=off`) or
/// off (full-f32 [`matmul`] on the raw CubeCL backends) for the whole process.
pub fn set_tf32(on: bool) {
    TF32.set(on);
}

/// Whether [`matmul`] may use TF32 tensor cores.
pub fn tf32() -> bool {
    TF32.get()
}

/// The cubek kernel that [`matmul`] launches on a raw CubeCL backend while [`tf32`] is on
/// (with TF32 off it is always [`Kernel::Unit`]). [`Kernel::Burn`] — the default — leaves the
/// product to `Tensor::matmul` (without autotuning: cubek's `Strategy::Auto`, the simple cyclic
/// tensor-core kernel). The others exist to measure cubek's alternatives on a GPU
/// (`fpmem bench ops`); a kernel cubek refuses for a shape falls back to `Tensor::matmul`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kernel {
    /// `Tensor::matmul`.
    Burn,
    /// cubek `SimpleCyclicCmma` (what `Tensor::matmul` runs without autotuning).
    SimpleCyclic,
    /// cubek `DoubleCyclicCmma`: double-buffered shared-memory stages.
    DoubleCyclic,
    /// cubek `DoubleTilewiseCmma`.
    DoubleTilewise,
    /// cubek `OrderedDoubleCmma`.
    OrderedDouble,
    /// cubek `SpecializedCyclicCmma`: producer and consumer planes.
    SpecializedCyclic,
    /// cubek `DoubleTmaCmma`: Hopper's tensor memory accelerator loads.
    DoubleTma,
    /// cubek `SimpleUnit`: f32 FMAs, no tensor cores (what TF32 off runs).
    Unit,
}

impl Kernel {
    /// Every kernel, in the order `fpmem bench ops` times them.
    pub const ALL: [Kernel; 8] = [
        Kernel::Burn,
        Kernel::SimpleCyclic,
        Kernel::DoubleCyclic,
        Kernel::DoubleTilewise,
        Kernel::OrderedDouble,
        Kernel::SpecializedCyclic,
        Kernel::DoubleTma,
        Kernel::Unit,
    ];

    /// The name `FPMEM_MATMUL` takes.
    pub fn name(self) -> &'static str {
        match self {
            Kernel::Burn => "burn",
            Kernel::SimpleCyclic => "simple-cyclic",
            Kernel::DoubleCyclic => "double-cyclic",
            Kernel::DoubleTilewise => "double-tilewise",
            Kernel::OrderedDouble => "ordered-double",
            Kernel::SpecializedCyclic => "specialized-cyclic",
            Kernel::DoubleTma => "double-tma",
            Kernel::Unit => "unit",
        }
    }

    /// The kernel of that name.
    pub fn from_name(name: &str) -> Option<Kernel> {
        Kernel::ALL
            .into_iter()
            .find(|k| k.name().eq_ignore_ascii_case(name))
    }
}

static KERNEL: std::sync::atomic::AtomicU8 = std::sync::atomic::AtomicU8::new(u8::MAX);

/// Selects the kernel of [`matmul`] for the whole process (default: `FPMEM_MATMUL` from the
/// environment, else [`Kernel::Burn`]).
pub fn set_kernel(kernel: Kernel) {
    let i = Kernel::ALL.iter().position(|k| *k == kernel).unwrap_or(0);
    KERNEL.store(i as u8, std::sync::atomic::Ordering::Relaxed);
}

/// The kernel [`matmul`] uses while [`tf32`] is on.
pub fn kernel() -> Kernel {
    let i = KERNEL.load(std::sync::atomic::Ordering::Relaxed);
    if i == u8::MAX {
        let k = std::env::var("FPMEM_MATMUL")
            .ok()
            .and_then(|v| Kernel::from_name(&v))
            .unwrap_or(Kernel::Burn);
        set_kernel(k);
        return k;
    }
    Kernel::ALL.get(i as usize).copied().unwrap_or(Kernel::Burn)
}

/// Whether backend `B` has the full-f32 path (independent of [`tf32`]).
pub fn available<B: Backend>() -> bool {
    crate::cube::is_raw_cube::<B>()
}

/// `a·b` for `a: [..., M, K]`, `b: [..., K, P]` → `[..., M, P]` (batch dimensions equal; with
/// broadcast batch dimensions it is `Tensor::matmul`). Full f32 on the raw CubeCL backends when
/// [`tf32`] is off, else `Tensor::matmul`.
pub fn matmul<B: Backend, const D: usize>(a: Tensor<B, D>, b: Tensor<B, D>) -> Tensor<B, D> {
    let (da, db) = (a.dims(), b.dims());
    let own = !tf32() || kernel() != Kernel::Burn;
    if own && available::<B>() && da[..D - 2] == db[..D - 2] && da[D - 1] == db[D - 2] {
        #[cfg(any(feature = "cuda", feature = "wgpu"))]
        let (a, b) = match imp::dispatch((a, b)) {
            Ok(c) => return c,
            Err(back) => back,
        };
        return a.matmul(b);
    }
    a.matmul(b)
}

#[cfg(any(feature = "cuda", feature = "wgpu"))]
mod imp {
    #[cfg(feature = "cuda")]
    use crate::cube::CudaRaw;
    #[cfg(feature = "wgpu")]
    use crate::cube::WgpuRaw;
    use crate::cube::{prim, run_as, wrap};
    use burn::backend::Autodiff;
    use burn::backend::autodiff::checkpoint::base::Checkpointer;
    use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
    use burn::backend::autodiff::grads::Gradients;
    use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
    use burn::tensor::Tensor;
    use burn::tensor::backend::Backend;
    use burn::tensor::ops::{FloatTensor, FloatTensorOps};
    use burn_cubecl::kernel::matmul::init_matmul_output;
    use burn_cubecl::tensor::CubeTensor;
    use burn_cubecl::{BoolElement, CubeBackend, CubeRuntime, FloatElement, IntElement};
    use cubek::matmul::definition::{MatmulElems, MatmulGlobalElems};
    use cubek::matmul::launch::Strategy;
    use cubek::std::InputBinding;

    pub(super) type Inputs<B, const D: usize> = (Tensor<B, D>, Tensor<B, D>);

    pub(super) fn dispatch<B: Backend, const D: usize>(
        inputs: Inputs<B, D>,
    ) -> Result<Tensor<B, D>, Inputs<B, D>> {
        #[cfg(feature = "cuda")]
        let inputs = match try_on::<B, CudaRaw, D>(inputs) {
            Ok(y) => return Ok(y),
            Err(back) => back,
        };
        #[cfg(feature = "wgpu")]
        let inputs = match try_on::<B, WgpuRaw, D>(inputs) {
            Ok(y) => return Ok(y),
            Err(back) => back,
        };
        Err(inputs)
    }

    /// The product when `B` is `Raw` or `Autodiff<Raw>`.
    fn try_on<B: Backend, Raw: Precise, const D: usize>(
        inputs: Inputs<B, D>,
    ) -> Result<Tensor<B, D>, Inputs<B, D>> {
        let inputs = match run_as::<_, Inputs<Raw, D>, _, Tensor<Raw, D>>(inputs, |(a, b)| {
            wrap(Raw::precise(prim(a), prim(b)))
        }) {
            Ok(y) => return Ok(y),
            Err(back) => back,
        };
        run_as::<_, Inputs<Autodiff<Raw>, D>, _, Tensor<Autodiff<Raw>, D>>(inputs, |(a, b)| {
            wrap(autodiff_op::<Raw>(prim(a), prim(b)))
        })
    }

    trait Precise: Backend {
        /// `a·b` in f32 (no tensor cores); batch dimensions equal.
        fn precise(a: FloatTensor<Self>, b: FloatTensor<Self>) -> FloatTensor<Self>;
        /// The tensor with its last two dimensions swapped (a view).
        fn transpose(t: FloatTensor<Self>) -> FloatTensor<Self>;
    }

    impl<R: CubeRuntime, F: FloatElement, I: IntElement, BT: BoolElement> Precise
        for CubeBackend<R, F, I, BT>
    {
        fn precise(a: CubeTensor<R>, b: CubeTensor<R>) -> CubeTensor<R> {
            let dtype = a.dtype;
            let out = init_matmul_output(&a, &b, dtype);
            let mut dtypes = MatmulElems::from_globals(&MatmulGlobalElems {
                lhs: dtype.into(),
                rhs: dtype.into(),
                out: dtype.into(),
            });
            let client = out.client.clone();
            let strategy = match (super::tf32(), super::kernel()) {
                (false, _) | (true, super::Kernel::Unit) => {
                    Strategy::SimpleUnit(Default::default())
                }
                (true, super::Kernel::Burn) => Strategy::Auto,
                (true, super::Kernel::SimpleCyclic) => {
                    Strategy::SimpleCyclicCmma(Default::default())
                }
                (true, super::Kernel::DoubleCyclic) => {
                    Strategy::DoubleCyclicCmma(Default::default())
                }
                (true, super::Kernel::DoubleTilewise) => {
                    Strategy::DoubleTilewiseCmma(Default::default())
                }
                (true, super::Kernel::OrderedDouble) => {
                    Strategy::OrderedDoubleCmma(Default::default())
                }
                (true, super::Kernel::SpecializedCyclic) => {
                    Strategy::SpecializedCyclicCmma(Default::default())
                }
                (true, super::Kernel::DoubleTma) => Strategy::DoubleTmaCmma(Default::default()),
            };
            let launched = cubek::matmul::launch::launch_ref(
                &strategy,
                &client,
                InputBinding::new(a.clone().binding(), dtype.into()),
                InputBinding::new(b.clone().binding(), dtype.into()),
                out.clone().binding(),
                &mut dtypes,
            );
            match launched {
                Ok(()) => out,
                // The unit matmul has no layout or hardware requirement cubek could refuse for
                // f32; should it ever, Burn's own product is the right answer at lower precision.
                Err(_) => Self::float_matmul(a, b),
            }
        }

        fn transpose(t: CubeTensor<R>) -> CubeTensor<R> {
            let d = t.meta.shape().num_dims();
            Self::float_swap_dims(t, d - 2, d - 1)
        }
    }

    #[derive(Debug)]
    struct PreciseBackward;

    impl<B: Precise> Backward<B, 2> for PreciseBackward {
        type State = (FloatTensor<B>, FloatTensor<B>);

        fn backward(
            self,
            ops: Ops<Self::State, 2>,
            grads: &mut Gradients,
            _checkpointer: &mut Checkpointer,
        ) {
            let [n_a, n_b] = ops.parents;
            let dc = grads.consume::<B>(&ops.node);
            let (a, b) = ops.state;
            if let Some(node) = n_a {
                grads.register::<B>(node.id, B::precise(dc.clone(), B::transpose(b)));
            }
            if let Some(node) = n_b {
                grads.register::<B>(node.id, B::precise(B::transpose(a), dc));
            }
        }
    }

    fn autodiff_op<B: Precise>(
        a: FloatTensor<Autodiff<B>>,
        b: FloatTensor<Autodiff<B>>,
    ) -> FloatTensor<Autodiff<B>> {
        let nodes = [a.node.clone(), b.node.clone()];
        match PreciseBackward
            .prepare::<NoCheckpointing>(nodes)
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let c = B::precise(a.primitive.clone(), b.primitive.clone());
                prep.finish((a.primitive, b.primitive), c)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::precise(a.primitive, b.primitive)),
        }
    }
}

/// The full-f32 product against `Tensor::matmul` and against the same product in f64 on the
/// host, on backend `B` (part of `fpmem selftest`, name `precise-matmul`): for `[3, 17, 33] ×
/// [3, 33, 9]` (row-padded on CUDA) and a transposed right operand, the outputs' and both
/// gradients' largest difference to the f64 product (÷ max(1, max |reference|)), once with TF32
/// allowed and once without. Empty when `B` has no full-f32 path.
///
/// # Errors
/// None today; `Result` for symmetry with the other conformance checks.
pub fn check_precise<B: burn::tensor::backend::AutodiffBackend>(
    device: &B::Device,
    tol: f32,
) -> crate::Result<Vec<crate::memory::conformance::CheckReport>> {
    use crate::memory::conformance::{CheckReport, max_rel_diff};
    use burn::tensor::{Distribution, TensorData};
    if !available::<B>() {
        return Ok(Vec::new());
    }
    let was = tf32();
    let (bt, m, k, p) = (3usize, 17usize, 33usize, 9usize);
    let host = |t: &Tensor<B, 3>| -> Vec<f64> {
        t.clone()
            .into_data()
            .convert::<f32>()
            .to_vec::<f32>()
            .unwrap_or_default()
            .into_iter()
            .map(f64::from)
            .collect()
    };
    // c[i, r, s] = Σ_j a[i, r, j]·b[i, j, s] in f64 (a: [bt, m, k], b: [bt, k, p]).
    let product = |a: &[f64], b: &[f64], (m, k, p): (usize, usize, usize)| {
        let mut c = vec![0.0f64; bt * m * p];
        for i in 0..bt {
            for r in 0..m {
                for s in 0..p {
                    c[(i * m + r) * p + s] = (0..k)
                        .map(|j| a[(i * m + r) * k + j] * b[(i * k + j) * p + s])
                        .sum();
                }
            }
        }
        c
    };
    let to_tensor = |v: Vec<f64>, dims: [usize; 3]| {
        Tensor::<B::InnerBackend, 3>::from_data(
            TensorData::new(v.into_iter().map(|x| x as f32).collect::<Vec<_>>(), dims),
            device,
        )
    };
    let transpose = |v: &[f64], (r, c): (usize, usize)| {
        let mut t = vec![0.0; v.len()];
        for i in 0..bt {
            for a in 0..r {
                for b in 0..c {
                    t[(i * c + b) * r + a] = v[(i * r + a) * c + b];
                }
            }
        }
        t
    };
    let a = Tensor::<B, 3>::random([bt, m, k], Distribution::Normal(0.0, 1.0), device);
    let b_t = Tensor::<B, 3>::random([bt, p, k], Distribution::Normal(0.0, 1.0), device);
    let dc = Tensor::<B, 3>::random([bt, m, p], Distribution::Normal(0.0, 1.0), device);
    let (ha, hbt, hdc) = (host(&a), host(&b_t), host(&dc));
    let hb = transpose(&hbt, (p, k));
    // References: c = a·b, da = dc·bᵀ, db = aᵀ·dc.
    let c_ref = to_tensor(product(&ha, &hb, (m, k, p)), [bt, m, p]);
    let da_ref = to_tensor(product(&hdc, &hbt, (m, p, k)), [bt, m, k]);
    let db_ref = to_tensor(
        product(&transpose(&ha, (m, k)), &hdc, (k, m, p)),
        [bt, k, p],
    );
    let b_dense = to_tensor(hb.clone(), [bt, k, p]);
    let mut out = Vec::new();
    for (name, transposed) in [("dense", false), ("transposed-rhs", true)] {
        for allow_tf32 in [true, false] {
            set_tf32(allow_tf32);
            let ai = a.clone().detach().require_grad();
            let bi = if transposed {
                b_t.clone().detach().require_grad()
            } else {
                Tensor::<B, 3>::from_inner(b_dense.clone()).require_grad()
            };
            let rhs = if transposed {
                bi.clone().swap_dims(1, 2)
            } else {
                bi.clone()
            };
            let c = matmul(ai.clone(), rhs);
            let g = (c.clone() * dc.clone()).sum().backward();
            let da = ai.grad(&g);
            let db = bi
                .grad(&g)
                .map(|t| if transposed { t.swap_dims(1, 2) } else { t });
            let worst_grad = match (da, db) {
                (Some(da), Some(db)) => {
                    max_rel_diff(da, da_ref.clone()).max(max_rel_diff(db, db_ref.clone()))
                }
                _ => f32::INFINITY,
            };
            let mode = if allow_tf32 { "tf32" } else { "f32" };
            let group = format!("precise-matmul/{name}/{mode}");
            // With TF32 allowed the differences are reported, not judged (∞ tolerance).
            let tol = if allow_tf32 { f32::INFINITY } else { tol };
            out.push(CheckReport::diff(
                "vs_f64/outputs",
                &group,
                max_rel_diff(c.inner(), c_ref.clone()),
                tol,
                "a·b against the host's f64 product".into(),
            ));
            out.push(CheckReport::diff(
                "vs_f64/gradients",
                &group,
                worst_grad,
                tol,
                "dc·bᵀ and aᵀ·dc against f64".into(),
            ));
        }
    }
    set_tf32(was);
    Ok(out)
}
