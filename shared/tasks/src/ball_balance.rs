//! Ball Balancing (the paper's real-world task), simulated with rapier3d.
//!
//! A thin round plate is carried by a Cartesian-velocity-controlled end effector: a kinematic
//! velocity-based rigid body whose rotation centre is the plate centre. A ping-pong ball rolls on
//! it. The robot must tilt the plate so the ball comes to the centre and stays within
//! [`CENTER_TOLERANCE`] of it for [`SUCCESS_STEPS`] consecutive control steps.
//!
//! World frame: z up, gravity `-z`. The plate frame is the plate body's frame: origin at the
//! centre of the plate slab, z along the plate normal. The plate's orientation is kept on the
//! "tilt manifold": its rotation vector always has a zero z component (no yaw).
//!
//! # Action (7-D, every entry in [-1, 1])
//!
//! | index | meaning | unit after scaling |
//! |---|---|---|
//! | 0, 1 | plate linear velocity x, y | x [`MAX_LINEAR_SPEED`] m/s |
//! | 2 | linear velocity z (masked, ignored) | |
//! | 3, 4 | rate of the tilt rotation vector x, y | x [`MAX_TILT_RATE`] rad/s |
//! | 5 | angular velocity z (masked, ignored) | |
//! | 6 | gripper (masked, ignored) | |
//!
//! NaN or infinite entries count as 0. The plate is clamped to [`POSITION_LIMIT`] around
//! [`PLATE_HOME`] in x/y and to [`TILT_LIMIT`] per tilt component: the part of a commanded
//! velocity that would leave the limits within the control step is removed (the plate stops at
//! the limit).
//!
//! # Policy observation (18 values, [`POLICY_OBS_DIM`])
//!
//! State vectors stand in for the paper's three-frame stack of exterior images.
//!
//! | range | meaning | unit |
//! |---|---|---|
//! | `0..3` | plate centre position relative to [`PLATE_HOME`] (x, y, z) | m |
//! | `3..6` | plate tilt as a rotation vector (world frame; z is always ~0) | rad |
//! | `6..9` | plate linear velocity (world) | m/s |
//! | `9..12` | plate angular velocity (world) | rad/s |
//! | `12..14` | ball position in the plate frame (x, y) at step t | m |
//! | `14..16` | its displacement since step t - k ([`HISTORY_STRIDE`] k = 2): p_t - p_{t-k} | m |
//! | `16..18` | the displacement before that: p_{t-k} - p_{t-2k} | m |
//!
//! At the start of an episode the history frames are the ball's positions extrapolated
//! backwards along its initial velocity (the camera was watching before the episode began).
//!
//! # Critic observation (26 values, [`CRITIC_OBS_DIM`])
//!
//! The policy observation without the plate's vertical position (index 2, removed as in the
//! paper), followed by the privileged state of the paper's "Additional Critic Inputs":
//!
//! | range | meaning | unit |
//! |---|---|---|
//! | `0..2` | plate centre position relative to home (x, y) | m |
//! | `2..5` | plate tilt rotation vector | rad |
//! | `5..8` | plate linear velocity | m/s |
//! | `8..11` | plate angular velocity | rad/s |
//! | `11..17` | ball (x, y) in the plate frame at t and its two displacements, as above | m |
//! | `17..20` | plate centre (world x, y, z) | m |
//! | `20..23` | ball centre (world x, y, z) | m |
//! | `23..26` | ball linear velocity (world x, y, z) | m/s |
//!
//! The index ranges are also available as constants in [`policy_idx`] and [`critic_idx`].
//!
//! # Episode end
//!
//! * success (reward 1, terminated): the ball is within [`CENTER_TOLERANCE`] of the plate centre
//!   (horizontal distance in the plate frame) after [`SUCCESS_STEPS`] consecutive control steps;
//! * failure (reward 0, terminated): the ball left the plate (horizontal distance in the plate
//!   frame beyond [`PLATE_RADIUS`], its centre below the plate's mid-plane, or thrown more than
//!   [`MAX_HOP`] above the surface);
//! * timeout (truncated) after `max_episode_steps` control steps (default
//!   [`MAX_EPISODE_STEPS`]).
//!
//! # Delay
//!
//! The task is tuned so that observation delay matters, as on the real robot: the scripted
//! [`BallBalanceDemonstrator`] succeeds in nearly every episode when it acts on the current
//! observation, and clearly less often when it acts on observations 5 control steps (167 ms) old
//! (see [`run_demonstrator`]): on seeds 0..100, 99 successes at delay 0 and 36 at delay 5
//! (seeds 0..1000: 98.7 % and 33 %). A gentler controller (`kp` 4, `kd` 1.5, `k_tilt` 7)
//! succeeds 98 times at delay 5 (92 at delay 0), so the delayed task remains solvable.

