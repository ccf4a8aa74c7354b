//! Observation and action spaces, and actions.

use serde::{Deserialize, Serialize};

/// The action space of an environment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum ActionSpace {
    /// `n` discrete actions `0..n`.
    Discrete(usize),
    /// A box of `dim` real actions, each in `[low[i], high[i]]`.
    Continuous {
        /// Number of action components.
        dim: usize,
        /// Lower bounds, one per component.
        low: Vec<f32>,
        /// Upper bounds, one per component.
        high: Vec<f32>,
    },
}

impl ActionSpace {
    /// Width of an action row as stored in datasets and fed to networks: `1` for a discrete space
    /// (the index, as a float), `dim` for a continuous one.
    pub fn width(&self) -> usize {
        match self {
            ActionSpace::Discrete(_) => 1,
            ActionSpace::Continuous { dim, .. } => *dim,
        }
    }

    /// Whether the space is discrete.
    pub fn is_discrete(&self) -> bool {
        matches!(self, ActionSpace::Discrete(_))
    }

    /// Converts a stored action row (see [`ActionSpace::width`]) into an [`Action`].
    ///
    /// Discrete rows hold the index as a float; it must be an integer in range. Continuous rows
    /// are widened to `f64` exactly.
    pub fn action_from_row(&self, row: &[f32]) -> Option<Action> {
        match self {
            ActionSpace::Discrete(n) => {
                let v = *row.first()?;
                if row.len() != 1 || v < 0.0 || v.fract() != 0.0 || (v as usize) >= *n {
                    return None;
                }
                Some(Action::Discrete(v as usize))
            }
            ActionSpace::Continuous { dim, .. } => {
                (row.len() == *dim).then(|| Action::from_f32(row))
            }
        }
    }

    /// A short human-readable description, e.g. `Discrete(2)` or `Box(1) in [-2, 2]`.
    pub fn describe(&self) -> String {
        match self {
            ActionSpace::Discrete(n) => format!("Discrete({n})"),
            ActionSpace::Continuous { dim, low, high } => {
                let same = |v: &[f32]| v.windows(2).all(|w| w[0] == w[1]);
                if same(low) && same(high) && !low.is_empty() {
                    format!("Box({dim}) in [{}, {}]", low[0], high[0])
                } else {
                    format!("Box({dim}) in [{low:?}, {high:?}]")
                }
            }
        }
    }
}

/// The observation space of an environment. Observations are always `Vec<f32>` of length
/// [`ObservationSpace::dim`]; a discrete observation is one float holding the index.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum ObservationSpace {
    /// A box of real observations, each in `[low[i], high[i]]` (bounds may be infinite).
    Box {
        /// Lower bounds.
        low: Vec<f32>,
        /// Upper bounds.
        high: Vec<f32>,
    },
    /// A single discrete observation in `0..n`, carried as one float.
    Discrete(usize),
}

impl ObservationSpace {
    /// Length of an observation vector.
    pub fn dim(&self) -> usize {
        match self {
            ObservationSpace::Box { low, .. } => low.len(),
            ObservationSpace::Discrete(_) => 1,
        }
    }

    /// Whether `obs` lies in the space (right length, finite, inside the bounds; discrete: an
    /// integer in range).
    pub fn contains(&self, obs: &[f32]) -> bool {
        match self {
            ObservationSpace::Box { low, high } => {
                obs.len() == low.len()
                    && obs
                        .iter()
                        .zip(low.iter().zip(high))
                        .all(|(&o, (&lo, &hi))| o.is_finite() && o >= lo && o <= hi)
            }
            ObservationSpace::Discrete(n) => {
                obs.len() == 1 && obs[0] >= 0.0 && obs[0].fract() == 0.0 && (obs[0] as usize) < *n
            }
        }
    }

    /// A short human-readable description.
    pub fn describe(&self) -> String {
        match self {
            ObservationSpace::Box { low, high } => {
                format!("Box({}) in [{low:?}, {high:?}]", low.len())
            }
            ObservationSpace::Discrete(n) => format!("Discrete({n})"),
        }
    }
}

/// One action: an index for discrete spaces, a vector for continuous ones.
///
/// Continuous actions are `f64`, the precision the simulators compute in (MuJoCo's `ctrl`), so
/// an environment never rounds what it is given. An `f32` agent output converts exactly
/// ([`Action::from_f32`]); dataset rows stay `f32` ([`Action::to_row`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Action {
    /// A discrete action index.
    Discrete(usize),
    /// A continuous action vector, `[A]`.
    Continuous(Vec<f64>),
}

impl Action {
    /// A continuous action from an `f32` vector (a network output, a stored row), `[A]`; the
    /// widening to `f64` is exact.
    pub fn from_f32(values: &[f32]) -> Action {
        Action::Continuous(values.iter().map(|&x| f64::from(x)).collect())
    }

    /// The action as a dataset row (see [`ActionSpace::width`]). Continuous components are
    /// rounded to the nearest `f32` (exact for actions made by [`Action::from_f32`], which is
    /// how fpmem's agents and collectors act).
    pub fn to_row(&self) -> Vec<f32> {
        match self {
            Action::Discrete(i) => vec![*i as f32],
            Action::Continuous(v) => v.iter().map(|&x| x as f32).collect(),
        }
    }
}
