//! Object Passing (the paper's real-world task), simulated with rapier3d.
//!
//! The robot must receive an object from another arm, the *holder*, which moves it around at
//! random. Our robot is a Cartesian-velocity-controlled end effector carrying a parallel
//! gripper: a palm and two fingers, all kinematic bodies, that translates (no rotation) while
//! the gripper action opens and closes the fingers at a bounded rate. The holder is a kinematic
//! "hand" holding a small dynamic block by a fixed joint under it; it moves the block along a
//! random path (random waypoints, speed and pauses drawn by each episode's seed) until our
//! gripper has grasped the block, then lets go and stands still.
//!
//! World frame: z up, gravity `-z`. The robot is at the `-x` side and reaches towards `+x`: the
//! fingers stick out of the palm along `+x` and close along `y`. The *grasp point* is the
//! point between the fingers' centres, [`GRASP_REACH`] in front of the palm centre.
//!
//! # Grasping
//!
//! The grasp is a rule on rapier's geometry, not friction (squeezing a jointed block between
//! kinematic fingers made rapier eject it). The palm and fingers' contacts with the block are
//! detected but exert no force (they have no solver groups). When a closing finger touches the
//! block (closer than 1 mm where both are after the physics step) while the block's centre lies
//! between the fingers' inner faces and the fingers are commanded no wider than the block plus
//! [`RELEASE_MARGIN`] (an open command a little short of fully open, e.g. by execution noise,
//! moves the fingers inwards but grasps nothing: it would let go at once, and did, failing 22 %
//! of the noisy demonstrations), the block is attached to the palm by a fixed joint,
//! centred between the fingers (as the first finger's push would centre it) and aligned with
//! the gripper; the fingers stop at the block's width plus [`GRIP_CLEARANCE`] on each side, and
//! the holder releases the block (its joint is removed) and stands still. Fingers that close to
//! [`MISS_APERTURE`] without a grasp have closed on nothing (beside, above, below or in front
//! of the block). A gripper that opens (commands an aperture wider than the block plus
//! [`RELEASE_MARGIN`]) while holding the block lets it go: nobody holds it and it falls.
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
//! [`FINGER_SPEED`] (the aperture's rate). The palm centre is clamped to [`WORKSPACE_HALF`]
//! around [`WORKSPACE_CENTRE`]: the part of a commanded velocity that would leave the workspace
//! within the control step is removed (the gripper stops there).
//!
//! # Policy observation (17 values, [`POLICY_OBS_DIM`])
//!
//! The gripper's proprioception, and what a wrist camera sees over three frames t, t - k,
//! t - 2k ([`HISTORY_STRIDE`] k = 2) as in ball balancing and soccer kicking, encoded as the
//! newest frame and the two frame-to-frame displacements:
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
//! Before the episode the camera saw the block where the holder's path puts it at negative
//! times (the path starts at rest, so the first displacements are zero).
//!
//! # Critic observation (30 values, [`CRITIC_OBS_DIM`])
//!
//! The policy observation followed by the privileged state of the paper's "Additional Critic
//! Inputs": the block's and the holder's exact position and velocity, and the success
//! detector's count.
//!
//! | range | meaning | unit |
//! |---|---|---|
//! | `0..17` | the policy observation, as above | |
//! | `17..20` | block centre (world) | m |
//! | `20..23` | block linear velocity (world) | m/s |
//! | `23..26` | holder's hand centre (world) | m |
//! | `26..29` | holder's hand velocity (world) | m/s |
//! | `29` | consecutive held steps / [`HOLD_STEPS`] | |
//!
//! The index ranges are also available as constants in [`policy_idx`] and [`critic_idx`].
//!
//! # The holder's motion
//!
//! [`HolderMotion`]: a path through [`HolderConfig::waypoints`]-many random points of the box
//! [`HOLDER_REGION_CENTRE`] +- [`HOLDER_REGION_HALF`] (block centre), each leg a minimum-jerk
//! move (at rest at both ends, peak speed 1.875 x its mean) whose mean speed is the episode's
//! speed ([`HolderConfig::speed`], 0.1-0.2 m/s) times a per-leg factor
//! ([`HolderConfig::leg_speed_factor`]), each waypoint followed with probability
//! [`HolderConfig::pause_probability`] (1) by a pause ([`HolderConfig::pause`], 0.6-0.9 s: a
//! hand offering the block; see "Why the holder pauses" below). A function of time only; after its last waypoint the holder
//! stays there.
//!
//! # Episode end
//!
//! * success (reward 1, terminated): the gripper holds the block, closed on it, with the
//!   block's centre within [`DETECT_DISTANCE`] of the grasp point (the wrist camera's
//!   detection) for [`HOLD_STEPS`] consecutive control steps (the paper's detector);
//! * failure (reward 0, terminated): the fingers closed on nothing (aperture at or below
//!   [`MISS_APERTURE`] without a grasp: missed); or the gripper let the block go (dropped);
//! * timeout (truncated) after `max_episode_steps` control steps (default
//!   [`MAX_EPISODE_STEPS`]).
//!
//! # Delay
//!
//! The holder changes direction at every waypoint, so the block's position 5 control steps
//! (167 ms) from now is not where an observation 5 steps old says it is going. The scripted
//! [`ObjectPassingDemonstrator`] tracks the block (velocity feed-forward plus P on the position
//! error, 2/s) and closes once the block is centred between its fingers and standing still at
//! a waypoint; acting on stale observations its tracking loop lags and it closes where the
//! block was (see [`run_demonstrator`]): seeds 0..1000, 100 % success at delay 0, 99.0 % at
//! delay 3, 89.1 % at delay 5 (7 misses, 102 timeouts), 39.0 % at delay 8 and 12.6 % at 12.
//! A chunk policy at d = 5 with C = 8 acts on observations 5 to 12 steps old, the edit policy
//! on one 0 to 7 steps old. The same demonstrator rolling its stale observation forward by
//! [`PassGains::lead_steps`] = d steps (its own last commands for the gripper, the block's
//! velocity for the block: what a delay-aware policy has to learn) succeeds in 42/50 at delay 8
//! (25/50 without, seeds 0..50).
//!
//! The demonstrator's gain, the pause and the speed were chosen together. At 0.15-0.3 m/s
//! (seeds 0..200, successes at delays 0 / 5 / 8 / 12): gain 6/s with pauses of 0.4-0.6 s gave
//! 100 / 21 / 0 / 0 % (the loop overshoots at d = 5, and BC of it at d = 5 succeeded in 0-4 %);
//! gain 2/s with 0.4-0.6 s, 100 / 52 / 11 / 0 %; with 0.6-0.9 s, 100 / 79 / 18 / 4.5 %; with
//! 0.8-1.2 s, 100 / 91.5 / 33 / 4.5 %. With 2/s and 0.6-0.9 s, BC of it at 0.15-0.3 m/s reached
//! 45 % at d = 0 with C = 8 but 94 % with C = 1 and 74 % with C = 4 (50 episodes each): the
//! open-loop chunk, not the imitation, failed; the block's error over a chunk grows with its
//! speed, so the holder now moves at 0.1-0.2 m/s (the speed variants go faster).
//!
//! # Why the holder pauses at every waypoint (BC with chunks of C = 8)
//!
//! A chunk policy runs C = 8 actions (267 ms) open loop. Measured with the pretrained base policy
//! (100 episodes each): with the earlier holder (0.2-0.45 m/s, pauses of 0.05-0.25 s at 30 % of
//! the waypoints; the demonstrator closed below 0.2 m/s) BC reached 5 % at C = 8 but 77 % when
//! replanning every step (C = 1) and 16 % at C = 4: it lagged the moving block by 4-10 cm and
//! closed on nothing (63 of 100 episodes missed). With a holder that pauses 0.4-0.6 s at every
//! waypoint (now 0.6-0.9 s, see "Delay") and a demonstrator that closes only on a block
//! standing still (below 0.05 m/s), BC
//! (`deploy/config/object_passing.toml`: 2000 demonstrations, 10k steps, no observation noise)
//! reaches 30 % at the earlier speeds and 55 % at 0.15-0.3 m/s; after 2500 steps on 500
//! demonstrations, 10 %.
//!
//! # Modules
//!
//! | module | holds |
//! |---|---|
//! | this one | [`NAME`], the task's constants and observation layouts, [`HolderConfig`], [`ObjectPassingConfig`], the [`ObjectPassing`] type |
//! | `holder` | [`HolderMotion`]: the holder's random path, its position and velocity as functions of time |
//! | `task` | construction and state access of [`ObjectPassing`], observations, the detectors, the [`Task`](crate::Task) impl |
//! | `world` | the rapier world: building holder, block, palm and fingers; the grasp rule; driving the kinematic bodies through the physics substeps |
//! | `demonstrator` | [`ObjectPassingDemonstrator`] and its [`PassGains`] |
//! | `evaluation` | [`run_demonstrator`] and [`DemoStats`]: the demonstrator under observation delay |