use std::ops::Range;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::math::{Pose, Rotation, Vector};
use rapier3d::prelude::{
    ColliderBuilder, MassProperties, PhysicsWorld, RigidBodyBuilder, RigidBodyHandle,
};

use crate::scene::{Primitive, Shape};
use crate::{Demonstrator, Observation, Step, Task, TaskSpec};

/// Name of the task on the command line.
pub const NAME: &str = "ball_balance";

// ---------------------------------------------------------------------------------------------
// Timing
// ---------------------------------------------------------------------------------------------

/// Control rate [Hz].
pub const CONTROL_HZ: f64 = 30.0;
/// Control period [s].
pub const CONTROL_DT: f32 = 1.0 / 30.0;
/// Physics steps per control step.
pub const SUBSTEPS: usize = 4;
/// Physics time step [s].
pub const PHYSICS_DT: f32 = CONTROL_DT / SUBSTEPS as f32;
/// Default episode length limit [control steps] (6 s).
pub const MAX_EPISODE_STEPS: usize = 180;

// ---------------------------------------------------------------------------------------------
// Physical scene
// ---------------------------------------------------------------------------------------------

/// Gravitational acceleration [m/s^2], along world -z.
pub const GRAVITY: f32 = 9.81;
/// Plate radius [m].
pub const PLATE_RADIUS: f32 = 0.12;
/// Half the plate thickness [m]; the top surface is this far above the plate centre.
pub const PLATE_HALF_THICKNESS: f32 = 0.004;
/// Home position of the plate centre in the world [m].
pub const PLATE_HOME: [f32; 3] = [0.45, 0.0, 0.30];
/// Coulomb friction coefficient of the plate surface (combined by averaging).
pub const PLATE_FRICTION: f32 = 0.8;
/// Ping-pong ball radius [m].
pub const BALL_RADIUS: f32 = 0.02;
/// Ping-pong ball mass [kg].
pub const BALL_MASS: f32 = 0.0027;
/// Moment of inertia of the ball in units of `m r^2` (thin spherical shell: 2/3).
pub const BALL_INERTIA_FACTOR: f32 = 2.0 / 3.0;
/// Coulomb friction coefficient of the ball (combined by averaging).
pub const BALL_FRICTION: f32 = 0.8;
/// Linear velocity damping of the ball [1/s]: air drag and rolling resistance.
pub const BALL_LINEAR_DAMPING: f32 = 0.1;
/// Angular velocity damping of the ball [1/s].
pub const BALL_ANGULAR_DAMPING: f32 = 0.1;
/// Acceleration of the rolling ball along the plate per unit of sin(tilt) [m/s^2]:
/// `g / (1 + I / (m r^2))`, 3/5 g for a thin shell.
pub const ROLLING_GAIN: f32 = GRAVITY / (1.0 + BALL_INERTIA_FACTOR);
/// Height of the resting ball's centre above the plate centre, in the plate frame [m].
pub const BALL_REST_HEIGHT: f32 = PLATE_HALF_THICKNESS + BALL_RADIUS;

