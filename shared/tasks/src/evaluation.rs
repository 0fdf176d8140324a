//! Demonstrators under observation delay: [`run_episodes`] runs a task's demonstrator for a
//! range of seeds, acting on observations `delay` steps old, and counts the outcomes
//! ([`DemoStats`]). Each task's `run_demonstrator` (and the tuning numbers in its module doc)
//! uses it.

use std::ops::Range;

use crate::{Demonstrator, Observation, Task};

/// Outcome counts of a batch of episodes.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoStats {
    /// Episodes run.
    pub episodes: usize,
    /// Episodes that ended by the success detector.
    pub successes: usize,
    /// Episodes that ended by a failure (terminated without success).
    pub failures: usize,
    /// Episodes that hit the time limit.
    pub timeouts: usize,
    /// Mean episode length [control steps].
    pub mean_length: f64,
}

impl DemoStats {
    /// Fraction of successful episodes (0 for an empty batch).
    pub fn success_rate(&self) -> f64 {
        if self.episodes == 0 {
            0.0
        } else {
            self.successes as f64 / self.episodes as f64
        }
    }
}

/// Runs `demo` on `task` for every seed in `seeds`, acting at step t on the observation of step
/// `t - delay` (the first observation while `t < delay`).
pub fn run_episodes(
    task: &mut dyn Task,
    demo: &mut dyn Demonstrator,
    delay: usize,
    seeds: Range<u64>,
) -> DemoStats {
    let mut stats = DemoStats {
        episodes: 0,
        successes: 0,
        failures: 0,
        timeouts: 0,
        mean_length: 0.0,
    };
    let mut total_length = 0usize;
    let mut observations: Vec<Observation> = Vec::with_capacity(task.spec().max_episode_steps + 1);
    for seed in seeds {
        observations.clear();
        observations.push(task.reset(seed));
        demo.reset();
        loop {
            let t = observations.len() - 1;
            let action = demo.act(&observations[t.saturating_sub(delay)]);
            let step = task.step(&action);
            let done = step.done();
            let (success, terminated) = (step.success, step.terminated);
            observations.push(step.obs);
            if done {
                stats.episodes += 1;
                total_length += t + 1;
                if success {
                    stats.successes += 1;
                } else if terminated {
                    stats.failures += 1;
                } else {
                    stats.timeouts += 1;
                }
                break;
            }
        }
    }
    if stats.episodes > 0 {
        stats.mean_length = total_length as f64 / stats.episodes as f64;
    }
    stats
}
