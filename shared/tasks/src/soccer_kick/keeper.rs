//! The keeper's motion: [`KeeperMotion`], its centre's y position and velocity as functions of
//! the episode time, for each [`KeeperPattern`]. Every pattern spans the whole range
//! `[-KEEPER_RANGE, KEEPER_RANGE]` and starts its cycle at `-KEEPER_RANGE`.

use std::f32::consts::TAU;

use super::KEEPER_RANGE;

/// How the keeper moves along the goal line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KeeperPattern {
    /// End to end at constant speed, turning at once.
    Sweep,
    /// End to end at constant speed, standing still at each end for a while.
    SweepPause,
    /// A sinusoid across the range (fastest at the centre, slow at the ends).
    Sine,
}

impl KeeperPattern {
    /// Every pattern, in the order the episode seed picks from.
    pub const ALL: [KeeperPattern; 3] = [Self::Sweep, Self::SweepPause, Self::Sine];
}

/// One episode's keeper motion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeeperMotion {
    pub pattern: KeeperPattern,
    /// Mean speed over a cycle's moving parts [m/s] (> 0).
    pub speed: f32,
    /// Where in its cycle the keeper is at time 0, as a fraction of the cycle in [0, 1).
    pub phase: f32,
    /// Standing time at each end (only for [`KeeperPattern::SweepPause`]) [s].
    pub pause: f32,
}

impl KeeperMotion {
    /// Time of one end-to-end move [s].
    fn leg(&self) -> f32 {
        2.0 * KEEPER_RANGE / self.speed
    }

    fn pause_time(&self) -> f32 {
        match self.pattern {
            KeeperPattern::SweepPause => self.pause.max(0.0),
            _ => 0.0,
        }
    }

    /// Duration of one cycle (there and back) [s].
    pub fn period(&self) -> f32 {
        2.0 * (self.leg() + self.pause_time())
    }

    /// The keeper's centre y and velocity y at time `t` [s] (any sign: the motion is periodic).
    pub fn state(&self, t: f32) -> (f32, f32) {
        let period = self.period();
        let s = (t / period + self.phase).rem_euclid(1.0) * period;
        let a = KEEPER_RANGE;
        match self.pattern {
            KeeperPattern::Sine => {
                let w = TAU / period;
                (-a * (w * s).cos(), a * w * (w * s).sin())
            }
            KeeperPattern::Sweep | KeeperPattern::SweepPause => {
                let (leg, pause) = (self.leg(), self.pause_time());
                if s < leg {
                    (-a + self.speed * s, self.speed)
                } else if s < leg + pause {
                    (a, 0.0)
                } else if s < 2.0 * leg + pause {
                    (a - self.speed * (s - leg - pause), -self.speed)
                } else {
                    (-a, 0.0)
                }
            }
        }
    }
}
