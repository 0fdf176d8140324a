//! The task's behaviour: construction and state access of [`DynamicPicking`], the
//! observations, the detectors ([`Grip`]) and the [`Task`] impl (reset, step, scene).

use std::f32::consts::{PI, TAU};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::{ColliderHandle, PhysicsWorld, RigidBodyHandle};

use super::world::{FINGER_RULE, GRIPPER_SHAPE, OBJECT_WIDTH, TABLE_HALF_EXTENTS, identity};
use super::{
    ACTION_MASK, CONTROL_DT, CONTROL_HZ, CRITIC_OBS_DIM, DynamicPicking, DynamicPickingConfig,
    FINGER_HALF_EXTENTS, GRIPPER_HOME, HOLD_STEPS, LIFT_HEIGHT, MAX_APERTURE, MAX_LINEAR_SPEED,
    MISS_APERTURE, NAME, OBJECT_HALF_EXTENTS, PALM_HALF_EXTENTS, PLATE_HALF_THICKNESS,
    PLATE_RADIUS, POLICY_OBS_DIM, TABLE_DEPTH, WORKSPACE_CENTRE, WORKSPACE_HALF,
};
use crate::common::{
    FrameHistory, end_effector_spec, limit_velocities, masked_action, sanitize, step_result,
    uniform,
};
use crate::gripper::{GripperBodies, policy_observation};
use crate::scene::{Primitive, Shape};
use crate::{Observation, Step, Task, TaskSpec};

/// Where the block is, as the detectors see it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Grip {
    /// On the plate; the fingers are open or closing.
    Plate,
    /// Our gripper holds it.
    Gripper,
    /// The fingers closed on nothing: the episode fails.
    Missed,
    /// Our gripper let it go (it falls onto the plate or off it): the episode fails.
    Dropped,
}

impl DynamicPicking {
    /// The task with the default configuration, reset with seed 0.
    pub fn new() -> Self {
        Self::with_config(DynamicPickingConfig::default())
    }

