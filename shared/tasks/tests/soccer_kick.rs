//! Tests of the simulated Soccer Kicking task and its scripted demonstrator.

mod common;

use common::Script;

use rtexpo_tasks::soccer_kick::{
    self, ACTION_DIM, ACTION_MASK, BALL_RADIUS, BallRegion, CRITIC_OBS_DIM, GOAL_HALF_WIDTH,
    GOAL_X, KEEPER_RANGE, KEEPER_X, KeeperMotion, KeeperPattern, KickGains, PADDLE_HOME,
    POLICY_OBS_DIM, SoccerKick, SoccerKickConfig, SoccerKickDemonstrator, TABLE_HALF_WIDTH,
    WORKSPACE_CENTRE, WORKSPACE_HALF, YAW_LIMIT, classify_ball, critic_idx, policy_idx,
    run_demonstrator, run_demonstrator_with,
};
use rtexpo_tasks::{Step, Task, make_demonstrator, make_task};

/// A fixed, seed-independent action sequence that exercises every used dimension (and kicks
/// the ball now and then).
fn scripted_action(t: usize) -> [f32; ACTION_DIM] {
    let t = t as f32 * 0.21;
    [
        0.5 * t.sin() + 0.2,
        -0.4 * (1.3 * t).cos(),
        0.0,
        0.0,
        0.0,
        0.3 * (0.7 * t).sin(),
        0.0,
    ]
}

/// The scripted actions under the task's action mask.
const SCRIPT: Script = Script {
    action: scripted_action,
    mask: ACTION_MASK,
};

/// A keeper that barely moves, starting at `y` (a slow sweep, phase chosen to put it there).
fn keeper_at(y: f32) -> KeeperMotion {
    KeeperMotion {
        pattern: KeeperPattern::Sweep,
        speed: 1e-3,
        // The cycle starts at -KEEPER_RANGE moving up: the first quarter-cycles cover the range.
        phase: (y + KEEPER_RANGE) / (4.0 * KEEPER_RANGE),
        pause: 0.0,
    }
}

/// Steps with the paddle still until the episode ends (at most `max` steps).
fn run_still(task: &mut SoccerKick, max: usize) -> Option<(usize, Step)> {
    common::run_until_done(task, [0.0; ACTION_DIM], max)
}

#[test]
fn sizes_match_the_spec() {
    let mut task = SoccerKick::new();
    let spec = task.spec().clone();
    common::assert_end_effector_spec(
        &spec,
        soccer_kick::NAME,
        (POLICY_OBS_DIM, CRITIC_OBS_DIM),
        [1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0],
    );
    assert_eq!(spec.action_low, vec![-1.0; 7]);
    assert_eq!(spec.action_high, vec![1.0; 7]);
    assert_eq!(spec.control_hz, 30.0);
    assert!((100..=200).contains(&spec.max_episode_steps));

    let obs = task.reset(3);
    assert_eq!(obs.policy.len(), 15);
    assert_eq!(obs.critic.len(), 23);
    let s = task.step(&[0.0; 7]);
    assert_eq!(s.obs.policy.len(), 15);
    assert_eq!(s.obs.critic.len(), 23);

    // The registry builds the same thing, with its configuration.
    let t = make_task(soccer_kick::NAME).unwrap();
    assert_eq!(t.spec(), &spec);
    let mut d = make_demonstrator(soccer_kick::NAME).unwrap();
    assert_eq!(d.act(&obs).len(), 7);
    let family = rtexpo_tasks::family(soccer_kick::NAME).unwrap();
    assert!(family.config.contains("task = \"soccer_kick\""));
}

#[test]
fn observation_layout_is_consistent() {
    let mut task = SoccerKick::new();
    task.reset(11);
    let mut obs = task.step(&scripted_action(0)).obs;
    for t in 1..6 {
        obs = task.step(&scripted_action(t)).obs;
    }
    let (p, c) = (&obs.policy, &obs.critic);
    // The critic observation starts with the policy observation ...
    assert_eq!(&c[critic_idx::POLICY], &p[..]);
    // ... and adds the privileged state, which agrees with the task's accessors.
    let (keeper_y, keeper_vy) = task.keeper_state();
    assert_eq!(c[critic_idx::KEEPER_Y], keeper_y);
    assert_eq!(c[critic_idx::KEEPER_VY], keeper_vy);
    assert_eq!(&c[critic_idx::BALL_POS], &task.ball_position());
    assert_eq!(&c[critic_idx::BALL_VEL], &task.ball_velocity());
    let (paddle, yaw) = task.paddle_pose();
    for i in 0..2 {
        assert!((p[policy_idx::PADDLE_POS][i] - (paddle[i] - PADDLE_HOME[i])).abs() < 1e-6);
    }
    assert!((p[policy_idx::PADDLE_YAW] - yaw).abs() < 1e-6);
    let ball = task.ball_position();
    assert_eq!(&p[6..8], &ball[0..2]);
    assert_eq!(p[12], keeper_y);
    // The paddle velocity is the limited command of the last step.
    let a = scripted_action(5);
    assert!((p[policy_idx::PADDLE_LINVEL][0] - a[0] * soccer_kick::MAX_LINEAR_SPEED).abs() < 1e-3);
    assert!(
        (p[policy_idx::PADDLE_YAW_RATE] - a[5] * soccer_kick::MAX_YAW_RATE).abs() < 1e-2,
        "{} vs {}",
        p[policy_idx::PADDLE_YAW_RATE],
        a[5] * soccer_kick::MAX_YAW_RATE
    );
}

