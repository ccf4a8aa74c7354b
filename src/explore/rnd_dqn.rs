//! The RND explorer for discrete action spaces: a double DQN ([`super::dqn`]) trained on RND's
//! intrinsic reward ([`super::rnd`], the same module as URLB's RND explorer), with ε-greedy
//! behaviour. It stands in for URLB's DDPG where actions are discrete (POPGym's CartPole and
//! RepeatPrevious); everything else — the replay, the n-step batches, the reward rule and the
//! schedule — is the continuous explorer's ([`super::agent`]).
//!
//! Per environment step `t` (counting from 0 over the whole collection):
//! - act: for `t < seed_steps` a uniform action; afterwards ε-greedy on the online network,
//!   `argmax_a Q(o, a)` with probability `1 − ε`, a uniform action otherwise;
//! - learn: if `t ≥ seed_steps`, `t` is a multiple of `update_every` and a finished episode is
//!   in the replay, one update;
//! - record the transition; at the episode's end the episode becomes sampleable.
//!
//! One update ([`RndDqnAgent::update`]): a batch of n-step transitions `(o, a, R, Γ, o′)`; an
//! RND step on `o`; then a double-DQN step with the reward **replaced** by `r_int(o)`, the
//! intrinsic reward of the segment's first observation, and the bootstrap `Γ` (`γⁿ`, or 0 when
//! the episode terminated inside the segment), as the continuous explorer does. Because
//! `r_int > 0` and a termination stops the sum, longer episodes earn more intrinsic reward: on
//! CartPole the explorer learns to keep the pole up, which random actions rarely do.
//!
//! What it sees: the environment's observations only — for POPGym partial ones (CartPole's
//! `[x, θ]`, RepeatPrevious's newest suit) — stacked over the last `frame_stack` steps (2 by
//! default: `[o_{t−1}, o_t]`, from which CartPole's velocities can be read; a single
//! position-only frame cannot tell a rising pole from a falling one). The explorer has no other
//! memory; it only has to reach new observations, not act optimally. RND's novelty is measured
//! on the same input (the stacked observations), as the continuous explorer measures it on its
//! observation (for the DeepMind-Control domains, the unoccluded observation the datasets are
//! collected with). The physics state is stored in the dataset but never shown to the explorer;
//! the dataset stores the environment's own observations, not the stack.

