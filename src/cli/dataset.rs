//! `fpmem dataset info`.

use super::CliResult;
use crate::data::{Dataset, DatasetInfo};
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
    }
}
