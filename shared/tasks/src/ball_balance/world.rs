//! The rapier world of the task: building the plate and the ball ([`BallBalance`]'s
//! `build_world`), driving the kinematic plate through the physics substeps of one control step,
//! and the rotation helper they use.

use rapier3d::math::{Pose, Rotation, Vector};
use rapier3d::prelude::{ColliderBuilder, MassProperties, PhysicsWorld, RigidBodyBuilder};

use crate::common::FrameHistory;

use super::{
    BALL_ANGULAR_DAMPING, BALL_FRICTION, BALL_INERTIA_FACTOR, BALL_LINEAR_DAMPING, BALL_MASS,
    BALL_RADIUS, BALL_REST_HEIGHT, BallBalance, CONTROL_DT, GRAVITY, PHYSICS_DT, PLATE_FRICTION,
    PLATE_HALF_THICKNESS, PLATE_HOME, PLATE_RADIUS, SUBSTEPS,
};

impl BallBalance {
    /// Builds a fresh world: plate at `offset` [m] from home with the given tilt [rad], at rest;
    /// ball on its surface at plate-frame (x, y) [m] with the in-plane part of the world velocity
    /// `ball_vel` [m/s], rolling without slipping.
    pub(super) fn build_world(
        &mut self,
        offset: [f32; 3],
        tilt: [f32; 2],
        ball_xy: [f32; 2],
        ball_vel: Vector,
    ) {
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -GRAVITY);
        world.integration_parameters.dt = PHYSICS_DT;
        // Contact tolerances scale with the length unit: 0.1 m gives 0.5 mm allowed penetration.
        world.integration_parameters.length_unit = 0.1;

        let centre = Vector::from(PLATE_HOME) + Vector::from(offset);
        let rotation = Rotation::from_scaled_axis(Vector::new(tilt[0], tilt[1], 0.0));
        let plate_pose = Pose::from_parts(centre, rotation);
        let plate_body = RigidBodyBuilder::kinematic_velocity_based()
            .pose(plate_pose)
            .build();
        let plate = world.insert_body(plate_body);
        // parry's cylinder axis is y; turn it onto the plate normal z. Centred on the body
        // origin, so the rotation centre (centre of mass) is the plate centre.
        let plate_collider = ColliderBuilder::cylinder(PLATE_HALF_THICKNESS, PLATE_RADIUS)
            .rotation(Vector::new(std::f32::consts::FRAC_PI_2, 0.0, 0.0))
            .friction(PLATE_FRICTION)
            .restitution(0.0);
        world.insert_collider(plate_collider, Some(plate));

        let normal = rotation * Vector::Z;
        let in_plane_vel = ball_vel - normal * normal.dot(ball_vel);
        let ball_centre =
            plate_pose.transform_point(Vector::new(ball_xy[0], ball_xy[1], BALL_REST_HEIGHT));
        let ball_body = RigidBodyBuilder::dynamic()
            .translation(ball_centre)
            .linvel(in_plane_vel)
            .angvel(normal.cross(in_plane_vel) / BALL_RADIUS)
            .linear_damping(BALL_LINEAR_DAMPING)
            .angular_damping(BALL_ANGULAR_DAMPING)
            .can_sleep(false)
            .build();
        let ball = world.insert_body(ball_body);
        let inertia = BALL_INERTIA_FACTOR * BALL_MASS * BALL_RADIUS * BALL_RADIUS;
        let ball_collider = ColliderBuilder::ball(BALL_RADIUS)
            .mass_properties(MassProperties::new(
                Vector::ZERO,
                BALL_MASS,
                Vector::splat(inertia),
            ))
            .friction(BALL_FRICTION)
            .restitution(0.0);
        world.insert_collider(ball_collider, Some(ball));

        self.world = world;
        self.plate = plate;
        self.ball = ball;
        self.plate_pos = centre.to_array();
        self.plate_tilt = tilt;
        self.steps = 0;
        self.centred_streak = 0;
        // The camera watched before the episode began: the history frames are the ball's
        // positions extrapolated backwards along its initial in-plane velocity, so the first
        // observation already shows how the ball moves.
        let xy = self.ball_xy_plate();
        let rotation = Rotation::from_scaled_axis(Vector::new(tilt[0], tilt[1], 0.0));
        let v = rotation.inverse() * ball_vel;
        self.history = FrameHistory::from_fn(|i| {
            let back = i as f32 * CONTROL_DT;
            [xy[0] - v.x * back, xy[1] - v.y * back]
        });
    }

    /// Advances the physics by one control step ([`SUBSTEPS`] physics steps) with the plate
    /// commanded at linear velocity `(vx, vy)` [m/s] and tilt rate `(wx, wy)` [rad/s] (already
    /// limited to the workspace).
    pub(super) fn step_physics(&mut self, vx: f32, vy: f32, wx: f32, wy: f32) {
        for _ in 0..SUBSTEPS {
            self.plate_pos[0] += vx * PHYSICS_DT;
            self.plate_pos[1] += vy * PHYSICS_DT;
            self.plate_tilt[0] += wx * PHYSICS_DT;
            self.plate_tilt[1] += wy * PHYSICS_DT;
            // Drive the kinematic body exactly onto the commanded pose at the end of the
            // physics step (rapier integrates `exp(w dt) q` about the centre of mass).
            let target_pos = Vector::from(self.plate_pos);
            let target_rot = Rotation::from_scaled_axis(Vector::new(
                self.plate_tilt[0],
                self.plate_tilt[1],
                0.0,
            ));
            let body = &mut self.world.bodies[self.plate];
            let linvel = (target_pos - body.translation()) / PHYSICS_DT;
            let angvel = rotation_vector(target_rot * body.rotation().inverse()) / PHYSICS_DT;
            body.set_linvel(linvel, true);
            body.set_angvel(angvel, true);
            self.world.step();
        }
    }
}

/// Rotation vector of `q` with the angle in [0, pi].
pub(super) fn rotation_vector(q: Rotation) -> Vector {
    let q = if q.w < 0.0 { -q } else { q };
    q.to_scaled_axis()
}
