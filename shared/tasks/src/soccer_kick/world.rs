//! The rapier world of the task: building table, goal posts, keeper, paddle and ball
//! ([`SoccerKick`]'s `build_world`), and driving the kinematic paddle and keeper through the
//! physics substeps of one control step.

use rapier3d::math::{Pose, Rotation, Vector};
use rapier3d::prelude::{ColliderBuilder, MassProperties, PhysicsWorld, RigidBodyBuilder};

use super::{
    BALL_ANGULAR_DAMPING, BALL_FRICTION, BALL_INERTIA_FACTOR, BALL_LINEAR_DAMPING, BALL_MASS,
    BALL_RADIUS, CONTROL_DT, GOAL_HALF_WIDTH, GOAL_X, GRAVITY, KEEPER_HALF_EXTENTS, KEEPER_X,
    KeeperMotion, PADDLE_HALF_EXTENTS, PADDLE_HEIGHT, PHYSICS_DT, POST_HEIGHT, POST_RADIUS,
    RESTITUTION, SUBSTEPS, SoccerKick, TABLE_FRICTION, TABLE_HALF_THICKNESS, TABLE_HALF_WIDTH,
    TABLE_X,
};
use crate::common::{FrameHistory, touching};

impl SoccerKick {
    /// Builds a fresh world: the ball on the table at `ball_xy` [m], rolling without slipping at
    /// `ball_vel` [m/s], the paddle at `paddle_xy` [m] with yaw `paddle_yaw` [rad] at rest, the
    /// keeper where `keeper` puts it at time 0. Restarts the episode clock, the detectors and the
    /// camera history.
    pub(super) fn build_world(
        &mut self,
        ball_xy: [f32; 2],
        ball_vel: [f32; 2],
        paddle_xy: [f32; 2],
        paddle_yaw: f32,
        keeper: KeeperMotion,
    ) {
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -GRAVITY);
        world.integration_parameters.dt = PHYSICS_DT;
        // Contact tolerances scale with the length unit: 0.1 m gives 0.5 mm allowed penetration.
        world.integration_parameters.length_unit = 0.1;

        // The table: a fixed slab whose top is z = 0.
        let (x_lo, x_hi) = TABLE_X;
        let table = world.insert_body(
            RigidBodyBuilder::fixed()
                .translation(Vector::new(0.5 * (x_lo + x_hi), 0.0, -TABLE_HALF_THICKNESS))
                .build(),
        );
        world.insert_collider(
            ColliderBuilder::cuboid(0.5 * (x_hi - x_lo), TABLE_HALF_WIDTH, TABLE_HALF_THICKNESS)
                .friction(TABLE_FRICTION)
                .restitution(0.0),
            Some(table),
        );

        // The goal posts, on the goal line just outside the mouth (parry's cylinder axis is y;
        // turned onto z).
        for side in [-1.0, 1.0] {
            let post = world.insert_body(
                RigidBodyBuilder::fixed()
                    .translation(Vector::new(
                        GOAL_X,
                        side * (GOAL_HALF_WIDTH + POST_RADIUS),
                        0.5 * POST_HEIGHT,
                    ))
                    .build(),
            );
            world.insert_collider(
                ColliderBuilder::cylinder(0.5 * POST_HEIGHT, POST_RADIUS)
                    .rotation(Vector::new(std::f32::consts::FRAC_PI_2, 0.0, 0.0))
                    .restitution(RESTITUTION),
                Some(post),
            );
        }

        // The keeper: a kinematic box standing on the table, moved along the goal line.
        let (keeper_y, _) = keeper.state(0.0);
        let keeper_body = world.insert_body(
            RigidBodyBuilder::kinematic_position_based()
                .translation(Vector::new(KEEPER_X, keeper_y, KEEPER_HALF_EXTENTS[2]))
                .build(),
        );
        let [kx, ky, kz] = KEEPER_HALF_EXTENTS;
        let keeper_collider = world.insert_collider(
            ColliderBuilder::cuboid(kx, ky, kz).restitution(RESTITUTION),
            Some(keeper_body),
        );

        // The paddle: a kinematic velocity-based box whose face normal is its body x axis.
        let paddle_pose = Pose::from_parts(
            Vector::new(paddle_xy[0], paddle_xy[1], PADDLE_HEIGHT),
            Rotation::from_rotation_z(paddle_yaw),
        );
        let paddle = world.insert_body(
            RigidBodyBuilder::kinematic_velocity_based()
                .pose(paddle_pose)
                .build(),
        );
        let [px, py, pz] = PADDLE_HALF_EXTENTS;
        world.insert_collider(
            ColliderBuilder::cuboid(px, py, pz)
                .friction(BALL_FRICTION)
                .restitution(RESTITUTION),
            Some(paddle),
        );

