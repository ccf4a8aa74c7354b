//! Control steps per second of each DeepMind-Control domain through fpmem's public
//! `Box<dyn ContextualEnv>` API (action validation and mapping, substeps + `mj_step1`, reward,
//! observation; reset at episode end), side by side with the floor: a raw MuJoCo C-API loop on
//! the same compiled model (`ctrl` written, `mj_step` × substeps, `mj_step1`), no reward or
//! observation. Both start every 1000-step episode from the same reset state and apply the same
//! actions, so they simulate the same contacts. Target: fpmem ≥ 0.9 × the raw loop.
//!
//! `bash scripts/setup-mujoco.sh && cargo bench --features mujoco --bench dmc`. For scale,
//! measured in Python (from the issue): dm_control walker 3.3k, cheetah 12k, quadruped 2.2k,
//! point_mass 7.7k steps/s; raw MuJoCo Python loop walker 6.0k, cheetah 31k, quadruped 5.1k.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use fpmem::envs::dmc::DmcEnv;
use fpmem::envs::{Action, ContextualEnv, EnvOptions};
use mujoco_rs::mujoco_c::{
    mj_deleteData, mj_forward, mj_makeData, mj_resetData, mj_step, mj_step1,
};
use std::hint::black_box;
use std::time::Duration;

const STEPS: usize = 1000;

fn actions(dim: usize) -> Vec<Vec<f64>> {
    let mut x: u64 = 20240601;
    (0..256)
        .map(|_| {
            (0..dim)
                .map(|_| {
                    x = x
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    ((x >> 40) as f64 / (1u64 << 24) as f64) * 2.0 - 1.0
                })
                .collect()
        })
        .collect()
}

fn bench_dmc(c: &mut Criterion) {
    let mut group = c.benchmark_group("dmc_control_steps");
    group.throughput(Throughput::Elements(STEPS as u64));
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(4));
    for domain in ["walker", "cheetah", "quadruped", "point_mass_maze"] {
        let mut env = DmcEnv::new(domain, true, &EnvOptions::default()).unwrap();
        let dim = env.spec().action_space.width();
        let acts: Vec<Action> = actions(dim).into_iter().map(Action::Continuous).collect();
        env.reset(Some(0));
        let s0 = env.state();
        group.bench_function(format!("{domain}/fpmem"), |b| {
            b.iter(|| {
                env.set_state(&s0).unwrap();
                for i in 0..STEPS {
                    black_box(env.step(&acts[i % acts.len()]).unwrap());
                }
            })
        });

        // The floor: the same model stepped through the C API directly.
        let model = env.physics().model().ffi() as *const _;
        let n_sub = env.physics().n_substeps();
        let ctrls: Vec<Vec<f64>> = actions(dim)
            .iter()
            .map(|a| env.physics().map_action(a))
            .collect();
        // SAFETY: the model outlives the data (both live until the end of this iteration).
        unsafe {
            let data = mj_makeData(model);
            let (nq, nv, na) = (
                (*model).nq as usize,
                (*model).nv as usize,
                (*model).na as usize,
            );
            group.bench_function(format!("{domain}/raw_mujoco"), |b| {
                b.iter(|| {
                    mj_resetData(model, data);
                    std::slice::from_raw_parts_mut((*data).qpos, nq).copy_from_slice(&s0[..nq]);
                    std::slice::from_raw_parts_mut((*data).qvel, nv)
                        .copy_from_slice(&s0[nq..nq + nv]);
                    if na > 0 {
                        std::slice::from_raw_parts_mut((*data).act, na)
                            .copy_from_slice(&s0[nq + nv..]);
                    }
                    mj_forward(model, data);
                    for i in 0..STEPS {
                        let ctrl = std::slice::from_raw_parts_mut((*data).ctrl, dim);
                        ctrl.copy_from_slice(&ctrls[i % ctrls.len()]);
                        for _ in 0..n_sub {
                            mj_step(model, data);
                        }
                        mj_step1(model, data);
                        black_box((*data).time);
                    }
                })
            });
            mj_deleteData(data);
        }
    }
    group.finish();
}

criterion_group!(benches, bench_dmc);
criterion_main!(benches);
