//! The paper's 10 Kinetix levels on rapier2d (`--task kinetix/<level>`).
//!
//! The level files are the RTC Kinetix benchmark's (MIT; `shared/tasks/levels/kinetix/` holds
//! them with their licence and source). Semantics (Kinetix/Jax2D): 1/60 s physics,
//! 2 physics steps per 30 Hz control step, 256-step episodes, 6-D action (4 motor bindings in
//! [-1, 1], 2 thruster bindings in [0, 1]) with Gaussian noise of std 0.1 added before clipping
//! (the task adds it, seeded by the episode seed, so every command runs with it). Success: a
//! green shape touches a blue one, checked after every physics step (reward 1, episode ends);
//! failure: green touches red (checked first; reward 0, episode ends).
//!
//! Observations: the policy sees Kinetix's symbolic features ([`obs`], 679 values); the critic
//! also sees the raw pose and velocities of every shape slot and the elapsed fraction of the
//! episode (privileged, unclipped), which is also what the planner demonstrator restores its
//! model world from.

pub mod level;
pub mod obs;
pub mod planner;
pub mod world;

use std::sync::Arc;

use anyhow::{Result, anyhow};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::scene::{Primitive, Shape, about_z};
use crate::{Observation, Step, Task, TaskSpec};
use level::{Geometry, Level, NUM_MOTOR_BINDINGS, NUM_THRUSTER_BINDINGS, Role};
use world::{Contacts, KinetixWorld, STATE_DIM, STATE_PER_SHAPE};

/// `--task` names are this prefix and a level name (or the path of a level file).
pub const PREFIX: &str = "kinetix/";
pub const ACTION_DIM: usize = NUM_MOTOR_BINDINGS + NUM_THRUSTER_BINDINGS;
pub const CONTROL_HZ: f64 = 30.0;
pub const PHYSICS_STEPS_PER_CONTROL: usize = 2;
pub const MAX_EPISODE_STEPS: usize = 256;
/// Std of the Gaussian noise added to every action before clipping.
pub const ACTION_NOISE_STD: f32 = 0.1;
pub const POLICY_OBS_DIM: usize = obs::OBS_DIM;
/// Policy observation, raw shape states, elapsed fraction of the episode.
pub const CRITIC_OBS_DIM: usize = POLICY_OBS_DIM + STATE_DIM + 1;

macro_rules! levels {
    ($($name:literal),* $(,)?) => {
        /// The shipped levels: name and JSON text.
        pub const LEVELS: &[(&str, &str)] = &[
            $(($name, include_str!(concat!("../../levels/kinetix/", $name, ".json")))),*
        ];
    };
}

levels!(
    "car_launch",
    "cartpole_thrust",
    "catapult",
    "catcher_v3",
    "h17_unicycle",
    "hard_lunar_lander",
    "mjc_half_cheetah",
    "trampoline",
    "chain_lander",
    "grasp_easy",
);

/// The task names of the shipped levels (`kinetix/<level>`).
pub fn task_names() -> Vec<String> {
    LEVELS.iter().map(|(n, _)| format!("{PREFIX}{n}")).collect()
}

/// Parses the shipped level `name` (without the prefix), or the level file `name` if it ends
/// in `.json` (`--task kinetix/path/to/level.json`).
pub fn load_level(name: &str) -> Result<Arc<Level>> {
    if name.ends_with(".json") {
        let text =
            std::fs::read_to_string(name).map_err(|e| anyhow!("level {name}: cannot read: {e}"))?;
        let stem = std::path::Path::new(name)
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or(name);
        return Ok(Arc::new(level::parse_level(&text, name, stem)?));
    }
    let (_, text) = LEVELS.iter().find(|(n, _)| *n == name).ok_or_else(|| {
        anyhow!(
            "unknown Kinetix level '{name}' (known: {})",
            LEVELS
                .iter()
                .map(|(n, _)| *n)
                .collect::<Vec<_>>()
                .join(", ")
        )
    })?;
    Ok(Arc::new(level::parse_level(
        text,
        &format!("{name}.json"),
        name,
    )?))
}

/// Which action dimensions a level uses: the bindings of its active motors and thrusters.
pub fn action_mask(level: &Level) -> Vec<f32> {
    let mut mask = vec![0.0; ACTION_DIM];
    for j in level
        .joints
        .iter()
        .filter(|j| j.active && j.motor_on && !j.is_fixed)
    {
        mask[j.motor_binding] = 1.0;
    }
    for t in level.thrusters.iter().filter(|t| t.active) {
        mask[NUM_MOTOR_BINDINGS + t.binding] = 1.0;
    }
    mask
}

/// One Kinetix level as a task.
pub struct KinetixTask {
    spec: TaskSpec,
    /// The level's initial state; every episode starts from a copy.
    initial: KinetixWorld,
    world: KinetixWorld,
    noise: Normal<f32>,
    rng: ChaCha8Rng,
    steps: usize,
}

impl KinetixTask {
    /// The level `name` (without the prefix): a shipped level or a `.json` file.
    pub fn new(name: &str) -> Result<Self> {
        let mut task = Self::from_level(load_level(name)?);
        task.spec.name = format!("{PREFIX}{name}");
        Ok(task)
    }

