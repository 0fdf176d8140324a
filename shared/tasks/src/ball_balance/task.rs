//! The task's behaviour: construction and state access of [`BallBalance`], the observations,
//! the success detector ([`classify_ball`]) and the [`Task`] impl (reset, step, scene).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::math::{Rotation, Vector};
use rapier3d::prelude::{PhysicsWorld, RigidBodyHandle};

use super::world::rotation_vector;
use super::{
    ACTION_MASK, BALL_RADIUS, BALL_REST_HEIGHT, BallBalance, BallBalanceConfig, CENTER_TOLERANCE,
    CONTROL_DT, CONTROL_HZ, CRITIC_OBS_DIM, MAX_HOP, MAX_LINEAR_SPEED, MAX_TILT_RATE, NAME,
    PLATE_HALF_THICKNESS, PLATE_HOME, PLATE_RADIUS, POLICY_OBS_DIM, POSITION_LIMIT, SUCCESS_STEPS,
    TILT_LIMIT, sanitize,
};
use crate::common::{
    FrameHistory, body_pose, end_effector_spec, limit_velocities, masked_action, step_result,
    uniform,
};
use crate::scene::{Primitive, Shape};
use crate::{Observation, Step, Task, TaskSpec};

// ---------------------------------------------------------------------------------------------
// Detectors (pure functions of the ball position in the plate frame)
// ---------------------------------------------------------------------------------------------

/// Where the ball is, as the success detector sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BallRegion {
    /// On the plate and within [`CENTER_TOLERANCE`] of the centre.
    Centred,
    /// On the plate, outside the tolerance.
    OnPlate,
    /// Off the plate: the episode fails.
    Off,
}

/// Classifies a ball centre given in the plate frame [m] (non-finite counts as off).
pub fn classify_ball(ball_plate: [f32; 3]) -> BallRegion {
    let [x, y, z] = ball_plate;
    if !(x.is_finite() && y.is_finite() && z.is_finite()) {
        return BallRegion::Off;
    }
    let horizontal = (x * x + y * y).sqrt();
    if horizontal > PLATE_RADIUS || !(0.0..=BALL_REST_HEIGHT + MAX_HOP).contains(&z) {
        BallRegion::Off
    } else if horizontal <= CENTER_TOLERANCE {
        BallRegion::Centred
    } else {
        BallRegion::OnPlate
    }
}

impl BallBalance {
    /// The task with the default configuration, reset with seed 0.
    pub fn new() -> Self {
        Self::with_config(BallBalanceConfig::default())
    }

    /// The task with a custom initial-state randomization, reset with seed 0.
    pub fn with_config(config: BallBalanceConfig) -> Self {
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
            plate: RigidBodyHandle::invalid(),
            ball: RigidBodyHandle::invalid(),
            plate_pos: PLATE_HOME,
            plate_tilt: [0.0; 2],
            history: FrameHistory::from_fn(|_| [0.0; 2]),
            steps: 0,
            centred_streak: 0,
        };
        task.reset(0);
        task
    }

    /// The configuration in use.
    pub fn config(&self) -> &BallBalanceConfig {
        &self.config
    }

    /// Puts the plate at home with tilt rotation vector `(plate_tilt[0], plate_tilt[1], 0)`
    /// [rad] at rest, and the ball on its surface at `ball_pos_plate` (x, y in the plate frame,
    /// [m]) with world velocity `ball_vel` [m/s] (the component along the plate normal is
    /// dropped; the ball rolls without slipping). Restarts the episode clock, the success
    /// streak and the camera history. Returns the observation of that state.
    pub fn set_state(
        &mut self,
        ball_pos_plate: [f32; 2],
        ball_vel: [f32; 3],
        plate_tilt: [f32; 2],
    ) -> Observation {
        let tilt = [
            sanitize(plate_tilt[0]).clamp(-TILT_LIMIT, TILT_LIMIT),
            sanitize(plate_tilt[1]).clamp(-TILT_LIMIT, TILT_LIMIT),
        ];
        let pos = [sanitize(ball_pos_plate[0]), sanitize(ball_pos_plate[1])];
        let vel = ball_vel.map(sanitize);
        self.build_world([0.0; 3], tilt, pos, Vector::from(vel));
        self.observe()
    }

    /// Control steps since the episode started.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Consecutive control steps the ball has been within the centre tolerance.
    pub fn centred_streak(&self) -> usize {
        self.centred_streak
    }

    /// Ball centre in the plate frame [m].
    pub fn ball_in_plate_frame(&self) -> [f32; 3] {
        let plate = self.world.bodies[self.plate].position();
        let ball = self.world.bodies[self.ball].translation();
        plate.inverse_transform_point(ball).to_array()
    }

    /// Ball centre in the world [m].
    pub fn ball_position(&self) -> [f32; 3] {
        self.world.bodies[self.ball].translation().to_array()
    }

    /// Plate centre in the world [m] and its tilt rotation vector [rad].
    pub fn plate_pose(&self) -> ([f32; 3], [f32; 3]) {
        let body = &self.world.bodies[self.plate];
        (
            body.translation().to_array(),
            rotation_vector(*body.rotation()).to_array(),
        )
    }

    pub(super) fn ball_xy_plate(&self) -> [f32; 2] {
        let [x, y, _] = self.ball_in_plate_frame();
        [x, y]
    }

    pub(super) fn observe(&self) -> Observation {
        let plate = &self.world.bodies[self.plate];
        let ball = &self.world.bodies[self.ball];
        let centre = plate.translation();
        let rel = centre - Vector::from(PLATE_HOME);
        let tilt = rotation_vector(*plate.rotation());
        let linvel = plate.linvel();
        let angvel = plate.angvel();
        // The three camera frames: the newest and the two frame-to-frame displacements.
        let frames = self.history.encoded();

        let mut policy = Vec::with_capacity(POLICY_OBS_DIM);
        policy.extend_from_slice(&rel.to_array());
        policy.extend_from_slice(&tilt.to_array());
        policy.extend_from_slice(&linvel.to_array());
        policy.extend_from_slice(&angvel.to_array());
        for f in frames {
            policy.extend_from_slice(&f);
        }

        let mut critic = Vec::with_capacity(CRITIC_OBS_DIM);
        critic.extend_from_slice(&policy[0..2]);
        critic.extend_from_slice(&policy[3..]);
        critic.extend_from_slice(&centre.to_array());
        critic.extend_from_slice(&ball.translation().to_array());
        critic.extend_from_slice(&ball.linvel().to_array());
        debug_assert_eq!(policy.len(), POLICY_OBS_DIM);
        debug_assert_eq!(critic.len(), CRITIC_OBS_DIM);
        Observation { policy, critic }
    }
}

