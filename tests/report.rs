//! Tests of `fpmem::report` on synthetic run directories: 2 methods × 2 environments × 3 seeds
//! with known checkpoint IQMs.

use fpmem::Error;
use fpmem::memory::MemoryKind;
use fpmem::report::{
    CurveOptions, TextMode, load_runs, mmer_table, plot_curves_with, write_report,
};
use fpmem::train::{AgentKind, EvalRecord, TrainConfig};
use std::fs;
use std::path::{Path, PathBuf};

/// A fresh, empty scratch directory for one test.
fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("fpmem-report-tests")
        .join(name);
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).unwrap();
    dir
}

/// Writes a run directory with `evals` = `(step, iqm)`; `None` writes no `evals.jsonl`.
fn write_run(
    dir: &Path,
    agent: AgentKind,
    memory: MemoryKind,
    env: &str,
    seed: u64,
    evals: Option<&[(u64, f64)]>,
) {
    fs::create_dir_all(dir).unwrap();
    let cfg = TrainConfig {
        agent,
        memory,
        env: env.into(),
        seed,
        ..TrainConfig::default()
    };
    fs::write(dir.join("config.toml"), toml::to_string(&cfg).unwrap()).unwrap();
    if let Some(evals) = evals {
        let mut text = String::new();
        for &(step, iqm) in evals {
            let rec = EvalRecord {
                step,
                returns: vec![iqm; 4],
                iqm,
                mean: iqm,
            };
            text.push_str(&serde_json::to_string(&rec).unwrap());
            text.push('\n');
        }
        fs::write(dir.join("evals.jsonl"), text).unwrap();
    }
    fs::write(dir.join("metrics.jsonl"), "{\"step\":1,\"fb/loss\":1.0}\n").unwrap();
}

const CART: &str = "StatelessCartPoleHard";
const PEND: &str = "StatelessPendulumHard";

/// FB-GRU and FB-stack on two environments, three seeds each. Every seed also has a
/// checkpoint at 520k with a huge score that `max_step = 500k` must ignore.
///
/// Per-seed best IQM within 500k:
/// - FB-GRU / CartPole:   0.5, 0.7, 0.9   → mean 0.7, std √(0.08/3)
/// - FB-stack / CartPole: 0.1, 0.2, 0.3   → mean 0.2, std √(0.02/3)
/// - FB-GRU / Pendulum:   0.4, 0.4, 0.4   → mean 0.4, std 0
/// - FB-stack / Pendulum: 0.6, 0.8, 0 (seed 2 has no evals.jsonl → 0) → mean 1.4/3
fn fixture(root: &Path) {
    /// Per seed: the IQMs at steps 0, 250k, 500k, or `None` for no `evals.jsonl`.
    type Seeds = [Option<[f64; 3]>; 3];
    let table: [(MemoryKind, &str, Seeds); 4] = [
        (
            MemoryKind::Gru,
            CART,
            [
                Some([0.1, 0.5, 0.2]),
                Some([0.7, 0.3, 0.6]),
                Some([0.0, 0.8, 0.9]),
            ],
        ),
        (
            MemoryKind::Stack,
            CART,
            [
                Some([0.1, 0.0, 0.05]),
                Some([0.0, 0.2, 0.1]),
                Some([0.3, 0.3, 0.1]),
            ],
        ),
        (
            MemoryKind::Gru,
            PEND,
            [
                Some([0.4, 0.1, 0.2]),
                Some([0.3, 0.4, 0.1]),
                Some([0.2, 0.2, 0.4]),
            ],
        ),
        (
            MemoryKind::Stack,
            PEND,
            [Some([0.6, 0.5, 0.1]), Some([0.2, 0.8, 0.7]), None],
        ),
    ];
    for (memory, env, seeds) in table {
        for (seed, iqms) in seeds.iter().enumerate() {
            let dir = root
                .join(format!("fb-{}", memory.name()))
                .join(env)
                .join(format!("seed{seed}"));
            let evals =
                iqms.map(|v| vec![(0, v[0]), (250_000, v[1]), (500_000, v[2]), (520_000, 99.0)]);
            write_run(
                &dir,
                AgentKind::Fb,
                memory,
                env,
                seed as u64,
                evals.as_deref(),
            );
        }
    }
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-12
}

