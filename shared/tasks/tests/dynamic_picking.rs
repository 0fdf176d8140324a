//! Tests of the simulated Dynamic Picking task and its scripted demonstrator.

mod common;

use common::Script;

use rtexpo_tasks::dynamic_picking::{
    self, ACTION_DIM, ACTION_MASK, CRITIC_OBS_DIM, DynamicPicking, DynamicPickingDemonstrator,
    GRASP_REACH, Grip, HOLD_STEPS, LIFT_HEIGHT, MAX_APERTURE, OBJECT_HALF_EXTENTS, PLATE_RADIUS,
    POLICY_OBS_DIM, WORKSPACE_CENTRE, WORKSPACE_HALF, critic_idx, policy_idx, run_demonstrator,
};
use rtexpo_tasks::{Step, Task};

/// A fixed, seed-independent action sequence that exercises every used dimension.
fn scripted_action(t: usize) -> [f32; ACTION_DIM] {
    let t = t as f32 * 0.21;
    [
        0.3 * t.sin(),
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

/// The block at `p` (x, y) on a plate turning at `speed`, the grasp point `offset` from the
/// block's centre.
fn block_under(task: &mut DynamicPicking, p: [f32; 2], speed: f32, offset: [f32; 3]) {
    let palm = [
        p[0] + offset[0],
        p[1] + offset[1],
        OBJECT_HALF_EXTENTS[2] + GRASP_REACH + offset[2],
    ];
    task.set_state(palm, speed, p, 0.0);
}

/// Steps with the gripper moving at `v` and the fingers commanded to `gripper` until the
/// episode ends (at most `max` steps).
fn run_gripper(
    task: &mut DynamicPicking,
    v: [f32; 3],
    gripper: f32,
    max: usize,
) -> Option<(usize, Step)> {
    common::run_until_done(task, [v[0], v[1], v[2], 0.0, 0.0, 0.0, gripper], max)
}

#[test]
fn sizes_match_the_spec_and_the_registry_builds_it() {
    let mut task = DynamicPicking::new();
    let spec = task.spec().clone();
    common::assert_end_effector_spec(
        &spec,
        dynamic_picking::NAME,
        (POLICY_OBS_DIM, CRITIC_OBS_DIM),
        [1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0],
    );
    let obs = task.reset(3);
    assert_eq!(obs.policy.len(), POLICY_OBS_DIM);
    assert_eq!(obs.critic.len(), CRITIC_OBS_DIM);
    assert_eq!(&obs.critic[critic_idx::POLICY], &obs.policy[..]);
    assert_eq!(obs.policy[policy_idx::APERTURE], MAX_APERTURE);
    assert_eq!(obs.critic[critic_idx::PLATE_SPEED], task.plate_speed());

    common::assert_registry_builds(dynamic_picking::NAME);
}

#[test]
fn the_plate_carries_the_block_on_a_circle_and_seeds_draw_speed_and_place() {
    let mut task = DynamicPicking::new();
    task.reset(11);
    let o0 = task.object_position();
    let r0 = o0[0].hypot(o0[1]);
    let mut moved = 0.0f32;
    for _ in 0..120 {
        // Fingers open, the gripper out of the way.
        let s = task.step(&[0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0]);
        assert!(!s.terminated, "{s:?}");
        let o = task.object_position();
        assert!((o[0].hypot(o[1]) - r0).abs() < 5e-3, "radius {o:?} vs {r0}");
        assert!((o[2] - OBJECT_HALF_EXTENTS[2]).abs() < 2e-3, "height {o:?}");
        moved = moved.max(((o[0] - o0[0]).powi(2) + (o[1] - o0[1]).powi(2)).sqrt());
    }
    assert!(moved > 0.05, "the block should go round with the plate");
    let speeds: Vec<f32> = (0..20)
        .map(|s| {
            task.reset(s);
            task.plate_speed()
        })
        .collect();
    assert!(speeds.iter().any(|w| *w > 0.0) && speeds.iter().any(|w| *w < 0.0));
    let mut other = DynamicPicking::new();
    other.reset(12);
    task.reset(11);
    assert_ne!(other.object_position(), task.object_position());
}

#[test]
fn the_camera_history_is_the_newest_frame_and_two_displacements() {
    let mut task = DynamicPicking::new();
    let obs = task.reset(5);
    let h = &obs.policy[policy_idx::OBJECT_HISTORY];
    assert!(h[3..5].iter().any(|x| *x != 0.0), "the plate turned before");
    let mut frames = vec![[h[0], h[1], h[2]]];
    for _ in 0..8 {
        let s = task.step(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]);
        let h = &s.obs.policy[policy_idx::OBJECT_HISTORY];
        frames.push([h[0], h[1], h[2]]);
        let t = frames.len() - 1;
        if t >= 4 {
            for i in 0..3 {
                assert_eq!(h[3 + i], frames[t][i] - frames[t - 2][i]);
                assert_eq!(h[6 + i], frames[t - 2][i] - frames[t - 4][i]);
            }
        }
        let (o, g) = (task.object_position(), task.grasp_point());
        assert!((0..3).all(|i| (h[i] - (o[i] - g[i])).abs() < 1e-6));
    }
}

#[test]
fn same_seed_same_trajectory_different_seed_differs() {
    let mut a = DynamicPicking::new();
    common::assert_seed_determines_episode(&SCRIPT, &mut a, &mut DynamicPicking::new(), 80);
    assert_eq!(run_demonstrator(0, 10..20), run_demonstrator(0, 10..20));
    common::assert_clone_continues(&SCRIPT, &mut a);
}

#[test]
fn masked_dimensions_and_nan_have_no_effect() {
    // NaN in a used dimension counts as 0; out-of-range values are clipped.
    common::assert_masked_and_nan_have_no_effect(
        &SCRIPT,
        &mut DynamicPicking::new(),
        &mut DynamicPicking::new(),
        [0.0, 1.0, 1.0, 0.0, 0.0, 0.0, -1.0],
        [f32::NAN, 5.0, 9.0, 0.0, 0.0, 0.0, -5.0],
    );
}

#[test]
#[should_panic(expected = "expected 7")]
fn wrong_action_length_panics_clearly() {
    DynamicPicking::new().step(&[0.0; 3]);
}

#[test]
fn gripper_stays_in_its_workspace() {
    let mut task = DynamicPicking::new();
    task.reset(1);
    for t in 0..40 {
        let sign = if t < 20 { 1.0 } else { -1.0 };
        let s = task.step(&[sign, -sign, 1.0, 0.0, 0.0, 0.0, -1.0]);
        assert!(!s.terminated, "{s:?}");
        let p = task.palm_position();
        for i in 0..3 {
            assert!((p[i] - WORKSPACE_CENTRE[i]).abs() <= WORKSPACE_HALF[i] + 1e-5);
        }
    }
}

#[test]
fn success_fires_after_lifting_the_block_above_the_lift_height() {
    let mut task = DynamicPicking::new();
    // A still plate, the grasp point 8 mm off the block's centre: the closing fingers take it.
    block_under(&mut task, [0.08, 0.0], 0.0, [0.0, 0.008, 0.0]);
    let mut grasped_at = None;
    for t in 0..60 {
        let up = if grasped_at.is_some() { 1.0 } else { 0.0 };
        let s = task.step(&[0.0, 0.0, up, 0.0, 0.0, 0.0, 1.0]);
        if task.grip() == Grip::Gripper && grasped_at.is_none() {
            grasped_at = Some(t);
            assert_eq!(s.obs.policy[policy_idx::HOLDING], 1.0);
        }
        if s.done() {
            assert!(s.success && s.terminated && !s.truncated, "{s:?}");
            assert_eq!(s.reward, 1.0);
            assert!(task.grasp_point()[2] > LIFT_HEIGHT);
            let o = task.object_position();
            assert!(o[2] > LIFT_HEIGHT - 0.01, "the block came along: {o:?}");
            return;
        }
        if task.grasp_point()[2] > LIFT_HEIGHT {
            assert!(s.obs.critic[critic_idx::HELD] <= 1.0);
        }
        assert_eq!(s.reward, 0.0);
    }
    panic!("no success");
}

#[test]
fn lifting_without_height_or_holding_is_no_success() {
    // Held at the plate for the whole hold time: not lifted, no success.
    let mut task = DynamicPicking::new();
    block_under(&mut task, [0.08, 0.0], 0.0, [0.0; 3]);
    assert!(run_gripper(&mut task, [0.0; 3], 1.0, 3 * HOLD_STEPS).is_none());
    assert_eq!(task.grip(), Grip::Gripper);
    // A half-closed empty gripper up high: no success either (and no miss).
    let mut task = DynamicPicking::new();
    task.set_state([0.0, 0.0, 0.4], 1.0, [0.1, 0.0], 0.0);
    assert!(run_gripper(&mut task, [0.0; 3], 0.1, 30).is_none());
}

#[test]
fn dropping_the_lifted_block_fails() {
    let mut task = DynamicPicking::new();
    block_under(&mut task, [0.08, 0.0], 1.5, [0.0; 3]);
    while task.grip() != Grip::Gripper {
        assert!(!task.step(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]).done());
    }
    task.step(&[0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 1.0]);
    let s = task.step(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]);
    assert!(s.terminated && !s.success, "{s:?}");
    assert_eq!(task.grip(), Grip::Dropped);
}

