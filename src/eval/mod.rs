//! Evaluation metrics: IQM (interquartile mean), mean ± std, POPGym's MMER, and the
//! random-policy MMER floor.

mod floor;
mod metrics;
pub mod zero_shot;

pub use floor::{CheckpointScore, random_episode_return, random_policy_mmer};
pub use metrics::{MeanStd, iqm, mean, mean_std, mmer, trim_mean};
