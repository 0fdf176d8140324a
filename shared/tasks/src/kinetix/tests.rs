use super::level::{Geometry, NUM_SHAPES, Role, parse_level};
use super::planner::Planner;
use super::*;
use crate::Demonstrator;

fn levels() -> impl Iterator<Item = &'static str> {
    LEVELS.iter().map(|(n, _)| *n)
}

fn shapes_with(level: &Level, role: Role) -> Vec<usize> {
    (0..NUM_SHAPES)
        .filter(|&i| level.shapes[i].active && level.shapes[i].role == role)
        .collect()
}

#[test]
fn every_level_loads_in_both_layouts() {
    let mut versions = (0, 0);
    for (name, text) in LEVELS {
        let level = load_level(name).unwrap();
        assert_eq!(level.shapes.len(), NUM_SHAPES);
        assert!(
            !shapes_with(&level, Role::Green).is_empty(),
            "{name}: no green shape"
        );
        assert!(
            !shapes_with(&level, Role::Blue).is_empty(),
            "{name}: no blue shape"
        );
        let mut task = KinetixTask::new(name).unwrap();
        let obs = task.reset(0);
        assert_eq!(obs.policy.len(), 679, "{name}");
        assert_eq!(obs.critic.len(), CRITIC_OBS_DIM, "{name}");
        assert!(obs.policy.iter().all(|x| x.is_finite() && x.abs() <= 10.0));
        assert!(
            task.spec().action_mask.contains(&1.0),
            "{name}: no actuator"
        );
        if text.contains("\"version\"") {
            versions.0 += 1;
        } else {
            versions.1 += 1;
        }
    }
    assert_eq!(versions, (5, 5), "five levels of each layout");
}

#[test]
fn observation_features_follow_kinetix() {
    let task = KinetixTask::new("car_launch").unwrap();
    let obs = task.observe().policy;
    let level = &task.world().level;
    // Polygon slot 0 (the floor): position, then role one-hot at 8..12 (red = 3).
    let floor = &level.shapes[0];
    assert_eq!(&obs[0..2], &floor.position);
    assert_eq!(&obs[8..12], &[0.0, 0.0, 0.0, 1.0]);
    // The second observed polygon is slot 4 (walls and ceiling are left out).
    assert_eq!(&obs[26..28], &level.shapes[4].position);
    // Joint 0: active, revolute, one-hot of b then a after the 22 joint features.
    let j0 = 9 * obs::POLYGON_FEATURES + 4 * obs::CIRCLE_FEATURES;
    assert_eq!(&obs[j0..j0 + 2], &[1.0, 0.0]);
    let j = &level.joints[0];
    assert_eq!(obs[j0 + 22 + j.b], 1.0);
    assert_eq!(obs[j0 + 22 + NUM_SHAPES + j.a], 1.0);
    assert!((obs.last().unwrap() + 0.981).abs() < 1e-6);
}

/// Highest and lowest point of a shape relative to its position (unrotated).
fn extent(geometry: &Geometry) -> (f32, f32) {
    match geometry {
        Geometry::Circle { radius } => (*radius, -*radius),
        Geometry::Polygon(vs) => vs.iter().fold((f32::MIN, f32::MAX), |(hi, lo), v| {
            (hi.max(v[1]), lo.min(v[1]))
        }),
    }
}

/// Sets green shape `g` down on the top edge of shape `target` (1 cm into it) and takes one
/// zero-action step.
fn touch(name: &str, g: usize, target: usize) -> Step {
    let mut task = KinetixTask::new(name).unwrap();
    task.set_action_noise(0.0);
    task.reset(0);
    let level = task.world().level.clone();
    let pose = task.world().pose(target).unwrap();
    let top = pose.translation.y + extent(&level.shapes[target].geometry).0;
    let bottom = extent(&level.shapes[g].geometry).1;
    task.world_mut()
        .place(g, [pose.translation.x, top - 0.01 - bottom]);
    task.step(&[0.0; ACTION_DIM])
}

#[test]
fn success_and_failure_fire_on_every_level() {
    let mut failures_checked = 0;
    for name in levels() {
        let level = load_level(name).unwrap();
        let g = shapes_with(&level, Role::Green)[0];
        let blue = shapes_with(&level, Role::Blue)[0];
        let step = touch(name, g, blue);
        assert!(
            step.success && step.terminated && step.reward == 1.0,
            "{name}: green onto blue: {step:?}"
        );
        if let Some(&red) = shapes_with(&level, Role::Red).first() {
            let step = touch(name, g, red);
            assert!(
                step.terminated && !step.success && step.reward == 0.0,
                "{name}: green onto red"
            );
            failures_checked += 1;
        }
    }
    assert!(
        failures_checked >= 9,
        "only {failures_checked} levels have red"
    );
}

#[test]
fn same_seed_same_trajectory() {
    let run = |seed: u64| {
        let mut task = KinetixTask::new("mjc_half_cheetah").unwrap();
        task.reset(seed);
        let mut obs = Vec::new();
        for t in 0..60 {
            let a = [
                (t as f32 * 0.3).sin(),
                -0.5,
                0.7,
                (t as f32 * 0.1).cos(),
                0.2,
                0.9,
            ];
            obs.push(task.step(&a).obs.critic);
        }
        obs
    };
    assert_eq!(run(7), run(7));
    assert_ne!(run(7), run(8), "the action noise depends on the seed");
}

