//! The task's behaviour: construction and state access of [`SoccerKick`], the observations,
//! the detectors ([`classify_ball`]) and the [`Task`] impl (reset, step, scene).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::{ColliderHandle, PhysicsWorld, RigidBodyHandle};

use super::world::yaw_of;
use super::{
    ACTION_MASK, BALL_RADIUS, CONTROL_DT, CONTROL_HZ, CRITIC_OBS_DIM, GOAL_HALF_WIDTH, GOAL_X,
    KEEPER_HALF_EXTENTS, KICKED_SPEED, KeeperMotion, KeeperPattern, MAX_LINEAR_SPEED, MAX_YAW_RATE,
    NAME, PADDLE_HALF_EXTENTS, PADDLE_HOME, POLICY_OBS_DIM, POST_HEIGHT, POST_RADIUS,
    STOPPED_SPEED, SoccerKick, SoccerKickConfig, TABLE_HALF_THICKNESS, TABLE_HALF_WIDTH, TABLE_X,
    WORKSPACE_CENTRE, WORKSPACE_HALF, YAW_LIMIT,
};
use crate::common::{
    FrameHistory, body_pose, end_effector_spec, limit_velocities, limit_velocity, masked_action,
    sanitize, step_result, uniform,
};
use crate::scene::{Primitive, Shape, about_z};
use crate::{Observation, Step, Task, TaskSpec};

// ---------------------------------------------------------------------------------------------
// Detectors (pure functions of the ball position)
// ---------------------------------------------------------------------------------------------

/// Where the ball is, as the detectors see it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BallRegion {
    /// Wholly past the goal line, within the posts: the episode succeeds.
    Goal,
    /// On the table in front of the goal line.
    Field,
    /// Wholly past the goal line outside the posts: the episode fails.
    Wide,
    /// Off the table: the episode fails.
    Off,
}

/// Classifies a ball centre given in the world [m] (non-finite counts as off).
pub fn classify_ball(ball: [f32; 3]) -> BallRegion {
    let [x, y, z] = ball;
    if !(x.is_finite() && y.is_finite() && z.is_finite()) {
        return BallRegion::Off;
    }
    if z < 0.0 || x < TABLE_X.0 || x > TABLE_X.1 || y.abs() > TABLE_HALF_WIDTH {
        BallRegion::Off
    } else if x > GOAL_X + BALL_RADIUS {
        if y.abs() < GOAL_HALF_WIDTH {
            BallRegion::Goal
        } else {
            BallRegion::Wide
        }
    } else {
        BallRegion::Field
    }
}

impl SoccerKick {
    /// The task with the default configuration, reset with seed 0.
    pub fn new() -> Self {
        Self::with_config(SoccerKickConfig::default())
    }

    /// The task with a custom initial-state randomization, reset with seed 0.
    pub fn with_config(config: SoccerKickConfig) -> Self {
        let spec = end_effector_spec(
            NAME,
            ACTION_MASK,
            (POLICY_OBS_DIM, CRITIC_OBS_DIM),
            config.max_episode_steps,
            CONTROL_HZ,
        );
        let mut task = Self {
            spec,
            config,
            world: PhysicsWorld::new(),
            paddle: RigidBodyHandle::invalid(),
            ball: RigidBodyHandle::invalid(),
            keeper: RigidBodyHandle::invalid(),
            ball_collider: ColliderHandle::invalid(),
            keeper_collider: ColliderHandle::invalid(),
            keeper_motion: KeeperMotion {
                pattern: KeeperPattern::Sweep,
                speed: 1.0,
                phase: 0.0,
                pause: 0.0,
            },
            paddle_pos: PADDLE_HOME,
            paddle_yaw: 0.0,
            history: FrameHistory::from_fn(|_| [0.0; 3]),
            physics_steps: 0,
            steps: 0,
            kicked: false,
            blocked: false,
        };
        task.reset(0);
        task
    }

    /// The configuration in use.
    pub fn config(&self) -> &SoccerKickConfig {
        &self.config
    }

