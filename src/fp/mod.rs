//! Foundation policies: FB (forward–backward representations) with memory, and the shared
//! pieces every agent uses — network blocks, the history encoder, the input codec, losses,
//! Polyak targets.

pub mod checkpoint;
pub mod codec;
pub mod encoder;
pub mod fb;
pub mod losses;
pub mod nets;
pub mod polyak;

use burn::tensor::backend::Backend;
use burn::tensor::{ElementConversion, Tensor};

/// Named scalar metrics of one update, still on the device (reading them syncs; do it only
/// when logging).
#[derive(Debug, Clone)]
pub struct Metrics<B: Backend>(pub Vec<(&'static str, Tensor<B, 1>)>);

impl<B: Backend> Metrics<B> {
    /// Reads every metric to the host.
    pub fn values(&self) -> Vec<(&'static str, f64)> {
        self.0
            .iter()
            .map(|(k, t)| {
                let v: f32 = t.clone().into_scalar().elem();
                (*k, v as f64)
            })
            .collect()
    }
}
