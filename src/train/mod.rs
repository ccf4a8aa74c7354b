//! The training loop — the one place that wires data, agent, evaluation and checkpoints
//! together (`style.md`): collect or load a dataset, pre-train FB without rewards, and at every
//! evaluation infer z from reward-labelled dataset states and score zero-shot rollouts
//! (`algorithms.md` §8, §9, §12).
//!
//! A run directory holds `config.toml`, `metrics.jsonl` (training scalars every `log_every`
//! steps), `evals.jsonl` (one line per evaluation: step, returns, IQM, mean) and
//! `checkpoint/` (the networks at the last evaluation, written atomically).

pub mod config;

pub use config::{AgentKind, PaddingName, TrainConfig};

use crate::cli::progress;
use crate::data::{Dataset, SamplerConfig, WindowSampler};
use crate::envs::{self, ContextualEnv, EnvOptions};
use crate::eval::zero_shot::{MemoryMode, labelled_goals, rollout};
use crate::eval::{iqm, mean};
use crate::fp::codec::IoCodec;
use crate::fp::fb::{Fb, FbConfig};
use crate::fp::{Agent, FoundationPolicy};
use crate::{Error, Result};
use burn::tensor::backend::AutodiffBackend;
use burn::tensor::{Tensor, TensorData};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// One evaluation of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalRecord {
    /// Learning step.
    pub step: u64,
    /// Return of each rollout.
    pub returns: Vec<f64>,
    /// IQM of the returns (the checkpoint score, §12).
    pub iqm: f64,
    /// Mean of the returns.
    pub mean: f64,
}

/// What a finished run reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// The run directory.
    pub dir: PathBuf,
    /// Every evaluation, in order.
    pub evals: Vec<EvalRecord>,
    /// The run's MMER contribution: the best checkpoint IQM.
    pub best_iqm: f64,
    /// Mean learning-step time in milliseconds.
    pub ms_per_step: f64,
    /// FB loss at the first and last log.
    pub fb_loss_first_last: (f64, f64),
}

/// Writes `text` to `path` atomically.
pub fn write_atomic(path: &Path, text: &str) -> Result<()> {
    let dir = path.parent().unwrap_or(Path::new("."));
    let tmp = dir.join(format!(
        ".tmp-{}-{}",
        std::process::id(),
        path.file_name().and_then(|s| s.to_str()).unwrap_or("file")
    ));
    std::fs::write(&tmp, text).map_err(|e| Error::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}

fn append_line(path: &Path, line: &str) -> Result<()> {
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|e| Error::io(path, e))?;
    writeln!(f, "{line}").map_err(|e| Error::io(path, e))
}

/// The FB configuration a training configuration implies for an environment's codec.
pub fn fb_config(cfg: &TrainConfig, codec: &IoCodec) -> FbConfig {
    FbConfig::new(
        codec.obs_width(),
        codec.action_width(),
        codec.obs_width(),
        cfg.memory_config(),
    )
    .with_discrete_actions(codec.discrete_actions())
    .with_d_latent(cfg.d_latent)
    .with_d_model(cfg.d_model)
    .with_d_head(cfg.d_head)
    .with_d_backward(cfg.d_backward)
    .with_lr_fb(cfg.lr_fb)
    .with_lr_actor(cfg.lr_actor)
    .with_tau(cfg.tau)
}

/// Loads `cfg.dataset`, or collects `cfg.collect_episodes` random episodes into
/// `dir/datasets`, and checks it against the environment.
pub fn prepare_dataset(
    cfg: &TrainConfig,
    env: &mut dyn ContextualEnv,
    dir: &Path,
) -> Result<Dataset> {
    let ds = match &cfg.dataset {
        Some(path) => Dataset::load(path)?,
        None => {
            let root = dir.join("datasets");
            let buffer = Dataset::buffer_dir(&root, &env.spec().name, "random");
            if buffer.exists() {
                Dataset::load(&buffer)?
            } else {
                let out = crate::cli::collect::collect(
                    env,
                    crate::cli::collect::CollectPolicy::Random,
                    cfg.collect_episodes,
                    cfg.seed,
                    &root,
                )?;
                Dataset::load(&out)?
            }
        }
    };
    ds.check_compatible(env.spec())?;
    Ok(ds)
}