// ---------------------------------------------------------------------------------------------
// Actuation and workspace
// ---------------------------------------------------------------------------------------------

/// Plate linear speed at action 1 [m/s].
pub const MAX_LINEAR_SPEED: f32 = 0.3;
/// Tilt rate (rotation-vector rate; equal to the angular velocity near flat) at action 1
/// [rad/s].
pub const MAX_TILT_RATE: f32 = 2.0;
/// Plate centre workspace: at most this far from home along world x and y [m].
pub const POSITION_LIMIT: f32 = 0.1;
/// Plate tilt workspace: each component of the tilt rotation vector within +-this [rad].
pub const TILT_LIMIT: f32 = 0.35;

// ---------------------------------------------------------------------------------------------
// Detectors
// ---------------------------------------------------------------------------------------------

/// Success tolerance: horizontal distance of the ball from the plate centre, plate frame [m].
pub const CENTER_TOLERANCE: f32 = 0.02;
/// Consecutive control steps the ball must stay within the tolerance for success.
pub const SUCCESS_STEPS: usize = 10;
/// A ball whose centre is more than this above its resting height (plate frame) has been
/// thrown off the plate [m].
pub const MAX_HOP: f32 = 0.1;

// ---------------------------------------------------------------------------------------------
// Sizes and layouts
// ---------------------------------------------------------------------------------------------

/// Stride k of the camera history (frames at t, t - k, t - 2k) [control steps].
pub const HISTORY_STRIDE: usize = 2;
/// Number of camera frames in the observation.
pub const HISTORY_FRAMES: usize = 3;
/// Length of the ring buffer that holds the camera history.
const HISTORY_LEN: usize = HISTORY_STRIDE * (HISTORY_FRAMES - 1) + 1;
/// Size of the action.
pub const ACTION_DIM: usize = 7;
/// 1 for the action dimensions the task uses (linear x, y; tilt x, y).
pub const ACTION_MASK: [f32; ACTION_DIM] = [1.0, 1.0, 0.0, 1.0, 1.0, 0.0, 0.0];
/// Size of the policy observation.
pub const POLICY_OBS_DIM: usize = 18;
/// Size of the critic observation.
pub const CRITIC_OBS_DIM: usize = 26;

/// Index ranges of the policy observation.
pub mod policy_idx {
    use std::ops::Range;
    /// Plate centre relative to home (x, y, z) [m].
    pub const PLATE_POS: Range<usize> = 0..3;
    /// Plate tilt rotation vector [rad].
    pub const PLATE_TILT: Range<usize> = 3..6;
    /// Plate linear velocity [m/s].
    pub const PLATE_LINVEL: Range<usize> = 6..9;
    /// Plate angular velocity [rad/s].
    pub const PLATE_ANGVEL: Range<usize> = 9..12;
    /// Ball (x, y) in the plate frame at t, t - k, t - 2k [m].
    pub const BALL_HISTORY: Range<usize> = 12..18;
}

/// Index ranges of the critic observation.
pub mod critic_idx {
    use std::ops::Range;
    /// Plate centre relative to home (x, y) [m]; z is removed.
    pub const PLATE_POS_XY: Range<usize> = 0..2;
    /// Plate tilt rotation vector [rad].
    pub const PLATE_TILT: Range<usize> = 2..5;
    /// Plate linear velocity [m/s].
    pub const PLATE_LINVEL: Range<usize> = 5..8;
    /// Plate angular velocity [rad/s].
    pub const PLATE_ANGVEL: Range<usize> = 8..11;
    /// Ball (x, y) in the plate frame at t, t - k, t - 2k [m].
    pub const BALL_HISTORY: Range<usize> = 11..17;
    /// Plate centre, world [m].
    pub const PLATE_CENTRE: Range<usize> = 17..20;
    /// Ball centre, world [m].
    pub const BALL_POS: Range<usize> = 20..23;
    /// Ball linear velocity, world [m/s].
    pub const BALL_VEL: Range<usize> = 23..26;
}

