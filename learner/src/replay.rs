//! The replay buffer: chunk transitions from the demonstrations and from the actors, the
//! minibatches of an update call, and the BC examples of successful episodes.

use std::collections::HashMap;

use rand::Rng;
#[cfg(test)]
use rand::SeedableRng;
use rand::seq::index::sample;
use rtexpo_config::PriorData;
use rtexpo_nets::Normalizer;
use rtexpo_nets::bc::BcBatch;
use rtexpo_rollout::ChunkTransition;

/// Every transition, and which of them the critic and the base policy train on.
pub struct Replay {
    all: Vec<ChunkTransition>,
    /// Indices the critic trains on from the demonstrations / from the actors (truncated
    /// partial windows are left out: their window is shorter than C and they bootstrap).
    demo_pool: Vec<usize>,
    online_pool: Vec<usize>,
    /// Finished episodes BC learns from: transition indices in chunk order.
    bc_episodes: Vec<Vec<usize>>,
    /// Online episodes still running, by (actor, incarnation, episode).
    open: HashMap<(u32, u32, u64), Vec<usize>>,
    exec_horizon: usize,
    success_only: bool,
    /// Reward windows among the online pool (not counted as online transitions).
    online_windows: usize,
    pub online_episodes: u64,
    pub online_successes: u64,
}

impl Replay {
    pub fn new(exec_horizon: usize, success_only: bool) -> Self {
        Self {
            all: Vec::new(),
            demo_pool: Vec::new(),
            online_pool: Vec::new(),
            bc_episodes: Vec::new(),
            open: HashMap::new(),
            exec_horizon,
            success_only,
            online_windows: 0,
            online_episodes: 0,
            online_successes: 0,
        }
    }

    /// Online transitions received (executed chunks the critic trains on; what K counts).
    pub fn online_len(&self) -> usize {
        self.online_pool.len() - self.online_windows
    }

    /// Online reward windows received (critic-only).
    pub fn online_windows(&self) -> usize {
        self.online_windows
    }

    pub fn demo_len(&self) -> usize {
        self.demo_pool.len()
    }

    pub fn bc_episodes(&self) -> usize {
        self.bc_episodes.len()
    }

    pub fn get(&self, i: usize) -> &ChunkTransition {
        &self.all[i]
    }

    fn trainable(&self, t: &ChunkTransition, a: usize) -> bool {
        t.action.len() == self.exec_horizon * a || t.terminated
    }

    /// Adds one demonstration episode (its transitions in order, then any reward windows).
    pub fn add_demo_episode(&mut self, ts: Vec<ChunkTransition>, action_dim: usize) {
        let success = ts
            .iter()
            .rev()
            .find(|t| !t.critic_only)
            .is_some_and(|t| t.success);
        let mut idx = Vec::new();
        for t in ts {
            if self.trainable(&t, action_dim) {
                self.demo_pool.push(self.all.len());
            }
            if !t.critic_only {
                idx.push(self.all.len());
            }
            self.all.push(t);
        }
        if success || !self.success_only {
            self.bc_episodes.push(idx);
        }
    }

    /// Adds one online transition; returns `Some(success)` when it ended its episode. A
    /// reward window goes to the critic's pool only.
    pub fn add_online(&mut self, t: ChunkTransition, action_dim: usize) -> Option<bool> {
        let i = self.all.len();
        if t.critic_only {
            self.online_pool.push(i);
            self.online_windows += 1;
            self.all.push(t);
            return None;
        }
        let key = (t.actor, t.incarnation, t.episode);
        let end = t.terminated || t.truncated;
        let success = t.success;
        if self.trainable(&t, action_dim) {
            self.online_pool.push(i);
        }
        self.all.push(t);
        self.open.entry(key).or_default().push(i);
        if !end {
            return None;
        }
        let episode = self.open.remove(&key).unwrap_or_default();
        self.online_episodes += 1;
        self.online_successes += success as u64;
        if success || !self.success_only {
            self.bc_episodes.push(episode);
        }
        Some(success)
    }