mod demonstrator;
mod evaluation;
mod holder;
mod task;
mod world;

pub use crate::common::{HISTORY_FRAMES, HISTORY_STRIDE};
pub use crate::gripper::{POLICY_OBS_DIM, policy_idx};
pub use demonstrator::{ObjectPassingDemonstrator, PassGains};
pub use evaluation::{DemoStats, run_demonstrator, run_demonstrator_with};
pub use holder::HolderMotion;
pub use task::Grip;

use rapier3d::prelude::{ColliderHandle, ImpulseJointHandle, PhysicsWorld, RigidBodyHandle};

use crate::TaskSpec;
use crate::common::FrameHistory;
use crate::gripper::GripperBodies;

/// Name of the task on the command line.
pub const NAME: &str = "object_passing";

/// The prefix of the speed variants' names: `object_passing/speed-0.10` is the task with the
/// holder's mean speed fixed at 0.10 m/s (each leg still x [`HolderConfig::leg_speed_factor`]);
/// the paper's passing-speed experiment runs on these.
pub const SPEED_PREFIX: &str = "object_passing/speed-";

/// The speed variants `--task` lists (any speed in (0, 1] m/s parses).
pub const LISTED_SPEEDS: [f32; 3] = [0.1, 0.2, 0.3];

/// The variant's name for a holder mean speed [m/s].
pub fn speed_variant(speed: f32) -> String {
    format!("{SPEED_PREFIX}{speed:.2}")
}

