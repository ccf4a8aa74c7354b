//! `fpmem bench update`: milliseconds per learning step of an agent at a given configuration
//! on a backend, on synthetic data already on the device (the protocol of `algorithms.md` §15:
//! batch 512, observation 15, action 6, d = 50, median after warm-up).

use super::CliResult;
use super::backend::BackendKind;
use crate::data::TensorBatch;
use crate::fp::Agent;
use crate::fp::fb::FbConfig;
use crate::memory::{
    FrameStackConfig, GruMemoryConfig, MemoryConfig, MemoryKind, NoMemoryConfig, S4dMemoryConfig,
    TransformerMemoryConfig,
};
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
    /// Agent: fb-gru, fb-s4d, fb-transformer, fb-stack, fb-none.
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

fn time_fb<B: AutodiffBackend>(
    args: &UpdateArgs,
    memory: MemoryKind,
    s: &Shapes,
    l: usize,
    device: &B::Device,
) -> crate::Result<(f64, f64, Vec<f64>)> {
    let core = match memory {
        MemoryKind::Gru => MemoryConfig::Gru(
            GruMemoryConfig::new()
                .with_d_input(s.width)
                .with_d_hidden(s.width)
                .with_n_layers(args.gru_layers),
        ),
        MemoryKind::S4d => MemoryConfig::S4d(S4dMemoryConfig::new().with_d_model(s.width)),
        MemoryKind::Transformer => {
            MemoryConfig::Transformer(TransformerMemoryConfig::new().with_d_input(s.width))
        }
        MemoryKind::Stack => MemoryConfig::Stack(FrameStackConfig::new(s.width)),
        MemoryKind::None => MemoryConfig::NoMemory(NoMemoryConfig::new(s.width)),
    };
    let t0 = Instant::now();
    B::seed(device, 0);
    let mut agent = FbConfig::new(s.obs, s.act, s.obs, core)
        .with_d_latent(s.d)
        .with_d_model(s.width)
        .with_d_head(s.head)
        .with_d_backward(s.width)
        .init::<B>(device, 0)?;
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
        discounts: Tensor::full([n, 1], 0.98, device),
        rewards: r2(1),
        positions: pos.clone(),
        next_positions: pos.add_scalar(1),
        future_goals: None,
    };
    for _ in 0..args.warmup {
        agent.update(&batch)?;
    }
    let sync =
        || B::sync(device).map_err(|e| crate::Error::BadInput(format!("device sync: {e:?}")));
    sync()?;
    let first = t0.elapsed().as_secs_f64();
    let mut times = Vec::with_capacity(args.steps);
    for _ in 0..args.steps {
        let t = Instant::now();
        agent.update(&batch)?;
        sync()?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let mut sorted = times.clone();
    sorted.sort_by(f64::total_cmp);
    Ok((sorted[sorted.len() / 2], first, times))
}

/// Runs a bench command.
pub fn run(cmd: BenchCommand) -> CliResult {
    let BenchCommand::Update(args) = cmd;
    let memory = match args.agent.as_str() {
        "fb-gru" => MemoryKind::Gru,
        "fb-s4d" => MemoryKind::S4d,
        "fb-transformer" => MemoryKind::Transformer,
        "fb-stack" => MemoryKind::Stack,
        "fb-none" => MemoryKind::None,
        other => {
            return Err(format!(
                "unknown agent `{other}`; this build times fb-gru, fb-s4d, fb-transformer, fb-stack, fb-none"
            )
            .into());
        }
    };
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
        let (median, first, times) = crate::with_backend!(args.backend, |Bk, device| {
            time_fb::<Autodiff<Bk>>(&args, memory, &s, l, &device)
                .map_err(Box::<dyn std::error::Error>::from)
        })?;
        println!(
            "{{\"agent\": \"{}\", \"preset\": \"{}\", \"window\": {l}, \"gru_layers\": {}, \"backend\": \"{:?}\", \"median_ms\": {median:.2}, \"first_s\": {first:.1}, \"min_ms\": {:.2}, \"steps\": {}}}",
            args.agent,
            args.preset,
            args.gru_layers,
            args.backend,
            times.iter().cloned().fold(f64::INFINITY, f64::min),
            times.len()
        );
    }
    Ok(0)
}
