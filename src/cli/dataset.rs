//! `fpmem dataset info|coverage`.

use super::CliResult;
use crate::data::{Dataset, DatasetInfo};
use crate::explore::DatasetCoverage;
use clap::Subcommand;
use std::path::PathBuf;

/// Dataset commands.
#[derive(Debug, Subcommand)]
pub enum DatasetCommand {
    /// Print what a dataset holds: episodes, transitions, widths, episode-length range and
    /// per-column min/max of observations and actions.
    Info {
        /// A dataset directory (a `buffer/` directory or any directory above one).
        dir: PathBuf,
        /// Print one JSON object (keys include episodes, transitions, obs_dim, action_dim,
        /// state_dim).
        #[arg(long)]
        json: bool,
    },
    /// Print what a dataset covers: its episode-length distribution (mean, quantiles, max), the
    /// environment's coverage grid cells, and for POPGym the family's measure (CartPole: share
    /// of transitions after step 100 with |θ| < 0.05; Pendulum: share with cos θ > 0.9;
    /// RepeatPrevious: action entropy).
    Coverage {
        /// A dataset directory (a `buffer/` directory or any directory above one).
        dir: PathBuf,
        /// The environment the data comes from (default: read from the layout
        /// `<env>/<collector>/buffer/`).
        #[arg(long)]
        env: Option<String>,
        /// Print one JSON object (keys env, lengths, grid, family).
        #[arg(long)]
        json: bool,
    },
}

/// Runs a dataset command.
pub fn run(cmd: DatasetCommand) -> CliResult {
    match cmd {
        DatasetCommand::Info { dir, json } => {
            let ds = Dataset::load(&dir)?;
            let info = DatasetInfo::of(&ds);
            if json {
                println!("{}", serde_json::to_string_pretty(&info)?);
            } else {
                println!("{}", dir.display());
                println!("{info}");
            }
            Ok(0)
        }
        DatasetCommand::Coverage { dir, env, json } => {
            let ds = Dataset::load(&dir)?;
            let Some(env) = env.or_else(|| super::collect::dataset_env(&ds)) else {
                return Err(format!(
                    "cannot tell the environment of {} from its layout: pass --env",
                    dir.display()
                )
                .into());
            };
            let cov = DatasetCoverage::of(&ds, &env)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&cov)?);
            } else {
                println!("{}", dir.display());
                println!("{cov}");
            }
            Ok(0)
        }
    }
}
