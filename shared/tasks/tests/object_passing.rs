//! Tests of the simulated Object Passing task and its scripted demonstrator.

mod common;

use common::Script;

use rtexpo_tasks::object_passing::{
    self, ACTION_DIM, ACTION_MASK, CRITIC_OBS_DIM, GRASP_REACH, Grip, HOLD_STEPS, HolderMotion,
    MAX_APERTURE, ObjectPassing, ObjectPassingConfig, ObjectPassingDemonstrator, POLICY_OBS_DIM,
    PassGains, WORKSPACE_CENTRE, WORKSPACE_HALF, critic_idx, policy_idx, run_demonstrator,
    run_demonstrator_with,
};
use rtexpo_tasks::{Step, Task};

/// A fixed, seed-independent action sequence that exercises every used dimension.
fn scripted_action(t: usize) -> [f32; ACTION_DIM] {
    let t = t as f32 * 0.21;
    [
        0.3 * t.sin() + 0.1,
        -0.3 * (1.3 * t).cos(),
        0.2 * (0.7 * t).sin(),
        0.0,
        0.0,
        0.0,
        (0.5 * t).sin(),
    ]
}

/// The scripted actions under the task's action mask.
const SCRIPT: Script = Script {
    action: scripted_action,
    mask: ACTION_MASK,
};

/// The block held still at `p`, the palm `offset` from where the grasp point is on it.
fn still_block(task: &mut ObjectPassing, p: [f32; 3], offset: [f32; 3]) {
    let palm = [
        p[0] - GRASP_REACH + offset[0],
        p[1] + offset[1],
        p[2] + offset[2],
    ];
    task.set_state(palm, HolderMotion::still(p));
}

/// Steps with the gripper still and the fingers commanded to `gripper` until the episode ends
/// (at most `max` steps).
fn run_gripper(task: &mut ObjectPassing, gripper: f32, max: usize) -> Option<(usize, Step)> {
    common::run_until_done(task, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, gripper], max)
}

#[test]
fn sizes_match_the_spec_and_the_registry_builds_it() {
    let mut task = ObjectPassing::new();
    let spec = task.spec().clone();
    common::assert_end_effector_spec(
        &spec,
        object_passing::NAME,
        (POLICY_OBS_DIM, CRITIC_OBS_DIM),
        [1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0],
    );
    let obs = task.reset(3);
    assert_eq!(obs.policy.len(), POLICY_OBS_DIM);
    assert_eq!(obs.critic.len(), CRITIC_OBS_DIM);
    assert_eq!(&obs.critic[critic_idx::POLICY], &obs.policy[..]);
    assert_eq!(obs.policy[policy_idx::APERTURE], MAX_APERTURE);
    assert_eq!(obs.policy[policy_idx::HOLDING], 0.0);
    let hand = &obs.critic[critic_idx::HOLDER_POS];
    let block = task.object_position();
    assert!(hand[2] > block[2] && (hand[0] - block[0]).abs() < 1e-3);

    common::assert_registry_builds(object_passing::NAME);
}

#[test]
fn the_camera_history_is_the_newest_frame_and_two_displacements() {
    let mut task = ObjectPassing::new();
    let obs = task.reset(5);
    let h = &obs.policy[policy_idx::OBJECT_HISTORY];
    assert!(h[3..].iter().all(|x| *x == 0.0), "the path starts at rest");
    let mut frames = vec![[h[0], h[1], h[2]]];
    for _ in 0..8 {
        let s = task.step(&[0.0; ACTION_DIM]);
        let h = &s.obs.policy[policy_idx::OBJECT_HISTORY];
        frames.push([h[0], h[1], h[2]]);
        let t = frames.len() - 1;
        if t >= 4 {
            for i in 0..3 {
                assert_eq!(h[3 + i], frames[t][i] - frames[t - 2][i]);
                assert_eq!(h[6 + i], frames[t - 2][i] - frames[t - 4][i]);
            }
        }
        // The newest frame is the block relative to the grasp point.
        let (o, g) = (task.object_position(), task.grasp_point());
        assert!((0..3).all(|i| (h[i] - (o[i] - g[i])).abs() < 1e-6));
    }
    assert_ne!(frames[0], frames[8], "the holder should be moving");
}

#[test]
fn the_block_follows_the_holders_random_path() {
    let mut task = ObjectPassing::new();
    task.reset(11);
    let motion = task.holder_motion().clone();
    let mut far = 0.0f32;
    for _ in 0..60 {
        task.step(&[0.0; ACTION_DIM]);
        let (p, _) = task.holder_state();
        let o = task.object_position();
        // The fixed joint holds the block on the path (within a millimetre).
        assert!((0..3).all(|i| (o[i] - p[i]).abs() < 1e-3), "{o:?} vs {p:?}");
        far = far.max((p[1] - motion.state(0.0).0[1]).abs());
    }
    assert!(far > 0.02, "the holder should move the block around");
    // Different seeds draw different paths.
    let mut other = ObjectPassing::new();
    other.reset(12);
    assert_ne!(other.holder_motion(), &motion);
}

