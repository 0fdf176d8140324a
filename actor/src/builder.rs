//! Cuts what the actor executes into chunk transitions (one per executed window of C steps).
//!
//! A window opens when a chunk starts executing (with the latest critic observation and the
//! base policy's input of that chunk: its delayed observation and prefix) and closes after C
//! steps, at the next chunk's start, or at the episode's end. The next base sample's input
//! (delayed observation and prefix) is whatever request was made during the window.

use rtexpo_rollout::ChunkTransition;
use rtexpo_tasks::{Observation, Step};

struct Open {
    t: ChunkTransition,
    base_window: Vec<f32>,
    steps: usize,
}

pub struct Builder {
    gamma: f32,
    exec_horizon: usize,
    actor: u32,
    episode: u64,
    open: Option<Open>,
    /// Base-policy input of the chunk requested last: (delayed policy obs, prefix).
    requested: Option<(Vec<f32>, Vec<f32>)>,
    last_obs: Option<Observation>,
    pub chunk_index: u64,
}

impl Builder {
    pub fn new(gamma: f32, exec_horizon: usize, actor: u32) -> Self {
        Self {
            gamma,
            exec_horizon,
            actor,
            episode: 0,
            open: None,
            requested: None,
            last_obs: None,
            chunk_index: 0,
        }
    }

    /// A new episode starts from `obs`.
    pub fn reset(&mut self, episode: u64, obs: &Observation) {
        self.episode = episode;
        self.open = None;
        self.requested = None;
        self.last_obs = Some(obs.clone());
        self.chunk_index = 0;
    }

    /// A chunk was requested from `policy_obs` with `prefix` in flight.
    pub fn requested(&mut self, policy_obs: &[f32], prefix: &[f32]) {
        self.requested = Some((policy_obs.to_vec(), prefix.to_vec()));
    }

    /// A chunk starts executing at its window `base_window` (raw, C x A, before the edit);
    /// closes the window still open, if any (returned).
    pub fn started(
        &mut self,
        latest: &Observation,
        base_window: &[f32],
        version: u64,
    ) -> Option<ChunkTransition> {
        let closed = self.close(latest, false, false, false);
        let (policy_obs, prefix) = self
            .requested
            .clone()
            .unwrap_or_else(|| (latest.policy.clone(), Vec::new()));
        self.open = Some(Open {
            t: ChunkTransition {
                policy_obs,
                prefix,
                critic_obs: latest.critic.clone(),
                episode: self.episode,
                actor: self.actor,
                policy_version: version,
                ..Default::default()
            },
            base_window: base_window.to_vec(),
            steps: 0,
        });
        closed
    }

    /// One control step executed `action`; returns a transition when its window closed.
    pub fn stepped(&mut self, action: &[f32], step: &Step) -> Option<ChunkTransition> {
        if self.open.is_none() {
            // Executing without a fresh chunk (a late chunk in wall-clock mode): the window
            // starts from the last observation, its base action is what was executed.
            let last = self.last_obs.clone().unwrap_or_else(|| step.obs.clone());
            self.open = Some(Open {
                t: ChunkTransition {
                    policy_obs: last.policy.clone(),
                    critic_obs: last.critic.clone(),
                    episode: self.episode,
                    actor: self.actor,
                    ..Default::default()
                },
                base_window: Vec::new(),
                steps: 0,
            });
        }
        let gamma = self.gamma;
        let open = self.open.as_mut().expect("opened above");
        open.t.reward += gamma.powi(open.steps as i32) * step.reward;
        open.t.action.extend_from_slice(action);
        open.steps += 1;
        let full = open.steps >= self.exec_horizon;
        self.last_obs = Some(step.obs.clone());
        if step.done() || full {
            self.close(&step.obs, step.terminated, step.truncated, step.success)
        } else {
            None
        }
    }

    fn close(
        &mut self,
        next: &Observation,
        terminated: bool,
        truncated: bool,
        success: bool,
    ) -> Option<ChunkTransition> {
        let open = self.open.take()?;
        if open.steps == 0 {
            return None;
        }
        let mut t = open.t;
        let len = t.action.len();
        t.base_action = if open.base_window.is_empty() {
            t.action.clone()
        } else {
            let mut base = open.base_window;
            base.resize(len, 0.0);
            base
        };
        t.next_critic_obs = next.critic.clone();
        let (p, prefix) = self
            .requested
            .clone()
            .unwrap_or_else(|| (next.policy.clone(), Vec::new()));
        t.next_policy_obs = p;
        t.next_prefix = prefix;
        t.terminated = terminated;
        t.truncated = truncated;
        t.success = success;
        self.chunk_index += 1;
        Some(t)
    }
}
