//! The collection loop behind `fpmem collect`: an [`Explorer`] acts in an environment for a
//! number of episodes (or until a number of transitions, [`Budget`]), and every episode is
//! written atomically in the ExORL layout to `<out>/<env>/<explorer>/buffer/`
//! ([`Dataset::write_episode`]).
//!
//! An interrupted collection is not resumed: the explorer's state (networks, replay) lives in
//! memory only, so a new run collects from scratch (episode `e` of the new run replaces the
//! old run's episode `e`). The experiments collect into a hidden partial folder and rename it
//! into place when complete, so they never train on half a collection.

use super::agent::{RndAgent, RndConfig};
use super::rnd_dqn::{RndDqnAgent, RndDqnConfig};
use crate::data::{Dataset, EpisodeBuilder};
use crate::envs::check::random_action;
use crate::envs::{Action, ActionSpace, ContextualEnv, Step};
use crate::{Error, Result};
use burn::tensor::backend::AutodiffBackend;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};

/// An exploration policy that may learn from what it sees.
pub trait Explorer {
    /// The collector directory name of the ExORL layout (`random`, `rnd`).
    fn name(&self) -> &'static str;
    /// Starts an episode at its reset observation.
    fn begin_episode(&mut self, obs: &[f32]) -> Result<()>;
    /// The action for `obs`.
    fn act(&mut self, obs: &[f32]) -> Result<Action>;
    /// Sees the step that followed the last action (and may learn).
    fn observe(&mut self, step: &Step) -> Result<()>;
    /// A short status for a progress bar (e.g. the running intrinsic reward).
    fn status(&self) -> Option<String> {
        None
    }
}

/// Uniformly random actions from a generator seeded with `seed ^ 0x9E37_79B9_7F4A_7C15`
/// (`fpmem collect --policy random`).
#[derive(Debug, Clone)]
pub struct RandomExplorer {
    space: ActionSpace,
    rng: ChaCha8Rng,
}

impl RandomExplorer {
    /// A random explorer over `space`.
    pub fn new(space: ActionSpace, seed: u64) -> Self {
        RandomExplorer {
            space,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x9E37_79B9_7F4A_7C15),
        }
    }
}

impl Explorer for RandomExplorer {
    fn name(&self) -> &'static str {
        "random"
    }

    fn begin_episode(&mut self, _obs: &[f32]) -> Result<()> {
        Ok(())
    }

    fn act(&mut self, _obs: &[f32]) -> Result<Action> {
        Ok(random_action(&self.space, &mut self.rng))
    }

    fn observe(&mut self, _step: &Step) -> Result<()> {
        Ok(())
    }
}

impl<B: AutodiffBackend> Explorer for RndAgent<B> {
    fn name(&self) -> &'static str {
        "rnd"
    }

    fn begin_episode(&mut self, obs: &[f32]) -> Result<()> {
        RndAgent::begin_episode(self, obs)
    }

    fn act(&mut self, obs: &[f32]) -> Result<Action> {
        Ok(Action::from_f32(&RndAgent::act(self, obs)?))
    }

    fn observe(&mut self, step: &Step) -> Result<()> {
        RndAgent::observe(
            self,
            step.reward,
            step.terminated,
            &step.observation,
            step.terminated || step.truncated,
        )?;
        Ok(())
    }

    /// `r_int 0.123` (the mean over this episode's updates), or `seeding` before the first
    /// update.
    fn status(&self) -> Option<String> {
        Some(match self.episode_intrinsic_reward() {
            Some(r) => format!("r_int {r:.3}"),
            None if (self.steps() as usize) < self.config().seed_steps => "seeding".into(),
            None => "r_int -".into(),
        })
    }
}

impl<B: AutodiffBackend> Explorer for RndDqnAgent<B> {
    fn name(&self) -> &'static str {
        "rnd"
    }

    fn begin_episode(&mut self, obs: &[f32]) -> Result<()> {
        RndDqnAgent::begin_episode(self, obs)
    }

    fn act(&mut self, obs: &[f32]) -> Result<Action> {
        Ok(Action::Discrete(RndDqnAgent::act(self, obs)?))
    }

    fn observe(&mut self, step: &Step) -> Result<()> {
        RndDqnAgent::observe(
            self,
            step.reward,
            step.terminated,
            &step.observation,
            step.terminated || step.truncated,
        )?;
        Ok(())
    }

    /// `r_int 0.123` (the mean over this episode's updates), or `seeding` before the first
    /// update.
    fn status(&self) -> Option<String> {
        Some(match self.episode_intrinsic_reward() {
            Some(r) => format!("r_int {r:.3}"),
            None if (self.steps() as usize) < self.config().seed_steps => "seeding".into(),
            None => "r_int -".into(),
        })
    }
}

