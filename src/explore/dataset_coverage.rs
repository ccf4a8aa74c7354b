//! What a stored dataset covers, for comparing explorers (`fpmem dataset coverage`, printed at
//! the end of `fpmem collect`): the episode-length distribution, the cells of the environment's
//! coverage grid ([`super::coverage`], where one is defined), and for the POPGym families one
//! number read from the stored physics states or actions that random actions do badly on.
//!
//! Everything is computed from the ExORL arrays: rows `1..=T` of an episode are its `T`
//! transitions, row `t`'s physics state is the state after step `t`, row `t`'s action the one
//! that produced it.
//!
//! | family | measure |
//! |---|---|
//! | (Noisy)StatelessCartPole* | share of transitions with `t > 100` and `\|θ_t\| < 0.05` (θ = state\[2\]): a pole kept balanced past step 100 |
//! | (Noisy)StatelessPendulum* | share of transitions with `cos θ_t > 0.9` (θ = state\[0\]): the pendulum near upright |
//! | RepeatPrevious* | entropy (bits) of the stored actions' distribution (at most 2 for 4 suits) |
//!
//! Shares are over all transitions of the dataset. Quantiles of the episode lengths are
//! nearest-rank: the `q`-quantile of `m` sorted lengths is the `⌈q·m⌉`-th smallest (the
//! median is the 0.5-quantile).

use super::coverage::{Coverage, CoverageGrid};
use crate::data::Dataset;
use crate::{Error, Result};
use serde::Serialize;
use std::fmt;

/// The distribution of episode lengths (in transitions).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LengthStats {
    /// Episodes.
    pub episodes: usize,
    /// Transitions `Σ T_e`.
    pub transitions: usize,
    /// Mean length.
    pub mean: f64,
    /// Shortest.
    pub min: usize,
    /// 0.1-quantile.
    pub q10: usize,
    /// 0.25-quantile.
    pub q25: usize,
    /// Median (0.5-quantile).
    pub median: usize,
    /// 0.75-quantile.
    pub q75: usize,
    /// 0.9-quantile.
    pub q90: usize,
    /// Longest.
    pub max: usize,
}

