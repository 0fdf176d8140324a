//! The user's path through the `rtexpo` command line: demos -> pretrain -> eval, and the errors
//! a user gets for damaged inputs.

use rtexpo_tests::{SMALL, Scratch, ok, one_line_error, rtexpo};

#[test]
fn demos_pretrain_eval_pipeline() {
    let dir = Scratch::new("pipeline");
    let cfg = dir.path("small.toml");
    std::fs::write(&cfg, SMALL).unwrap();
    let (cfg, demos, ckpt) = (
        cfg.to_str().unwrap(),
        dir.path("demos.mcap"),
        dir.path("p.ckpt"),
    );
    let (demos, ckpt) = (demos.to_str().unwrap(), ckpt.to_str().unwrap());

    let out = ok(rtexpo(&[
        "demos",
        "--task",
        "ball_balance",
        "--out",
        demos,
        "--config",
        cfg,
    ]));
    assert!(out.contains("6 episodes"), "{out}");
    assert!(
        !dir.path("demos.mcap.part").exists(),
        "finished file renamed"
    );

    let out = ok(rtexpo(&[
        "pretrain",
        "--task",
        "ball_balance",
        "--demos",
        demos,
        "--out",
        ckpt,
        "--config",
        cfg,
    ]));
    assert!(out.contains("40 steps"), "{out}");

    let out = ok(rtexpo(&[
        "eval",
        "--task",
        "ball_balance",
        "--checkpoint",
        ckpt,
        "--delay",
        "0,5",
        "--exec-horizon",
        "8",
        "--mode",
        "naive,rtc-guided,rtc-prefix",
        "--episodes",
        "2",
        "--seed",
        "7",
        "--json",
    ]));
    let cells: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).expect("JSON line"))
        .collect();
    assert_eq!(cells.len(), 6);
    for c in &cells {
        for key in [
            "task",
            "mode",
            "delay",
            "exec_horizon",
            "episodes",
            "successes",
            "success_rate",
        ] {
            assert!(c.get(key).is_some(), "missing {key}: {c}");
        }
        assert_eq!(c["episodes"], 2);
        assert_eq!(c["task"], "ball_balance");
    }

    // A damaged checkpoint: one line naming the file and the problem.
    let bytes = std::fs::read(ckpt).unwrap();
    let bad = dir.path("bad.ckpt");
    std::fs::write(&bad, &bytes[..bytes.len() - 10]).unwrap();
    let bad = bad.to_str().unwrap();
    let err = one_line_error(rtexpo(&[
        "eval",
        "--task",
        "ball_balance",
        "--checkpoint",
        bad,
        "--episodes",
        "1",
    ]));
    assert!(err.contains(bad) && err.contains("truncated"), "{err}");

    // A truncated demonstration file.
    let demo_bytes = std::fs::read(demos).unwrap();
    let cut = dir.path("cut.mcap");
    std::fs::write(&cut, &demo_bytes[..demo_bytes.len() / 2]).unwrap();
    let cut = cut.to_str().unwrap();
    let err = one_line_error(rtexpo(&[
        "pretrain",
        "--task",
        "ball_balance",
        "--demos",
        cut,
        "--out",
        bad,
        "--config",
        cfg,
    ]));
    assert!(
        err.contains(cut) && err.contains("not a valid MCAP file"),
        "{err}"
    );
}

#[test]
fn malformed_config_is_one_line_naming_file_line_and_field() {
    let dir = Scratch::new("badcfg");
    let cfg = dir.path("bad.toml");
    std::fs::write(&cfg, "task = \"ball_balance\"\n[pretrain]\nstepz = 10\n").unwrap();
    let cfg = cfg.to_str().unwrap();
    let out = dir.path("d.mcap");
    let err = one_line_error(rtexpo(&[
        "demos",
        "--task",
        "ball_balance",
        "--out",
        out.to_str().unwrap(),
        "--config",
        cfg,
    ]));
    assert!(
        err.contains(&format!("{cfg}:3")) && err.contains("stepz"),
        "{err}"
    );
}

#[test]
fn unknown_task_and_mode_are_clear_errors() {
    let err = one_line_error(rtexpo(&[
        "rollout",
        "--task",
        "juggling",
        "--episodes",
        "1",
    ]));
    assert!(
        err.contains("unknown task 'juggling'") && err.contains("ball_balance"),
        "{err}"
    );
    let out = rtexpo(&["eval", "--checkpoint", "x", "--mode", "fast"]);
    assert_eq!(out.status.code(), Some(2), "clap usage error");
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown mode 'fast'"));
}

#[test]
fn rollout_json_reports_rates_and_lengths() {
    let out = ok(rtexpo(&[
        "rollout",
        "--task",
        "ball_balance",
        "--policy",
        "zero",
        "--episodes",
        "5",
        "--seed",
        "3",
        "--json",
    ]));
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    for key in [
        "success_rate",
        "failure_rate",
        "timeout_rate",
        "mean_length",
        "mean_failure_length",
    ] {
        assert!(v.get(key).is_some(), "missing {key}: {v}");
    }
    let rates = v["success_rate"].as_f64().unwrap()
        + v["failure_rate"].as_f64().unwrap()
        + v["timeout_rate"].as_f64().unwrap();
    assert!((rates - 1.0).abs() < 1e-9);
}

/// More actors than a run's services are sized for: one line naming the limit, before anything
/// starts (64 actors fit: `shared/ipc/tests/footprint.rs` opens every service for them).
#[test]
fn more_actors_than_a_run_holds_is_refused_in_one_line() {
    let dir = Scratch::new("toomany");
    let (ckpt, demos) = (dir.path("none.ckpt"), dir.path("none.mcap"));
    let (ckpt, demos) = (ckpt.to_str().unwrap(), demos.to_str().unwrap());
    let err = one_line_error(rtexpo(&[
        "train",
        "--checkpoint",
        ckpt,
        "--demos",
        demos,
        "--actors",
        "65",
    ]));
    assert!(err.contains("--actors 65: at most 64"), "{err}");
}
