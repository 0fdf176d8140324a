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
//!
//! # Modules
//!
//! | module | holds |
//! |---|---|
//! | this one | [`NAME`], the task's constants and observation layouts, [`BallBalanceConfig`], the [`BallBalance`] type |
//! | `task` | construction and state access of [`BallBalance`], observations, the success detector, the [`Task`](crate::Task) impl |
//! | `world` | the rapier world: building plate and ball, driving the plate through the physics substeps |
//! | `demonstrator` | [`BallBalanceDemonstrator`] and its [`DemoGains`] |
//! | `evaluation` | [`run_demonstrator`] and [`DemoStats`]: the demonstrator under observation delay |

mod demonstrator;
mod evaluation;
mod task;
mod world;

pub use crate::common::{HISTORY_FRAMES, HISTORY_STRIDE};
pub use demonstrator::{BallBalanceDemonstrator, DemoGains};
pub use evaluation::{DemoStats, run_demonstrator, run_demonstrator_with};
pub use task::{BallRegion, classify_ball};

use rapier3d::prelude::{PhysicsWorld, RigidBodyHandle};

use crate::TaskSpec;
use crate::common::{FrameHistory, sanitize};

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
    history: FrameHistory<2>,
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
