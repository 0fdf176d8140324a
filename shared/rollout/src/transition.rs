//! Chunk-level transitions: one per executed chunk (paper, "Training Objective"). The actor
//! publishes them; the learner's replay holds them; demonstrations are cut into them with
//! [`from_episode`] so both kinds of data look alike.

pub use rtexpo_config::RewardWindows;

/// One executed chunk and what the backup needs about the next one.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ChunkTransition {
    /// The delayed policy observation this chunk's base sample used (s_{t-d}; s_0 for the
    /// first chunk of an episode).
    pub policy_obs: Vec<f32>,
    /// This chunk's prefix: the d in-flight actions before its window (`d x A`, empty for the
    /// first chunk). With `policy_obs` it is the base policy's input, so successful episodes
    /// give prefix-conditioned BC examples.
    pub prefix: Vec<f32>,
    /// Critic observation when the window started executing (the latest observation, s_t).
    pub critic_obs: Vec<f32>,
    /// The executed window a_{t:t+C} (`C x A`).
    pub action: Vec<f32>,
    /// The base policy's window it came from, before the edit (`C x A`).
    pub base_action: Vec<f32>,
    /// Chunk reward sum_i gamma^i r_{t+i}.
    pub reward: f32,
    /// Critic observation when the next window starts (s_{t+C}).
    pub next_critic_obs: Vec<f32>,
    /// The delayed policy observation the next base sample uses (s_{t+C-d}).
    pub next_policy_obs: Vec<f32>,
    /// The next base sample's prefix: the last d actions of this window (`d x A`).
    pub next_prefix: Vec<f32>,
    /// DSRL: the noise-space action that made this chunk (`A` values, `M tanh(u)`); empty for
    /// the other methods.
    pub latent: Vec<f32>,
    /// The episode ended inside this window by success or failure (no bootstrap).
    pub terminated: bool,
    /// The episode hit its time limit inside this window.
    pub truncated: bool,
    /// The window ended the episode with success.
    pub success: bool,
    pub episode: u64,
    pub actor: u32,
    /// The sending actor process's incarnation ([`rtexpo_ipc::RecordHeader::incarnation`]):
    /// an actor restarted under the same index starts its episodes at 0 again.
    pub incarnation: u32,
    pub policy_version: u64,
    /// A reward window ([`reward_windows`]), not an executed chunk: the critic trains
    /// on it; it is not counted in K and is not a BC example.
    pub critic_only: bool,
}

/// The chunk reward `sum_i gamma^i r_{t+i}` of a window's per-step rewards `r_t, r_{t+1}, ...`
/// (paper, "Training Objective": the reward of the chunk transition
/// `(s_t, a_{t:t+C}, sum_i gamma^i r_{t+i}, s_{t+C})`). Summed from the last step backwards
/// (Horner), so every cutting of the same steps gives the same `f32`.
pub fn chunk_reward<I>(rewards: I, gamma: f32) -> f32
where
    I: IntoIterator<Item = f32>,
    I::IntoIter: DoubleEndedIterator,
{
    rewards
        .into_iter()
        .rev()
        .fold(0.0, |acc, r| r + gamma * acc)
}

/// One executed control step, as [`reward_windows`] needs it: the observation it acted on
/// (the latest one, s_t), its action and reward, and whether a chunk window started there.
#[derive(Debug, Clone, PartialEq)]
pub struct ExecutedStep {
    pub obs: rtexpo_tasks::Observation,
    pub action: Vec<f32>,
    pub reward: f32,
    pub window_start: bool,
}

/// How an episode ended, as [`reward_windows`] needs it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EpisodeEnd {
    pub terminated: bool,
    pub success: bool,
    pub episode: u64,
}

