//! Small helpers shared by the rapier3d tasks (`ball_balance`, `soccer_kick`,
//! `object_passing`, `dynamic_picking`): sanitizing actions, the workspace limits of their velocity-controlled end
//! effectors, the uniform draws of their initial states, and whether two colliders touch.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::{ColliderHandle, PhysicsWorld};

use crate::TaskSpec;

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

/// Uniform in `[lo, hi)`; `lo` if the range is empty.
pub(crate) fn uniform(rng: &mut ChaCha8Rng, (lo, hi): (f32, f32)) -> f32 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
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
