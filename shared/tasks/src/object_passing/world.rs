//! The rapier world of the task: building holder, block, palm and fingers
//! ([`ObjectPassing`]'s `build_world`), the grasp rule, and driving the kinematic bodies
//! through the physics substeps of one control step.

use rapier3d::math::Vector;
use rapier3d::prelude::{
    ColliderBuilder, FixedJointBuilder, PhysicsWorld, RigidBodyBuilder, RigidBodyHandle,
};

use super::{
    FINGER_HALF_EXTENTS, FINGER_SPEED, GRASP_REACH, GRAVITY, GRIP_CLEARANCE, HAND_HALF_EXTENTS,
    HolderMotion, OBJECT_HALF_EXTENTS, OBJECT_MASS, ObjectPassing, PALM_HALF_EXTENTS, PHYSICS_DT,
    RELEASE_MARGIN, SUBSTEPS,
};
use crate::common::{FrameHistory, body_pose};
use crate::gripper::{FingerRule, GripperCommand, GripperShape, move_to};

/// From the block's centre to the holder's hand centre [m]: the hand sits on the block.
const HAND_OFFSET: f32 = OBJECT_HALF_EXTENTS[2] + HAND_HALF_EXTENTS[2];

/// The block's width between the fingers [m].
pub(super) const OBJECT_WIDTH: f32 = 2.0 * OBJECT_HALF_EXTENTS[1];

/// The aperture of a gripper holding the block [m].
pub(super) const HOLD_APERTURE: f32 = OBJECT_WIDTH + 2.0 * GRIP_CLEARANCE;

/// Widest aperture command that can grasp the block [m]: the widest a holding gripper may be
/// commanded without letting the block go.
const GRASP_COMMAND: f32 = OBJECT_WIDTH + RELEASE_MARGIN;

/// The gripper: fingers along +x in front of the palm.
pub(super) const GRIPPER_SHAPE: GripperShape = GripperShape {
    palm_half: PALM_HALF_EXTENTS,
    finger_half: FINGER_HALF_EXTENTS,
    reach: [GRASP_REACH, 0.0, 0.0],
};

/// How the fingers move and hold the block.
const FINGER_RULE: FingerRule = FingerRule {
    speed: FINGER_SPEED,
    object_width: OBJECT_WIDTH,
    clearance: GRIP_CLEARANCE,
    release_margin: RELEASE_MARGIN,
};

impl ObjectPassing {
    /// Builds a fresh world: the palm at rest at `palm` [m] with the fingers open, the holder
    /// holding the block where `motion` puts it at time 0. Restarts the episode clock, the
    /// detectors and the camera history.
    pub(super) fn build_world(&mut self, palm: [f32; 3], motion: HolderMotion) {
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -GRAVITY);
        world.integration_parameters.dt = PHYSICS_DT;
        // Contact tolerances scale with the length unit: 0.1 m gives 0.5 mm allowed penetration.
        world.integration_parameters.length_unit = 0.1;

        let (start, _) = motion.state(0.0);
        // The holder's hand: a kinematic body (drawn, no collider) on top of the block.
        let holder = world.insert_body(
            RigidBodyBuilder::kinematic_position_based()
                .translation(Vector::new(start[0], start[1], start[2] + HAND_OFFSET))
                .build(),
        );
        // The block, hanging from the hand by a fixed joint.
        let object = world.insert_body(
            RigidBodyBuilder::dynamic()
                .translation(Vector::from(start))
                .can_sleep(false)
                .build(),
        );
        let [ox, oy, oz] = OBJECT_HALF_EXTENTS;
        let object_collider = world.insert_collider(
            ColliderBuilder::cuboid(ox, oy, oz).mass(OBJECT_MASS),
            Some(object),
        );
        let holder_joint = world.insert_impulse_joint(
            holder,
            object,
            FixedJointBuilder::new().local_anchor1(Vector::new(0.0, 0.0, -HAND_OFFSET)),
        );

        // Our gripper: palm and two fingers, kinematic; their contacts with the block exert
        // no force: the grasp is the rule of `step_physics`.
        let aperture = super::MAX_APERTURE;
        let gripper = GRIPPER_SHAPE.build(&mut world, palm, aperture);

