//! Environments stepped side by side, each restarted with a fresh seed when its episode ends,
//! and the shaped reward the expert learns from.

use anyhow::{Result, ensure};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rtexpo_tasks::{Step, Task};

/// The reward of one step: the RTC Kinetix benchmark's dense reward on top of Kinetix's own
/// (+1 on reaching the goal, -1 on failing), with the goal distance `distance` after the step
/// (Kinetix's world units): every step short of the goal costs `distance / 6 / T`, and an
/// episode that ends short of it pays that for each of its remaining steps. `t` is the step's
/// index in the episode, `T` the episode limit. A task without a distance gets its own reward.
pub fn shaped_reward(step: &Step, distance: Option<f32>, t: usize, limit: usize) -> f32 {
    let Some(d) = distance else {
        return step.reward;
    };
    let base = if step.success {
        1.0
    } else if step.terminated {
        -1.0
    } else {
        0.0
    };
    if step.success {
        return base;
    }
    let per_step = d.max(0.0) / 6.0 / limit as f32;
    if step.done() {
        base - limit.saturating_sub(t) as f32 * per_step
    } else {
        base - per_step
    }
}

/// Starts part-way along recorded successful episodes, moved back toward the initial state as
/// the expert learns to finish from them (a reverse curriculum, as Salimans and Chen learned
/// Montezuma's Revenge from one demonstration): the goal is a few steps away at first, where
/// random exploration finds it, and every stage starts where the last one was mastered.
pub struct Curriculum {
    /// The recorded episodes' critic observations, step by step.
    episodes: Vec<Vec<Vec<f32>>>,
    /// Recorded starts are up to this many steps (and `step` more) before their episode's end.
    pub back: usize,
    /// The share of episodes that start on a recorded episode; the others start as the task does.
    share: f64,
    step: usize,
    threshold: f64,
    /// Episodes started on a recorded one since the last [`Self::advance`], and how many reached
    /// the goal.
    tried: u64,
    reached: u64,
}

/// Recorded-start episodes that must end before their success rate moves the curriculum (or
/// not); then counting starts again.
const CURRICULUM_MIN_EPISODES: u64 = 32;

impl Curriculum {
    pub fn new(
        episodes: Vec<Vec<Vec<f32>>>,
        share: f64,
        step: usize,
        threshold: f64,
    ) -> Result<Self> {
        ensure!(
            episodes.iter().any(|e| !e.is_empty()),
            "the curriculum needs at least one recorded episode"
        );
        Ok(Self {
            episodes,
            back: step,
            share,
            step: step.max(1),
            threshold,
            tried: 0,
            reached: 0,
        })
    }

    /// The longest recorded episode: once `back` passes it every recorded start is an initial one.
    pub fn longest(&self) -> usize {
        self.episodes.iter().map(Vec::len).max().unwrap_or(0)
    }

    /// Once [`CURRICULUM_MIN_EPISODES`] recorded-start episodes have ended: moves the starts
    /// `step` further back if at least the threshold of them reached the goal, and returns their
    /// success rate (`None` before).
    pub fn advance(&mut self) -> Option<f64> {
        if self.tried < CURRICULUM_MIN_EPISODES {
            return None;
        }
        let rate = self.reached as f64 / self.tried as f64;
        if rate >= self.threshold && self.back < self.longest() {
            self.back += self.step;
        }
        (self.tried, self.reached) = (0, 0);
        Some(rate)
    }

    /// A recorded start: the critic observation and its step index, anywhere from 1 to
    /// `back + step` steps before its episode's end (the starts already mastered stay in the
    /// mix, so the reward the expert learns from never vanishes).
    fn draw(&self, rng: &mut ChaCha8Rng) -> (&[f32], usize) {
        let live: Vec<&Vec<Vec<f32>>> = self.episodes.iter().filter(|e| !e.is_empty()).collect();
        let e = live[rng.random_range(0..live.len())];
        let back = rng.random_range(1..=self.back + self.step);
        let at = e.len().saturating_sub(back);
        (&e[at], at)
    }
}

/// What one environment's step gave.
pub struct Outcome {
    pub reward: f32,
    /// The episode ended with this step (the next observation is a new episode's first).
    pub done: bool,
    /// With `done`: whether it ended at the goal, and its length.
    pub success: bool,
    pub length: usize,
    /// The episode started on a recorded one.
    pub recorded_start: bool,
}

