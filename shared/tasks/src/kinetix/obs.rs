//! Kinetix's "symbolic flat" observation for the large layout (679 values), feature by feature
//! as Kinetix's `renderer_symbolic_flat` builds it:
//!
//! - 9 polygons (slot 0 and 4..12; the walls and ceiling 1..4 are left out) x 26:
//!   position 2, velocity 2, inverse mass, inverse inertia, density, tanh(angular velocity / 10),
//!   role one-hot 4, sin and cos of the rotation, friction, restitution, 0 (polygon), 4 vertices
//!   x 2 (-1 for missing ones), n_vertices <= 3;
//! - 4 circles x 18: the same 16 base features, radius, 1 (circle);
//! - 6 joints x 54: active, fixed, b's anchor 2, a's anchor 2, sin and cos of the reference
//!   rotation; for revolute joints speed, power, motor on, has limits, binding one-hot 4, sin/cos
//!   of the min and max rotation and their offsets from the reference (times has-limits), zeros
//!   for fixed joints; one-hot of b's and of a's shape index (16 each);
//! - 2 thrusters x 24: active, position 2, binding one-hot 2, sin and cos of the direction,
//!   power, one-hot of the shape (16);
//! - gravity / 10.
//!
//! Inactive entities are all zeros; the whole vector is clipped to [-10, 10].

use super::level::{
    Geometry, Level, MAX_POLYGON_VERTICES, NUM_MOTOR_BINDINGS, NUM_POLYGONS, NUM_SHAPES,
    NUM_STATIC_FIXATED_POLYS, NUM_THRUSTER_BINDINGS,
};
use super::world::{GRAVITY, KinetixWorld, STATE_PER_SHAPE};

pub const POLYGON_FEATURES: usize = 26;
pub const CIRCLE_FEATURES: usize = 18;
pub const JOINT_FEATURES: usize = 22 + 2 * NUM_SHAPES;
pub const THRUSTER_FEATURES: usize = 8 + NUM_SHAPES;
pub const OBSERVED_POLYGONS: usize = NUM_POLYGONS - (NUM_STATIC_FIXATED_POLYS - 1);
pub const OBS_DIM: usize = OBSERVED_POLYGONS * POLYGON_FEATURES
    + super::level::NUM_CIRCLES * CIRCLE_FEATURES
    + super::level::NUM_JOINTS * JOINT_FEATURES
    + super::level::NUM_THRUSTERS * THRUSTER_FEATURES
    + 1;
const CLIP: f32 = 10.0;

fn one_hot(out: &mut Vec<f32>, index: usize, n: usize) {
    out.extend((0..n).map(|i| if i == index { 1.0 } else { 0.0 }));
}

fn flag(b: bool) -> f32 {
    if b { 1.0 } else { 0.0 }
}

/// The 16 features every shape has.
fn base_features(out: &mut Vec<f32>, level: &Level, state: &[f32], i: usize) {
    let s = &level.shapes[i];
    let st = &state[i * STATE_PER_SHAPE..(i + 1) * STATE_PER_SHAPE];
    out.extend([st[0], st[1], st[3], st[4]]);
    out.extend([
        s.inverse_mass,
        s.inverse_inertia,
        s.density,
        (st[5] / 10.0).tanh(),
    ]);
    one_hot(out, s.role as usize, 4);
    out.extend([st[2].sin(), st[2].cos(), s.friction, s.restitution]);
}

/// The observation of `world` (length [`OBS_DIM`]) whose shape states are `state`
/// ([`KinetixWorld::state`]).
pub fn observe(world: &KinetixWorld, state: &[f32]) -> Vec<f32> {
    let level = &*world.level;
    let mut out = Vec::with_capacity(OBS_DIM);
    let polygons = std::iter::once(0).chain(NUM_STATIC_FIXATED_POLYS..NUM_POLYGONS);
    for i in polygons {
        let start = out.len();
        if let (true, Geometry::Polygon(vs)) = (level.shapes[i].active, &level.shapes[i].geometry) {
            base_features(&mut out, level, state, i);
            out.push(0.0);
            for k in 0..MAX_POLYGON_VERTICES {
                out.extend(vs.get(k).copied().unwrap_or([-1.0, -1.0]));
            }
            out.push(flag(vs.len() <= 3));
        }
        out.resize(start + POLYGON_FEATURES, 0.0);
    }
    for i in NUM_POLYGONS..NUM_SHAPES {
        let start = out.len();
        if let (true, Geometry::Circle { radius }) =
            (level.shapes[i].active, &level.shapes[i].geometry)
        {
            base_features(&mut out, level, state, i);
            out.extend([*radius, 1.0]);
        }
        out.resize(start + CIRCLE_FEATURES, 0.0);
    }
    for j in &level.joints {
        let start = out.len();
        if j.active {
            out.extend([1.0, flag(j.is_fixed)]);
            out.extend(j.b_relative_pos);
            out.extend(j.a_relative_pos);
            out.extend([j.rotation.sin(), j.rotation.cos()]);
            if j.is_fixed {
                out.extend([0.0; 22 - 8]);
            } else {
                let l = flag(j.has_limits);
                out.extend([j.motor_speed, j.motor_power, flag(j.motor_on), l]);
                one_hot(&mut out, j.motor_binding, NUM_MOTOR_BINDINGS);
                out.extend([
                    j.min_rotation.sin() * l,
                    j.min_rotation.cos() * l,
                    j.max_rotation.sin() * l,
                    j.max_rotation.cos() * l,
                    (j.min_rotation - j.rotation) * l,
                    (j.max_rotation - j.rotation) * l,
                ]);
            }
            one_hot(&mut out, j.b, NUM_SHAPES);
            one_hot(&mut out, j.a, NUM_SHAPES);
        }
        out.resize(start + JOINT_FEATURES, 0.0);
    }
    for t in &level.thrusters {
        let start = out.len();
        if t.active {
            out.push(1.0);
            out.extend(t.relative_position);
            one_hot(&mut out, t.binding, NUM_THRUSTER_BINDINGS);
            out.extend([t.rotation.sin(), t.rotation.cos(), t.power]);
            one_hot(&mut out, t.object, NUM_SHAPES);
        }
        out.resize(start + THRUSTER_FEATURES, 0.0);
    }
    out.push(GRAVITY / 10.0);
    debug_assert_eq!(out.len(), OBS_DIM);
    for x in &mut out {
        *x = if x.is_nan() {
            0.0
        } else {
            x.clamp(-CLIP, CLIP)
        };
    }
    out
}
