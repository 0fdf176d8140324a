//! The rapier world of the task: building table, turntable, block and gripper
//! ([`DynamicPicking`]'s `build_world`), and driving the kinematic bodies and the grasp rule
//! through the physics substeps of one control step.

use rapier3d::math::{Pose, Rotation, Vector};
use rapier3d::prelude::{
    ColliderBuilder, PhysicsWorld, RigidBodyBuilder, RigidBodyHandle, RigidBodyType,
};

use super::{
    CONTROL_DT, DynamicPicking, FINGER_HALF_EXTENTS, FINGER_SPEED, FRICTION, GRASP_REACH, GRAVITY,
    GRIP_CLEARANCE, MAX_APERTURE, OBJECT_HALF_EXTENTS, OBJECT_MASS, PALM_HALF_EXTENTS, PHYSICS_DT,
    PLATE_HALF_THICKNESS, PLATE_RADIUS, RELEASE_MARGIN, SUBSTEPS, TABLE_DEPTH,
};
use crate::common::{FrameHistory, body_pose};
use crate::gripper::{FingerRule, GripperCommand, GripperShape};

/// The block's width between the fingers once held (the grasp squares it to them) [m].
pub(super) const OBJECT_WIDTH: f32 = 2.0 * OBJECT_HALF_EXTENTS[1];

/// Half extents of the table (drawn and solid) [m].
pub(super) const TABLE_HALF_EXTENTS: [f32; 3] = [0.4, 0.4, 0.02];

/// The gripper: fingers pointing down from the palm.
pub(super) const GRIPPER_SHAPE: GripperShape = GripperShape {
    palm_half: PALM_HALF_EXTENTS,
    finger_half: FINGER_HALF_EXTENTS,
    reach: [0.0, 0.0, -GRASP_REACH],
};

/// How the fingers move and hold the block.
pub(super) const FINGER_RULE: FingerRule = FingerRule {
    speed: FINGER_SPEED,
    object_width: OBJECT_WIDTH,
    clearance: GRIP_CLEARANCE,
    release_margin: RELEASE_MARGIN,
};

/// Where a point at `p` on a plate turning at `omega` [rad/s] is after `t` [s] (about the
/// z axis through the origin), and its velocity there.
pub(super) fn on_plate(p: [f32; 3], omega: f32, t: f32) -> ([f32; 3], [f32; 3]) {
    let (s, c) = (omega * t).sin_cos();
    let q = [c * p[0] - s * p[1], s * p[0] + c * p[1], p[2]];
    (q, [-omega * q[1], omega * q[0], 0.0])
}

impl DynamicPicking {
    /// Builds a fresh world: the palm at rest at `palm` [m] with the fingers open, the plate
    /// turning at `plate_speed` [rad/s] from angle 0, the block resting on it at `object`
    /// (x, y) [m] with yaw `yaw` [rad], moving with it. Restarts the episode clock, the
    /// detectors and the camera history.
    pub(super) fn build_world(
        &mut self,
        palm: [f32; 3],
        plate_speed: f32,
        object: [f32; 2],
        yaw: f32,
    ) {
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -GRAVITY);
        world.integration_parameters.dt = PHYSICS_DT;
        // Contact tolerances scale with the length unit: 0.1 m gives 0.5 mm allowed penetration.
        world.integration_parameters.length_unit = 0.1;

        let [tx, ty, tz] = TABLE_HALF_EXTENTS;
        let table = world.insert_body(
            RigidBodyBuilder::fixed()
                .translation(Vector::new(0.0, 0.0, -TABLE_DEPTH - tz))
                .build(),
        );
        world.insert_collider(
            ColliderBuilder::cuboid(tx, ty, tz).friction(FRICTION),
            Some(table),
        );

        // The turntable: kinematic, spinning about its axis (the world z axis), top face at
        // z = 0. parry's cylinder axis is y; turn it onto z.
        let plate = world.insert_body(
            RigidBodyBuilder::kinematic_velocity_based()
                .translation(Vector::new(0.0, 0.0, -PLATE_HALF_THICKNESS))
                .angvel(Vector::new(0.0, 0.0, plate_speed))
                .build(),
        );
        world.insert_collider(
            ColliderBuilder::cylinder(PLATE_HALF_THICKNESS, PLATE_RADIUS)
                .rotation(Vector::new(std::f32::consts::FRAC_PI_2, 0.0, 0.0))
                .friction(FRICTION)
                .restitution(0.0),
            Some(plate),
        );