#[test]
fn camera_history_has_stride_two_and_shows_the_keeper_moving() {
    let mut task = SoccerKick::new();
    let moving = KeeperMotion {
        pattern: KeeperPattern::Sine,
        speed: 0.5,
        phase: 0.2,
        pause: 0.0,
    };
    let obs = task.set_state([0.2, 0.05], [0.0; 2], [0.0, 0.0], 0.0, moving);
    let b = &obs.policy[policy_idx::BALL_HISTORY];
    assert!(b[2..].iter().all(|x| *x == 0.0), "the ball lay still");
    let k = &obs.policy[policy_idx::KEEPER_HISTORY];
    let motion = task.keeper_motion();
    let y = |t: f32| motion.state(t).0;
    let dt = soccer_kick::CONTROL_DT;
    assert!((k[0] - y(0.0)).abs() < 1e-6);
    assert!((k[1] - (y(0.0) - y(-2.0 * dt))).abs() < 1e-6);
    assert!((k[2] - (y(-2.0 * dt) - y(-4.0 * dt))).abs() < 1e-6);

    let mut frames = vec![obs.policy[12]];
    for _ in 0..6 {
        let s = task.step(&[0.0; 7]);
        let k = &s.obs.policy[policy_idx::KEEPER_HISTORY];
        frames.push(k[0]);
        let t = frames.len() - 1;
        if t >= 4 {
            assert_eq!(k[1], frames[t] - frames[t - 2]);
            assert_eq!(k[2], frames[t - 2] - frames[t - 4]);
        }
    }
    assert_ne!(frames[0], frames[6], "the keeper should be moving");
}

#[test]
fn keeper_patterns_stay_in_range_and_their_velocity_is_the_derivative() {
    for pattern in KeeperPattern::ALL {
        let m = KeeperMotion {
            pattern,
            speed: 0.6,
            phase: 0.3,
            pause: 0.2,
        };
        let period = m.period();
        let (mut lo, mut hi) = (f32::MAX, f32::MIN);
        let h = 1e-3;
        for i in 0..2000 {
            let t = i as f32 * period / 1000.0 - period / 2.0;
            let (y, v) = m.state(t);
            assert!(y.abs() <= KEEPER_RANGE + 1e-5, "{pattern:?} at {t}: {y}");
            (lo, hi) = (lo.min(y), hi.max(y));
            // Periodic.
            assert!((m.state(t + period).0 - y).abs() < 1e-4, "{pattern:?}");
            // Away from the turns, the velocity is the derivative of the position.
            let fd = (m.state(t + h).0 - m.state(t - h).0) / (2.0 * h);
            if y.abs() < 0.9 * KEEPER_RANGE {
                assert!((fd - v).abs() < 2e-2, "{pattern:?} at {t}: {fd} vs {v}");
            }
        }
        assert!(
            lo < -0.99 * KEEPER_RANGE && hi > 0.99 * KEEPER_RANGE,
            "{pattern:?}"
        );
    }
    // The pausing sweep stands still at the ends; the sweep turns at once.
    let paused = KeeperMotion {
        pattern: KeeperPattern::SweepPause,
        speed: 0.5,
        phase: 0.0,
        pause: 0.3,
    };
    let leg = 2.0 * KEEPER_RANGE / 0.5;
    assert_eq!(paused.state(leg + 0.15), (KEEPER_RANGE, 0.0));
    let sweep = KeeperMotion {
        pattern: KeeperPattern::Sweep,
        ..paused
    };
    assert!(sweep.state(leg + 0.15).1 < 0.0);
}

