//! `fpmem bench update`: milliseconds per learning step of an agent at a given configuration
//! on a backend, on synthetic data already on the device (the protocol of `algorithms.md` §15:
//! batch 512, observation 15, action 6, d = 50, median after warm-up).

use super::CliResult;
use super::backend::BackendKind;
use crate::data::TensorBatch;
use crate::fp::Agent;
use crate::memory::gru_fused;
use crate::train::sweep::Method;
use crate::train::{self, AgentKind, AgentTask, TrainConfig, Widths};
use burn::backend::Autodiff;
use burn::tensor::backend::AutodiffBackend;
use burn::tensor::{Distribution, Int, Tensor};
use clap::{Args, Subcommand};
use std::time::Instant;

/// Benchmarks.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Time one learning step of an agent.
    Update(UpdateArgs),
}

/// Arguments of `fpmem bench update`.
#[derive(Debug, Args)]
pub struct UpdateArgs {
    /// Method (`agent-memory`): fb-gru, fb-s4d, fb-transformer, fb-stack, fb-none, hilp-stack,
    /// hilp-gru, td3-gru, ….
    #[arg(long, default_value = "fb-gru")]
    pub agent: String,
    /// Shape preset: `paper` (batch 512, obs 15, act 6, d 50, width 512, heads 1024) or `small`.
    #[arg(long, default_value = "paper")]
    pub preset: String,
    /// Context lengths L to time (comma separated).
    #[arg(long, default_value = "32,64", value_delimiter = ',')]
    pub window: Vec<usize>,
    /// GRU layers.
    #[arg(long, default_value_t = 1)]
    pub gru_layers: usize,
    /// Warm-up steps (the first CUDA call compiles kernels).
    #[arg(long, default_value_t = 3)]
    pub warmup: usize,
    /// Timed steps.
    #[arg(long, default_value_t = 10)]
    pub steps: usize,
    /// Backend.
    #[arg(long, value_enum, default_value_t = BackendKind::Ndarray)]
    pub backend: BackendKind,
}

struct Shapes {
    batch: usize,
    obs: usize,
    act: usize,
    d: usize,
    width: usize,
    head: usize,
}

/// Times `agent.update` on one synthetic batch already on the device.
struct TimeUpdate<'a, B: AutodiffBackend> {
    args: &'a UpdateArgs,
    batch: TensorBatch<B>,
    started: Instant,
}

impl<B: AutodiffBackend> AgentTask<B> for TimeUpdate<'_, B> {
    type Output = (f64, f64, Vec<f64>);
    fn run<A: Agent<B>>(self, mut agent: A) -> crate::Result<Self::Output> {
        let device = agent.device().clone();
        for i in 0..self.args.warmup {
            agent.update(&self.batch)?;
            B::sync(&device).map_err(|e| crate::Error::BadInput(format!("device sync: {e:?}")))?;
            eprintln!(
                "warm-up update {}: {:.1} s since start",
                i + 1,
                self.started.elapsed().as_secs_f64()
            );
        }
        let sync =
            || B::sync(&device).map_err(|e| crate::Error::BadInput(format!("device sync: {e:?}")));
        sync()?;
        let first = self.started.elapsed().as_secs_f64();
        let mut times = Vec::with_capacity(self.args.steps);
        for _ in 0..self.args.steps {
            let t = Instant::now();
            agent.update(&self.batch)?;
            sync()?;
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let mut sorted = times.clone();
        sorted.sort_by(f64::total_cmp);
        Ok((sorted[sorted.len() / 2], first, times))
    }
}

fn time_update<B: AutodiffBackend>(
    args: &UpdateArgs,
    method: Method,
    s: &Shapes,
    l: usize,
    device: &B::Device,
) -> crate::Result<(f64, f64, Vec<f64>)> {
    let cfg = TrainConfig {
        agent: method.agent,
        memory: method.memory,
        batch_size: s.batch,
        window: l,
        d_latent: s.d,
        d_model: s.width,
        d_head: s.head,
        d_backward: s.width,
        gru_layers: args.gru_layers,
        ..TrainConfig::default()
    };
    let started = Instant::now();
    B::seed(device, 0);
    let n = s.batch;
    let r3 = |w: usize| Tensor::<B, 3>::random([n, l, w], Distribution::Uniform(-1.0, 1.0), device);
    let r2 = |w: usize| Tensor::<B, 2>::random([n, w], Distribution::Uniform(-1.0, 1.0), device);
    let pos = Tensor::<B, 1, Int>::arange(100..(100 + n as i64), device);
    let batch = TensorBatch {
        observations: r3(s.obs),
        next_observations: r3(s.obs),
        actions: r3(s.act),
        next_actions: r3(s.act),
        goals: r2(s.obs),
        next_goals: r2(s.obs),
        future_goals: (method.agent == AgentKind::Hilp).then(|| r2(s.obs)),
        discounts: Tensor::full([n, 1], 0.98, device),
        rewards: r2(1),
        positions: pos.clone(),
        next_positions: pos.add_scalar(1),
    };
    let widths = Widths {
        obs: s.obs,
        action: s.act,
        discrete: None,
    };
    let task = TimeUpdate {
        args,
        batch,
        started,
    };
    train::with_agent::<B, _>(&cfg, widths, device, 0, task)
}

/// Runs a bench command.
pub fn run(cmd: BenchCommand) -> CliResult {
    let BenchCommand::Update(args) = cmd;
    let method = Method::parse(&args.agent)?;
    let s = match args.preset.as_str() {
        "paper" => Shapes {
            batch: 512,
            obs: 15,
            act: 6,
            d: 50,
            width: 512,
            head: 1024,
        },
        "small" => Shapes {
            batch: 128,
            obs: 2,
            act: 1,
            d: 16,
            width: 64,
            head: 128,
        },
        other => return Err(format!("unknown preset `{other}`; presets: paper, small").into()),
    };
    for &l in &args.window {
        let (median, first, times, fused) = crate::with_backend!(args.backend, |Bk, device| {
            time_update::<Autodiff<Bk>>(&args, method, &s, l, &device)
                .map(|(m, f, t)| {
                    (
                        m,
                        f,
                        t,
                        gru_fused::available::<Bk>() && gru_fused::enabled(),
                    )
                })
                .map_err(Box::<dyn std::error::Error>::from)
        })?;
        println!(
            "{{\"agent\": \"{}\", \"preset\": \"{}\", \"window\": {l}, \"gru_layers\": {}, \"backend\": \"{:?}\", \"gru_kernel\": \"{}\", \"median_ms\": {median:.2}, \"first_s\": {first:.1}, \"min_ms\": {:.2}, \"steps\": {}}}",
            args.agent,
            args.preset,
            args.gru_layers,
            args.backend,
            if fused { "fused" } else { "generic" },
            times.iter().cloned().fold(f64::INFINITY, f64::min),
            times.len()
        );
    }
    Ok(0)
}