/// The nearest-rank `q`-quantile of sorted values (module docs); 0 for none.
pub fn nearest_rank(sorted: &[usize], q: f64) -> usize {
    if sorted.is_empty() {
        return 0;
    }
    let rank = (q * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

impl LengthStats {
    /// The statistics of episode lengths `lens` (any order).
    pub fn of(lens: &[usize]) -> LengthStats {
        let mut s = lens.to_vec();
        s.sort_unstable();
        let transitions: usize = s.iter().sum();
        LengthStats {
            episodes: s.len(),
            transitions,
            mean: if s.is_empty() {
                0.0
            } else {
                transitions as f64 / s.len() as f64
            },
            min: s.first().copied().unwrap_or(0),
            q10: nearest_rank(&s, 0.1),
            q25: nearest_rank(&s, 0.25),
            median: nearest_rank(&s, 0.5),
            q75: nearest_rank(&s, 0.75),
            q90: nearest_rank(&s, 0.9),
            max: s.last().copied().unwrap_or(0),
        }
    }
}

/// The POPGym family's measure (module docs).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "family", rename_all = "snake_case")]
pub enum FamilyMeasure {
    /// CartPole: transitions after step 100, and those of them with `|θ| < 0.05`.
    CartPole {
        /// Transitions with `t > 100`.
        late: usize,
        /// Transitions with `t > 100` and `|θ_t| < 0.05`.
        balanced_late: usize,
        /// `balanced_late / transitions`.
        balanced_late_share: f64,
    },
    /// Pendulum: transitions with `cos θ_t > 0.9`.
    Pendulum {
        /// Their count.
        upright: usize,
        /// `upright / transitions`.
        upright_share: f64,
    },
    /// RepeatPrevious: the stored actions' distribution.
    RepeatPrevious {
        /// How often each action index was taken (index = position).
        action_counts: Vec<usize>,
        /// Its entropy in bits.
        action_entropy_bits: f64,
    },
}

/// A dataset's coverage (module docs).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DatasetCoverage {
    /// The environment the measures were chosen for.
    pub env: String,
    /// Episode lengths.
    pub lengths: LengthStats,
    /// The environment's coverage grid (its description) and the cells the stored states visit.
    pub grid: Option<(String, Coverage)>,
    /// The POPGym family's measure, `None` for other environments.
    pub family: Option<FamilyMeasure>,
}

/// Entropy in bits of a histogram (0 for an empty one).
pub fn entropy_bits(counts: &[usize]) -> f64 {
    let total: usize = counts.iter().sum();
    if total == 0 {
        return 0.0;
    }
    counts
        .iter()
        .filter(|&&c| c > 0)
        .map(|&c| {
            let p = c as f64 / total as f64;
            -p * p.log2()
        })
        .sum()
}

fn need_state(ds: &Dataset, env: &str, width: usize) -> Result<()> {
    if ds.state_dim() < width {
        return Err(Error::Shape {
            what: format!("physics state of a `{env}` dataset"),
            expected: format!("at least {width} values"),
            got: format!("{} values", ds.state_dim()),
        });
    }
    Ok(())
}

impl DatasetCoverage {
    /// The measures of `ds`, chosen for environment `env` (a POPGym family by its name:
    /// `…CartPole…`, `…Pendulum…`, `RepeatPrevious…`).
    ///
    /// # Errors
    /// [`Error::Shape`] for a physics state too narrow for the family's measure (or the grid);
    /// [`Error::BadInput`] for a non-finite grid coordinate or a RepeatPrevious action that is
    /// not an index.
    pub fn of(ds: &Dataset, env: &str) -> Result<DatasetCoverage> {
        let lens: Vec<usize> = ds.episodes().iter().map(|e| e.transitions()).collect();
        let lengths = LengthStats::of(&lens);
        let grid = match CoverageGrid::for_env(env) {
            Some(g) => Some((g.to_string(), g.of_dataset(ds)?)),
            None => None,
        };
        let share = |k: usize| {
            if lengths.transitions == 0 {
                0.0
            } else {
                k as f64 / lengths.transitions as f64
            }
        };
        let transitions = || {
            ds.episodes()
                .iter()
                .flat_map(|e| (1..e.rows()).map(move |t| (e, t)))
        };
        let family = if env.contains("CartPole") {
            need_state(ds, env, 4)?;
            let (mut late, mut balanced) = (0, 0);
            for (e, t) in transitions() {
                if t > 100 {
                    late += 1;
                    if e.state(t)[2].abs() < 0.05 {
                        balanced += 1;
                    }
                }
            }
            Some(FamilyMeasure::CartPole {
                late,
                balanced_late: balanced,
                balanced_late_share: share(balanced),
            })
        } else if env.contains("Pendulum") {
            need_state(ds, env, 2)?;
            let upright = transitions()
                .filter(|(e, t)| e.state(*t)[0].cos() > 0.9)
                .count();
            Some(FamilyMeasure::Pendulum {
                upright,
                upright_share: share(upright),
            })
        } else if env.starts_with("RepeatPrevious") {
            let mut counts = vec![0usize; 4];
            for (e, t) in transitions() {
                let a = e.action(t)[0];
                if !(a >= 0.0 && a.fract() == 0.0 && a < 1e6) {
                    return Err(Error::BadInput(format!(
                        "RepeatPrevious action {a} at row {t} is not an action index"
                    )));
                }
                let a = a as usize;
                if a >= counts.len() {
                    counts.resize(a + 1, 0);
                }
                counts[a] += 1;
            }
            Some(FamilyMeasure::RepeatPrevious {
                action_entropy_bits: entropy_bits(&counts),
                action_counts: counts,
            })
        } else {
            None
        };
        Ok(DatasetCoverage {
            env: env.to_string(),
            lengths,
            grid,
            family,
        })
    }
}

impl fmt::Display for DatasetCoverage {
    /// A few lines, without a trailing newline.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let l = &self.lengths;
        write!(
            f,
            "coverage ({}):\n  episode length: {} episodes, {} transitions, mean {:.1}, min {}, \
             q10 {}, q25 {}, median {}, q75 {}, q90 {}, max {}",
            self.env,
            l.episodes,
            l.transitions,
            l.mean,
            l.min,
            l.q10,
            l.q25,
            l.median,
            l.q75,
            l.q90,
            l.max
        )?;
        if let Some((g, c)) = &self.grid {
            write!(
                f,
                "\n  grid: {} distinct cells of {g} over {} physics states",
                c.cells, c.states
            )?;
        }
        match &self.family {
            Some(FamilyMeasure::CartPole {
                late,
                balanced_late,
                balanced_late_share,
            }) => write!(
                f,
                "\n  balanced late: {balanced_late} transitions ({:.2} % of all) with t > 100 and \
                 |θ| < 0.05 ({late} with t > 100)",
                100.0 * balanced_late_share
            ),
            Some(FamilyMeasure::Pendulum {
                upright,
                upright_share,
            }) => write!(
                f,
                "\n  upright: {upright} transitions ({:.2} % of all) with cos θ > 0.9",
                100.0 * upright_share
            ),
            Some(FamilyMeasure::RepeatPrevious {
                action_counts,
                action_entropy_bits,
            }) => write!(
                f,
                "\n  action entropy: {action_entropy_bits:.4} bits (max {:.4}), counts {action_counts:?}",
                (action_counts.len().max(1) as f64).log2()
            ),
            None => Ok(()),
        }
    }
}