#[test]
fn closing_beside_or_above_the_block_misses() {
    let mut task = DynamicPicking::new();
    block_under(&mut task, [0.08, 0.0], 0.0, [0.0, 0.05, 0.0]);
    let (t, s) = run_gripper(&mut task, [0.0; 3], 1.0, 30).expect("episode should end");
    assert!(s.terminated && !s.success, "{s:?}");
    assert_eq!(task.grip(), Grip::Missed);
    assert!(t < 10, "took {t} steps");
    let mut task = DynamicPicking::new();
    block_under(&mut task, [0.08, 0.0], 0.0, [0.0, 0.0, 0.06]);
    run_gripper(&mut task, [0.0; 3], 1.0, 30).expect("episode should end");
    assert_eq!(task.grip(), Grip::Missed);
}

#[test]
fn a_block_dropped_beside_the_plate_falls_off_it_and_fails() {
    // Dropped outside the rim: it falls onto the table.
    let mut task = DynamicPicking::new();
    block_under(&mut task, [0.12, 0.0], 0.0, [0.0; 3]);
    while task.grip() != Grip::Gripper {
        task.step(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
    }
    // Carry it past the rim, then open: dropped (the first failure to fire).
    for _ in 0..5 {
        task.step(&[1.0, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0]);
    }
    assert!(task.object_position()[0] > PLATE_RADIUS);
    let s = task.step(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]);
    assert!(s.terminated && !s.success);
    assert_eq!(task.grip(), Grip::Dropped);
    for _ in 0..10 {
        task.step(&[0.0; ACTION_DIM]);
    }
    assert!(task.object_position()[2] < 0.0, "it fell off the plate");
}

