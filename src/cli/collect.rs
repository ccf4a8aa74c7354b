//! `fpmem collect`: roll out an exploration policy and write an ExORL-layout dataset, then report
//! its state coverage.

use super::backend::BackendKind;
use super::{CliResult, progress};
use crate::Result;
use crate::data::{Dataset, DatasetInfo};
use crate::envs::{self, ContextualEnv, EnvOptions};
use crate::explore::{self, CollectProgress, CoverageGrid, Explorer, RandomExplorer, RndConfig};
use burn::backend::Autodiff;
use burn::tensor::backend::AutodiffBackend;
use clap::{Args, ValueEnum};
use indicatif::ProgressBar;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Exploration policies `fpmem collect` can run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum CollectPolicy {
    /// Uniformly random actions.
    Random,
    /// URLB's RND explorer: DDPG on RND's intrinsic reward (`dmc.md` §8.3); continuous action
    /// spaces only.
    Rnd,
}

impl CollectPolicy {
    /// The collector directory name of the ExORL layout.
    pub fn name(self) -> &'static str {
        match self {
            CollectPolicy::Random => "random",
            CollectPolicy::Rnd => "rnd",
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
    /// generators (and RND's network weights) are derived from it too.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Dynamics scale K.
    #[arg(long, default_value_t = 1.0)]
    pub dynamics: f64,
    /// Dataset root: episodes go to `<out>/<env>/<policy>/buffer/`.
    #[arg(long, default_value = "datasets")]
    pub out: PathBuf,
    /// Backend of the RND explorer's networks.
    #[arg(long, value_enum, default_value_t = BackendKind::Ndarray)]
    pub backend: BackendKind,
    /// `--policy rnd`: hidden width of actor, critic and RND networks (URLB: 1024).
    #[arg(long)]
    pub hidden: Option<usize>,
    /// `--policy rnd`: RND output width (URLB: 512).
    #[arg(long)]
    pub rnd_rep_dim: Option<usize>,
    /// `--policy rnd`: transitions per update (URLB: 1024).
    #[arg(long)]
    pub batch: Option<usize>,
    /// `--policy rnd`: uniform-random steps before learning starts (URLB: 4000).
    #[arg(long)]
    pub seed_steps: Option<usize>,
    /// `--policy rnd`: one update every this many environment steps (URLB: 2).
    #[arg(long)]
    pub update_every: Option<usize>,
}

impl CollectArgs {
    /// The RND settings these arguments describe (URLB's defaults where no flag is given).
    pub fn rnd_config(&self, obs_dim: usize, action_dim: usize) -> RndConfig {
        let mut c = RndConfig::new(obs_dim, action_dim);
        if let Some(h) = self.hidden {
            c = c.with_hidden(h).with_rnd_hidden(h);
        }
        if let Some(r) = self.rnd_rep_dim {
            c = c.with_rnd_rep_dim(r);
        }
        if let Some(b) = self.batch {
            c = c.with_batch_size(b);
        }
        if let Some(s) = self.seed_steps {
            c = c.with_seed_steps(s);
        }
        if let Some(u) = self.update_every {
            c = c.with_update_every(u);
        }
        c
    }

    fn rnd_flags_given(&self) -> bool {
        self.hidden.is_some()
            || self.rnd_rep_dim.is_some()
            || self.batch.is_some()
            || self.seed_steps.is_some()
            || self.update_every.is_some()
    }
}

fn report_progress(bar: &ProgressBar) -> impl FnMut(&CollectProgress) + '_ {
    move |p: &CollectProgress| {
        bar.set_position(p.episodes_done as u64);
        if let Some(s) = &p.status {
            bar.set_message(s.clone());
        }
    }
}

/// Collects with the RND explorer on backend `B` (see [`explore::RndAgent`]); returns the buffer
/// directory.
pub fn collect_rnd<B: AutodiffBackend>(
    env: &mut dyn ContextualEnv,
    config: &RndConfig,
    episodes: usize,
    seed: u64,
    out: &Path,
    device: &B::Device,
    progress: &mut dyn FnMut(&CollectProgress),
) -> Result<PathBuf> {
    let space = env.spec().action_space.clone();
    let mut agent = config.init::<B>(&space, device, seed)?;
    explore::collect(env, &mut agent, episodes, seed, out, progress)
}

