//! What the learner holds of the actors' transitions: the replay, the ledger of sequence
//! numbers (nothing stored twice) and, with a state folder, the replay log on disk (nothing
//! acknowledged before it is synced). A resumed learner rebuilds all three from the log.

use anyhow::Result;
use rtexpo_rollout::ChunkTransition;
use tracing::info;

use crate::ledger::{Admit, Ledger, Source};
use crate::replay::Replay;
use crate::replay_log::{Entry, ReplayLog};

pub struct Store {
    pub replay: Replay,
    pub ledger: Ledger,
    log: Option<ReplayLog>,
    action_dim: usize,
    /// Online transitions when the last episode ended (what makes update calls due).
    pub at_episode_end: u64,
    /// Episodes closed as truncated because their actor was replaced mid-episode.
    pub departed: u64,
}

/// What became of one received transition.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stored {
    /// Stored; it did not end an episode.
    Kept,
    /// Stored, and it ended its episode.
    EndedEpisode,
    /// Held already (a resend): dropped.
    Duplicate,
}

impl Store {
    pub fn new(replay: Replay, action_dim: usize, log: Option<ReplayLog>) -> Self {
        Self {
            replay,
            ledger: Ledger::default(),
            log,
            action_dim,
            at_episode_end: 0,
            departed: 0,
        }
    }

    /// Takes back the entries of a resumed log, in their order, as when they first came.
    pub fn restore(&mut self, entries: Vec<Entry>) {
        let n = entries.len();
        for e in entries {
            self.keep(e.seq, e.t);
        }
        info!(
            transitions = n,
            online_transitions = self.replay.online_len(),
            episodes = self.replay.online_episodes,
            open_episodes = self.replay.open_episodes(),
            "replay restored from its log"
        );
    }

    /// Stores `t`, sequence number `seq` of its actor incarnation, unless it is held already.
    pub fn admit(&mut self, seq: u64, t: ChunkTransition) -> Result<Stored> {
        let source: Source = (t.actor, t.incarnation);
        let admitted = self.ledger.admit(source, seq);
        if admitted == Admit::Duplicate {
            return Ok(Stored::Duplicate);
        }
        if let Some(log) = &mut self.log {
            log.append(seq, &t)?;
        }
        Ok(self.place(admitted, t))
    }

    /// [`Self::admit`] of an entry that is on disk already.
    fn keep(&mut self, seq: u64, t: ChunkTransition) -> Stored {
        match self.ledger.admit((t.actor, t.incarnation), seq) {
            Admit::Duplicate => Stored::Duplicate,
            admitted => self.place(admitted, t),
        }
    }

    fn place(&mut self, admitted: Admit, t: ChunkTransition) -> Stored {
        if admitted == Admit::NewIncarnation {
            // A new incarnation of an actor index: its predecessor's open episode is over.
            self.departed += self.replay.close_departed(t.actor, t.incarnation) as u64;
        }
        if self.replay.add_online(t, self.action_dim).is_some() {
            self.at_episode_end = self.replay.online_len() as u64;
            Stored::EndedEpisode
        } else {
            Stored::Kept
        }
    }

    /// Makes what was stored durable (syncs the log) and returns the acknowledgements now due.
    pub fn sync(&mut self) -> Result<Vec<(Source, u64)>> {
        if let Some(log) = &mut self.log {
            log.sync()?;
        }
        Ok(self.ledger.take_acks())
    }

    /// True if stored transitions are written to a log on disk.
    pub fn durable(&self) -> bool {
        self.log.is_some()
    }
}
