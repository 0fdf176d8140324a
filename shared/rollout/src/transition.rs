//! Chunk-level transitions: one per executed chunk (paper, "Training Objective"). The actor
//! publishes them; the learner's replay holds them; demonstrations are cut into them with
//! [`from_episode`] so both kinds of data look alike.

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
    pub policy_version: u64,
    /// A terminal reward window ([`terminal_windows`]), not an executed chunk: the critic trains
    /// on it; it is not counted in K and is not a BC example.
    pub critic_only: bool,
}

/// One executed control step, as [`terminal_windows`] needs it: the observation it acted on
/// (the latest one, s_t), its action and reward, and whether a chunk window started there.
#[derive(Debug, Clone, PartialEq)]
pub struct ExecutedStep {
    pub obs: rtexpo_tasks::Observation,
    pub action: Vec<f32>,
    pub reward: f32,
    pub window_start: bool,
}

/// The terminal reward windows of a terminated episode (paper appendix, "Value function": for
/// Balance the critic is "additionally" trained "on reward windows containing terminal
/// transitions, whose targets consist only of the observed reward").
///
/// `tail` is the episode's last steps in order (at most C are used), `end` the observation after
/// the last. Every window that starts at one of the last C steps and runs to the episode's end
/// becomes a terminated transition with reward `sum_i gamma^i r_{s+i}`, except the windows that
/// start where a chunk window started (those are transitions already). Their target is their
/// reward alone: a terminated transition does not bootstrap.
pub fn terminal_windows(
    tail: &[ExecutedStep],
    end: &rtexpo_tasks::Observation,
    exec_horizon: usize,
    gamma: f32,
    success: bool,
    episode: u64,
) -> Vec<ChunkTransition> {
    let tail = &tail[tail.len().saturating_sub(exec_horizon)..];
    (0..tail.len())
        .filter(|&s| !tail[s].window_start)
        .map(|s| {
            let action: Vec<f32> = tail[s..].iter().flat_map(|x| x.action.clone()).collect();
            ChunkTransition {
                policy_obs: tail[s].obs.policy.clone(),
                critic_obs: tail[s].obs.critic.clone(),
                base_action: action.clone(),
                action,
                reward: tail[s..]
                    .iter()
                    .rev()
                    .fold(0.0, |acc, x| x.reward + gamma * acc),
                next_critic_obs: end.critic.clone(),
                next_policy_obs: end.policy.clone(),
                terminated: true,
                success,
                episode,
                critic_only: true,
                ..Default::default()
            }
        })
        .collect()
}

/// [`terminal_windows`] of a recorded episode cut with [`from_episode`] (windows starting every
/// `exec_horizon` steps); none if it did not terminate. Without the final observation (episode
/// files do not record it) the windows' next observation is the last recorded one: a
/// terminated window never reads it.
pub fn episode_terminal_windows(
    episode: &crate::episodes::Episode,
    exec_horizon: usize,
    gamma: f32,
) -> Vec<ChunkTransition> {
    let len = episode.len();
    if !episode.terminated || len == 0 {
        return Vec::new();
    }
    let last = rtexpo_tasks::Observation {
        policy: episode.policy_obs[len - 1].clone(),
        critic: episode.critic_obs[len - 1].clone(),
    };
    let end = episode.final_obs.as_ref().unwrap_or(&last);
    let from = len.saturating_sub(exec_horizon);
    let tail: Vec<ExecutedStep> = (from..len)
        .map(|t| ExecutedStep {
            obs: rtexpo_tasks::Observation {
                policy: episode.policy_obs[t].clone(),
                critic: episode.critic_obs[t].clone(),
            },
            action: episode.actions[t].clone(),
            reward: episode.rewards[t],
            window_start: t % exec_horizon == 0,
        })
        .collect();
    terminal_windows(&tail, end, exec_horizon, gamma, episode.success, episode.id)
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
        let reward = (t..end)
            .rev()
            .fold(0.0, |acc, i| episode.rewards[i] + gamma * acc);
        // Observations at time `end` (after the window) and `end - d`; past the last recorded
        // step they come from the episode's final observation.
        let at = |i: usize| -> (&[f32], &[f32]) {
            match (i < len, final_obs) {
                (true, _) => (&episode.critic_obs[i], &episode.policy_obs[i]),
                (false, Some(o)) => (&o.critic, &o.policy),
                (false, None) => (&episode.critic_obs[len - 1], &episode.policy_obs[len - 1]),
            }
        };
        let next_policy = at(end.saturating_sub(d)).1.to_vec();
        // This chunk was requested d steps before its window (the first one at t = 0, d = 0).
        let own_d = if t == 0 { 0 } else { d.min(t) };
        let (critic_at, next_critic_at) = if critic_at_request {
            (t - own_d, end.saturating_sub(d))
        } else {
            (t, end)
        };
        let next_critic = at(next_critic_at).0.to_vec();
        let own_prefix: Vec<f32> = episode.actions[t - own_d..t]
            .iter()
            .flatten()
            .copied()
            .collect();
        let window: Vec<f32> = episode.actions[t..end].iter().flatten().copied().collect();
        let prefix: Vec<f32> = episode.actions[end.saturating_sub(d)..end]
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
            terminated: last && episode.terminated,
            truncated: last && !episode.terminated,
            success: last && episode.success,
            episode: episode.id,
            actor: 0,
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

    #[test]
    fn terminal_windows_run_to_the_end_and_skip_chunk_starts() {
        // 20 steps, C = 8: chunk windows start at 0, 8, 16; the last 8 steps are 12..20.
        let ws = episode_terminal_windows(&episode(20, true), 8, 0.5);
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
        assert!(episode_terminal_windows(&episode(20, false), 8, 0.5).is_empty());
        let mut unrecorded = episode(20, true);
        unrecorded.final_obs = None;
        let ws = episode_terminal_windows(&unrecorded, 8, 0.5);
        assert_eq!((ws.len(), ws[6].next_critic_obs.clone()), (7, vec![29.0]));
    }

    #[test]
    fn a_truncated_partial_window_is_dropped() {
        let ts = from_episode(&episode(20, false), 3, 8, 0.99, false);
        assert_eq!(ts.len(), 2);
        assert!(!ts[1].terminated && !ts[1].truncated);
    }
}
