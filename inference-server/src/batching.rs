//! When to stop gathering requests and run the batch: at the most requests of one forward pass,
//! when every actor that asked in the last [`ACTIVE_WINDOW`] is in the batch, or when waiting any longer would make the
//! earliest request miss its deadline (the chunk boundary its actor needs the answer by, sent
//! as `slack_us` with the request). No request waits past its deadline for the sake of a
//! bigger batch; a request without slack (0) is served with whatever is queued.

use std::collections::HashMap;
use std::time::Duration;

/// An actor that asked within this long is expected to ask again soon.
pub const ACTIVE_WINDOW: Duration = Duration::from_secs(2);

/// The actors (request senders, also when a bridge forwards their requests) that asked
/// recently: the batch waits for these and no others.
#[derive(Debug, Default)]
pub struct ActiveSenders {
    last_ns: HashMap<u64, u64>,
}

impl ActiveSenders {
    /// Notes a request of `sender` received at `now_ns`.
    pub fn note(&mut self, sender: u64, now_ns: u64) {
        self.last_ns.insert(sender, now_ns);
    }

    /// Senders that asked within [`ACTIVE_WINDOW`] of `now_ns` (and forgets the others).
    pub fn count(&mut self, now_ns: u64) -> usize {
        let window = ACTIVE_WINDOW.as_nanos() as u64;
        self.last_ns
            .retain(|_, &mut t| now_ns.saturating_sub(t) <= window);
        self.last_ns.len()
    }
}

/// The gathering rule's settings.
#[derive(Debug, Clone, Copy)]
pub struct BatchPolicy {
    /// Most requests in one forward pass.
    pub max_batch: usize,
    /// Kept free before the earliest deadline beyond the predicted forward time (the answer's
    /// way back and the actor's selection).
    pub margin: Duration,
}

/// The forward pass's predicted time, learned from the batches run: milliseconds per
/// candidate chunk (the sampling cost grows with the candidates of all requests together),
/// an exponential average so that it follows new weights and the load of the machine, times
/// the worst overrun of recent passes (a pass the actors' control loops preempted, or one after
/// new weights, took longer than the average said: the gathering must not bet on the average).
#[derive(Debug, Clone, Copy)]
pub struct CostModel {
    ms_per_candidate: Option<f64>,
    /// Measured over predicted of recent passes, at least 1: the worst, decaying toward 1.
    overrun: f64,
}

/// How fast a past overrun is forgotten: its excess over 1 shrinks by this factor per pass.
const OVERRUN_DECAY: f64 = 0.98;

impl CostModel {
    /// Nothing measured yet: the first batch runs at once.
    pub fn new() -> Self {
        Self {
            ms_per_candidate: None,
            overrun: 1.0,
        }
    }

    /// Records a forward pass of `candidates` candidates that took `ms`.
    pub fn observe(&mut self, candidates: usize, ms: f64) {
        let per = ms / candidates.max(1) as f64;
        self.ms_per_candidate = Some(match self.ms_per_candidate {
            None => per,
            Some(old) => {
                let decayed = 1.0 + (self.overrun - 1.0) * OVERRUN_DECAY;
                self.overrun = decayed.max(per / old);
                0.8 * old + 0.2 * per
            }
        });
    }

    /// Predicted time of a forward pass over `candidates` candidates (allowing for the recent
    /// worst overrun); `None` before the first.
    pub fn predict(&self, candidates: usize) -> Option<Duration> {
        self.ms_per_candidate
            .map(|per| Duration::from_secs_f64(per * self.overrun * candidates as f64 * 1e-3))
    }
}

impl Default for CostModel {
    fn default() -> Self {
        Self::new()
    }
}

/// One request of the batch being gathered, as the rule sees it.
#[derive(Debug, Clone, Copy)]
pub struct Pending {
    /// Who asked.
    pub sender: u64,
    /// When its answer is due (`CLOCK_MONOTONIC` ns); `None`: as soon as possible.
    pub deadline_ns: Option<u64>,
    /// Its candidate count N.
    pub candidates: usize,
}

/// What to do with the batch gathered so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    /// Run it now.
    Run,
    /// Wait for more requests until this time (ns), then decide again.
    WaitUntil(u64),
}

impl BatchPolicy {
    /// The decision at `now_ns` for `batch` (not empty) when `active` actors ask.
    pub fn decide(
        &self,
        batch: &[Pending],
        active: usize,
        now_ns: u64,
        cost: &CostModel,
    ) -> Decision {
        let mut senders: Vec<u64> = batch.iter().map(|p| p.sender).collect();
        senders.sort_unstable();
        senders.dedup();
        if batch.len() >= self.max_batch || senders.len() >= active.max(1) {
            return Decision::Run;
        }
        let Some(earliest) = batch.iter().map(|p| p.deadline_ns).min().flatten() else {
            return Decision::Run;
        };
        // one more request like the average of these would join the pass
        let candidates: usize = batch.iter().map(|p| p.candidates).sum();
        let more = candidates + candidates.div_ceil(batch.len());
        let Some(forward) = cost.predict(more) else {
            return Decision::Run;
        };
        let start_by = earliest.saturating_sub((forward + self.margin).as_nanos() as u64);
        if now_ns >= start_by {
            Decision::Run
        } else {
            Decision::WaitUntil(start_by)
        }
    }
}

