//! Restore a state and replay actions: the `fpmem env replay` interface, also used to check
//! parity against reference implementations.
//!
//! Input: `{"state": [f64…], "actions": [a, …]}` with `a` an integer for discrete action spaces
//! and an array of numbers for continuous ones. Output: `{"steps": [{"observation": […],
//! "reward": r, "terminated": b, "truncated": b, "state": […], "task_rewards": {"task": r, …}},
//! …]}`, one entry per action; `state` is the state after the step.

use super::{Action, ActionSpace, ContextualEnv, Transition};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// What to replay.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReplayInput {
    /// The full state to start from (see the environment's state layout).
    pub state: Vec<f64>,
    /// The actions, as JSON values: integers (discrete) or arrays of numbers (continuous).
    pub actions: Vec<serde_json::Value>,
}

/// One replayed step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReplayStep {
    /// Observation after the step.
    pub observation: Vec<f32>,
    /// The environment's reward.
    pub reward: f64,
    /// Terminated flag.
    pub terminated: bool,
    /// Truncated flag.
    pub truncated: bool,
    /// Full state after the step.
    pub state: Vec<f64>,
    /// Every task's reward for this transition.
    pub task_rewards: BTreeMap<String, f64>,
}

/// The replay result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReplayOutput {
    /// One entry per action.
    pub steps: Vec<ReplayStep>,
}

/// Parses one JSON action for a space, with an error naming its position.
pub fn parse_action(
    space: &ActionSpace,
    value: &serde_json::Value,
    index: usize,
) -> Result<Action> {
    let bad = |what: &str| Error::BadInput(format!("actions[{index}] = {value}: {what}"));
    match space {
        ActionSpace::Discrete(_) => value
            .as_u64()
            .map(|a| Action::Discrete(a as usize))
            .ok_or_else(|| bad("expected a non-negative integer for a discrete action space")),
        ActionSpace::Continuous { .. } => {
            let arr = value
                .as_array()
                .ok_or_else(|| bad("expected an array of numbers for a continuous action space"))?;
            arr.iter()
                .map(|x| x.as_f64().map(|v| v as f32))
                .collect::<Option<Vec<f32>>>()
                .map(Action::Continuous)
                .ok_or_else(|| bad("expected an array of numbers"))
        }
    }
}

/// Restores `input.state` and applies the actions in order. `seed` seeds the environment's
/// random generator first (observation noise of the noisy environments), so the output is
/// deterministic.
///
/// Errors: a state of the wrong length or with impossible values, an action of the wrong kind
/// or dimension, or more actions than the episode has steps left.
pub fn replay(env: &mut dyn ContextualEnv, input: &ReplayInput, seed: u64) -> Result<ReplayOutput> {
    env.reset(Some(seed));
    env.set_state(&input.state)?;
    let space = env.spec().action_space.clone();
    let tasks = env.spec().tasks.clone();
    let actions = input
        .actions
        .iter()
        .enumerate()
        .map(|(i, v)| parse_action(&space, v, i))
        .collect::<Result<Vec<_>>>()?;
    let mut steps = Vec::with_capacity(actions.len());
    let mut state = input.state.clone();
    for (i, action) in actions.iter().enumerate() {
        let step = env.step(action).map_err(|e| match e {
            Error::EpisodeOver { env, .. } => Error::BadInput(format!(
                "the episode of `{env}` ended after {i} of {} actions; pass fewer actions",
                actions.len()
            )),
            other => other,
        })?;
        let next_state = env.state();
        let rewards = env.task_rewards(&Transition {
            state: &state,
            action,
            next_state: &next_state,
        })?;
        steps.push(ReplayStep {
            observation: step.observation,
            reward: step.reward,
            terminated: step.terminated,
            truncated: step.truncated,
            state: next_state.clone(),
            task_rewards: tasks.iter().cloned().zip(rewards).collect(),
        });
        state = next_state;
    }
    Ok(ReplayOutput { steps })
}
