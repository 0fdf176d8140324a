//! Keeping pace with actors that do not wait (the wall clock): how much of its configured steps
//! an update call runs when the learner is behind, and what was cut, for the run's counters.

use crate::update::steps_at_share;

/// The share of each update call and the counts of what was cut.
#[derive(Debug, Clone, Default)]
pub struct Pace {
    keep_pace: bool,
    /// Calls that ran less than their configured steps.
    pub calls_cut: u64,
    /// Critic steps those calls did not run.
    pub critic_steps_cut: u64,
}

impl Pace {
    /// `keep_pace`: cut calls when behind (else every call runs in full).
    pub fn new(keep_pace: bool) -> Self {
        Self {
            keep_pace,
            ..Self::default()
        }
    }

    /// The share of a call that starts with `lag` calls due (itself included) and `utd`
    /// configured critic steps: all of it unless keeping pace and behind, then `1 / lag`, so
    /// the calls due take about the time of one.
    pub fn share(&mut self, lag: u64, utd: usize) -> f64 {
        if !self.keep_pace || lag <= 1 {
            return 1.0;
        }
        let share = 1.0 / lag as f64;
        self.calls_cut += 1;
        self.critic_steps_cut += (utd - steps_at_share(utd, share)) as u64;
        share
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_call_behind_runs_one_over_lag_of_its_steps_and_the_cut_is_counted() {
        let mut p = Pace::new(true);
        assert_eq!(p.share(1, 80), 1.0, "on schedule: the whole call");
        assert_eq!(p.share(2, 80), 0.5);
        assert_eq!(p.share(4, 80), 0.25);
        assert_eq!((p.calls_cut, p.critic_steps_cut), (2, 40 + 60));
        assert_eq!(steps_at_share(1, 0.25), 1, "at least one step");
        let mut chunk_delay = Pace::new(false);
        assert_eq!(chunk_delay.share(5, 80), 1.0, "not keeping pace: never cut");
        assert_eq!(chunk_delay.calls_cut, 0);
    }
}
