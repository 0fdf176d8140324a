//! What the update calls train on: the replay, fed with what the intake thread
//! ([`crate::intake`]) stored and acknowledged, in the order it stored it. A resumed learner
//! rebuilds it from the replay log.

use rtexpo_rollout::ChunkTransition;
use tracing::info;

use crate::ledger::{Admit, Ledger};
use crate::replay::Replay;
use crate::replay_log::Entry;

pub struct Store {
    pub replay: Replay,
    action_dim: usize,
    /// Online transitions when the last episode ended (what makes update calls due).
    pub at_episode_end: u64,
    /// Episodes closed as truncated because their actor was replaced mid-episode.
    pub departed: u64,
}

/// What a placed transition did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Placed {
    /// It did not end an episode.
    Kept,
    /// It ended its episode.
    EndedEpisode,
}

impl Store {
    pub fn new(replay: Replay, action_dim: usize) -> Self {
        Self {
            replay,
            action_dim,
            at_episode_end: 0,
            departed: 0,
        }
    }

    /// Takes back the entries of a resumed log, in their order, as when they first came;
    /// `ledger` records them (the intake goes on from it).
    pub fn restore(&mut self, entries: Vec<Entry>, ledger: &mut Ledger) {
        let n = entries.len();
        for e in entries {
            match ledger.admit((e.t.actor, e.t.incarnation), e.seq) {
                Admit::Duplicate => {}
                admitted => {
                    self.place(admitted, e.t);
                }
            }
        }
        info!(
            transitions = n,
            online_transitions = self.replay.online_len(),
            episodes = self.replay.online_episodes,
            open_episodes = self.replay.open_episodes(),
            "replay restored from its log"
        );
    }

    /// Adds a transition the ledger admitted (not a duplicate) to the replay.
    pub fn place(&mut self, admitted: Admit, t: ChunkTransition) -> Placed {
        if admitted == Admit::NewIncarnation {
            // A new incarnation of an actor index: its predecessor's open episode is over.
            self.departed += self.replay.close_departed(t.actor, t.incarnation) as u64;
        }
        if self.replay.add_online(t, self.action_dim).is_some() {
            self.at_episode_end = self.replay.online_len() as u64;
            Placed::EndedEpisode
        } else {
            Placed::Kept
        }
    }
}