impl Task for BallBalance {
    fn spec(&self) -> &TaskSpec {
        &self.spec
    }

    fn scene(&self) -> Vec<Primitive> {
        let pose = |h| body_pose(&self.world, h);
        let (plate_p, plate_q) = pose(self.plate);
        let (ball_p, ball_q) = pose(self.ball);
        vec![
            Primitive {
                id: "plate".into(),
                position: plate_p,
                orientation: plate_q,
                shape: Shape::Cylinder {
                    diameter: 2.0 * PLATE_RADIUS,
                    height: 2.0 * PLATE_HALF_THICKNESS,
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
                color: [0.95, 0.55, 0.1, 1.0],
            },
        ]
    }

    fn reset(&mut self, seed: u64) -> Observation {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let cfg = &self.config;
        let radius = uniform(&mut rng, cfg.init_ball_radius);
        let angle = rng.random_range(0.0..std::f32::consts::TAU);
        let speed = uniform(&mut rng, cfg.init_ball_speed);
        let heading = rng.random_range(0.0..std::f32::consts::TAU);
        let tilt = [
            uniform(&mut rng, (-cfg.init_tilt, cfg.init_tilt)),
            uniform(&mut rng, (-cfg.init_tilt, cfg.init_tilt)),
        ];
        let offset = [
            uniform(&mut rng, (-cfg.init_plate_offset, cfg.init_plate_offset)),
            uniform(&mut rng, (-cfg.init_plate_offset, cfg.init_plate_offset)),
        ];
        let ball_xy = [radius * angle.cos(), radius * angle.sin()];
        // The velocity is drawn in the plate plane and expressed in the world.
        let rotation = Rotation::from_scaled_axis(Vector::new(tilt[0], tilt[1], 0.0));
        let vel = rotation * Vector::new(speed * heading.cos(), speed * heading.sin(), 0.0);
        self.build_world([offset[0], offset[1], 0.0], tilt, ball_xy, vel);
        self.observe()
    }

    fn step(&mut self, action: &[f32]) -> Step {
        let a = masked_action(NAME, action, &ACTION_MASK);
        let [vx, vy] = limit_velocities(
            &a[0..2],
            MAX_LINEAR_SPEED,
            &self.plate_pos[0..2],
            (&PLATE_HOME[0..2], &[POSITION_LIMIT; 2]),
            CONTROL_DT,
        );
        let [wx, wy] = limit_velocities(
            &a[3..5],
            MAX_TILT_RATE,
            &self.plate_tilt,
            (&[0.0; 2], &[TILT_LIMIT; 2]),
            CONTROL_DT,
        );

        self.step_physics(vx, vy, wx, wy);

        self.steps += 1;
        let xy = self.ball_xy_plate();
        self.history.push(xy);

        let (terminated, success) = match classify_ball(self.ball_in_plate_frame()) {
            BallRegion::Off => {
                self.centred_streak = 0;
                (true, false)
            }
            BallRegion::OnPlate => {
                self.centred_streak = 0;
                (false, false)
            }
            BallRegion::Centred => {
                self.centred_streak += 1;
                let done = self.centred_streak >= SUCCESS_STEPS;
                (done, done)
            }
        };
        step_result(
            self.observe(),
            (terminated, success),
            self.steps,
            self.config.max_episode_steps,
        )
    }
}
