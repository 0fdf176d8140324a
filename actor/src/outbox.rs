//! The transitions an actor has sent and the learner has not yet acknowledged: kept until an
//! acknowledgement covers them, sent again (under their first sequence number) when a new
//! learner incarnation appears or when no acknowledgement has come for `resend_after`. The
//! learner drops what it holds already, so a resend never duplicates; the bound is an error
//! that names itself, never a silent drop.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use rtexpo_rollout::ChunkTransition;

/// One unacknowledged transition.
pub(crate) struct Pending {
    pub seq: u64,
    /// Its chunk index within its episode (the record header's step).
    pub index: u64,
    pub t: ChunkTransition,
}

pub(crate) struct Outbox {
    pending: VecDeque<Pending>,
    max: usize,
    /// Everything up to this sequence number is acknowledged.
    acked: u64,
    /// The learner incarnation that acknowledged last.
    learner: Option<u64>,
    /// When the oldest pending transition was last sent (or the last acknowledgement came).
    last_progress: Instant,
    resend_after: Duration,
    /// Resends so far.
    pub resent: u64,
}

/// At most this many transitions go out in one resend round (half the learner's stream
/// buffer: a burst never overwrites itself).
pub(crate) const RESEND_WINDOW: usize = 192;

impl Outbox {
    pub(crate) fn new(max: usize, resend_after: Duration) -> Self {
        Self {
            pending: VecDeque::new(),
            max,
            acked: 0,
            learner: None,
            last_progress: Instant::now(),
            resend_after,
            resent: 0,
        }
    }

    /// Keeps a sent transition until it is acknowledged.
    pub(crate) fn push(&mut self, p: Pending) -> Result<()> {
        if self.pending.len() >= self.max {
            bail!(
                "{} transitions are unacknowledged, the limit (--max-unacked): the learner has \
                 stored none for {:.0} s",
                self.pending.len(),
                self.last_progress.elapsed().as_secs_f64()
            );
        }
        if self.pending.is_empty() {
            self.last_progress = Instant::now();
        }
        self.pending.push_back(p);
        Ok(())
    }

    /// The learner `learner` has stored everything up to `upto`; true if it is a learner
    /// incarnation not seen before (a restarted learner: send everything pending again).
    pub(crate) fn ack(&mut self, upto: u64, learner: u64) -> bool {
        let new_learner = self.learner.is_some_and(|l| l != learner);
        self.learner = Some(learner);
        if upto > self.acked {
            self.acked = upto;
            self.last_progress = Instant::now();
        }
        while self.pending.front().is_some_and(|p| p.seq <= self.acked) {
            self.pending.pop_front();
        }
        new_learner
    }

    /// A learner incarnation announced itself (in its progress messages); true if it is a new
    /// one.
    pub(crate) fn learner_seen(&mut self, learner: u64) -> bool {
        let new_learner = self.learner.is_some_and(|l| l != learner);
        self.learner = Some(learner);
        new_learner
    }

    /// The transitions to send again now: the oldest [`RESEND_WINDOW`] if `now` is true or no
    /// acknowledgement has come for `resend_after`.
    pub(crate) fn due(&mut self, now: bool) -> impl Iterator<Item = &Pending> {
        let stalled = self.last_progress.elapsed() >= self.resend_after;
        let n = if (now || stalled) && !self.pending.is_empty() {
            self.last_progress = Instant::now();
            self.pending.len().min(RESEND_WINDOW)
        } else {
            0
        };
        self.resent += n as u64;
        self.pending.iter().take(n)
    }

    /// Transitions unacknowledged.
    pub(crate) fn len(&self) -> usize {
        self.pending.len()
    }

    /// The highest sequence number acknowledged.
    pub(crate) fn acked(&self) -> u64 {
        self.acked
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pending(seq: u64) -> Pending {
        Pending {
            seq,
            index: seq,
            t: ChunkTransition::default(),
        }
    }

    #[test]
    fn acknowledged_transitions_are_forgotten_and_a_new_learner_gets_the_rest() {
        let mut o = Outbox::new(3, Duration::from_secs(3600));
        for s in 1..=3 {
            o.push(pending(s)).unwrap();
        }
        let err = o.push(pending(4)).unwrap_err().to_string();
        assert!(err.contains("--max-unacked"), "{err}");
        assert_eq!(o.due(false).count(), 0, "not stalled yet");
        assert!(!o.ack(1, 10), "the first learner seen");
        assert_eq!((o.len(), o.acked()), (2, 1));
        assert!(o.ack(1, 11), "another learner incarnation");
        let again: Vec<u64> = o.due(true).map(|p| p.seq).collect();
        assert_eq!(again, vec![2, 3]);
        assert_eq!(o.resent, 2);
        o.ack(3, 11);
        assert_eq!(o.len(), 0);
        let mut o = Outbox::new(10, Duration::ZERO);
        o.push(pending(1)).unwrap();
        assert_eq!(o.due(false).count(), 1, "stalled: resend");
    }
}
