//! Dynamic Picking (the paper's real-world task), simulated with rapier3d.
//!
//! The robot must pick up a block placed anywhere on a rotating plate before it moves away. The
//! plate is a kinematic turntable spinning about the world z axis at a speed and direction
//! drawn by each episode's seed; the block rests on it and is carried around kinematically (it
//! rides on a circle without slipping; a dynamic block on a rapier turntable crept outwards
//! under friction) until the gripper grasps it, when it becomes a dynamic body. Our robot is the two-finger parallel gripper of
//! object passing (`crate::gripper`: palm and fingers kinematic, the same grasp rule), pointing
//! down: the fingers stick out of the palm along `-z` and close along `y`; the palm translates
//! only (no rotation). It must descend onto the moving block, close on it and lift it.
//!
//! World frame: z up, gravity `-z`, the origin on the plate's top face at its axis, so a
//! height is a height above the plate. The *grasp point* (the end effector) is the point between
//! the fingers' centres, [`GRASP_REACH`] below the palm centre. A table (drawn and solid) lies
//! [`TABLE_DEPTH`] below the plate's top.
//!
//! # Grasping
//!
//! As in object passing (ARCHITECTURE.md, "Object passing"): the grasp is a rule on rapier's
//! geometry. When a closing finger touches the block while its centre lies between the fingers'
//! inner faces, the block is attached to the palm by a fixed joint, centred between the fingers
//! and aligned with the gripper (the block turns with the plate; the joint turns it square to
//! the fingers); the fingers stop at the block's width plus [`GRIP_CLEARANCE`] on each side.
//! Fingers that close to [`MISS_APERTURE`] without a grasp have closed on nothing (missed). A
//! holding gripper commanded wider than the block plus [`RELEASE_MARGIN`] lets it go (dropped).
//!
//! # Action (7-D, every entry in [-1, 1])
//!
//! | index | meaning | unit after scaling |
//! |---|---|---|
//! | 0, 1, 2 | gripper linear velocity x, y, z | x [`MAX_LINEAR_SPEED`] m/s |
//! | 3, 4, 5 | angular velocity x, y, z (masked, ignored) | |
//! | 6 | gripper: -1 open, 1 closed | aperture target [`MAX_APERTURE`] (1 - a) / 2 m |
//!
//! NaN or infinite entries count as 0. The fingers move towards the commanded aperture at
//! [`FINGER_SPEED`]. The palm centre is clamped to [`WORKSPACE_HALF`] around
//! [`WORKSPACE_CENTRE`] (the grasp point reaches from just below the block's centre to
//! 0.415 m).
//!
//! # Policy observation (17 values, [`POLICY_OBS_DIM`])
//!
//! The gripper's proprioception, and what the wrist camera sees over three frames t, t - k,
//! t - 2k ([`HISTORY_STRIDE`] k = 2) as object passing encodes it: the newest frame and the two
//! frame-to-frame displacements.
//!
//! | range | meaning | unit |
//! |---|---|---|
//! | `0..3` | palm centre relative to [`GRIPPER_HOME`] | m |
//! | `3..6` | gripper linear velocity (the last command) | m/s |
//! | `6` | finger aperture (gap between the fingers' inner faces) | m |
//! | `7` | 1 while the gripper holds the block, else 0 | |
//! | `8..11` | block centre relative to the grasp point at step t (world axes) | m |
//! | `11..14` | its displacement since step t - k | m |
//! | `14..17` | the displacement before that | m |
//!
//! Before the episode the camera saw the block on its circle at negative times (the plate was
//! already turning), so the first observation already shows how it moves.
//!
//! # Critic observation (31 values, [`CRITIC_OBS_DIM`])
//!
//! The policy observation followed by the paper's "Additional Critic Inputs": the block's exact
//! pose and velocity and the plate's angle and angular speed, and the success detector's count.
//!
//! | range | meaning | unit |
//! |---|---|---|
//! | `0..17` | the policy observation, as above | |
//! | `17..20` | block centre (world) | m |
//! | `20..24` | block orientation, unit quaternion x, y, z, w | |
//! | `24..27` | block linear velocity (world) | m/s |
//! | `27..29` | plate angle: cos, sin | |
//! | `29` | plate angular speed about +z | rad/s |
//! | `30` | consecutive lifted steps / [`HOLD_STEPS`] | |
//!
//! The index ranges are also available as constants in [`policy_idx`] and [`critic_idx`].
//!
//! # Randomization ([`DynamicPickingConfig`])
//!
//! Each seed draws the block's place on the plate (radius uniform in
//! [`DynamicPickingConfig::radius`], angle and yaw uniform), the plate's speed (uniform in
//! [`DynamicPickingConfig::plate_speed`]) and direction (either, with equal probability), and
//! the palm's start ([`GRIPPER_HOME`] + uniform in +- [`DynamicPickingConfig::init_gripper_offset`]
//! on each axis). The block moves at 0.09-0.42 m/s.
//!
//! # Episode end
//!
//! * success (reward 1, terminated): the paper's proprioceptive detector, the grasp point more
//!   than [`LIFT_HEIGHT`] above the plate with the gripper closed past mid-aperture
//!   ([`MAX_APERTURE`] / 2), for [`HOLD_STEPS`] consecutive control steps, with the block in
//!   the grip (on the robot a gripper closed past mid-aperture with nothing in it closes
//!   fully and the miss detector fires; here a half-closed empty gripper would not);
//! * failure (reward 0, terminated): the fingers closed on nothing (missed), or the gripper
//!   let the block go after a grasp (dropped: the block falls, onto the plate or off it; the
//!   carried block cannot leave the plate otherwise);
//! * timeout (truncated) after `max_episode_steps` control steps (default
//!   [`MAX_EPISODE_STEPS`]).
//!
//! # Delay
//!
//! The block moves on a circle at up to 0.42 m/s: an observation 3 control steps (100 ms) old
//! puts it up to 4.2 cm from where it is, about the slack the fingers leave around it. The
//! scripted [`DynamicPickingDemonstrator`] hovers over the block (its velocity fed forward plus
//! P on the position error), descends onto it, closes once it is centred and lifts; acting on
//! stale observations it closes where the block was (see [`run_demonstrator`]). Measured on
//! seeds 0..100 (`rtexpo rollout --task dynamic_picking --policy demo --obs-delay d
//! --episodes 100`): 100/100 successes at delay 0 (mean length 37 steps) and 38/100 at delay 3 (the
//! other 62 time out: the tracking loop, closing the loop on a stale position, seldom settles
//! within [`PickGains::close_distance`] of the block; no misses).
//!
//! # Modules
//!
//! | module | holds |
//! |---|---|
//! | this one | [`NAME`], the task's constants and observation layouts, [`DynamicPickingConfig`], the [`DynamicPicking`] type |
//! | `task` | construction and state access of [`DynamicPicking`], observations, the detectors ([`Grip`]), the [`Task`](crate::Task) impl |
//! | `world` | the rapier world: table, turntable, block and gripper; driving the kinematic bodies and the grasp rule through the physics substeps |
//! | `demonstrator` | [`DynamicPickingDemonstrator`] and its [`PickGains`] |
//! | `evaluation` | [`run_demonstrator`] and [`DemoStats`]: the demonstrator under observation delay |