    /// Puts the ball at `ball_xy` [m] on the table rolling at `ball_vel` [m/s], the paddle at
    /// rest at `paddle_xy` [m] with yaw `paddle_yaw` [rad] (both clamped to the workspace), and
    /// the keeper on `keeper` from its time 0 (a non-finite or non-positive speed counts as
    /// 1 m/s). Restarts the episode clock, the detectors and the camera history. Returns the
    /// observation of that state.
    pub fn set_state(
        &mut self,
        ball_xy: [f32; 2],
        ball_vel: [f32; 2],
        paddle_xy: [f32; 2],
        paddle_yaw: f32,
        keeper: KeeperMotion,
    ) -> Observation {
        let paddle = std::array::from_fn(|i| {
            let (c, h) = (WORKSPACE_CENTRE[i], WORKSPACE_HALF[i]);
            sanitize(paddle_xy[i]).clamp(c - h, c + h)
        });
        let yaw = sanitize(paddle_yaw).clamp(-YAW_LIMIT, YAW_LIMIT);
        let keeper = KeeperMotion {
            speed: if keeper.speed.is_finite() && keeper.speed > 0.0 {
                keeper.speed
            } else {
                1.0
            },
            phase: sanitize(keeper.phase).rem_euclid(1.0),
            pause: sanitize(keeper.pause).max(0.0),
            ..keeper
        };
        self.build_world(
            ball_xy.map(sanitize),
            ball_vel.map(sanitize),
            paddle,
            yaw,
            keeper,
        );
        self.observe()
    }

    /// Control steps since the episode started.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// How the keeper moves this episode.
    pub fn keeper_motion(&self) -> KeeperMotion {
        self.keeper_motion
    }

    /// Whether the ball has been kicked (faster than [`KICKED_SPEED`]) this episode.
    pub fn kicked(&self) -> bool {
        self.kicked
    }

    /// Whether the ball has touched the keeper this episode.
    pub fn blocked(&self) -> bool {
        self.blocked
    }

    /// Ball centre in the world [m].
    pub fn ball_position(&self) -> [f32; 3] {
        self.world.bodies[self.ball].translation().to_array()
    }

    /// Ball linear velocity in the world [m/s].
    pub fn ball_velocity(&self) -> [f32; 3] {
        self.world.bodies[self.ball].linvel().to_array()
    }

    /// Paddle centre (world x, y) [m] and yaw [rad].
    pub fn paddle_pose(&self) -> ([f32; 2], f32) {
        let body = &self.world.bodies[self.paddle];
        let p = body.translation();
        ([p.x, p.y], yaw_of(*body.rotation()))
    }

    pub(super) fn observe(&self) -> Observation {
        let paddle = &self.world.bodies[self.paddle];
        let ball = &self.world.bodies[self.ball];
        let p = paddle.translation();
        let v = paddle.linvel();
        // The three camera frames: the newest and the two frame-to-frame displacements.
        let [f0, d01, d12] = self.history.encoded();

        let mut policy = Vec::with_capacity(POLICY_OBS_DIM);
        policy.extend_from_slice(&[p.x - PADDLE_HOME[0], p.y - PADDLE_HOME[1]]);
        policy.push(yaw_of(*paddle.rotation()));
        policy.extend_from_slice(&[v.x, v.y, paddle.angvel().z]);
        policy.extend_from_slice(&[f0[0], f0[1], d01[0], d01[1], d12[0], d12[1]]);
        policy.extend_from_slice(&[f0[2], d01[2], d12[2]]);

        let (keeper_y, keeper_vy) = self.keeper_state();
        let mut critic = Vec::with_capacity(CRITIC_OBS_DIM);
        critic.extend_from_slice(&policy);
        critic.extend_from_slice(&[keeper_y, keeper_vy]);
        critic.extend_from_slice(&ball.translation().to_array());
        critic.extend_from_slice(&ball.linvel().to_array());
        debug_assert_eq!(policy.len(), POLICY_OBS_DIM);
        debug_assert_eq!(critic.len(), CRITIC_OBS_DIM);
        Observation { policy, critic }
    }
}

impl Task for SoccerKick {
    fn spec(&self) -> &TaskSpec {
        &self.spec
    }