#[test]
fn same_seed_same_trajectory_different_seed_differs() {
    let mut a = ObjectPassing::new();
    let mut b = ObjectPassing::new();
    let ra = common::assert_seed_determines_episode(&SCRIPT, &mut a, &mut b, 80);
    assert_ne!(ra, SCRIPT.rollout(&mut b, 43, 80, None));

    // The demonstrator's episodes too, and a clone continues the same episode.
    assert_eq!(run_demonstrator(0, 10..20), run_demonstrator(0, 10..20));
    common::assert_clone_continues(&SCRIPT, &mut a);
}

#[test]
fn masked_dimensions_and_nan_have_no_effect() {
    // NaN in a used dimension counts as 0; out-of-range values are clipped.
    common::assert_masked_and_nan_have_no_effect(
        &SCRIPT,
        &mut ObjectPassing::new(),
        &mut ObjectPassing::new(),
        [0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0],
        [f32::NAN, 5.0, -9.0, 0.0, 0.0, 0.0, -5.0],
    );
}

#[test]
#[should_panic(expected = "expected 7")]
fn wrong_action_length_panics_clearly() {
    ObjectPassing::new().step(&[0.0; 3]);
}

#[test]
fn gripper_stays_in_its_workspace_and_the_fingers_move_at_a_bounded_rate() {
    let mut task = ObjectPassing::new();
    task.reset(1);
    let mut last = task.aperture();
    for t in 0..40 {
        let sign = if t < 20 { 1.0 } else { -1.0 };
        // Fingers open all the way: they never close on anything.
        let s = task.step(&[sign, -sign, sign, 0.0, 0.0, 0.0, -1.0]);
        assert!(!s.terminated);
        let p = task.palm_position();
        for i in 0..3 {
            assert!((p[i] - WORKSPACE_CENTRE[i]).abs() <= WORKSPACE_HALF[i] + 1e-5);
        }
        assert_eq!(task.aperture(), last);
        last = task.aperture();
    }
    // Closing from open takes several steps.
    let mut task = ObjectPassing::new();
    task.set_state([0.0, 0.0, 0.3], HolderMotion::still([0.3, 0.2, 0.3]));
    let a0 = task.aperture();
    task.step(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
    let step = a0 - task.aperture();
    assert!((step - object_passing::FINGER_SPEED * object_passing::CONTROL_DT).abs() < 1e-5);
}

#[test]
fn success_fires_after_holding_the_block_for_hold_steps() {
    let mut task = ObjectPassing::new();
    // Off-centre by 8 mm: the closing fingers still take it.
    still_block(&mut task, [0.2, 0.0, 0.3], [0.0, 0.008, 0.0]);
    let mut grasped_at = None;
    for t in 0..30 {
        let s = task.step(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
        if task.grip() == Grip::Gripper && grasped_at.is_none() {
            grasped_at = Some(t);
            assert_eq!(s.obs.policy[policy_idx::HOLDING], 1.0);
            // The holder let go.
            assert_eq!(&s.obs.critic[critic_idx::HOLDER_VEL], &[0.0; 3]);
        }
        if s.done() {
            let g = grasped_at.expect("grasped before the end");
            assert!(s.success && s.terminated && !s.truncated, "{s:?}");
            assert_eq!(s.reward, 1.0);
            assert!(
                t >= g + HOLD_STEPS - 1 && t <= g + HOLD_STEPS + 1,
                "{t} vs {g}"
            );
            return;
        }
        assert_eq!(s.reward, 0.0);
    }
    panic!("no success");
}

#[test]
fn the_held_block_moves_with_the_gripper_and_falls_when_it_opens() {
    let mut task = ObjectPassing::new();
    still_block(&mut task, [0.2, 0.0, 0.3], [0.0; 3]);
    while task.grip() != Grip::Gripper {
        assert!(!task.step(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]).done());
    }
    // Carry it: it follows the grasp point.
    task.step(&[-0.3, 0.2, 0.0, 0.0, 0.0, 0.0, 1.0]);
    let (o, g) = (task.object_position(), task.grasp_point());
    assert!((0..3).all(|i| (o[i] - g[i]).abs() < 5e-3), "{o:?} vs {g:?}");
    // Opening lets it go: dropped, a failure.
    let s = task.step(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]);
    assert!(s.terminated && !s.success, "{s:?}");
    assert_eq!(task.grip(), Grip::Dropped);
    let z = task.object_position()[2];
    task.step(&[0.0; ACTION_DIM]);
    assert!(task.object_position()[2] < z, "the block falls");
}

