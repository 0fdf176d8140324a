//! Tests of the simulated Ball Balancing task and its scripted demonstrator.

mod common;

use common::Script;

use rtexpo_tasks::ball_balance::{
    self, ACTION_DIM, ACTION_MASK, BallBalance, BallBalanceConfig, BallBalanceDemonstrator,
    BallRegion, CENTER_TOLERANCE, CRITIC_OBS_DIM, DemoGains, PLATE_HOME, PLATE_RADIUS,
    POLICY_OBS_DIM, POSITION_LIMIT, SUCCESS_STEPS, TILT_LIMIT, classify_ball, critic_idx,
    policy_idx, run_demonstrator, run_demonstrator_with,
};
use rtexpo_tasks::{Demonstrator, Observation, Task, make_demonstrator, make_task};

/// A fixed, seed-independent action sequence that exercises every used dimension.
fn scripted_action(t: usize) -> [f32; ACTION_DIM] {
    let t = t as f32 * 0.21;
    [
        0.4 * t.sin(),
        -0.3 * (1.3 * t).cos(),
        0.0,
        0.25 * (0.7 * t).sin(),
        -0.2 * (1.1 * t).sin(),
        0.0,
        0.0,
    ]
}

/// The scripted actions under the task's action mask.
const SCRIPT: Script = Script {
    action: scripted_action,
    mask: ACTION_MASK,
};

#[test]
fn sizes_match_the_spec() {
    let mut task = BallBalance::new();
    let spec = task.spec().clone();
    common::assert_end_effector_spec(
        &spec,
        ball_balance::NAME,
        (POLICY_OBS_DIM, CRITIC_OBS_DIM),
        [1.0, 1.0, 0.0, 1.0, 1.0, 0.0, 0.0],
    );
    assert_eq!(spec.action_low, vec![-1.0; 7]);
    assert_eq!(spec.action_high, vec![1.0; 7]);
    assert_eq!(spec.control_hz, 30.0);
    assert!(spec.max_episode_steps >= 150);

    let obs = task.reset(3);
    assert_eq!(obs.policy.len(), 18);
    assert_eq!(obs.critic.len(), 26);
    let s = task.step(&[0.0; 7]);
    assert_eq!(s.obs.policy.len(), 18);
    assert_eq!(s.obs.critic.len(), 26);

    // The registry builds the same thing.
    let t = make_task(ball_balance::NAME).unwrap();
    assert_eq!(t.spec(), &spec);
    let mut d = make_demonstrator(ball_balance::NAME).unwrap();
    assert_eq!(d.act(&obs).len(), 7);
}

#[test]
fn observation_layout_is_consistent() {
    let mut task = BallBalance::new();
    task.reset(11);
    let mut obs: Observation = task.step(&scripted_action(0)).obs;
    for t in 1..6 {
        obs = task.step(&scripted_action(t)).obs;
    }
    let (p, c) = (&obs.policy, &obs.critic);
    // The critic observation is the policy observation without the plate's z ...
    assert_eq!(&c[critic_idx::PLATE_POS_XY], &p[0..2]);
    assert_eq!(&c[critic_idx::PLATE_TILT], &p[policy_idx::PLATE_TILT]);
    assert_eq!(&c[critic_idx::PLATE_LINVEL], &p[policy_idx::PLATE_LINVEL]);
    assert_eq!(&c[critic_idx::PLATE_ANGVEL], &p[policy_idx::PLATE_ANGVEL]);
    assert_eq!(&c[critic_idx::BALL_HISTORY], &p[policy_idx::BALL_HISTORY]);
    // ... plus the privileged state, which agrees with the task's accessors.
    let (centre, tilt) = task.plate_pose();
    assert_eq!(&c[critic_idx::PLATE_CENTRE], &centre);
    assert_eq!(&p[policy_idx::PLATE_TILT], &tilt);
    for i in 0..3 {
        assert!((p[policy_idx::PLATE_POS][i] - (centre[i] - PLATE_HOME[i])).abs() < 1e-6);
    }
    assert_eq!(&c[critic_idx::BALL_POS], &task.ball_position());
    let ball = task.ball_in_plate_frame();
    assert_eq!(&p[12..14], &ball[0..2]);
    // The plate never yaws and never moves vertically (masked dimensions).
    assert!(tilt[2].abs() < 1e-4, "yaw drift {}", tilt[2]);
    assert!(p[2].abs() < 1e-5, "z drift {}", p[2]);
}

