//! Loading training run directories (as written by [`crate::train::run`]) into typed records.
//!
//! A run directory is any directory holding a `config.toml`. Its `evals.jsonl` (one
//! [`EvalRecord`] per line) may be missing or empty — a run that died or has not reached its
//! first evaluation — and then the run has no checkpoints, which the MMER protocol scores as 0.
//! A line that does not parse is an error naming the file and the line.

use crate::memory::MemoryKind;
use crate::train::{AgentKind, EvalRecord, GridEvalRecord, TrainConfig};
use crate::{Error, Result};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// One training run: its directory, configuration and evaluations.
#[derive(Debug, Clone, PartialEq)]
pub struct Run {
    /// The run directory.
    pub dir: PathBuf,
    /// The configuration the run was trained with (`config.toml`).
    pub config: TrainConfig,
    /// Every evaluation in file order (`evals.jsonl`); empty when the file is missing or empty.
    pub evals: Vec<EvalRecord>,
    /// Whether `evals.jsonl` existed.
    pub has_evals_file: bool,
    /// The evaluation grid's cells (`evals_grid.jsonl`, tasks × K per checkpoint); empty when
    /// the run has no grid.
    pub grid: Vec<GridEvalRecord>,
}

impl Run {
    /// Loads one run directory.
    ///
    /// # Errors
    /// [`Error::BadRun`] when `config.toml` is missing or invalid, or a line of `evals.jsonl`
    /// is not an evaluation record; [`Error::Io`] when a file exists but cannot be read.
    pub fn load(dir: &Path) -> Result<Run> {
        let cfg_path = dir.join(CONFIG_FILE);
        if !cfg_path.is_file() {
            return Err(Error::BadRun {
                path: dir.to_path_buf(),
                reason: format!("no {CONFIG_FILE}; is this a training run directory?"),
            });
        }
        let text = std::fs::read_to_string(&cfg_path).map_err(|e| Error::io(&cfg_path, e))?;
        let config = TrainConfig::from_toml_str(&text, &TrainConfig::default()).map_err(|e| {
            Error::BadRun {
                path: cfg_path.clone(),
                reason: e.to_string(),
            }
        })?;
        let evals_path = dir.join(EVALS_FILE);
        let has_evals_file = evals_path.is_file();
        let evals = if has_evals_file {
            read_evals(&evals_path)?
        } else {
            Vec::new()
        };
        let grid_path = dir.join(GRID_FILE);
        let grid = if grid_path.is_file() {
            read_jsonl(
                &grid_path,
                "an evaluation-grid record",
                |r: &GridEvalRecord| r.iqm.is_finite(),
            )?
        } else {
            Vec::new()
        };
        Ok(Run {
            dir: dir.to_path_buf(),
            config,
            evals,
            has_evals_file,
            grid,
        })
    }

    /// The method key, as [`TrainConfig::method_name`]: `fb-gru`, `fb-stack`, `td3-gru`, …
    pub fn method(&self) -> String {
        self.config.method_name()
    }

    /// The environment row this run belongs to: the environment name, with the dynamics scale
    /// appended as ` (K = …)` when it is not 1.
    pub fn env_label(&self) -> String {
        env_label(&self.config.env, self.config.dynamics)
    }

    /// The run's seed.
    pub fn seed(&self) -> u64 {
        self.config.seed
    }

    /// `(learning step, checkpoint IQM)` of every evaluation, in file order.
    pub fn checkpoint_iqms(&self) -> Vec<(u64, f64)> {
        self.evals.iter().map(|e| (e.step, e.iqm)).collect()
    }
}

/// The file that marks a run directory.
pub const CONFIG_FILE: &str = "config.toml";
/// The evaluations file of a run directory.
pub const EVALS_FILE: &str = "evals.jsonl";
/// The evaluation grid of a run directory.
pub const GRID_FILE: &str = "evals_grid.jsonl";

fn env_label(env: &str, dynamics: f64) -> String {
    if dynamics == 1.0 {
        env.to_string()
    } else {
        format!("{env} (K = {dynamics})")
    }
}

/// Reads an `evals.jsonl` file: one [`EvalRecord`] per non-blank line.
///
/// # Errors
/// [`Error::BadRun`] naming the file and the 1-based line number of the first bad line.
pub fn read_evals(path: &Path) -> Result<Vec<EvalRecord>> {
    read_jsonl(path, "an evaluation record", |r: &EvalRecord| {
        r.iqm.is_finite()
    })
}

/// Reads a JSONL file of records `T`, each of which must pass `finite` (its IQM is finite).
fn read_jsonl<T: serde::de::DeserializeOwned>(
    path: &Path,
    what: &str,
    finite: impl Fn(&T) -> bool,
) -> Result<Vec<T>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let rec: T = serde_json::from_str(line).map_err(|e| Error::BadRun {
            path: path.to_path_buf(),
            reason: format!("line {}: not {what}: {e}", i + 1),
        })?;
        if !finite(&rec) {
            return Err(Error::BadRun {
                path: path.to_path_buf(),
                reason: format!("line {}: non-finite iqm", i + 1),
            });
        }
        out.push(rec);
    }
    Ok(out)
}