    pub fn from_level(level: Arc<Level>) -> Self {
        let spec = TaskSpec {
            name: format!("{PREFIX}{}", level.name),
            action_dim: ACTION_DIM,
            policy_obs_dim: POLICY_OBS_DIM,
            critic_obs_dim: CRITIC_OBS_DIM,
            action_mask: action_mask(&level),
            action_low: [
                vec![-1.0; NUM_MOTOR_BINDINGS],
                vec![0.0; NUM_THRUSTER_BINDINGS],
            ]
            .concat(),
            action_high: vec![1.0; ACTION_DIM],
            max_episode_steps: MAX_EPISODE_STEPS,
            control_hz: CONTROL_HZ,
        };
        let initial = KinetixWorld::new(level);
        Self {
            spec,
            world: initial.clone(),
            initial,
            noise: Normal::new(0.0, ACTION_NOISE_STD).expect("valid std"),
            rng: ChaCha8Rng::seed_from_u64(0),
            steps: 0,
        }
    }

    /// Sets the action noise std (0 for noiseless rollouts, e.g. in tests).
    pub fn set_action_noise(&mut self, std: f32) {
        self.noise = Normal::new(0.0, std.max(0.0)).expect("valid std");
    }

    pub fn world(&self) -> &KinetixWorld {
        &self.world
    }

    /// For constructed situations in tests.
    pub fn world_mut(&mut self) -> &mut KinetixWorld {
        &mut self.world
    }

    pub fn observe(&self) -> Observation {
        let state = self.world.state();
        let policy = obs::observe(&self.world, &state);
        let mut critic = policy.clone();
        critic.extend(state);
        critic.push(self.steps as f32 / MAX_EPISODE_STEPS as f32);
        Observation { policy, critic }
    }
}

/// Splits a 6-D action into motor and thruster actions by binding.
pub fn split_action(a: &[f32]) -> ([f32; NUM_MOTOR_BINDINGS], [f32; NUM_THRUSTER_BINDINGS]) {
    let mut m = [0.0; NUM_MOTOR_BINDINGS];
    let mut t = [0.0; NUM_THRUSTER_BINDINGS];
    m.copy_from_slice(&a[..NUM_MOTOR_BINDINGS]);
    t.copy_from_slice(&a[NUM_MOTOR_BINDINGS..ACTION_DIM]);
    (m, t)
}

/// One control step of `world` with a clipped action: physics steps until one ends the episode.
pub fn control_step(world: &mut KinetixWorld, action: &[f32]) -> Contacts {
    let (m, t) = split_action(action);
    let mut c = Contacts::default();
    for _ in 0..PHYSICS_STEPS_PER_CONTROL {
        c = world.physics_step(&m, &t);
        if c.failure || c.success {
            break;
        }
    }
    c
}

impl Task for KinetixTask {
    fn spec(&self) -> &TaskSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64) -> Observation {
        self.world = self.initial.clone();
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.steps = 0;
        self.observe()
    }

    fn step(&mut self, action: &[f32]) -> Step {
        assert_eq!(action.len(), ACTION_DIM, "kinetix action length");
        let noisy: Vec<f32> = (0..ACTION_DIM)
            .map(|i| {
                let a = if action[i].is_finite() {
                    action[i]
                } else {
                    0.0
                };
                let a = (a + self.noise.sample(&mut self.rng)) * self.spec.action_mask[i];
                a.clamp(self.spec.action_low[i], self.spec.action_high[i])
            })
            .collect();
        let c = control_step(&mut self.world, &noisy);
        self.steps += 1;
        let terminated = c.success || c.failure;
        let success = c.success && !c.failure;
        Step {
            obs: self.observe(),
            reward: if success { 1.0 } else { 0.0 },
            terminated,
            truncated: !terminated && self.steps >= MAX_EPISODE_STEPS,
            success,
        }
    }

    fn goal_distance(&self) -> Option<f32> {
        Some(self.world.green_blue_distance())
    }

    fn restore(&mut self, critic_obs: &[f32]) -> Option<Observation> {
        if critic_obs.len() != CRITIC_OBS_DIM {
            return None;
        }
        self.world
            .set_state(&critic_obs[POLICY_OBS_DIM..POLICY_OBS_DIM + STATE_DIM]);
        let elapsed = critic_obs[CRITIC_OBS_DIM - 1] * MAX_EPISODE_STEPS as f32;
        self.steps = (elapsed.round().max(0.0) as usize).min(MAX_EPISODE_STEPS - 1);
        Some(self.observe())
    }

    fn scene(&self) -> Vec<Primitive> {
        let state = self.world.state();
        let level = &self.world.level;
        level
            .shapes
            .iter()
            .enumerate()
            .filter(|(_, s)| s.active)
            .map(|(i, s)| {
                let st = &state[i * STATE_PER_SHAPE..(i + 1) * STATE_PER_SHAPE];
                Primitive {
                    id: format!("shape{i}"),
                    position: [st[0], st[1], 0.0],
                    orientation: about_z(st[2]),
                    shape: match &s.geometry {
                        Geometry::Polygon(vs) => Shape::Polygon { points: vs.clone() },
                        Geometry::Circle { radius } => Shape::Cylinder {
                            diameter: 2.0 * radius,
                            height: 0.05,
                        },
                    },
                    color: role_color(s.role, s.is_static()),
                }
            })
            .collect()
    }
}

/// The colour Kinetix draws a role in (static shapes darker).
pub fn role_color(role: Role, fixed: bool) -> [f32; 4] {
    let [r, g, b] = match role {
        Role::Default => [0.59, 0.59, 0.59],
        Role::Green => [0.24, 0.71, 0.29],
        Role::Blue => [0.16, 0.43, 0.86],
        Role::Red => [0.84, 0.2, 0.2],
    };
    let k = if fixed { 0.75 } else { 1.0 };
    [r * k, g * k, b * k, 1.0]
}

#[cfg(test)]
mod tests;
