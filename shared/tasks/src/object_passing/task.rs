//! The task's behaviour: construction and state access of [`ObjectPassing`], the observations,
//! the detectors ([`Grip`]) and the [`Task`] impl (reset, step, scene).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::{ColliderHandle, PhysicsWorld, RigidBodyHandle};

use super::world::{GRIPPER_SHAPE, HOLD_APERTURE, OBJECT_WIDTH};
use super::{
    ACTION_MASK, CONTROL_DT, CONTROL_HZ, CRITIC_OBS_DIM, DETECT_DISTANCE, FINGER_HALF_EXTENTS,
    GRIPPER_HOME, HAND_HALF_EXTENTS, HOLD_STEPS, HolderMotion, MAX_APERTURE, MAX_LINEAR_SPEED,
    MISS_APERTURE, NAME, OBJECT_HALF_EXTENTS, ObjectPassing, ObjectPassingConfig,
    PALM_HALF_EXTENTS, POLICY_OBS_DIM, WORKSPACE_CENTRE, WORKSPACE_HALF,
};
use crate::common::{
    FrameHistory, end_effector_spec, limit_velocities, masked_action, step_result, uniform,
};
use crate::gripper::{GripperBodies, policy_observation};
use crate::scene::{Primitive, Shape};
use crate::{Observation, Step, Task, TaskSpec};

/// Who holds the block, as the detectors see it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Grip {
    /// The holder holds it; the fingers are open or closing.
    Holder,
    /// Our gripper holds it.
    Gripper,
    /// The fingers closed on nothing: the episode fails.
    Missed,
    /// Our gripper let it go and it falls: the episode fails.
    Dropped,
}

impl ObjectPassing {
    /// The task with the default configuration, reset with seed 0.
    pub fn new() -> Self {
        Self::with_config(ObjectPassingConfig::default())
    }

    /// The task (or speed variant) named `name` ([`super::task_names`]), reset with seed 0.
    pub fn named(name: &str) -> anyhow::Result<Self> {
        let mut task = Self::with_config(super::config_named(name)?);
        task.spec.name = name.to_string();
        Ok(task)
    }

    /// The task with a custom randomization, reset with seed 0.
    pub fn with_config(config: ObjectPassingConfig) -> Self {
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
            gripper: GripperBodies {
                shape: GRIPPER_SHAPE,
                palm: RigidBodyHandle::invalid(),
                fingers: [RigidBodyHandle::invalid(); 2],
                finger_colliders: [ColliderHandle::invalid(); 2],
            },
            object: RigidBodyHandle::invalid(),
            object_collider: ColliderHandle::invalid(),
            holder: RigidBodyHandle::invalid(),
            holder_joint: None,
            grasp_joint: None,
            holder_motion: HolderMotion::still(GRIPPER_HOME),
            released_at: None,
            palm_pos: GRIPPER_HOME,
            palm_vel: [0.0; 3],
            aperture: MAX_APERTURE,
            dropped: false,
            held_steps: 0,
            history: FrameHistory::from_fn(|_| [0.0; 3]),
            physics_steps: 0,
            steps: 0,
        };
        task.reset(0);
        task
    }

    /// The configuration in use.
    pub fn config(&self) -> &ObjectPassingConfig {
        &self.config
    }

    /// Puts the palm at rest at `palm` [m] (non-finite entries count as home, clamped to the
    /// workspace) with the fingers open, and the holder holding the block on `motion` from its
    /// time 0. Restarts the episode clock, the detectors and the camera history. Returns the
    /// observation of that state.
    pub fn set_state(&mut self, palm: [f32; 3], motion: HolderMotion) -> Observation {
        let palm = std::array::from_fn(|i| {
            let (c, h) = (WORKSPACE_CENTRE[i], WORKSPACE_HALF[i]);
            let p = if palm[i].is_finite() {
                palm[i]
            } else {
                GRIPPER_HOME[i]
            };
            p.clamp(c - h, c + h)
        });
        self.build_world(palm, motion);
        self.observe()
    }

    /// Control steps since the episode started.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// How the holder moves this episode.
    pub fn holder_motion(&self) -> &HolderMotion {
        &self.holder_motion
    }

    /// Who holds the block.
    pub fn grip(&self) -> Grip {
        if self.dropped {
            Grip::Dropped
        } else if self.grasp_joint.is_some() {
            Grip::Gripper
        } else if self.aperture <= MISS_APERTURE {
            Grip::Missed
        } else {
            Grip::Holder
        }
    }

    /// Finger aperture [m].
    pub fn aperture(&self) -> f32 {
        self.aperture
    }

    /// Palm centre (world) [m].
    pub fn palm_position(&self) -> [f32; 3] {
        self.palm_pos
    }

    /// Block centre (world) [m].
    pub fn object_position(&self) -> [f32; 3] {
        self.world.bodies[self.object].translation().to_array()
    }

    /// Block linear velocity (world) [m/s].
    pub fn object_velocity(&self) -> [f32; 3] {
        self.world.bodies[self.object].linvel().to_array()
    }

    /// Whether the wrist camera sees the block in a closed gripper: held, its centre within
    /// [`DETECT_DISTANCE`] of the grasp point, the fingers at its width.
    fn detected(&self) -> bool {
        let (o, g) = (self.object_position(), self.grasp_point());
        let d = (0..3).map(|i| (o[i] - g[i]).powi(2)).sum::<f32>().sqrt();
        self.grip() == Grip::Gripper && self.aperture <= HOLD_APERTURE && d < DETECT_DISTANCE
    }

    pub(super) fn observe(&self) -> Observation {
        let policy = policy_observation(
            self.palm_pos,
            GRIPPER_HOME,
            self.palm_vel,
            self.aperture,
            self.grip() == Grip::Gripper,
            &self.history,
        );

        let (hand, hand_v) = self.holder_hand();
        let mut critic = Vec::with_capacity(CRITIC_OBS_DIM);
        critic.extend_from_slice(&policy);
        critic.extend_from_slice(&self.object_position());
        critic.extend_from_slice(&self.object_velocity());
        critic.extend_from_slice(&hand);
        critic.extend_from_slice(&hand_v);
        critic.push(self.held_steps as f32 / HOLD_STEPS as f32);
        debug_assert_eq!(policy.len(), POLICY_OBS_DIM);
        debug_assert_eq!(critic.len(), CRITIC_OBS_DIM);
        Observation { policy, critic }
    }
}