/// The run directories at or below `root`: `root` itself when it holds a `config.toml`,
/// otherwise every directory below it that does (not descending into run directories, and
/// skipping hidden directories and symbolic links). Sorted by path.
///
/// # Errors
/// [`Error::Io`] when `root` or a directory below it cannot be read.
pub fn find_run_dirs(root: &Path) -> Result<Vec<PathBuf>> {
    let meta = std::fs::metadata(root).map_err(|e| Error::io(root, e))?;
    if !meta.is_dir() {
        return Err(Error::BadRun {
            path: root.to_path_buf(),
            reason: "not a directory".into(),
        });
    }
    let mut found = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        if dir.join(CONFIG_FILE).is_file() {
            found.push(dir);
            continue;
        }
        let entries = std::fs::read_dir(&dir).map_err(|e| Error::io(&dir, e))?;
        for entry in entries {
            let entry = entry.map_err(|e| Error::io(&dir, e))?;
            let ft = entry.file_type().map_err(|e| Error::io(entry.path(), e))?;
            let hidden = entry.file_name().to_string_lossy().starts_with('.');
            if ft.is_dir() && !hidden {
                stack.push(entry.path());
            }
        }
    }
    found.sort();
    Ok(found)
}

/// Loads every run at or below each of `dirs` (see [`find_run_dirs`]). A directory reached
/// twice (e.g. a parent and one of its runs both given) is loaded once. Runs come back sorted
/// by method, environment, seed and path.
///
/// # Errors
/// [`Error::BadRun`] when a given directory holds no run at all, or a run's files are
/// corrupt; [`Error::Io`] when a path cannot be read.
pub fn load_runs(dirs: &[PathBuf]) -> Result<Vec<Run>> {
    let mut seen = BTreeSet::new();
    let mut runs = Vec::new();
    for root in dirs {
        let found = find_run_dirs(root)?;
        if found.is_empty() {
            return Err(Error::BadRun {
                path: root.clone(),
                reason: format!("no run directories (directories with a {CONFIG_FILE}) below it"),
            });
        }
        for dir in found {
            let key = std::fs::canonicalize(&dir).unwrap_or_else(|_| dir.clone());
            if seen.insert(key) {
                runs.push(Run::load(&dir)?);
            }
        }
    }
    runs.sort_by(|a, b| {
        (
            method_rank(&a.config),
            a.method(),
            env_rank(&a.config.env),
            a.env_label(),
        )
            .cmp(&(
                method_rank(&b.config),
                b.method(),
                env_rank(&b.config.env),
                b.env_label(),
            ))
            .then(a.seed().cmp(&b.seed()))
            .then(a.dir.cmp(&b.dir))
    });
    Ok(runs)
}

/// The paper's column order (Table 4: baselines first, then FB with each memory model); other
/// methods follow alphabetically.
pub const METHOD_ORDER: [&str; 6] = [
    "fb-stack",
    "hilp-stack",
    "td3-gru",
    "fb-gru",
    "fb-s4d",
    "fb-transformer",
];

/// The paper's row order (Table 4); other environments follow alphabetically.
pub const ENV_ORDER: [&str; 5] = [
    "StatelessCartPoleHard",
    "NoisyStatelessCartPoleHard",
    "StatelessPendulumHard",
    "NoisyStatelessPendulumHard",
    "RepeatPreviousHard",
];

pub(crate) fn method_rank(cfg: &TrainConfig) -> usize {
    let name = cfg.method_name();
    METHOD_ORDER
        .iter()
        .position(|m| *m == name)
        .unwrap_or(METHOD_ORDER.len())
}

pub(crate) fn env_rank(env: &str) -> usize {
    ENV_ORDER
        .iter()
        .position(|e| *e == env)
        .unwrap_or(ENV_ORDER.len())
}

/// The paper's spelling of a method: `FB-GRU`, `FB-stack`, `HILP-stack`, `TD3-GRU`,
/// `FB-S4D`, `FB-Transformer`, `FB-none`.
pub fn method_display(agent: AgentKind, memory: MemoryKind) -> String {
    let a = match agent {
        AgentKind::Fb => "FB",
        AgentKind::Hilp => "HILP",
        AgentKind::Td3 => "TD3",
    };
    let m = match memory {
        MemoryKind::Gru => "GRU",
        MemoryKind::S4d => "S4D",
        MemoryKind::Transformer => "Transformer",
        MemoryKind::Stack => "stack",
        MemoryKind::None => "none",
    };
    format!("{a}-{m}")
}
