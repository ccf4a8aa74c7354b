//! A dataset: the episodes of a directory of ExORL episode files, and its summary.

use super::episode::Episode;
use super::npz::{self, episode_file_name, parse_episode_file_name, utc_stamp};
use crate::envs::{ActionSpace, ContextualEnv, EnvSpec, Transition};
use crate::{Error, Result};
use serde::Serialize;
use std::fmt;
use std::fs;
use std::path::{Path, PathBuf};
use std::time::SystemTime;

/// A set of episodes with the same observation, action and state widths (lengths may differ).
///
/// Load one from disk with [`Dataset::load`], or build one in memory with
/// [`Dataset::from_episodes`]. Episodes keep the order of their files (sorted by ExORL episode
/// index, see [`Dataset::load`]).
#[derive(Debug, Clone)]
pub struct Dataset {
    root: Option<PathBuf>,
    episodes: Vec<Episode>,
    files: Vec<PathBuf>,
    obs_dim: usize,
    action_dim: usize,
    state_dim: usize,
    transitions: usize,
}

fn bad_dataset(path: &Path, reason: impl Into<String>) -> Error {
    Error::BadDataset {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// Appends every `*.npz` file under `dir` (recursively) to `out`.
fn collect_npz(dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
    let entries = fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    for entry in entries {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        let path = entry.path();
        let meta = fs::metadata(&path).map_err(|e| Error::io(&path, e))?;
        if meta.is_dir() {
            collect_npz(&path, out)?;
        } else if meta.is_file()
            && path
                .extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("npz"))
        {
            out.push(path);
        }
    }
    Ok(())
}

/// Reads the files in parallel (a few threads), keeping their order; the first failing file in
/// that order gives the error.
fn read_all(files: &[PathBuf]) -> Result<Vec<Episode>> {
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .clamp(1, 8)
        .min(files.len().max(1));
    if threads <= 1 {
        return files.iter().map(|f| npz::read_episode(f)).collect();
    }
    let mut slots: Vec<Option<Result<Episode>>> = (0..files.len()).map(|_| None).collect();
    std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|k| {
                s.spawn(move || {
                    (k..files.len())
                        .step_by(threads)
                        .map(|i| (i, npz::read_episode(&files[i])))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        for h in handles {
            for (i, r) in h.join().expect("dataset reader thread panicked") {
                slots[i] = Some(r);
            }
        }
    });
    slots
        .into_iter()
        .map(|r| r.expect("every file is read"))
        .collect()
}

impl Dataset {
    /// Loads every `*.npz` episode file under `path`: the ExORL `buffer/` directory itself or any
    /// ancestor (e.g. `datasets/`, `datasets/walker/`, `datasets/walker/rnd/`), searched
    /// recursively; other files (e.g. `video/*.mp4`) are ignored. `path` may also be one file.
    ///
    /// Files are ordered by the ExORL episode index, the `<idx>` of `<stamp>_<idx>_<len>.npz`,
    /// then by path; files whose name does not have that form come last, by path. The `<len>`
    /// field is not checked against the contents.
    ///
    /// Errors: [`Error::Io`] if `path` does not exist or cannot be listed;
    /// [`Error::BadDataset`] if it holds no `.npz` file; [`Error::BadDatasetFile`], naming the
    /// file, for an unreadable episode (see [`Episode::read_npz`]) or for an episode whose
    /// observation, action or state width differs from the first file's.
    pub fn load(path: impl AsRef<Path>) -> Result<Dataset> {
        Self::load_first(path, usize::MAX)
    }

    /// [`Dataset::load`], keeping only the first `max_episodes` files in that order (the others
    /// are not read).
    pub fn load_first(path: impl AsRef<Path>, max_episodes: usize) -> Result<Dataset> {
        let root = path.as_ref();
        let meta = fs::metadata(root).map_err(|e| Error::io(root, e))?;
        let mut files = Vec::new();
        if meta.is_dir() {
            collect_npz(root, &mut files)?;
        } else {
            files.push(root.to_path_buf());
        }
        if files.is_empty() {
            return Err(bad_dataset(
                root,
                "no episode files (*.npz) found in this directory or below it; expected the \
                 ExORL layout <env>/<collector>/buffer/<stamp>_<idx>_<len>.npz",
            ));
        }
        files.sort_by_cached_key(|f| {
            let idx = parse_episode_file_name(f).map_or(u64::MAX, |(i, _)| i);
            (idx, f.clone())
        });
        files.truncate(max_episodes);
        if files.is_empty() {
            return Err(bad_dataset(root, "max_episodes = 0: no episode to load"));
        }
        let episodes = read_all(&files)?;
        let first = &episodes[0];
        for (ep, file) in episodes.iter().zip(&files).skip(1) {
            for (what, want, got) in [
                ("observation", first.obs_dim(), ep.obs_dim()),
                ("action", first.action_dim(), ep.action_dim()),
                ("physics (state)", first.state_dim(), ep.state_dim()),
            ] {
                if want != got {
                    return Err(Error::BadDatasetFile {
                        path: file.clone(),
                        reason: format!(
                            "inconsistent widths: {what} width {got}, but the first episode \
                             file {} has width {want}; all episodes of a dataset must agree",
                            files[0].display()
                        ),
                    });
                }
            }
        }
        let mut ds = Self::from_episodes(episodes)?;
        ds.root = Some(root.to_path_buf());
        ds.files = files;
        Ok(ds)
    }

    /// An in-memory dataset. Errors ([`Error::BadDataset`]) if `episodes` is empty or their
    /// widths differ.
    pub fn from_episodes(episodes: Vec<Episode>) -> Result<Dataset> {
        let here = Path::new("<in-memory dataset>");
        let Some(first) = episodes.first() else {
            return Err(bad_dataset(here, "no episodes"));
        };
        let (obs_dim, action_dim, state_dim) =
            (first.obs_dim(), first.action_dim(), first.state_dim());
        for (i, ep) in episodes.iter().enumerate() {
            if (ep.obs_dim(), ep.action_dim(), ep.state_dim()) != (obs_dim, action_dim, state_dim) {
                return Err(bad_dataset(
                    here,
                    format!(
                        "inconsistent widths: episode {i} has (observation, action, state) \
                         widths ({}, {}, {}) but episode 0 has ({obs_dim}, {action_dim}, \
                         {state_dim})",
                        ep.obs_dim(),
                        ep.action_dim(),
                        ep.state_dim()
                    ),
                ));
            }
        }
        let transitions = episodes.iter().map(Episode::transitions).sum();
        Ok(Dataset {
            root: None,
            episodes,
            files: Vec::new(),
            obs_dim,
            action_dim,
            state_dim,
            transitions,
        })
    }

    /// Keeps only the observation columns `cols` of every episode (e.g. the occluded view of a
    /// full-observation ExORL dataset). Errors on an empty list or a column out of range.
    pub fn select_observation_columns(&mut self, cols: &[usize]) -> Result<()> {
        let here = self
            .root
            .clone()
            .unwrap_or_else(|| PathBuf::from("<in-memory dataset>"));
        if cols.is_empty() {
            return Err(bad_dataset(&here, "no observation columns selected"));
        }
        if let Some(&c) = cols.iter().find(|&&c| c >= self.obs_dim) {
            return Err(bad_dataset(
                &here,
                format!(
                    "observation column {c} out of range (width {})",
                    self.obs_dim
                ),
            ));
        }
        for ep in &mut self.episodes {
            ep.select_observation_columns(cols);
        }
        self.obs_dim = cols.len();
        Ok(())
    }

    /// Zero-pads every episode's observations and actions on the right to `obs` and `action`
    /// columns, and its states to `state` columns (`None`: states unchanged) — the shared input
    /// of the environment-generalisation experiment ([`crate::envs::padded`]). Errors
    /// ([`Error::BadDataset`]) when a width is smaller than the dataset's.
    pub fn pad_to(&mut self, obs: usize, action: usize, state: Option<usize>) -> Result<()> {
        let state = state.unwrap_or(self.state_dim);
        if obs < self.obs_dim || action < self.action_dim || state < self.state_dim {
            let here = self
                .root
                .clone()
                .unwrap_or_else(|| PathBuf::from("<in-memory dataset>"));
            return Err(bad_dataset(
                &here,
                format!(
                    "cannot pad widths (observation {}, action {}, state {}) down to ({obs},                      {action}, {state})",
                    self.obs_dim, self.action_dim, self.state_dim
                ),
            ));
        }
        for ep in &mut self.episodes {
            ep.pad_columns(obs, action, state);
        }
        self.obs_dim = obs;
        self.action_dim = action;
        self.state_dim = state;
        Ok(())
    }

    /// The union of several datasets (episodes in the given order). Errors as
    /// [`Dataset::from_episodes`] when their widths differ (pad them first with
    /// [`Dataset::pad_to`]) or there are none.
    pub fn concat(parts: Vec<Dataset>) -> Result<Dataset> {
        let mut files = Vec::new();
        let mut episodes = Vec::new();
        for d in parts {
            files.extend(d.files);
            episodes.extend(d.episodes);
        }
        let mut ds = Self::from_episodes(episodes)?;
        ds.files = files;
        Ok(ds)
    }

    /// Makes the dataset fit `env`: where the environment observes a column subset of the
    /// stored observation ([`ContextualEnv::observation_columns`], e.g. `walker-occluded` on a
    /// full-state ExORL walker dataset) the columns are selected; then
    /// [`check_compatible`](Self::check_compatible).
    pub fn fit_to_env(&mut self, env: &dyn ContextualEnv) -> Result<()> {
        if let Some((full, cols)) = env.observation_columns()
            && self.obs_dim == full
            && full != cols.len()
        {
            self.select_observation_columns(&cols)?;
        }
        self.check_compatible(env.spec())
    }

    /// Replaces every stored reward by task `task`'s reward, recomputed from the stored states
    /// (`reward[t]` = the reward of the transition `state[t-1] --action[t]--> state[t]`;
    /// `reward[0]` stays 0). This is how ExORL data are relabelled for any task.
    ///
    /// Errors: an unknown task, a dataset that does not fit the environment, a stored action
    /// the environment rejects.
    pub fn relabel(&mut self, env: &dyn ContextualEnv, task: &str) -> Result<()> {
        self.check_compatible(env.spec())?;
        if !env.spec().tasks.iter().any(|t| t == task) {
            return Err(crate::envs::unknown_task(env.spec(), task));
        }
        let space = env.spec().action_space.clone();
        for (e, ep) in self.episodes.iter_mut().enumerate() {
            let mut rewards = Vec::with_capacity(ep.rows());
            rewards.push(0.0f32);
            for t in 1..ep.rows() {
                let action = space.action_from_row(ep.action(t)).ok_or_else(|| {
                    Error::BadInput(format!("episode {e}, row {t}: stored action does not fit"))
                })?;
                let r = env.task_reward(
                    task,
                    &Transition {
                        state: ep.state(t - 1),
                        action: &action,
                        next_state: ep.state(t),
                    },
                )?;
                rewards.push(r as f32);
            }
            ep.set_rewards(rewards);
        }
        Ok(())
    }

    /// The directory (or file) it was loaded from; `None` for an in-memory dataset.
    pub fn root(&self) -> Option<&Path> {
        self.root.as_deref()
    }

    /// The file of each episode, in episode order; empty for an in-memory dataset.
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }

    /// The episodes.
    pub fn episodes(&self) -> &[Episode] {
        &self.episodes
    }

    /// Gives the episodes back.
    pub fn into_episodes(self) -> Vec<Episode> {
        self.episodes
    }

    /// Number of episodes (≥ 1).
    pub fn num_episodes(&self) -> usize {
        self.episodes.len()
    }

    /// Total number of transitions, `Σ T_e`.
    pub fn num_transitions(&self) -> usize {
        self.transitions
    }

    /// Observation width `n_o`.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Action width `n_a`.
    pub fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// Physics-state width `S`.
    pub fn state_dim(&self) -> usize {
        self.state_dim
    }

    /// The directory `root/<env_name>/<collector>/buffer` of the ExORL layout.
    pub fn buffer_dir(root: impl AsRef<Path>, env_name: &str, collector: &str) -> PathBuf {
        root.as_ref().join(env_name).join(collector).join("buffer")
    }

    /// Writes `episode` as `root/<env_name>/<collector>/buffer/<stamp>_<idx>_<T>.npz` (stamp =
    /// the current UTC time as `%Y%m%dT%H%M%S`), creating the directories, atomically (see
    /// [`Episode::write_npz`]). Any other file of that directory with the same episode index is
    /// removed afterwards, so writing index `idx` again replaces that episode. Returns the path.
    ///
    /// Errors: [`Error::InvalidConfig`] for an empty name or one with a path separator;
    /// [`Error::Io`] if the directory or file cannot be written.
    pub fn write_episode(
        root: impl AsRef<Path>,
        env_name: &str,
        collector: &str,
        idx: usize,
        episode: &Episode,
    ) -> Result<PathBuf> {
        for (what, name) in [("environment name", env_name), ("collector", collector)] {
            if name.is_empty() || name.contains(['/', '\\']) || name == "." || name == ".." {
                return Err(Error::InvalidConfig(format!(
                    "{what} `{name}` cannot be used as a directory name"
                )));
            }
        }
        let dir = Self::buffer_dir(root, env_name, collector);
        fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        let name = episode_file_name(
            &utc_stamp(SystemTime::now()),
            idx as u64,
            episode.transitions(),
        );
        let path = dir.join(&name);
        episode.write_npz(&path)?;
        let entries = fs::read_dir(&dir).map_err(|e| Error::io(&dir, e))?;
        for entry in entries.flatten() {
            let other = entry.path();
            if other != path
                && other.extension().is_some_and(|e| e == "npz")
                && parse_episode_file_name(&other).is_some_and(|(i, _)| i == idx as u64)
            {
                fs::remove_file(&other).map_err(|e| Error::io(&other, e))?;
            }
        }
        Ok(path)
    }

    /// Checks that the dataset fits an environment: observation width = `spec.obs_dim()`,
    /// action width = `spec.action_space.width()`, state width = `spec.state_dim`, and for a
    /// discrete action space that every stored action (rows `1..=T`) is an integer index in
    /// range. Errors ([`Error::BadDataset`]) list every mismatch.
    pub fn check_compatible(&self, spec: &EnvSpec) -> Result<()> {
        let mut problems = Vec::new();
        if self.obs_dim != spec.obs_dim() {
            problems.push(format!(
                "observation width {} but `{}` observes {} values",
                self.obs_dim,
                spec.name,
                spec.obs_dim()
            ));
        }
        if self.action_dim != spec.action_space.width() {
            problems.push(format!(
                "action width {} but `{}` has action space {} (width {})",
                self.action_dim,
                spec.name,
                spec.action_space.describe(),
                spec.action_space.width()
            ));
        }
        if self.state_dim != spec.state_dim {
            problems.push(format!(
                "physics (state) width {} but `{}` has state width {}",
                self.state_dim, spec.name, spec.state_dim
            ));
        }
        if problems.is_empty()
            && let ActionSpace::Discrete(n) = spec.action_space
        {
            'outer: for (e, ep) in self.episodes.iter().enumerate() {
                for t in 1..ep.rows() {
                    let a = ep.action(t)[0];
                    if !(a >= 0.0 && a.fract() == 0.0 && (a as usize) < n) {
                        let file = self
                            .files
                            .get(e)
                            .map(|f| format!(" ({})", f.display()))
                            .unwrap_or_default();
                        problems.push(format!(
                            "episode {e}{file} row {t} holds action {a}, not an index of \
                             Discrete({n})"
                        ));
                        break 'outer;
                    }
                }
            }
        }
        if problems.is_empty() {
            return Ok(());
        }
        let path = self
            .root
            .clone()
            .unwrap_or_else(|| PathBuf::from("<in-memory dataset>"));
        Err(bad_dataset(
            &path,
            format!(
                "does not fit environment `{}`: {} (was it collected in another environment?)",
                spec.name,
                problems.join("; ")
            ),
        ))
    }
}

