//! `fpmem experiment popgym`: the paper's POPGym experiment (Table 4) as one resumable
//! command — every method × environment × seed trained and evaluated zero-shot, then the
//! report (markdown table + learning curves).

use super::CliResult;
use super::backend::BackendKind;
use crate::train::TrainConfig;
use crate::train::sweep::{self, Method, RunOutcome};
use burn::backend::Autodiff;
use clap::{Args, Subcommand};
use std::path::PathBuf;
use std::time::Instant;

/// The five POPGym environments of the paper.
pub const POPGYM_ENVS: [&str; 5] = [
    "StatelessCartPoleHard",
    "NoisyStatelessCartPoleHard",
    "StatelessPendulumHard",
    "NoisyStatelessPendulumHard",
    "RepeatPreviousHard",
];

/// The methods of the paper's Table 4.
pub const POPGYM_METHODS: [&str; 6] = [
    "fb-stack",
    "hilp-stack",
    "td3-gru",
    "fb-gru",
    "fb-s4d",
    "fb-transformer",
];

/// Experiments.
#[derive(Debug, Subcommand)]
pub enum ExperimentCommand {
    /// POPGym: methods × the five Hard environments × seeds (the paper's Table 4).
    Popgym(PopgymArgs),
}

/// Arguments of `fpmem experiment popgym`.
#[derive(Debug, Args)]
pub struct PopgymArgs {
    /// Methods (`agent-memory`), comma separated.
    #[arg(long, value_delimiter = ',', default_values_t = POPGYM_METHODS.map(String::from))]
    pub methods: Vec<String>,
    /// Environments, comma separated.
    #[arg(long, value_delimiter = ',', default_values_t = POPGYM_ENVS.map(String::from))]
    pub envs: Vec<String>,
    /// Seeds, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "0,1,2")]
    pub seeds: Vec<u64>,
    /// Configuration preset: `paper` (500k steps, L 64, the paper's networks) or `reduced`
    /// (minutes per run on one CPU core).
    #[arg(long, default_value = "paper")]
    pub preset: String,
    /// TOML overrides applied to the preset (keys of `TrainConfig`).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Learning steps (overrides the preset).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Random-policy episodes collected per environment for the shared dataset (default: the
    /// preset's `collect_episodes`).
    #[arg(long)]
    pub episodes: Option<usize>,
    /// Runs trained in parallel.
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Output directory (one run directory per method × env × seed).
    #[arg(long, default_value = "runs/popgym")]
    pub out: PathBuf,
    /// Backend.
    #[arg(long, value_enum, default_value_t = BackendKind::Ndarray)]
    pub backend: BackendKind,
}

/// The random-policy MMER of each environment under this experiment's protocol (as many seeds,
/// checkpoints and rollouts as the runs), as a markdown table.
fn floor_table(base: &TrainConfig, envs: &[String], seeds: usize) -> crate::Result<String> {
    let checkpoints = (base.steps / base.eval_every
        + 1
        + u64::from(!base.steps.is_multiple_of(base.eval_every))) as usize;
    let mut out = format!(
        "Random-policy MMER floor, same protocol ({seeds} seeds × {checkpoints} checkpoints × {} \
         rollouts, IQM per checkpoint):\n\n| environment | random policy |\n| --- | ---: |\n",
        base.eval_rollouts
    );
    for e in envs {
        let mut env = crate::envs::make(e, &crate::envs::EnvOptions::default())?;
        let m = crate::eval::random_policy_mmer(
            env.as_mut(),
            seeds.max(1),
            checkpoints,
            base.eval_rollouts,
            crate::eval::CheckpointScore::Iqm,
        )?;
        out.push_str(&format!("| {e} | {:.3} ± {:.3} |\n", m.mean, m.std));
    }
    Ok(out)
}

/// Runs an experiment command.
pub fn run(cmd: ExperimentCommand) -> CliResult {
    let ExperimentCommand::Popgym(args) = cmd;
    let base = TrainConfig::preset(&args.preset)?;
    let mut base = match &args.config {
        Some(p) => TrainConfig::from_toml_file(p, &base)?,
        None => base,
    };
    if let Some(s) = args.steps {
        base.steps = s;
    }
    base.validate()?;
    let methods = args
        .methods
        .iter()
        .map(|m| Method::parse(m))
        .collect::<crate::Result<Vec<_>>>()?;
    for e in &args.envs {
        crate::envs::make(e, &crate::envs::EnvOptions::default())?;
    }
    let runs = sweep::grid(&base, &methods, &args.envs, &args.seeds, &args.out);
    eprintln!(
        "{} runs ({} methods × {} envs × {} seeds), {} steps each, {} in parallel → {}",
        runs.len(),
        methods.len(),
        args.envs.len(),
        args.seeds.len(),
        base.steps,
        args.jobs,
        args.out.display()
    );
    let t = Instant::now();
    sweep::prepare_datasets(&runs, args.episodes.unwrap_or(base.collect_episodes))?;
    let bar = super::progress::bar(runs.len() as u64, "runs");
    let on_done = |i: usize, o: &RunOutcome| {
        let r = &runs[i];
        let what = match o {
            RunOutcome::Skipped => "already finished".to_string(),
            RunOutcome::Finished(best) => format!("best IQM {best:.3}"),
            RunOutcome::Failed(e) => format!("FAILED: {e}"),
        };
        bar.println(format!(
            "[{:>6.0} s] {} {} seed {}: {what}",
            t.elapsed().as_secs_f64(),
            r.config.env,
            r.config.method_name(),
            r.config.seed
        ));
        if !bar.is_hidden() {
            bar.inc(1);
        } else {
            eprintln!(
                "[{:>6.0} s] {} {} seed {}: {what}",
                t.elapsed().as_secs_f64(),
                r.config.env,
                r.config.method_name(),
                r.config.seed
            );
        }
    };
    let outcomes = crate::with_backend!(args.backend, |Bk, device| {
        Ok::<_, Box<dyn std::error::Error>>(sweep::run_grid::<Autodiff<Bk>>(
            &runs, args.jobs, &device, &on_done,
        ))
    })?;
    bar.finish_and_clear();
    let failed = outcomes
        .iter()
        .filter(|o| matches!(o, RunOutcome::Failed(_)))
        .count();
    eprintln!(
        "{} runs done in {:.0} s, {failed} failed",
        outcomes.len(),
        t.elapsed().as_secs_f64()
    );
    let finished: Vec<std::path::PathBuf> = runs
        .iter()
        .filter(|r| sweep::is_finished(&r.dir, r.config.steps))
        .map(|r| r.dir.clone())
        .collect();
    if !finished.is_empty() {
        let loaded = crate::report::load_runs(&finished)?;
        let files = crate::report::write_report(&loaded, &args.out.join("report"), Some(500_000))?;
        println!("{}", files.table.to_markdown());
        let floor = floor_table(&base, &args.envs, args.seeds.len())?;
        let floor_path = args.out.join("report").join("random_floor.md");
        crate::train::write_atomic(&floor_path, &floor)?;
        println!("{floor}");
        eprintln!(
            "report: {}, {}, {}",
            files.table_md.display(),
            files.table_csv.display(),
            files.curves_png.display()
        );
    }
    Ok(if failed == 0 { 0 } else { 1 })
}
