//! RND for every POPGym environment: the discrete explorer (double DQN on RND's intrinsic
//! reward) learns from the intrinsic reward and is deterministic from its seed, `fpmem collect
//! --policy rnd` writes valid datasets for discrete environments, the coverage measures on a
//! hand-built dataset, and `fpmem experiment popgym`'s default dataset is RND.
//!
//! Networks are tiny (widths 8–32) so the file runs in seconds.

use burn::backend::{Autodiff, NdArray};
use burn::tensor::{Tensor, TensorData};
use clap::Parser;
use fpmem::cli::backend::BackendKind;
use fpmem::cli::collect::{CollectArgs, CollectPolicy};
use fpmem::cli::experiment::PopgymArgs;
use fpmem::data::{Dataset, EpisodeBuilder};
use fpmem::envs::{self, EnvOptions};
use fpmem::explore::dqn::{argmax, double_q_target};
use fpmem::explore::{
    self, Budget, DatasetCoverage, FamilyMeasure, RndConfig, RndDqnConfig, RndExplorer,
};
use std::path::{Path, PathBuf};

type B = Autodiff<NdArray>;

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("fpmem-rnd-dqn-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn tiny(obs_dim: usize, n: usize) -> RndDqnConfig {
    RndDqnConfig::new(obs_dim, n)
        .with_hidden(32)
        .with_rnd_hidden(32)
        .with_rnd_rep_dim(16)
        .with_batch_size(16)
}

#[test]
fn double_q_target_by_hand() {
    assert_eq!(
        argmax(&[0.5, 2.0, 2.0, -1.0]),
        1,
        "ties go to the lowest index"
    );
    // The online network picks a* = 2; the target network's value there is used.
    let y = double_q_target(0.5, 0.9, &[1.0, 0.0, 3.0], &[10.0, 20.0, -1.0]);
    assert!((y - (0.5 - 0.9)).abs() < 1e-6, "{y}");
    // A termination (Γ = 0) leaves the reward alone.
    assert_eq!(double_q_target(0.25, 0.0, &[1.0, 2.0], &[5.0, 7.0]), 0.25);
}

/// A replay of a synthetic chain: from observation `[0, 0]`, action 0 ends the episode at
/// once (terminated), action 1 goes on for 20 steps along `[t/20, 1]` (then truncated).
fn chain_agent(seed: u64) -> explore::RndDqnAgent<B> {
    let cfg = tiny(2, 2)
        .with_nstep(1)
        .with_lr(1e-3)
        .with_seed_steps(0)
        .with_frame_stack(1);
    let mut agent = cfg
        .init::<B>(&envs::ActionSpace::Discrete(2), &Default::default(), seed)
        .unwrap();
    let r = agent.replay_mut();
    for _ in 0..4 {
        r.start_episode(&[0.0, 0.0]).unwrap();
        r.push(&[0.0], 0.0, 0.0, &[-1.0, -1.0]).unwrap();
        r.end_episode();
        r.start_episode(&[0.0, 0.0]).unwrap();
        for t in 1..=20 {
            r.push(&[1.0], 0.0, 1.0, &[t as f32 / 20.0, 1.0]).unwrap();
        }
        r.end_episode();
    }
    agent
}

