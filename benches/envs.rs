//! Single-thread environment throughput: steps per second of each POPGym environment through
//! the public `Box<dyn ContextualEnv>` API (reset on episode end included).
//!
//! `cargo bench --bench envs`. Reference (same machine, Python popgym 1.0.7, from the issue):
//! CartPole 50k, Pendulum 15k, RepeatPrevious 55k steps/s.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use fpmem::envs::{self, Action, ActionSpace, EnvOptions};
use std::hint::black_box;
use std::time::Duration;

const STEPS: usize = 10_000;

fn actions(space: &ActionSpace) -> Vec<Action> {
    // A fixed pseudo-random action sequence (64-bit LCG), so action sampling is not timed.
    let mut x: u64 = 20240601;
    (0..1024)
        .map(|_| {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let u = (x >> 32) as u32;
            match space {
                ActionSpace::Discrete(n) => Action::Discrete(u as usize % n),
                ActionSpace::Continuous { .. } => {
                    Action::Continuous(vec![((u % 321) as f64 - 160.0) / 80.0])
                }
            }
        })
        .collect()
}

fn bench_envs(c: &mut Criterion) {
    let mut group = c.benchmark_group("env_steps");
    group.throughput(Throughput::Elements(STEPS as u64));
    group
        .sample_size(20)
        .measurement_time(Duration::from_secs(3));
    for name in [
        "StatelessCartPoleHard",
        "NoisyStatelessCartPoleHard",
        "StatelessPendulumHard",
        "NoisyStatelessPendulumHard",
        "RepeatPreviousHard",
    ] {
        let mut env = envs::make(name, &EnvOptions::default()).unwrap();
        let acts = actions(&env.spec().action_space);
        env.reset(Some(0));
        group.bench_function(name, |b| {
            b.iter(|| {
                for i in 0..STEPS {
                    let s = env.step(&acts[i % acts.len()]).unwrap();
                    if s.terminated || s.truncated {
                        black_box(env.reset(None));
                    }
                    black_box(&s);
                }
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench_envs);
criterion_main!(benches);