#[test]
fn timeout_truncates() {
    let mut task = DynamicPicking::new();
    let max = task.spec().max_episode_steps;
    task.reset(2);
    let (t, s) = run_gripper(&mut task, [0.0; 3], -1.0, max + 5).expect("episode should end");
    assert_eq!(t + 1, max);
    assert!(s.truncated && !s.terminated && !s.success);
}

#[test]
fn scene_shows_every_body() {
    let mut task = DynamicPicking::new();
    let scene = common::scene_after_a_step(
        &SCRIPT,
        &mut task,
        &[
            "table",
            "plate",
            "plate_stand",
            "object",
            "palm",
            "finger_left",
            "finger_right",
        ],
    );
    let block = scene.iter().find(|p| p.id == "object").unwrap();
    assert_eq!(block.position, task.object_position());
}

#[test]
fn demonstrator_succeeds_without_delay_and_degrades_with_delay() {
    let d0 = run_demonstrator(0, 0..50);
    let d3 = run_demonstrator(3, 0..50);
    common::assert_delay_degrades(&d0, &d3, 3, 50, 45, 10);
    assert!(d0.mean_length < 100.0, "{d0:?}");
}

#[test]
fn demonstrator_is_deterministic_and_resets() {
    common::assert_demonstrator_deterministic(
        &mut DynamicPicking::new(),
        &mut DynamicPickingDemonstrator::default(),
    );
}
