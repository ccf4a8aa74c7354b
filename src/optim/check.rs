//! The fused optimiser kernels against the generic arithmetic on one backend (part of
//! `fpmem selftest`, name `fused-optim`; `tests/optim.rs` runs it on WGPU/llvmpipe).

use burn::module::{AutodiffModule, Module, ModuleVisitor, Param};
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::optim::GradientsParams;
use burn::tensor::backend::{AutodiffBackend, Backend};
use burn::tensor::{Distribution, Tensor};

use super::{AdamConfig, available, blend, enabled, set_enabled};
use crate::Result;
use crate::memory::conformance::{CheckReport, max_rel_diff};

/// A small network whose parameters have the shapes that matter: row-padded matrices
/// (`[5, 7]`, `[7, 3]`), vectors, LayerNorm's γ and β.
#[derive(Module, Debug)]
struct Probe<B: Backend> {
    l1: Linear<B>,
    norm: LayerNorm<B>,
    l2: Linear<B>,
}

impl<B: Backend> Probe<B> {
    fn new(device: &B::Device) -> Self {
        Probe {
            l1: LinearConfig::new(5, 7).init(device),
            norm: LayerNormConfig::new(7).init(device),
            l2: LinearConfig::new(7, 3).init(device),
        }
    }

    fn forward(&self, x: Tensor<B, 2>) -> Tensor<B, 2> {
        self.l2
            .forward(self.norm.forward(self.l1.forward(x)).tanh())
    }
}

/// Every float parameter flattened, in traversal order.
struct Flat<B: Backend>(Vec<Tensor<B, 1>>);

impl<B: Backend> ModuleVisitor<B> for Flat<B> {
    fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<B, D>>) {
        let t = p.val();
        let n = t.shape().num_elements();
        self.0.push(t.reshape([n]));
    }
}

fn flat<B: Backend, M: Module<B>>(m: &M) -> Vec<Tensor<B, 1>> {
    let mut f = Flat(Vec::new());
    m.visit(&mut f);
    f.0
}

/// Largest difference over paired tensors, each ÷ max(1, max |reference|).
fn worst<B: Backend>(a: Vec<Tensor<B, 1>>, b: Vec<Tensor<B, 1>>) -> f32 {
    if a.len() != b.len() {
        return f32::INFINITY;
    }
    a.into_iter()
        .zip(b)
        .fold(0.0f32, |w, (a, b)| w.max(max_rel_diff(a, b)))
}

/// Four Adam steps (gradient clamp ±0.05, so both clamped and unclamped elements occur) of a
/// small network with the fused kernels and with the generic arithmetic from the same start,
/// and the Polyak blend of dense and strided (transposed) tensors both ways. Empty when `B`
/// has no fused optimiser kernels.
///
/// # Errors
/// None today; `Result` for symmetry with the other conformance checks.
pub fn check_fused<B: AutodiffBackend>(device: &B::Device, tol: f32) -> Result<Vec<CheckReport>> {
    if !available::<B>() {
        return Ok(Vec::new());
    }
    let was = enabled();
    let start = Probe::<B>::new(device);
    // Burn initialises parameters lazily, per clone: draw them once before cloning.
    let _ = flat(&start);
    let x = Tensor::<B, 2>::random([9, 5], Distribution::Normal(0.0, 1.0), device);
    let train = |fused: bool| {
        set_enabled(fused);
        let mut opt = AdamConfig::new().with_grad_clamp(Some(0.05)).init::<B>();
        let mut m = start.clone();
        for _ in 0..4 {
            let loss = m.forward(x.clone()).powf_scalar(2.0).sum();
            let grads = GradientsParams::from_grads(loss.backward(), &m);
            m = opt.step(1e-2, m, grads);
        }
        flat(&m.valid())
    };
    let fused = train(true);
    let generic = train(false);
    let moved = worst(generic.clone(), flat(&start.valid()));
    let mut adam = CheckReport::diff(
        "fused_vs_generic/adam",
        "optim",
        worst(fused, generic),
        tol,
        "4 steps, clamp ±0.05: every parameter ÷ max(1, max |p|)".into(),
    );
    if moved == 0.0 {
        adam.passed = false;
        adam.detail = "the generic steps did not move the parameters".into();
    }

    let r = |shape: [usize; 2]| {
        Tensor::<B::InnerBackend, 2>::random(shape, Distribution::Normal(0.0, 1.0), device)
    };
    let (a, b, c) = (r([6, 11]), r([6, 11]), r([11, 6]));
    let pairs = |fused: bool| {
        set_enabled(fused);
        let dense = blend(a.clone(), b.clone(), 0.01);
        let strided = blend(c.clone().transpose(), b.clone(), 0.3);
        vec![dense.reshape([66]), strided.reshape([66])]
    };
    let fused = pairs(true);
    let generic = pairs(false);
    set_enabled(was);
    let polyak = CheckReport::diff(
        "fused_vs_generic/blend",
        "optim",
        worst(fused, generic),
        tol,
        "(1 − τ)·a + τ·b, a [6, 11] dense and transposed".into(),
    );
    Ok(vec![adam, polyak])
}
