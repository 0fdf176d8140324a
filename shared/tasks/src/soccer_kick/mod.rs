//! Soccer Kicking (the paper's real-world task), simulated with rapier3d.
//!
//! A flat paddle (the "foot") is carried by a Cartesian-velocity-controlled end effector: a
//! kinematic velocity-based rigid body that moves in the table plane and turns about the
//! vertical. A ball lies on a table in front of it; at the far end of the table is a small goal
//! whose line a keeper (the paper's moving defender, a kinematic box) sweeps back and forth. The
//! robot must kick the ball into the goal past the keeper: choose where to kick (which side of
//! the goal, set by the paddle's pose behind the ball) and when (the ball must reach the goal
//! line while the keeper is away from that side).
//!
//! World frame: z up, gravity `-z`, the table top at z = 0. The robot is at the `-x` end, the
//! goal line is the line x = [`GOAL_X`], its mouth `|y| <` [`GOAL_HALF_WIDTH`]. The paddle's
//! face normal is its body x axis: at yaw 0 it faces `+x`, towards the goal.
//!
//! # Action (7-D, every entry in [-1, 1])
//!
//! | index | meaning | unit after scaling |
//! |---|---|---|
//! | 0, 1 | paddle linear velocity x, y | x [`MAX_LINEAR_SPEED`] m/s |
//! | 2 | linear velocity z (masked, ignored) | |
//! | 3, 4 | angular velocity x, y (masked, ignored) | |
//! | 5 | angular velocity z (yaw rate) | x [`MAX_YAW_RATE`] rad/s |
//! | 6 | gripper (masked, ignored) | |
//!
//! NaN or infinite entries count as 0. The paddle centre is clamped to [`WORKSPACE_HALF`] around
//! [`WORKSPACE_CENTRE`] in x/y and its yaw to [`YAW_LIMIT`]: the part of a commanded velocity
//! that would leave the limits within the control step is removed (the paddle stops there).
//!
//! # Policy observation (15 values, [`POLICY_OBS_DIM`])
//!
//! The paddle's proprioception, and what a camera sees over three frames t, t - k, t - 2k
//! ([`HISTORY_STRIDE`] k = 2) as in ball balancing, encoded as the newest frame and the two
//! frame-to-frame displacements:
//!
//! | range | meaning | unit |
//! |---|---|---|
//! | `0..2` | paddle centre (x, y) relative to [`PADDLE_HOME`] | m |
//! | `2` | paddle yaw | rad |
//! | `3..5` | paddle linear velocity (x, y) | m/s |
//! | `5` | paddle yaw rate | rad/s |
//! | `6..8` | ball centre (x, y) at step t (world) | m |
//! | `8..10` | its displacement since step t - k: p_t - p_{t-k} | m |
//! | `10..12` | the displacement before that: p_{t-k} - p_{t-2k} | m |
//! | `12` | keeper centre y at step t | m |
//! | `13` | its displacement since step t - k | m |
//! | `14` | the displacement before that | m |
//!
//! At the start of an episode the history frames are where ball and keeper were before it (the
//! camera was watching): the keeper on its motion, the ball extrapolated backwards along its
//! initial velocity (it lies still after `reset`).
//!
//! # Critic observation (23 values, [`CRITIC_OBS_DIM`])
//!
//! The policy observation followed by the privileged state of the paper's "Additional Critic
//! Inputs" (the keeper's position and velocity) and the ball's full state:
//!
//! | range | meaning | unit |
//! |---|---|---|
//! | `0..15` | the policy observation, as above | |
//! | `15` | keeper centre y | m |
//! | `16` | keeper velocity y | m/s |
//! | `17..20` | ball centre (world x, y, z) | m |
//! | `20..23` | ball linear velocity (world x, y, z) | m/s |
//!
//! The index ranges are also available as constants in [`policy_idx`] and [`critic_idx`].
//!
//! # The keeper
//!
//! The keeper's centre moves along the line x = [`KEEPER_X`] within `|y| <=` [`KEEPER_RANGE`]
//! (its ends touch the posts), as a function of time only ([`KeeperMotion`]): each episode's seed
//! draws its pattern ([`KeeperPattern`]: a constant-speed sweep, a sweep that pauses at each
//! end, or a sinusoid), its mean speed ([`SoccerKickConfig::keeper_speed`]), its phase and, for
//! the pausing sweep, the pause. It blocks the ball physically.
//!
//! # Episode end
//!
//! * success (reward 1, terminated): the whole ball is past the goal line (centre beyond
//!   [`GOAL_X`] + [`BALL_RADIUS`]) within the posts (`|y| <` [`GOAL_HALF_WIDTH`]);
//! * failure (reward 0, terminated): the ball touched the keeper (blocked); or it crossed the
//!   goal line outside the posts (wide); or it left the table (centre outside the table's
//!   extent or below its top); or, once kicked (faster than [`KICKED_SPEED`]), it slowed below
//!   [`STOPPED_SPEED`] before reaching the goal;
//! * timeout (truncated) after `max_episode_steps` control steps (default
//!   [`MAX_EPISODE_STEPS`]).
//!
//! # Delay
//!
//! The task is tuned so that observation delay matters: the scripted [`SoccerKickDemonstrator`]
//! times its kick so the ball meets the keeper's line when the keeper is at the far end of its
//! sweep. Acting on observations 5 control steps (167 ms) old it kicks that much late, and a
//! keeper faster than about 0.4 m/s is back in the way when the ball arrives (see
//! [`run_demonstrator`]): on seeds 0..100, 100 successes at delay 0 and 29 at delay 5 (seeds
//! 0..1000: 100 % at delay 0, 55.5 % at delay 3, 28.2 % at delay 5; at delay 5 the pausing
//! sweep, which stands at the far end long enough, still scores 75 %, the sweep 8 % and the
//! sinusoid 6 %). Every delayed failure is a blocked ball. The same demonstrator predicting the
//! keeper 5 steps further ahead ([`KickGains::lead_steps`], what a delay-aware policy has to
//! learn) succeeds in 94 % at delay 5 (seeds 0..1000), so the delayed task remains solvable.
//!
//! # Modules
//!
//! | module | holds |
//! |---|---|
//! | this one | [`NAME`], the task's constants and observation layouts, [`SoccerKickConfig`], the [`SoccerKick`] type |
//! | `keeper` | [`KeeperMotion`] and [`KeeperPattern`]: the keeper's position and velocity as functions of time |
//! | `task` | construction and state access of [`SoccerKick`], observations, the detectors ([`classify_ball`]), the [`Task`](crate::Task) impl |
//! | `world` | the rapier world: building table, goal, keeper, paddle and ball, driving paddle and keeper through the physics substeps |
//! | `demonstrator` | [`SoccerKickDemonstrator`] and its [`KickGains`] |
//! | `evaluation` | [`run_demonstrator`] and [`DemoStats`]: the demonstrator under observation delay |