#[test]
fn camera_history_has_stride_two_and_shows_the_initial_motion() {
    let mut task = BallBalance::new();
    let obs = task.reset(5);
    let h = obs.policy[policy_idx::BALL_HISTORY].to_vec();
    // Before the episode the ball moved along its initial velocity: equal displacements.
    let step1 = [h[2], h[3]];
    let step2 = [h[4], h[5]];
    assert!((step1[0] - step2[0]).abs() < 1e-6 && (step1[1] - step2[1]).abs() < 1e-6);
    assert!(
        step1[0].hypot(step1[1]) > 1e-4,
        "the initial velocity is visible"
    );
    let mut frames = vec![[h[0], h[1]]];
    for _ in 0..6 {
        let s = task.step(&[0.0; 7]);
        let h = &s.obs.policy[policy_idx::BALL_HISTORY];
        frames.push([h[0], h[1]]);
        let t = frames.len() - 1;
        if t >= 4 {
            let (now, k, k2) = (frames[t], frames[t - 2], frames[t - 4]);
            assert_eq!([h[2], h[3]], [now[0] - k[0], now[1] - k[1]]);
            assert_eq!([h[4], h[5]], [k[0] - k2[0], k[1] - k2[1]]);
        }
    }
    assert_ne!(frames[0], frames[6], "the ball should be moving");
}

#[test]
fn same_seed_same_trajectory_different_seed_differs() {
    let mut b = BallBalance::new();
    let ra = common::assert_seed_determines_episode(&SCRIPT, &mut BallBalance::new(), &mut b, 60);
    assert_ne!(ra, SCRIPT.rollout(&mut b, 43, 60, None));
}

#[test]
fn masked_dimensions_and_nan_have_no_effect() {
    // NaN in a used dimension counts as 0; out-of-range values are clipped.
    common::assert_masked_and_nan_have_no_effect(
        &SCRIPT,
        &mut BallBalance::new(),
        &mut BallBalance::new(),
        [0.0, 1.0, 0.0, 0.0, -1.0, 0.0, 0.0],
        [f32::NAN, 5.0, 0.0, f32::INFINITY, -9.0, 0.0, 0.0],
    );
}

#[test]
#[should_panic(expected = "expected 7")]
fn wrong_action_length_panics_clearly() {
    let mut task = BallBalance::new();
    task.step(&[0.0; 3]);
}

#[test]
fn plate_stays_in_its_workspace() {
    let mut task = BallBalance::new();
    task.reset(0);
    for t in 0..60 {
        let sign = if t < 30 { 1.0 } else { -1.0 };
        task.step(&[sign, -sign, 1.0, sign, sign, 1.0, 1.0]);
        let (centre, tilt) = task.plate_pose();
        assert!((centre[0] - PLATE_HOME[0]).abs() <= POSITION_LIMIT + 1e-5);
        assert!((centre[1] - PLATE_HOME[1]).abs() <= POSITION_LIMIT + 1e-5);
        assert!((centre[2] - PLATE_HOME[2]).abs() <= 1e-5);
        assert!(tilt[0].abs() <= TILT_LIMIT + 1e-4 && tilt[1].abs() <= TILT_LIMIT + 1e-4);
        if t == 29 {
            // Reached the limits and stopped there.
            assert!((centre[0] - PLATE_HOME[0] - POSITION_LIMIT).abs() < 1e-4);
            assert!((tilt[0] - TILT_LIMIT).abs() < 1e-3);
        }
    }
}

#[test]
fn detectors_on_plate_frame_positions() {
    let rest = ball_balance::BALL_REST_HEIGHT;
    assert_eq!(classify_ball([0.0, 0.0, rest]), BallRegion::Centred);
    assert_eq!(
        classify_ball([CENTER_TOLERANCE * 0.99, 0.0, rest]),
        BallRegion::Centred
    );
    assert_eq!(
        classify_ball([0.0, CENTER_TOLERANCE * 1.01, rest]),
        BallRegion::OnPlate
    );
    assert_eq!(classify_ball([0.08, -0.08, rest]), BallRegion::OnPlate);
    assert_eq!(classify_ball([0.09, -0.09, rest]), BallRegion::Off);
    assert_eq!(
        classify_ball([PLATE_RADIUS + 0.001, 0.0, rest]),
        BallRegion::Off
    );
    assert_eq!(classify_ball([0.0, 0.0, -0.001]), BallRegion::Off);
    assert_eq!(classify_ball([0.0, 0.0, rest + 0.2]), BallRegion::Off);
    assert_eq!(classify_ball([f32::NAN, 0.0, rest]), BallRegion::Off);
}