#[test]
fn the_keeper_body_follows_its_motion() {
    let mut task = SoccerKick::new();
    task.reset(8);
    for _ in 0..20 {
        task.step(&[0.0; 7]);
        let scene = task.scene();
        let keeper = scene.iter().find(|p| p.id == "keeper").unwrap();
        assert!((keeper.position[0] - KEEPER_X).abs() < 1e-5);
        assert!((keeper.position[1] - task.keeper_state().0).abs() < 1e-5);
    }
}

#[test]
fn same_seed_same_trajectory_different_seed_differs() {
    let mut a = SoccerKick::new();
    let mut b = SoccerKick::new();
    let ra = common::assert_seed_determines_episode(&SCRIPT, &mut a, &mut b, 80);
    assert_ne!(a.keeper_motion(), b.keeper_motion());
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
        &mut SoccerKick::new(),
        &mut SoccerKick::new(),
        [0.0, 1.0, 0.0, 0.0, 0.0, -1.0, 0.0],
        [f32::NAN, 5.0, 0.0, 0.0, 0.0, -9.0, 0.0],
    );
}

#[test]
#[should_panic(expected = "expected 7")]
fn wrong_action_length_panics_clearly() {
    let mut task = SoccerKick::new();
    task.step(&[0.0; 3]);
}

#[test]
fn paddle_stays_in_its_workspace() {
    let mut task = SoccerKick::new();
    // The ball out of the way, at the side of the table.
    task.set_state([0.2, 0.28], [0.0; 2], [0.0, 0.0], 0.0, keeper_at(0.0));
    for t in 0..40 {
        let sign = if t < 20 { 1.0 } else { -1.0 };
        task.step(&[sign, -sign, 1.0, 1.0, 1.0, sign, 1.0]);
        let (p, yaw) = task.paddle_pose();
        for i in 0..2 {
            assert!((p[i] - WORKSPACE_CENTRE[i]).abs() <= WORKSPACE_HALF[i] + 1e-5);
        }
        assert!(yaw.abs() <= YAW_LIMIT + 1e-4);
        if t == 19 {
            // Reached the limits and stopped there.
            let (cx, hx) = (WORKSPACE_CENTRE[0], WORKSPACE_HALF[0]);
            let (cy, hy) = (WORKSPACE_CENTRE[1], WORKSPACE_HALF[1]);
            assert!((p[0] - (cx + hx)).abs() < 1e-4, "{p:?}");
            assert!((p[1] - (cy - hy)).abs() < 1e-4, "{p:?}");
            assert!((yaw - YAW_LIMIT).abs() < 1e-3);
        }
    }
}

#[test]
fn detectors_on_ball_positions() {
    let r = BALL_RADIUS;
    assert_eq!(classify_ball([0.2, 0.0, r]), BallRegion::Field);
    assert_eq!(classify_ball([GOAL_X, 0.0, r]), BallRegion::Field);
    assert_eq!(
        classify_ball([GOAL_X + r + 0.001, 0.1, r]),
        BallRegion::Goal
    );
    assert_eq!(
        classify_ball([GOAL_X + r + 0.001, -GOAL_HALF_WIDTH + 0.001, r]),
        BallRegion::Goal
    );
    assert_eq!(
        classify_ball([GOAL_X + r + 0.001, GOAL_HALF_WIDTH + 0.01, r]),
        BallRegion::Wide
    );
    assert_eq!(
        classify_ball([0.2, TABLE_HALF_WIDTH + 0.001, r]),
        BallRegion::Off
    );
    assert_eq!(classify_ball([-0.2, 0.0, r]), BallRegion::Off);
    assert_eq!(classify_ball([0.8, 0.0, r]), BallRegion::Off);
    assert_eq!(classify_ball([0.2, 0.0, -0.001]), BallRegion::Off);
    assert_eq!(classify_ball([f32::NAN, 0.0, r]), BallRegion::Off);
}

#[test]
fn success_fires_when_the_ball_rolls_into_the_goal() {
    let mut task = SoccerKick::new();
    // Keeper at one post, ball rolling into the other half of the goal.
    task.set_state(
        [0.35, 0.0],
        [1.0, 0.2],
        [0.0, 0.0],
        0.0,
        keeper_at(-KEEPER_RANGE),
    );
    let (t, s) = run_still(&mut task, 40).expect("episode should end");
    assert!(s.success && s.terminated && !s.truncated, "{s:?}");
    assert_eq!(s.reward, 1.0);
    assert!(t < 15, "took {t} steps");
    assert!(task.kicked() && !task.blocked());
    let b = task.ball_position();
    assert!(b[0] > GOAL_X + BALL_RADIUS && b[1].abs() < GOAL_HALF_WIDTH);

    // The same ball with the keeper in the way is blocked: a failure.
    let mut task = SoccerKick::new();
    task.set_state([0.35, 0.0], [1.0, 0.2], [0.0, 0.0], 0.0, keeper_at(0.05));
    let (_, s) = run_still(&mut task, 40).expect("episode should end");
    assert!(s.terminated && !s.success, "{s:?}");
    assert_eq!(s.reward, 0.0);
    assert!(task.blocked());
    assert!(task.ball_position()[0] < KEEPER_X);
}

