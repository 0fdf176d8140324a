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
mod common;
pub mod dynamic_picking;
pub mod evaluation;
mod gripper;
pub mod kinetix;
pub mod object_passing;
pub mod scene;
pub mod soccer_kick;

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

impl TaskSpec {
    /// The spec of a scripted one-dimensional task (one action, one value in each observation,
    /// unbounded actions, 30 Hz): the timeline's and the transition builder's tests.
    pub fn scalar(name: &str, max_episode_steps: usize) -> Self {
        Self {
            name: name.into(),
            action_dim: 1,
            policy_obs_dim: 1,
            critic_obs_dim: 1,
            action_mask: vec![1.0],
            action_low: vec![-1e9],
            action_high: vec![1e9],
            max_episode_steps,
            control_hz: 30.0,
        }
    }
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
    /// How far the task is from its goal now (Kinetix: the closest green-blue distance), which
    /// an RL expert's shaped reward measures progress by; `None` where the task has no such
    /// measure.
    fn goal_distance(&self) -> Option<f32> {
        None
    }
    /// Puts the task in the state a critic observation of it records (after a `reset`, whose
    /// seed keeps driving the noise), and returns that state's observation; `None` where the
    /// critic observation does not hold the whole state. A start part-way along a recorded
    /// episode (an expert's curriculum) needs it.
    fn restore(&mut self, _critic_obs: &[f32]) -> Option<Observation> {
        None
    }
}

/// A scripted controller that produces demonstrations. It acts on the critic observation
/// (it may use privileged state).
pub trait Demonstrator: Send {
    /// Called at the start of every episode.
    fn reset(&mut self);
    fn act(&mut self, obs: &Observation) -> Vec<f32>;
    /// The chunk (`[steps, action_dim]`, from the next step on) that a policy being relabelled
    /// would execute, given before [`Self::act`]: a planner may keep it as its plan where it
    /// is as good as its own (a labeller whose targets follow the policy wherever it does well
    /// is easier to imitate). The default ignores it.
    fn propose(&mut self, _chunk: &[f32]) {}
}

/// A family of tasks, defined once: the names it answers to, how to build its task and its
/// demonstrator, and its default configuration. Every command and process finds a task through
/// [`family`]; adding a task is one entry in [`FAMILIES`] (ARCHITECTURE.md, "Adding a task").
pub struct TaskFamily {
    /// The family's name: the task's own name, or `kinetix` for every `kinetix/<level>`.
    pub name: &'static str,
    /// Whether `task` (a `--task` value) belongs to this family.
    pub contains: fn(&str) -> bool,
    /// The `--task` names of the family.
    pub names: fn() -> Vec<String>,
    pub make_task: fn(&str) -> Result<Box<dyn Task>>,
    /// The scripted controller that records its demonstrations.
    pub make_demonstrator: fn(&str) -> Result<Box<dyn Demonstrator>>,
    /// The default configuration, `deploy/config/<name>.toml`, embedded in the binaries.
    pub config: &'static str,
    /// Whether the family's names are variants of one task (`object_passing/speed-0.10` of
    /// `object_passing`), which run its checkpoints; otherwise each name is a task of its own
    /// (`kinetix/<level>`).
    pub variants_of_one_task: bool,
}

