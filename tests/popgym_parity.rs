//! Parity with popgym 1.0.7 on fixtures recorded from the Python reference
//! (`tests/fixtures/popgym/`, see its README): teacher-forced steps, free-running replays,
//! one-step transition tables, noise application, numpy-exact seeding and decks.

use fpmem::envs::numpy_rng::{NumpyRng, seed_sequence_words};
use fpmem::envs::popgym::apply_noise;
use fpmem::envs::{self, Action, ContextualEnv, EnvOptions};
use serde_json::Value;

const ENVS: [&str; 15] = [
    "StatelessCartPoleEasy",
    "StatelessCartPoleMedium",
    "StatelessCartPoleHard",
    "NoisyStatelessCartPoleEasy",
    "NoisyStatelessCartPoleMedium",
    "NoisyStatelessCartPoleHard",
    "StatelessPendulumEasy",
    "StatelessPendulumMedium",
    "StatelessPendulumHard",
    "NoisyStatelessPendulumEasy",
    "NoisyStatelessPendulumMedium",
    "NoisyStatelessPendulumHard",
    "RepeatPreviousEasy",
    "RepeatPreviousMedium",
    "RepeatPreviousHard",
];

fn fixture(name: &str) -> Value {
    let path = format!(
        "{}/tests/fixtures/popgym/{name}.json",
        env!("CARGO_MANIFEST_DIR")
    );
    serde_json::from_str(&std::fs::read_to_string(&path).expect("fixture exists")).expect("json")
}

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn f32s(v: &Value) -> Vec<f32> {
    f64s(v).into_iter().map(|x| x as f32).collect()
}

fn action(v: &Value) -> Action {
    match v {
        Value::Array(a) => Action::Continuous(a.iter().map(|x| x.as_f64().unwrap()).collect()),
        x => Action::Discrete(x.as_u64().unwrap() as usize),
    }
}

