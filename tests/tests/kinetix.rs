//! The Kinetix levels through the command line: demos -> pretrain -> eval -> render on one
//! level, the rollout sanity tool, and a damaged level name.

use rtexpo_tests::{Scratch, ok, one_line_error, rtexpo};

/// A small model and budget for `kinetix/<level>` (the family's config).
const SMALL_KINETIX: &str = r#"
task = "kinetix"
[chunk]
horizon = 8
exec_horizon = 4
delay = 4
max_prefix = 4
flow_steps = 4
[model]
channel_dim = 32
channel_hidden_dim = 64
token_hidden_dim = 16
num_blocks = 2
[demos]
episodes = 3
[pretrain]
steps = 20
batch_size = 16
success_only = false
[pretrain.optimizer]
warmup_steps = 5
"#;

fn is_png(path: &std::path::Path) -> bool {
    std::fs::read(path).is_ok_and(|b| b.len() > 1000 && b.starts_with(b"\x89PNG\r\n\x1a\n"))
}

#[test]
fn kinetix_level_demos_pretrain_eval_render() {
    let dir = Scratch::new("kinetix");
    let cfg = dir.path("small.toml");
    std::fs::write(&cfg, SMALL_KINETIX).unwrap();
    let (cfg, demos, ckpt) = (
        cfg.to_str().unwrap(),
        dir.path("d.mcap"),
        dir.path("p.ckpt"),
    );
    let (demos, ckpt) = (demos.to_str().unwrap(), ckpt.to_str().unwrap());
    let task = "kinetix/hard_lunar_lander";

    let out = ok(rtexpo(&[
        "demos", "--task", task, "--out", demos, "--config", cfg,
    ]));
    assert!(out.contains("3 episodes"), "{out}");
    let out = ok(rtexpo(&[
        "pretrain", "--task", task, "--demos", demos, "--out", ckpt, "--config", cfg,
    ]));
    assert!(out.contains("20 steps"), "{out}");
    let out = ok(rtexpo(&[
        "eval",
        "--task",
        task,
        "--checkpoint",
        ckpt,
        "--delay",
        "0,4",
        "--mode",
        "naive,rtc-prefix",
        "--episodes",
        "2",
        "--json",
    ]));
    let cells: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(cells.len(), 4, "{out}");
    assert!(
        cells.iter().all(|c| c["exec_horizon"] == 4),
        "C from the task config: {out}"
    );

    for (name, extra) in [("demo.png", None), ("policy.png", Some(ckpt))] {
        let png = dir.path(name);
        let mut args = vec!["render", "--task", task, "--frames", "4", "--out"];
        args.push(png.to_str().unwrap());
        if let Some(c) = extra {
            args.extend(["--checkpoint", c]);
        }
        let out = ok(rtexpo(&args));
        assert!(out.contains("4 frames"), "{out}");
        assert!(is_png(&png), "{name} is a PNG");
    }
}

#[test]
fn rollout_runs_open_loop_policies_on_a_level() {
    for policy in ["zero", "random", "constant:0,0,0,0,0.6,0.6"] {
        let out = ok(rtexpo(&[
            "rollout",
            "--task",
            "kinetix/hard_lunar_lander",
            "--policy",
            policy,
            "--episodes",
            "3",
            "--json",
        ]));
        let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
        let rates = v["success_rate"].as_f64().unwrap()
            + v["failure_rate"].as_f64().unwrap()
            + v["timeout_rate"].as_f64().unwrap();
        assert!((rates - 1.0).abs() < 1e-9, "{v}");
        assert!(v["mean_length"].as_f64().unwrap() > 0.0);
    }
    let err = one_line_error(rtexpo(&[
        "rollout",
        "--task",
        "kinetix/moon_base",
        "--episodes",
        "1",
    ]));
    assert!(
        err.contains("unknown Kinetix level 'moon_base'") && err.contains("car_launch"),
        "{err}"
    );
    let err = one_line_error(rtexpo(&[
        "rollout",
        "--task",
        "kinetix/car_launch",
        "--policy",
        "constant:1,2",
        "--episodes",
        "1",
    ]));
    assert!(err.contains("6 action dims"), "{err}");
}

