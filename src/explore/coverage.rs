//! State coverage of a dataset: the number of distinct cells of a grid over a few physics-state
//! coordinates that its states visit.
//!
//! A grid is a list of [`Axis`] — a scalar read from the physics state (`qpos ‖ qvel ‖ act` for
//! the DMC domains) and a cell width; a state's cell is `(⌊v_1 / w_1⌋, …, ⌊v_k / w_k⌋)` (angles
//! wrapped to `[−π, π)` first), and the coverage is the number of distinct cells over every
//! stored state, reset states included. The grid is unbounded, so nothing is clipped; cells only
//! count, not how often they are visited.
//!
//! Why these coordinates: they are the few quantities that tell the body's gross configuration
//! apart (how high, which way up, how fast it moves) — uniformly random actions average out over
//! a few steps and move the body little in them — and they are what the downstream rewards read
//! (stand: height and uprightness; walk/run: speed; flip: rotation). A grid over all 18–57
//! state coordinates would make almost every state its own cell. Velocities are generalised
//! velocities of the root joints (`qvel`), not the subtree centre-of-mass velocity the rewards
//! use, so that the measure reads the stored state only.
//!
//! `fpmem collect` prints it for the dataset it wrote, e.g. `coverage: 2634 distinct cells of
//! the grid rootz (0.1 m) × rooty (10°) × rootx velocity (0.5 m/s) over 20020 physics states`.
//!
//! Default grids ([`CoverageGrid::for_env`], full and occluded variants alike):
//! | env | axes |
//! |---|---|
//! | walker | rootz (0.1 m) × rooty, torso pitch (10°, wrapped) × rootx velocity (0.5 m/s) |
//! | cheetah | rootz (0.1 m) × rooty (10°, wrapped) × rootx velocity (0.5 m/s) |
//! | quadruped | torso height (0.1 m) × torso upright `z·ẑ` (0.2) × x velocity (0.5 m/s) |
//! | point_mass_maze | x (0.02 m) × y (0.02 m) |
//! | StatelessPendulum* | angle (10°, wrapped) × angular velocity (0.5 rad/s) |

use crate::data::Dataset;
use crate::envs::dmc;
use crate::{Error, Result};
use std::collections::HashSet;
use std::f64::consts::PI;
use std::fmt;

/// Which scalar of the physics state an axis reads.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Coordinate {
    /// `state[i]`.
    Index(usize),
    /// `state[i]` wrapped to `[−π, π)` (a hinge angle).
    Angle(usize),
    /// The world-z component of the body's z axis, `1 − 2(x² + y²)`, from the unit quaternion
    /// `(w, x, y, z) = state[i..i + 4]` (1 upright, −1 upside down).
    Upright(usize),
}

impl Coordinate {
    fn needs(&self) -> usize {
        match *self {
            Coordinate::Index(i) | Coordinate::Angle(i) => i + 1,
            Coordinate::Upright(i) => i + 4,
        }
    }

    fn value(&self, s: &[f64]) -> f64 {
        match *self {
            Coordinate::Index(i) => s[i],
            Coordinate::Angle(i) => (s[i] + PI).rem_euclid(2.0 * PI) - PI,
            Coordinate::Upright(i) => 1.0 - 2.0 * (s[i + 1] * s[i + 1] + s[i + 2] * s[i + 2]),
        }
    }
}

/// One grid axis.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    /// Name, for messages (`rootz`).
    pub name: &'static str,
    /// What it reads.
    pub coordinate: Coordinate,
    /// Cell width, in the coordinate's unit.
    pub width: f64,
    /// The width as people read it (`0.1 m`, `10°`).
    pub width_label: &'static str,
}

/// A coverage grid (module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct CoverageGrid {
    axes: Vec<Axis>,
}

/// The coverage of a set of states.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Coverage {
    /// Distinct cells visited.
    pub cells: usize,
    /// States counted.
    pub states: usize,
}

fn axis(name: &'static str, coordinate: Coordinate, width: f64, label: &'static str) -> Axis {
    Axis {
        name,
        coordinate,
        width,
        width_label: label,
    }
}

impl CoverageGrid {
    /// A grid over `axes`.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for no axes or a width that is not finite and > 0.
    pub fn new(axes: Vec<Axis>) -> Result<Self> {
        if axes.is_empty() {
            return Err(Error::InvalidConfig("a coverage grid needs an axis".into()));
        }
        if let Some(a) = axes
            .iter()
            .find(|a| !(a.width.is_finite() && a.width > 0.0))
        {
            return Err(Error::InvalidConfig(format!(
                "coverage axis `{}` has width {}, which is not finite and > 0",
                a.name, a.width
            )));
        }
        Ok(CoverageGrid { axes })
    }

