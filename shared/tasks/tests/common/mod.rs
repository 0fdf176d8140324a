//! Checks shared by the rapier3d task tests (`ball_balance`, `soccer_kick`, `object_passing`,
//! `dynamic_picking`): scripted rollouts, determinism by seed, masked and NaN actions, a clone
//! continuing an episode, and the demonstrator at delay 0 against a delay.

#![allow(dead_code)]

use rtexpo_tasks::evaluation::DemoStats;
use rtexpo_tasks::scene::Primitive;
use rtexpo_tasks::{Demonstrator, Step, Task, TaskSpec, make_demonstrator, make_task};

/// A task's fixed, seed-independent action sequence and the action mask it is played under.
#[derive(Clone, Copy)]
pub struct Script {
    /// The action at control step t.
    pub action: fn(usize) -> [f32; 7],
    /// 1 for the action dimensions the task uses.
    pub mask: [f32; 7],
}

impl Script {
    /// Resets `task` with `seed` and runs `steps` scripted actions (stopping early at the end of
    /// the episode); `masked` replaces the masked dimensions.
    pub fn rollout<T: Task>(
        &self,
        task: &mut T,
        seed: u64,
        steps: usize,
        masked: Option<f32>,
    ) -> Vec<Step> {
        task.reset(seed);
        let mut out = Vec::new();
        for t in 0..steps {
            let mut a = (self.action)(t);
            if let Some(v) = masked {
                for (x, m) in a.iter_mut().zip(self.mask) {
                    if m == 0.0 {
                        *x = v;
                    }
                }
            }
            let s = task.step(&a);
            let done = s.done();
            out.push(s);
            if done {
                break;
            }
        }
        out
    }
}

/// Seed 42 gives the same `steps`-step episode on `a` and on `b` after `b` played another
/// episode (reset must fully rebuild the world), and seeds 1 and 2 start apart. Returns the
/// episode of seed 42.
pub fn assert_seed_determines_episode<T: Task>(
    script: &Script,
    a: &mut T,
    b: &mut T,
    steps: usize,
) -> Vec<Step> {
    let ra = script.rollout(a, 42, steps, None);
    script.rollout(b, 7, 30, None);
    let rb = script.rollout(b, 42, steps, None);
    assert_eq!(ra, rb);
    assert!(ra.len() > 5);
    assert_ne!(a.reset(1), b.reset(2));
    ra
}

/// A clone taken 10 scripted steps into episode 3 continues it step for step.
pub fn assert_clone_continues<T: Task + Clone>(script: &Script, task: &mut T) {
    task.reset(3);
    for t in 0..10 {
        task.step(&(script.action)(t));
    }
    let mut c = task.clone();
    for t in 10..40 {
        assert_eq!(task.step(&(script.action)(t)), c.step(&(script.action)(t)));
    }
}

/// Any value in the masked dimensions leaves episode 9 unchanged, and `odd` (NaN, out-of-range
/// values in the used dimensions) acts as `plain` (NaN counts as 0, the rest is clipped).
pub fn assert_masked_and_nan_have_no_effect<T: Task>(
    script: &Script,
    a: &mut T,
    b: &mut T,
    plain: [f32; 7],
    odd: [f32; 7],
) {
    let ra = script.rollout(a, 9, 50, None);
    for v in [1.0, -1.0, 37.0, f32::NAN] {
        assert_eq!(ra, script.rollout(b, 9, 50, Some(v)), "masked value {v}");
    }
    a.reset(4);
    b.reset(4);
    for _ in 0..10 {
        let sa = a.step(&plain);
        let sb = b.step(&odd);
        assert_eq!(sa, sb);
    }
}

/// The demonstrator plays episode 17 twice with the same actions (its reset clears it).
pub fn assert_demonstrator_deterministic(task: &mut dyn Task, demo: &mut dyn Demonstrator) {
    let mut actions = Vec::new();
    for _ in 0..2 {
        let mut obs = task.reset(17);
        demo.reset();
        let mut run = Vec::new();
        loop {
            let a = demo.act(&obs);
            let s = task.step(&a);
            run.push(a);
            obs = s.obs.clone();
            if s.done() {
                break;
            }
        }
        actions.push(run);
    }
    assert_eq!(actions[0], actions[1]);
}

/// The demonstrator's `episodes` episodes at delay 0 (`d0`) succeed at least `min_successes`
/// times, and at `delay` (`dd`) at least `min_drop` times fewer.
pub fn assert_delay_degrades(
    d0: &DemoStats,
    dd: &DemoStats,
    delay: usize,
    episodes: usize,
    min_successes: usize,
    min_drop: usize,
) {
    println!("delay 0: {d0:?}\ndelay {delay}: {dd:?}");
    assert_eq!(d0.episodes, episodes);
    assert!(d0.successes >= min_successes, "delay 0: {d0:?}");
    assert!(
        dd.successes + min_drop <= d0.successes,
        "delay {delay}: {dd:?}, delay 0: {d0:?}"
    );
}

/// `spec` is that of task `name`: the paper's 7-D action under `mask`, observations of
/// `policy` and `critic` entries.
pub fn assert_end_effector_spec(
    spec: &TaskSpec,
    name: &str,
    (policy, critic): (usize, usize),
    mask: [f32; 7],
) {
    assert_eq!(spec.name, name);
    assert_eq!(spec.action_dim, 7);
    assert_eq!(spec.policy_obs_dim, policy);
    assert_eq!(spec.critic_obs_dim, critic);
    assert_eq!(spec.action_mask, mask.to_vec());
}

/// The scene of episode 1 after one scripted step: a primitive for every one of `ids`, each
/// with a unit quaternion. Returns it.
pub fn scene_after_a_step<T: Task>(script: &Script, task: &mut T, ids: &[&str]) -> Vec<Primitive> {
    task.reset(1);
    task.step(&(script.action)(0));
    let scene = task.scene();
    let names: Vec<&str> = scene.iter().map(|p| p.id.as_str()).collect();
    for id in ids {
        assert!(names.contains(id), "{id} missing from {names:?}");
    }
    for prim in &scene {
        let q = prim.orientation;
        let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
        assert!((n - 1.0).abs() < 1e-4, "{}", prim.id);
    }
    scene
}

/// Steps `task` with `action` until the episode ends, at most `max` steps: the index of the
/// last step and its result.
pub fn run_until_done(task: &mut dyn Task, action: [f32; 7], max: usize) -> Option<(usize, Step)> {
    for t in 0..max {
        let s = task.step(&action);
        if s.done() {
            return Some((t, s));
        }
    }
    None
}

/// The registry builds task `name` and its demonstrator, which acts in the 7-D action space.
pub fn assert_registry_builds(name: &str) {
    let mut t = make_task(name).unwrap();
    assert_eq!(t.spec().name, name);
    let mut d = make_demonstrator(name).unwrap();
    let o = t.reset(0);
    assert_eq!(d.act(&o).len(), 7);
}
