//! The task interface every simulated robot implements, and the registry of tasks.
//!
//! A task is a plain struct with explicit state: `reset(seed)` starts a new episode
//! deterministically, `step(action)` advances one control step (30 Hz). Each step returns two
//! observations: the *policy observation* (what the base policy sees) and the *critic
//! observation* (adds the privileged state of the paper's "Additional Critic Inputs").

/// A copy of a rapier `PhysicsWorld` (`$world: &PhysicsWorld`, of rapier2d or rapier3d): every
/// set with state is cloned; the pipelines hold only scratch buffers and start fresh.
macro_rules! clone_physics_world {
    ($world:expr, $ty:ident) => {{
        let w = $world;
        $ty {
            gravity: w.gravity,
            integration_parameters: w.integration_parameters,
            islands: w.islands.clone(),
            broad_phase: w.broad_phase.clone(),
            narrow_phase: w.narrow_phase.clone(),
            bodies: w.bodies.clone(),
            colliders: w.colliders.clone(),
            impulse_joints: w.impulse_joints.clone(),
            multibody_joints: w.multibody_joints.clone(),
            soft_bodies: w.soft_bodies.clone(),
            ..$ty::new()
        }
    }};
}

pub mod ball_balance;
pub mod kinetix;
pub mod scene;

use anyhow::{Result, bail};

/// Fixed sizes and rates of a task.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskSpec {
    /// Name as given on the command line (`--task`).
    pub name: String,
    /// Size of the action vector passed to `step`.
    pub action_dim: usize,
    /// Size of the policy observation.
    pub policy_obs_dim: usize,
    /// Size of the critic observation.
    pub critic_obs_dim: usize,
    /// 1.0 for action dimensions the task uses, 0.0 for masked ones (ignored by `step`).
    pub action_mask: Vec<f32>,
    /// Lower and upper bound of every action dimension.
    pub action_low: Vec<f32>,
    pub action_high: Vec<f32>,
    /// Episodes are truncated after this many control steps.
    pub max_episode_steps: usize,
    /// Control rate in Hz.
    pub control_hz: f64,
}

/// Both observations of one state.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    pub policy: Vec<f32>,
    pub critic: Vec<f32>,
}

/// What one control step returns.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    pub obs: Observation,
    pub reward: f32,
    /// The episode ended by success or failure (no bootstrap past it).
    pub terminated: bool,
    /// The episode hit its time limit.
    pub truncated: bool,
    pub success: bool,
}

impl Step {
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// A simulated robot. Deterministic for a given seed.
pub trait Task: Send {
    fn spec(&self) -> &TaskSpec;
    /// Starts a new episode; the same seed gives the same episode.
    fn reset(&mut self, seed: u64) -> Observation;
    /// Applies `action` (length `spec().action_dim`, clipped to the bounds, masked dimensions
    /// ignored) for one control step.
    fn step(&mut self, action: &[f32]) -> Step;
    /// The bodies as they are now, for viewers (empty if the task draws nothing).
    fn scene(&self) -> Vec<scene::Primitive> {
        Vec::new()
    }
}

/// A scripted controller that produces demonstrations. It acts on the critic observation
/// (it may use privileged state).
pub trait Demonstrator: Send {
    /// Called at the start of every episode.
    fn reset(&mut self);
    fn act(&mut self, obs: &Observation) -> Vec<f32>;
}

/// Names accepted by `--task`: `ball_balance` and `kinetix/<level>` for the 10 Kinetix levels.
pub fn task_names() -> Vec<String> {
    let mut names = vec![ball_balance::NAME.to_string()];
    names.extend(kinetix::task_names());
    names
}

/// Builds the task named `name`.
pub fn make_task(name: &str) -> Result<Box<dyn Task>> {
    if name == ball_balance::NAME {
        return Ok(Box::new(ball_balance::BallBalance::new()));
    }
    match name.strip_prefix(kinetix::PREFIX) {
        Some(level) => Ok(Box::new(kinetix::KinetixTask::new(level)?)),
        None => bail!("unknown task '{name}' (known: {})", task_names().join(", ")),
    }
}

/// Builds the demonstrator of the task named `name`: a scripted controller for ball balancing,
/// a sampling planner on a copy of the level's world for Kinetix.
pub fn make_demonstrator(name: &str) -> Result<Box<dyn Demonstrator>> {
    if name == ball_balance::NAME {
        return Ok(Box::new(ball_balance::BallBalanceDemonstrator::default()));
    }
    match name.strip_prefix(kinetix::PREFIX) {
        Some(level) => Ok(Box::new(kinetix::planner::Planner::new(
            kinetix::load_level(level)?,
        ))),
        None => bail!(
            "no demonstrator for task '{name}' (known: {})",
            task_names().join(", ")
        ),
    }
}