/// Collects `episodes` episodes of `env` with `policy` into `out` (ExORL layout) and returns the
/// buffer directory. Deterministic given `seed`. `Rnd` runs URLB's full-size settings on the
/// ndarray backend; for other settings or backends use [`collect_rnd`].
pub fn collect(
    env: &mut dyn ContextualEnv,
    policy: CollectPolicy,
    episodes: usize,
    seed: u64,
    out: &Path,
) -> Result<PathBuf> {
    let bar = progress::bar(episodes as u64, policy.name());
    let mut on_progress = report_progress(&bar);
    let dir = match policy {
        CollectPolicy::Random => {
            let mut explorer = RandomExplorer::new(env.spec().action_space.clone(), seed);
            explore::collect(env, &mut explorer, episodes, seed, out, &mut on_progress)
        }
        CollectPolicy::Rnd => {
            let spec = env.spec().clone();
            let cfg = RndConfig::new(spec.obs_dim(), spec.action_space.width());
            collect_rnd::<Autodiff<burn::backend::NdArray>>(
                env,
                &cfg,
                episodes,
                seed,
                out,
                &Default::default(),
                &mut on_progress,
            )
        }
    };
    bar.finish_and_clear();
    dir
}

/// Runs `fpmem collect`.
pub fn run(args: CollectArgs) -> CliResult {
    if args.episodes == 0 {
        return Err("--episodes must be at least 1".into());
    }
    if args.policy == CollectPolicy::Random && args.rnd_flags_given() {
        return Err(
            "--hidden, --rnd-rep-dim, --batch, --seed-steps and --update-every apply to \
                    --policy rnd only"
                .into(),
        );
    }
    let mut env = envs::make(
        &args.env,
        &EnvOptions::default().with_dynamics(args.dynamics),
    )?;
    let spec = env.spec().clone();
    let started = Instant::now();
    let bar = progress::bar(args.episodes as u64, args.policy.name());
    let mut on_progress = report_progress(&bar);
    let dir = match args.policy {
        CollectPolicy::Random => {
            let mut explorer: Box<dyn Explorer> =
                Box::new(RandomExplorer::new(spec.action_space.clone(), args.seed));
            explore::collect(
                env.as_mut(),
                explorer.as_mut(),
                args.episodes,
                args.seed,
                &args.out,
                &mut on_progress,
            )?
        }
        CollectPolicy::Rnd => {
            let cfg = args.rnd_config(spec.obs_dim(), spec.action_space.width());
            eprintln!(
                "rnd: hidden {}, rnd {}→{}, batch {}, update every {} steps after {} seed \
                 steps, lr {}, {}-step returns, γ {}, backend {:?}",
                cfg.hidden,
                cfg.rnd_hidden,
                cfg.rnd_rep_dim,
                cfg.batch_size,
                cfg.update_every,
                cfg.seed_steps,
                cfg.lr,
                cfg.nstep,
                cfg.gamma,
                args.backend
            );
            crate::with_backend!(args.backend, |Bk, device| {
                collect_rnd::<Autodiff<Bk>>(
                    env.as_mut(),
                    &cfg,
                    args.episodes,
                    args.seed,
                    &args.out,
                    &device,
                    &mut on_progress,
                )
                .map_err(Box::<dyn std::error::Error>::from)
            })?
        }
    };
    bar.finish_and_clear();
    let secs = started.elapsed().as_secs_f64();
    let ds = Dataset::load(&dir)?;
    println!(
        "wrote {} episodes to {} in {secs:.1} s",
        ds.num_episodes(),
        dir.display()
    );
    println!("{}", DatasetInfo::of(&ds));
    match CoverageGrid::for_env(&spec.name) {
        Some(grid) => {
            let c = grid.of_dataset(&ds)?;
            println!(
                "coverage: {} distinct cells of the grid {grid} over {} physics states",
                c.cells, c.states
            );
        }
        None => println!("coverage: no coverage grid is defined for `{}`", spec.name),
    }
    Ok(0)
}