/// A request's deadline: its send stamp plus its slack when the stamp is this host's clock (not
/// after its arrival and less than a minute before it), else its arrival plus its slack (a
/// request forwarded from another host carries that host's clock). `None` for no slack.
pub fn deadline_ns(stamp_ns: u64, slack_us: u32, received_ns: u64) -> Option<u64> {
    if slack_us == 0 {
        return None;
    }
    let same_host = stamp_ns <= received_ns && received_ns - stamp_ns < 60_000_000_000;
    let from = if same_host { stamp_ns } else { received_ns };
    Some(from + slack_us as u64 * 1000)
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn policy(max_batch: usize) -> BatchPolicy {
        BatchPolicy {
            max_batch,
            margin: Duration::from_millis(2),
        }
    }

    fn costed(ms_per_candidate: f64) -> CostModel {
        let mut c = CostModel::new();
        c.observe(1, ms_per_candidate);
        c
    }

    fn req(deadline_ms: u64) -> Pending {
        Pending {
            sender: deadline_ms,
            deadline_ns: Some(deadline_ms * MS),
            candidates: 4,
        }
    }

    #[test]
    fn a_full_batch_or_every_active_actor_in_it_runs_at_once() {
        let c = costed(1.0);
        let p = policy(2);
        assert_eq!(p.decide(&[req(100), req(101)], 8, 0, &c), Decision::Run);
        assert_eq!(policy(8).decide(&[req(100)], 1, 0, &c), Decision::Run);
        // the same actor twice is one of the two expected
        let twice = [req(100), req(100)];
        assert!(matches!(
            policy(8).decide(&twice, 2, 0, &c),
            Decision::WaitUntil(_)
        ));
    }

    #[test]
    fn actors_silent_for_the_window_are_not_waited_for() {
        let mut a = ActiveSenders::default();
        a.note(1, 0);
        a.note(2, 1500 * MS);
        assert_eq!(a.count(1900 * MS), 2);
        assert_eq!(a.count(2500 * MS), 1);
    }

    #[test]
    fn it_waits_until_the_earliest_deadline_less_the_next_forward_pass_and_the_margin() {
        // 2 requests of 4 candidates + one more = 12 candidates at 1 ms: 12 ms + 2 ms margin
        let d = policy(8).decide(&[req(100), req(50)], 8, 0, &costed(1.0));
        assert_eq!(d, Decision::WaitUntil(36 * MS));
        // past that point the batch runs: no request waits past its deadline
        let d = policy(8).decide(&[req(100), req(50)], 8, 36 * MS, &costed(1.0));
        assert_eq!(d, Decision::Run);
    }

    #[test]
    fn without_slack_or_a_cost_estimate_it_runs_what_it_has() {
        let none = Pending {
            sender: 1,
            deadline_ns: None,
            candidates: 4,
        };
        assert_eq!(policy(8).decide(&[none], 8, 0, &costed(1.0)), Decision::Run);
        assert_eq!(
            policy(8).decide(&[req(100)], 8, 0, &CostModel::new()),
            Decision::Run
        );
    }

    #[test]
    fn a_foreign_clock_counts_from_arrival() {
        assert_eq!(deadline_ns(10 * MS, 5000, 12 * MS), Some(15 * MS));
        assert_eq!(deadline_ns(99 * MS, 5000, 12 * MS), Some(17 * MS));
        assert_eq!(deadline_ns(10 * MS, 0, 12 * MS), None);
    }

    #[test]
    fn the_cost_follows_the_measured_passes() {
        let mut c = CostModel::new();
        c.observe(10, 20.0);
        assert_eq!(c.predict(5), Some(Duration::from_millis(10)));
        c.observe(10, 20.0);
        assert_eq!(c.predict(5), Some(Duration::from_millis(10)));
        // a pass at twice the average: the average moves to 2.4 ms per candidate and the
        // prediction allows for the overrun (2x) on top
        c.observe(10, 40.0);
        let ms = c.predict(10).unwrap().as_secs_f64() * 1e3;
        assert!((ms - 48.0).abs() < 1e-9, "{ms}");
        // passes at the average again: the allowance fades toward the average alone
        for _ in 0..400 {
            c.observe(10, 24.0);
        }
        let ms = c.predict(10).unwrap().as_secs_f64() * 1e3;
        assert!((ms - 24.0).abs() < 0.1, "{ms}");
    }
}