mod demonstrator;
mod evaluation;
mod task;
mod world;

pub use crate::common::{HISTORY_FRAMES, HISTORY_STRIDE};
pub use crate::gripper::{POLICY_OBS_DIM, policy_idx};
pub use demonstrator::{DynamicPickingDemonstrator, PickGains};
pub use evaluation::{DemoStats, run_demonstrator, run_demonstrator_with};
pub use task::Grip;

use rapier3d::prelude::{ColliderHandle, ImpulseJointHandle, PhysicsWorld, RigidBodyHandle};

use crate::TaskSpec;
use crate::common::FrameHistory;
use crate::gripper::GripperBodies;

/// Name of the task on the command line.
pub const NAME: &str = "dynamic_picking";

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
/// Radius of the rotating plate [m]; its top face is at z = 0.
pub const PLATE_RADIUS: f32 = 0.16;
/// Half thickness of the plate [m].
pub const PLATE_HALF_THICKNESS: f32 = 0.01;
/// Friction coefficient of the plate and of the block (what carries the block around).
pub const FRICTION: f32 = 1.0;
/// The table's top is this far below the plate's top [m].
pub const TABLE_DEPTH: f32 = 0.05;
/// Half extents of the block (x, y, z) [m]: a 3 x 3 x 4 cm block.
pub const OBJECT_HALF_EXTENTS: [f32; 3] = [0.015, 0.015, 0.02];
/// Block mass [kg].
pub const OBJECT_MASS: f32 = 0.05;
/// Half extents of the palm (x, y, z) [m].
pub const PALM_HALF_EXTENTS: [f32; 3] = [0.02, 0.06, 0.015];
/// Half extents of a finger (x: width, y: thickness, z: length along the reach) [m].
pub const FINGER_HALF_EXTENTS: [f32; 3] = [0.012, 0.006, 0.02];
/// Distance from the palm centre down to the grasp point (the fingers' centres) [m].
pub const GRASP_REACH: f32 = PALM_HALF_EXTENTS[2] + FINGER_HALF_EXTENTS[2];
/// Home of the palm centre (world x, y, z) [m]: the grasp point 0.185 m above the plate's axis.
pub const GRIPPER_HOME: [f32; 3] = [0.0, 0.0, 0.22];