    /// Closes every open episode of actor `actor` from an incarnation other than `current`
    /// (a process that died mid-episode and was replaced) as truncated: it counts as an
    /// unsuccessful episode and, like any truncated window, its last transition bootstraps.
    /// Returns how many were closed.
    pub fn close_departed(&mut self, actor: u32, current: u32) -> usize {
        let gone: Vec<_> = self
            .open
            .keys()
            .filter(|(a, inc, _)| *a == actor && *inc != current)
            .copied()
            .collect();
        for key in &gone {
            let episode = self.open.remove(key).unwrap_or_default();
            self.online_episodes += 1;
            if !self.success_only {
                self.bc_episodes.push(episode);
            }
        }
        gone.len()
    }

    /// Episodes still open (their last window not received yet).
    pub fn open_episodes(&self) -> usize {
        self.open.len()
    }

    /// `count` disjoint minibatches of `batch` indices for the critic steps of one update
    /// call. Seeded-in-buffer: drawn from demos and online data alike; half of each batch:
    /// half from each. Disjoint as long as the pool is large enough (else with replacement).
    pub fn critic_batches(
        &self,
        mode: PriorData,
        count: usize,
        batch: usize,
        rng: &mut impl Rng,
    ) -> Vec<Vec<usize>> {
        let draw = |pool_len: usize, n: usize, rng: &mut dyn rand::RngCore| -> Vec<usize> {
            if pool_len >= n {
                sample(rng, pool_len, n).into_vec()
            } else {
                (0..n).map(|_| rng.random_range(0..pool_len)).collect()
            }
        };
        let mut out = vec![Vec::with_capacity(batch); count];
        match mode {
            PriorData::SeededInBuffer => {
                let (d, o) = (self.demo_pool.len(), self.online_pool.len());
                let picks = draw(d + o, count * batch, rng);
                for (k, p) in picks.into_iter().enumerate() {
                    let i = if p < d {
                        self.demo_pool[p]
                    } else {
                        self.online_pool[p - d]
                    };
                    out[k / batch].push(i);
                }
            }
            PriorData::HalfOfEachBatch => {
                let half = batch / 2;
                let demo = draw(self.demo_pool.len(), count * half, rng);
                let online_pool = if self.online_pool.is_empty() {
                    &self.demo_pool
                } else {
                    &self.online_pool
                };
                let online = draw(online_pool.len(), count * (batch - half), rng);
                for (k, mb) in out.iter_mut().enumerate() {
                    mb.extend(
                        demo[k * half..(k + 1) * half]
                            .iter()
                            .map(|&p| self.demo_pool[p]),
                    );
                    let h = batch - half;
                    mb.extend(online[k * h..(k + 1) * h].iter().map(|&p| online_pool[p]));
                }
            }
        }
        out
    }

