//! Supervised baselines (TD3-GRU). Filled by the foundation-policy work; not yet shipped.
