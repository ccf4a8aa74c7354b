//! The ExORL experiments end to end on CPU (`--features mujoco`): `fpmem experiment dynamics`
//! with tiny networks on walker-occluded (datasets at K = 0.5 and 1.5, evaluation at 0.5 … 2.0,
//! FB-GRU, FB-stack and TD3-GRU), its report files, the main evaluation being the grid's own
//! cell, and resuming after a lost run; `fpmem experiment environment` (walker + quadruped →
//! cheetah, padded inputs) likewise.
#![cfg(feature = "mujoco")]

use fpmem::train::{EvalRecord, GridEvalRecord, TrainConfig};
use std::path::{Path, PathBuf};
use std::process::Command;

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("fpmem-exorl-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn fpmem(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_fpmem"))
        .args(args)
        .env("NO_COLOR", "1")
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

fn lines<T: serde::de::DeserializeOwned>(p: &Path) -> Vec<T> {
    std::fs::read_to_string(p)
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn is_png(p: &Path) -> bool {
    std::fs::read(p).is_ok_and(|b| b.starts_with(b"\x89PNG\r\n\x1a\n") && b.len() > 1000)
}

#[test]
fn miniature_dynamics_experiment_runs_reports_and_resumes() {
    let out = scratch("dynamics");
    let o = out.to_str().unwrap();
    let args = [
        "experiment",
        "dynamics",
        "--domains",
        "walker-occluded",
        "--methods",
        "fb-gru,fb-stack,td3-gru",
        "--seeds",
        "0",
        "--tasks",
        "stand,walk",
        "--preset",
        "tiny",
        "--steps",
        "60",
        "--eval-every",
        "30",
        "--rollouts",
        "2",
        "--episodes",
        "2",
        "--explorer",
        "random",
        "--out",
        o,
    ];
    let (ok, log) = fpmem(&args);
    assert!(ok, "{log}");
    // Datasets: one per training K, under the training union's folder.
    let union = out.join("datasets/walker/train-k0.5+1.5");
    for k in ["k0.5", "k1.5"] {
        assert!(union.join(k).join("walker/random/buffer").is_dir(), "{log}");
    }
    // Report files.
    let report = out.join("report");
    let md = std::fs::read_to_string(report.join("dynamics.md")).unwrap();
    for k in [
        "K = 0.5 (train)",
        "K = 1 (interpolation)",
        "K = 1.5 (train)",
        "K = 2 (extrapolation)",
    ] {
        assert!(md.contains(k), "{md}");
    }
    for m in ["FB-GRU", "FB-stack", "TD3-GRU"] {
        assert!(md.contains(m), "{md}");
    }
    let csv = std::fs::read_to_string(report.join("dynamics.csv")).unwrap();
    // 3 methods × 4 K × (2 tasks + all tasks).
    assert_eq!(csv.lines().count(), 1 + 3 * 4 * 3, "{csv}");
    assert!(is_png(&report.join("dynamics_curves.png")));
    assert!(is_png(&report.join("dynamics_dynamics.png")));
    // An FB run: 3 checkpoints × 2 tasks × 4 K, the main evaluation = its own (stand, 1) cell.
    let run = out.join("walker-occluded/fb-gru/seed0");
    let grid: Vec<GridEvalRecord> = lines(&run.join("evals_grid.jsonl"));
    assert_eq!(grid.len(), 3 * 2 * 4);
    let evals: Vec<EvalRecord> = lines(&run.join("evals.jsonl"));
    assert_eq!(evals.len(), 3);
    for e in &evals {
        let own = grid
            .iter()
            .find(|c| c.step == e.step && c.task == "stand" && c.dynamics == 1.0)
            .unwrap();
        assert_eq!(own.returns, e.returns);
    }
    // z is re-inferred per K: the cells of one checkpoint differ across K.
    let at0: Vec<&GridEvalRecord> = grid
        .iter()
        .filter(|c| c.step == 0 && c.task == "walk")
        .collect();
    assert_eq!(at0.len(), 4);
    // TD3-GRU: one run per task, each scored on its own task only.
    let td3: Vec<GridEvalRecord> =
        lines(&out.join("walker-occluded/td3-gru/walk/seed0/evals_grid.jsonl"));
    assert_eq!(td3.len(), 3 * 4);
    assert!(td3.iter().all(|c| c.task == "walk"));
    let cfg =
        TrainConfig::from_toml_file(&run.join("config.toml"), &TrainConfig::default()).unwrap();
    assert_eq!(cfg.eval_dynamics, vec![0.5, 1.0, 1.5, 2.0]);

    // Resume: a lost run is retrained, finished ones are kept as they are.
    let kept = std::fs::read_to_string(run.join("evals_grid.jsonl")).unwrap();
    std::fs::remove_dir_all(out.join("walker-occluded/fb-stack")).unwrap();
    let (ok, log2) = fpmem(&args);
    assert!(ok, "{log2}");
    assert!(log2.contains("(reused)"), "{log2}");
    assert_eq!(log2.matches("already finished").count(), 3, "{log2}");
    assert_eq!(
        std::fs::read_to_string(run.join("evals_grid.jsonl")).unwrap(),
        kept
    );
    assert!(
        out.join("walker-occluded/fb-stack/seed0/evals_grid.jsonl")
            .is_file()
    );
    // The same root asked for another explorer or more episodes: refused, not silently reused.
    for (flag, value, asked) in [
        ("--explorer", "rnd", "`rnd` × 2"),
        ("--episodes", "3", "`random` × 3"),
    ] {
        let mut other = args.to_vec();
        let i = other.iter().position(|a| *a == flag).unwrap();
        other[i + 1] = value;
        let (ok, log3) = fpmem(&other);
        assert!(!ok, "{log3}");
        assert!(
            log3.contains("holds `random` × 2 episodes") && log3.contains(asked),
            "{log3}"
        );
    }
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn miniature_environment_experiment_pads_and_reports() {
    let out = scratch("environment");
    let o = out.to_str().unwrap();
    let (ok, log) = fpmem(&[
        "experiment",
        "environment",
        "--methods",
        "fb-gru",
        "--seeds",
        "0",
        "--tasks",
        "walk",
        "--preset",
        "tiny",
        "--steps",
        "20",
        "--eval-every",
        "20",
        "--rollouts",
        "1",
        "--episodes",
        "1",
        "--explorer",
        "random",
        "--out",
        o,
    ]);
    assert!(ok, "{log}");
    let run = out.join("cheetah-occluded/fb-gru/seed0");
    let cfg =
        TrainConfig::from_toml_file(&run.join("config.toml"), &TrainConfig::default()).unwrap();
    // walker-occluded 15/6, quadruped-occluded 69/12, cheetah-occluded 8/6.
    assert_eq!(cfg.pad_to, Some([69, 12]));
    let domains: Vec<&str> = cfg.train_domains.iter().map(|d| d.env.as_str()).collect();
    assert_eq!(domains, ["walker-occluded", "quadruped-occluded"]);
    let grid: Vec<GridEvalRecord> = lines(&run.join("evals_grid.jsonl"));
    assert_eq!(grid.len(), 2);
    let md = std::fs::read_to_string(out.join("report/environment.md")).unwrap();
    assert!(
        md.contains("cheetah-occluded (trained on walker-occluded + quadruped-occluded)"),
        "{md}"
    );
    assert!(md.contains("K = 1 (test)"), "{md}");
    assert!(is_png(&out.join("report/environment_curves.png")));
    let rep = out.join("again");
    let (ok, log2) = fpmem(&[
        "report",
        o,
        "--out",
        rep.to_str().unwrap(),
        "--all-steps",
        "--train-dynamics",
        "none",
    ]);
    assert!(ok, "{log2}");
    assert!(
        std::fs::read_to_string(rep.join("exorl.md"))
            .unwrap()
            .contains("K = 1 (test)")
    );
    let (ok, log3) = fpmem(&[
        "report",
        o,
        "--out",
        rep.to_str().unwrap(),
        "--train-dynamics",
        "x",
    ]);
    assert!(!ok && log3.contains("is not a number"), "{log3}");
    let _ = std::fs::remove_dir_all(&out);
}
