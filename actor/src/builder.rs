//! Cuts what the actor executes into chunk transitions (one per executed window of C steps).
//!
//! A window opens when a chunk starts executing (with the latest critic observation and the
//! base policy's input of that chunk: its delayed observation and prefix) and closes after C
//! steps, at the next chunk's start, or at the episode's end. The next base sample's input
//! (delayed observation and prefix) is whatever request was made during the window.
//!
//! The critic observation of a window is the one its selection saw: the latest at the window's
//! start (Real-Time EXPO-FT) or, for methods whose edit and selection see the base policy's
//! delayed observation, the one at its request (`critic_at_request`).
//!
//! With reward windows on (`rl.terminal_windows`, `rl.step_windows`), a finished episode also
//! yields the critic-only windows of [`reward_windows`].

use rtexpo_rollout::ChunkTransition;
use rtexpo_rollout::transition::{EpisodeEnd, ExecutedStep, RewardWindows, reward_windows};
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
    /// Base-policy input of the chunk requested last: (delayed policy obs, prefix), and the
    /// critic observation at that request.
    requested: Option<(Vec<f32>, Vec<f32>, Vec<f32>)>,
    /// DSRL: the noise-space action of the request made last.
    requested_latent: Vec<f32>,
    critic_at_request: bool,
    last_obs: Option<Observation>,
    pub chunk_index: u64,
    /// Reward windows: which ones, the episode's steps so far, and the windows of the episode
    /// that just ended.
    cut: RewardWindows,
    delay: usize,
    steps: Vec<ExecutedStep>,
    windows: Vec<ChunkTransition>,
}

impl Builder {
    pub fn new(gamma: f32, exec_horizon: usize, actor: u32, critic_at_request: bool) -> Self {
        Self {
            gamma,
            exec_horizon,
            actor,
            episode: 0,
            open: None,
            requested: None,
            requested_latent: Vec::new(),
            critic_at_request,
            last_obs: None,
            chunk_index: 0,
            cut: RewardWindows::default(),
            delay: 0,
            steps: Vec::new(),
            windows: Vec::new(),
        }
    }

    /// Also cut the reward windows `cut` (`RlConfig::reward_windows_for`); `delay` is the
    /// deployment d a replan of an every-step window assumes.
    pub fn with_reward_windows(mut self, cut: RewardWindows, delay: usize) -> Self {
        self.cut = cut;
        self.delay = delay;
        self
    }

    /// The reward windows of the episode that ended last (taken once).
    pub fn take_windows(&mut self) -> Vec<ChunkTransition> {
        std::mem::take(&mut self.windows)
    }

    /// A new episode starts from `obs`.
    pub fn reset(&mut self, episode: u64, obs: &Observation) {
        self.episode = episode;
        self.open = None;
        self.requested = None;
        self.last_obs = Some(obs.clone());
        self.chunk_index = 0;
        self.steps.clear();
    }

    /// A chunk was requested from `obs` with `prefix` in flight.
    pub fn requested(&mut self, obs: &Observation, prefix: &[f32]) {
        self.requested = Some((obs.policy.clone(), prefix.to_vec(), obs.critic.clone()));
    }

    /// DSRL: the noise-space action the request made last was sent with.
    pub fn requested_latent(&mut self, latent: &[f32]) {
        self.requested_latent = latent.to_vec();
    }

