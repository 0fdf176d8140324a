//! Per-step policies (a demonstrator, zero, random, constant actions) acting on observations
//! `obs_delay` steps old: the simplest form of the delay problem, and how demonstrations are
//! recorded (at zero delay).

use std::collections::VecDeque;

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rtexpo_tasks::{Observation, Task};

use crate::episodes::Episode;
use crate::schedule::EpisodeOutcome;

/// Gaussian execution noise on the task's active action dimensions, clipped to the bounds.
pub struct ActionNoise {
    /// Standard deviation in action units.
    pub std: f32,
    pub rng: ChaCha8Rng,
}

impl ActionNoise {
    /// `intended + N(0, std^2)` on unmasked dimensions, clipped to `[low, high]`.
    pub fn apply(&mut self, intended: &[f32], spec: &rtexpo_tasks::TaskSpec) -> Vec<f32> {
        intended
            .iter()
            .enumerate()
            .map(|(i, &a)| {
                let noise: f32 = self.rng.sample(StandardNormal);
                (a + self.std * noise * spec.action_mask[i])
                    .clamp(spec.action_low[i], spec.action_high[i])
            })
            .collect()
    }
}

/// Runs one episode where the action at step t is `policy(obs_{t - obs_delay})` (the first
/// observation stands in for times before the episode), plus execution noise if given.
/// Records the episode (intended and executed actions) if asked.
pub fn run_stepwise(
    task: &mut dyn Task,
    policy: &mut dyn FnMut(&Observation) -> Vec<f32>,
    obs_delay: usize,
    seed: u64,
    noise: Option<&mut ActionNoise>,
    record: Option<&mut Episode>,
) -> EpisodeOutcome {
    let mut choose = |obs: &Observation| {
        let a = policy(obs);
        (a.clone(), a)
    };
    run_steps(task, &mut choose, obs_delay, seed, noise, record)
}

/// What a step's chooser returns: the action recorded as intended, and the one executed.
pub type Labelled = (Vec<f32>, Vec<f32>);

/// DAgger's data collection (Ross et al. 2011): `choose` gives, for every observation, the
/// imitation target recorded as `Episode::intended` (an expert's action at the state the actor
/// is in) and the action that is executed (the actor's); execution noise, if given, is added to
/// the second.
pub fn run_relabelled(
    task: &mut dyn Task,
    choose: &mut dyn FnMut(&Observation) -> Labelled,
    seed: u64,
    noise: Option<&mut ActionNoise>,
    record: Option<&mut Episode>,
) -> EpisodeOutcome {
    run_steps(task, choose, 0, seed, noise, record)
}

/// The step loop both share: `choose` gives (intended, to execute) for the observation
/// `obs_delay` steps old; execution noise, if given, is added to the second.
fn run_steps(
    task: &mut dyn Task,
    choose: &mut dyn FnMut(&Observation) -> Labelled,
    obs_delay: usize,
    seed: u64,
    mut noise: Option<&mut ActionNoise>,
    mut record: Option<&mut Episode>,
) -> EpisodeOutcome {
    let mut obs = task.reset(seed);
    let mut history: VecDeque<Observation> = VecDeque::with_capacity(obs_delay + 1);
    let mut outcome = EpisodeOutcome::new(seed);
    loop {
        history.push_back(obs.clone());
        if history.len() > obs_delay + 1 {
            history.pop_front();
        }
        let (intended, chosen) = choose(&history[0]);
        let executed = match noise.as_deref_mut() {
            Some(noise) => noise.apply(&chosen, task.spec()),
            None => chosen,
        };
        if let Some(ep) = record.as_deref_mut() {
            ep.scenes.push(task.scene());
        }
        let step = task.step(&executed);
        if let Some(ep) = record.as_deref_mut() {
            ep.push(&obs, &intended, &executed, &step);
        }
        let done = outcome.record(&step);
        obs = step.obs;
        if done {
            return outcome;
        }
    }
}
