//! The scripted demonstrator: [`ObjectPassingDemonstrator`], a track-close-hold script with
//! gains [`PassGains`], acting on the critic observation.

use std::collections::VecDeque;

use super::{
    CONTROL_DT, CRITIC_OBS_DIM, GRASP_REACH, GRIPPER_HOME, MAX_LINEAR_SPEED, critic_idx, policy_idx,
};
use crate::common::sanitize;
use crate::{Demonstrator, Observation};

/// Gains and settings of the scripted demonstrator.
#[derive(Debug, Clone, PartialEq)]
pub struct PassGains {
    /// Gripper velocity per metre of position error, on top of the block's velocity [1/s].
    pub k_pos: f32,
    /// Fastest gripper speed [m/s].
    pub max_speed: f32,
    /// The fingers close once the block is this close to the grasp point [m] ...
    pub close_distance: f32,
    /// ... and moves slower than this (the holder stands still at a waypoint) [m/s].
    pub close_speed: f32,
    /// Roll the observation this many control steps forward before acting (0: act as if it
    /// were current): the gripper by the script's own last commands, the block by its
    /// velocity.
    pub lead_steps: usize,
}

impl Default for PassGains {
    fn default() -> Self {
        Self {
            k_pos: 2.0,
            max_speed: 0.9,
            close_distance: 0.015,
            close_speed: 0.05,
            lead_steps: 0,
        }
    }
}

/// Where the script is in its episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// Following the block with the fingers open.
    Track,
    /// Following the block with the fingers closing.
    Close,
    /// The block is in the gripper: stand still, closed.
    Hold,
}

/// Scripted controller. It puts the grasp point on the block (the block's velocity fed
/// forward, plus [`PassGains::k_pos`] times the position error, at most
/// [`PassGains::max_speed`]) with the fingers open, closes them once the block is within
/// [`PassGains::close_distance`] of the grasp point and slower than [`PassGains::close_speed`]
/// (the holder pauses at every waypoint), keeps following it while they close (it never opens
/// again), and stands still once the observation says it holds the block.
///
/// Why delay hurts it: the holder changes speed and direction at every waypoint, and an
/// observation d steps old says where the block was going d steps ago; the script closes where
/// the block would be if it had kept going, and its tracking loop lags. Its gain (2/s) keeps
/// that loop stable up to a lag of about 5 steps (at 6/s, the earlier gain, it overshot at
/// d = 5 and only 21 % succeeded); a chunk policy at d = 5 acts on observations 5 to 12 steps
/// old (C = 8), where it fails. With [`PassGains::lead_steps`] = d it rolls the stale
/// observation forward (what a delay-aware policy has to learn), which recovers part of it.
/// Measured (seeds 0..1000): 100 % success at delay 0, 99.0 % at 3, 89.1 % at 5, 39.0 % at 8,
/// 12.6 % at 12; with `lead_steps` = 8, 42/50 at delay 8 (25/50 without; seeds 0..50).
#[derive(Debug, Clone)]
pub struct ObjectPassingDemonstrator {
    /// Gains and settings (`Default` is the tuned set).
    pub gains: PassGains,
    phase: Phase,
    /// The last `lead_steps` commanded gripper velocities, newest last [m/s].
    commands: VecDeque<[f32; 3]>,
}

impl Default for ObjectPassingDemonstrator {
    fn default() -> Self {
        Self::with_gains(PassGains::default())
    }
}

/// The state the script reads from a critic observation.
struct Seen {
    grasp: [f32; 3],
    object: [f32; 3],
    object_vel: [f32; 3],
    holding: bool,
}

impl Seen {
    fn read(c: &[f32]) -> Self {
        let g = policy_idx::GRIPPER_POS.start;
        let o = critic_idx::OBJECT_POS.start;
        let v = critic_idx::OBJECT_VEL.start;
        let palm: [f32; 3] = std::array::from_fn(|i| c[g + i] + GRIPPER_HOME[i]);
        Self {
            grasp: [palm[0] + GRASP_REACH, palm[1], palm[2]],
            object: std::array::from_fn(|i| c[o + i]),
            object_vel: std::array::from_fn(|i| c[v + i]),
            holding: c[policy_idx::HOLDING] > 0.5,
        }
    }
}

impl ObjectPassingDemonstrator {
    /// A demonstrator with custom gains.
    pub fn with_gains(gains: PassGains) -> Self {
        Self {
            gains,
            phase: Phase::Track,
            commands: VecDeque::new(),
        }
    }

    /// Rolls the seen state `lead_steps` forward: the grasp point by the commands sent since,
    /// the block at its seen velocity. Returns the grasp point and the block.
    fn predict(&self, s: &Seen) -> ([f32; 3], [f32; 3]) {
        let lead = self.commands.len() as f32 * CONTROL_DT;
        let grasp = std::array::from_fn(|i| {
            s.grasp[i] + self.commands.iter().map(|c| c[i]).sum::<f32>() * CONTROL_DT
        });
        let object = std::array::from_fn(|i| s.object[i] + s.object_vel[i] * lead);
        (grasp, object)
    }
}

impl Demonstrator for ObjectPassingDemonstrator {
    fn reset(&mut self) {
        self.phase = Phase::Track;
        self.commands.clear();
    }

    fn act(&mut self, obs: &Observation) -> Vec<f32> {
        let c = &obs.critic;
        assert_eq!(
            c.len(),
            CRITIC_OBS_DIM,
            "object_passing demonstrator: critic observation has {} entries, expected {CRITIC_OBS_DIM}",
            c.len()
        );
        let s = Seen::read(c);
        let g = self.gains.clone();
        let (grasp, object) = self.predict(&s);
        let err: [f32; 3] = std::array::from_fn(|i| object[i] - grasp[i]);
        let norm = |v: [f32; 3]| v.iter().map(|x| x * x).sum::<f32>().sqrt();

        if s.holding {
            self.phase = Phase::Hold;
        }
        if self.phase == Phase::Track
            && norm(err) < g.close_distance
            && norm(s.object_vel) < g.close_speed
        {
            self.phase = Phase::Close;
        }
        let v: [f32; 3] = match self.phase {
            Phase::Track | Phase::Close => {
                let v: [f32; 3] = std::array::from_fn(|i| s.object_vel[i] + g.k_pos * err[i]);
                let n = norm(v);
                let scale = if n > g.max_speed {
                    g.max_speed / n
                } else {
                    1.0
                };
                v.map(|x| x * scale)
            }
            Phase::Hold => [0.0; 3],
        };
        if g.lead_steps > 0 {
            if self.commands.len() == g.lead_steps {
                self.commands.pop_front();
            }
            self.commands.push_back(v);
        }
        let gripper = if self.phase == Phase::Track {
            -1.0
        } else {
            1.0
        };
        let mut action = vec![
            v[0] / MAX_LINEAR_SPEED,
            v[1] / MAX_LINEAR_SPEED,
            v[2] / MAX_LINEAR_SPEED,
            0.0,
            0.0,
            0.0,
            gripper,
        ];
        for x in &mut action {
            *x = sanitize(*x).clamp(-1.0, 1.0);
        }
        action
    }
}
