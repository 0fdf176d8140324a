//! The transition record on the `transitions` stream: the one place its layout is declared.
//! One record per executed chunk ([`ChunkTransition`]); episode, chunk index and policy
//! version travel in the record header ([`RecordMeta`]), the flags below in `flags`.

use crate::ChunkTransition;
use crate::dims::AgentDims;
use anyhow::{Result, anyhow, ensure};
use rtexpo_ipc::{RecordLayout, RecordMeta, RecordPublisher, RecordRef};

/// Layout id of transitions on their stream.
pub const LAYOUT_ID: u32 = 1;
/// `flags` bits.
pub const TERMINATED: u32 = 1;
pub const TRUNCATED: u32 = 2;
pub const SUCCESS: u32 = 4;
/// A terminal reward window ([`ChunkTransition::critic_only`]).
pub const CRITIC_ONLY: u32 = 8;

/// Segments, in order.
const SEGMENTS: [&str; 11] = [
    "policy_obs",
    "prefix",
    "critic_obs",
    "action",
    "base_action",
    "reward",
    "next_critic_obs",
    "next_policy_obs",
    "next_prefix",
    "chunk_index",
    "latent",
];

/// Encodes and decodes transitions of one run's sizes.
#[derive(Debug, Clone)]
pub struct TransitionWire {
    pub layout: RecordLayout,
    pub action_dim: usize,
}

impl TransitionWire {
    pub fn new(dims: &AgentDims) -> Self {
        let (a, p, o) = (dims.action_dim, dims.policy_obs_dim, dims.critic_obs_dim);
        let prefix = dims.horizon * a;
        let window = dims.window_dim();
        let layout = RecordLayout::new(LAYOUT_ID, "transition")
            .exact(SEGMENTS[0], p)
            .up_to(SEGMENTS[1], prefix)
            .exact(SEGMENTS[2], o)
            .up_to(SEGMENTS[3], window)
            .up_to(SEGMENTS[4], window)
            .exact(SEGMENTS[5], 1)
            .exact(SEGMENTS[6], o)
            .exact(SEGMENTS[7], p)
            .up_to(SEGMENTS[8], prefix)
            .exact(SEGMENTS[9], 1)
            .up_to(SEGMENTS[10], a);
        Self {
            layout,
            action_dim: a,
        }
    }

    /// Publishes `t` (chunk `index` of its episode); returns its sequence number.
    pub fn publish(
        &self,
        publisher: &mut RecordPublisher,
        t: &ChunkTransition,
        index: u64,
    ) -> Result<u64> {
        self.send(publisher, t, index, None)
    }

    /// Sends `t` again under its first sequence number `seq` (unacknowledged by the learner).
    pub fn republish(
        &self,
        publisher: &mut RecordPublisher,
        t: &ChunkTransition,
        index: u64,
        seq: u64,
    ) -> Result<u64> {
        self.send(publisher, t, index, Some(seq))
    }

    fn send(
        &self,
        publisher: &mut RecordPublisher,
        t: &ChunkTransition,
        index: u64,
        again: Option<u64>,
    ) -> Result<u64> {
        let bit = |on: bool, b: u32| if on { b } else { 0 };
        let flags = bit(t.terminated, TERMINATED)
            | bit(t.truncated, TRUNCATED)
            | bit(t.success, SUCCESS)
            | bit(t.critic_only, CRITIC_ONLY);
        let meta = RecordMeta {
            episode: t.episode,
            step: index,
            policy_version: t.policy_version,
            flags,
        };
        let reward = [t.reward];
        let idx = [index as f32];
        let segments: [&[f32]; 11] = [
            &t.policy_obs,
            &t.prefix,
            &t.critic_obs,
            &t.action,
            &t.base_action,
            &reward,
            &t.next_critic_obs,
            &t.next_policy_obs,
            &t.next_prefix,
            &idx,
            &t.latent,
        ];
        match again {
            None => publisher.publish(&self.layout, &meta, &segments),
            Some(seq) => publisher
                .republish(&self.layout, &meta, &segments, seq)
                .map(|_| seq),
        }
        .map_err(|e| anyhow!("publishing a transition: {e}"))
    }