#[test]
fn failure_fires_when_wide_off_the_table_or_stopped() {
    // Wide of the posts.
    let mut task = SoccerKick::new();
    task.set_state([0.35, 0.1], [1.0, 0.3], [0.0, 0.0], 0.0, keeper_at(0.0));
    let (_, s) = run_still(&mut task, 40).expect("episode should end");
    assert!(s.terminated && !s.success);
    assert_eq!(classify_ball(task.ball_position()), BallRegion::Wide);

    // Off the side of the table.
    let mut task = SoccerKick::new();
    task.set_state([0.3, -0.2], [0.0, -0.8], [0.0, 0.0], 0.0, keeper_at(0.0));
    let (t, s) = run_still(&mut task, 60).expect("episode should end");
    assert!(s.terminated && !s.success);
    assert!(t < 20, "took {t} steps");

    // Kicked, then caught by the paddle moving along in front of it and slowing down: stopped.
    let mut task = SoccerKick::new();
    task.set_state([0.1, 0.0], [0.4, 0.0], [0.2, 0.0], 0.0, keeper_at(0.0));
    let mut ended = None;
    for t in 0..60 {
        let v = if t < 10 {
            0.35
        } else {
            (0.35 - 0.03 * (t - 10) as f32).max(0.0)
        };
        let s = task.step(&[v, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        if s.done() {
            ended = Some(s);
            break;
        }
    }
    let s = ended.expect("episode should end");
    assert!(s.terminated && !s.success, "{s:?}");
    assert!(task.kicked() && !task.blocked());
    let v = task.ball_velocity();
    assert!(v[0].hypot(v[1]) < soccer_kick::STOPPED_SPEED);
}

#[test]
fn timeout_truncates() {
    let mut task = SoccerKick::new();
    let max = task.spec().max_episode_steps;
    // Nobody kicks: the ball lies still until the time limit.
    task.reset(2);
    let (t, s) = run_still(&mut task, max + 5).expect("episode should end");
    assert_eq!(t + 1, max);
    assert!(s.truncated && !s.terminated && !s.success);
    assert!(!task.kicked());
}

#[test]
fn scene_shows_every_body() {
    let mut task = SoccerKick::new();
    let scene = common::scene_after_a_step(
        &SCRIPT,
        &mut task,
        &[
            "table",
            "goal_line",
            "post_left",
            "post_right",
            "keeper",
            "paddle",
            "ball",
        ],
    );
    let ball = scene.iter().find(|p| p.id == "ball").unwrap();
    assert_eq!(ball.position, task.ball_position());
    let paddle = scene.iter().find(|p| p.id == "paddle").unwrap();
    let (p, _) = task.paddle_pose();
    assert_eq!(&paddle.position[..2], &p[..]);
}

#[test]
fn demonstrator_succeeds_without_delay_and_degrades_with_delay() {
    let d0 = run_demonstrator(0, 0..100);
    let d5 = run_demonstrator(5, 0..100);
    common::assert_delay_degrades(&d0, &d5, 5, 100, 90, 25);
    assert_eq!(d0.successes + d0.failures + d0.timeouts, 100);
    assert!(
        d5.successes >= 5,
        "delay 5 should still succeed sometimes: {d5:?}"
    );
    // Episodes are short: set up, wait for the keeper, kick.
    assert!(d0.mean_length < 80.0, "{d0:?}");
}

#[test]
fn predicting_the_keeper_ahead_solves_the_delayed_task() {
    // The delayed task is not impossible: predicting the keeper 5 steps further ahead (what a
    // delay-aware policy must learn) recovers the kick's timing.
    let ahead = KickGains {
        lead_steps: 5,
        ..KickGains::default()
    };
    let d5 = run_demonstrator_with(&SoccerKickConfig::default(), &ahead, 5, 0..100);
    println!("lead 5, delay 5: {d5:?}");
    assert!(d5.successes >= 80, "{d5:?}");
}

#[test]
fn demonstrator_is_deterministic_and_resets() {
    common::assert_demonstrator_deterministic(
        &mut SoccerKick::new(),
        &mut SoccerKickDemonstrator::default(),
    );
}