#[test]
fn the_discrete_explorer_learns_from_the_intrinsic_reward() {
    let mut agent = chain_agent(3);
    let seen: Vec<f32> = (0..8).flat_map(|t| [t as f32 / 20.0, 1.0]).collect();
    let seen_t = || {
        Tensor::<NdArray, 2>::from_data(TensorData::new(seen.clone(), [8, 2]), &Default::default())
    };
    let err_before: f32 = agent.rnd().prediction_error(seen_t()).unwrap().iter().sum();
    let q_before = agent.dqn().q_values(&[0.0, 0.0]).unwrap();
    let mut metrics = Vec::new();
    for _ in 0..300 {
        metrics.push(agent.update().unwrap());
    }
    assert_eq!(agent.dqn().updates(), 300);
    assert!(
        metrics
            .iter()
            .all(|m| m.intrinsic_reward > 0.0 && m.dqn.loss.is_finite())
    );
    // RND learns the states it is shown: their prediction error falls.
    let err_after: f32 = agent.rnd().prediction_error(seen_t()).unwrap().iter().sum();
    assert!(err_after < 0.5 * err_before, "{err_before} → {err_after}");
    // r_int > 0 on every step and termination stops the sum: going on is worth more.
    let q = agent.dqn().q_values(&[0.0, 0.0]).unwrap();
    assert!(q[1] > q[0] + 0.05, "Q(start) {q_before:?} → {q:?}");
    assert_eq!(argmax(&q), 1);
    // The same seed gives the same learner; another seed another.
    let mut again = chain_agent(3);
    let mut other = chain_agent(4);
    for _ in 0..300 {
        again.update().unwrap();
        other.update().unwrap();
    }
    assert_eq!(
        again.dqn().q_values(&seen).unwrap(),
        agent.dqn().q_values(&seen).unwrap()
    );
    assert_ne!(
        other.dqn().q_values(&seen).unwrap(),
        agent.dqn().q_values(&seen).unwrap()
    );
}

#[test]
fn behaviour_is_uniform_then_greedy_and_errors_are_errors() {
    let space = envs::ActionSpace::Discrete(3);
    let mut agent = tiny(2, 3)
        .with_seed_steps(100)
        .with_epsilon(0.0)
        .init::<B>(&space, &Default::default(), 0)
        .unwrap();
    agent.begin_episode(&[0.1, 0.2]).unwrap();
    let mut seen = [0usize; 3];
    for _ in 0..100 {
        let a = agent.act(&[0.1, 0.2]).unwrap();
        seen[a] += 1;
        agent.observe(0.0, false, &[0.1, 0.2], false).unwrap();
    }
    assert!(
        seen.iter().all(|&c| c > 15),
        "seed steps are uniform: {seen:?}"
    );
    // The network sees the last two frames, here the same observation twice.
    let greedy = argmax(&agent.dqn().q_values(&[0.1, 0.2, 0.1, 0.2]).unwrap());
    for _ in 0..10 {
        assert_eq!(
            agent.act(&[0.1, 0.2]).unwrap(),
            greedy,
            "ε = 0 after seeding"
        );
        agent.observe(0.0, false, &[0.1, 0.2], false).unwrap();
    }
    assert!(agent.act(&[0.0; 3]).is_err());
    assert!(agent.observe(0.0, false, &[0.0, 0.0], false).is_err());
    let boxed = envs::ActionSpace::Continuous {
        dim: 1,
        low: vec![-1.0],
        high: vec![1.0],
    };
    assert!(
        tiny(2, 3)
            .init::<B>(&boxed, &Default::default(), 0)
            .is_err()
    );
    assert!(
        tiny(2, 2)
            .init::<B>(&space, &Default::default(), 0)
            .is_err()
    );
    assert!(
        tiny(2, 3)
            .with_batch_size(1)
            .init::<B>(&space, &Default::default(), 0)
            .is_err()
    );
    assert!(
        tiny(2, 3)
            .with_epsilon(1.5)
            .init::<B>(&space, &Default::default(), 0)
            .is_err()
    );
}