/// The `--task` names of the family: the task as registered and its listed speed variants.
pub fn task_names() -> Vec<String> {
    let variants = LISTED_SPEEDS.iter().map(|&v| speed_variant(v));
    std::iter::once(NAME.to_string()).chain(variants).collect()
}

/// Whether `name` is the task or one of its speed variants (well-formed or not: a malformed
/// speed is [`config_named`]'s error).
pub fn is_family(name: &str) -> bool {
    name == NAME || name.starts_with(SPEED_PREFIX)
}

/// The configuration `name` stands for: the default, or the default with the holder's mean
/// speed fixed.
pub fn config_named(name: &str) -> anyhow::Result<ObjectPassingConfig> {
    let mut config = ObjectPassingConfig::default();
    if let Some(v) = name.strip_prefix(SPEED_PREFIX) {
        let speed: f32 = v
            .parse()
            .ok()
            .filter(|s: &f32| *s > 0.0 && *s <= 1.0)
            .ok_or_else(|| {
                anyhow::anyhow!("task '{name}': the holder speed must be in (0, 1] m/s")
            })?;
        config.holder.speed = (speed, speed);
    }
    Ok(config)
}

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
/// Half extents of the block (x, y, z) [m]: a 3 x 3 x 4 cm block.
pub const OBJECT_HALF_EXTENTS: [f32; 3] = [0.015, 0.015, 0.02];
/// Block mass [kg].
pub const OBJECT_MASS: f32 = 0.05;
/// Half extents of the holder's hand (x, y, z) [m]; it sits on top of the block (drawn only:
/// it has no collider; it and our gripper are both kinematic and pass through each other).
pub const HAND_HALF_EXTENTS: [f32; 3] = [0.025, 0.025, 0.015];
/// Half extents of the palm (x, y, z) [m].
pub const PALM_HALF_EXTENTS: [f32; 3] = [0.015, 0.06, 0.02];
/// Half extents of a finger (x: length along the reach, y: thickness, z: height) [m].
pub const FINGER_HALF_EXTENTS: [f32; 3] = [0.02, 0.006, 0.012];
/// Distance from the palm centre to the grasp point (the fingers' centres) along +x [m].
pub const GRASP_REACH: f32 = PALM_HALF_EXTENTS[0] + FINGER_HALF_EXTENTS[0];
/// Home of the palm centre (world x, y, z) [m].
pub const GRIPPER_HOME: [f32; 3] = [0.0, 0.0, 0.3];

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
pub const WORKSPACE_CENTRE: [f32; 3] = [0.1, 0.0, 0.3];
/// The palm centre stays within this of [`WORKSPACE_CENTRE`] along each axis [m].
pub const WORKSPACE_HALF: [f32; 3] = [0.25, 0.3, 0.2];

