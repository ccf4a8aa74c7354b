//! The paper's FB-stack / HILP-stack (the default of `memory = "stack"`): F sees the raw
//! observations of the 4 newest frames and only the current action, π no action; the frame
//! stack repeats `o_0` before the episode start, and the training windows and both evaluation
//! modes give the same stacked input; one FB-stack / HILP-stack update runs and learns on tiny
//! data (discrete CartPole, continuous Pendulum); a checkpoint of the former (token) FB-stack
//! is refused with a clear error.

use burn::backend::{Autodiff, NdArray};
use burn::tensor::{Distribution, Int, Tensor, TensorData};
use fpmem::data::{Dataset, EpisodeBuilder, FutureGoals, Padding, SamplerConfig, WindowSampler};
use fpmem::envs::{self, EnvOptions};
use fpmem::eval::zero_shot::{MemoryMode, rollout_traced};
use fpmem::fp::codec::IoCodec;
use fpmem::fp::fb::FbConfig;
use fpmem::fp::hilp::HilpConfig;
use fpmem::fp::history::{HistoryConfig, StackConfig};
use fpmem::fp::stack::stack_window;
use fpmem::fp::{Agent, Policy};
use fpmem::memory::{FrameStackConfig, MemoryConfig, MemoryKind};
use fpmem::train::{self, StackVariant, TrainConfig};

type B = NdArray;
type AB = Autodiff<NdArray>;

fn stack() -> HistoryConfig {
    HistoryConfig::Stack(StackConfig::new())
}

/// A tiny FB-stack for an environment's codec.
fn tiny_fb_stack(codec: &IoCodec) -> FbConfig {
    FbConfig::new(
        codec.obs_width(),
        codec.action_width(),
        codec.obs_width(),
        stack(),
    )
    .with_discrete_actions(codec.discrete_actions())
    .with_d_latent(8)
    .with_d_model(16)
    .with_d_head(32)
    .with_d_backward(16)
    .with_lr_fb(1e-3)
    .with_lr_actor(1e-3)
    .with_grad_clamp(None)
}

fn tiny_hilp_stack(codec: &IoCodec) -> HilpConfig {
    HilpConfig::new(
        codec.obs_width(),
        codec.action_width(),
        codec.obs_width(),
        stack(),
    )
    .with_discrete_actions(codec.discrete_actions())
    .with_d_latent(8)
    .with_d_model(16)
    .with_d_head(32)
    .with_d_phi(16)
    .with_lr_psi(1e-3)
    .with_lr_phi(1e-3)
    .with_lr_actor(1e-3)
}

fn codec_of(env: &str) -> IoCodec {
    IoCodec::new(envs::make(env, &EnvOptions::default()).unwrap().spec()).unwrap()
}