#[test]
fn mmer_table_matches_hand_computed_values() {
    let root = scratch("mmer");
    fixture(&root);
    let runs = load_runs(std::slice::from_ref(&root)).unwrap();
    assert_eq!(runs.len(), 12);
    let t = mmer_table(&runs, Some(500_000)).unwrap();
    // The paper's column and row order, only those present.
    let cols: Vec<&str> = t.methods.iter().map(|m| m.display.as_str()).collect();
    assert_eq!(cols, ["FB-stack", "FB-GRU"]);
    let rows: Vec<&str> = t.rows.iter().map(|r| r.env.as_str()).collect();
    assert_eq!(rows, [CART, PEND]);

    let c = t.cell(CART, "fb-gru").unwrap();
    assert!(close(c.mmer.mean, 0.7), "{:?}", c.mmer);
    assert!(close(c.mmer.std, (0.08f64 / 3.0).sqrt()), "{:?}", c.mmer);
    assert_eq!(c.mmer.n, 3);
    assert!(c.best);
    let c = t.cell(CART, "fb-stack").unwrap();
    assert!(close(c.mmer.mean, 0.2) && close(c.mmer.std, (0.02f64 / 3.0).sqrt()));
    assert!(!c.best);
    let c = t.cell(PEND, "fb-gru").unwrap();
    assert!(close(c.mmer.mean, 0.4) && close(c.mmer.std, 0.0));
    assert!(!c.best);
    // Seed 2 has no evaluations: it scores 0 and still counts as a seed.
    let c = t.cell(PEND, "fb-stack").unwrap();
    let m = 1.4 / 3.0;
    let var = ((0.6f64 - m).powi(2) + (0.8 - m).powi(2) + m * m) / 3.0;
    assert!(
        close(c.mmer.mean, m) && close(c.mmer.std, var.sqrt()),
        "{:?}",
        c.mmer
    );
    assert_eq!(c.mmer.n, 3);
    assert_eq!(c.seeds[2].best_iqm, 0.0);
    assert_eq!(c.seeds[2].checkpoints, 0);
    assert!(c.best);
    assert!(
        t.notes
            .iter()
            .any(|n| n.contains("seed2") && n.contains("scores 0"))
    );
}

#[test]
fn max_step_truncates_checkpoints() {
    let root = scratch("truncate");
    fixture(&root);
    let runs = load_runs(&[root]).unwrap();
    // All steps: the 520k checkpoint (99) wins for every seed that has evaluations.
    let all = mmer_table(&runs, None).unwrap();
    assert!(close(all.cell(CART, "fb-gru").unwrap().mmer.mean, 99.0));
    assert!(close(
        all.cell(PEND, "fb-stack").unwrap().mmer.mean,
        2.0 * 99.0 / 3.0
    ));
    // max_step = 250k: only steps 0 and 250k count.
    let t = mmer_table(&runs, Some(250_000)).unwrap();
    // FB-GRU / CartPole: max(0.1, 0.5), max(0.7, 0.3), max(0.0, 0.8) → 0.5, 0.7, 0.8.
    assert!(close(t.cell(CART, "fb-gru").unwrap().mmer.mean, 2.0 / 3.0));
    // Before the first checkpoint nothing counts: every seed scores 0.
    let none = mmer_table(&runs, Some(0)).unwrap();
    assert!(close(
        none.cell(CART, "fb-gru").unwrap().mmer.mean,
        (0.1 + 0.7) / 3.0
    ));
}

#[test]
fn markdown_and_csv_hold_the_cells_with_bold_best() {
    let root = scratch("markdown");
    fixture(&root);
    let runs = load_runs(&[root]).unwrap();
    let t = mmer_table(&runs, Some(500_000)).unwrap();
    let md = t.to_markdown();
    assert!(md.contains("| Environment | FB-stack | FB-GRU |"), "{md}");
    let sd_gru = (0.08f64 / 3.0).sqrt();
    let sd_stack = (0.02f64 / 3.0).sqrt();
    let cart_row =
        format!("| {CART} | 0.200 ± {sd_stack:.3} (n=3) | **0.700 ± {sd_gru:.3}** (n=3) |");
    assert!(md.contains(&cart_row), "missing `{cart_row}` in\n{md}");
    let m = 1.4 / 3.0;
    let sd = (((0.6f64 - m).powi(2) + (0.8 - m).powi(2) + m * m) / 3.0).sqrt();
    let pend_row = format!("| {PEND} | **{m:.3} ± {sd:.3}** (n=3) | 0.400 ± 0.000 (n=3) |");
    assert!(md.contains(&pend_row), "missing `{pend_row}` in\n{md}");
    assert_eq!(md.matches("**").count(), 4, "one bold cell per row:\n{md}");

    let csv = t.to_csv();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(
        lines[0],
        "environment,method,method_key,mmer_mean,mmer_std,seeds,best,per_seed"
    );
    assert_eq!(lines.len(), 5);
    assert!(
        lines
            .iter()
            .any(|l| l.starts_with(&format!("{CART},FB-GRU,fb-gru,"))
                && l.contains(",3,true,0:0.5;1:0.7;2:0.9")),
        "{csv}"
    );
}

