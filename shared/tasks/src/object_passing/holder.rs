//! The holder's motion: [`HolderMotion`], a random path of minimum-jerk legs between waypoints
//! with pauses, drawn from an episode's seed; the block centre's position and velocity as
//! functions of the episode time.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::{HOLDER_REGION_CENTRE, HOLDER_REGION_HALF, HolderConfig};
use crate::common::uniform;

/// One move of the path: from `from` to `to`, starting at `start` [s], lasting `duration` [s],
/// then standing at `to` for `pause` [s].
#[derive(Debug, Clone, Copy, PartialEq)]
struct Leg {
    from: [f32; 3],
    to: [f32; 3],
    start: f32,
    duration: f32,
    pause: f32,
}

/// One episode's path of the block's centre while the holder holds it.
#[derive(Debug, Clone, PartialEq)]
pub struct HolderMotion {
    legs: Vec<Leg>,
}

impl HolderMotion {
    /// Draws a path: a start point and `config.waypoints` further points uniform in the
    /// holder's region, each leg at the episode's speed times a per-leg factor, a pause after a
    /// waypoint with `config.pause_probability`.
    pub fn random(config: &HolderConfig, rng: &mut ChaCha8Rng) -> Self {
        let mut point = || {
            std::array::from_fn(|i| {
                let (c, h) = (HOLDER_REGION_CENTRE[i], HOLDER_REGION_HALF[i]);
                uniform(rng, (c - h, c + h))
            })
        };
        let mut from: [f32; 3] = point();
        let mut points = Vec::with_capacity(config.waypoints);
        for _ in 0..config.waypoints {
            points.push(point());
        }
        let speed = uniform(rng, config.speed).max(1e-3);
        let mut legs = Vec::with_capacity(points.len());
        let mut start = 0.0;
        for to in points {
            let dist = distance(from, to);
            let leg_speed = (speed * uniform(rng, config.leg_speed_factor)).max(1e-3);
            let duration = (dist / leg_speed).max(config.min_leg_time.max(1e-3));
            let pause = if rng.random_range(0.0..1.0) < config.pause_probability {
                uniform(rng, config.pause).max(0.0)
            } else {
                0.0
            };
            legs.push(Leg {
                from,
                to,
                start,
                duration,
                pause,
            });
            start += duration + pause;
            from = to;
        }
        Self { legs }
    }

    /// A holder standing still at `p` [m].
    pub fn still(p: [f32; 3]) -> Self {
        Self {
            legs: vec![Leg {
                from: p,
                to: p,
                start: 0.0,
                duration: 1.0,
                pause: 0.0,
            }],
        }
    }

    /// The block centre's position [m] and velocity [m/s] at time `t` [s]: the start point
    /// before 0, the last waypoint after the path's end.
    pub fn state(&self, t: f32) -> ([f32; 3], [f32; 3]) {
        let Some(first) = self.legs.first() else {
            return ([0.0; 3], [0.0; 3]);
        };
        if t <= first.start {
            return (first.from, [0.0; 3]);
        }
        let leg = self
            .legs
            .iter()
            .rev()
            .find(|l| l.start <= t)
            .unwrap_or(first);
        let tau = ((t - leg.start) / leg.duration).clamp(0.0, 1.0);
        // Minimum jerk: s = 10 tau^3 - 15 tau^4 + 6 tau^5, ds/dtau = 30 tau^2 (1 - tau)^2.
        let s = tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau));
        let ds = 30.0 * tau * tau * (1.0 - tau) * (1.0 - tau) / leg.duration;
        let p = std::array::from_fn(|i| leg.from[i] + (leg.to[i] - leg.from[i]) * s);
        let v = std::array::from_fn(|i| (leg.to[i] - leg.from[i]) * ds);
        (p, v)
    }

    /// Time at which the path ends [s].
    pub fn duration(&self) -> f32 {
        self.legs
            .last()
            .map_or(0.0, |l| l.start + l.duration + l.pause)
    }
}

fn distance(a: [f32; 3], b: [f32; 3]) -> f32 {
    (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f32>().sqrt()
}