// ---------------------------------------------------------------------------------------------
// Configuration (initial-state randomization)
// ---------------------------------------------------------------------------------------------

/// Initial-state randomization and episode length. `Default` is the task as registered.
#[derive(Debug, Clone, PartialEq)]
pub struct BallBalanceConfig {
    /// Initial distance of the ball from the plate centre, uniform in `[lo, hi)` [m].
    pub init_ball_radius: (f32, f32),
    /// Initial ball speed, uniform in `[lo, hi)`, direction uniform in the plate plane [m/s].
    /// The ball starts rolling without slipping.
    pub init_ball_speed: (f32, f32),
    /// Initial plate tilt: each rotation-vector component uniform in `[-this, this)` [rad].
    pub init_tilt: f32,
    /// Initial plate centre offset from home: x and y each uniform in `[-this, this)` [m].
    pub init_plate_offset: f32,
    /// Episode length limit [control steps].
    pub max_episode_steps: usize,
}

impl Default for BallBalanceConfig {
    fn default() -> Self {
        Self {
            init_ball_radius: (0.03, 0.08),
            init_ball_speed: (0.05, 0.25),
            init_tilt: 0.05,
            init_plate_offset: 0.03,
            max_episode_steps: MAX_EPISODE_STEPS,
        }
    }
}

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

// ---------------------------------------------------------------------------------------------
// The task
// ---------------------------------------------------------------------------------------------

/// The simulated Ball Balancing task. All state is explicit in the fields; `reset` rebuilds the
/// rapier world, so an episode depends only on its seed and the actions. `Clone` copies the whole
/// simulation (planners and oracles roll a copy forward).
pub struct BallBalance {
    spec: TaskSpec,
    config: BallBalanceConfig,
    world: PhysicsWorld,
    plate: RigidBodyHandle,
    ball: RigidBodyHandle,
    /// Commanded plate centre (world) [m]; the kinematic body tracks it exactly.
    plate_pos: [f32; 3],
    /// Commanded tilt rotation vector (x, y) [rad].
    plate_tilt: [f32; 2],
    /// Ball (x, y) in the plate frame, newest first, one entry per control step [m].
    history: [[f32; 2]; HISTORY_LEN],
    /// Control steps since the episode started.
    steps: usize,
    /// Consecutive control steps the ball has been centred.
    centred_streak: usize,
}

impl Clone for BallBalance {
    fn clone(&self) -> Self {
        let world = clone_physics_world!(&self.world, PhysicsWorld);
        Self {
            spec: self.spec.clone(),
            config: self.config.clone(),
            world,
            plate: self.plate,
            ball: self.ball,
            plate_pos: self.plate_pos,
            plate_tilt: self.plate_tilt,
            history: self.history,
            steps: self.steps,
            centred_streak: self.centred_streak,
        }
    }
}

impl Default for BallBalance {
    fn default() -> Self {
        Self::new()
    }
}

impl BallBalance {
    /// The task with the default configuration, reset with seed 0.
    pub fn new() -> Self {
        Self::with_config(BallBalanceConfig::default())
    }