        self.world = world;
        self.gripper = gripper;
        self.object = object;
        self.object_collider = object_collider;
        self.holder = holder;
        self.holder_joint = Some(holder_joint);
        self.grasp_joint = None;
        self.holder_motion = motion;
        self.released_at = None;
        self.palm_pos = palm;
        self.palm_vel = [0.0; 3];
        self.aperture = aperture;
        self.dropped = false;
        self.held_steps = 0;
        self.physics_steps = 0;
        self.steps = 0;
        // The camera watched before the episode began: the block on the holder's path, the
        // gripper at rest.
        self.history = FrameHistory::from_fn(|i| {
            let (p, _) = self.holder_motion.state(-(i as f32) * super::CONTROL_DT);
            std::array::from_fn(|k| p[k] - self.grasp_point()[k])
        });
    }

    /// Advances the physics by one control step ([`SUBSTEPS`] physics steps) with the palm
    /// commanded at velocity `v` [m/s] (already limited to the workspace) and the fingers
    /// towards `aperture_target` [m]; the holder on its path until it releases the block.
    /// Applies the grasp rule and the release of the block by an opening gripper.
    pub(super) fn step_physics(&mut self, v: [f32; 3], aperture_target: f32) {
        let command = GripperCommand {
            velocity: v,
            aperture: aperture_target,
            dt: PHYSICS_DT,
        };
        for _ in 0..SUBSTEPS {
            let fingers = self.gripper.drive(
                &mut self.world,
                &FINGER_RULE,
                command,
                &mut self.palm_pos,
                &mut self.aperture,
                &mut self.grasp_joint,
            );
            self.dropped |= fingers.release;
            let palm = self.palm_pos;
            self.physics_steps += 1;
            let (p, _) = self.holder_state();
            move_to(
                &mut self.world,
                self.holder,
                Vector::new(p[0], p[1], p[2] + HAND_OFFSET),
            );
            self.world.step();

            // The grasp rule: a closing finger touches the block and the block's centre is
            // between the fingers (they will squeeze it), and the fingers are commanded closed
            // enough to keep it (a command the release rule would open on at once is an open
            // gripper twitching, e.g. by execution noise, and grasps nothing).
            if self.holder_joint.is_some()
                && aperture_target <= GRASP_COMMAND
                && self.gripper.grasps(
                    &self.world,
                    palm,
                    self.aperture,
                    fingers.closing,
                    self.object_position(),
                    self.object_collider,
                )
            {
                self.grasp();
            }
        }
    }

    /// The grasp rule: the block is attached to the palm centred between the fingers and
    /// aligned with the gripper, the fingers stop on it, and the holder lets go.
    fn grasp(&mut self) {
        let o = self.object_position();
        let joint = self
            .gripper
            .attach(&mut self.world, self.palm_pos, self.object, o);
        self.grasp_joint = Some(joint);
        if let Some(j) = self.holder_joint.take() {
            self.world.remove_impulse_joint(j);
        }
        self.released_at = Some(self.physics_steps as f32 * PHYSICS_DT);
        self.aperture = HOLD_APERTURE;
    }

    /// Where the holder's path holds the block's centre now [m] and its velocity [m/s] (the
    /// hand sits on the block's top); it stands still once it has released the block.
    pub fn holder_state(&self) -> ([f32; 3], [f32; 3]) {
        match self.released_at {
            Some(t) => (self.holder_motion.state(t).0, [0.0; 3]),
            None => self
                .holder_motion
                .state(self.physics_steps as f32 * PHYSICS_DT),
        }
    }

    /// The holder's hand centre (world) [m] and velocity [m/s].
    pub fn holder_hand(&self) -> ([f32; 3], [f32; 3]) {
        let (p, v) = self.holder_state();
        ([p[0], p[1], p[2] + HAND_OFFSET], v)
    }

    /// The grasp point between the fingers (world) [m].
    pub fn grasp_point(&self) -> [f32; 3] {
        GRIPPER_SHAPE.grasp_point(self.palm_pos)
    }

    pub(super) fn body_pose(&self, h: RigidBodyHandle) -> ([f32; 3], [f32; 4]) {
        body_pose(&self.world, h)
    }
}