    fn scene(&self) -> Vec<Primitive> {
        let pose = |h| body_pose(&self.world, h);
        let (paddle_p, paddle_q) = pose(self.paddle);
        let (ball_p, ball_q) = pose(self.ball);
        let (keeper_p, keeper_q) = pose(self.keeper);
        let (x_lo, x_hi) = TABLE_X;
        let mut scene = vec![
            Primitive {
                id: "table".into(),
                position: [0.5 * (x_lo + x_hi), 0.0, -TABLE_HALF_THICKNESS],
                orientation: about_z(0.0),
                shape: Shape::Cube {
                    size: [
                        x_hi - x_lo,
                        2.0 * TABLE_HALF_WIDTH,
                        2.0 * TABLE_HALF_THICKNESS,
                    ],
                },
                color: [0.2, 0.5, 0.25, 1.0],
            },
            Primitive {
                id: "goal_line".into(),
                position: [GOAL_X, 0.0, 0.0005],
                orientation: about_z(0.0),
                shape: Shape::Cube {
                    size: [0.004, 2.0 * GOAL_HALF_WIDTH, 0.001],
                },
                color: [0.95, 0.95, 0.95, 1.0],
            },
        ];
        for (id, side) in [("post_left", 1.0), ("post_right", -1.0)] {
            scene.push(Primitive {
                id: id.into(),
                position: [
                    GOAL_X,
                    side * (GOAL_HALF_WIDTH + POST_RADIUS),
                    0.5 * POST_HEIGHT,
                ],
                orientation: about_z(0.0),
                shape: Shape::Cylinder {
                    diameter: 2.0 * POST_RADIUS,
                    height: POST_HEIGHT,
                },
                color: [0.95, 0.95, 0.95, 1.0],
            });
        }
        scene.extend([
            Primitive {
                id: "keeper".into(),
                position: keeper_p,
                orientation: keeper_q,
                shape: Shape::Cube {
                    size: KEEPER_HALF_EXTENTS.map(|h| 2.0 * h),
                },
                color: [0.85, 0.15, 0.15, 1.0],
            },
            Primitive {
                id: "paddle".into(),
                position: paddle_p,
                orientation: paddle_q,
                shape: Shape::Cube {
                    size: PADDLE_HALF_EXTENTS.map(|h| 2.0 * h),
                },
                color: [0.55, 0.55, 0.6, 1.0],
            },
            Primitive {
                id: "ball".into(),
                position: ball_p,
                orientation: ball_q,
                shape: Shape::Sphere {
                    diameter: 2.0 * BALL_RADIUS,
                },
                color: [0.95, 0.95, 0.95, 1.0],
            },
        ]);
        scene
    }

    fn reset(&mut self, seed: u64) -> Observation {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let cfg = &self.config;
        let ball = [
            uniform(&mut rng, cfg.init_ball_x),
            uniform(&mut rng, cfg.init_ball_y),
        ];
        let o = cfg.init_paddle_offset;
        let paddle = [
            PADDLE_HOME[0] + uniform(&mut rng, (-o, o)),
            PADDLE_HOME[1] + uniform(&mut rng, (-o, o)),
        ];
        let pattern = KeeperPattern::ALL[rng.random_range(0..KeeperPattern::ALL.len())];
        let keeper = KeeperMotion {
            pattern,
            speed: uniform(&mut rng, cfg.keeper_speed),
            phase: rng.random_range(0.0..1.0),
            pause: uniform(&mut rng, cfg.keeper_pause),
        };
        self.set_state(ball, [0.0; 2], paddle, 0.0, keeper)
    }

    fn step(&mut self, action: &[f32]) -> Step {
        let a = masked_action(NAME, action, &ACTION_MASK);
        let [vx, vy] = limit_velocities(
            &a,
            MAX_LINEAR_SPEED,
            &self.paddle_pos,
            (&WORKSPACE_CENTRE, &WORKSPACE_HALF),
            CONTROL_DT,
        );
        let wz = limit_velocity(a[5] * MAX_YAW_RATE, self.paddle_yaw, YAW_LIMIT, CONTROL_DT);

        self.step_physics(vx, vy, wz);

        self.steps += 1;
        let ball = self.ball_position();
        let (keeper_y, _) = self.keeper_state();
        self.history.push([ball[0], ball[1], keeper_y]);

        let [bvx, bvy, _] = self.ball_velocity();
        let speed = bvx.hypot(bvy);
        let stopped = self.kicked && speed < STOPPED_SPEED;
        if speed > KICKED_SPEED {
            self.kicked = true;
        }
        let (terminated, success) = match classify_ball(ball) {
            BallRegion::Goal => (true, true),
            BallRegion::Wide | BallRegion::Off => (true, false),
            BallRegion::Field => (self.blocked || stopped, false),
        };
        step_result(
            self.observe(),
            (terminated, success),
            self.steps,
            self.config.max_episode_steps,
        )
    }
}
