//! `fpmem train`: pre-train a foundation policy offline and evaluate it zero-shot.

use super::CliResult;
use super::backend::BackendKind;
use crate::envs::{self, EnvOptions};
use crate::eval::{CheckpointScore, random_policy_mmer};
use crate::memory::MemoryKind;
use crate::train::{self, RunSummary, TrainConfig};
use burn::backend::Autodiff;
use clap::Args;
use std::path::PathBuf;

/// Arguments of `fpmem train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// TOML configuration (keys as in `TrainConfig`; unknown keys are an error).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Preset the configuration starts from: `paper` or `small`.
    #[arg(long, default_value = "paper")]
    pub preset: String,
    /// Environment (overrides the configuration).
    #[arg(long)]
    pub env: Option<String>,
    /// Memory model: gru, s4d, transformer, stack, none (overrides the configuration).
    #[arg(long)]
    pub memory: Option<MemoryKind>,
    /// Learning steps (overrides the configuration).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Seed (overrides the configuration).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Run directory.
    #[arg(long, default_value = "runs/train")]
    pub out: PathBuf,
    /// Backend.
    #[arg(long, value_enum, default_value_t = BackendKind::Ndarray)]
    pub backend: BackendKind,
}

impl TrainArgs {
    /// The configuration these arguments describe.
    pub fn resolve(&self) -> crate::Result<TrainConfig> {
        let base = TrainConfig::preset(&self.preset)?;
        let mut cfg = match &self.config {
            Some(p) => TrainConfig::from_toml_file(p, &base)?,
            None => base,
        };
        if let Some(e) = &self.env {
            cfg.env = e.clone();
        }
        if let Some(m) = self.memory {
            cfg.memory = m;
        }
        if let Some(s) = self.steps {
            cfg.steps = s;
        }
        if let Some(s) = self.seed {
            cfg.seed = s;
        }
        cfg.validate()?;
        Ok(cfg)
    }
}

/// Trains with `cfg` into `out` on `backend`.
pub fn train_on(
    cfg: &TrainConfig,
    out: &std::path::Path,
    backend: BackendKind,
) -> Result<RunSummary, Box<dyn std::error::Error>> {
    crate::with_backend!(backend, |B, device| {
        train::run::<Autodiff<B>>(cfg, out, &device).map_err(Box::<dyn std::error::Error>::from)
    })
}

/// Prints a run's summary next to the random-policy floor of the same protocol.
pub fn report(cfg: &TrainConfig, summary: &RunSummary) -> crate::Result<()> {
    let mut env = envs::make(&cfg.env, &EnvOptions::default().with_dynamics(cfg.dynamics))?;
    let floor = random_policy_mmer(
        env.as_mut(),
        1,
        summary.evals.len(),
        cfg.eval_rollouts,
        CheckpointScore::Iqm,
    )?;
    println!(
        "step      IQM     mean   (zero-shot returns, {} rollouts each)",
        cfg.eval_rollouts
    );
    for e in &summary.evals {
        println!("{:>7} {:>8.3} {:>8.3}", e.step, e.iqm, e.mean);
    }
    println!(
        "FB-{} on {}: best checkpoint IQM {:.3}; random-policy floor (same protocol) {:.3}",
        cfg.memory, cfg.env, summary.best_iqm, floor.mean
    );
    println!(
        "FB loss {:.4} → {:.4}; {:.1} ms per learning step; run directory {}",
        summary.fb_loss_first_last.0,
        summary.fb_loss_first_last.1,
        summary.ms_per_step,
        summary.dir.display()
    );
    Ok(())
}

/// Runs `fpmem train`.
pub fn run(args: TrainArgs) -> CliResult {
    let cfg = args.resolve()?;
    let summary = train_on(&cfg, &args.out, args.backend)?;
    report(&cfg, &summary)?;
    Ok(0)
}