// ---------------------------------------------------------------------------------------------
// Actuation and workspace
// ---------------------------------------------------------------------------------------------

/// Gripper linear speed at action 1 [m/s].
pub const MAX_LINEAR_SPEED: f32 = 1.0;
/// Widest finger aperture (gap between the inner faces) [m].
pub const MAX_APERTURE: f32 = 0.07;
/// Rate at which the aperture follows its command [m/s] (open to the block's width: 4 steps).
pub const FINGER_SPEED: f32 = 0.3;
/// Gap left between each finger and the block while holding it [m].
pub const GRIP_CLEARANCE: f32 = 0.0005;
/// A command wider than the block by more than this opens a holding gripper [m].
pub const RELEASE_MARGIN: f32 = 0.01;
/// Fingers closed to this without a grasp have closed on nothing [m].
pub const MISS_APERTURE: f32 = 2.0 * OBJECT_HALF_EXTENTS[1] - 0.01;
/// Centre of the palm's workspace (world x, y, z) [m].
pub const WORKSPACE_CENTRE: [f32; 3] = [0.0, 0.0, 0.25];
/// The palm centre stays within this of [`WORKSPACE_CENTRE`] along each axis [m].
pub const WORKSPACE_HALF: [f32; 3] = [0.22, 0.22, 0.2];

// ---------------------------------------------------------------------------------------------
// The detectors
// ---------------------------------------------------------------------------------------------

/// Success needs the grasp point higher than this above the plate [m] (the paper's 0.30).
pub const LIFT_HEIGHT: f32 = 0.30;
/// Consecutive control steps lifted and closed for success.
pub const HOLD_STEPS: usize = 5;

// ---------------------------------------------------------------------------------------------
// Sizes and layouts
// ---------------------------------------------------------------------------------------------

/// Size of the action.
pub const ACTION_DIM: usize = 7;
/// 1 for the action dimensions the task uses (linear x, y, z; gripper); the rotations are
/// masked.
pub const ACTION_MASK: [f32; ACTION_DIM] = [1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0];
/// Size of the critic observation.
pub const CRITIC_OBS_DIM: usize = 31;