use super::dqn::{Dqn, DqnBatch, DqnConfig, DqnMetrics, argmax};
use super::replay::EpisodeReplay;
use super::rnd::{Rnd, RndNetConfig, RunningVar};
use crate::envs::ActionSpace;
use crate::{Error, Result};
use burn::config::Config;
use burn::tensor::backend::AutodiffBackend;
use burn::tensor::{Tensor, TensorData};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Settings of the discrete RND explorer. The defaults are CPU-sized for POPGym (hidden 128,
/// RND 128 → 32, batch 128; URLB's DDPG explorer uses 1024 / 1024 → 512 / 1024) and learn
/// with lr 1e-3 (URLB: 1e-4, which on StatelessCartPoleHard moved the mean episode length
/// only from 21 to 31 steps in a 50,000-transition collection); the rest is URLB's RND (one
/// update every 2 steps after 4000 seed steps, 3-step returns, γ 0.99, τ 0.01, clip 5), plus
/// ε = 0.1.
#[derive(Config, Debug)]
pub struct RndDqnConfig {
    /// Observation width D.
    pub obs_dim: usize,
    /// Number of actions n.
    pub num_actions: usize,
    /// Hidden width of the Q network.
    #[config(default = 128)]
    pub hidden: usize,
    /// Hidden width of the RND predictor and target.
    #[config(default = 128)]
    pub rnd_hidden: usize,
    /// Output width of the RND predictor and target.
    #[config(default = 32)]
    pub rnd_rep_dim: usize,
    /// Adam learning rate of the Q network and the RND predictor.
    #[config(default = 1e-3)]
    pub lr: f64,
    /// Transitions per update.
    #[config(default = 128)]
    pub batch_size: usize,
    /// One update every this many environment steps.
    #[config(default = 2)]
    pub update_every: usize,
    /// Uniform-random actions and no updates for this many environment steps.
    #[config(default = 4000)]
    pub seed_steps: usize,
    /// Probability of a uniform action after the seed steps.
    #[config(default = 0.1)]
    pub epsilon: f64,
    /// The explorer's input is the last `frame_stack` observations, concatenated oldest first
    /// (the reset observation repeated at the start of an episode), `[frame_stack · D]`: with
    /// 2, position-only CartPole's velocities become inferable from one input.
    #[config(default = 2)]
    pub frame_stack: usize,
    /// n of the n-step returns.
    #[config(default = 3)]
    pub nstep: usize,
    /// Discount γ.
    #[config(default = 0.99)]
    pub gamma: f64,
    /// Polyak rate of the target network (every update).
    #[config(default = 0.01)]
    pub tau: f64,
    /// `rnd_scale`.
    #[config(default = 1.0)]
    pub rnd_scale: f64,
    /// Clamp of the normalised RND input.
    #[config(default = 5.0)]
    pub obs_clip: f64,
    /// Replay capacity in transitions (FIFO over whole episodes).
    #[config(default = 1_000_000)]
    pub replay_capacity: usize,
}

impl RndDqnConfig {
    /// Width of the explorer's input (and of RND's and the replay's observations),
    /// `frame_stack · obs_dim`.
    pub fn input_dim(&self) -> usize {
        self.frame_stack * self.obs_dim
    }

    /// The DQN part.
    pub fn dqn(&self) -> DqnConfig {
        DqnConfig::new(self.input_dim(), self.num_actions)
            .with_hidden(self.hidden)
            .with_lr(self.lr)
            .with_tau(self.tau)
    }

    /// The RND module's part.
    pub fn rnd(&self) -> RndNetConfig {
        RndNetConfig::new(self.input_dim())
            .with_hidden(self.rnd_hidden)
            .with_rep_dim(self.rnd_rep_dim)
            .with_lr(self.lr)
            .with_obs_clip(self.obs_clip)
            .with_scale(self.rnd_scale)
    }

    /// Builds the explorer for an environment with `action_space`; everything random (weights,
    /// ε draws, replay sampling) comes from generators seeded by `seed`.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for a continuous action space or one of another size than
    /// `num_actions`, a batch smaller than 2 (RND normalises with batch statistics), zero
    /// `update_every`, `ε ∉ [0, 1]`, or any impossible network setting.
    pub fn init<B: AutodiffBackend>(
        &self,
        action_space: &ActionSpace,
        device: &B::Device,
        seed: u64,
    ) -> Result<RndDqnAgent<B>> {
        match action_space {
            ActionSpace::Discrete(n) if *n == self.num_actions => {}
            ActionSpace::Discrete(n) => {
                return Err(Error::InvalidConfig(format!(
                    "discrete RND explorer built for {} actions, the environment has {n}",
                    self.num_actions
                )));
            }
            other => {
                return Err(Error::InvalidConfig(format!(
                    "the discrete RND explorer (DQN) needs a discrete action space, got {}",
                    other.describe()
                )));
            }
        }
        if self.batch_size < 2 {
            return Err(Error::InvalidConfig(format!(
                "RND batch size must be ≥ 2 (batch-statistics normalisation), got {}",
                self.batch_size
            )));
        }
        if self.update_every == 0 {
            return Err(Error::InvalidConfig("update_every must be ≥ 1".into()));
        }
        if self.frame_stack == 0 {
            return Err(Error::InvalidConfig("frame_stack must be ≥ 1".into()));
        }
        if !(0.0..=1.0).contains(&self.epsilon) {
            return Err(Error::InvalidConfig(format!(
                "epsilon must lie in [0, 1], got {}",
                self.epsilon
            )));
        }
        let mut init_rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5EED_D017_0000_0001);
        let dqn = self.dqn().init::<B>(&mut init_rng, device)?;
        let rnd = self.rnd().init::<B>(&mut init_rng, device)?;
        let replay = EpisodeReplay::new(
            self.input_dim(),
            1,
            self.nstep,
            self.gamma,
            self.replay_capacity,
        )?;
        Ok(RndDqnAgent {
            config: self.clone(),
            dqn,
            rnd,
            replay,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x5EED_D017_0000_0002),
            device: device.clone(),
            steps: 0,
            last_action: None,
            stacked: Vec::new(),
            episode_intrinsic: (0.0, 0),
            last_metrics: None,
        })
    }
}

