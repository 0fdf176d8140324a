//! The scripted demonstrator: [`DynamicPickingDemonstrator`], a hover-descend-close-lift script
//! with gains [`PickGains`], acting on the critic observation.

use super::{CRITIC_OBS_DIM, GRASP_REACH, GRIPPER_HOME, MAX_LINEAR_SPEED, critic_idx, policy_idx};
use crate::common::sanitize;
use crate::{Demonstrator, Observation};

/// Gains and settings of the scripted demonstrator.
#[derive(Debug, Clone, PartialEq)]
pub struct PickGains {
    /// Gripper velocity per metre of position error, on top of the block's velocity [1/s].
    pub k_pos: f32,
    /// Fastest gripper speed [m/s].
    pub max_speed: f32,
    /// The grasp point hovers this high above the block's centre before descending [m].
    pub hover_height: f32,
    /// It descends once within this of the block horizontally [m] ...
    pub descend_distance: f32,
    /// ... and the fingers close once the block is this close to the grasp point [m].
    pub close_distance: f32,
    /// Lifting speed with the block [m/s].
    pub lift_speed: f32,
}

impl Default for PickGains {
    fn default() -> Self {
        Self {
            k_pos: 8.0,
            max_speed: 0.9,
            hover_height: 0.05,
            descend_distance: 0.01,
            close_distance: 0.006,
            lift_speed: 0.6,
        }
    }
}

/// Where the script is in its episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// Following the block from above with the fingers open.
    Hover,
    /// Going down onto it, following it.
    Descend,
    /// Following it with the fingers closing.
    Close,
    /// The block is in the gripper: go up, closed.
    Lift,
}

/// Scripted controller. It holds the grasp point [`PickGains::hover_height`] above the block
/// (the block's velocity fed forward, plus [`PickGains::k_pos`] times the position error, at
/// most [`PickGains::max_speed`]) with the fingers open, descends onto the block's centre once
/// within [`PickGains::descend_distance`] of it horizontally, closes once within
/// [`PickGains::close_distance`] (still following it; it never opens again) and lifts at
/// [`PickGains::lift_speed`] once the observation says it holds the block.
///
/// Why delay hurts it: an observation d steps old says where the block was d steps ago; the
/// block has since moved on along its circle by up to 4.2 cm at d = 3, and the script closes
/// where it was, or keeps chasing it. Measured (seeds 0..100): 100 % at delay 0, 38 % at
/// delay 3 (62 % time out).
#[derive(Debug, Clone)]
pub struct DynamicPickingDemonstrator {
    /// Gains and settings (`Default` is the tuned set).
    pub gains: PickGains,
    phase: Phase,
}

impl Default for DynamicPickingDemonstrator {
    fn default() -> Self {
        Self::with_gains(PickGains::default())
    }
}

impl DynamicPickingDemonstrator {
    /// A demonstrator with custom gains.
    pub fn with_gains(gains: PickGains) -> Self {
        Self {
            gains,
            phase: Phase::Hover,
        }
    }
}

impl Demonstrator for DynamicPickingDemonstrator {
    fn reset(&mut self) {
        self.phase = Phase::Hover;
    }

    fn act(&mut self, obs: &Observation) -> Vec<f32> {
        let c = &obs.critic;
        if c.len() != CRITIC_OBS_DIM {
            // Not this task's observation: stand still, open.
            return vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0];
        }
        let g = self.gains.clone();
        let gp = policy_idx::GRIPPER_POS.start;
        let grasp: [f32; 3] = std::array::from_fn(|i| c[gp + i] + GRIPPER_HOME[i]);
        let grasp = [grasp[0], grasp[1], grasp[2] - GRASP_REACH];
        let (o, ov) = (critic_idx::OBJECT_POS.start, critic_idx::OBJECT_VEL.start);
        let object: [f32; 3] = std::array::from_fn(|i| c[o + i]);
        let object_vel: [f32; 3] = std::array::from_fn(|i| c[ov + i]);
        let norm = |v: &[f32]| v.iter().map(|x| x * x).sum::<f32>().sqrt();

        if c[policy_idx::HOLDING] > 0.5 {
            self.phase = Phase::Lift;
        }
        let mut err: [f32; 3] = std::array::from_fn(|i| object[i] - grasp[i]);
        if self.phase == Phase::Hover {
            err[2] += g.hover_height;
            if norm(&err[..2]) < g.descend_distance {
                self.phase = Phase::Descend;
            }
        }
        if self.phase != Phase::Hover {
            err[2] = object[2] - grasp[2];
        }
        if self.phase == Phase::Descend && norm(&err) < g.close_distance {
            self.phase = Phase::Close;
        }
        let v: [f32; 3] = match self.phase {
            Phase::Hover | Phase::Descend | Phase::Close => {
                let v: [f32; 3] = std::array::from_fn(|i| object_vel[i] + g.k_pos * err[i]);
                let n = norm(&v);
                let scale = if n > g.max_speed {
                    g.max_speed / n
                } else {
                    1.0
                };
                v.map(|x| x * scale)
            }
            Phase::Lift => [0.0, 0.0, g.lift_speed],
        };
        let gripper = match self.phase {
            Phase::Hover | Phase::Descend => -1.0,
            Phase::Close | Phase::Lift => 1.0,
        };
        let action = [
            v[0] / MAX_LINEAR_SPEED,
            v[1] / MAX_LINEAR_SPEED,
            v[2] / MAX_LINEAR_SPEED,
            0.0,
            0.0,
            0.0,
            gripper,
        ];
        action.map(|x| sanitize(x).clamp(-1.0, 1.0)).to_vec()
    }
}