        // The block, resting on the plate and carried by it (kinematic until grasped: friction
        // on a rapier turntable let it creep outwards).
        let [ox, oy, oz] = OBJECT_HALF_EXTENTS;
        let at = [object[0], object[1], oz];
        let object_body = world.insert_body(
            RigidBodyBuilder::kinematic_position_based()
                .translation(Vector::from(at))
                .rotation(Vector::new(0.0, 0.0, yaw))
                .can_sleep(false)
                .build(),
        );
        let object_collider = world.insert_collider(
            ColliderBuilder::cuboid(ox, oy, oz)
                .mass(OBJECT_MASS)
                .friction(FRICTION)
                .restitution(0.0),
            Some(object_body),
        );

        // Our gripper: palm and two fingers, kinematic; their contacts exert no force.
        let gripper = GRIPPER_SHAPE.build(&mut world, palm, MAX_APERTURE);

        self.world = world;
        self.gripper = gripper;
        self.plate = plate;
        self.table = table;
        self.object = object_body;
        self.object_collider = object_collider;
        self.grasp_joint = None;
        self.plate_speed = plate_speed;
        self.object_start = (at, yaw);
        self.physics_steps = 0;
        self.palm_pos = palm;
        self.palm_vel = [0.0; 3];
        self.aperture = MAX_APERTURE;
        self.dropped = false;
        self.held_steps = 0;
        self.steps = 0;
        // The camera watched before the episode began: the block on its circle, the gripper at
        // rest.
        let g = self.grasp_point();
        self.history = FrameHistory::from_fn(|i| {
            let (p, _) = on_plate(at, plate_speed, -(i as f32) * CONTROL_DT);
            std::array::from_fn(|k| p[k] - g[k])
        });
    }

    /// Advances the physics by one control step ([`SUBSTEPS`] physics steps) with the palm
    /// commanded at velocity `v` [m/s] (already limited to the workspace) and the fingers
    /// towards `aperture_target` [m]. Applies the grasp rule and the release of the block by an
    /// opening gripper.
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
            if self.grasp_joint.is_none() && !self.dropped {
                self.carry_object();
            }
            self.world.step();

            if self.grasp_joint.is_none()
                && !self.dropped
                && self.gripper.grasps(
                    &self.world,
                    palm,
                    self.aperture,
                    fingers.closing,
                    self.object_position(),
                    self.object_collider,
                )
            {
                let o = self.object_position();
                self.world.bodies[self.object].set_body_type(RigidBodyType::Dynamic, true);
                let joint = self.gripper.attach(&mut self.world, palm, self.object, o);
                self.grasp_joint = Some(joint);
                self.aperture = FINGER_RULE.hold_aperture();
            }
        }
    }

    /// Drives the block to where the plate carries it at the end of this physics step.
    fn carry_object(&mut self) {
        let t = self.physics_steps as f32 * PHYSICS_DT;
        let (at, yaw) = self.object_start;
        let (p, _) = on_plate(at, self.plate_speed, t);
        let pose = Pose::from_parts(
            Vector::from(p),
            Rotation::from_rotation_z(yaw + self.plate_speed * t),
        );
        self.world.bodies[self.object].set_next_kinematic_position(pose);
    }

    /// The grasp point between the fingers (world) [m]: the end effector.
    pub fn grasp_point(&self) -> [f32; 3] {
        GRIPPER_SHAPE.grasp_point(self.palm_pos)
    }

    /// The plate's angle about +z [rad].
    pub fn plate_angle(&self) -> f32 {
        let x = self.world.bodies[self.plate].rotation() * Vector::X;
        x.y.atan2(x.x)
    }

    pub(super) fn body_pose(&self, h: RigidBodyHandle) -> ([f32; 3], [f32; 4]) {
        body_pose(&self.world, h)
    }
}

/// The identity rotation (drawing the unrotated table).
pub(super) fn identity() -> [f32; 4] {
    let q = Rotation::IDENTITY;
    [q.x, q.y, q.z, q.w]
}
