//! Network building blocks shared by FB, HILP and TD3 (`algorithms.md` §3).
//!
//! Initialisation: Burn's `Linear` default (Kaiming-uniform with gain 1/√3, i.e. weights and
//! biases `U(±1/√fan_in)`) is PyTorch's default, which the authors used (§1); no orthogonal init.

use super::relu::linear_relu;
use crate::rows::linear;
use burn::config::Config;
use burn::module::Module;
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::activation::tanh;
use burn::tensor::backend::Backend;
use burn::tensor::{Distribution, Tensor};

use super::ln_tanh::linear_ln_tanh;
use super::losses::sphere_normalize;
use crate::optim::AdamConfig;

/// `Pre(in → w)`: Linear(in, w) → LayerNorm(w) → tanh → Linear(w, w) → ReLU — the paper's
/// "LayerNorm + tanh in the first layer" preprocessor.
#[derive(Module, Debug)]
pub struct Pre<B: Backend> {
    l1: Linear<B>,
    norm: LayerNorm<B>,
    l2: Linear<B>,
}

/// Config of [`Pre`].
#[derive(Config, Debug)]
pub struct PreConfig {
    /// Input width.
    pub d_input: usize,
    /// Output (and hidden) width; the paper: 512.
    #[config(default = 512)]
    pub d_output: usize,
}

impl PreConfig {
    /// Builds the module.
    pub fn init<B: Backend>(&self, device: &B::Device) -> Pre<B> {
        Pre {
            l1: LinearConfig::new(self.d_input, self.d_output).init(device),
            norm: LayerNormConfig::new(self.d_output)
                .with_epsilon(super::ln_tanh::EPSILON)
                .init(device),
            l2: LinearConfig::new(self.d_output, self.d_output).init(device),
        }
    }
}

impl<B: Backend> Pre<B> {
    /// `[..., in] → [..., w]`.
    pub fn forward<const D: usize>(&self, x: Tensor<B, D>) -> Tensor<B, D> {
        linear_relu(&self.l2, linear_ln_tanh(&self.l1, &self.norm, x))
    }
}

/// A two-layer MLP head: Linear(in, hidden) → ReLU → Linear(hidden, out), optionally followed by
/// tanh. `FHead(1024 → d)` of F and ψ, and `ActorHead(1024 → n_a)` with tanh.
#[derive(Module, Debug)]
pub struct Head<B: Backend> {
    l1: Linear<B>,
    l2: Linear<B>,
    tanh: bool,
}

/// Config of [`Head`].
#[derive(Config, Debug)]
pub struct HeadConfig {
    /// Input width (the paper: 1024 = two concatenated 512-wide embeddings).
    pub d_input: usize,
    /// Hidden width; the paper: 1024.
    #[config(default = 1024)]
    pub d_hidden: usize,
    /// Output width.
    pub d_output: usize,
    /// Apply tanh to the output (actor heads).
    #[config(default = false)]
    pub tanh: bool,
}

impl HeadConfig {
    /// Builds the module.
    pub fn init<B: Backend>(&self, device: &B::Device) -> Head<B> {
        Head {
            l1: LinearConfig::new(self.d_input, self.d_hidden).init(device),
            l2: LinearConfig::new(self.d_hidden, self.d_output).init(device),
            tanh: self.tanh,
        }
    }
}

impl<B: Backend> Head<B> {
    /// `[N, in] → [N, out]`.
    pub fn forward(&self, x: Tensor<B, 2>) -> Tensor<B, 2> {
        let y = linear(&self.l2, linear_relu(&self.l1, x));
        if self.tanh { tanh(y) } else { y }
    }
}

/// `BNet(n_g → d)`: Linear(n_g, w) → LayerNorm → tanh → Linear(w, w) → ReLU → Linear(w, d),
/// then `B = √d · x / ‖x‖₂` (radius √d; `eps = 1e-12` as PyTorch's `F.normalize`).
#[derive(Module, Debug)]
pub struct BNet<B: Backend> {
    pre: Pre<B>,
    out: Linear<B>,
    d: usize,
}