/// Every task family, in the order `--help` lists them.
pub const FAMILIES: &[TaskFamily] = &[
    TaskFamily {
        name: ball_balance::NAME,
        contains: |t| t == ball_balance::NAME,
        names: || vec![ball_balance::NAME.to_string()],
        make_task: |_| Ok(Box::new(ball_balance::BallBalance::new())),
        make_demonstrator: |_| Ok(Box::new(ball_balance::BallBalanceDemonstrator::default())),
        config: include_str!("../../../deploy/config/ball_balance.toml"),
        variants_of_one_task: false,
    },
    TaskFamily {
        name: soccer_kick::NAME,
        contains: |t| t == soccer_kick::NAME,
        names: || vec![soccer_kick::NAME.to_string()],
        make_task: |_| Ok(Box::new(soccer_kick::SoccerKick::new())),
        make_demonstrator: |_| Ok(Box::new(soccer_kick::SoccerKickDemonstrator::default())),
        config: include_str!("../../../deploy/config/soccer_kick.toml"),
        variants_of_one_task: false,
    },
    TaskFamily {
        name: object_passing::NAME,
        contains: object_passing::is_family,
        names: object_passing::task_names,
        make_task: |t| Ok(Box::new(object_passing::ObjectPassing::named(t)?)),
        make_demonstrator: |_| {
            Ok(Box::new(
                object_passing::ObjectPassingDemonstrator::default(),
            ))
        },
        config: include_str!("../../../deploy/config/object_passing.toml"),
        variants_of_one_task: true,
    },
    TaskFamily {
        name: dynamic_picking::NAME,
        contains: |t| t == dynamic_picking::NAME,
        names: || vec![dynamic_picking::NAME.to_string()],
        make_task: |_| Ok(Box::new(dynamic_picking::DynamicPicking::new())),
        make_demonstrator: |_| {
            Ok(Box::new(
                dynamic_picking::DynamicPickingDemonstrator::default(),
            ))
        },
        config: include_str!("../../../deploy/config/dynamic_picking.toml"),
        variants_of_one_task: false,
    },
    TaskFamily {
        name: "kinetix",
        contains: |t| t.starts_with(kinetix::PREFIX),
        names: kinetix::task_names,
        make_task: |t| Ok(Box::new(kinetix::KinetixTask::new(kinetix_level(t))?)),
        // A sampling planner on a copy of the level's world.
        make_demonstrator: |t| {
            Ok(Box::new(kinetix::planner::Planner::new(
                kinetix::load_level(kinetix_level(t))?,
            )))
        },
        config: include_str!("../../../deploy/config/kinetix.toml"),
        variants_of_one_task: false,
    },
];

fn kinetix_level(task: &str) -> &str {
    task.strip_prefix(kinetix::PREFIX).unwrap_or(task)
}

/// Names accepted by `--task`: `ball_balance`, `soccer_kick`, `object_passing` (and its
/// holder-speed variants `object_passing/speed-<m/s>`), `dynamic_picking` and
/// `kinetix/<level>` for the 10 Kinetix levels.
pub fn task_names() -> Vec<String> {
    FAMILIES.iter().flat_map(|f| (f.names)()).collect()
}

/// The task a variant is of (`object_passing/speed-0.10`: `object_passing`); any other name
/// is its own. A checkpoint trained on one runs on all variants of it.
pub fn base_task(name: &str) -> &str {
    match family(name) {
        Ok(f) if f.variants_of_one_task => f.name,
        _ => name,
    }
}

/// The family the task named `name` belongs to.
pub fn family(name: &str) -> Result<&'static TaskFamily> {
    match FAMILIES.iter().find(|f| (f.contains)(name)) {
        Some(f) => Ok(f),
        None => bail!("unknown task '{name}' (known: {})", task_names().join(", ")),
    }
}

/// Builds the task named `name`.
pub fn make_task(name: &str) -> Result<Box<dyn Task>> {
    (family(name)?.make_task)(name)
}

/// Builds the demonstrator of the task named `name`.
pub fn make_demonstrator(name: &str) -> Result<Box<dyn Demonstrator>> {
    (family(name)?.make_demonstrator)(name)
}

#[cfg(test)]
mod registry_tests {
    use super::*;

    #[test]
    fn variants_run_their_tasks_checkpoints_and_levels_do_not() {
        assert_eq!(base_task("object_passing/speed-0.10"), "object_passing");
        assert_eq!(base_task("object_passing"), "object_passing");
        assert_eq!(base_task("kinetix/car_launch"), "kinetix/car_launch");
        assert_eq!(base_task("ball_balance"), "ball_balance");
        assert_eq!(base_task("cartpole"), "cartpole");
    }

    #[test]
    fn every_listed_name_builds_and_belongs_to_one_family() {
        for name in task_names() {
            let n = FAMILIES.iter().filter(|f| (f.contains)(&name)).count();
            assert_eq!(n, 1, "{name}");
            assert_eq!(make_task(&name).unwrap().spec().name, name);
        }
        let e = make_task("cartpole").err().unwrap().to_string();
        assert!(
            e.contains("unknown task 'cartpole'") && e.contains("ball_balance"),
            "{e}"
        );
    }
}