        // The ball, on the table.
        let v = Vector::new(ball_vel[0], ball_vel[1], 0.0);
        let ball = world.insert_body(
            RigidBodyBuilder::dynamic()
                .translation(Vector::new(ball_xy[0], ball_xy[1], BALL_RADIUS))
                .linvel(v)
                .angvel(Vector::Z.cross(v) / BALL_RADIUS)
                .linear_damping(BALL_LINEAR_DAMPING)
                .angular_damping(BALL_ANGULAR_DAMPING)
                .ccd_enabled(true)
                .can_sleep(false)
                .build(),
        );
        let inertia = BALL_INERTIA_FACTOR * BALL_MASS * BALL_RADIUS * BALL_RADIUS;
        let ball_collider = world.insert_collider(
            ColliderBuilder::ball(BALL_RADIUS)
                .mass_properties(MassProperties::new(
                    Vector::ZERO,
                    BALL_MASS,
                    Vector::splat(inertia),
                ))
                .friction(BALL_FRICTION)
                .restitution(RESTITUTION),
            Some(ball),
        );

        self.world = world;
        self.paddle = paddle;
        self.ball = ball;
        self.keeper = keeper_body;
        self.ball_collider = ball_collider;
        self.keeper_collider = keeper_collider;
        self.keeper_motion = keeper;
        self.paddle_pos = paddle_xy;
        self.paddle_yaw = paddle_yaw;
        self.physics_steps = 0;
        self.steps = 0;
        self.kicked = false;
        self.blocked = false;
        // The camera watched before the episode began: the ball came along its velocity, the
        // keeper moved on its motion.
        self.history = FrameHistory::from_fn(|i| {
            let back = i as f32 * CONTROL_DT;
            let (y, _) = keeper.state(-back);
            [
                ball_xy[0] - ball_vel[0] * back,
                ball_xy[1] - ball_vel[1] * back,
                y,
            ]
        });
    }

    /// Advances the physics by one control step ([`SUBSTEPS`] physics steps) with the paddle
    /// commanded at linear velocity `(vx, vy)` [m/s] and yaw rate `wz` [rad/s] (already
    /// limited to the workspace), the keeper on its motion. Records a touch of ball and keeper.
    pub(super) fn step_physics(&mut self, vx: f32, vy: f32, wz: f32) {
        for _ in 0..SUBSTEPS {
            self.paddle_pos[0] += vx * PHYSICS_DT;
            self.paddle_pos[1] += vy * PHYSICS_DT;
            self.paddle_yaw += wz * PHYSICS_DT;
            // Drive the kinematic paddle exactly onto the commanded pose at the end of the
            // physics step.
            let target = Vector::new(self.paddle_pos[0], self.paddle_pos[1], PADDLE_HEIGHT);
            let body = &mut self.world.bodies[self.paddle];
            let linvel = (target - body.translation()) / PHYSICS_DT;
            let yaw_rate = (self.paddle_yaw - yaw_of(*body.rotation())) / PHYSICS_DT;
            body.set_linvel(linvel, true);
            body.set_angvel(Vector::new(0.0, 0.0, yaw_rate), true);

            self.physics_steps += 1;
            let (y, _) = self
                .keeper_motion
                .state(self.physics_steps as f32 * PHYSICS_DT);
            self.world.bodies[self.keeper].set_next_kinematic_translation(Vector::new(
                KEEPER_X,
                y,
                KEEPER_HALF_EXTENTS[2],
            ));
            self.world.step();
            if touching(&self.world, self.ball_collider, self.keeper_collider) {
                self.blocked = true;
            }
        }
    }

    /// The keeper's centre y and velocity y now [m, m/s].
    pub fn keeper_state(&self) -> (f32, f32) {
        self.keeper_motion
            .state(self.physics_steps as f32 * PHYSICS_DT)
    }
}

/// Yaw of a rotation about z [rad], in (-pi, pi].
pub(super) fn yaw_of(q: Rotation) -> f32 {
    let q = if q.w < 0.0 { -q } else { q };
    2.0 * q.z.atan2(q.w)
}
