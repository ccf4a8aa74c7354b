//! `relu(x)` as one launch forward and one backward on the raw CubeCL backends (see
//! `src/cube.rs`), where Burn runs two each (a comparison `x ≤ 0`, then a masked fill; the
//! backward the same on the output). Elsewhere — ndarray, the fusion backends — it is
//! `burn::tensor::activation::relu`, the reference the kernel is compared against
//! (`tests/optim.rs` on WGPU, `fpmem selftest --only fused-relu` on CUDA). Same function:
//! `x ≤ 0` gives 0, NaN stays NaN, and the gradient is masked where the output is ≤ 0.
//!
//! Counted on WGPU (`scripts/launches.py`, CPU box, 2026-12-15, `--preset small`): an FB-stack
//! learning step launches 659 kernels with Burn's ReLU and 620 with this one, an FB-GRU (L = 8)
//! step 831 and 790 (every `Pre` and `Head` layer and the memory encoders' outputs use it). Not
//! yet timed on a GPU; on by default (an element-wise pass instead of two, the same function),
//! `FPMEM_FUSED_RELU=generic` switches it off.
//!
//! ```
//! use burn::backend::NdArray;
//! use burn::tensor::Tensor;
//!
//! let x = Tensor::<NdArray, 1>::from_floats([-1.0, 0.0, 2.0], &Default::default());
//! let y = fpmem::fp::relu::relu(x); // [0, 0, 2]
//! assert_eq!(y.into_data().to_vec::<f32>().unwrap(), vec![0.0, 0.0, 2.0]);
//! ```

use burn::tensor::Tensor;
use burn::tensor::backend::Backend;

use crate::cube::Switch;

static SWITCH: Switch = Switch::new("FPMEM_FUSED_RELU");

/// Turns the fused kernels on or off for the whole process (default on, unless the
/// environment has `FPMEM_FUSED_RELU=generic` or `off`).
pub fn set_enabled(enabled: bool) {
    SWITCH.set(enabled);
}

/// Whether the fused kernels are used on the backends that have them.
pub fn enabled() -> bool {
    SWITCH.get()
}

/// Whether backend `B` has the fused kernels (independent of [`enabled`]).
pub fn available<B: Backend>() -> bool {
    crate::cube::is_raw_cube::<B>()
}

/// `max(x, 0)` element-wise (Burn's `relu`), fused where available.
pub fn relu<B: Backend, const D: usize>(x: Tensor<B, D>) -> Tensor<B, D> {
    #[cfg(any(feature = "cuda", feature = "wgpu"))]
    let x = match enabled() && available::<B>() {
        true => match imp::dispatch(x) {
            Ok(y) => return y,
            Err(x) => x,
        },
        false => x,
    };
    burn::tensor::activation::relu(x)
}

#[cfg(any(feature = "cuda", feature = "wgpu"))]
mod imp {
    use super::super::relu_kernel::{relu_backward, relu_forward};
    #[cfg(feature = "cuda")]
    use crate::cube::CudaRaw;
    #[cfg(feature = "wgpu")]
    use crate::cube::WgpuRaw;
    use crate::cube::{elementwise_dims, prim, run_as, wrap};
    use burn::backend::Autodiff;
    use burn::backend::autodiff::checkpoint::base::Checkpointer;
    use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
    use burn::backend::autodiff::grads::Gradients;
    use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
    use burn::tensor::Tensor;
    use burn::tensor::backend::Backend;
    use burn::tensor::ops::FloatTensor;
    use burn_cubecl::tensor::CubeTensor;
    use burn_cubecl::{BoolElement, CubeBackend, CubeRuntime, FloatElement, IntElement};

    pub(super) fn dispatch<B: Backend, const D: usize>(
        x: Tensor<B, D>,
    ) -> Result<Tensor<B, D>, Tensor<B, D>> {
        #[cfg(feature = "cuda")]
        let x = match try_on::<B, CudaRaw, D>(x) {
            Ok(y) => return Ok(y),
            Err(back) => back,
        };
        #[cfg(feature = "wgpu")]
        let x = match try_on::<B, WgpuRaw, D>(x) {
            Ok(y) => return Ok(y),
            Err(back) => back,
        };
        Err(x)
    }

    /// The operation when `B` is `Raw` or `Autodiff<Raw>`.
    fn try_on<B: Backend, Raw: Fused, const D: usize>(
        x: Tensor<B, D>,
    ) -> Result<Tensor<B, D>, Tensor<B, D>> {
        let x = match run_as::<_, Tensor<Raw, D>, _, Tensor<Raw, D>>(x, |x| {
            wrap(Raw::forward(prim(x)))
        }) {
            Ok(y) => return Ok(y),
            Err(back) => back,
        };
        run_as::<_, Tensor<Autodiff<Raw>, D>, _, Tensor<Autodiff<Raw>, D>>(x, |x| {
            wrap(autodiff_op::<Raw>(prim(x)))
        })
    }

    trait Fused: Backend {
        fn forward(x: FloatTensor<Self>) -> FloatTensor<Self>;
        /// `dx` from the forward's output `y` and `dy`.
        fn backward(y: FloatTensor<Self>, dy: FloatTensor<Self>) -> FloatTensor<Self>;
    }