/// What one [`RndDqnAgent::update`] reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RndDqnMetrics {
    /// `rnd/loss`: the predictor's loss before its step.
    pub rnd_loss: f64,
    /// `rnd/intrinsic_reward`: the batch mean of `r_int`.
    pub intrinsic_reward: f64,
    /// The DQN's loss and mean Q.
    pub dqn: DqnMetrics,
}

/// The discrete RND explorer (module docs): double DQN + RND + replay + ε-greedy behaviour.
pub struct RndDqnAgent<B: AutodiffBackend> {
    config: RndDqnConfig,
    dqn: Dqn<B>,
    rnd: Rnd<B>,
    replay: EpisodeReplay,
    rng: ChaCha8Rng,
    device: B::Device,
    steps: u64,
    last_action: Option<usize>,
    /// The last `frame_stack` observations, oldest first, `[frame_stack · D]`.
    stacked: Vec<f32>,
    episode_intrinsic: (f64, usize),
    last_metrics: Option<RndDqnMetrics>,
}

impl<B: AutodiffBackend> RndDqnAgent<B> {
    /// Starts an episode at its reset observation.
    ///
    /// # Errors
    /// [`Error::Shape`] for an observation of the wrong width.
    pub fn begin_episode(&mut self, obs: &[f32]) -> Result<()> {
        self.check_obs(obs)?;
        self.stacked = obs.repeat(self.config.frame_stack);
        self.replay.start_episode(&self.stacked)?;
        self.last_action = None;
        self.episode_intrinsic = (0.0, 0);
        Ok(())
    }

    fn check_obs(&self, obs: &[f32]) -> Result<()> {
        if obs.len() != self.config.obs_dim {
            return Err(Error::Shape {
                what: "RND explorer observation".into(),
                expected: format!("width {}", self.config.obs_dim),
                got: format!("width {}", obs.len()),
            });
        }
        Ok(())
    }

    /// Appends `obs` to the stacked input (the oldest frame drops out).
    fn push_frame(&mut self, obs: &[f32]) {
        let d = self.config.obs_dim;
        if self.stacked.len() != self.config.input_dim() {
            self.stacked = obs.repeat(self.config.frame_stack);
        } else {
            self.stacked.drain(..d);
            self.stacked.extend_from_slice(obs);
        }
    }

    /// The behaviour action (an index) for `obs`, the newest observation (module docs; the
    /// network sees the stacked frames ending with it).
    ///
    /// # Errors
    /// [`Error::Shape`] for an observation of the wrong width.
    pub fn act(&mut self, obs: &[f32]) -> Result<usize> {
        self.check_obs(obs)?;
        let d = self.config.obs_dim;
        if self.stacked.len() != self.config.input_dim()
            || self.stacked[self.stacked.len() - d..] != *obs
        {
            // Not the observation the episode is at (e.g. no begin_episode): restart the stack.
            self.stacked = obs.repeat(self.config.frame_stack);
        }
        let n = self.config.num_actions;
        let a = if (self.steps as usize) < self.config.seed_steps
            || self.rng.random::<f64>() < self.config.epsilon
        {
            self.rng.random_range(0..n)
        } else {
            argmax(&self.dqn.q_values(&self.stacked)?)
        };
        self.last_action = Some(a);
        Ok(a)
    }