fn tempdir(tag: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("fpmem-stack-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn random_dataset(env_name: &str, episodes: usize, tag: &str) -> (Dataset, IoCodec) {
    let mut env = envs::make(env_name, &EnvOptions::default()).unwrap();
    let dir = tempdir(&format!("{tag}-{env_name}"));
    let buf = fpmem::cli::collect::collect(
        env.as_mut(),
        fpmem::cli::collect::CollectPolicy::Random,
        episodes,
        0,
        &dir,
    )
    .unwrap();
    (Dataset::load(&buf).unwrap(), codec_of(env_name))
}

fn randn(dims: [usize; 3]) -> Tensor<B, 3> {
    Tensor::random(dims, Distribution::Normal(0.0, 1.0), &Default::default())
}

fn max_diff<const D: usize>(a: Tensor<B, D>, b: Tensor<B, D>) -> f32 {
    (a - b).abs().max().into_scalar()
}

/// The newest row of `x: [N, L, D]` replaced by `row: [N, D]`.
fn with_last(x: Tensor<B, 3>, row: Tensor<B, 2>) -> Tensor<B, 3> {
    let [n, l, d] = x.dims();
    Tensor::cat(vec![x.slice([0..n, 0..l - 1]), row.reshape([n, 1, d])], 1)
}

/// `x` with row `r` of every window replaced by fresh noise.
fn with_row_changed(x: Tensor<B, 3>, r: usize) -> Tensor<B, 3> {
    let [n, l, d] = x.dims();
    let mut rows: Vec<Tensor<B, 3>> = (0..l).map(|i| x.clone().slice([0..n, i..i + 1])).collect();
    rows[r] = randn([n, 1, d]);
    Tensor::cat(rows, 1)
}

#[test]
fn stack_window_repeats_the_first_observation_before_the_episode_start() {
    let device = Default::default();
    // Two windows of L = 5 rows of width 2; row ℓ holds (10·item + ℓ, −ℓ). Item 0 starts at
    // episode step −3 (its newest step is t = 1: rows 0..3 are padding, row 3 is o_0), item 1
    // at step 4 (t = 8, no padding).
    let mut v = Vec::new();
    for item in 0..2 {
        for l in 0..5 {
            v.extend([10.0 * item as f32 + l as f32, -(l as f32)]);
        }
    }
    let obs = Tensor::<B, 3>::from_data(TensorData::new(v, [2, 5, 2]), &device);
    let first = Tensor::<B, 1, Int>::from_ints([-3, 4], &device);
    let s = stack_window(obs, first, 4).unwrap();
    let got: Vec<f32> = s.into_data().into_vec().unwrap();
    // Item 0: s_1 = (o_0, o_0, o_0, o_1) = rows (3, 3, 3, 4); item 1: rows 1..=4.
    let want = [
        3.0, -3.0, 3.0, -3.0, 3.0, -3.0, 4.0, -4.0, //
        11.0, -1.0, 12.0, -2.0, 13.0, -3.0, 14.0, -4.0,
    ];
    assert_eq!(got, want);
    // A window shorter than the stack is an error, not a panic.
    let short = randn([2, 3, 2]);
    let first = Tensor::<B, 1, Int>::from_ints([0, 0], &device);
    assert!(matches!(
        stack_window(short, first, 4),
        Err(fpmem::Error::Shape { .. })
    ));
}

/// F of the stack: no past action matters, the current one does, and so does the raw
/// observation of each of the 4 newest frames (and nothing older); π reads no action.
#[test]
fn stack_f_reads_the_current_action_and_four_raw_frames_and_pi_no_action() {
    let device = Default::default();
    for env in ["StatelessPendulumHard", "StatelessCartPoleHard"] {
        let codec = codec_of(env);
        let (n, l, no, na, d) = (3, 6, codec.obs_width(), codec.action_width(), 8);
        let cfg = tiny_fb_stack(&codec);
        let f = cfg.forward_net::<B>(&device).unwrap();
        let obs = randn([n, l, no]);
        let actions = match codec.discrete_actions() {
            // One-hot actions: item i takes action i mod |A| everywhere.
            Some(k) => Tensor::<B, 1, Int>::from_ints([0, 1, 0], &device)
                .one_hot::<2>(k)
                .float()
                .reshape([n, 1, k])
                .repeat_dim(1, l),
            None => randn([n, l, na]),
        };
        let first = Tensor::<B, 1, Int>::from_ints([2, 0, 7], &device);
        let z = Tensor::<B, 2>::random([n, d], Distribution::Normal(0.0, 1.0), &device);
        let f_of = |o: Tensor<B, 3>, a: Tensor<B, 3>| {
            let (f1, f2) = f.forward(o, a, first.clone(), z.clone()).unwrap();
            Tensor::cat(vec![f1, f2], 1)
        };
        let base = f_of(obs.clone(), actions.clone());

        // Past actions: every row but the newest replaced.
        let newest_action = {
            let [n, l, na] = actions.dims();
            actions.clone().slice([0..n, l - 1..l]).reshape([n, na])
        };
        let other_past = with_last(randn([n, l, na]), newest_action);
        assert_eq!(
            max_diff(f_of(obs.clone(), other_past), base.clone()),
            0.0,
            "{env}: F must not see past actions"
        );
        // The current action.
        let other_now = match codec.discrete_actions() {
            Some(k) => Tensor::<B, 1, Int>::from_ints([1, 0, 1], &device)
                .one_hot::<2>(k)
                .float(),
            None => newest_action_changed(n, na),
        };
        let changed = f_of(obs.clone(), with_last(actions.clone(), other_now));
        assert!(
            max_diff(changed, base.clone()) > 1e-6,
            "{env}: F must see the current action"
        );
        // Each of the 4 newest frames matters; the older rows do not.
        for r in 0..l {
            let moved = max_diff(
                f_of(with_row_changed(obs.clone(), r), actions.clone()),
                base.clone(),
            );
            if r >= l - 4 {
                assert!(moved > 1e-6, "{env}: F must see frame {r}");
            } else {
                assert_eq!(
                    moved, 0.0,
                    "{env}: F reads only the 4 newest frames, not {r}"
                );
            }
        }
        // F's input is the raw stack: a window with the same 4 newest rows gives the same F.
        let same_stack = Tensor::cat(
            vec![randn([n, l - 4, no]), obs.clone().slice([0..n, l - 4..l])],
            1,
        );
        assert_eq!(
            max_diff(f_of(same_stack, actions.clone()), base.clone()),
            0.0
        );

        if codec.discrete_actions().is_none() {
            let pi = cfg.actor_net::<B>(&device).unwrap();
            let mu = |a: Tensor<B, 3>| {
                pi.forward(obs.clone(), a, first.clone(), z.clone())
                    .unwrap()
            };
            assert_eq!(
                max_diff(mu(actions.clone()), mu(randn([n, l, na]))),
                0.0,
                "{env}: π must not depend on any action"
            );
        }
    }
}

fn newest_action_changed(n: usize, na: usize) -> Tensor<B, 2> {
    Tensor::random(
        [n, na],
        Distribution::Uniform(-1.0, 1.0),
        &Default::default(),
    )
}

/// The stack policy's action at step t of an evaluation episode is the same whether acted
/// with re-conditioning windows (zero-padded before the start), with the carried state (the
/// last 3 observations, copies of o_0 at reset) or from the training window of the same
/// episode step — and at t = 0 it is the action on `(o_0, o_0, o_0, o_0)`.
#[test]
fn training_windows_and_both_evaluation_modes_give_the_same_stacked_input() {
    let env = "StatelessPendulumHard";
    let codec = codec_of(env);
    let device = Default::default();
    let agent = tiny_fb_stack(&codec).init::<AB>(&device, 3).unwrap();
    let policy = agent.policy();
    let z = Tensor::<B, 2>::random([1, 8], Distribution::Normal(0.0, 1.0), &device);
    let run = |mode| {
        let mut envs = vec![envs::make(env, &EnvOptions::default()).unwrap()];
        rollout_traced(
            &policy,
            &codec,
            &mut envs,
            &[Some(11)],
            Some(z.clone()),
            mode,
            &device,
        )
        .unwrap()
        .1
    };
    let recondition = run(MemoryMode::Recondition { window: 6 });
    let carried = run(MemoryMode::Carried);
    let encoded = |s: &fpmem::eval::zero_shot::TraceStep| codec.encode_action(&s.action);
    assert_eq!(recondition.len(), carried.len());
    for (r, c) in recondition.iter().zip(&carried) {
        let (r, c) = (encoded(r), encoded(c));
        assert!(
            (r[0] - c[0]).abs() < 1e-5,
            "step: re-conditioned {r:?}, carried {c:?}"
        );
    }

    // At t = 0: the actor on (o_0, o_0, o_0, o_0).
    let o0 = recondition[0].observation.clone();
    let window =
        Tensor::<B, 3>::from_data(TensorData::new(o0.repeat(4), [1, 4, o0.len()]), &device);
    let a0 = policy
        .act_window(
            window,
            Tensor::zeros([1, 4, 1], &device),
            Tensor::<B, 1, Int>::from_ints([0], &device),
            Some(z.clone()),
        )
        .unwrap();
    let a0: Vec<f32> = a0.into_data().into_vec().unwrap();
    assert!(
        (a0[0] - encoded(&recondition[0])[0]).abs() < 1e-5,
        "t = 0: {a0:?}"
    );

    // The training windows of the same episode (observations o_0 …; actions are not read).
    let mut b = EpisodeBuilder::new(1, &recondition[0].observation, &[]);
    for s in &recondition[1..] {
        b.push(&[0.0], &s.observation, 0.0, 1.0, &[]).unwrap();
    }
    let ds = Dataset::from_episodes(vec![b.finish().unwrap()]).unwrap();
    for padding in [Padding::Zeros, Padding::RepeatFirst] {
        let cfg = SamplerConfig::default()
            .with_batch_size(300)
            .with_window(4)
            .with_padding(padding);
        let batch = WindowSampler::new(&ds, cfg, 0).unwrap().sample();
        let t = batch.to_tensors::<B>(&device);
        let acts = policy
            .act_window(
                t.observations,
                t.actions,
                t.positions.sub_scalar(4),
                Some(z.clone().repeat_dim(0, 300)),
            )
            .unwrap();
        let acts: Vec<f32> = acts.into_data().into_vec().unwrap();
        let mut early = 0;
        for (i, &step) in batch.steps.iter().enumerate() {
            let want = encoded(&recondition[step])[0];
            assert!(
                (acts[i] - want).abs() < 1e-5,
                "{padding:?}, t = {step}: training window {} vs evaluation {want}",
                acts[i]
            );
            early += usize::from(step < 3);
        }
        assert!(early > 0, "the batch should hold padded windows");
    }
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn fb_stack_updates_and_its_loss_falls_for_discrete_and_continuous_actions() {
    for env in ["StatelessCartPoleHard", "StatelessPendulumHard"] {
        let (ds, codec) = random_dataset(env, 3, "fb");
        let device = Default::default();
        let mut agent = tiny_fb_stack(&codec).init::<AB>(&device, 0).unwrap();
        let cfg = SamplerConfig::default().with_batch_size(32).with_window(4);
        let mut sampler = WindowSampler::new(&ds, cfg, 0).unwrap();
        let mut losses = Vec::new();
        for _ in 0..40 {
            let batch = codec
                .encode_batch(&sampler.sample())
                .into_tensors::<AB>(&device);
            let m = agent.update(&batch).unwrap().values();
            assert!(m.iter().all(|(_, v)| v.is_finite()), "{env}: {m:?}");
            assert_eq!(
                m.iter().any(|(k, _)| *k == "actor/loss"),
                codec.discrete_actions().is_none()
            );
            losses.push(m.iter().find(|(k, _)| *k == "fb/loss").unwrap().1);
        }
        let (first, last) = (mean(&losses[..8]), mean(&losses[32..]));
        assert!(
            last < first,
            "{env}: FB-stack loss {first} → {last}: {losses:?}"
        );
    }
}

#[test]
fn hilp_stack_updates_and_its_loss_falls_for_discrete_and_continuous_actions() {
    for env in ["StatelessCartPoleHard", "StatelessPendulumHard"] {
        let (ds, codec) = random_dataset(env, 3, "hilp");
        let device = Default::default();
        let mut agent = tiny_hilp_stack(&codec).init::<AB>(&device, 0).unwrap();
        let cfg = SamplerConfig::default()
            .with_batch_size(32)
            .with_window(4)
            .with_future_goals(FutureGoals::AUTHORS);
        let mut sampler = WindowSampler::new(&ds, cfg, 1).unwrap();
        let mut losses = Vec::new();
        for _ in 0..40 {
            let batch = codec
                .encode_batch(&sampler.sample())
                .into_tensors::<AB>(&device);
            let m = agent.update(&batch).unwrap().values();
            assert!(m.iter().all(|(_, v)| v.is_finite()), "{env}: {m:?}");
            losses.push(m.iter().find(|(k, _)| *k == agent.main_loss()).unwrap().1);
        }
        let (first, last) = (mean(&losses[..8]), mean(&losses[32..]));
        assert!(
            last < first,
            "{env}: HILP-stack loss {first} → {last}: {losses:?}"
        );
        // The policy acts on re-conditioning windows.
        let batch = codec
            .encode_batch(&sampler.sample())
            .into_tensors::<B>(&device);
        let z = Tensor::<B, 2>::ones([32, 8], &device);
        let a = agent
            .policy()
            .act_window(
                batch.observations,
                batch.actions,
                batch.positions.sub_scalar(4),
                Some(z),
            )
            .unwrap();
        assert_eq!(a.dims(), [32, codec.action_width()]);
    }
}

/// `memory = "stack"` builds the paper's network by default, `stack_variant = "tokens"` the
/// former one; a checkpoint of one does not load into the other, with an error (not a panic)
/// that names the setting.
#[test]
fn stack_variants_and_a_checkpoint_of_the_other_variant_is_refused_clearly() {
    let mut cfg = TrainConfig::preset("tiny").unwrap();
    cfg.memory = MemoryKind::Stack;
    cfg.window = 4;
    assert!(matches!(cfg.history_config(), HistoryConfig::Stack(_)));
    let tokens =
        TrainConfig::from_toml_str("memory = \"stack\"\nstack_variant = \"tokens\"", &cfg).unwrap();
    assert_eq!(tokens.stack_variant, StackVariant::Tokens);
    assert!(matches!(
        tokens.history_config(),
        HistoryConfig::Memory(MemoryConfig::Stack(_))
    ));
    // The stack reads 4 observations per window.
    let err = TrainConfig::from_toml_str("memory = \"stack\"\nwindow = 2", &cfg).unwrap_err();
    assert!(err.to_string().contains("window"), "{err}");

    // A tiny run of the former FB-stack, evaluated with today's default.
    let codec = codec_of("StatelessPendulumHard");
    let old = FbConfig::new(
        codec.obs_width(),
        codec.action_width(),
        codec.obs_width(),
        MemoryConfig::Stack(FrameStackConfig::new(16)).into(),
    )
    .with_d_latent(8)
    .with_d_model(16)
    .with_d_head(32)
    .with_d_backward(16);
    let device = Default::default();
    let dir = tempdir("old-ckpt");
    old.init::<AB>(&device, 0).unwrap().save(&dir).unwrap();
    let mut new = tiny_fb_stack(&codec).init::<AB>(&device, 0).unwrap();
    let err = new.load(&dir).unwrap_err();
    assert!(matches!(err, fpmem::Error::BadCheckpoint { .. }), "{err}");

    let mut run = TrainConfig::preset("tiny").unwrap();
    run.env = "StatelessPendulumHard".into();
    run.memory = MemoryKind::Stack;
    run.stack_variant = StackVariant::Tokens;
    run.window = 4;
    run.steps = 2;
    run.eval_every = 2;
    run.eval_rollouts = 1;
    run.z_labels = 16;
    run.collect_episodes = 2;
    let rundir = tempdir("old-run");
    train::run::<AB>(&run, &rundir, &device).unwrap();
    let mut paper = run.clone();
    paper.stack_variant = StackVariant::Paper;
    let err = train::evaluate_checkpoint::<AB>(&paper, &rundir, &device, 0).unwrap_err();
    let msg = err.to_string();
    assert!(
        matches!(err, fpmem::Error::BadCheckpoint { .. })
            && msg.contains("stack_variant = \"tokens\""),
        "{msg}"
    );
    // With its own variant it evaluates.
    train::evaluate_checkpoint::<AB>(&run, &rundir, &device, 0).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&rundir);
}