mod demonstrator;
mod evaluation;
mod keeper;
mod task;
mod world;

pub use crate::common::{HISTORY_FRAMES, HISTORY_STRIDE};
pub use demonstrator::{KickGains, SoccerKickDemonstrator};
pub use evaluation::{DemoStats, run_demonstrator, run_demonstrator_with};
pub use keeper::{KeeperMotion, KeeperPattern};
pub use task::{BallRegion, classify_ball};

use rapier3d::prelude::{ColliderHandle, PhysicsWorld, RigidBodyHandle};

use crate::TaskSpec;
use crate::common::FrameHistory;

/// Name of the task on the command line.
pub const NAME: &str = "soccer_kick";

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
/// Default episode length limit [control steps] (5 s).
pub const MAX_EPISODE_STEPS: usize = 150;

// ---------------------------------------------------------------------------------------------
// Physical scene
// ---------------------------------------------------------------------------------------------

/// Gravitational acceleration [m/s^2], along world -z.
pub const GRAVITY: f32 = 9.81;
/// Table extent along x (lo, hi) [m]; its top is at z = 0.
pub const TABLE_X: (f32, f32) = (-0.15, 0.75);
/// Half the table's width (y) [m].
pub const TABLE_HALF_WIDTH: f32 = 0.3;
/// Half the table slab's thickness [m].
pub const TABLE_HALF_THICKNESS: f32 = 0.02;
/// Coulomb friction coefficient of the table (combined by averaging).
pub const TABLE_FRICTION: f32 = 0.5;
/// x of the goal line [m].
pub const GOAL_X: f32 = 0.6;
/// Half the goal mouth between the posts' inner edges [m].
pub const GOAL_HALF_WIDTH: f32 = 0.12;
/// Radius of a goal post [m]; the posts stand just outside the mouth on the goal line.
pub const POST_RADIUS: f32 = 0.01;
/// Height of a goal post [m].
pub const POST_HEIGHT: f32 = 0.1;
/// x of the keeper's centre [m] (just in front of the goal line).
pub const KEEPER_X: f32 = 0.56;
/// Half extents of the keeper box (x, y, z) [m]; it stands on the table.
pub const KEEPER_HALF_EXTENTS: [f32; 3] = [0.015, 0.04, 0.04];
/// The keeper's centre stays within `|y| <=` this [m]: at either end it touches a post.
pub const KEEPER_RANGE: f32 = GOAL_HALF_WIDTH - KEEPER_HALF_EXTENTS[1];
/// Ball radius [m].
pub const BALL_RADIUS: f32 = 0.025;
/// Ball mass [kg].
pub const BALL_MASS: f32 = 0.03;
/// Moment of inertia of the ball in units of `m r^2` (solid sphere: 2/5).
pub const BALL_INERTIA_FACTOR: f32 = 0.4;
/// Coulomb friction coefficient of the ball (combined by averaging).
pub const BALL_FRICTION: f32 = 0.5;
/// Restitution of ball, paddle, keeper and posts (combined by averaging).
pub const RESTITUTION: f32 = 0.5;
/// Linear velocity damping of the ball [1/s]: air drag and rolling resistance.
pub const BALL_LINEAR_DAMPING: f32 = 0.2;
/// Angular velocity damping of the ball [1/s].
pub const BALL_ANGULAR_DAMPING: f32 = 0.2;
/// Half extents of the paddle box (x: depth along its face normal, y: width, z: height) [m].
pub const PADDLE_HALF_EXTENTS: [f32; 3] = [0.01, 0.045, 0.025];
/// Height of the paddle's centre above the table [m] (its bottom clears the table by 5 mm).
pub const PADDLE_HEIGHT: f32 = 0.03;
/// Home of the paddle centre (x, y) [m].
pub const PADDLE_HOME: [f32; 2] = [0.0, 0.0];

