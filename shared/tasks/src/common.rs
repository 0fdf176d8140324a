//! Small helpers shared by the rapier3d tasks (`ball_balance`, `soccer_kick`,
//! `object_passing`): sanitizing actions, the workspace limits of their velocity-controlled end
//! effectors, the uniform draws of their initial states, and whether two colliders touch.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::{ColliderHandle, PhysicsWorld};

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
