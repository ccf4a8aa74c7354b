//! End to end on CPU: a tiny FB-GRU pre-trained without rewards on random StatelessCartPoleHard
//! data lowers its FB loss and, zero-shot, balances the pole longer than the random policy
//! measured under the same protocol in the same test.

use burn::backend::{Autodiff, NdArray};
use fpmem::envs::{self, EnvOptions};
use fpmem::eval::{CheckpointScore, random_policy_mmer};
use fpmem::train::{self, TrainConfig};

#[test]
fn tiny_fb_gru_learns_and_beats_the_random_policy() {
    let mut cfg = TrainConfig::preset("tiny").unwrap();
    cfg.env = "StatelessCartPoleHard".into();
    cfg.eval_rollouts = 20;
    let dir = std::env::temp_dir().join(format!("fpmem-fb-learning-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let summary = train::run::<Autodiff<NdArray>>(&cfg, &dir, &Default::default()).unwrap();

    let (first, last) = summary.loss_first_last;
    assert!(last < first, "FB loss should fall: {first} → {last}");
    let mut env = envs::make(&cfg.env, &EnvOptions::default()).unwrap();
    let floor = random_policy_mmer(
        env.as_mut(),
        1,
        summary.evals.len(),
        cfg.eval_rollouts,
        CheckpointScore::Iqm,
    )
    .unwrap()
    .mean;
    assert!(
        summary.best_iqm > 1.5 * floor,
        "zero-shot best IQM {} should clearly beat the random floor {floor}",
        summary.best_iqm
    );
    // The run directory holds what a user expects.
    for f in [
        "config.toml",
        "metrics.jsonl",
        "evals.jsonl",
        "checkpoint/fb_nets.mpk",
        "checkpoint/actor.mpk",
    ] {
        let p = dir.join(f);
        assert_eq!(p.exists(), f != "checkpoint/actor.mpk", "{f}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_training_configs_are_rejected() {
    let base = TrainConfig::preset("tiny").unwrap();
    for (text, what) in [
        ("no_such_key = 1", "unknown field"),
        ("batch_size = 1", "batch_size"),
        ("gamma = 1.5", "gamma"),
        ("memory = \"lstm\"", "lstm"),
    ] {
        let err = TrainConfig::from_toml_str(text, &base)
            .unwrap_err()
            .to_string();
        assert!(err.contains(what), "{text}: {err}");
    }
    assert!(
        TrainConfig::preset("huge")
            .unwrap_err()
            .to_string()
            .contains("tiny")
    );
    // A dataset of another environment is refused before training.
    let mut cfg = base.clone();
    let dir = std::env::temp_dir().join(format!("fpmem-bad-ds-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut pend = envs::make("StatelessPendulumHard", &EnvOptions::default()).unwrap();
    let buf = fpmem::cli::collect::collect(
        pend.as_mut(),
        fpmem::cli::collect::CollectPolicy::Random,
        2,
        0,
        &dir,
    )
    .unwrap();
    cfg.dataset = Some(buf);
    cfg.env = "RepeatPreviousHard".into();
    let err =
        train::run::<Autodiff<NdArray>>(&cfg, &dir.join("run"), &Default::default()).unwrap_err();
    assert!(matches!(err, fpmem::Error::BadDataset { .. }), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