    /// Records the step that followed the last [`act`](Self::act): its reward, whether it
    /// terminated the MDP (discount 0), the next observation, and whether the episode is over.
    /// Learns first when an update is due (module docs) and returns its metrics.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] without a preceding `act`; errors of [`update`](Self::update).
    pub fn observe(
        &mut self,
        reward: f64,
        terminated: bool,
        next_obs: &[f32],
        episode_over: bool,
    ) -> Result<Option<RndDqnMetrics>> {
        let Some(action) = self.last_action.take() else {
            return Err(Error::InvalidConfig(
                "RndDqnAgent::observe without a preceding act".into(),
            ));
        };
        let t = self.steps;
        let due = t >= self.config.seed_steps as u64
            && t.is_multiple_of(self.config.update_every as u64)
            && self.replay.can_sample();
        let metrics = if due { Some(self.update()?) } else { None };
        let discount = if terminated { 0.0 } else { 1.0 };
        self.check_obs(next_obs)?;
        self.push_frame(next_obs);
        self.replay
            .push(&[action as f32], reward as f32, discount, &self.stacked)?;
        if episode_over {
            self.replay.end_episode();
        }
        self.steps += 1;
        Ok(metrics)
    }

    /// One update (module docs) from the replay.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] if the replay has no finished episode of `nstep` steps;
    /// [`Error::NonFinite`] for a NaN/∞ loss.
    pub fn update(&mut self) -> Result<RndDqnMetrics> {
        let d = self.config.input_dim();
        let b = self.replay.sample(self.config.batch_size, &mut self.rng)?;
        let n = b.len;
        let obs_in = Tensor::<B::InnerBackend, 2>::from_data(
            TensorData::new(b.obs.clone(), [n, d]),
            &self.device,
        );
        let rnd = self.rnd.update(obs_in)?;
        let intrinsic = rnd.intrinsic.iter().map(|&v| v as f64).sum::<f64>() / n as f64;
        let batch = DqnBatch {
            len: n,
            obs: b.obs,
            action: b.action.iter().map(|&a| a as usize).collect(),
            reward: rnd.intrinsic,
            discount: b.discount,
            next_obs: b.next_obs,
        };
        let dqn = self.dqn.update(&batch)?;
        let m = RndDqnMetrics {
            rnd_loss: rnd.loss,
            intrinsic_reward: intrinsic,
            dqn,
        };
        self.episode_intrinsic.0 += intrinsic;
        self.episode_intrinsic.1 += 1;
        self.last_metrics = Some(m);
        Ok(m)
    }

    /// Mean of the batch-mean intrinsic rewards of the updates in the current episode (`None`
    /// before the first update of the episode).
    pub fn episode_intrinsic_reward(&self) -> Option<f64> {
        let (s, k) = self.episode_intrinsic;
        (k > 0).then(|| s / k as f64)
    }

    /// Environment steps recorded so far.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// The last update's metrics.
    pub fn last_metrics(&self) -> Option<RndDqnMetrics> {
        self.last_metrics
    }

    /// The replay.
    pub fn replay(&self) -> &EpisodeReplay {
        &self.replay
    }

    /// Mutable replay (to seed it with episodes, e.g. in tests).
    pub fn replay_mut(&mut self) -> &mut EpisodeReplay {
        &mut self.replay
    }

    /// The DQN learner.
    pub fn dqn(&self) -> &Dqn<B> {
        &self.dqn
    }

    /// The RND module.
    pub fn rnd(&self) -> &Rnd<B> {
        &self.rnd
    }

    /// The running variance of the prediction error.
    pub fn running_var(&self) -> RunningVar {
        self.rnd.running_var()
    }

    /// The settings.
    pub fn config(&self) -> &RndDqnConfig {
        &self.config
    }
}