#[test]
fn success_fires_after_ten_centred_steps_only() {
    let mut task = BallBalance::new();
    let obs = task.set_state([0.0, 0.0], [0.0; 3], [0.0, 0.0]);
    assert!(
        obs.policy[policy_idx::BALL_HISTORY]
            .iter()
            .all(|x| x.abs() < 1e-6)
    );
    for i in 1..SUCCESS_STEPS {
        let s = task.step(&[0.0; 7]);
        assert!(!s.success && !s.done(), "fired early at step {i}");
        assert_eq!(s.reward, 0.0);
        assert_eq!(task.centred_streak(), i);
    }
    let s = task.step(&[0.0; 7]);
    assert!(s.success && s.terminated && !s.truncated);
    assert_eq!(s.reward, 1.0);

    // A ball rolling through the tolerance too fast does not succeed.
    let mut task = BallBalance::new();
    task.set_state([-0.03, 0.0], [0.3, 0.0, 0.0], [0.0, 0.0]);
    for _ in 0..SUCCESS_STEPS + 2 {
        assert!(!task.step(&[0.0; 7]).success);
    }
    // Leaving the tolerance resets the streak.
    let mut task = BallBalance::new();
    task.set_state([0.015, 0.0], [0.0; 3], [0.0, 0.15]);
    let mut left = false;
    for _ in 0..SUCCESS_STEPS {
        let s = task.step(&[0.0; 7]);
        assert!(!s.success);
        if task.centred_streak() == 0 {
            left = true;
        }
    }
    assert!(left);
}

#[test]
fn failure_fires_when_the_ball_leaves_the_plate() {
    // Placed beyond the rim: it is not supported and fails at once.
    let mut task = BallBalance::new();
    task.set_state([PLATE_RADIUS + 0.01, 0.0], [0.0; 3], [0.0, 0.0]);
    let s = task.step(&[0.0; 7]);
    assert!(s.terminated && !s.success && !s.truncated);
    assert_eq!(s.reward, 0.0);

    // Rolling outwards from near the rim on a flat plate.
    let mut task = BallBalance::new();
    task.set_state([0.0, -0.1], [0.0, -0.3, 0.0], [0.0, 0.0]);
    let mut ended = None;
    for i in 0..30 {
        let s = task.step(&[0.0; 7]);
        if s.done() {
            assert!(s.terminated && !s.success);
            ended = Some(i);
            break;
        }
    }
    let i = ended.expect("the ball should have rolled off");
    assert!(i < 10, "took {i} steps");

    // Down a steep slope with the plate held still.
    let mut task = BallBalance::new();
    task.set_state([0.0, 0.0], [0.0; 3], [TILT_LIMIT, 0.0]);
    let mut failed = false;
    for _ in 0..60 {
        let s = task.step(&[0.0; 7]);
        if s.done() {
            failed = s.terminated && !s.success;
            break;
        }
    }
    assert!(failed);
    let [_, y, _] = task.ball_in_plate_frame();
    assert!(
        y < -PLATE_RADIUS * 0.9,
        "should have left towards -y, at y = {y}"
    );
}

#[test]
fn timeout_truncates() {
    let mut task = BallBalance::new();
    let max = task.spec().max_episode_steps;
    // Hold the ball 5 cm off the centre: it never becomes centred, never falls.
    let mut demo = BallBalanceDemonstrator::default();
    let mut obs = task.set_state([0.05, 0.0], [0.0; 3], [0.0, 0.0]);
    let mut last = None;
    for t in 0..max {
        // The demonstrator, but steering the ball towards a point 5 cm off the centre.
        let mut shifted = obs.clone();
        shifted.critic[critic_idx::BALL_POS.start] -= 0.05;
        let a = demo.act(&shifted);
        let s = task.step(&a);
        obs = s.obs.clone();
        if s.done() {
            last = Some((t, s));
            break;
        }
    }
    let (t, s) = last.expect("episode should end");
    assert_eq!(t + 1, max);
    assert!(s.truncated && !s.terminated && !s.success);
}

#[test]
fn demonstrator_succeeds_without_delay_and_degrades_with_delay() {
    let d0 = run_demonstrator(0, 0..100);
    let d5 = run_demonstrator(5, 0..100);
    common::assert_delay_degrades(&d0, &d5, 5, 100, 90, 25);
    assert_eq!(d0.successes + d0.failures + d0.timeouts, 100);
    assert!(
        d5.successes >= 10,
        "delay 5 should still succeed sometimes: {d5:?}"
    );
    assert!((d0.success_rate() - d0.successes as f64 / 100.0).abs() < 1e-12);
}

#[test]
fn gentler_gains_still_solve_the_delayed_task() {
    // The delayed task is not impossible: a lower-bandwidth controller tolerates 5 steps.
    let gentle = DemoGains {
        kp: 4.0,
        kd: 1.5,
        k_tilt: 7.0,
        ..DemoGains::default()
    };
    let cfg = BallBalanceConfig::default();
    let d5 = run_demonstrator_with(&cfg, &gentle, 5, 0..100);
    let d0 = run_demonstrator_with(&cfg, &gentle, 0, 0..100);
    println!("gentle delay 0: {d0:?}\ngentle delay 5: {d5:?}");
    assert!(d5.successes >= 80, "{d5:?}");
}
