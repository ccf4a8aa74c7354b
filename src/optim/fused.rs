//! Dispatch of the optimisation kernels: the raw CubeCL backends launch the kernels of
//! `kernel.rs`; every other backend (and every backend while the switch is off) runs the same
//! arithmetic as tensor operations, in the order of Burn's `Adam` and of fpmem's Polyak step.

use burn::tensor::Tensor;
use burn::tensor::backend::Backend;

use crate::cube::Switch;

static SWITCH: Switch = Switch::new("FPMEM_FUSED_OPTIM");

/// Turns the fused optimiser kernels on or off for the whole process (default: on, unless the
/// environment has `FPMEM_FUSED_OPTIM=generic` or `off`).
pub fn set_enabled(enabled: bool) {
    SWITCH.set(enabled);
}

/// Whether the fused optimiser kernels are used on the backends that have them.
pub fn enabled() -> bool {
    SWITCH.get()
}

/// Whether backend `B` has the fused optimiser kernels (independent of [`enabled`]).
pub fn available<B: Backend>() -> bool {
    crate::cube::is_raw_cube::<B>()
}

/// The scalars of one Adam step (all parameters of one optimiser share them).
#[derive(Debug, Clone, Copy)]
pub(crate) struct AdamScalars {
    pub clamp: Option<f32>,
    pub beta_1: f32,
    pub beta_2: f32,
    /// `√(1 − β₂ᵗ) / (1 − β₁ᵗ)`.
    pub factor: f32,
    /// `ε · √(1 − β₂ᵗ)`.
    pub eps_term: f32,
    pub lr: f64,
}

/// Parameter, gradient and the previous moments `(m, v)` (`None` at the first step).
pub(crate) type AdamInputs<B, const D: usize> = (
    Tensor<B, D>,
    Tensor<B, D>,
    Option<(Tensor<B, D>, Tensor<B, D>)>,
);

/// One Adam step of one parameter tensor: → `(p, m, v)` after the step. All tensors have the
/// parameter's shape.
pub(crate) fn adam_update<B: Backend, const D: usize>(
    inputs: AdamInputs<B, D>,
    s: &AdamScalars,
) -> (Tensor<B, D>, Tensor<B, D>, Tensor<B, D>) {
    let inputs = if enabled() {
        #[cfg(any(feature = "cuda", feature = "wgpu"))]
        match imp::adam(inputs, s) {
            Ok(out) => return out,
            Err(back) => back,
        }
        #[cfg(not(any(feature = "cuda", feature = "wgpu")))]
        inputs
    } else {
        inputs
    };
    adam_generic(inputs, s)
}

/// [`adam_update`] as Burn's `Adam` with value clipping computes it.
fn adam_generic<B: Backend, const D: usize>(
    (p, g, moments): AdamInputs<B, D>,
    s: &AdamScalars,
) -> (Tensor<B, D>, Tensor<B, D>, Tensor<B, D>) {
    let g = match s.clamp {
        Some(c) => {
            let above = g.clone().greater_elem(c);
            let below = g.clone().lower_elem(-c);
            g.mask_fill(above, c).mask_fill(below, -c)
        }
        None => g,
    };
    let (m, v) = match moments {
        Some((m, v)) => (
            m.mul_scalar(s.beta_1)
                .add(g.clone().mul_scalar(1.0 - s.beta_1)),
            v.mul_scalar(s.beta_2)
                .add(g.square().mul_scalar(1.0 - s.beta_2)),
        ),
        None => (
            g.clone().mul_scalar(1.0 - s.beta_1),
            g.square().mul_scalar(1.0 - s.beta_2),
        ),
    };
    let step = m
        .clone()
        .mul_scalar(s.factor)
        .div(v.clone().sqrt().add_scalar(s.eps_term));
    (p - step.mul_scalar(s.lr), m, v)
}

/// The Polyak blend `(1 − τ) · target + τ · online` of two tensors of one shape.
pub fn blend<B: Backend, const D: usize>(
    target: Tensor<B, D>,
    online: Tensor<B, D>,
    tau: f64,
) -> Tensor<B, D> {
    let pair = if enabled() {
        #[cfg(any(feature = "cuda", feature = "wgpu"))]
        match imp::blend((target, online), tau) {
            Ok(out) => return out,
            Err(back) => back,
        }
        #[cfg(not(any(feature = "cuda", feature = "wgpu")))]
        (target, online)
    } else {
        (target, online)
    };
    pair.0.mul_scalar(1.0 - tau) + pair.1.mul_scalar(tau)
}

#[cfg(any(feature = "cuda", feature = "wgpu"))]
mod imp {
    use super::super::kernel::{adam_step, blend as blend_kernel};
    use super::{AdamInputs, AdamScalars};
    #[cfg(feature = "cuda")]
    use crate::cube::CudaRaw;
    #[cfg(feature = "wgpu")]
    use crate::cube::WgpuRaw;
    use crate::cube::{elementwise_dims, prim, run_as, wrap};
    use burn::tensor::Tensor;
    use burn::tensor::backend::Backend;
    use burn_cubecl::tensor::CubeTensor;
    use burn_cubecl::{BoolElement, CubeBackend, CubeRuntime, FloatElement, IntElement};