    impl<R: CubeRuntime, F: FloatElement, I: IntElement, BT: BoolElement> Fused
        for CubeBackend<R, F, I, BT>
    {
        fn forward(x: CubeTensor<R>) -> CubeTensor<R> {
            let shape = x.meta.shape().clone();
            let len = shape.num_elements();
            let y = burn_cubecl::ops::numeric::empty_device_dtype::<R>(
                x.client.clone(),
                x.device.clone(),
                shape,
                x.dtype,
            );
            let client = x.client.clone();
            let (count, dim) = elementwise_dims(&client, len);
            relu_forward::launch::<F, R>(
                &client,
                count,
                dim,
                x.into_tensor_arg(),
                y.clone().into_tensor_arg(),
                len,
            );
            y
        }

        fn backward(y: CubeTensor<R>, dy: CubeTensor<R>) -> CubeTensor<R> {
            let shape = y.meta.shape().clone();
            let len = shape.num_elements();
            let dx = burn_cubecl::ops::numeric::empty_device_dtype::<R>(
                y.client.clone(),
                y.device.clone(),
                shape,
                y.dtype,
            );
            let client = y.client.clone();
            let (count, dim) = elementwise_dims(&client, len);
            relu_backward::launch::<F, R>(
                &client,
                count,
                dim,
                y.into_tensor_arg(),
                dy.into_tensor_arg(),
                dx.clone().into_tensor_arg(),
                len,
            );
            dx
        }
    }

    #[derive(Debug)]
    struct ReluBackward;

    impl<B: Fused> Backward<B, 1> for ReluBackward {
        type State = FloatTensor<B>;

        fn backward(
            self,
            ops: Ops<Self::State, 1>,
            grads: &mut Gradients,
            _checkpointer: &mut Checkpointer,
        ) {
            let [n_x] = ops.parents;
            let dy = grads.consume::<B>(&ops.node);
            if let Some(node) = n_x {
                grads.register::<B>(node.id, B::backward(ops.state, dy));
            }
        }
    }

    fn autodiff_op<B: Fused>(x: FloatTensor<Autodiff<B>>) -> FloatTensor<Autodiff<B>> {
        match ReluBackward
            .prepare::<NoCheckpointing>([x.node.clone()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let y = B::forward(x.primitive);
                prep.finish(y.clone(), y)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::forward(x.primitive)),
        }
    }
}

/// The fused ReLU against Burn's on backend `B` (part of `fpmem selftest`, name
/// `fused-relu`): outputs and input gradients for a `[3, 5, 7]` input (row-padded on CUDA, with
/// exact zeros among the values) and a transposed `[40, 64]` view. Empty when `B` has no fused
/// kernels.
///
/// # Errors
/// None today; `Result` for symmetry with the other conformance checks.
pub fn check_fused<B: burn::tensor::backend::AutodiffBackend>(
    device: &B::Device,
    tol: f32,
) -> crate::Result<Vec<crate::memory::conformance::CheckReport>> {
    use crate::memory::conformance::{CheckReport, max_abs_diff};
    use burn::tensor::Distribution;
    if !available::<B>() {
        return Ok(Vec::new());
    }
    let was = enabled();
    let mut out = Vec::new();
    for (name, dims, transposed) in [
        ("relu/[3, 5, 7]", [3usize, 5, 7], false),
        ("relu/[40, 64]ᵀ", [1, 40, 64], true),
    ] {
        let n: usize = dims.iter().product();
        // Rounded to quarters, so that some inputs are exactly 0 (the masked boundary).
        let x0 = Tensor::<B, 1>::random([n], Distribution::Normal(0.0, 1.0), device)
            .mul_scalar(4.0)
            .round()
            .div_scalar(4.0)
            .inner();
        let dy = Tensor::<B, 1>::random([n], Distribution::Normal(0.0, 1.0), device).inner();
        let run = |fused: bool| {
            set_enabled(fused);
            let x = Tensor::<B, 1>::from_inner(x0.clone()).require_grad();
            let x3: Tensor<B, 3> = x.clone().reshape(dims);
            let x3 = if transposed { x3.swap_dims(1, 2) } else { x3 };
            let y = relu(x3);
            let dy3 = Tensor::<B, 1>::from_inner(dy.clone()).reshape(y.dims());
            let g = (y.clone() * dy3).sum().backward();
            let gx = x.grad(&g).map(|t| t.reshape([n]));
            (y.inner().reshape([n]), gx)
        };
        let (y_f, g_f) = run(true);
        let (y_g, g_g) = run(false);
        set_enabled(was);
        out.push(CheckReport::diff(
            "fused_vs_generic/outputs",
            name,
            max_abs_diff(y_f, y_g),
            tol,
            "relu(x)".into(),
        ));
        let dg = match (g_f, g_g) {
            (Some(a), Some(b)) => max_abs_diff(a, b),
            _ => f32::INFINITY,
        };
        out.push(CheckReport::diff(
            "fused_vs_generic/gradients",
            name,
            dg,
            tol,
            "x".into(),
        ));
    }
    Ok(out)
}