// ---------------------------------------------------------------------------------------------
// The holder's region and the detectors
// ---------------------------------------------------------------------------------------------

/// Centre of the box the holder moves the block's centre in (world) [m].
pub const HOLDER_REGION_CENTRE: [f32; 3] = [0.2, 0.0, 0.3];
/// Half extents of that box [m].
pub const HOLDER_REGION_HALF: [f32; 3] = [0.06, 0.15, 0.1];
/// The wrist camera detects the block in the gripper when its centre is this close to the
/// grasp point [m].
pub const DETECT_DISTANCE: f32 = 0.02;
/// Consecutive control steps of a closed gripper with the block detected for success.
pub const HOLD_STEPS: usize = 5;

// ---------------------------------------------------------------------------------------------
// Sizes and layouts
// ---------------------------------------------------------------------------------------------

/// Size of the action.
pub const ACTION_DIM: usize = 7;
/// 1 for the action dimensions the task uses (linear x, y, z; gripper).
pub const ACTION_MASK: [f32; ACTION_DIM] = [1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0];
/// Size of the critic observation.
pub const CRITIC_OBS_DIM: usize = 30;

/// Index ranges of the critic observation.
pub mod critic_idx {
    use std::ops::Range;
    /// The policy observation.
    pub const POLICY: Range<usize> = 0..17;
    /// Block centre, world [m].
    pub const OBJECT_POS: Range<usize> = 17..20;
    /// Block linear velocity, world [m/s].
    pub const OBJECT_VEL: Range<usize> = 20..23;
    /// Holder's hand centre, world [m].
    pub const HOLDER_POS: Range<usize> = 23..26;
    /// Holder's hand velocity, world [m/s].
    pub const HOLDER_VEL: Range<usize> = 26..29;
    /// Consecutive held steps / `HOLD_STEPS`.
    pub const HELD: usize = 29;
}

// ---------------------------------------------------------------------------------------------
// Configuration (randomization)
// ---------------------------------------------------------------------------------------------