    type Out<B, const D: usize> = (Tensor<B, D>, Tensor<B, D>, Tensor<B, D>);

    pub(super) fn adam<B: Backend, const D: usize>(
        inputs: AdamInputs<B, D>,
        s: &AdamScalars,
    ) -> Result<Out<B, D>, AdamInputs<B, D>> {
        #[cfg(feature = "cuda")]
        let inputs =
            match run_as::<_, AdamInputs<CudaRaw, D>, Out<B, D>, _>(inputs, |x| adam_raw(x, s)) {
                Ok(out) => return Ok(out),
                Err(back) => back,
            };
        #[cfg(feature = "wgpu")]
        let inputs =
            match run_as::<_, AdamInputs<WgpuRaw, D>, Out<B, D>, _>(inputs, |x| adam_raw(x, s)) {
                Ok(out) => return Ok(out),
                Err(back) => back,
            };
        Err(inputs)
    }

    pub(super) fn blend<B: Backend, const D: usize>(
        pair: (Tensor<B, D>, Tensor<B, D>),
        tau: f64,
    ) -> Result<Tensor<B, D>, (Tensor<B, D>, Tensor<B, D>)> {
        #[cfg(feature = "cuda")]
        let pair = match run_as::<_, (Tensor<CudaRaw, D>, Tensor<CudaRaw, D>), Tensor<B, D>, _>(
            pair,
            |(a, b)| blend_raw(a, b, tau),
        ) {
            Ok(out) => return Ok(out),
            Err(back) => back,
        };
        #[cfg(feature = "wgpu")]
        let pair = match run_as::<_, (Tensor<WgpuRaw, D>, Tensor<WgpuRaw, D>), Tensor<B, D>, _>(
            pair,
            |(a, b)| blend_raw(a, b, tau),
        ) {
            Ok(out) => return Ok(out),
            Err(back) => back,
        };
        Err(pair)
    }

    fn adam_raw<R: CubeRuntime, F: FloatElement, I: IntElement, BT: BoolElement, const D: usize>(
        (p, g, moments): AdamInputs<CubeBackend<R, F, I, BT>, D>,
        s: &AdamScalars,
    ) -> Out<CubeBackend<R, F, I, BT>, D> {
        type Bk<R, F, I, BT> = CubeBackend<R, F, I, BT>;
        let dims = p.dims();
        let device = p.device();
        let len = p.shape().num_elements();
        let empty = || prim::<Bk<R, F, I, BT>, D>(Tensor::empty(dims, &device));
        let (p_out, m_out, v_out): (CubeTensor<R>, CubeTensor<R>, CubeTensor<R>) =
            (empty(), empty(), empty());
        let p: CubeTensor<R> = prim(p);
        let g: CubeTensor<R> = prim(g);
        let first = moments.is_none();
        // At the first step the kernel does not read `m`, `v`: pass `p` in their place.
        let (m, v): (CubeTensor<R>, CubeTensor<R>) = match moments {
            Some((m, v)) => (prim(m), prim(v)),
            None => (p.clone(), p.clone()),
        };
        let client = p.client.clone();
        let (count, dim) = elementwise_dims(&client, len);
        adam_step::launch::<F, R>(
            &client,
            count,
            dim,
            p.into_tensor_arg(),
            g.into_tensor_arg(),
            m.into_tensor_arg(),
            v.into_tensor_arg(),
            p_out.clone().into_tensor_arg(),
            m_out.clone().into_tensor_arg(),
            v_out.clone().into_tensor_arg(),
            len,
            u32::from(first),
            u32::from(s.clamp.is_some()),
            s.clamp.unwrap_or(0.0),
            s.beta_1,
            s.beta_2,
            s.factor,
            s.eps_term,
            s.lr as f32,
        );
        (wrap(p_out), wrap(m_out), wrap(v_out))
    }

    fn blend_raw<
        R: CubeRuntime,
        F: FloatElement,
        I: IntElement,
        BT: BoolElement,
        const D: usize,
    >(
        a: Tensor<CubeBackend<R, F, I, BT>, D>,
        b: Tensor<CubeBackend<R, F, I, BT>, D>,
        tau: f64,
    ) -> Tensor<CubeBackend<R, F, I, BT>, D> {
        let dims = a.dims();
        let len = a.shape().num_elements();
        let out: CubeTensor<R> = prim(Tensor::<CubeBackend<R, F, I, BT>, D>::empty(
            dims,
            &a.device(),
        ));
        let a: CubeTensor<R> = prim(a);
        let b: CubeTensor<R> = prim(b);
        let client = a.client.clone();
        let (count, dim) = elementwise_dims(&client, len);
        blend_kernel::launch::<F, R>(
            &client,
            count,
            dim,
            a.into_tensor_arg(),
            b.into_tensor_arg(),
            out.clone().into_tensor_arg(),
            len,
            (1.0 - tau) as f32,
            tau as f32,
        );
        wrap(out)
    }
}