#[test]
fn an_open_gripper_that_twitches_against_the_block_grasps_nothing() {
    // The block's side inside the -y finger, its centre between the fingers: fingers commanded
    // a little narrower than fully open (execution noise on an open command) close onto it.
    let mut task = ObjectPassing::new();
    still_block(&mut task, [0.2, 0.0, 0.3], [0.0, 0.025, 0.0]);
    for _ in 0..10 {
        let s = task.step(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -0.9]);
        assert!(!s.done(), "{s:?}");
        assert_eq!(task.grip(), Grip::Holder);
    }
    assert!(task.aperture() < MAX_APERTURE);
    // Commanded closed, the same fingers grasp it and hold it to success.
    let (_, s) = run_gripper(&mut task, 1.0, 30).expect("episode should end");
    assert!(s.success, "{s:?}");
}

#[test]
fn closing_beside_the_block_misses() {
    // The block 5 cm to the side: outside the fingers (the finger on its side runs into it).
    let mut task = ObjectPassing::new();
    still_block(&mut task, [0.2, 0.0, 0.3], [0.0, 0.05, 0.0]);
    let (t, s) = run_gripper(&mut task, 1.0, 30).expect("episode should end");
    assert!(s.terminated && !s.success, "{s:?}");
    assert_eq!(task.grip(), Grip::Missed);
    assert!(t < 10, "took {t} steps");
    // Above the fingers.
    let mut task = ObjectPassing::new();
    still_block(&mut task, [0.2, 0.0, 0.3], [0.0, 0.0, -0.05]);
    run_gripper(&mut task, 1.0, 30).expect("episode should end");
    assert_eq!(task.grip(), Grip::Missed);
}

#[test]
fn timeout_truncates() {
    let mut task = ObjectPassing::new();
    let max = task.spec().max_episode_steps;
    task.reset(2);
    let (t, s) = run_gripper(&mut task, -1.0, max + 5).expect("episode should end");
    assert_eq!(t + 1, max);
    assert!(s.truncated && !s.terminated && !s.success);
}

#[test]
fn scene_shows_every_body() {
    let mut task = ObjectPassing::new();
    let scene = common::scene_after_a_step(
        &SCRIPT,
        &mut task,
        &[
            "holder_arm",
            "holder_hand",
            "object",
            "palm",
            "finger_left",
            "finger_right",
        ],
    );
    let block = scene.iter().find(|p| p.id == "object").unwrap();
    assert_eq!(block.position, task.object_position());
    let palm = scene.iter().find(|p| p.id == "palm").unwrap();
    let p = task.palm_position();
    assert!((0..3).all(|i| (palm.position[i] - p[i]).abs() < 1e-5));
}

#[test]
fn demonstrator_succeeds_without_delay_and_degrades_with_delay() {
    // At the task's d, and at the oldest observation a chunk policy at d = 5, C = 8 acts on.
    let d0 = run_demonstrator(0, 0..50);
    let d5 = run_demonstrator(5, 0..50);
    common::assert_delay_degrades(&d0, &d5, 5, 50, 45, 3);
    let d8 = run_demonstrator(8, 0..50);
    common::assert_delay_degrades(&d0, &d8, 8, 50, 45, 15);
    // Episodes are short: track, close, hold.
    assert!(d0.mean_length < 60.0, "{d0:?}");
}

#[test]
fn rolling_the_observation_forward_recovers_part_of_the_delayed_task() {
    let ahead = PassGains {
        lead_steps: 8,
        ..PassGains::default()
    };
    let d8 = run_demonstrator_with(&ObjectPassingConfig::default(), &ahead, 8, 0..50);
    let plain = run_demonstrator(8, 0..50);
    println!("lead 8, delay 8: {d8:?}");
    assert!(d8.successes >= plain.successes + 10, "{d8:?} vs {plain:?}");
}

#[test]
fn demonstrator_is_deterministic_and_resets() {
    common::assert_demonstrator_deterministic(
        &mut ObjectPassing::new(),
        &mut ObjectPassingDemonstrator::default(),
    );
}

#[test]
fn speed_variants_fix_the_holder_speed_and_a_bad_speed_is_an_error() {
    let name = object_passing::speed_variant(0.1);
    assert_eq!(name, "object_passing/speed-0.10");
    assert!(rtexpo_tasks::task_names().contains(&name));
    common::assert_registry_builds(&name);
    let config = object_passing::config_named(&name).unwrap();
    assert_eq!(config.holder.speed, (0.1, 0.1));
    assert_eq!(
        object_passing::config_named(object_passing::NAME).unwrap(),
        ObjectPassingConfig::default()
    );
    for bad in [
        "object_passing/speed-fast",
        "object_passing/speed-0",
        "object_passing/speed-3",
    ] {
        let e = rtexpo_tasks::make_task(bad).err().unwrap().to_string();
        assert!(
            e.contains("holder speed must be in (0, 1] m/s"),
            "{bad}: {e}"
        );
    }
}
