//! How F (or ψ) and π read the history: [`HistoryEnc`], one of the two encoders of the paper.
//!
//! - **Memory** (FB-M, HILP-M, the paper §5): a [`MemEnc`] over the window's (observation,
//!   action) tokens — the critic pairs each observation with the action taken at it, the actor
//!   with the previous action — and the z-branch sees only the newest observation.
//! - **Stack** (FB-stack, HILP-stack, the paper §6): a [`StackEnc`] over the raw frame stack
//!   `s_t` of the window's newest observations, with only the current action for F and no
//!   action for π; the z-branch sees `s_t` ([`super::stack`]).
//!
//! Both read the same sampled windows, so the update loops and policies of FB and HILP are
//! written once for both; the two places the wiring differs (where the actor is trained, and
//! the discrete F's per-action outputs) are in [`super::fb`].

use super::encoder::{MemEnc, MemEncConfig};
use super::stack::{StackEnc, StackEncConfig};
use crate::memory::{AnyState, MemoryConfig};
use crate::{Error, Result};
use burn::config::Config;
use burn::module::Module;
use burn::tensor::backend::Backend;
use burn::tensor::{Int, Tensor};

/// Which encoder F (or ψ) and π use.
#[derive(Config, Debug)]
pub enum HistoryConfig {
    /// FB-M / HILP-M: this memory core inside a [`MemEnc`] (its input width must be the
    /// encoder width). A [`MemoryConfig::Stack`] core here is the frame stack of preprocessed
    /// (observation, previous action) tokens — not the paper's FB-stack (see
    /// `TrainConfig::stack_variant`).
    Memory(MemoryConfig),
    /// FB-stack / HILP-stack: MLPs over the raw `frames`-observation stack (the paper: 4).
    Stack(StackConfig),
}

/// Options of the [`HistoryConfig::Stack`] encoder.
#[derive(Config, Debug)]
pub struct StackConfig {
    /// Frames `k` of the stack; the paper: 4.
    #[config(default = 4)]
    pub frames: usize,
}

impl From<MemoryConfig> for HistoryConfig {
    fn from(m: MemoryConfig) -> Self {
        HistoryConfig::Memory(m)
    }
}

impl HistoryConfig {
    /// The memory core, for the memory encoder.
    pub fn memory(&self) -> Option<&MemoryConfig> {
        match self {
            HistoryConfig::Memory(m) => Some(m),
            HistoryConfig::Stack(_) => None,
        }
    }

    /// The frames of the stack encoder.
    pub fn stack_frames(&self) -> Option<usize> {
        match self {
            HistoryConfig::Memory(_) => None,
            HistoryConfig::Stack(s) => Some(s.frames),
        }
    }

    /// Builds an encoder for observations of width `d_obs` and actions of width `d_action`
    /// (`d_action = 0`: the stack encoder reads no action; the memory encoder's tokens always
    /// carry one, so it must be the action width), `w = d_model` wide.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for a core of another input width, zero frames, or a core that
    /// cannot be built.
    pub(crate) fn init<B: Backend>(
        &self,
        d_obs: usize,
        d_action: usize,
        d_model: usize,
        device: &B::Device,
    ) -> Result<HistoryEnc<B>> {
        Ok(match self {
            HistoryConfig::Memory(core) => HistoryEnc::Memory(
                MemEncConfig::new(d_obs + d_action, core.clone())
                    .with_d_model(d_model)
                    .init(device)?,
            ),
            HistoryConfig::Stack(s) => {
                if s.frames == 0 {
                    return Err(Error::InvalidConfig(
                        "the frame stack needs at least 1 frame".into(),
                    ));
                }
                HistoryEnc::Stack(
                    StackEncConfig::new(d_obs, d_action)
                        .with_frames(s.frames)
                        .with_d_model(d_model)
                        .init(device)?,
                )
            }
        })
    }

    /// Width of what the z-branch reads besides z: `n_o` (the newest observation) or `k·n_o`
    /// (the stack).
    pub(crate) fn z_obs_width(&self, d_obs: usize) -> usize {
        self.stack_frames().map_or(d_obs, |k| k * d_obs)
    }
}

/// The encoder of F (or ψ) or π; see the [module docs](self).
#[derive(Module, Debug)]
#[allow(clippy::large_enum_variant)] // built once per network; boxing is not a Burn module
pub enum HistoryEnc<B: Backend> {
    /// FB-M / HILP-M.
    Memory(MemEnc<B>),
    /// FB-stack / HILP-stack.
    Stack(StackEnc<B>),
}