#[test]
fn a_level_file_with_a_bad_field_is_one_line_naming_file_and_field() {
    let dir = Scratch::new("kinetix-file");
    let good = include_str!("../../shared/tasks/levels/kinetix/h17_unicycle.json");
    let file = dir.path("unicycle.json");
    std::fs::write(&file, good).unwrap();
    let task = format!("kinetix/{}", file.display());
    ok(rtexpo(&[
        "rollout",
        "--task",
        &task,
        "--policy",
        "zero",
        "--episodes",
        "1",
    ]));

    let mut v: serde_json::Value = serde_json::from_str(good).unwrap();
    v["env_state"]["joint"][1]["is_fixed_joint"] = "yes".into();
    std::fs::write(&file, v.to_string()).unwrap();
    let err = one_line_error(rtexpo(&["rollout", "--task", &task, "--episodes", "1"]));
    assert!(
        err.contains(&format!("level {}", file.display()))
            && err.contains("env_state.joint[1].is_fixed_joint: expected a bool"),
        "{err}"
    );
}

/// A chunk sampled from the checkpoint at `path` from fixed noise, for comparing weights.
fn chunk_of(path: &str) -> Vec<f32> {
    use rand::SeedableRng;
    let (_, policy) =
        rtexpo_nets::checkpoint::load(path.as_ref(), &rtexpo_nets::device::inference()).unwrap();
    let obs = vec![0.1; policy.config.obs_dim];
    let noise = vec![0.5; policy.horizon() * policy.action_dim()];
    let req = rtexpo_nets::ChunkRequest {
        obs: &obs,
        prefix: &[],
        n: 1,
        noise: Some(&noise),
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    policy.sample(&[req], &mut rng).unwrap().remove(0).actions
}

#[test]
fn dagger_round_relabels_and_pretraining_resumes_exactly() {
    let dir = Scratch::new("kinetix-dagger");
    let cfg = dir.path("small.toml");
    std::fs::write(&cfg, SMALL_KINETIX).unwrap();
    let cfg = cfg.to_str().unwrap();
    let p = |name: &str| dir.path(name).to_str().unwrap().to_string();
    let (demos, ckpt, relabelled) = (p("d.mcap"), p("p.ckpt"), p("r.mcap"));
    let task = "kinetix/hard_lunar_lander";
    ok(rtexpo(&[
        "demos", "--task", task, "--out", &demos, "--config", cfg,
    ]));
    ok(rtexpo(&[
        "pretrain", "--task", task, "--demos", &demos, "--out", &ckpt, "--config", cfg,
    ]));

    // One DAgger round: the policy acts (no expert chunks), the planner labels every step.
    let out = ok(rtexpo(&[
        "demos",
        "--task",
        task,
        "--relabel",
        &ckpt,
        "--propose",
        "--expert-share",
        "0",
        "--episodes",
        "2",
        "--out",
        &relabelled,
        "--config",
        cfg,
    ]));
    assert!(
        out.contains("2 episodes") && out.contains("relabelled"),
        "{out}"
    );
    let (_, episodes) = rtexpo_rollout::episodes::read_episodes(relabelled.as_ref()).unwrap();
    let steps: usize = episodes.iter().map(|e| e.len()).sum();
    let differ = episodes
        .iter()
        .flat_map(|e| e.intended.iter().zip(&e.actions))
        .filter(|(label, executed)| label != executed)
        .count();
    assert!(
        differ * 2 > steps,
        "the policy's actions are executed, the planner's recorded: {differ} of {steps} differ"
    );

    // BC on demos and relabelled data from the policy, 20 steps straight or 10 and then
    // resumed to 20: the same weights.
    let run = |out: &str, steps: &str, resume: bool| {
        let mut args = vec![
            "pretrain",
            "--task",
            task,
            "--demos",
            &demos,
            "--relabelled",
            &relabelled,
            "--init",
            &ckpt,
            "--out",
            out,
            "--steps",
            steps,
            "--save-every",
            "4",
            "--config",
            cfg,
        ];
        if resume {
            args.push("--resume");
        }
        ok(rtexpo(&args))
    };
    let (straight, split) = (p("straight.ckpt"), p("split.ckpt"));
    run(&straight, "20", false);
    run(&split, "10", true);
    let out = run(&split, "20", true);
    assert!(out.contains("20 steps"), "{out}");
    assert_eq!(chunk_of(&straight), chunk_of(&split));
    assert_ne!(chunk_of(&straight), chunk_of(&ckpt), "the round trained");

    // A state saved for other data is refused in one line.
    let err = one_line_error(rtexpo(&[
        "pretrain", "--task", task, "--demos", &demos, "--out", &split, "--config", cfg, "--resume",
    ]));
    assert!(
        err.contains("split.ckpt.state") && err.contains("other data"),
        "{err}"
    );
}