    /// Decodes a received record (already validated against the layout by the subscriber).
    pub fn decode(&self, r: RecordRef<'_>, action_dim: usize) -> Result<ChunkTransition> {
        ensure!(
            r.header.layout == LAYOUT_ID,
            "record layout {} is not a transition",
            r.header.layout
        );
        let seg = |i: usize| r.segment(i).to_vec();
        let t = ChunkTransition {
            policy_obs: seg(0),
            prefix: seg(1),
            critic_obs: seg(2),
            action: seg(3),
            base_action: seg(4),
            reward: r.segment(5)[0],
            next_critic_obs: seg(6),
            next_policy_obs: seg(7),
            next_prefix: seg(8),
            latent: seg(10),
            terminated: r.header.flags & TERMINATED != 0,
            truncated: r.header.flags & TRUNCATED != 0,
            success: r.header.flags & SUCCESS != 0,
            critic_only: r.header.flags & CRITIC_ONLY != 0,
            episode: r.header.episode,
            actor: r.sender().index(),
            incarnation: r.header.incarnation,
            policy_version: r.header.msg.policy_version,
        };
        for (name, v) in [
            ("prefix", &t.prefix),
            ("action", &t.action),
            ("base_action", &t.base_action),
            ("next_prefix", &t.next_prefix),
        ] {
            ensure!(
                v.len() % action_dim == 0,
                "transition {name} has {} values, not whole actions of {action_dim}",
                v.len()
            );
        }
        ensure!(
            t.action.len() == t.base_action.len() && !t.action.is_empty(),
            "transition action ({}) and base action ({}) differ in length or are empty",
            t.action.len(),
            t.base_action.len()
        );
        Ok(t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rtexpo_ipc::{Ipc, SenderId, names, remove_domain};

    #[test]
    fn a_transition_crosses_the_record_stream_unchanged() {
        let prefix = format!("rtxwire{}_", std::process::id());
        let dims = AgentDims {
            critic_obs_dim: 4,
            policy_obs_dim: 3,
            action_dim: 2,
            horizon: 6,
            exec_horizon: 3,
            delay: 2,
        };
        let wire = TransitionWire::new(&dims);
        {
            let ipc = Ipc::new("wire", Some(&prefix))
                .unwrap()
                .with_sender(SenderId::actor(3));
            let mut sub = ipc.record_subscriber(names::TRANSITIONS).unwrap();
            sub.expect(wire.layout.clone());
            let mut publ = ipc
                .record_publisher(names::TRANSITIONS)
                .unwrap()
                .with_incarnation(41);
            let t = ChunkTransition {
                policy_obs: vec![1.0, 2.0, 3.0],
                prefix: vec![0.5; 4],
                critic_obs: vec![4.0; 4],
                action: vec![0.1; 6],
                base_action: vec![0.2; 6],
                reward: 0.9,
                next_critic_obs: vec![5.0; 4],
                next_policy_obs: vec![6.0; 3],
                next_prefix: vec![0.7; 4],
                latent: vec![0.3, -0.3],
                terminated: true,
                truncated: false,
                success: true,
                episode: 11,
                actor: 3,
                incarnation: 41,
                policy_version: 7,
                critic_only: true,
            };
            assert_eq!(wire.publish(&mut publ, &t, 2).unwrap(), 1);
            sub.wait(std::time::Duration::from_secs(1)).unwrap();
            let r = sub.try_recv().unwrap().expect("a record");
            assert_eq!(wire.decode(r.as_ref(), 2).unwrap(), t);
            // A resend keeps its sequence number; a number never sent is refused.
            assert_eq!(wire.republish(&mut publ, &t, 2, 1).unwrap(), 1);
            sub.wait(std::time::Duration::from_secs(1)).unwrap();
            assert_eq!(
                sub.try_recv().unwrap().expect("the resend").header.msg.seq,
                1
            );
            assert!(wire.republish(&mut publ, &t, 2, 5).is_err());
            // A transition that breaks the layout is refused before it is sent.
            let mut bad = t.clone();
            bad.critic_obs.push(1.0);
            assert!(wire.publish(&mut publ, &bad, 3).is_err());
        }
        let _ = remove_domain(&prefix);
    }
}
