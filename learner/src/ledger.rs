//! Which transitions the learner holds: per sending actor incarnation, the sequence numbers
//! stored so far. A transition is admitted once (a resend of one already held is a duplicate
//! and dropped) and acknowledged once it is on disk: the acknowledgement names the highest
//! sequence number up to which every transition of that incarnation is stored, so an actor
//! may forget everything up to it.

use std::collections::{BTreeMap, BTreeSet};

/// One actor process: its index and incarnation ([`rtexpo_ipc::RecordHeader::incarnation`]).
pub type Source = (u32, u32);

#[derive(Debug, Default, Clone)]
struct Held {
    /// Every sequence number `1..=contiguous` is held.
    contiguous: u64,
    /// Held numbers above `contiguous + 1` (after a gap: a record overwritten in the stream's
    /// buffer, to come again as a resend).
    above: BTreeSet<u64>,
    /// The last `contiguous` acknowledged.
    acked: u64,
}

impl Held {
    fn holds(&self, seq: u64) -> bool {
        seq <= self.contiguous || self.above.contains(&seq)
    }

    fn insert(&mut self, seq: u64) {
        if seq == self.contiguous + 1 {
            self.contiguous = seq;
            while self.above.remove(&(self.contiguous + 1)) {
                self.contiguous += 1;
            }
        } else {
            self.above.insert(seq);
        }
    }
}

/// The learner's record of what it holds.
#[derive(Debug, Default, Clone)]
pub struct Ledger {
    held: BTreeMap<Source, Held>,
    stored: u64,
    duplicates: u64,
}

/// What [`Ledger::admit`] decided.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admit {
    /// Not held before: store it.
    New,
    /// The first transition of an incarnation of this actor index not seen before (store
    /// it; the episodes its predecessors left open are closed).
    NewIncarnation,
    /// Already held: drop it.
    Duplicate,
}

impl Ledger {
    /// Records `seq` from `source` unless it is held already.
    pub fn admit(&mut self, source: Source, seq: u64) -> Admit {
        let fresh = !self.held.contains_key(&source);
        let held = self.held.entry(source).or_default();
        if held.holds(seq) {
            self.duplicates += 1;
            return Admit::Duplicate;
        }
        held.insert(seq);
        self.stored += 1;
        if fresh {
            Admit::NewIncarnation
        } else {
            Admit::New
        }
    }

    /// Transitions stored (each counted once).
    pub fn stored(&self) -> u64 {
        self.stored
    }

    /// Resends dropped because they were held already.
    pub fn duplicates(&self) -> u64 {
        self.duplicates
    }

    /// Transitions missing between held ones (gaps to be filled by resends).
    pub fn gaps(&self) -> u64 {
        self.held
            .values()
            .map(|h| h.above.last().map_or(0, |&top| top - h.contiguous) - h.above.len() as u64)
            .sum()
    }

    /// The acknowledgements due since the last call: `(source, contiguous)` for every source
    /// whose contiguous count grew. Call it only once what was admitted is on disk.
    pub fn take_acks(&mut self) -> Vec<(Source, u64)> {
        self.held
            .iter_mut()
            .filter(|(_, h)| h.contiguous > h.acked)
            .map(|(s, h)| {
                h.acked = h.contiguous;
                (*s, h.contiguous)
            })
            .collect()
    }

    /// Every source's acknowledgement as last given (for a periodic repeat: an actor that
    /// missed one, or started listening late, learns where it stands).
    pub fn acks(&self) -> Vec<(Source, u64)> {
        self.held
            .iter()
            .filter(|(_, h)| h.acked > 0)
            .map(|(s, h)| (*s, h.acked))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_sequence_number_is_admitted_once_and_gaps_hold_back_the_ack() {
        let mut l = Ledger::default();
        let s = (0, 7);
        assert_eq!(l.admit(s, 1), Admit::NewIncarnation);
        assert_eq!(l.admit(s, 2), Admit::New);
        assert_eq!(l.admit(s, 4), Admit::New, "3 was overwritten in the stream");
        assert_eq!(l.admit(s, 2), Admit::Duplicate);
        assert_eq!(l.gaps(), 1);
        assert_eq!(
            l.take_acks(),
            vec![(s, 2)],
            "4 is held, 3 is not: ack up to 2"
        );
        assert_eq!(l.take_acks(), vec![], "nothing new");
        assert_eq!(l.admit(s, 3), Admit::New, "the resend fills the gap");
        assert_eq!(l.take_acks(), vec![(s, 4)]);
        assert_eq!(l.admit(s, 4), Admit::Duplicate);
        assert_eq!((l.stored(), l.duplicates(), l.gaps()), (4, 2, 0));
        assert_eq!(
            l.admit((0, 8), 1),
            Admit::NewIncarnation,
            "a restarted actor"
        );
        assert_eq!(l.acks(), vec![(s, 4)]);
    }
}