fn cartpole_collect(seed: u64, out: &Path) -> (Dataset, u64, envs::EnvSpec) {
    let mut env = envs::make("StatelessCartPoleEasy", &EnvOptions::default()).unwrap();
    let spec = env.spec().clone();
    let ddpg = RndConfig::new(spec.obs_dim(), 1);
    let dqn = tiny(spec.obs_dim(), 2).with_seed_steps(60);
    let mut ex =
        RndExplorer::<B>::new(&spec.action_space, &ddpg, &dqn, &Default::default(), seed).unwrap();
    assert!(matches!(ex, RndExplorer::Dqn(_)));
    let dir = explore::collect_budget(
        env.as_mut(),
        &mut ex,
        Budget::Transitions(300),
        seed,
        out,
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(dir, out.join(&spec.name).join("rnd").join("buffer"));
    (Dataset::load(&dir).unwrap(), ex.updates(), spec)
}

#[test]
fn discrete_rnd_collection_is_valid_and_deterministic() {
    let (a, b, c) = (scratch("det-a"), scratch("det-b"), scratch("det-c"));
    let (da, ua, spec) = cartpole_collect(5, &a);
    let (db, ub, _) = cartpole_collect(5, &b);
    let (dc, _, _) = cartpole_collect(6, &c);
    da.check_compatible(&spec).unwrap();
    assert!(
        ua > 50,
        "the explorer learnt during the collection ({ua} updates)"
    );
    assert_eq!(ua, ub);
    let lens: Vec<usize> = da.episodes().iter().map(|e| e.transitions()).collect();
    assert!(Budget::Transitions(300).matches(&lens), "{lens:?}");
    for e in da.episodes() {
        assert!((1..e.rows()).all(|t| e.action(t)[0] == 0.0 || e.action(t)[0] == 1.0));
    }
    let same = |x: &Dataset, y: &Dataset| {
        x.num_episodes() == y.num_episodes()
            && x.episodes().iter().zip(y.episodes()).all(|(p, q)| {
                p.observations() == q.observations()
                    && p.actions() == q.actions()
                    && p.states() == q.states()
            })
    };
    assert!(same(&da, &db), "same seed, same episodes");
    assert!(!same(&da, &dc), "another seed, other episodes");
    for d in [a, b, c] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn rnd_explores_every_popgym_setting() {
    let out = scratch("all15");
    let names: Vec<&str> = envs::popgym::registry().iter().map(|e| e.name).collect();
    assert_eq!(names.len(), 15);
    for name in names {
        let mut env = envs::make(name, &EnvOptions::default()).unwrap();
        let spec = env.spec().clone();
        let (ddpg, dqn) = fpmem::cli::collect::popgym_rnd_configs(&spec);
        let small = |h: usize| (h.min(16), 8usize, 4usize, 20usize);
        let (h, r, b, s) = small(ddpg.hidden);
        let ddpg = ddpg
            .with_hidden(h)
            .with_rnd_hidden(h)
            .with_rnd_rep_dim(r)
            .with_batch_size(b)
            .with_seed_steps(s);
        let dqn = dqn
            .with_hidden(h)
            .with_rnd_hidden(h)
            .with_rnd_rep_dim(r)
            .with_batch_size(b)
            .with_seed_steps(s);
        let mut ex =
            RndExplorer::<B>::new(&spec.action_space, &ddpg, &dqn, &Default::default(), 0).unwrap();
        // Learning starts once an episode has ended: CartPole's random episodes are short,
        // Pendulum's and RepeatPrevious's have a fixed length.
        let budget = if name.contains("CartPole") {
            60
        } else {
            spec.max_episode_steps + 1
        };
        let dir = explore::collect_budget(
            env.as_mut(),
            &mut ex,
            Budget::Transitions(budget),
            0,
            &out,
            &mut |_| {},
        )
        .unwrap();
        let ds = Dataset::load(&dir).unwrap();
        ds.check_compatible(&spec).unwrap();
        assert!(ds.num_transitions() >= budget, "{name}");
        assert!(ex.updates() > 0, "{name}: the explorer learnt");
        let cov = DatasetCoverage::of(&ds, name).unwrap();
        assert!(cov.family.is_some(), "{name} has a family measure");
    }
    let _ = std::fs::remove_dir_all(out);
}

fn args(env: &str, out: &Path) -> CollectArgs {
    CollectArgs {
        env: env.into(),
        policy: CollectPolicy::Rnd,
        episodes: None,
        transitions: Some(40),
        seed: 0,
        dynamics: 1.0,
        out: out.to_path_buf(),
        backend: BackendKind::Ndarray,
        hidden: Some(8),
        rnd_rep_dim: Some(4),
        batch: Some(4),
        seed_steps: Some(10),
        update_every: None,
        epsilon: Some(0.2),
        lr: None,
    }
}

#[test]
fn cli_collects_rnd_on_discrete_popgym_envs() {
    let out = scratch("cli");
    for env in ["StatelessCartPoleHard", "RepeatPreviousEasy"] {
        assert_eq!(fpmem::cli::collect::run(args(env, &out)).unwrap(), 0);
        let ds = Dataset::load(out.join(env).join("rnd/buffer")).unwrap();
        assert!(ds.num_transitions() >= 40, "{env}");
    }
    let _ = std::fs::remove_dir_all(out);
}

/// An episode of `t` transitions with physics states `state(t)` (row 0 is the reset state) and
/// actions `action(t)` (rows 1..=T).
fn episode(
    t: usize,
    state_dim: usize,
    state: impl Fn(usize) -> Vec<f64>,
    action: impl Fn(usize) -> f32,
) -> fpmem::data::Episode {
    let mut b = EpisodeBuilder::new(1, &[0.0], &state(0));
    assert_eq!(state(0).len(), state_dim);
    for i in 1..=t {
        b.push(&[action(i)], &[0.0], 0.0, 1.0, &state(i)).unwrap();
    }
    b.finish().unwrap()
}

#[test]
fn coverage_measures_by_hand() {
    // CartPole: episodes of 10, 120 and 150 transitions. θ_t = 0.01 everywhere except
    // θ_t = 0.2 for t ∈ 101..=110 of the 150-step episode. Transitions with t > 100: 20 + 50
    // = 70, balanced among them 70 − 10 = 60; share 60 / 280.
    let cp = |t: usize, wobble: bool| {
        episode(
            t,
            4,
            move |i| {
                let theta = if wobble && (101..=110).contains(&i) {
                    0.2
                } else {
                    0.01
                };
                vec![0.0, 0.0, theta, 0.0]
            },
            |_| 1.0,
        )
    };
    let ds = Dataset::from_episodes(vec![cp(10, false), cp(120, false), cp(150, true)]).unwrap();
    let c = DatasetCoverage::of(&ds, "StatelessCartPoleHard").unwrap();
    let l = &c.lengths;
    assert_eq!((l.episodes, l.transitions, l.min, l.max), (3, 280, 10, 150));
    assert!((l.mean - 280.0 / 3.0).abs() < 1e-12);
    // Nearest rank over [10, 120, 150]: q10 → 1st, q25 → 1st, median → 2nd, q75, q90 → 3rd.
    assert_eq!(
        (l.q10, l.q25, l.median, l.q75, l.q90),
        (10, 10, 120, 150, 150)
    );
    match c.family.unwrap() {
        FamilyMeasure::CartPole {
            late,
            balanced_late,
            balanced_late_share,
        } => {
            assert_eq!((late, balanced_late), (70, 60));
            assert!((balanced_late_share - 60.0 / 280.0).abs() < 1e-12);
        }
        other => panic!("{other:?}"),
    }
    assert!(c.grid.is_none());

    // Pendulum: 4 transitions at θ = 0, 0.3, 0.5, π (cos 1, 0.955, 0.878, −1): 2 upright of 4.
    let thetas = [9.0, 0.0, 0.3, 0.5, std::f64::consts::PI];
    let ds =
        Dataset::from_episodes(vec![episode(4, 2, |i| vec![thetas[i], 0.0], |_| 0.0)]).unwrap();
    let c = DatasetCoverage::of(&ds, "StatelessPendulumHard").unwrap();
    assert_eq!(
        c.family,
        Some(FamilyMeasure::Pendulum {
            upright: 2,
            upright_share: 0.5
        })
    );
    assert!(c.grid.is_some(), "the pendulum grid is reported too");

    // RepeatPrevious: actions 0, 0, 1, 2 → p = (½, ¼, ¼, 0), H = 1.5 bits.
    let acts = [0.0, 0.0, 0.0, 1.0, 2.0];
    let ds = Dataset::from_episodes(vec![episode(4, 1, |_| vec![1.0], |i| acts[i])]).unwrap();
    let c = DatasetCoverage::of(&ds, "RepeatPreviousHard").unwrap();
    match c.family.unwrap() {
        FamilyMeasure::RepeatPrevious {
            action_counts,
            action_entropy_bits,
        } => {
            assert_eq!(action_counts, vec![2, 1, 1, 0]);
            assert!((action_entropy_bits - 1.5).abs() < 1e-12);
        }
        other => panic!("{other:?}"),
    }
    // A CartPole measure on a state too narrow is an error, not a panic.
    assert!(DatasetCoverage::of(&ds, "StatelessCartPoleHard").is_err());
}

#[derive(Parser)]
struct Wrap {
    #[command(flatten)]
    popgym: PopgymArgs,
}

#[test]
fn the_popgym_experiment_collects_rnd_by_default() {
    let parse = |a: &[&str]| Wrap::try_parse_from([&["x"], a].concat()).unwrap().popgym;
    let reduced = fpmem::train::TrainConfig::preset("reduced").unwrap();
    let paper = fpmem::train::TrainConfig::preset("paper").unwrap();
    let d = parse(&["--preset", "reduced"]);
    assert_eq!(d.explorer, CollectPolicy::Rnd);
    assert_eq!(d.budget(&reduced), Budget::Transitions(50_000));
    assert_eq!(parse(&[]).budget(&paper), Budget::Transitions(5_000_000));
    let r = parse(&["--preset", "reduced", "--explorer", "random"]);
    assert_eq!(r.budget(&reduced), Budget::Episodes(500));
    assert_eq!(
        parse(&["--explorer", "rnd", "--episodes", "7"]).budget(&reduced),
        Budget::Episodes(7)
    );
    assert!(Wrap::try_parse_from(["x", "--episodes", "7", "--transitions", "9"]).is_err());

    // The grid points the runs at `<out>/datasets/<env>/rnd/buffer`; the collection is put in
    // place whole, reused when it matches, refused when it does not.
    use fpmem::train::sweep;
    let out = scratch("grid");
    let methods = [sweep::Method::parse("fb-gru").unwrap()];
    let env = "StatelessCartPoleEasy".to_string();
    let runs = sweep::grid(
        &reduced,
        &methods,
        std::slice::from_ref(&env),
        &[0, 1],
        &out,
        "rnd",
    );
    assert_eq!(
        runs[0].config.dataset.as_deref(),
        Some(out.join("datasets").join(&env).join("rnd/buffer").as_path())
    );
    let calls = std::cell::Cell::new(0);
    let mut collect = |e: &mut dyn envs::ContextualEnv, root: &Path| {
        calls.set(calls.get() + 1);
        let mut ex = explore::RandomExplorer::new(e.spec().action_space.clone(), 0);
        // The explorer is named `random`; write under `rnd` as the RND collector would.
        let dir =
            explore::collect_budget(e, &mut ex, Budget::Transitions(50), 0, root, &mut |_| {})?;
        let rnd = root.join(e.spec().name.clone()).join("rnd");
        std::fs::rename(dir.parent().unwrap(), &rnd).unwrap();
        Ok(())
    };
    sweep::prepare_datasets_with(&runs, Budget::Transitions(50), &mut collect).unwrap();
    sweep::prepare_datasets_with(&runs, Budget::Transitions(50), &mut collect).unwrap();
    assert_eq!(calls.get(), 1, "collected once, then reused");
    let ds = Dataset::load(runs[1].config.dataset.as_ref().unwrap()).unwrap();
    assert!(ds.num_transitions() >= 50);
    let err = sweep::prepare_datasets_with(&runs, Budget::Transitions(5_000), &mut collect)
        .unwrap_err()
        .to_string();
    assert!(err.contains("5000 transitions"), "{err}");
    let leftovers: Vec<_> = std::fs::read_dir(out.join("datasets"))
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(
        leftovers,
        vec![std::ffi::OsString::from(&env)],
        "no partial folder left"
    );
    let _ = std::fs::remove_dir_all(out);
}
