//! The two-finger parallel gripper of the grasping tasks (`object_passing`, `dynamic_picking`)
//! and its grasp rule, on rapier3d.
//!
//! A palm and two fingers, all kinematic bodies whose contacts are detected but exert no force
//! (no solver groups), moved to their commanded poses every physics step. The fingers stick
//! out of the palm along [`GripperShape::reach`] (the *grasp point* is the palm centre plus
//! it) and close along world y. The fingers follow the commanded aperture at a bounded rate
//! ([`finger_step`]); a holding gripper stops at the block's width plus a clearance and lets
//! the block go when commanded wider than the block plus a margin. [`GripperBodies::drive`] is
//! the gripper's part of a physics step: the palm, the fingers and the release.
//!
//! Both tasks observe the gripper and the block the same way: [`policy_observation`], laid out
//! as [`policy_idx`] says.
//!
//! The grasp is a rule on rapier's geometry, not friction (squeezing a jointed block between
//! kinematic fingers made rapier eject it): when a closing finger touches the block where both
//! are after the physics step, while the block's centre lies between the fingers' inner faces
//! ([`GripperBodies::grasps`]), the block is attached to the palm by a fixed joint, centred
//! between the fingers and aligned with the gripper ([`GripperBodies::attach`]).

use rapier3d::math::Vector;
use rapier3d::parry::query;
use rapier3d::prelude::{
    ColliderBuilder, ColliderHandle, FixedJointBuilder, ImpulseJointHandle, InteractionGroups,
    PhysicsWorld, RigidBodyBuilder, RigidBodyHandle,
};

use crate::common::{FrameHistory, TOUCH_DISTANCE};

/// Size of the policy observation.
pub const POLICY_OBS_DIM: usize = 17;

/// Index ranges of the policy observation.
pub mod policy_idx {
    use std::ops::Range;
    /// Palm centre relative to home [m].
    pub const GRIPPER_POS: Range<usize> = 0..3;
    /// Gripper linear velocity [m/s].
    pub const GRIPPER_VEL: Range<usize> = 3..6;
    /// Finger aperture [m].
    pub const APERTURE: usize = 6;
    /// 1 while holding the block.
    pub const HOLDING: usize = 7;
    /// Block relative to the grasp point at t, then its displacements over t - k..t and
    /// t - 2k..t - k [m].
    pub const OBJECT_HISTORY: Range<usize> = 8..17;
}

/// The policy observation ([`policy_idx`]): the palm at `palm` relative to `home` [m], its
/// velocity `palm_vel` [m/s], the finger `aperture` [m], 1 while `holding` the block, and the
/// camera frames of the block relative to the grasp point (`history`), the newest and the two
/// frame-to-frame displacements.
pub(crate) fn policy_observation(
    palm: [f32; 3],
    home: [f32; 3],
    palm_vel: [f32; 3],
    aperture: f32,
    holding: bool,
    history: &FrameHistory<3>,
) -> Vec<f32> {
    let mut policy = Vec::with_capacity(POLICY_OBS_DIM);
    policy.extend((0..3).map(|i| palm[i] - home[i]));
    policy.extend_from_slice(&palm_vel);
    policy.push(aperture);
    policy.push(if holding { 1.0 } else { 0.0 });
    for f in history.encoded() {
        policy.extend_from_slice(&f);
    }
    policy
}

/// The gripper's geometry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct GripperShape {
    /// Half extents of the palm (x, y, z) [m].
    pub palm_half: [f32; 3],
    /// Half extents of a finger (x, y: thickness along the closing axis, z) [m].
    pub finger_half: [f32; 3],
    /// From the palm centre to the grasp point (the fingers' centres) [m].
    pub reach: [f32; 3],
}

/// How the fingers move and hold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct FingerRule {
    /// Rate at which the aperture follows its command [m/s].
    pub speed: f32,
    /// Width of the block between the fingers [m].
    pub object_width: f32,
    /// Gap left between each finger and the block while holding it [m].
    pub clearance: f32,
    /// A command wider than the block by more than this opens a holding gripper [m].
    pub release_margin: f32,
}

impl FingerRule {
    /// The aperture of a gripper holding the block [m].
    pub fn hold_aperture(&self) -> f32 {
        self.object_width + 2.0 * self.clearance
    }
}

/// What the fingers did in one physics step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct FingerStep {
    /// The new aperture [m].
    pub aperture: f32,
    /// The fingers moved towards each other.
    pub closing: bool,
    /// A holding gripper opened: it lets the block go.
    pub release: bool,
}

/// One physics step (`dt` [s]) of the fingers from `aperture` towards `target` [m]; `holding`
/// while the block is attached.
pub(crate) fn finger_step(
    rule: &FingerRule,
    aperture: f32,
    target: f32,
    holding: bool,
    dt: f32,
) -> FingerStep {
    let release = holding && target > rule.object_width + rule.release_margin;
    let next = if holding && !release {
        rule.hold_aperture()
    } else {
        let step = rule.speed * dt;
        aperture + (target - aperture).clamp(-step, step)
    };
    FingerStep {
        aperture: next,
        closing: next < aperture,
        release,
    }
}

/// What the gripper is commanded to do over one physics step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct GripperCommand {
    /// Palm velocity [m/s] (already limited to the workspace).
    pub velocity: [f32; 3],
    /// Aperture the fingers move towards [m].
    pub aperture: f32,
    /// Length of the physics step [s].
    pub dt: f32,
}

/// The gripper's bodies in a world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct GripperBodies {
    pub shape: GripperShape,
    pub palm: RigidBodyHandle,
    /// The fingers on the +y and -y side.
    pub fingers: [RigidBodyHandle; 2],
    pub finger_colliders: [ColliderHandle; 2],
}