/// A summary of a [`Dataset`]. Serialises to JSON with (at least) the keys `episodes`,
/// `transitions`, `obs_dim`, `action_dim`, `state_dim`; [`fmt::Display`] prints a readable
/// multi-line summary (without a trailing newline, so `println!("{info}")` fits).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DatasetInfo {
    /// Where it was loaded from (`None` in memory).
    pub root: Option<PathBuf>,
    /// Number of episodes.
    pub episodes: usize,
    /// Number of transitions `Σ T_e`.
    pub transitions: usize,
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub action_dim: usize,
    /// Physics-state width.
    pub state_dim: usize,
    /// Shortest episode, in transitions.
    pub min_episode_len: usize,
    /// Longest episode, in transitions.
    pub max_episode_len: usize,
    /// Mean episode length, in transitions.
    pub mean_episode_len: f64,
    /// Episodes whose last step terminated (discount 0 at row `T`).
    pub terminated_episodes: usize,
    /// Smallest reward over rows `1..=T` of every episode.
    pub reward_min: f32,
    /// Largest reward over rows `1..=T`.
    pub reward_max: f32,
    /// Per-column minimum of the observations (all rows), `[n_o]`.
    pub observation_min: Vec<f32>,
    /// Per-column maximum of the observations, `[n_o]`.
    pub observation_max: Vec<f32>,
    /// Per-column minimum of the actions over rows `1..=T` (the dummy row 0 is left out),
    /// `[n_a]`.
    pub action_min: Vec<f32>,
    /// Per-column maximum of the actions over rows `1..=T`, `[n_a]`.
    pub action_max: Vec<f32>,
}