    /// The default grid of an environment (module docs), `None` for one without a default.
    pub fn for_env(name: &str) -> Option<CoverageGrid> {
        use Coordinate::{Angle, Index, Upright};
        let deg10 = PI / 18.0;
        let axes = match dmc::parse_name(name).map(|(d, _)| d) {
            // walker qpos: rootz, rootx, rooty, 6 joints; qvel from 9.
            Some("walker") => vec![
                axis("rootz", Index(0), 0.1, "0.1 m"),
                axis("rooty", Angle(2), deg10, "10°"),
                axis("rootx velocity", Index(10), 0.5, "0.5 m/s"),
            ],
            // cheetah qpos: rootx, rootz, rooty, 6 joints; qvel from 9.
            Some("cheetah") => vec![
                axis("rootz", Index(1), 0.1, "0.1 m"),
                axis("rooty", Angle(2), deg10, "10°"),
                axis("rootx velocity", Index(9), 0.5, "0.5 m/s"),
            ],
            // quadruped qpos: free joint (pos 3, quat 4), 16 hinges; qvel from 23.
            Some("quadruped") => vec![
                axis("torso height", Index(2), 0.1, "0.1 m"),
                axis("torso upright", Upright(3), 0.2, "0.2"),
                axis("x velocity", Index(23), 0.5, "0.5 m/s"),
            ],
            Some("point_mass_maze") => vec![
                axis("x", Index(0), 0.02, "0.02 m"),
                axis("y", Index(1), 0.02, "0.02 m"),
            ],
            _ if name.contains("Pendulum") => vec![
                axis("angle", Angle(0), deg10, "10°"),
                axis("angular velocity", Index(1), 0.5, "0.5 rad/s"),
            ],
            _ => return None,
        };
        CoverageGrid::new(axes).ok()
    }

    /// The axes.
    pub fn axes(&self) -> &[Axis] {
        &self.axes
    }

    /// The cell of one state.
    ///
    /// # Errors
    /// [`Error::Shape`] for a state too short for the grid's coordinates; [`Error::BadInput`]
    /// for a non-finite coordinate.
    pub fn cell(&self, state: &[f64]) -> Result<Vec<i64>> {
        let needs = self
            .axes
            .iter()
            .map(|a| a.coordinate.needs())
            .max()
            .unwrap_or(0);
        if state.len() < needs {
            return Err(Error::Shape {
                what: "coverage state".into(),
                expected: format!("at least {needs} values"),
                got: format!("{} values", state.len()),
            });
        }
        self.axes
            .iter()
            .map(|a| {
                let v = a.coordinate.value(state);
                if !v.is_finite() {
                    return Err(Error::BadInput(format!(
                        "coverage coordinate `{}` is not finite ({v})",
                        a.name
                    )));
                }
                Ok((v / a.width).floor() as i64)
            })
            .collect()
    }

    /// The coverage of `states`.
    pub fn count<'a>(&self, states: impl IntoIterator<Item = &'a [f64]>) -> Result<Coverage> {
        let mut cells = HashSet::new();
        let mut n = 0;
        for s in states {
            cells.insert(self.cell(s)?);
            n += 1;
        }
        Ok(Coverage {
            cells: cells.len(),
            states: n,
        })
    }

    /// The coverage of every stored state (all `T + 1` rows of every episode) of a dataset.
    pub fn of_dataset(&self, ds: &Dataset) -> Result<Coverage> {
        self.count(
            ds.episodes()
                .iter()
                .flat_map(|e| (0..e.rows()).map(move |t| e.state(t))),
        )
    }
}

impl fmt::Display for CoverageGrid {
    /// `rootz (0.1 m) × rooty (10°) × rootx velocity (0.5 m/s)`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, a) in self.axes.iter().enumerate() {
            if i > 0 {
                write!(f, " × ")?;
            }
            write!(f, "{} ({})", a.name, a.width_label)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn walker_cells_by_hand() {
        let g = CoverageGrid::for_env("walker-occluded").unwrap();
        assert_eq!(
            g.to_string(),
            "rootz (0.1 m) × rooty (10°) × rootx velocity (0.5 m/s)"
        );
        let mut s = vec![0.0; 18];
        // rootz −1.05 → cell −11; rooty 2π + 0.2 → 0.2 rad → cell 1; vx −0.2 → cell −1.
        s[0] = -1.05;
        s[2] = 2.0 * PI + 0.2;
        s[10] = -0.2;
        assert_eq!(g.cell(&s).unwrap(), vec![-11, 1, -1]);
        let mut t = s.clone();
        t[1] = 5.0; // rootx is not an axis: same cell
        t[3] = 1.0; // nor a joint angle
        let mut u = s.clone();
        u[2] = -PI + 0.01; // a flipped torso: another cell
        let c = g.count([&s[..], &t[..], &u[..]]).unwrap();
        assert_eq!(
            c,
            Coverage {
                cells: 2,
                states: 3
            }
        );
        assert!(g.cell(&s[..5]).is_err());
        let mut nan = s.clone();
        nan[0] = f64::NAN;
        assert!(g.cell(&nan).is_err());
    }

    #[test]
    fn quadruped_upright_and_errors() {
        let g = CoverageGrid::for_env("quadruped").unwrap();
        let mut s = vec![0.0; 57];
        s[2] = 0.55;
        s[3] = 1.0; // identity quaternion: upright 1 → cell 5
        assert_eq!(g.cell(&s).unwrap(), vec![5, 5, 0]);
        s[3] = 0.0;
        s[4] = 1.0; // 180° about x: upright −1 → cell −5
        assert_eq!(g.cell(&s).unwrap()[1], -5);
        assert!(CoverageGrid::for_env("RepeatPreviousEasy").is_none());
        assert!(CoverageGrid::new(vec![]).is_err());
        assert!(CoverageGrid::new(vec![axis("x", Coordinate::Index(0), 0.0, "0")]).is_err());
    }
}