    /// A prefix-conditioned BC batch from the BC episodes: the base policy's input of a
    /// recorded chunk (its delayed observation and prefix; d = 0 for the first chunk of an
    /// episode) and the H actions that followed, in normalized space; positions past the
    /// episode's end are masked and hold the mean action (0).
    ///
    /// Offline pretraining (`rtexpo pretrain`, `ChunkDataset::batch`) builds its examples
    /// differently on purpose: from per-step episodes, at every step, with d drawn from
    /// `U{0..d_max}` (training-time RTC) and the last action repeated past the end. Here the
    /// examples are the chunks the deployment executed, with the d they ran with.
    pub fn bc_batch(
        &self,
        batch: usize,
        horizon: usize,
        action_dim: usize,
        norm: &Normalizer,
        use_prefix: bool,
        rng: &mut impl Rng,
    ) -> Option<BcBatch> {
        if self.bc_episodes.is_empty() {
            return None;
        }
        let (h, a) = (horizon, action_dim);
        let mut out = BcBatch::default();
        for _ in 0..batch {
            let ep = &self.bc_episodes[rng.random_range(0..self.bc_episodes.len())];
            let k = rng.random_range(0..ep.len());
            let first = &self.all[ep[k]];
            let mut obs = first.policy_obs.clone();
            norm.obs(&mut obs);
            let mut actions: Vec<f32> = first.prefix.clone();
            for &j in &ep[k..] {
                if actions.len() >= h * a {
                    break;
                }
                actions.extend_from_slice(&self.all[j].action);
            }
            actions.truncate(h * a);
            let filled = actions.len() / a;
            norm.action.normalize(&mut actions);
            actions.resize(h * a, 0.0);
            out.obs.extend(obs);
            out.actions.extend(actions);
            out.valid
                .extend((0..h).map(|i| if i < filled { 1.0 } else { 0.0 }));
            // Without prefix inpainting the whole chunk (prefix included) is the target.
            out.prefix_len.push(if use_prefix {
                first.prefix.len() / a
            } else {
                0
            });
        }
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(k: usize, len: usize, end: bool, success: bool) -> ChunkTransition {
        ChunkTransition {
            policy_obs: vec![k as f32; 2],
            prefix: if k == 0 { vec![] } else { vec![-1.0] },
            action: vec![k as f32; len],
            base_action: vec![k as f32; len],
            terminated: end && success,
            truncated: end && !success,
            success,
            episode: 1,
            ..Default::default()
        }
    }

    #[test]
    fn batches_are_disjoint_and_bc_chunks_follow_the_episode() {
        let mut r = Replay::new(2, true);
        r.add_demo_episode((0..6).map(|k| t(k, 2, k == 5, k == 5)).collect(), 1);
        assert_eq!(r.bc_episodes(), 1);
        // A failed online episode ending in a truncated partial window: not for BC, and the
        // partial window is not trained on.
        for k in 0..3 {
            assert_eq!(
                r.add_online(t(k, if k == 2 { 1 } else { 2 }, k == 2, false), 1)
                    .is_some(),
                k == 2
            );
        }
        assert_eq!((r.online_len(), r.bc_episodes()), (2, 1));
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let b = r.critic_batches(PriorData::SeededInBuffer, 2, 4, &mut rng);
        let mut all: Vec<usize> = b.concat();
        all.sort();
        all.dedup();
        assert_eq!(
            all.len(),
            8,
            "two disjoint minibatches of 4 from 8 trainable"
        );
        let norm = Normalizer {
            obs: rtexpo_nets::Stats::identity(2),
            action: rtexpo_nets::Stats::identity(1),
        };
        let bc = r.bc_batch(16, 4, 1, &norm, true, &mut rng).unwrap();
        for i in 0..16 {
            let d = bc.prefix_len[i];
            let first = bc.obs[2 * i];
            let acts = &bc.actions[4 * i..4 * i + 4];
            let valid = &bc.valid[4 * i..4 * i + 4];
            // prefix, then this chunk's window, then the next one's, until H = 4
            let k = first;
            assert_eq!(d, if k == 0.0 { 0 } else { 1 });
            if d == 1 {
                assert_eq!(acts[0], -1.0);
            }
            assert_eq!(acts[d], k);
            let filled = valid.iter().filter(|&&v| v == 1.0).count();
            assert!(filled >= d + 2 || k == 5.0, "{acts:?} {valid:?}");
        }
    }

    #[test]
    fn terminal_windows_train_the_critic_only() {
        let mut r = Replay::new(2, true);
        let window = |k| ChunkTransition {
            critic_only: true,
            ..t(k, 2, true, true)
        };
        let mut demo: Vec<ChunkTransition> = (0..3).map(|k| t(k, 2, k == 2, k == 2)).collect();
        demo.push(window(9));
        r.add_demo_episode(demo, 1);
        assert_eq!((r.demo_len(), r.bc_episodes()), (4, 1));
        assert_eq!(r.bc_episodes[0], vec![0, 1, 2], "the window is no BC chunk");
        assert!(r.add_online(t(0, 2, false, false), 1).is_none());
        assert!(
            r.add_online(window(1), 1).is_none(),
            "a window ends no episode"
        );
        assert_eq!(r.add_online(t(1, 2, true, true), 1), Some(true));
        assert_eq!(
            (r.online_len(), r.online_windows(), r.online_episodes),
            (2, 1, 1)
        );
        assert_eq!(r.bc_episodes[1].len(), 2);
    }
}