/// Evaluates an FB agent: z from `cfg.z_labels` labelled dataset states, then
/// `cfg.eval_rollouts` zero-shot rollouts.
pub fn evaluate<B: AutodiffBackend>(
    agent: &Fb<B>,
    cfg: &TrainConfig,
    codec: &IoCodec,
    ds: &Dataset,
    eval_index: u64,
) -> Result<Vec<f64>> {
    let device = agent.device().clone();
    let (goals, rewards) =
        labelled_goals(ds, codec, cfg.z_labels, cfg.seed ^ (0xE7A1 + eval_index))?;
    let n = rewards.len();
    let goals = Tensor::from_data(TensorData::new(goals, [n, codec.obs_width()]), &device);
    let rewards = Tensor::from_data(TensorData::new(rewards, [n, 1]), &device);
    let z = agent.infer_z(goals, rewards)?;
    let options = EnvOptions::default().with_dynamics(cfg.dynamics);
    let mut envs = (0..cfg.eval_rollouts)
        .map(|_| envs::make(&cfg.env, &options))
        .collect::<Result<Vec<_>>>()?;
    let seeds: Vec<Option<u64>> = (0..cfg.eval_rollouts as u64)
        .map(|i| Some(1_000_000 + cfg.seed * 10_000 + eval_index * 100 + i))
        .collect();
    rollout(
        &agent.policy(),
        codec,
        &mut envs,
        &seeds,
        Some(z),
        MemoryMode::Recondition { window: cfg.window },
        &device,
    )
}

/// Runs training into `dir` on `device`. Deterministic given `cfg.seed` on ndarray.
///
/// # Errors
/// Bad configuration, dataset or environment errors, and [`Error::NonFinite`] when a loss
/// becomes NaN/Inf (the checkpoint of the last evaluation is left intact).
pub fn run<B: AutodiffBackend>(
    cfg: &TrainConfig,
    dir: &Path,
    device: &B::Device,
) -> Result<RunSummary> {
    cfg.validate()?;
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let cfg_text = toml::to_string(cfg).map_err(|e| Error::InvalidConfig(e.to_string()))?;
    write_atomic(&dir.join("config.toml"), &cfg_text)?;
    let metrics_path = dir.join("metrics.jsonl");
    let evals_path = dir.join("evals.jsonl");
    for p in [&metrics_path, &evals_path] {
        if p.exists() {
            std::fs::remove_file(p).map_err(|e| Error::io(p, e))?;
        }
    }

    let mut env = envs::make(&cfg.env, &EnvOptions::default().with_dynamics(cfg.dynamics))?;
    let codec = IoCodec::new(env.spec())?;
    let ds = prepare_dataset(cfg, env.as_mut(), dir)?;
    B::seed(device, cfg.seed);
    let mut agent: Fb<B> = fb_config(cfg, &codec).init(device, cfg.seed)?;
    let sampler_cfg = SamplerConfig::default()
        .with_batch_size(cfg.batch_size)
        .with_window(cfg.window)
        .with_gamma(cfg.gamma)
        .with_padding(cfg.padding.into());
    let mut sampler = WindowSampler::new(&ds, sampler_cfg, cfg.seed)?;
    let mut batch = sampler.sample();

    let bar = progress::bar(cfg.steps, "training");
    let mut evals = Vec::new();
    let mut first_loss = None;
    let mut last_loss = f64::NAN;
    let mut train_time = 0.0;
    for step in 0..=cfg.steps {
        if step % cfg.eval_every == 0 || step == cfg.steps {
            let returns = evaluate(&agent, cfg, &codec, &ds, step / cfg.eval_every)?;
            let rec = EvalRecord {
                step,
                iqm: iqm(&returns)?,
                mean: mean(&returns)?,
                returns,
            };
            append_line(
                &evals_path,
                &serde_json::to_string(&rec).map_err(|e| Error::BadInput(e.to_string()))?,
            )?;
            bar.set_message(format!("iqm {:.3}", rec.iqm));
            evals.push(rec);
            agent.save(&dir.join("checkpoint"))?;
        }
        if step == cfg.steps {
            break;
        }
        let t = Instant::now();
        sampler.sample_into(&mut batch);
        let tensors = codec.encode_batch(&batch).into_tensors::<B>(device);
        let metrics = agent.update(&tensors)?;
        if (step + 1) % cfg.log_every == 0 {
            let values = metrics.values();
            for (k, v) in &values {
                if !v.is_finite() {
                    return Err(Error::NonFinite {
                        what: k.to_string(),
                        step: step + 1,
                        value: *v,
                    });
                }
            }
            let loss = values
                .iter()
                .find(|(k, _)| *k == "fb/loss")
                .map_or(f64::NAN, |v| v.1);
            first_loss.get_or_insert(loss);
            last_loss = loss;
            let mut obj = serde_json::Map::new();
            obj.insert("step".into(), (step + 1).into());
            for (k, v) in values {
                obj.insert(k.into(), v.into());
            }
            append_line(&metrics_path, &serde_json::Value::Object(obj).to_string())?;
        }
        train_time += t.elapsed().as_secs_f64();
        bar.inc(1);
    }
    bar.finish_and_clear();
    let best_iqm = evals
        .iter()
        .map(|e| e.iqm)
        .fold(f64::NEG_INFINITY, f64::max);
    Ok(RunSummary {
        dir: dir.to_path_buf(),
        evals,
        best_iqm,
        ms_per_step: train_time * 1e3 / cfg.steps as f64,
        fb_loss_first_last: (first_loss.unwrap_or(f64::NAN), last_loss),
    })
}
