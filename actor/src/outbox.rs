//! The transitions an actor has sent and the learner has not yet acknowledged: kept until an
//! acknowledgement covers them, sent again (under their first sequence number) when a new
//! learner incarnation appears or when no acknowledgement has come for `resend_after`. The
//! learner drops what it holds already, so a resend never duplicates; the bound is an error
//! that names itself, never a silent drop.
//!
//! A resend goes in rounds of at most [`RESEND_WINDOW`]. The stream is first in, first out, so
//! once the learner acknowledges a round's last transition it has seen every transition first
//! sent before the round: one of those still unacknowledged was lost, and the next round goes
//! at once (not after another `resend_after`). A burst the learner could not keep up with
//! (a stream buffer overwritten while it was busy) is so sent again at the pace of its
//! acknowledgements.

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
    /// When the last acknowledgement that covered something came (or the outbox filled).
    last_ack: Instant,
    resend_after: Duration,
    /// The resend round in flight: its last sequence number and the newest one sent before it.
    round: Option<(u64, u64)>,
    /// The last round was acknowledged and older transitions are still missing: send the next.
    next_round: bool,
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
            last_ack: Instant::now(),
            resend_after,
            round: None,
            next_round: false,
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
            self.last_ack = Instant::now();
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
            self.last_ack = Instant::now();
        }
        while self.pending.front().is_some_and(|p| p.seq <= self.acked) {
            self.pending.pop_front();
        }
        if let Some((last, newest)) = self.round
            && self.acked >= last
        {
            self.round = None;
            self.next_round = self.pending.front().is_some_and(|p| p.seq <= newest);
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

    /// The transitions to send again now: the oldest [`RESEND_WINDOW`] if `now` is true, the
    /// last round was acknowledged with older ones still missing, or no acknowledgement has
    /// come for `resend_after`.
    pub(crate) fn due(&mut self, now: bool) -> impl Iterator<Item = &Pending> {
        let stalled = self.last_progress.elapsed() >= self.resend_after;
        let next = std::mem::take(&mut self.next_round);
        let n = if (now || next || stalled) && !self.pending.is_empty() {
            self.last_progress = Instant::now();
            let n = self.pending.len().min(RESEND_WINDOW);
            let newest = self.pending.back().map_or(0, |p| p.seq);
            self.round = Some((self.pending[n - 1].seq, newest));
            n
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

    /// Time since the last acknowledgement that covered something (or since the outbox was
    /// last empty).
    pub(crate) fn since_ack(&self) -> Duration {
        self.last_ack.elapsed()
    }

    /// The end of training: nothing new is sent, so whatever stays unacknowledged for
    /// `resend_after` (if that is sooner than before) was lost and goes again; the wait for
    /// acknowledgements ([`Outbox::since_ack`]) starts now.
    pub(crate) fn finishing(&mut self, resend_after: Duration) {
        self.resend_after = self.resend_after.min(resend_after);
        self.last_ack = Instant::now();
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

    #[test]
    fn once_a_round_is_acknowledged_the_next_goes_at_once_while_older_ones_are_missing() {
        let mut o = Outbox::new(10_000, Duration::from_secs(3600));
        let total = 2 * RESEND_WINDOW as u64 + 10;
        for s in 1..=total {
            o.push(pending(s)).unwrap();
        }
        // 1 reached the learner, 2.. were overwritten in its buffer
        o.ack(1, 10);
        let first: Vec<u64> = o.due(true).map(|p| p.seq).collect();
        assert_eq!(first.len(), RESEND_WINDOW);
        assert_eq!(o.due(false).count(), 0, "the round is in flight");
        o.ack(1 + RESEND_WINDOW as u64, 10);
        let second: Vec<u64> = o.due(false).map(|p| p.seq).collect();
        assert_eq!(
            second[0],
            2 + RESEND_WINDOW as u64,
            "the next round, not a stall later"
        );
        // a transition sent after the round started is not taken for lost
        o.push(pending(total + 1)).unwrap();
        o.ack(total, 10);
        assert_eq!(o.len(), 1);
        assert_eq!(
            o.due(false).count(),
            0,
            "only the new one is pending: wait for its ack"
        );
    }
}