/// The RND explorer of an action space: URLB's (DDPG, [`RndAgent`]) for a continuous one, the
/// double DQN on the same intrinsic reward ([`RndDqnAgent`]) for a discrete one. Both write
/// their episodes under the collector name `rnd`.
pub enum RndExplorer<B: AutodiffBackend> {
    /// Continuous actions.
    Ddpg(Box<RndAgent<B>>),
    /// Discrete actions.
    Dqn(Box<RndDqnAgent<B>>),
}

impl<B: AutodiffBackend> RndExplorer<B> {
    /// Builds the explorer that fits `action_space`: `ddpg` for a box, `dqn` for a discrete
    /// space (the other is ignored; their `obs_dim` and action width/count must match the
    /// environment).
    ///
    /// # Errors
    /// The chosen configuration's [`RndConfig::init`] / [`RndDqnConfig::init`] errors.
    pub fn new(
        action_space: &ActionSpace,
        ddpg: &RndConfig,
        dqn: &RndDqnConfig,
        device: &B::Device,
        seed: u64,
    ) -> Result<Self> {
        Ok(match action_space {
            ActionSpace::Discrete(_) => {
                RndExplorer::Dqn(Box::new(dqn.init::<B>(action_space, device, seed)?))
            }
            ActionSpace::Continuous { .. } => {
                RndExplorer::Ddpg(Box::new(ddpg.init::<B>(action_space, device, seed)?))
            }
        })
    }

    fn inner(&self) -> &dyn Explorer {
        match self {
            RndExplorer::Ddpg(a) => a.as_ref(),
            RndExplorer::Dqn(a) => a.as_ref(),
        }
    }

    fn inner_mut(&mut self) -> &mut dyn Explorer {
        match self {
            RndExplorer::Ddpg(a) => a.as_mut(),
            RndExplorer::Dqn(a) => a.as_mut(),
        }
    }

    /// Environment steps recorded so far.
    pub fn steps(&self) -> u64 {
        match self {
            RndExplorer::Ddpg(a) => a.steps(),
            RndExplorer::Dqn(a) => a.steps(),
        }
    }

    /// Updates done (DDPG or DQN).
    pub fn updates(&self) -> u64 {
        match self {
            RndExplorer::Ddpg(a) => a.ddpg().updates(),
            RndExplorer::Dqn(a) => a.dqn().updates(),
        }
    }
}

impl<B: AutodiffBackend> Explorer for RndExplorer<B> {
    fn name(&self) -> &'static str {
        "rnd"
    }

    fn begin_episode(&mut self, obs: &[f32]) -> Result<()> {
        self.inner_mut().begin_episode(obs)
    }

    fn act(&mut self, obs: &[f32]) -> Result<Action> {
        self.inner_mut().act(obs)
    }

    fn observe(&mut self, step: &Step) -> Result<()> {
        self.inner_mut().observe(step)
    }

    fn status(&self) -> Option<String> {
        self.inner().status()
    }
}

/// How much a collection collects.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Budget {
    /// Exactly this many episodes.
    Episodes(usize),
    /// Whole episodes until at least this many transitions (the last episode is finished, so
    /// the total exceeds the budget by less than one episode).
    Transitions(usize),
}

impl Budget {
    /// Whether a collection of `episodes` episodes and `transitions` transitions is done.
    pub fn done(&self, episodes: usize, transitions: usize) -> bool {
        match *self {
            Budget::Episodes(n) => episodes >= n,
            Budget::Transitions(n) => transitions >= n,
        }
    }

    /// The budget's number (episodes or transitions).
    pub fn amount(&self) -> usize {
        match *self {
            Budget::Episodes(n) | Budget::Transitions(n) => n,
        }
    }

