//! `fpmem collect`: roll out an exploration policy and write an ExORL-layout dataset.

use super::{CliResult, progress};
use crate::Result;
use crate::data::{Dataset, DatasetInfo, EpisodeBuilder};
use crate::envs::{self, ContextualEnv, EnvOptions, check::random_action};
use clap::{Args, ValueEnum};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};

/// Exploration policies `fpmem collect` can run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum CollectPolicy {
    /// Uniformly random actions.
    Random,
}

impl CollectPolicy {
    /// The collector directory name of the ExORL layout.
    pub fn name(self) -> &'static str {
        match self {
            CollectPolicy::Random => "random",
        }
    }
}

/// Arguments of `fpmem collect`.
#[derive(Debug, Args)]
pub struct CollectArgs {
    /// Environment name (see `fpmem env list`).
    #[arg(long)]
    pub env: String,
    /// Exploration policy.
    #[arg(long, value_enum, default_value_t = CollectPolicy::Random)]
    pub policy: CollectPolicy,
    /// Number of episodes to collect.
    #[arg(long, default_value_t = 100)]
    pub episodes: usize,
    /// Seed: the first episode resets with it, later ones continue its stream; the policy's
    /// generator is derived from it too.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Dynamics scale K.
    #[arg(long, default_value_t = 1.0)]
    pub dynamics: f64,
    /// Dataset root: episodes go to `<out>/<env>/<policy>/buffer/`.
    #[arg(long, default_value = "datasets")]
    pub out: PathBuf,
}

/// Collects `episodes` episodes of `env` with `policy` into `out` (ExORL layout) and returns the
/// buffer directory. Deterministic given `seed`.
pub fn collect(
    env: &mut dyn ContextualEnv,
    policy: CollectPolicy,
    episodes: usize,
    seed: u64,
    out: &Path,
) -> Result<PathBuf> {
    let spec = env.spec().clone();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x9E37_79B9_7F4A_7C15);
    let bar = progress::bar(episodes as u64, "collecting");
    let mut dir = Dataset::buffer_dir(out, &spec.name, policy.name());
    for e in 0..episodes {
        let obs = env.reset(if e == 0 { Some(seed) } else { None });
        let mut ep = EpisodeBuilder::new(spec.action_space.width(), &obs, &env.state());
        loop {
            let action = match policy {
                CollectPolicy::Random => random_action(&spec.action_space, &mut rng),
            };
            let step = env.step(&action)?;
            ep.push_step(&action, &step, &env.state())?;
            if step.terminated || step.truncated {
                break;
            }
        }
        let path = Dataset::write_episode(out, &spec.name, policy.name(), e, &ep.finish()?)?;
        if let Some(parent) = path.parent() {
            dir = parent.to_path_buf();
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(dir)
}

/// Runs `fpmem collect`.
pub fn run(args: CollectArgs) -> CliResult {
    if args.episodes == 0 {
        return Err("--episodes must be at least 1".into());
    }
    let mut env = envs::make(
        &args.env,
        &EnvOptions::default().with_dynamics(args.dynamics),
    )?;
    let dir = collect(
        env.as_mut(),
        args.policy,
        args.episodes,
        args.seed,
        &args.out,
    )?;
    let ds = Dataset::load(&dir)?;
    println!("wrote {} episodes to {}", ds.num_episodes(), dir.display());
    println!("{}", DatasetInfo::of(&ds));
    Ok(0)
}
