//! Experiment grids: every (method, environment, seed) of an experiment as one run directory
//! `out/<env>/<method>/seed<k>`, trained in parallel worker threads, each resumable.
//!
//! Re-running the same command skips finished runs (their checkpoint is at the last step),
//! resumes interrupted ones from their checkpoint ([`super::resume`]) and starts the rest, so an
//! interruption never loses finished work. Re-running it with a larger `--steps` (and nothing
//! else changed) trains the finished runs on from their checkpoints ([`super::extend`]). Every environment's dataset is collected once into
//! `out/datasets/` (random policy, seed 0) and shared by all methods and seeds, as one dataset
//! per environment in the paper.
//!
//! Reproducibility: a run is deterministic given its seed when it trains alone in its process
//! (`--jobs 1`, or `fpmem train`). Burn's ndarray backend has one random generator per
//! process, so runs trained side by side (`--jobs > 1`) interleave their draws (initial
//! weights, z, policy-smoothing noise): each keeps its own seed's data order and evaluation
//! seeds (those generators are per run), but is not bit-identical to the same run trained alone.

use super::{AgentKind, TrainConfig};
use crate::cli::collect::{CollectPolicy, collect};
use crate::data::Dataset;
use crate::envs::{self, EnvOptions};
use crate::memory::MemoryKind;
use crate::{Error, Result};
use burn::tensor::backend::AutodiffBackend;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// A method of the paper: an agent with a memory model, named `fb-gru`, `hilp-stack`,
/// `td3-gru`, ….
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Method {
    /// The agent.
    pub agent: AgentKind,
    /// Its memory model.
    pub memory: MemoryKind,
}

impl Method {
    /// Parses `agent-memory`, e.g. `fb-gru`, `fb-stack`, `hilp-stack`, `td3-gru`.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for an unknown agent or memory name.
    pub fn parse(name: &str) -> Result<Self> {
        let (a, m) = name.split_once('-').ok_or_else(|| {
            Error::InvalidConfig(format!(
                "method `{name}` is not `agent-memory` (e.g. fb-gru, hilp-stack, td3-gru)"
            ))
        })?;
        Ok(Method {
            agent: a.parse()?,
            memory: m.parse()?,
        })
    }

    /// `agent-memory`.
    pub fn name(&self) -> String {
        format!("{}-{}", self.agent.name(), self.memory.name())
    }
}

/// One run of a grid.
#[derive(Debug, Clone, PartialEq)]
pub struct GridRun {
    /// Its configuration.
    pub config: TrainConfig,
    /// Its run directory.
    pub dir: PathBuf,
}

/// What happened to one run of a grid.
#[derive(Debug, Clone, PartialEq)]
pub enum RunOutcome {
    /// Already finished before this invocation.
    Skipped,
    /// Trained (from scratch or resumed) to the end; best checkpoint IQM.
    Finished(f64),
    /// Failed with this error message (the other runs go on).
    Failed(String),
}

/// The runs of `methods × envs × seeds` over `base` under `out`, with the shared dataset of
/// each environment. Stack methods use windows of at most 4 steps (their frame stack).
pub fn grid(
    base: &TrainConfig,
    methods: &[Method],
    env_names: &[String],
    seeds: &[u64],
    out: &Path,
) -> Vec<GridRun> {
    let mut runs = Vec::new();
    for env in env_names {
        for m in methods {
            for &seed in seeds {
                let mut c = base.clone();
                c.env = env.clone();
                c.agent = m.agent;
                c.memory = m.memory;
                c.seed = seed;
                if m.memory == MemoryKind::Stack {
                    // The stack baselines see the last 4 frames (§6): a longer window adds
                    // nothing but compute.
                    c.window = c.window.min(4);
                }
                c.dataset = Some(Dataset::buffer_dir(out.join("datasets"), env, "random"));
                runs.push(GridRun {
                    dir: out.join(env).join(m.name()).join(format!("seed{seed}")),
                    config: c,
                });
            }
        }
    }
    runs
}