fn column_range(
    rows: impl Iterator<Item = impl AsRef<[f32]>>,
    width: usize,
) -> (Vec<f32>, Vec<f32>) {
    let mut lo = vec![f32::INFINITY; width];
    let mut hi = vec![f32::NEG_INFINITY; width];
    for row in rows {
        for ((l, h), &x) in lo.iter_mut().zip(hi.iter_mut()).zip(row.as_ref()) {
            *l = l.min(x);
            *h = h.max(x);
        }
    }
    (lo, hi)
}

impl DatasetInfo {
    /// Summarises a dataset (one pass over its arrays).
    pub fn of(ds: &Dataset) -> DatasetInfo {
        let eps = ds.episodes();
        let lens = eps.iter().map(Episode::transitions);
        let (obs_min, obs_max) = column_range(
            eps.iter()
                .flat_map(|e| e.observations().chunks_exact(ds.obs_dim)),
            ds.obs_dim,
        );
        let (act_min, act_max) = column_range(
            eps.iter()
                .flat_map(|e| e.actions()[ds.action_dim..].chunks_exact(ds.action_dim)),
            ds.action_dim,
        );
        let (rew_min, rew_max) =
            column_range(eps.iter().flat_map(|e| e.rewards()[1..].chunks_exact(1)), 1);
        DatasetInfo {
            root: ds.root().map(Path::to_path_buf),
            episodes: ds.num_episodes(),
            transitions: ds.num_transitions(),
            obs_dim: ds.obs_dim(),
            action_dim: ds.action_dim(),
            state_dim: ds.state_dim(),
            min_episode_len: lens.clone().min().unwrap_or(0),
            max_episode_len: lens.max().unwrap_or(0),
            mean_episode_len: ds.num_transitions() as f64 / ds.num_episodes() as f64,
            terminated_episodes: eps.iter().filter(|e| e.terminated()).count(),
            reward_min: rew_min[0],
            reward_max: rew_max[0],
            observation_min: obs_min,
            observation_max: obs_max,
            action_min: act_min,
            action_max: act_max,
        }
    }
}

