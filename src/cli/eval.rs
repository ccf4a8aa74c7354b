//! `fpmem eval`: load a run's checkpoint and evaluate it zero-shot again — with more rollouts,
//! another dynamics scale K, or the other evaluation-time memory mode (§9).

use super::CliResult;
use super::backend::BackendKind;
use crate::eval::{iqm, mean_std};
use crate::train::{self, EvalMemory, TrainConfig};
use burn::backend::Autodiff;
use clap::Args;
use std::path::PathBuf;

/// Arguments of `fpmem eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Run directory (holds config.toml and checkpoint/).
    pub run: PathBuf,
    /// Rollouts (default: the run's `eval_rollouts`).
    #[arg(long)]
    pub rollouts: Option<usize>,
    /// Dynamics scale K of the evaluation environment (default: the run's).
    #[arg(long)]
    pub dynamics: Option<f64>,
    /// Evaluation-time memory: recondition or carried (default: the run's).
    #[arg(long, value_parser = parse_memory)]
    pub memory_mode: Option<EvalMemory>,
    /// Reward-labelled states for z-inference (default: the run's).
    #[arg(long)]
    pub z_labels: Option<usize>,
    /// Evaluation index (varies the rollout seeds and label draws).
    #[arg(long, default_value_t = 1000)]
    pub index: u64,
    /// Also write every step of every rollout (rollout, t, observation, action, reward, done;
    /// environment units) to this JSONL file, to look at what the policy does.
    #[arg(long)]
    pub trace: Option<PathBuf>,
    /// Print one JSON line instead of text.
    #[arg(long)]
    pub json: bool,
    /// Backend.
    #[arg(long, value_enum, default_value_t = BackendKind::Ndarray)]
    pub backend: BackendKind,
}

fn parse_memory(s: &str) -> Result<EvalMemory, String> {
    match s {
        "recondition" => Ok(EvalMemory::Recondition),
        "carried" => Ok(EvalMemory::Carried),
        other => Err(format!(
            "unknown memory mode `{other}`; modes: recondition, carried"
        )),
    }
}

/// Runs `fpmem eval`.
pub fn run(args: EvalArgs) -> CliResult {
    let path = args.run.join("config.toml");
    let mut cfg = TrainConfig::from_toml_file(&path, &TrainConfig::default())?;
    if let Some(n) = args.rollouts {
        cfg.eval_rollouts = n;
    }
    if let Some(k) = args.dynamics {
        cfg.dynamics = k;
    }
    if let Some(m) = args.memory_mode {
        cfg.eval_memory = m;
    }
    if let Some(n) = args.z_labels {
        cfg.z_labels = n;
    }
    cfg.validate()?;
    let (step, returns, steps) = crate::with_backend!(args.backend, |B, device| {
        if args.trace.is_some() {
            train::evaluate_checkpoint_traced::<Autodiff<B>>(&cfg, &args.run, &device, args.index)
        } else {
            train::evaluate_checkpoint::<Autodiff<B>>(&cfg, &args.run, &device, args.index)
                .map(|(step, returns)| (step, returns, Vec::new()))
        }
        .map_err(Box::<dyn std::error::Error>::from)
    })?;
    if let Some(path) = &args.trace {
        let mut text = String::new();
        for s in &steps {
            text.push_str(&serde_json::to_string(s)?);
            text.push('\n');
        }
        crate::report::write_atomic_bytes(path, text.as_bytes())?;
        eprintln!(
            "{} steps of {} rollouts → {}",
            steps.len(),
            returns.len(),
            path.display()
        );
    }
    let score = iqm(&returns)?;
    let ms = mean_std(&returns)?;
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "run": args.run.display().to_string(),
                "method": cfg.method_name(),
                "env": cfg.env,
                "dynamics": cfg.dynamics,
                "step": step,
                "iqm": score,
                "mean": ms.mean,
                "std": ms.std,
                "returns": returns,
            })
        );
    } else {
        println!(
            "{} on {} (K = {}), checkpoint of step {step}: IQM {score:.3}, mean {:.3} ± {:.3} \
             over {} rollouts ({:?} memory)",
            cfg.method_name(),
            cfg.env,
            cfg.dynamics,
            ms.mean,
            ms.std,
            returns.len(),
            cfg.eval_memory
        );
    }
    Ok(0)
}