/// Collects the shared dataset of every environment of `runs` that lacks one
/// (`episodes` random-policy episodes, seed 0).
///
/// # Errors
/// Unknown environments, I/O errors.
pub fn prepare_datasets(runs: &[GridRun], episodes: usize) -> Result<()> {
    let mut done: Vec<&str> = Vec::new();
    for r in runs {
        let Some(buffer) = &r.config.dataset else {
            continue;
        };
        if done.contains(&r.config.env.as_str()) {
            continue;
        }
        done.push(&r.config.env);
        if buffer.exists() {
            continue;
        }
        // buffer = root/<env>/random/buffer
        let root = buffer
            .parent()
            .and_then(Path::parent)
            .and_then(Path::parent)
            .ok_or_else(|| {
                Error::InvalidConfig(format!("bad dataset path {}", buffer.display()))
            })?;
        let mut env = envs::make(&r.config.env, &EnvOptions::default())?;
        collect(env.as_mut(), CollectPolicy::Random, episodes, 0, root)?;
    }
    Ok(())
}

/// Whether the run in `dir` has reached `steps` (its checkpoint is at the last step).
pub fn is_finished(dir: &Path, steps: u64) -> bool {
    std::fs::read_to_string(dir.join("checkpoint").join("step"))
        .ok()
        .and_then(|s| s.trim().parse::<u64>().ok())
        .is_some_and(|s| s >= steps)
}

/// Trains every run of `runs` on `jobs` worker threads (each run on `device`), calling
/// `on_done(index, outcome)` as runs end. A run whose directory already holds this
/// configuration resumes, one holding it with fewer steps is trained on to `steps`; one holding
/// another configuration is an error for that run.
pub fn run_grid<B: AutodiffBackend>(
    runs: &[GridRun],
    jobs: usize,
    device: &B::Device,
    on_done: &(dyn Fn(usize, &RunOutcome) + Sync),
) -> Vec<RunOutcome> {
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<RunOutcome>>> = Mutex::new(vec![None; runs.len()]);
    std::thread::scope(|s| {
        for _ in 0..jobs.max(1).min(runs.len().max(1)) {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    if i >= runs.len() {
                        break;
                    }
                    let outcome = run_one::<B>(&runs[i], device);
                    on_done(i, &outcome);
                    if let Ok(mut r) = results.lock() {
                        r[i] = Some(outcome);
                    }
                }
            });
        }
    });
    results
        .into_inner()
        .unwrap_or_default()
        .into_iter()
        .map(|o| o.unwrap_or(RunOutcome::Failed("worker thread died".into())))
        .collect()
}

fn run_one<B: AutodiffBackend>(run: &GridRun, device: &B::Device) -> RunOutcome {
    let cfg = &run.config;
    if is_finished(&run.dir, cfg.steps) {
        return RunOutcome::Skipped;
    }
    let stored = run.dir.join("config.toml");
    let result = if stored.exists() && run.dir.join("checkpoint").join("step").exists() {
        match TrainConfig::from_toml_file(&stored, &TrainConfig::default()) {
            Ok(old) if &old == cfg => super::resume::<B>(&run.dir, device),
            // The same run with more steps asked for: train it on (`--steps` raised).
            Ok(old)
                if old.steps < cfg.steps
                    && TrainConfig {
                        steps: cfg.steps,
                        ..old.clone()
                    } == *cfg =>
            {
                super::extend::<B>(&run.dir, cfg.steps, device)
            }
            Ok(_) => Err(Error::InvalidConfig(format!(
                "{} holds a run of another configuration; remove it or use another --out",
                run.dir.display()
            ))),
            Err(e) => Err(e),
        }
    } else {
        super::run::<B>(cfg, &run.dir, device)
    };
    match result {
        Ok(summary) => RunOutcome::Finished(summary.best_iqm),
        Err(e) => RunOutcome::Failed(e.to_string()),
    }
}