/// Writes a column table; ends without a newline.
fn write_columns(f: &mut fmt::Formatter<'_>, name: &str, lo: &[f32], hi: &[f32]) -> fmt::Result {
    writeln!(f, "{name} columns ({}):", lo.len())?;
    write!(f, "  {:>5}  {:>12}  {:>12}", "col", "min", "max")?;
    for (i, (l, h)) in lo.iter().zip(hi).enumerate() {
        write!(f, "\n  {i:>5}  {l:>12.5}  {h:>12.5}")?;
    }
    Ok(())
}

impl fmt::Display for DatasetInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.root {
            Some(r) => writeln!(f, "dataset:      {}", r.display())?,
            None => writeln!(f, "dataset:      (in memory)")?,
        }
        writeln!(f, "episodes:     {}", self.episodes)?;
        writeln!(
            f,
            "transitions:  {} (episode length min {}, mean {:.1}, max {})",
            self.transitions, self.min_episode_len, self.mean_episode_len, self.max_episode_len
        )?;
        writeln!(
            f,
            "terminated:   {} of {} episodes end with discount 0",
            self.terminated_episodes, self.episodes
        )?;
        writeln!(
            f,
            "widths:       observation {}, action {}, physics state {}",
            self.obs_dim, self.action_dim, self.state_dim
        )?;
        writeln!(
            f,
            "reward:       min {:.5}, max {:.5} (rows 1..=T)",
            self.reward_min, self.reward_max
        )?;
        write_columns(
            f,
            "observation",
            &self.observation_min,
            &self.observation_max,
        )?;
        writeln!(f)?;
        write_columns(f, "action (rows 1..=T)", &self.action_min, &self.action_max)
    }
}
