//! The collection loop behind `fpmem collect`: an [`Explorer`] acts in an environment for a
//! number of episodes, and every episode is written atomically in the ExORL layout to
//! `<out>/<env>/<explorer>/buffer/` ([`Dataset::write_episode`]).

use super::agent::RndAgent;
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

/// Where a collection is, for progress reporting.
#[derive(Debug, Clone, PartialEq)]
pub struct CollectProgress {
    /// Episodes written.
    pub episodes_done: usize,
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
    if episodes == 0 {
        return Err(Error::InvalidConfig("collect at least 1 episode".into()));
    }
    let spec = env.spec().clone();
    let mut dir = Dataset::buffer_dir(out, &spec.name, explorer.name());
    for e in 0..episodes {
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
            let done = step.terminated || step.truncated;
            obs = step.observation;
            if done {
                break;
            }
            if t % 100 == 0 {
                progress(&CollectProgress {
                    episodes_done: e,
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
            episode_step: 0,
            status: explorer.status(),
        });
    }
    Ok(dir)
}