impl Task for ObjectPassing {
    fn spec(&self) -> &TaskSpec {
        &self.spec
    }

    fn scene(&self) -> Vec<Primitive> {
        let cube = Primitive::cube;
        let (hand, hand_q) = self.body_pose(self.holder);
        // The holder's forearm, drawn above its hand.
        let arm_length = 0.2;
        let arm = Primitive {
            id: "holder_arm".into(),
            position: [
                hand[0],
                hand[1],
                hand[2] + HAND_HALF_EXTENTS[2] + 0.5 * arm_length,
            ],
            orientation: hand_q,
            shape: Shape::Cylinder {
                diameter: 0.03,
                height: arm_length,
            },
            color: [0.35, 0.35, 0.75, 1.0],
        };
        let grey = [0.55, 0.55, 0.6, 1.0];
        vec![
            arm,
            cube(
                "holder_hand",
                (hand, hand_q),
                HAND_HALF_EXTENTS,
                [0.3, 0.3, 0.7, 1.0],
            ),
            cube(
                "object",
                self.body_pose(self.object),
                OBJECT_HALF_EXTENTS,
                [0.95, 0.6, 0.1, 1.0],
            ),
            cube(
                "palm",
                self.body_pose(self.gripper.palm),
                PALM_HALF_EXTENTS,
                grey,
            ),
            cube(
                "finger_left",
                self.body_pose(self.gripper.fingers[0]),
                FINGER_HALF_EXTENTS,
                grey,
            ),
            cube(
                "finger_right",
                self.body_pose(self.gripper.fingers[1]),
                FINGER_HALF_EXTENTS,
                grey,
            ),
        ]
    }

    fn reset(&mut self, seed: u64) -> Observation {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let motion = HolderMotion::random(&self.config.holder, &mut rng);
        let o = self.config.init_gripper_offset;
        let palm = std::array::from_fn(|i| GRIPPER_HOME[i] + uniform(&mut rng, (-o, o)));
        self.set_state(palm, motion)
    }

    fn step(&mut self, action: &[f32]) -> Step {
        let a = masked_action(NAME, action, &ACTION_MASK);
        let v = limit_velocities(
            &a,
            MAX_LINEAR_SPEED,
            &self.palm_pos,
            (&WORKSPACE_CENTRE, &WORKSPACE_HALF),
            CONTROL_DT,
        );
        let aperture_target = MAX_APERTURE * 0.5 * (1.0 - a[6]);

        self.step_physics(v, aperture_target);

        self.steps += 1;
        self.palm_vel = v;
        let (o, g) = (self.object_position(), self.grasp_point());
        self.history.push(std::array::from_fn(|i| o[i] - g[i]));
        self.held_steps = if self.detected() {
            self.held_steps + 1
        } else {
            0
        };

        let (terminated, success) = match self.grip() {
            Grip::Missed | Grip::Dropped => (true, false),
            Grip::Gripper if self.held_steps >= HOLD_STEPS => (true, true),
            Grip::Gripper | Grip::Holder => (false, false),
        };
        step_result(
            self.observe(),
            (terminated, success),
            self.steps,
            self.config.max_episode_steps,
        )
    }
}

/// The block is wider than a closed-on-nothing gripper (the miss detector cannot fire on a
/// grasp).
const _: () = assert!(MISS_APERTURE < OBJECT_WIDTH);
