//! Small helpers shared by the rapier3d tasks (`ball_balance`, `soccer_kick`,
//! `object_passing`, `dynamic_picking`): sanitizing and masking actions, the workspace limits of
//! their velocity-controlled end effectors, the camera frame history ([`FrameHistory`]), the
//! step's outcome, the uniform draws of their initial states, where a body is and whether two
//! colliders touch.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::{ColliderHandle, PhysicsWorld, RigidBodyHandle};

use crate::{Observation, Step, TaskSpec};

/// Two colliders whose contacts are closer than this touch [m].
pub(crate) const TOUCH_DISTANCE: f32 = 1e-3;

/// NaN and infinities count as 0.
pub(crate) fn sanitize(x: f32) -> f32 {
    if x.is_finite() { x } else { 0.0 }
}

/// Limits a velocity `v` so that `p + v dt` stays within `[-limit, limit]` (a position
/// already outside may only move back).
pub(crate) fn limit_velocity(v: f32, p: f32, limit: f32, dt: f32) -> f32 {
    v.clamp(((-limit - p) / dt).min(0.0), ((limit - p) / dt).max(0.0))
}

/// The action of task `name` as it acts: every entry sanitized, clipped to [-1, 1] and
/// multiplied by `mask` (unused dimensions have no effect). Panics on a wrong length.
pub(crate) fn masked_action<const N: usize>(
    name: &str,
    action: &[f32],
    mask: &[f32; N],
) -> [f32; N] {
    assert_eq!(
        action.len(),
        N,
        "{name}: action has {} entries, expected {N}",
        action.len()
    );
    std::array::from_fn(|i| sanitize(action[i]).clamp(-1.0, 1.0) * mask[i])
}

/// The velocities `command[i] * max_speed` of an end effector at `position`, each limited by
/// [`limit_velocity`] so that `position[i] - centre[i]` stays within `half[i]` after `dt`.
pub(crate) fn limit_velocities<const N: usize>(
    command: &[f32],
    max_speed: f32,
    position: &[f32],
    (centre, half): (&[f32], &[f32]),
    dt: f32,
) -> [f32; N] {
    std::array::from_fn(|i| {
        limit_velocity(command[i] * max_speed, position[i] - centre[i], half[i], dt)
    })
}

/// Stride k of the camera history (frames at t, t - k, t - 2k) [control steps].
pub const HISTORY_STRIDE: usize = 2;
/// Number of camera frames in the observation.
pub const HISTORY_FRAMES: usize = 3;
/// Length of the ring buffer that holds the camera history.
const HISTORY_LEN: usize = HISTORY_STRIDE * (HISTORY_FRAMES - 1) + 1;

/// The camera's history of `W`-value frames, one per control step, newest first; the
/// observation shows the frames at t, t - k and t - 2k ([`HISTORY_STRIDE`] k).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct FrameHistory<const W: usize> {
    frames: [[f32; W]; HISTORY_LEN],
}

impl<const W: usize> FrameHistory<W> {
    /// A history of frames `frame(i)`, `i` control steps before now.
    pub fn from_fn(frame: impl FnMut(usize) -> [f32; W]) -> Self {
        Self {
            frames: std::array::from_fn(frame),
        }
    }

    /// Records the newest frame.
    pub fn push(&mut self, frame: [f32; W]) {
        self.frames.rotate_right(1);
        self.frames[0] = frame;
    }

    /// The three camera frames, encoded as the newest frame and the two frame-to-frame
    /// displacements (the same information; the displacements are well-scaled inputs, where
    /// raw frames differ only in their small differences): `[f_t, f_t - f_{t-k}, f_{t-k} -
    /// f_{t-2k}]`.
    pub fn encoded(&self) -> [[f32; W]; HISTORY_FRAMES] {
        let [f0, f1, f2] = [
            self.frames[0],
            self.frames[HISTORY_STRIDE],
            self.frames[2 * HISTORY_STRIDE],
        ];
        [
            f0,
            std::array::from_fn(|i| f0[i] - f1[i]),
            std::array::from_fn(|i| f1[i] - f2[i]),
        ]
    }
}

/// The step's result: reward 1 on success, truncated at `max_episode_steps` control steps
/// unless `terminated`.
pub(crate) fn step_result(
    obs: Observation,
    (terminated, success): (bool, bool),
    steps: usize,
    max_episode_steps: usize,
) -> Step {
    Step {
        obs,
        reward: if success { 1.0 } else { 0.0 },
        terminated,
        truncated: !terminated && steps >= max_episode_steps,
        success,
    }
}

/// Uniform in `[lo, hi)`; `lo` if the range is empty.
pub(crate) fn uniform(rng: &mut ChaCha8Rng, (lo, hi): (f32, f32)) -> f32 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}

/// Where `body` is: its centre [m] and orientation (unit quaternion x, y, z, w).
pub(crate) fn body_pose(world: &PhysicsWorld, body: RigidBodyHandle) -> ([f32; 3], [f32; 4]) {
    let b = &world.bodies[body];
    let (p, q) = (b.translation(), b.rotation());
    ([p.x, p.y, p.z], [q.x, q.y, q.z, q.w])
}

/// Whether the two colliders touch (a contact point closer than [`TOUCH_DISTANCE`]).
pub(crate) fn touching(world: &PhysicsWorld, a: ColliderHandle, b: ColliderHandle) -> bool {
    world.contact_pair(a, b).is_some_and(|pair| {
        pair.manifolds()
            .iter()
            .any(|m| m.points.iter().any(|p| p.dist <= TOUCH_DISTANCE))
    })
}

/// The spec of a rapier3d end-effector task: the paper's 7-D action, every entry in [-1, 1],
/// `mask` marking the dimensions it uses, at `control_hz`.
pub(crate) fn end_effector_spec(
    name: &str,
    mask: [f32; 7],
    (policy_obs_dim, critic_obs_dim): (usize, usize),
    max_episode_steps: usize,
    control_hz: f64,
) -> TaskSpec {
    TaskSpec {
        name: name.to_string(),
        action_dim: mask.len(),
        policy_obs_dim,
        critic_obs_dim,
        action_mask: mask.to_vec(),
        action_low: vec![-1.0; mask.len()],
        action_high: vec![1.0; mask.len()],
        max_episode_steps,
        control_hz,
    }
}