fn hex(v: &Value) -> u128 {
    u128::from_str_radix(v.as_str().unwrap().trim_start_matches("0x"), 16).unwrap()
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

fn make(name: &str) -> Box<dyn ContextualEnv> {
    envs::make(name, &EnvOptions::default()).unwrap()
}

fn noisy(name: &str) -> bool {
    name.starts_with("Noisy")
}

/// Pendulum cos/sin: within one float32 ulp; everything else exact.
fn assert_obs(name: &str, ours: &[f32], theirs: &[f32], ctx: &str) {
    assert_eq!(ours.len(), theirs.len(), "{ctx}");
    for (a, b) in ours.iter().zip(theirs) {
        if name.contains("Pendulum") {
            assert!((a - b).abs() <= 6e-8, "{ctx}: obs {ours:?} vs {theirs:?}");
        } else {
            assert_eq!(a, b, "{ctx}: obs {ours:?} vs {theirs:?}");
        }
    }
}

#[test]
fn spec_matches_fixture_headers() {
    for name in ENVS {
        let fx = fixture(name);
        let env = make(name);
        assert_eq!(env.spec().name, name);
        assert_eq!(
            env.spec().max_episode_steps as u64,
            fx["max_steps"].as_u64().unwrap(),
            "{name}"
        );
        let alias = fx["popgym_class"].as_str().unwrap();
        assert_eq!(make(alias).spec().name, name, "alias {alias}");
    }
}

#[test]
fn teacher_forced_steps_match() {
    for name in ENVS {
        let fx = fixture(name);
        let mut env = make(name);
        let mut n = 0;
        for (e, ep) in fx["episodes"].as_array().unwrap().iter().enumerate() {
            for st in ep["steps"].as_array().unwrap() {
                let ctx = format!("{name} episode {e} step {}", st["t"]);
                let before = f64s(&st["state_before"]);
                env.set_state(&before).unwrap();
                let a = action(&st["action"]);
                let step = env.step(&a).unwrap();
                let after = env.state();
                assert!(
                    max_abs_diff(&after, &f64s(&st["state_after"])) <= 1e-12,
                    "{ctx}: state"
                );
                assert!(
                    (step.reward - st["reward"].as_f64().unwrap()).abs() <= 1e-12,
                    "{ctx}: reward"
                );
                assert_eq!(
                    step.terminated,
                    st["terminated"].as_bool().unwrap(),
                    "{ctx}: terminated"
                );
                let clean = if noisy(name) {
                    f32s(&st["clean_obs"])
                } else {
                    f32s(&st["obs"])
                };
                if !noisy(name) {
                    assert_obs(name, &step.observation, &clean, &ctx);
                }
                // The clean observation of the new state, as set_state reports it.
                let clean_ours = env.set_state(&after).unwrap();
                assert_obs(name, &clean_ours, &clean, &ctx);
                // Relabelled reward of the recorded transition.
                let r = env
                    .task_reward(
                        "default",
                        &envs::Transition {
                            state: &before,
                            action: &a,
                            next_state: &after,
                        },
                    )
                    .unwrap();
                assert!(
                    (r - st["reward"].as_f64().unwrap()).abs() <= 1e-12,
                    "{ctx}: relabelled"
                );
                n += 1;
            }
        }
        assert!(n > 0, "{name} has steps");
    }
}

#[test]
fn free_running_replays_match() {
    for name in ENVS {
        let fx = fixture(name);
        let mut env = make(name);
        for (e, ep) in fx["episodes"].as_array().unwrap().iter().enumerate() {
            env.set_state(&f64s(&ep["reset_state"])).unwrap();
            let steps = ep["steps"].as_array().unwrap();
            let mut ret = 0.0;
            for st in steps {
                let ctx = format!("{name} episode {e} step {}", st["t"]);
                let step = env.step(&action(&st["action"])).unwrap();
                assert!(
                    max_abs_diff(&env.state(), &f64s(&st["state_after"])) <= 1e-9,
                    "{ctx}: state"
                );
                assert!(
                    (step.reward - st["reward"].as_f64().unwrap()).abs() <= 1e-12,
                    "{ctx}"
                );
                assert_eq!(
                    step.terminated,
                    st["terminated"].as_bool().unwrap(),
                    "{ctx}: terminated"
                );
                assert_eq!(
                    step.truncated,
                    st["truncated"].as_bool().unwrap(),
                    "{ctx}: truncated"
                );
                if !noisy(name) {
                    assert_obs(name, &step.observation, &f32s(&st["obs"]), &ctx);
                }
                ret += step.reward;
            }
            if ep.get("length_recorded").is_none() {
                assert_eq!(steps.len() as u64, ep["length"].as_u64().unwrap());
                assert!(
                    (ret - ep["return"].as_f64().unwrap()).abs() < 1e-9,
                    "{name} return"
                );
                // The episode is over: further steps are refused.
                assert!(
                    env.step(&action(&steps[0]["action"])).is_err(),
                    "{name}: step after end"
                );
            }
        }
    }
}

#[test]
fn reset_with_seed_is_numpy_exact_for_noise_free_envs() {
    for name in ENVS.iter().filter(|n| !noisy(n)) {
        let fx = fixture(name);
        let mut env = make(name);
        for (e, ep) in fx["episodes"].as_array().unwrap().iter().enumerate() {
            let seed = ep["reset_seed"].as_u64();
            assert_eq!(
                seed.is_some(),
                e == 0,
                "{name}: only the first episode is seeded"
            );
            let obs = env.reset(seed);
            assert_eq!(
                env.state(),
                f64s(&ep["reset_state"]),
                "{name} episode {e} reset state"
            );
            assert_obs(name, &obs, &f32s(&ep["reset_obs"]), name);
            // Play the recorded episode so the env is in the same place as popgym was.
            env.set_state(&f64s(&ep["reset_state"])).unwrap();
            for st in ep["steps"].as_array().unwrap() {
                env.step(&action(&st["action"])).unwrap();
            }
        }
    }
}

#[test]
fn noise_is_added_and_clipped_as_popgym_does() {
    for name in ENVS.iter().filter(|n| noisy(n)) {
        let fx = fixture(name);
        let env = make(name);
        let (low, high) = match &env.spec().observation_space {
            fpmem::envs::ObservationSpace::Box { low, high } => (low.clone(), high.clone()),
            _ => unreachable!(),
        };
        let mut checked = 0;
        for ep in fx["episodes"].as_array().unwrap() {
            let mut o = f32s(&ep["reset_clean_obs"]);
            apply_noise(&mut o, &f32s(&ep["reset_noise"]), &low, &high);
            assert_eq!(o, f32s(&ep["reset_obs"]));
            for st in ep["steps"].as_array().unwrap() {
                let mut o = f32s(&st["clean_obs"]);
                apply_noise(&mut o, &f32s(&st["noise"]), &low, &high);
                assert_eq!(o, f32s(&st["obs"]), "{name} step {}", st["t"]);
                checked += 1;
            }
        }
        assert!(checked > 0);
    }
}

#[test]
fn one_step_transition_tables_match() {
    for name in ["StatelessCartPoleHard", "StatelessPendulumHard"] {
        let fx = fixture(name);
        let mut env = make(name);
        let rows = fx["transitions"].as_array().unwrap();
        assert!(rows.len() > 100);
        for (i, row) in rows.iter().enumerate() {
            let ctx = format!("{name} transition row {i}");
            env.set_state(&f64s(&row["state"])).unwrap();
            let step = env.step(&action(&row["action"])).unwrap();
            assert!(
                max_abs_diff(&env.state(), &f64s(&row["next_state"])) <= 1e-12,
                "{ctx}"
            );
            assert!(
                (step.reward - row["reward"].as_f64().unwrap()).abs() <= 1e-12,
                "{ctx}"
            );
            assert_eq!(
                step.terminated,
                row["terminated"].as_bool().unwrap(),
                "{ctx}"
            );
            assert_obs(name, &step.observation, &f32s(&row["obs"]), &ctx);
        }
    }
}

#[test]
fn steps_after_termination_are_refused_and_restored_states_step_as_popgym() {
    // popgym lets an env step on after termination (reward −1, undefined use in gymnasium);
    // fpmem refuses the step, while the dynamics from the same state, restored as a fresh
    // episode, match popgym's.
    for name in ["StatelessCartPoleHard", "NoisyStatelessCartPoleHard"] {
        let fx = fixture(name);
        let mut env = make(name);
        let steps = fx["post_termination_steps"].as_array().unwrap();
        assert!(!steps.is_empty());
        for st in steps {
            assert_eq!(st["reward"].as_f64().unwrap(), -1.0);
            env.set_state(&f64s(&st["state_before"])).unwrap();
            let step = env.step(&action(&st["action"])).unwrap();
            assert_eq!(env.state(), f64s(&st["state_after"]));
            assert!(step.terminated);
            assert_eq!(step.reward, 1.0 / env.spec().max_episode_steps as f64);
            let refused = env.step(&action(&st["action"]));
            assert!(
                matches!(refused, Err(fpmem::Error::EpisodeOver { .. })),
                "{name}"
            );
        }
    }
}

#[test]
fn repeat_previous_targets_match() {
    use fpmem::envs::popgym::{RepeatPrevious, popgym_difficulty};
    for name in [
        "RepeatPreviousEasy",
        "RepeatPreviousMedium",
        "RepeatPreviousHard",
    ] {
        let fx = fixture(name);
        let mut env =
            RepeatPrevious::new(popgym_difficulty(name).unwrap(), Default::default()).unwrap();
        for ep in fx["episodes"].as_array().unwrap() {
            env.set_state(&f64s(&ep["reset_state"])).unwrap();
            assert_eq!(
                f64s(&ep["deal_order_suits"]),
                env.state()[1..].to_vec(),
                "{name}: state holds the deal order"
            );
            for st in ep["steps"].as_array().unwrap() {
                let target = st["target_suit"].as_u64().map(|t| t as u8);
                assert_eq!(env.target(), target, "{name} step {}", st["t"]);
                env.step(&action(&st["action"])).unwrap();
            }
        }
    }
}

#[test]
fn numpy_rng_vectors_match() {
    let fx = fixture("numpy_rng");
    for s in fx["seeds"].as_array().unwrap() {
        let seed = s["seed"].as_u64().unwrap();
        let words: Vec<u128> = s["seed_words"]
            .as_array()
            .unwrap()
            .iter()
            .map(hex)
            .collect();
        let ours = seed_sequence_words(seed);
        assert_eq!(
            ours.map(|w| w as u128).to_vec(),
            words,
            "seed words for {seed}"
        );

        let rng = NumpyRng::from_seed(seed);
        assert_eq!(
            rng.raw_state(),
            (hex(&s["pcg64_state"]), hex(&s["pcg64_inc"])),
            "seed {seed}"
        );
        let mut rng = NumpyRng::from_seed(seed);
        for r in s["raw"].as_array().unwrap() {
            assert_eq!(rng.next_u64() as u128, hex(r), "raw for seed {seed}");
        }
        let mut rng = NumpyRng::from_seed(seed);
        for u in s["uniform01"].as_array().unwrap() {
            assert_eq!(rng.random(), u.as_f64().unwrap());
        }
        let shuffles: Vec<Vec<u64>> = serde_json::from_value(s["shuffle_156"].clone()).unwrap();
        let mut rng = NumpyRng::from_seed(seed);
        for want in shuffles {
            let mut a: Vec<u64> = (0..156).collect();
            rng.shuffle(&mut a);
            assert_eq!(a, want, "shuffle for seed {seed}");
        }

        let mut cp = make("StatelessCartPoleHard");
        cp.reset(Some(seed));
        assert_eq!(cp.state(), f64s(&s["cartpole_reset_state"]));
        let mut pd = make("StatelessPendulumHard");
        pd.reset(Some(seed));
        assert_eq!(pd.state(), f64s(&s["pendulum_reset_state"]));
        let decks: Vec<Vec<f64>> =
            serde_json::from_value(s["repeat_previous_deal_suits"].clone()).unwrap();
        let mut rp = make("RepeatPreviousHard");
        rp.reset(Some(seed));
        assert_eq!(
            rp.state()[1..].to_vec(),
            decks[0],
            "first deck for seed {seed}"
        );
        rp.reset(None);
        assert_eq!(
            rp.state()[1..].to_vec(),
            decks[1],
            "second deck for seed {seed}"
        );
    }
}