/// What an encoder reads off a window: the embedding `e: [N, w]` and the observation part of
/// the z-branch's input, `[N, n_o]` (memory: the newest observation) or `[N, k·n_o]` (stack).
pub(crate) struct Read<B: Backend> {
    pub(crate) e: Tensor<B, 2>,
    pub(crate) obs: Tensor<B, 2>,
}

impl<B: Backend> HistoryEnc<B> {
    /// Whether this is the stack encoder.
    pub fn is_stack(&self) -> bool {
        matches!(self, HistoryEnc::Stack(_))
    }

    /// Reads a window `obs: [N, L, n_o]` with `actions: [N, L, n_a]` and `first_step: [N]`.
    ///
    /// - memory: `MemEnc(concat(obs, actions))` token by token (the caller aligns the actions:
    ///   the action at each observation for F, the previous one for π), z-branch on `o_t`;
    /// - stack: `Pre(concat(s_t, a_t))` with `a_t` the window's newest action when the branch
    ///   takes one (F with continuous actions), else `Pre(s_t)`; z-branch on `s_t`.
    ///
    /// # Errors
    /// Shape errors of the encoders (the stack needs `L ≥ k`).
    pub(crate) fn read(
        &self,
        obs: Tensor<B, 3>,
        actions: Tensor<B, 3>,
        first_step: Tensor<B, 1, Int>,
    ) -> Result<Read<B>> {
        match self {
            HistoryEnc::Memory(enc) => {
                let newest = last(obs.clone());
                let e = enc.forward_window(Tensor::cat(vec![obs, actions], 2), first_step)?;
                Ok(Read { e, obs: newest })
            }
            HistoryEnc::Stack(enc) => {
                let s = enc.stack(obs, first_step)?;
                let a = enc.takes_action().then(|| last(actions));
                Ok(Read {
                    e: enc.forward(s.clone(), a)?,
                    obs: s,
                })
            }
        }
    }

    /// The carried evaluation state at an episode start for `n` rollouts: the memory's initial
    /// state, or an empty frame stack (filled with copies of `o_0` on the first step).
    pub(crate) fn init_state(&self, n: usize, device: &B::Device) -> AnyState<B> {
        match self {
            HistoryEnc::Memory(enc) => enc.init_state(n, device),
            HistoryEnc::Stack(enc) => AnyState::Stack(enc.init_state(n, device)),
        }
    }

    /// One carried evaluation step of π's encoder: the token `(obs, prev_action)` (`[N, n_o]`,
    /// `[N, n_a]`; the stack ignores the action) from `state`.
    ///
    /// # Errors
    /// A state of the other encoder, or shape errors of the encoders.
    pub(crate) fn step(
        &self,
        obs: Tensor<B, 2>,
        prev_action: Tensor<B, 2>,
        state: AnyState<B>,
    ) -> Result<(Read<B>, AnyState<B>)> {
        match (self, state) {
            (HistoryEnc::Memory(enc), state) => {
                let (e, state) = enc.step(Tensor::cat(vec![obs.clone(), prev_action], 1), state)?;
                Ok((Read { e, obs }, state))
            }
            (HistoryEnc::Stack(enc), AnyState::Stack(state)) => {
                let (s, state) = enc.step(obs, state)?;
                let read = Read {
                    e: enc.forward(s.clone(), None)?,
                    obs: s,
                };
                Ok((read, AnyState::Stack(state)))
            }
            (HistoryEnc::Stack(_), other) => Err(Error::BadInput(format!(
                "the frame-stack encoder steps a frame-stack state, got a {} state",
                other.kind().name()
            ))),
        }
    }

    /// Refreshes the memory core's buffers (σ-reparameterisation power iteration); the stack
    /// has none.
    pub fn update_buffers(self) -> Self {
        match self {
            HistoryEnc::Memory(enc) => HistoryEnc::Memory(enc.update_buffers()),
            stack => stack,
        }
    }
}

/// The newest row of a window: `[N, L, D] → [N, D]`.
fn last<B: Backend>(x: Tensor<B, 3>) -> Tensor<B, 2> {
    let [n, l, d] = x.dims();
    x.slice([0..n, l - 1..l]).reshape([n, d])
}