    /// The task with a custom randomization, reset with seed 0.
    pub fn with_config(config: DynamicPickingConfig) -> Self {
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
            plate: RigidBodyHandle::invalid(),
            table: RigidBodyHandle::invalid(),
            object: RigidBodyHandle::invalid(),
            object_collider: ColliderHandle::invalid(),
            grasp_joint: None,
            plate_speed: 0.0,
            object_start: ([0.0; 3], 0.0),
            physics_steps: 0,
            palm_pos: GRIPPER_HOME,
            palm_vel: [0.0; 3],
            aperture: MAX_APERTURE,
            dropped: false,
            held_steps: 0,
            history: FrameHistory::from_fn(|_| [0.0; 3]),
            steps: 0,
        };
        task.reset(0);
        task
    }

    /// The configuration in use.
    pub fn config(&self) -> &DynamicPickingConfig {
        &self.config
    }

    /// Puts the palm at rest at `palm` [m] (non-finite entries count as home, clamped to the
    /// workspace) with the fingers open, the plate turning at `plate_speed` [rad/s] (non-finite:
    /// 0) and the block on it at `object` (x, y) [m] (non-finite: the axis; inside the rim)
    /// with yaw `yaw` [rad]. Restarts the episode. Returns the observation of that state.
    pub fn set_state(
        &mut self,
        palm: [f32; 3],
        plate_speed: f32,
        object: [f32; 2],
        yaw: f32,
    ) -> Observation {
        let palm = std::array::from_fn(|i| {
            let (c, h) = (WORKSPACE_CENTRE[i], WORKSPACE_HALF[i]);
            let p = if palm[i].is_finite() {
                palm[i]
            } else {
                GRIPPER_HOME[i]
            };
            p.clamp(c - h, c + h)
        });
        let mut object = object.map(sanitize);
        let r = object[0].hypot(object[1]);
        let rim = PLATE_RADIUS - OBJECT_HALF_EXTENTS[0].hypot(OBJECT_HALF_EXTENTS[1]);
        if r > rim {
            object = object.map(|x| x * rim / r);
        }
        self.build_world(palm, sanitize(plate_speed), object, sanitize(yaw));
        self.observe()
    }

    /// Control steps since the episode started.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// The plate's angular speed this episode [rad/s].
    pub fn plate_speed(&self) -> f32 {
        self.plate_speed
    }

    /// Where the block is.
    pub fn grip(&self) -> Grip {
        if self.dropped {
            Grip::Dropped
        } else if self.grasp_joint.is_some() {
            Grip::Gripper
        } else if self.aperture <= MISS_APERTURE {
            Grip::Missed
        } else {
            Grip::Plate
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

    /// The paper's proprioceptive detector (the end effector above [`LIFT_HEIGHT`], the gripper
    /// closed past mid-aperture), on a gripper that holds the block.
    fn lifted(&self) -> bool {
        self.grip() == Grip::Gripper
            && self.grasp_point()[2] > LIFT_HEIGHT
            && self.aperture < 0.5 * MAX_APERTURE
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

        let (_, q) = self.body_pose(self.object);
        let angle = self.plate_angle();
        let mut critic = Vec::with_capacity(CRITIC_OBS_DIM);
        critic.extend_from_slice(&policy);
        critic.extend_from_slice(&self.object_position());
        critic.extend_from_slice(&q);
        critic.extend_from_slice(&self.object_velocity());
        critic.extend_from_slice(&[angle.cos(), angle.sin(), self.plate_speed]);
        critic.push(self.held_steps as f32 / HOLD_STEPS as f32);
        debug_assert_eq!(policy.len(), POLICY_OBS_DIM);
        debug_assert_eq!(critic.len(), CRITIC_OBS_DIM);
        Observation { policy, critic }
    }
}

impl Task for DynamicPicking {
    fn spec(&self) -> &TaskSpec {
        &self.spec
    }

    fn scene(&self) -> Vec<Primitive> {
        let cube = Primitive::cube;
        let grey = [0.55, 0.55, 0.6, 1.0];
        let (plate, plate_q) = self.body_pose(self.plate);
        vec![
            cube(
                "table",
                (self.body_pose(self.table).0, identity()),
                TABLE_HALF_EXTENTS,
                [0.6, 0.5, 0.4, 1.0],
            ),
            Primitive {
                id: "plate".into(),
                position: plate,
                orientation: plate_q,
                shape: Shape::Cylinder {
                    diameter: 2.0 * PLATE_RADIUS,
                    height: 2.0 * PLATE_HALF_THICKNESS,
                },
                color: [0.15, 0.15, 0.15, 1.0],
            },
            // The plate's stand, from the table up to the plate.
            Primitive {
                id: "plate_stand".into(),
                position: [0.0, 0.0, -0.5 * (TABLE_DEPTH + 2.0 * PLATE_HALF_THICKNESS)],
                orientation: identity(),
                shape: Shape::Cylinder {
                    diameter: 0.04,
                    height: TABLE_DEPTH - 2.0 * PLATE_HALF_THICKNESS,
                },
                color: grey,
            },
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
        let c = self.config.clone();
        let r = uniform(&mut rng, c.radius);
        let angle = uniform(&mut rng, (0.0, TAU));
        let yaw = uniform(&mut rng, (0.0, 0.5 * PI));
        let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let speed = sign * uniform(&mut rng, c.plate_speed);
        let o = c.init_gripper_offset;
        let palm = std::array::from_fn(|i| GRIPPER_HOME[i] + uniform(&mut rng, (-o, o)));
        self.set_state(palm, speed, [r * angle.cos(), r * angle.sin()], yaw)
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
        self.held_steps = if self.lifted() {
            self.held_steps + 1
        } else {
            0
        };

        let (terminated, success) = match self.grip() {
            Grip::Missed | Grip::Dropped => (true, false),
            Grip::Gripper if self.held_steps >= HOLD_STEPS => (true, true),
            Grip::Gripper | Grip::Plate => (false, false),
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
/// grasp), and a held block leaves the gripper closed past mid-aperture.
const _: () = assert!(MISS_APERTURE < OBJECT_WIDTH);
const _: () = assert!(FINGER_RULE.object_width + 2.0 * FINGER_RULE.clearance < 0.5 * MAX_APERTURE);
