//! The robot's sensor as the actor sees it: a task whose observations are checked. A reading
//! with a non-finite value (a sensor glitch) is replaced by the last finite one, counted and
//! said in one line, so a NaN never reaches the networks, the replay or the server. For
//! `rtexpo fault` it can also inject such a glitch (`--fault-nan-obs-at STEP`).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use rtexpo_tasks::{Observation, Step, Task, TaskSpec};
use tracing::warn;

pub(crate) struct Sensor {
    task: Box<dyn Task>,
    last: Option<Observation>,
    /// Readings replaced so far (shared with the actor's summary).
    pub(crate) bad: Arc<AtomicU64>,
    /// Fault injection: the env step (counted over the whole run) whose reading is NaN.
    nan_at: Option<u64>,
    steps: u64,
}

impl Sensor {
    pub(crate) fn new(task: Box<dyn Task>, nan_at: Option<u64>) -> Self {
        Self {
            task,
            last: None,
            bad: Arc::new(AtomicU64::new(0)),
            nan_at,
            steps: 0,
        }
    }

    fn check(&mut self, mut obs: Observation) -> Observation {
        let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
        if finite(&obs.policy) && finite(&obs.critic) {
            self.last = Some(obs.clone());
            return obs;
        }
        let n = self.bad.fetch_add(1, Ordering::Relaxed) + 1;
        match &self.last {
            Some(last) => {
                warn!(
                    step = self.steps,
                    replaced = n,
                    "observation with a non-finite value; using the last finite one"
                );
                obs = last.clone();
            }
            None => {
                warn!(
                    step = self.steps,
                    replaced = n,
                    "first observation with a non-finite value; using zeros for those values"
                );
                for x in obs.policy.iter_mut().chain(obs.critic.iter_mut()) {
                    if !x.is_finite() {
                        *x = 0.0;
                    }
                }
            }
        }
        obs
    }
}

impl Task for Sensor {
    fn spec(&self) -> &TaskSpec {
        self.task.spec()
    }
    fn reset(&mut self, seed: u64) -> Observation {
        self.last = None;
        let obs = self.task.reset(seed);
        self.check(obs)
    }
    fn step(&mut self, action: &[f32]) -> Step {
        let mut step = self.task.step(action);
        self.steps += 1;
        if self.nan_at == Some(self.steps) {
            step.obs.policy[0] = f32::NAN;
            step.obs.critic[0] = f32::NAN;
        }
        step.obs = self.check(step.obs);
        step
    }
    fn scene(&self) -> Vec<rtexpo_tasks::scene::Primitive> {
        self.task.scene()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_nan_reading_is_replaced_by_the_last_finite_one() {
        let task = rtexpo_tasks::make_task("ball_balance").unwrap();
        let mut s = Sensor::new(task, Some(2));
        let a = vec![0.0; s.spec().action_dim];
        s.reset(0);
        let first = s.step(&a).obs;
        let second = s.step(&a).obs;
        assert_eq!(second, first, "the glitch reads as the reading before it");
        assert_eq!(s.bad.load(Ordering::Relaxed), 1);
        let third = s.step(&a).obs;
        assert!(third.policy.iter().all(|x| x.is_finite()));
    }
}