pub struct Envs {
    tasks: Vec<Box<dyn Task>>,
    obs: Vec<Vec<f32>>,
    t: Vec<usize>,
    /// Whether each environment's episode started on a recorded one.
    recorded_start: Vec<bool>,
    next_seed: u64,
    limit: usize,
    pub curriculum: Option<Curriculum>,
    rng: ChaCha8Rng,
}

impl Envs {
    /// `n` copies of `task`, their first episodes seeded `first_seed`, `first_seed + 1`, ...
    pub fn new(task: &str, n: usize, first_seed: u64) -> Result<Self> {
        let mut tasks = Vec::with_capacity(n);
        let mut obs = Vec::with_capacity(n);
        for i in 0..n {
            let mut t = rtexpo_tasks::make_task(task)?;
            obs.push(t.reset(first_seed + i as u64).policy);
            tasks.push(t);
        }
        let limit = tasks[0].spec().max_episode_steps;
        Ok(Self {
            tasks,
            obs,
            t: vec![0; n],
            recorded_start: vec![false; n],
            next_seed: first_seed + n as u64,
            limit,
            curriculum: None,
            rng: ChaCha8Rng::seed_from_u64(first_seed),
        })
    }

    /// Starts environment `i`'s next episode: on a recorded episode (with the curriculum's
    /// share) or as the task does.
    fn restart(&mut self, i: usize) {
        let task = &mut self.tasks[i];
        let mut obs = task.reset(self.next_seed).policy;
        self.next_seed += 1;
        self.t[i] = 0;
        self.recorded_start[i] = false;
        if let Some(c) = &self.curriculum
            && self.rng.random_bool(c.share)
        {
            let (state, at) = c.draw(&mut self.rng);
            if let Some(o) = task.restore(state) {
                obs = o.policy;
                self.t[i] = at;
                self.recorded_start[i] = true;
            }
        }
        self.obs[i] = obs;
    }

    pub fn len(&self) -> usize {
        self.tasks.len()
    }

    pub fn is_empty(&self) -> bool {
        self.tasks.is_empty()
    }

    /// The seed the next restarted episode gets.
    pub fn next_seed(&self) -> u64 {
        self.next_seed
    }

    /// Every environment's observation, row after row.
    pub fn observations(&self) -> Vec<f32> {
        self.obs.concat()
    }

    /// Steps environment `i`; restarts it when its episode ends.
    pub fn step(&mut self, i: usize, action: &[f32]) -> Outcome {
        let task = &mut self.tasks[i];
        let step = task.step(action);
        let reward = shaped_reward(&step, task.goal_distance(), self.t[i], self.limit);
        self.t[i] += 1;
        let length = self.t[i];
        let done = step.done() || length >= self.limit;
        let recorded = self.recorded_start[i];
        if done {
            if let Some(c) = self.curriculum.as_mut().filter(|_| recorded) {
                c.tried += 1;
                c.reached += step.success as u64;
            }
            self.restart(i);
        } else {
            self.obs[i] = step.obs.policy;
        }
        Outcome {
            reward,
            done,
            success: step.success,
            length,
            recorded_start: recorded,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rtexpo_tasks::Observation;

    fn step(success: bool, terminated: bool, truncated: bool) -> Step {
        Step {
            obs: Observation {
                policy: vec![],
                critic: vec![],
            },
            reward: if success { 1.0 } else { 0.0 },
            terminated,
            truncated,
            success,
        }
    }

    #[test]
    fn the_dense_reward_charges_distance_per_step_and_for_the_steps_an_early_end_leaves() {
        let t = 256;
        let per = 3.0 / 6.0 / 256.0;
        assert_eq!(
            shaped_reward(&step(false, false, false), Some(3.0), 10, t),
            -per
        );
        assert_eq!(
            shaped_reward(&step(true, true, false), Some(0.0), 10, t),
            1.0
        );
        let failed = shaped_reward(&step(false, true, false), Some(3.0), 10, t);
        assert!((failed - (-1.0 - 246.0 * per)).abs() < 1e-6, "{failed}");
        let timed_out = shaped_reward(&step(false, false, true), Some(3.0), 255, t);
        assert!((timed_out + per).abs() < 1e-6, "{timed_out}");
        assert_eq!(shaped_reward(&step(true, true, false), None, 3, t), 1.0);
        assert_eq!(shaped_reward(&step(false, false, false), None, 3, t), 0.0);
    }
}