impl GripperShape {
    /// The grasp point of the palm at `palm` [m].
    pub fn grasp_point(&self, palm: [f32; 3]) -> [f32; 3] {
        std::array::from_fn(|i| palm[i] + self.reach[i])
    }

    /// Centre of the finger on `side` (+1: +y, -1: -y) for the palm at `palm` with `aperture`.
    pub fn finger_centre(&self, palm: [f32; 3], aperture: f32, side: f32) -> Vector {
        let g = self.grasp_point(palm);
        Vector::new(
            g[0],
            g[1] + side * (0.5 * aperture + self.finger_half[1]),
            g[2],
        )
    }

    /// Inserts the palm at rest at `palm` [m] and the fingers at `aperture` [m].
    pub fn build(&self, world: &mut PhysicsWorld, palm: [f32; 3], aperture: f32) -> GripperBodies {
        let kinematic = |world: &mut PhysicsWorld, at: Vector, half: [f32; 3]| {
            let body = world.insert_body(
                RigidBodyBuilder::kinematic_position_based()
                    .translation(at)
                    .build(),
            );
            let collider = world.insert_collider(
                ColliderBuilder::cuboid(half[0], half[1], half[2])
                    .solver_groups(InteractionGroups::none()),
                Some(body),
            );
            (body, collider)
        };
        let (palm_body, _) = kinematic(world, Vector::from(palm), self.palm_half);
        let fingers = [1.0, -1.0].map(|side| {
            kinematic(
                world,
                self.finger_centre(palm, aperture, side),
                self.finger_half,
            )
        });
        GripperBodies {
            shape: *self,
            palm: palm_body,
            fingers: fingers.map(|(b, _)| b),
            finger_colliders: fingers.map(|(_, c)| c),
        }
    }
}

impl GripperBodies {
    /// Drives the palm onto `palm` [m] and the fingers to `aperture` [m] at the end of the
    /// physics step.
    pub fn place(&self, world: &mut PhysicsWorld, palm: [f32; 3], aperture: f32) {
        move_to(world, self.palm, Vector::from(palm));
        for (body, side) in self.fingers.into_iter().zip([1.0, -1.0]) {
            move_to(world, body, self.shape.finger_centre(palm, aperture, side));
        }
    }

    /// The gripper's part of a physics step, before the world steps: the palm at `palm` [m]
    /// moves at the commanded velocity and the fingers at `aperture` [m] towards the commanded
    /// aperture ([`finger_step`]); a gripper holding the block by `grasp_joint` that is
    /// commanded open lets it go (the joint is removed; the step's `release`). The bodies are
    /// driven to the new pose. Returns what the fingers did.
    pub fn drive(
        &self,
        world: &mut PhysicsWorld,
        rule: &FingerRule,
        command: GripperCommand,
        palm: &mut [f32; 3],
        aperture: &mut f32,
        grasp_joint: &mut Option<ImpulseJointHandle>,
    ) -> FingerStep {
        for (p, v) in palm.iter_mut().zip(command.velocity) {
            *p += v * command.dt;
        }
        let fingers = finger_step(
            rule,
            *aperture,
            command.aperture,
            grasp_joint.is_some(),
            command.dt,
        );
        if fingers.release {
            // The gripper opens: it lets the block go.
            if let Some(j) = grasp_joint.take() {
                world.remove_impulse_joint(j);
            }
        }
        *aperture = fingers.aperture;
        self.place(world, *palm, *aperture);
        fingers
    }

    /// The grasp rule's condition after a physics step: the fingers were `closing`, the block
    /// (centre `object` [m]) lies between them and a finger touches its collider.
    pub fn grasps(
        &self,
        world: &PhysicsWorld,
        palm: [f32; 3],
        aperture: f32,
        closing: bool,
        object: [f32; 3],
        object_collider: ColliderHandle,
    ) -> bool {
        let between = (object[1] - palm[1]).abs() < 0.5 * aperture;
        closing
            && between
            && self
                .finger_colliders
                .iter()
                .any(|&f| touching_now(world, f, object_collider))
    }

    /// Attaches the body `object` (centre `object_pos` [m]) to the palm at `palm` [m] by a
    /// fixed joint, centred between the fingers and aligned with the gripper.
    pub fn attach(
        &self,
        world: &mut PhysicsWorld,
        palm: [f32; 3],
        object: RigidBodyHandle,
        object_pos: [f32; 3],
    ) -> ImpulseJointHandle {
        let g = self.shape.grasp_point(palm);
        let r = self.shape.reach;
        let anchor = Vector::new(
            r[0] + (object_pos[0] - g[0]),
            r[1],
            r[2] + (object_pos[2] - g[2]),
        );
        let joint = FixedJointBuilder::new()
            .local_anchor1(anchor)
            .contacts_enabled(false);
        world.insert_impulse_joint(self.palm, object, joint)
    }
}

/// Whether two colliders touch or overlap where they are now (closer than
/// [`TOUCH_DISTANCE`]); unlike the narrow phase's contacts, which are those at the start of the
/// physics step, this sees a finger that moved into the block within the step.
fn touching_now(world: &PhysicsWorld, a: ColliderHandle, b: ColliderHandle) -> bool {
    let (a, b) = (&world.colliders[a], &world.colliders[b]);
    query::distance(a.position(), a.shape(), b.position(), b.shape())
        .is_ok_and(|d| d.distance <= TOUCH_DISTANCE)
}

/// Drives a kinematic position-based body onto `target` at the end of the physics step.
pub(crate) fn move_to(world: &mut PhysicsWorld, body: RigidBodyHandle, target: Vector) {
    world.bodies[body].set_next_kinematic_translation(target);
}