// ---------------------------------------------------------------------------------------------
// Actuation and workspace
// ---------------------------------------------------------------------------------------------

/// Paddle linear speed at action 1 [m/s].
pub const MAX_LINEAR_SPEED: f32 = 1.0;
/// Paddle yaw rate at action 1 [rad/s].
pub const MAX_YAW_RATE: f32 = 4.0;
/// Centre of the paddle's workspace (x, y) [m].
pub const WORKSPACE_CENTRE: [f32; 2] = [0.15, 0.0];
/// The paddle centre stays within this of [`WORKSPACE_CENTRE`] along x and y [m].
pub const WORKSPACE_HALF: [f32; 2] = [0.25, 0.25];
/// The paddle's yaw stays within +-this [rad].
pub const YAW_LIMIT: f32 = 0.9;

// ---------------------------------------------------------------------------------------------
// Detectors
// ---------------------------------------------------------------------------------------------

/// A ball faster than this has been kicked [m/s].
pub const KICKED_SPEED: f32 = 0.3;
/// A kicked ball slower than this has stopped short of the goal [m/s].
pub const STOPPED_SPEED: f32 = 0.05;

// ---------------------------------------------------------------------------------------------
// Sizes and layouts
// ---------------------------------------------------------------------------------------------

/// Size of the action.
pub const ACTION_DIM: usize = 7;
/// 1 for the action dimensions the task uses (linear x, y; yaw rate).
pub const ACTION_MASK: [f32; ACTION_DIM] = [1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
/// Size of the policy observation.
pub const POLICY_OBS_DIM: usize = 15;
/// Size of the critic observation.
pub const CRITIC_OBS_DIM: usize = 23;

/// Index ranges of the policy observation.
pub mod policy_idx {
    use std::ops::Range;
    /// Paddle centre (x, y) relative to home [m].
    pub const PADDLE_POS: Range<usize> = 0..2;
    /// Paddle yaw [rad].
    pub const PADDLE_YAW: usize = 2;
    /// Paddle linear velocity (x, y) [m/s].
    pub const PADDLE_LINVEL: Range<usize> = 3..5;
    /// Paddle yaw rate [rad/s].
    pub const PADDLE_YAW_RATE: usize = 5;
    /// Ball (x, y) at t, then its displacements over t - k..t and t - 2k..t - k [m].
    pub const BALL_HISTORY: Range<usize> = 6..12;
    /// Keeper y at t, then its displacements over t - k..t and t - 2k..t - k [m].
    pub const KEEPER_HISTORY: Range<usize> = 12..15;
}

/// Index ranges of the critic observation.
pub mod critic_idx {
    use std::ops::Range;
    /// The policy observation.
    pub const POLICY: Range<usize> = 0..15;
    /// Keeper centre y [m].
    pub const KEEPER_Y: usize = 15;
    /// Keeper velocity y [m/s].
    pub const KEEPER_VY: usize = 16;
    /// Ball centre, world [m].
    pub const BALL_POS: Range<usize> = 17..20;
    /// Ball linear velocity, world [m/s].
    pub const BALL_VEL: Range<usize> = 20..23;
}

// ---------------------------------------------------------------------------------------------
// Configuration (initial-state randomization)
// ---------------------------------------------------------------------------------------------

/// Initial-state randomization and episode length. `Default` is the task as registered.
#[derive(Debug, Clone, PartialEq)]
pub struct SoccerKickConfig {
    /// Initial ball centre x, uniform in `[lo, hi)` [m]; the ball starts at rest.
    pub init_ball_x: (f32, f32),
    /// Initial ball centre y, uniform in `[lo, hi)` [m].
    pub init_ball_y: (f32, f32),
    /// Initial paddle offset from home: x and y each uniform in `[-this, this)` [m] (yaw 0).
    pub init_paddle_offset: f32,
    /// The keeper's mean speed, uniform in `[lo, hi)` [m/s].
    pub keeper_speed: (f32, f32),
    /// The pausing sweep's pause at each end, uniform in `[lo, hi)` [s].
    pub keeper_pause: (f32, f32),
    /// Episode length limit [control steps].
    pub max_episode_steps: usize,
}

impl Default for SoccerKickConfig {
    fn default() -> Self {
        Self {
            init_ball_x: (0.15, 0.25),
            init_ball_y: (-0.1, 0.1),
            init_paddle_offset: 0.05,
            keeper_speed: (0.35, 1.0),
            keeper_pause: (0.1, 0.4),
            max_episode_steps: MAX_EPISODE_STEPS,
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The task
// ---------------------------------------------------------------------------------------------

/// The simulated Soccer Kicking task. All state is explicit in the fields; `reset` rebuilds the
/// rapier world, so an episode depends only on its seed and the actions. `Clone` copies the whole
/// simulation.
pub struct SoccerKick {
    spec: TaskSpec,
    config: SoccerKickConfig,
    world: PhysicsWorld,
    paddle: RigidBodyHandle,
    ball: RigidBodyHandle,
    keeper: RigidBodyHandle,
    ball_collider: ColliderHandle,
    keeper_collider: ColliderHandle,
    /// How the keeper moves this episode.
    keeper_motion: KeeperMotion,
    /// Commanded paddle centre (x, y) [m]; the kinematic body tracks it exactly.
    paddle_pos: [f32; 2],
    /// Commanded paddle yaw [rad].
    paddle_yaw: f32,
    /// Camera frames, newest first, one entry per control step: ball (x, y) and keeper y [m].
    history: FrameHistory<3>,
    /// Physics steps since the episode started (the keeper's clock).
    physics_steps: usize,
    /// Control steps since the episode started.
    steps: usize,
    /// The ball has been faster than [`KICKED_SPEED`].
    kicked: bool,
    /// The ball has touched the keeper.
    blocked: bool,
}

impl Clone for SoccerKick {
    fn clone(&self) -> Self {
        let world = clone_physics_world!(&self.world, PhysicsWorld);
        Self {
            spec: self.spec.clone(),
            config: self.config.clone(),
            world,
            paddle: self.paddle,
            ball: self.ball,
            keeper: self.keeper,
            ball_collider: self.ball_collider,
            keeper_collider: self.keeper_collider,
            keeper_motion: self.keeper_motion,
            paddle_pos: self.paddle_pos,
            paddle_yaw: self.paddle_yaw,
            history: self.history,
            physics_steps: self.physics_steps,
            steps: self.steps,
            kicked: self.kicked,
            blocked: self.blocked,
        }
    }
}

impl Default for SoccerKick {
    fn default() -> Self {
        Self::new()
    }
}