/// Index ranges of the critic observation.
pub mod critic_idx {
    use std::ops::Range;
    /// The policy observation.
    pub const POLICY: Range<usize> = 0..17;
    /// Block centre, world [m].
    pub const OBJECT_POS: Range<usize> = 17..20;
    /// Block orientation, quaternion x, y, z, w.
    pub const OBJECT_ROT: Range<usize> = 20..24;
    /// Block linear velocity, world [m/s].
    pub const OBJECT_VEL: Range<usize> = 24..27;
    /// Plate angle as cos, sin.
    pub const PLATE_ANGLE: Range<usize> = 27..29;
    /// Plate angular speed about +z [rad/s].
    pub const PLATE_SPEED: usize = 29;
    /// Consecutive lifted steps / `HOLD_STEPS`.
    pub const HELD: usize = 30;
}

// ---------------------------------------------------------------------------------------------
// Configuration (randomization)
// ---------------------------------------------------------------------------------------------

/// Randomization and episode length. `Default` is the task as registered.
#[derive(Debug, Clone, PartialEq)]
pub struct DynamicPickingConfig {
    /// Distance of the block's centre from the plate's axis, uniform in `[lo, hi)` [m].
    pub radius: (f32, f32),
    /// The plate's angular speed, uniform in `[lo, hi)` [rad/s]; the direction is a coin flip.
    pub plate_speed: (f32, f32),
    /// Initial palm offset from home: x, y and z each uniform in `[-this, this)` [m].
    pub init_gripper_offset: f32,
    /// Episode length limit [control steps].
    pub max_episode_steps: usize,
}

impl Default for DynamicPickingConfig {
    fn default() -> Self {
        Self {
            radius: (0.05, 0.13),
            plate_speed: (1.8, 3.2),
            init_gripper_offset: 0.05,
            max_episode_steps: MAX_EPISODE_STEPS,
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The task
// ---------------------------------------------------------------------------------------------

/// The simulated Dynamic Picking task. All state is explicit in the fields; `reset` rebuilds the
/// rapier world, so an episode depends only on its seed and the actions. `Clone` copies the
/// whole simulation.
pub struct DynamicPicking {
    spec: TaskSpec,
    config: DynamicPickingConfig,
    world: PhysicsWorld,
    /// Palm and fingers.
    gripper: GripperBodies,
    plate: RigidBodyHandle,
    table: RigidBodyHandle,
    object: RigidBodyHandle,
    object_collider: ColliderHandle,
    /// Our palm's joint to the block while the gripper holds it.
    grasp_joint: Option<ImpulseJointHandle>,
    /// The plate's angular speed this episode [rad/s].
    plate_speed: f32,
    /// The block's centre [m] and yaw [rad] on the plate at time 0.
    object_start: ([f32; 3], f32),
    /// Physics steps since the episode started (the plate's clock).
    physics_steps: usize,
    /// Commanded palm centre [m]; the kinematic body tracks it exactly.
    palm_pos: [f32; 3],
    /// The last commanded palm velocity [m/s].
    palm_vel: [f32; 3],
    /// Finger aperture [m].
    aperture: f32,
    /// The gripper let the block go this episode.
    dropped: bool,
    /// Consecutive control steps lifted and closed on the block.
    held_steps: usize,
    /// Camera frames, newest first, one per control step: block relative to the grasp point [m].
    history: FrameHistory<3>,
    /// Control steps since the episode started.
    steps: usize,
}

impl Clone for DynamicPicking {
    fn clone(&self) -> Self {
        let world = clone_physics_world!(&self.world, PhysicsWorld);
        Self {
            spec: self.spec.clone(),
            config: self.config.clone(),
            world,
            gripper: self.gripper,
            plate: self.plate,
            table: self.table,
            object: self.object,
            object_collider: self.object_collider,
            grasp_joint: self.grasp_joint,
            plate_speed: self.plate_speed,
            object_start: self.object_start,
            physics_steps: self.physics_steps,
            palm_pos: self.palm_pos,
            palm_vel: self.palm_vel,
            aperture: self.aperture,
            dropped: self.dropped,
            held_steps: self.held_steps,
            history: self.history,
            steps: self.steps,
        }
    }
}

impl Default for DynamicPicking {
    fn default() -> Self {
        Self::new()
    }
}