/// The holder's random path: what each episode's seed draws.
#[derive(Debug, Clone, PartialEq)]
pub struct HolderConfig {
    /// Number of random waypoints after the start point.
    pub waypoints: usize,
    /// The episode's mean speed over the moves, uniform in `[lo, hi)` [m/s].
    pub speed: (f32, f32),
    /// Each leg's mean speed is the episode's times a factor uniform in `[lo, hi)`.
    pub leg_speed_factor: (f32, f32),
    /// No leg is shorter than this [s] (short hops would be very fast otherwise).
    pub min_leg_time: f32,
    /// Probability that the holder pauses at a waypoint.
    pub pause_probability: f32,
    /// Length of a pause, uniform in `[lo, hi)` [s].
    pub pause: (f32, f32),
}

impl Default for HolderConfig {
    fn default() -> Self {
        Self {
            waypoints: 24,
            speed: (0.1, 0.2),
            leg_speed_factor: (0.7, 1.3),
            min_leg_time: 0.25,
            pause_probability: 1.0,
            pause: (0.6, 0.9),
        }
    }
}

/// Randomization and episode length. `Default` is the task as registered.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectPassingConfig {
    /// The holder's path.
    pub holder: HolderConfig,
    /// Initial palm offset from home: x, y and z each uniform in `[-this, this)` [m].
    pub init_gripper_offset: f32,
    /// Episode length limit [control steps].
    pub max_episode_steps: usize,
}

impl Default for ObjectPassingConfig {
    fn default() -> Self {
        Self {
            holder: HolderConfig::default(),
            init_gripper_offset: 0.05,
            max_episode_steps: MAX_EPISODE_STEPS,
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The task
// ---------------------------------------------------------------------------------------------

/// The simulated Object Passing task. All state is explicit in the fields; `reset` rebuilds the
/// rapier world, so an episode depends only on its seed and the actions. `Clone` copies the whole
/// simulation.
pub struct ObjectPassing {
    spec: TaskSpec,
    config: ObjectPassingConfig,
    world: PhysicsWorld,
    /// Palm and fingers.
    gripper: GripperBodies,
    object: RigidBodyHandle,
    object_collider: ColliderHandle,
    holder: RigidBodyHandle,
    /// The holder's joint to the block while it holds it.
    holder_joint: Option<ImpulseJointHandle>,
    /// Our palm's joint to the block while the gripper holds it.
    grasp_joint: Option<ImpulseJointHandle>,
    /// How the holder moves this episode.
    holder_motion: HolderMotion,
    /// Physics time at which the holder released the block (it stands still from then on).
    released_at: Option<f32>,
    /// Commanded palm centre [m]; the kinematic body tracks it exactly.
    palm_pos: [f32; 3],
    /// The last commanded palm velocity [m/s].
    palm_vel: [f32; 3],
    /// Finger aperture [m].
    aperture: f32,
    /// The gripper let the block go this episode.
    dropped: bool,
    /// Consecutive control steps with the block held and detected.
    held_steps: usize,
    /// Camera frames, newest first, one per control step: block relative to the grasp point [m].
    history: FrameHistory<3>,
    /// Physics steps since the episode started (the holder's clock).
    physics_steps: usize,
    /// Control steps since the episode started.
    steps: usize,
}

impl Clone for ObjectPassing {
    fn clone(&self) -> Self {
        let world = clone_physics_world!(&self.world, PhysicsWorld);
        Self {
            spec: self.spec.clone(),
            config: self.config.clone(),
            world,
            gripper: self.gripper,
            object: self.object,
            object_collider: self.object_collider,
            holder: self.holder,
            holder_joint: self.holder_joint,
            grasp_joint: self.grasp_joint,
            holder_motion: self.holder_motion.clone(),
            released_at: self.released_at,
            palm_pos: self.palm_pos,
            palm_vel: self.palm_vel,
            aperture: self.aperture,
            dropped: self.dropped,
            held_steps: self.held_steps,
            history: self.history,
            physics_steps: self.physics_steps,
            steps: self.steps,
        }
    }
}

impl Default for ObjectPassing {
    fn default() -> Self {
        Self::new()
    }
}