/// Config of [`BNet`].
#[derive(Config, Debug)]
pub struct BNetConfig {
    /// Goal width `n_g`.
    pub d_goal: usize,
    /// Hidden width; the paper: 512.
    #[config(default = 512)]
    pub d_hidden: usize,
    /// Latent dimension `d`; the paper: 50.
    #[config(default = 50)]
    pub d_latent: usize,
}

impl BNetConfig {
    /// Builds the module.
    pub fn init<B: Backend>(&self, device: &B::Device) -> BNet<B> {
        BNet {
            pre: PreConfig::new(self.d_goal)
                .with_d_output(self.d_hidden)
                .init(device),
            out: LinearConfig::new(self.d_hidden, self.d_latent).init(device),
            d: self.d_latent,
        }
    }
}

impl<B: Backend> BNet<B> {
    /// `g: [N, n_g] → B(g): [N, d]`, every row of norm √d.
    pub fn forward(&self, g: Tensor<B, 2>) -> Tensor<B, 2> {
        sphere_normalize(self.out.forward(self.pre.forward(g)))
    }

    /// Latent dimension `d`.
    pub fn latent_dim(&self) -> usize {
        self.d
    }
}

/// HILP's Hilbert representation `φ(n_g → d)` (`algorithms.md` §7.1): Linear(n_g, w) →
/// LayerNorm → tanh → Linear(w, w) → ReLU → Linear(w, d), i.e. [`Pre`] + Linear, optionally
/// L2-normalised to radius √d (the authors' code; original HILP does not normalise).
#[derive(Module, Debug)]
pub struct PhiNet<B: Backend> {
    pre: Pre<B>,
    out: Linear<B>,
    normalize: bool,
}

/// Config of [`PhiNet`].
#[derive(Config, Debug)]
pub struct PhiNetConfig {
    /// Goal width `n_g`.
    pub d_goal: usize,
    /// Hidden width; the paper: 512.
    #[config(default = 512)]
    pub d_hidden: usize,
    /// Latent dimension `d`; the paper: 50.
    #[config(default = 50)]
    pub d_latent: usize,
    /// Scale every output row to norm √d (the authors' code).
    #[config(default = true)]
    pub normalize: bool,
}

impl PhiNetConfig {
    /// Builds the module.
    pub fn init<B: Backend>(&self, device: &B::Device) -> PhiNet<B> {
        PhiNet {
            pre: PreConfig::new(self.d_goal)
                .with_d_output(self.d_hidden)
                .init(device),
            out: LinearConfig::new(self.d_hidden, self.d_latent).init(device),
            normalize: self.normalize,
        }
    }
}

impl<B: Backend> PhiNet<B> {
    /// `g: [N, n_g] → φ(g): [N, d]`.
    pub fn forward(&self, g: Tensor<B, 2>) -> Tensor<B, 2> {
        let x = self.out.forward(self.pre.forward(g));
        if self.normalize {
            sphere_normalize(x)
        } else {
            x
        }
    }
}

/// The TD3-style smoothed policy sample (§3): `a = clamp(μ + clamp(σ·ε, −c, c), −1+1e−6,
/// 1−1e−6)` with `ε ~ N(0, I)`; the outer clamp is straight-through, so `∂a/∂μ = I`.
///
/// `mu: [N, n_a]` in `[-1, 1]`. `sigma = 0` returns `mu` clamped the same way.
pub fn smoothed_sample<B: Backend>(mu: Tensor<B, 2>, sigma: f64, clip: f64) -> Tensor<B, 2> {
    let noise = if sigma > 0.0 {
        mu.random_like(Distribution::Normal(0.0, 1.0))
            .mul_scalar(sigma)
            .clamp(-clip, clip)
    } else {
        mu.zeros_like()
    };
    let x = mu + noise;
    let clamped = x.clone().clamp(-1.0 + 1e-6, 1.0 - 1e-6);
    // Straight-through: forward value = clamped, gradient = identity.
    x.clone() + (clamped - x).detach()
}

/// The Adam every agent uses (`algorithms.md` §1: β = (0.9, 0.999), eps 1e-8, no weight decay),
/// with the element-wise gradient clamp `±v` when `grad_clamp = Some(v)` (§13.1).
pub fn adam(grad_clamp: Option<f32>) -> AdamConfig {
    AdamConfig::new()
        .with_epsilon(1e-8)
        .with_grad_clamp(grad_clamp)
}