/// The critic-only reward windows of one episode, besides its executed chunks (which are
/// transitions already: no window starts where a chunk window started).
///
/// `steps` is the episode's executed steps in order, `end` the observation after the last.
/// For every step `s` that did not start a chunk window:
///
/// - `cut.every_step`, and the episode lasts `C` more steps: the window `a_{s:s+C}` with reward
///   `sum_i gamma^i r_{s+i}`, the next critic observation `s_{s+C}` and the next base sample's
///   input as a replan at `s + C` would see it (`s_{s+C-d}` and the window's last d actions).
///   It bootstraps unless it ends the episode by termination.
/// - `cut.terminal`, the episode terminated, and the window of up to C steps from `s` reaches
///   the terminal step (paper appendix, "Value function": for Balance the critic is
///   "additionally" trained "on reward windows containing terminal transitions, whose targets
///   consist only of the observed reward"): a terminated window that runs to the end.
pub fn reward_windows(
    steps: &[ExecutedStep],
    end: &rtexpo_tasks::Observation,
    cut: RewardWindows,
    delay: usize,
    exec_horizon: usize,
    gamma: f32,
    how: EpisodeEnd,
) -> Vec<ChunkTransition> {
    let (c, len) = (exec_horizon, steps.len());
    let obs_at = |i: usize| if i < len { &steps[i].obs } else { end };
    (0..len)
        .filter(|&s| !steps[s].window_start)
        .filter_map(|s| {
            let full = s + c <= len;
            let stop = if full && cut.every_step {
                s + c
            } else if s + c >= len && how.terminated && cut.terminal {
                len
            } else {
                return None;
            };
            let ends = stop == len;
            let terminated = ends && how.terminated;
            let action: Vec<f32> = steps[s..stop]
                .iter()
                .flat_map(|x| x.action.clone())
                .collect();
            let reward = chunk_reward(steps[s..stop].iter().map(|x| x.reward), gamma);
            // A terminated window never reads its next base input; give it the end's.
            let (next_policy_obs, next_prefix) = if terminated {
                (end.policy.clone(), Vec::new())
            } else {
                let from = stop.saturating_sub(delay).max(s);
                let prefix = steps[from..stop]
                    .iter()
                    .flat_map(|x| x.action.clone())
                    .collect();
                (obs_at(from).policy.clone(), prefix)
            };
            Some(ChunkTransition {
                policy_obs: steps[s].obs.policy.clone(),
                critic_obs: steps[s].obs.critic.clone(),
                base_action: action.clone(),
                action,
                reward,
                next_critic_obs: obs_at(stop).critic.clone(),
                next_policy_obs,
                next_prefix,
                terminated,
                truncated: ends && !how.terminated,
                success: ends && how.success,
                episode: how.episode,
                critic_only: true,
                ..Default::default()
            })
        })
        .collect()
}

/// [`reward_windows`] of a recorded episode cut with [`from_episode`] (chunk windows start
/// every `exec_horizon` steps). Without the final observation (episode files do not record
/// it) the next observation past the last step is the last recorded one: only a window that
/// ends a truncated episode reads it.
pub fn episode_reward_windows(
    episode: &crate::episodes::Episode,
    cut: RewardWindows,
    delay: usize,
    exec_horizon: usize,
    gamma: f32,
) -> Vec<ChunkTransition> {
    let len = episode.len();
    if !cut.any() || len == 0 {
        return Vec::new();
    }
    let obs = |t: usize| rtexpo_tasks::Observation {
        policy: episode.policy_obs[t].clone(),
        critic: episode.critic_obs[t].clone(),
    };
    let last = obs(len - 1);
    let end = episode.final_obs.as_ref().unwrap_or(&last);
    let steps: Vec<ExecutedStep> = (0..len)
        .map(|t| ExecutedStep {
            obs: obs(t),
            action: episode.actions[t].clone(),
            reward: episode.rewards[t],
            window_start: t % exec_horizon == 0,
        })
        .collect();
    let how = EpisodeEnd {
        terminated: episode.terminated,
        success: episode.success,
        episode: episode.id,
    };
    reward_windows(&steps, end, cut, delay, exec_horizon, gamma, how)
}

