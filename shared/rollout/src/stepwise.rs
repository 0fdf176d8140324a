//! Per-step policies (a demonstrator, zero, random, constant actions) acting on observations
//! `obs_delay` steps old: the simplest form of the delay problem, and how demonstrations are
//! recorded (at zero delay).

use std::collections::VecDeque;

use rtexpo_tasks::{Observation, Task};

use crate::episodes::Episode;
use crate::schedule::EpisodeOutcome;

/// Runs one episode where the action at step t is `policy(obs_{t - obs_delay})` (the first
/// observation stands in for times before the episode). Records the episode if asked.
pub fn run_stepwise(
    task: &mut dyn Task,
    policy: &mut dyn FnMut(&Observation) -> Vec<f32>,
    obs_delay: usize,
    seed: u64,
    mut record: Option<&mut Episode>,
) -> EpisodeOutcome {
    let mut obs = task.reset(seed);
    let mut history: VecDeque<Observation> = VecDeque::with_capacity(obs_delay + 1);
    let mut outcome = EpisodeOutcome {
        seed,
        length: 0,
        episode_return: 0.0,
        success: false,
        terminated: false,
        truncated: false,
    };
    loop {
        history.push_back(obs.clone());
        if history.len() > obs_delay + 1 {
            history.pop_front();
        }
        let action = policy(&history[0]);
        let step = task.step(&action);
        if let Some(ep) = record.as_deref_mut() {
            ep.push(&obs, &action, &step);
        }
        outcome.length += 1;
        outcome.episode_return += step.reward;
        outcome.success = step.success;
        outcome.terminated = step.terminated;
        outcome.truncated = step.truncated;
        let done = step.done();
        obs = step.obs;
        if done {
            return outcome;
        }
    }
}