#[test]
fn a_missing_method_leaves_a_dash() {
    let root = scratch("dash");
    write_run(
        &root.join("a"),
        AgentKind::Fb,
        MemoryKind::Gru,
        CART,
        0,
        Some(&[(0, 0.5)]),
    );
    write_run(
        &root.join("b"),
        AgentKind::Td3,
        MemoryKind::Gru,
        PEND,
        0,
        Some(&[(0, 0.25)]),
    );
    // Giving a run twice (itself and its parent) loads it once.
    let runs = load_runs(&[root.clone(), root.join("a")]).unwrap();
    assert_eq!(runs.len(), 2);
    let md = mmer_table(&runs, Some(500_000)).unwrap().to_markdown();
    assert!(md.contains("| Environment | TD3-GRU | FB-GRU |"), "{md}");
    assert!(
        md.contains(&format!("| {CART} | – | **0.500 ± 0.000** (n=1) |")),
        "{md}"
    );
    assert!(
        md.contains(&format!("| {PEND} | **0.250 ± 0.000** (n=1) | – |")),
        "{md}"
    );
}

fn png_size(path: &Path) -> (u32, u32) {
    let bytes = fs::read(path).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "not a PNG");
    assert_eq!(&bytes[12..16], b"IHDR");
    let be = |i: usize| u32::from_be_bytes(bytes[i..i + 4].try_into().unwrap());
    (be(16), be(20))
}

#[test]
fn write_report_writes_table_csv_and_png() {
    let root = scratch("files");
    fixture(&root);
    let runs = load_runs(&[root.join("fb-gru"), root.join("fb-stack")]).unwrap();
    let out = root.join("report");
    let files = write_report(&runs, &out, Some(500_000)).unwrap();
    let md = fs::read_to_string(out.join("table.md")).unwrap();
    assert_eq!(md, files.table.to_markdown());
    let csv = fs::read_to_string(out.join("table.csv")).unwrap();
    assert_eq!(csv, files.table.to_csv());
    // Two environments side by side: 2 × 640 by 40 + 420 pixels.
    let opts = CurveOptions::default();
    assert_eq!(opts.image_size(2), (1280, 460));
    assert_eq!(png_size(&out.join("curves.png")), (1280, 460));
    assert_eq!((files.curves.width, files.curves.height), (1280, 460));
    assert_eq!(files.curves.panels, 2);
    // No temporary files are left behind.
    let left: Vec<_> = fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(".tmp"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
    eprintln!("curves font: {:?}", files.curves.font);
}

#[test]
fn curves_draw_without_text_and_in_a_grid() {
    let root = scratch("notext");
    for (i, env) in [
        CART,
        "NoisyStatelessCartPoleHard",
        PEND,
        "NoisyStatelessPendulumHard",
    ]
    .iter()
    .enumerate()
    {
        write_run(
            &root.join(format!("r{i}")),
            AgentKind::Hilp,
            MemoryKind::Stack,
            env,
            0,
            Some(&[(0, 0.1), (20_000, 0.3)]),
        );
    }
    let runs = load_runs(std::slice::from_ref(&root)).unwrap();
    let opts = CurveOptions {
        panel_width: 300,
        panel_height: 200,
        text: TextMode::Off,
        ..CurveOptions::default()
    };
    let png = root.join("c.png");
    let info = plot_curves_with(&runs, &png, &opts).unwrap();
    assert_eq!(info.font, None);
    // 4 panels, 3 per row → 2 rows.
    assert_eq!(png_size(&png), (900, 40 + 2 * 200));
}

#[test]
fn corrupt_or_missing_files_give_clear_errors() {
    let root = scratch("corrupt");
    write_run(
        &root.join("bad"),
        AgentKind::Fb,
        MemoryKind::Gru,
        CART,
        0,
        Some(&[(0, 0.5)]),
    );
    let evals = root.join("bad").join("evals.jsonl");
    let mut text = fs::read_to_string(&evals).unwrap();
    text.push_str("{\"step\": 20000, \"iqm\": \n");
    fs::write(&evals, text).unwrap();
    let err = load_runs(std::slice::from_ref(&root)).unwrap_err();
    assert!(matches!(err, Error::BadRun { .. }), "{err:?}");
    let msg = err.to_string();
    assert!(
        msg.contains("evals.jsonl") && msg.contains("line 2"),
        "{msg}"
    );

    let cfg = root.join("cfg");
    fs::create_dir_all(&cfg).unwrap();
    fs::write(cfg.join("config.toml"), "agent = \"nope\"\n").unwrap();
    let msg = load_runs(&[cfg]).unwrap_err().to_string();
    assert!(msg.contains("config.toml"), "{msg}");

    let empty = root.join("empty");
    fs::create_dir_all(&empty).unwrap();
    let msg = load_runs(&[empty]).unwrap_err().to_string();
    assert!(msg.contains("no run directories"), "{msg}");

    let err = load_runs(&[root.join("does-not-exist")]).unwrap_err();
    assert!(matches!(err, Error::Io { .. }), "{err:?}");
}