/// Cuts a recorded per-step episode into chunk transitions of `exec_horizon` steps with the
/// deployment delay `delay`: the executed and the base window are the recorded actions.
/// A last, shorter window is kept only if it ends the episode by termination.
/// `critic_at_request`: the critic observations are the ones at each chunk's request (d steps
/// before its window), for methods whose selection sees the base policy's delayed observation.
pub fn from_episode(
    episode: &crate::episodes::Episode,
    delay: usize,
    exec_horizon: usize,
    gamma: f32,
    critic_at_request: bool,
) -> Vec<ChunkTransition> {
    let (c, d, len) = (exec_horizon, delay, episode.len());
    let final_obs = episode.final_obs.as_ref();
    let mut out = Vec::new();
    let mut t = 0;
    while t < len {
        let end = (t + c).min(len);
        let last = end == len;
        if last && end - t < c && !episode.terminated {
            break;
        }
        let reward = chunk_reward(episode.rewards[t..end].iter().copied(), gamma);
        // Observations at time `end` (after the window) and `end - d`; past the last recorded
        // step they come from the episode's final observation.
        let at = |i: usize| -> (&[f32], &[f32]) {
            match (i < len, final_obs) {
                (true, _) => (&episode.critic_obs[i], &episode.policy_obs[i]),
                (false, Some(o)) => (&o.critic, &o.policy),
                (false, None) => (&episode.critic_obs[len - 1], &episode.policy_obs[len - 1]),
            }
        };
        let terminated = last && episode.terminated;
        // This chunk was requested d steps before its window (the first one at t = 0, d = 0).
        let own_d = if t == 0 { 0 } else { d.min(t) };
        // The next chunk's request, d steps before `end`. A terminated window never reads its
        // next base input: it gets the end's with no prefix (as the actor's builder and
        // `reward_windows` give it).
        let next_at = if terminated {
            end
        } else {
            end.saturating_sub(d)
        };
        let critic_at = if critic_at_request { t - own_d } else { t };
        let next_critic_at = if critic_at_request { next_at } else { end };
        let next_policy = at(next_at).1.to_vec();
        let next_critic = at(next_critic_at).0.to_vec();
        let own_prefix: Vec<f32> = episode.actions[t - own_d..t]
            .iter()
            .flatten()
            .copied()
            .collect();
        let window: Vec<f32> = episode.actions[t..end].iter().flatten().copied().collect();
        let prefix: Vec<f32> = episode.actions[next_at..end]
            .iter()
            .flatten()
            .copied()
            .collect();
        out.push(ChunkTransition {
            policy_obs: episode.policy_obs[t - own_d].clone(),
            prefix: own_prefix,
            critic_obs: episode.critic_obs[critic_at].clone(),
            action: window.clone(),
            base_action: window,
            reward,
            next_critic_obs: next_critic,
            next_policy_obs: next_policy,
            next_prefix: prefix,
            latent: Vec::new(),
            terminated,
            truncated: last && !episode.terminated,
            success: last && episode.success,
            episode: episode.id,
            actor: 0,
            incarnation: 0,
            policy_version: 0,
            critic_only: false,
        });
        t = end;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episodes::Episode;
    use rtexpo_tasks::Observation;

    fn episode(len: usize, terminated: bool) -> Episode {
        let obs = |t: usize| vec![t as f32];
        Episode {
            id: 3,
            seed: 0,
            policy_obs: (0..len).map(obs).collect(),
            critic_obs: (0..len).map(|t| vec![10.0 + t as f32]).collect(),
            actions: (0..len).map(|t| vec![100.0 + t as f32]).collect(),
            intended: (0..len).map(|t| vec![100.0 + t as f32]).collect(),
            rewards: (0..len)
                .map(|t| if terminated && t + 1 == len { 1.0 } else { 0.0 })
                .collect(),
            final_obs: Some(Observation {
                policy: vec![len as f32],
                critic: vec![10.0 + len as f32],
            }),
            success: terminated,
            terminated,
            scenes: Vec::new(),
        }
    }

    #[test]
    fn windows_tile_the_episode_with_delayed_next_observations() {
        let ts = from_episode(&episode(20, true), 3, 8, 0.5, false);
        assert_eq!(ts.len(), 3);
        assert_eq!(
            ts[0].action,
            (100..108).map(|v| v as f32).collect::<Vec<_>>()
        );
        assert_eq!(ts[0].next_critic_obs, vec![18.0]);
        assert_eq!(ts[0].next_policy_obs, vec![5.0], "s_{{t+C-d}} = s_5");
        assert_eq!(ts[0].next_prefix, vec![105.0, 106.0, 107.0]);
        assert!(ts[0].prefix.is_empty() && ts[0].policy_obs == vec![0.0]);
        assert_eq!(
            ts[1].policy_obs,
            vec![5.0],
            "the second chunk was asked at t = 5"
        );
        assert_eq!(ts[1].prefix, ts[0].next_prefix);
        // The last, shorter window ends the episode with the success reward discounted.
        let last = &ts[2];
        assert_eq!(last.action.len(), 4);
        assert!(last.terminated && last.success);
        assert!((last.reward - 0.5f32.powi(3)).abs() < 1e-6);
    }

    #[test]
    fn critic_observations_at_the_requests_for_the_delayed_methods() {
        let ts = from_episode(&episode(20, true), 3, 8, 0.5, true);
        assert_eq!(ts[0].critic_obs, vec![10.0], "first chunk: asked at t = 0");
        assert_eq!(
            ts[0].next_critic_obs,
            vec![15.0],
            "next chunk asked at t = 5"
        );
        assert_eq!(ts[1].critic_obs, ts[0].next_critic_obs);
    }

    const TERMINAL: RewardWindows = RewardWindows {
        terminal: true,
        every_step: false,
    };
    const EVERY_STEP: RewardWindows = RewardWindows {
        terminal: false,
        every_step: true,
    };

    #[test]
    fn terminal_windows_run_to_the_end_and_skip_chunk_starts() {
        // 20 steps, C = 8: chunk windows start at 0, 8, 16; the last 8 steps are 12..20.
        let ws = episode_reward_windows(&episode(20, true), TERMINAL, 3, 8, 0.5);
        let starts: Vec<f32> = ws.iter().map(|w| w.critic_obs[0] - 10.0).collect();
        assert_eq!(starts, vec![12.0, 13.0, 14.0, 15.0, 17.0, 18.0, 19.0]);
        let first = &ws[0];
        assert_eq!(
            first.action,
            (112..120).map(|v| v as f32).collect::<Vec<_>>()
        );
        assert!((first.reward - 0.5f32.powi(7)).abs() < 1e-6, "gamma^7 r_19");
        assert!(
            ws.iter()
                .all(|w| w.terminated && w.success && w.critic_only)
        );
        assert_eq!(ws[6].action, vec![119.0]);
        assert_eq!(ws[6].next_critic_obs, vec![30.0]);
        assert!(episode_reward_windows(&episode(20, false), TERMINAL, 3, 8, 0.5).is_empty());
        let mut unrecorded = episode(20, true);
        unrecorded.final_obs = None;
        let ws = episode_reward_windows(&unrecorded, TERMINAL, 3, 8, 0.5);
        assert_eq!((ws.len(), ws[6].next_critic_obs.clone()), (7, vec![29.0]));
    }

    #[test]
    fn every_step_windows_bootstrap_from_a_replan_c_steps_later() {
        // 20 steps, C = 8, d = 3: full windows start at 1..=12 except the chunk start 8.
        let ws = episode_reward_windows(&episode(20, false), EVERY_STEP, 3, 8, 0.5);
        let starts: Vec<f32> = ws.iter().map(|w| w.critic_obs[0] - 10.0).collect();
        let expected: Vec<f32> = (1..=12).filter(|s| s % 8 != 0).map(|s| s as f32).collect();
        assert_eq!(starts, expected);
        let w = &ws[0]; // starts at 1
        assert_eq!(w.action, (101..109).map(|v| v as f32).collect::<Vec<_>>());
        assert_eq!(w.next_critic_obs, vec![19.0], "s_{{1+C}}");
        assert_eq!(w.next_policy_obs, vec![6.0], "s_{{1+C-d}}");
        assert_eq!(w.next_prefix, vec![106.0, 107.0, 108.0]);
        assert!(!w.terminated && !w.truncated && w.critic_only && w.reward == 0.0);
        let last = ws.last().unwrap(); // starts at 12, ends the truncated episode
        assert!(last.truncated && !last.terminated);
        assert_eq!(last.next_critic_obs, vec![30.0], "the final observation");
        // With both cuts, a terminated episode adds the shorter windows that reach its end.
        let both = RewardWindows {
            terminal: true,
            every_step: true,
        };
        let ws = episode_reward_windows(&episode(20, true), both, 3, 8, 0.5);
        assert_eq!(
            ws.len(),
            11 + 6,
            "full windows from 1..=12, shorter ones from 13..=19"
        );
        let ending: Vec<_> = ws.iter().filter(|w| w.terminated).collect();
        assert_eq!(
            ending.len(),
            7,
            "the windows from 12..=19 but 16 reach the end"
        );
        assert!(ending.iter().all(|w| w.success && w.next_prefix.is_empty()));
    }

    #[test]
    fn the_chunk_reward_discounts_each_step_by_its_offset() {
        // 1 + 0.5 * 2 + 0.25 * 4 = 3
        assert_eq!(chunk_reward([1.0, 2.0, 4.0], 0.5), 3.0);
        assert_eq!(chunk_reward([0.0, 0.0, 8.0], 0.5), 2.0);
        assert_eq!(chunk_reward(Vec::new(), 0.5), 0.0);
    }

    #[test]
    fn a_truncated_partial_window_is_dropped() {
        let ts = from_episode(&episode(20, false), 3, 8, 0.99, false);
        assert_eq!(ts.len(), 2);
        assert!(!ts[1].terminated && !ts[1].truncated);
    }
}