    /// `500 episodes`, `50000 transitions`.
    pub fn describe(&self) -> String {
        match *self {
            Budget::Episodes(n) => format!("{n} episodes"),
            Budget::Transitions(n) => format!("{n} transitions"),
        }
    }

    /// Whether a finished collection whose episodes have the lengths `lens` (in episode order)
    /// is what this budget collects: `n` episodes, or a total ≥ `n` that was still < `n`
    /// before its last episode.
    pub fn matches(&self, lens: &[usize]) -> bool {
        let total: usize = lens.iter().sum();
        match *self {
            Budget::Episodes(n) => lens.len() == n,
            Budget::Transitions(n) => {
                total >= n && lens.last().is_some_and(|&last| total - last < n)
            }
        }
    }
}

/// Where a collection is, for progress reporting.
#[derive(Debug, Clone, PartialEq)]
pub struct CollectProgress {
    /// Episodes written.
    pub episodes_done: usize,
    /// Transitions collected (written episodes and the one in progress).
    pub transitions_done: usize,
    /// Steps of the episode in progress.
    pub episode_step: usize,
    /// The explorer's [`Explorer::status`].
    pub status: Option<String>,
}

/// Collects `episodes` episodes of `env` with `explorer` into `out` (ExORL layout: episode `e`
/// is `<out>/<env>/<explorer>/buffer/<stamp>_<e>_<T>.npz`) and returns the buffer directory.
/// The first episode resets with `seed`, later ones continue its stream; given deterministic
/// explorer and environment, the files' contents are a function of `seed`.
///
/// `progress` is called after every episode and every 100 steps within one.
///
/// # Errors
/// [`Error::InvalidConfig`] for zero episodes; errors of the environment, the explorer and the
/// writer.
pub fn collect(
    env: &mut dyn ContextualEnv,
    explorer: &mut dyn Explorer,
    episodes: usize,
    seed: u64,
    out: &Path,
    progress: &mut dyn FnMut(&CollectProgress),
) -> Result<PathBuf> {
    collect_budget(
        env,
        explorer,
        Budget::Episodes(episodes),
        seed,
        out,
        progress,
    )
}

/// [`collect`] with a [`Budget`]: a number of episodes, or whole episodes until a number of
/// transitions.
///
/// # Errors
/// [`Error::InvalidConfig`] for a zero budget; errors of the environment, the explorer and the
/// writer.
pub fn collect_budget(
    env: &mut dyn ContextualEnv,
    explorer: &mut dyn Explorer,
    budget: Budget,
    seed: u64,
    out: &Path,
    progress: &mut dyn FnMut(&CollectProgress),
) -> Result<PathBuf> {
    if budget.amount() == 0 {
        return Err(Error::InvalidConfig(format!(
            "collect at least 1 {}",
            match budget {
                Budget::Episodes(_) => "episode",
                Budget::Transitions(_) => "transition",
            }
        )));
    }
    let spec = env.spec().clone();
    let mut dir = Dataset::buffer_dir(out, &spec.name, explorer.name());
    let mut total = 0;
    let mut e = 0;
    while !budget.done(e, total) {
        let mut obs = env.reset(if e == 0 { Some(seed) } else { None });
        explorer.begin_episode(&obs)?;
        let mut ep = EpisodeBuilder::new(spec.action_space.width(), &obs, &env.state());
        let mut t = 0;
        loop {
            let action = explorer.act(&obs)?;
            let step = env.step(&action)?;
            ep.push_step(&action, &step, &env.state())?;
            explorer.observe(&step)?;
            t += 1;
            total += 1;
            let done = step.terminated || step.truncated;
            obs = step.observation;
            if done {
                break;
            }
            if t % 100 == 0 {
                progress(&CollectProgress {
                    episodes_done: e,
                    transitions_done: total,
                    episode_step: t,
                    status: explorer.status(),
                });
            }
        }
        let path = Dataset::write_episode(out, &spec.name, explorer.name(), e, &ep.finish()?)?;
        if let Some(parent) = path.parent() {
            dir = parent.to_path_buf();
        }
        progress(&CollectProgress {
            episodes_done: e + 1,
            transitions_done: total,
            episode_step: 0,
            status: explorer.status(),
        });
        e += 1;
    }
    Ok(dir)
}
