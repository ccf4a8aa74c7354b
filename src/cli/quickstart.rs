//! `fpmem quickstart`: the README's main job — a short end-to-end run on CPU on the embedded
//! default task (StatelessCartPoleHard).
//!
//! It collects a random-policy dataset, prints what it holds, samples one training batch of
//! history windows, measures the random-policy MMER floor under the paper's protocol, then
//! pre-trains a tiny FB-GRU on the dataset without rewards (the `tiny` preset) and prints its
//! zero-shot score next to the random-policy floor of the same protocol.

use super::{CliResult, collect};
use crate::data::{Dataset, DatasetInfo, SamplerConfig, WindowSampler};
use crate::envs::{self, EnvOptions};
use crate::eval::{CheckpointScore, random_policy_mmer};
use clap::Args;
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `fpmem quickstart`.
#[derive(Debug, Args)]
pub struct QuickstartArgs {
    /// Environment (a POPGym name).
    #[arg(long, default_value = "StatelessCartPoleHard")]
    pub env: String,
    /// Episodes of random exploration to collect.
    #[arg(long, default_value_t = 200)]
    pub episodes: usize,
    /// Output directory.
    #[arg(long, default_value = "runs/quickstart")]
    pub out: PathBuf,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// Runs the quickstart.
pub fn run(args: QuickstartArgs) -> CliResult {
    let mut env = envs::make(&args.env, &EnvOptions::default())?;
    let spec = env.spec().clone();
    println!(
        "fpmem quickstart on {} ({} observed dims, {}, episodes of up to {} steps)",
        spec.name,
        spec.obs_dim(),
        spec.action_space.describe(),
        spec.max_episode_steps
    );

    let t = Instant::now();
    let root = args.out.join("datasets");
    let dir = collect::collect(
        env.as_mut(),
        collect::CollectPolicy::Random,
        args.episodes,
        args.seed,
        &root,
    )?;
    let ds = Dataset::load(&dir)?;
    ds.check_compatible(&spec)?;
    println!(
        "\n1. collected {} random episodes in {:.2} s → {}",
        ds.num_episodes(),
        t.elapsed().as_secs_f64(),
        dir.display()
    );
    println!("{}", DatasetInfo::of(&ds));

    let cfg = SamplerConfig::default();
    let (n, l) = (cfg.batch_size, cfg.window);
    let mut sampler = WindowSampler::new(&ds, cfg, args.seed)?;
    let mut batch = sampler.sample();
    let t = Instant::now();
    let reps = 20;
    for _ in 0..reps {
        sampler.sample_into(&mut batch);
    }
    println!(
        "\n2. sampled training batches of {n} history windows of length {l}: observations {:?}, \
         actions {:?}, {:.3} ms per batch",
        batch.obs_shape(),
        batch.action_shape(),
        t.elapsed().as_secs_f64() * 1e3 / reps as f64
    );

    let t = Instant::now();
    let floor = random_policy_mmer(env.as_mut(), 3, 25, 10, CheckpointScore::Iqm)?;
    println!(
        "\n3. random-policy MMER floor (3 seeds × 25 checkpoints × 10 rollouts, IQM per \
         checkpoint): {floor:.3} ({:.2} s)",
        t.elapsed().as_secs_f64()
    );
    if spec.name == "StatelessCartPoleHard" {
        println!(
            "   reference (popgym 1.0.7, same protocol): 0.049 (IQM) / 0.055 (mean); \
             the paper's FB-GRU reaches 0.983"
        );
    }
    let mut cfg = crate::train::TrainConfig::preset("tiny")?;
    cfg.env = spec.name.clone();
    cfg.seed = args.seed;
    cfg.dataset = Some(dir.clone());
    println!(
        "\n4. pre-training FB-GRU without rewards for {} steps (batch {}, L {}), zero-shot \
         evaluation every {} steps ({} rollouts, z from {} labelled states)…",
        cfg.steps, cfg.batch_size, cfg.window, cfg.eval_every, cfg.eval_rollouts, cfg.z_labels
    );
    let summary = super::train::train_on(
        &cfg,
        &args.out.join("fb-gru"),
        super::backend::BackendKind::Ndarray,
    )?;
    super::train::report(&cfg, &summary)?;
    println!(
        "\nnext: `fpmem train --preset small`, `fpmem env check`, `fpmem dataset info {}`, `fpmem env list`",
        dir.display()
    );
    Ok(0)
}