    /// The critic observation the selection of the chunk about to start sees.
    pub fn selection_obs<'a>(&'a self, latest: &'a Observation) -> &'a [f32] {
        match (&self.requested, self.critic_at_request) {
            (Some((_, _, critic)), true) => critic,
            _ => &latest.critic,
        }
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
        let critic_obs = self.selection_obs(latest).to_vec();
        let (policy_obs, prefix, _) = self
            .requested
            .clone()
            .unwrap_or_else(|| (latest.policy.clone(), Vec::new(), Vec::new()));
        self.open = Some(Open {
            t: ChunkTransition {
                policy_obs,
                prefix,
                critic_obs,
                latent: self.requested_latent.clone(),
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
        if self.cut.any() {
            // `last_obs` becomes this step's observation below.
            if let Some(acted_on) = self.last_obs.take() {
                self.steps.push(ExecutedStep {
                    obs: acted_on,
                    action: action.to_vec(),
                    reward: step.reward,
                    window_start: open.steps == 0,
                });
            }
            if step.done() {
                let how = EpisodeEnd {
                    terminated: step.terminated,
                    success: step.success,
                    episode: self.episode,
                };
                self.windows = reward_windows(
                    &self.steps,
                    &step.obs,
                    self.cut,
                    self.delay,
                    self.exec_horizon,
                    gamma,
                    how,
                );
                for w in &mut self.windows {
                    w.actor = self.actor;
                }
                self.steps.clear();
            }
        }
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
        t.next_critic_obs = self.selection_obs(next).to_vec();
        let (p, prefix, _) = self
            .requested
            .clone()
            .unwrap_or_else(|| (next.policy.clone(), Vec::new(), Vec::new()));
        t.next_policy_obs = p;
        t.next_prefix = prefix;
        t.terminated = terminated;
        t.truncated = truncated;
        t.success = success;
        self.chunk_index += 1;
        Some(t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs(t: f32) -> Observation {
        Observation {
            policy: vec![t],
            critic: vec![10.0 + t],
        }
    }

    fn step(t: f32, reward: f32, done: bool) -> Step {
        Step {
            obs: obs(t),
            reward,
            terminated: done,
            truncated: false,
            success: done,
        }
    }

    #[test]
    fn windows_of_c_steps_with_the_next_chunks_input() {
        let mut b = Builder::new(0.5, 2, 1, false);
        b.reset(4, &obs(0.0));
        b.requested(&obs(0.0), &[]);
        assert!(b.started(&obs(0.0), &[9.0, 9.0], 1).is_none());
        assert!(b.stepped(&[1.0], &step(1.0, 0.0, false)).is_none());
        b.requested(&obs(1.0), &[2.0]); // next chunk asked at t = 1 with one action in flight
        let t = b
            .stepped(&[2.0], &step(2.0, 1.0, false))
            .expect("window of C = 2 closed");
        assert_eq!(t.action, vec![1.0, 2.0]);
        assert_eq!(t.base_action, vec![9.0, 9.0]);
        assert_eq!(
            (t.critic_obs.clone(), t.next_critic_obs.clone()),
            (vec![10.0], vec![12.0])
        );
        assert_eq!(
            (t.next_policy_obs.clone(), t.next_prefix.clone()),
            (vec![1.0], vec![2.0])
        );
        assert!((t.reward - 0.5).abs() < 1e-6, "gamma^1 * r");
        assert!(t.prefix.is_empty() && t.policy_obs == vec![0.0]);
        assert!(b.started(&obs(2.0), &[8.0, 8.0], 1).is_none());
        let last = b
            .stepped(&[3.0], &step(3.0, 1.0, true))
            .expect("episode end");
        assert!(last.terminated && last.success && last.action == vec![3.0]);
        assert_eq!(last.base_action, vec![8.0], "base window cut to what ran");
        assert_eq!(
            (last.policy_obs.clone(), last.prefix.clone()),
            (vec![1.0], vec![2.0])
        );
        assert_eq!(last.episode, 4);
    }

    /// Episode 4 of `actor` with C = 2, d = 1: a first chunk of two steps (actions 1, 2), then
    /// a second chunk started at s_2.
    fn second_chunk_started(terminal: bool, every_step: bool, actor: u32) -> Builder {
        let cut = RewardWindows {
            terminal,
            every_step,
        };
        let mut b = Builder::new(0.5, 2, actor, false).with_reward_windows(cut, 1);
        b.reset(4, &obs(0.0));
        b.requested(&obs(0.0), &[]);
        b.started(&obs(0.0), &[9.0, 9.0], 1);
        b.stepped(&[1.0], &step(1.0, 0.0, false));
        b.stepped(&[2.0], &step(2.0, 0.0, false));
        b.started(&obs(2.0), &[8.0, 8.0], 1);
        b
    }

    /// The one window the episode left: it starts at s_1 with actions 2, 3.
    fn only_window_from_s1(b: &mut Builder) -> ChunkTransition {
        let mut ws = b.take_windows();
        assert_eq!(ws.len(), 1);
        let w = ws.remove(0);
        assert_eq!(
            (w.critic_obs.clone(), w.action.clone()),
            (vec![11.0], vec![2.0, 3.0])
        );
        w
    }

    #[test]
    fn a_terminated_episode_leaves_its_terminal_windows() {
        let mut b = second_chunk_started(true, false, 1);
        b.stepped(&[3.0], &step(3.0, 1.0, true))
            .expect("episode end");
        // The last C = 2 steps acted on s_1 and s_2; s_2 started a chunk window.
        let w = &only_window_from_s1(&mut b);
        assert!((w.reward - 0.5).abs() < 1e-6 && w.terminated && w.critic_only);
        assert_eq!((w.episode, w.actor), (4, 1));
        assert!(b.take_windows().is_empty(), "taken once");
    }

    #[test]
    fn a_truncated_episode_leaves_its_every_step_windows() {
        let mut b = second_chunk_started(false, true, 7);
        b.stepped(&[3.0], &step(3.0, 0.0, false));
        let mut end = step(4.0, 0.0, false);
        end.truncated = true;
        b.stepped(&[4.0], &end).expect("episode end");
        // Chunk windows start at s_0 and s_2: every-step windows start at s_1 and s_3 (too
        // short: dropped).
        let w = &only_window_from_s1(&mut b);
        assert_eq!(
            (w.next_critic_obs.clone(), w.next_policy_obs.clone()),
            (vec![13.0], vec![2.0])
        );
        assert_eq!(w.next_prefix, vec![3.0], "the window's last d = 1 actions");
        assert!(!w.terminated && w.critic_only && (w.episode, w.actor) == (4, 7));
    }

    #[test]
    fn critic_at_request_records_what_the_delayed_selection_saw() {
        let mut b = Builder::new(0.5, 2, 1, true);
        b.reset(0, &obs(0.0));
        b.requested(&obs(0.0), &[]);
        assert_eq!(b.selection_obs(&obs(0.0)), &[10.0]);
        assert!(b.started(&obs(0.0), &[9.0, 9.0], 1).is_none());
        assert!(b.stepped(&[1.0], &step(1.0, 0.0, false)).is_none());
        b.requested(&obs(1.0), &[1.0]);
        assert!(b.stepped(&[2.0], &step(2.0, 0.0, false)).is_some());
        // The next chunk starts at t = 2; its selection saw the request's observation (t = 1).
        assert_eq!(b.selection_obs(&obs(2.0)), &[11.0]);
        assert!(b.started(&obs(2.0), &[8.0, 8.0], 1).is_none());
        assert!(b.stepped(&[3.0], &step(3.0, 0.0, false)).is_none());
        b.requested(&obs(3.0), &[3.0]);
        let t = b.stepped(&[4.0], &step(4.0, 0.0, false)).unwrap();
        assert_eq!((t.critic_obs, t.next_critic_obs), (vec![11.0], vec![13.0]));
    }
}