#[test]
fn state_round_trips_and_fixed_joints_hold() {
    let mut task = KinetixTask::new("mjc_half_cheetah").unwrap();
    task.reset(0);
    for _ in 0..30 {
        task.step(&[1.0, -1.0, 1.0, -1.0, 0.0, 0.0]);
    }
    let state = task.world().state();
    let mut copy = KinetixWorld::new(task.world().level.clone());
    copy.set_state(&state);
    assert_eq!(copy.state(), state);
    let fixed = task
        .world()
        .level
        .joints
        .iter()
        .position(|j| j.active && j.is_fixed)
        .unwrap();
    let drift = task.world().relative_rotation(fixed).abs();
    assert!(drift < 0.05, "fixed joint drifted {drift} rad");
}

fn broken(edit: impl FnOnce(&mut serde_json::Value)) -> String {
    let text = LEVELS.iter().find(|(n, _)| *n == "car_launch").unwrap().1;
    let mut v: serde_json::Value = serde_json::from_str(text).unwrap();
    edit(&mut v);
    let err = parse_level(&v.to_string(), "car_launch.json", "car_launch").unwrap_err();
    format!("{err:#}")
}

#[test]
fn bad_level_files_name_the_file_and_field() {
    let missing = broken(|v| {
        v["env_state"]["polygon"][3]
            .as_object_mut()
            .unwrap()
            .remove("density");
    });
    assert_eq!(
        missing,
        "level car_launch.json: env_state.polygon[3].density: missing"
    );
    let wrong = broken(|v| v["env_state"]["circle"][1]["radius"] = "big".into());
    assert!(
        wrong.starts_with("level car_launch.json: env_state.circle[1].radius: expected a number"),
        "{wrong}"
    );
    let index = broken(|v| v["env_state"]["joint"][0]["a_index"] = 40.into());
    assert!(
        index.contains("env_state.joint[0].a_index: expected an integer in 0..16"),
        "{index}"
    );
    let short = broken(|v| {
        v["env_state"]["thruster"]
            .as_array_mut()
            .unwrap()
            .truncate(1);
    });
    assert!(short.contains("env_state.thruster[1]: missing"), "{short}");
    for e in [missing, wrong, index, short] {
        assert!(!e.contains('\n'));
    }
    let not_json = parse_level("{", "x.json", "x").unwrap_err().to_string();
    assert!(not_json.starts_with("level x.json: not JSON"), "{not_json}");
}

#[test]
fn planner_lands_the_lunar_lander() {
    let mut task = KinetixTask::new("hard_lunar_lander").unwrap();
    let mut planner = Planner::new(task.world().level.clone());
    let mut successes = 0;
    for seed in 0..3 {
        planner.reset();
        let mut obs = task.reset(seed);
        loop {
            let step = task.step(&planner.act(&obs));
            if step.done() {
                successes += step.success as usize;
                break;
            }
            obs = step.obs;
        }
    }
    assert!(successes >= 2, "{successes}/3");
}

#[test]
fn planner_keeps_a_proposal_within_its_margin_and_replaces_a_bad_one() {
    use super::planner::PlannerParams;
    let mut task = KinetixTask::new("hard_lunar_lander").unwrap();
    let level = task.world().level.clone();
    let obs = task.reset(0);
    // A chunk of 8 steps that alternates between two actions, knot by knot (knot 4).
    let mut chunk = Vec::new();
    for t in 0..8 {
        let a: [f32; 6] = if t < 4 {
            [0.5, -0.5, 0.25, 0.0, 0.5, 0.5]
        } else {
            [-0.5, 0.5, 0.0, 0.25, 0.0, 1.0]
        };
        chunk.extend(a);
    }
    let mask = super::action_mask(&level);
    let masked = |a: &[f32]| {
        a.iter()
            .zip(&mask)
            .map(|(x, m)| x * m)
            .collect::<Vec<f32>>()
    };
    // With a margin no plan can beat, the label is the proposal (masked to the level's
    // bindings), knot by knot.
    let params = PlannerParams {
        proposal_margin: 1e9,
        ..PlannerParams::for_level("hard_lunar_lander")
    };
    let mut planner = Planner::with_params(level.clone(), params);
    planner.reset();
    planner.propose(&chunk);
    assert_eq!(planner.act(&obs), masked(&chunk[..6]));
    let plan = planner.plan_actions();
    assert_eq!(plan[4].to_vec(), masked(&chunk[24..30]));
    // With a margin every plan beats, the proposal is not kept.
    let params = PlannerParams {
        proposal_margin: -1e9,
        ..params
    };
    let mut planner = Planner::with_params(level, params);
    planner.reset();
    planner.propose(&chunk);
    assert_ne!(planner.act(&obs), masked(&chunk[..6]));
}

#[test]
fn a_restored_critic_observation_is_the_state_it_recorded() {
    for name in ["car_launch", "h17_unicycle", "grasp_easy"] {
        let mut task = KinetixTask::new(name).unwrap();
        task.reset(3);
        let mut recorded = None;
        for t in 0..40 {
            let a = [0.5, -0.3, 0.2, 0.0, 0.4, 0.1];
            let step = task.step(&a);
            if step.done() {
                break;
            }
            if t == 20 {
                recorded = Some(step.obs);
            }
        }
        let recorded = recorded.expect("20 steps without an end");
        let mut other = KinetixTask::new(name).unwrap();
        other.reset(9);
        let restored = other.restore(&recorded.critic).expect("restorable");
        for (i, (a, b)) in restored.critic.iter().zip(&recorded.critic).enumerate() {
            assert!((a - b).abs() < 1e-4, "{name}: value {i}: {a} against {b}");
        }
        assert_eq!(other.goal_distance(), {
            let mut t = KinetixTask::new(name).unwrap();
            t.reset(0);
            t.restore(&recorded.critic);
            t.goal_distance()
        });
        assert!(
            other.restore(&recorded.policy).is_none(),
            "{name}: a short vector is refused"
        );
    }
}