    /// The task with a custom initial-state randomization, reset with seed 0.
    pub fn with_config(config: BallBalanceConfig) -> Self {
        let spec = TaskSpec {
            name: NAME.to_string(),
            action_dim: ACTION_DIM,
            policy_obs_dim: POLICY_OBS_DIM,
            critic_obs_dim: CRITIC_OBS_DIM,
            action_mask: ACTION_MASK.to_vec(),
            action_low: vec![-1.0; ACTION_DIM],
            action_high: vec![1.0; ACTION_DIM],
            max_episode_steps: config.max_episode_steps,
            control_hz: CONTROL_HZ,
        };
        let mut task = Self {
            spec,
            config,
            world: PhysicsWorld::new(),
            plate: RigidBodyHandle::invalid(),
            ball: RigidBodyHandle::invalid(),
            plate_pos: PLATE_HOME,
            plate_tilt: [0.0; 2],
            history: [[0.0; 2]; HISTORY_LEN],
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

    /// Builds a fresh world: plate at `offset` [m] from home with the given tilt [rad], at rest;
    /// ball on its surface at plate-frame (x, y) [m] with the in-plane part of the world velocity
    /// `ball_vel` [m/s], rolling without slipping.
    fn build_world(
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
        self.history = std::array::from_fn(|i| {
            let back = i as f32 * CONTROL_DT;
            [xy[0] - v.x * back, xy[1] - v.y * back]
        });
    }

    fn ball_xy_plate(&self) -> [f32; 2] {
        let [x, y, _] = self.ball_in_plate_frame();
        [x, y]
    }

    fn observe(&self) -> Observation {
        let plate = &self.world.bodies[self.plate];
        let ball = &self.world.bodies[self.ball];
        let centre = plate.translation();
        let rel = centre - Vector::from(PLATE_HOME);
        let tilt = rotation_vector(*plate.rotation());
        let linvel = plate.linvel();
        let angvel = plate.angvel();
        // The three camera frames, encoded as the newest frame and the two frame-to-frame
        // displacements (the same information; the displacements are well-scaled inputs, where
        // raw frames differ only in their small differences).
        let [f0, f1, f2] = [
            self.history[0],
            self.history[HISTORY_STRIDE],
            self.history[2 * HISTORY_STRIDE],
        ];
        let frames = [
            f0,
            [f0[0] - f1[0], f0[1] - f1[1]],
            [f1[0] - f2[0], f1[1] - f2[1]],
        ];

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

/// NaN and infinities count as 0.
fn sanitize(x: f32) -> f32 {
    if x.is_finite() { x } else { 0.0 }
}

/// Rotation vector of `q` with the angle in [0, pi].
fn rotation_vector(q: Rotation) -> Vector {
    let q = if q.w < 0.0 { -q } else { q };
    q.to_scaled_axis()
}

/// Limits a velocity `v` so that `p + v dt` stays within `[-limit, limit]` (a position
/// already outside may only move back).
fn limit_velocity(v: f32, p: f32, limit: f32, dt: f32) -> f32 {
    v.clamp(((-limit - p) / dt).min(0.0), ((limit - p) / dt).max(0.0))
}

impl Task for BallBalance {
    fn spec(&self) -> &TaskSpec {
        &self.spec
    }

    fn scene(&self) -> Vec<Primitive> {
        let pose = |h: RigidBodyHandle| {
            let b = &self.world.bodies[h];
            let (p, q) = (b.translation(), b.rotation());
            ([p.x, p.y, p.z], [q.x, q.y, q.z, q.w])
        };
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
        assert_eq!(
            action.len(),
            ACTION_DIM,
            "ball_balance: action has {} entries, expected {ACTION_DIM}",
            action.len()
        );
        let a: [f32; ACTION_DIM] =
            std::array::from_fn(|i| sanitize(action[i]).clamp(-1.0, 1.0) * ACTION_MASK[i]);
        let home = PLATE_HOME;
        let vx = limit_velocity(
            a[0] * MAX_LINEAR_SPEED,
            self.plate_pos[0] - home[0],
            POSITION_LIMIT,
            CONTROL_DT,
        );
        let vy = limit_velocity(
            a[1] * MAX_LINEAR_SPEED,
            self.plate_pos[1] - home[1],
            POSITION_LIMIT,
            CONTROL_DT,
        );
        let wx = limit_velocity(
            a[3] * MAX_TILT_RATE,
            self.plate_tilt[0],
            TILT_LIMIT,
            CONTROL_DT,
        );
        let wy = limit_velocity(
            a[4] * MAX_TILT_RATE,
            self.plate_tilt[1],
            TILT_LIMIT,
            CONTROL_DT,
        );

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

        self.steps += 1;
        let xy = self.ball_xy_plate();
        self.history.rotate_right(1);
        self.history[0] = xy;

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
        let truncated = !terminated && self.steps >= self.config.max_episode_steps;
        Step {
            obs: self.observe(),
            reward: if success { 1.0 } else { 0.0 },
            terminated,
            truncated,
            success,
        }
    }
}

fn uniform(rng: &mut ChaCha8Rng, (lo, hi): (f32, f32)) -> f32 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}

// ---------------------------------------------------------------------------------------------
// Scripted demonstrator
// ---------------------------------------------------------------------------------------------

/// Gains of the scripted demonstrator (a cascaded PD controller).
#[derive(Debug, Clone, PartialEq)]
pub struct DemoGains {
    /// Desired ball acceleration per metre of ball offset from the centre [1/s^2].
    pub kp: f32,
    /// Desired ball acceleration per m/s of ball velocity relative to the plate [1/s].
    pub kd: f32,
    /// Tilt rate per radian of tilt error [1/s].
    pub k_tilt: f32,
    /// Plate linear velocity per metre of offset from home [1/s].
    pub k_home: f32,
    /// Largest tilt the outer loop asks for [rad].
    pub max_tilt: f32,
}

impl Default for DemoGains {
    fn default() -> Self {
        Self {
            kp: 5.0,
            kd: 3.0,
            k_tilt: 8.0,
            k_home: 1.0,
            max_tilt: 0.3,
        }
    }
}

/// Scripted controller: reads the ball's position and velocity relative to the plate from the
/// critic observation, asks for the ball acceleration `-kp x - kd v`, converts it into a tilt
/// reference (`a = ROLLING_GAIN sin(tilt)`), servoes the tilt with a proportional loop, and
/// slowly brings the plate back home with the linear dimensions.
///
/// Why delay hurts it: per axis the loop gain is `k_tilt (s^2 + kd s + kp) / s^3`. With the
/// default gains it crosses over at ~8 rad/s with ~68 deg phase margin. Five control steps of
/// observation delay plus the half-step hold (~0.18 s) cost ~84 deg there, so the delayed loop
/// is linearly unstable; three steps (~54 deg) are not. Rate and tilt saturation then make the
/// delayed outcome depend on the initial state. Measured (seeds 0..1000): 98.7 % success at
/// delay 0, 33 % at delay 5.
#[derive(Debug, Clone, Default)]
pub struct BallBalanceDemonstrator {
    /// Controller gains (`Default` is the tuned set).
    pub gains: DemoGains,
}

impl BallBalanceDemonstrator {
    /// A demonstrator with custom gains.
    pub fn with_gains(gains: DemoGains) -> Self {
        Self { gains }
    }
}

impl Demonstrator for BallBalanceDemonstrator {
    fn reset(&mut self) {}

    fn act(&mut self, obs: &Observation) -> Vec<f32> {
        let c = &obs.critic;
        assert_eq!(
            c.len(),
            CRITIC_OBS_DIM,
            "ball_balance demonstrator: critic observation has {} entries, expected {CRITIC_OBS_DIM}",
            c.len()
        );
        let v3 = |r: Range<usize>| Vector::new(c[r.start], c[r.start + 1], c[r.start + 2]);
        let g = &self.gains;
        let tilt = v3(critic_idx::PLATE_TILT);
        let rotation = Rotation::from_scaled_axis(tilt);
        let centre = v3(critic_idx::PLATE_CENTRE);
        let offset = v3(critic_idx::BALL_POS) - centre;
        let rel_vel_world = v3(critic_idx::BALL_VEL)
            - v3(critic_idx::PLATE_LINVEL)
            - v3(critic_idx::PLATE_ANGVEL).cross(offset);
        let inv = rotation.inverse();
        let pos = inv * offset;
        let vel = inv * rel_vel_world;

        let ax = -g.kp * pos.x - g.kd * vel.x;
        let ay = -g.kp * pos.y - g.kd * vel.y;
        // a_x = +G sin(tilt_y), a_y = -G sin(tilt_x).
        let s = g.max_tilt.sin();
        let tilt_y_ref = (ax / ROLLING_GAIN).clamp(-s, s).asin();
        let tilt_x_ref = (-ay / ROLLING_GAIN).clamp(-s, s).asin();
        let wx = g.k_tilt * (tilt_x_ref - tilt.x);
        let wy = g.k_tilt * (tilt_y_ref - tilt.y);
        let p = critic_idx::PLATE_POS_XY.start;
        let vx = -g.k_home * c[p];
        let vy = -g.k_home * c[p + 1];
        let mut action = vec![
            vx / MAX_LINEAR_SPEED,
            vy / MAX_LINEAR_SPEED,
            0.0,
            wx / MAX_TILT_RATE,
            wy / MAX_TILT_RATE,
            0.0,
            0.0,
        ];
        for x in &mut action {
            *x = sanitize(*x).clamp(-1.0, 1.0);
        }
        action
    }
}

// ---------------------------------------------------------------------------------------------
// Evaluation of the demonstrator under observation delay
// ---------------------------------------------------------------------------------------------

/// Outcome counts of a batch of episodes.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoStats {
    /// Episodes run.
    pub episodes: usize,
    /// Episodes that ended by the success detector.
    pub successes: usize,
    /// Episodes that ended with the ball off the plate.
    pub failures: usize,
    /// Episodes that hit the time limit.
    pub timeouts: usize,
    /// Mean episode length [control steps].
    pub mean_length: f64,
}

impl DemoStats {
    /// Fraction of successful episodes (0 for an empty batch).
    pub fn success_rate(&self) -> f64 {
        if self.episodes == 0 {
            0.0
        } else {
            self.successes as f64 / self.episodes as f64
        }
    }
}

/// Runs the default demonstrator on the default task for every seed in `seeds`, acting at step
/// t on the observation of step `t - delay` (the first observation while `t < delay`).
pub fn run_demonstrator(delay: usize, seeds: Range<u64>) -> DemoStats {
    run_demonstrator_with(
        &BallBalanceConfig::default(),
        &DemoGains::default(),
        delay,
        seeds,
    )
}

/// [`run_demonstrator`] with a custom task configuration and demonstrator gains.
pub fn run_demonstrator_with(
    config: &BallBalanceConfig,
    gains: &DemoGains,
    delay: usize,
    seeds: Range<u64>,
) -> DemoStats {
    let mut task = BallBalance::with_config(config.clone());
    let mut demo = BallBalanceDemonstrator::with_gains(gains.clone());
    let mut stats = DemoStats {
        episodes: 0,
        successes: 0,
        failures: 0,
        timeouts: 0,
        mean_length: 0.0,
    };
    let mut total_length = 0usize;
    let mut observations: Vec<Observation> = Vec::with_capacity(config.max_episode_steps + 1);
    for seed in seeds {
        observations.clear();
        observations.push(task.reset(seed));
        demo.reset();
        loop {
            let t = observations.len() - 1;
            let action = demo.act(&observations[t.saturating_sub(delay)]);
            let step = task.step(&action);
            let done = step.done();
            let (success, terminated) = (step.success, step.terminated);
            observations.push(step.obs);
            if done {
                stats.episodes += 1;
                total_length += t + 1;
                if success {
                    stats.successes += 1;
                } else if terminated {
                    stats.failures += 1;
                } else {
                    stats.timeouts += 1;
                }
                break;
            }
        }
    }
    if stats.episodes > 0 {
        stats.mean_length = total_length as f64 / stats.episodes as f64;
    }
    stats
}
