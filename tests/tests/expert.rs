//! `rtexpo expert` (PPO on a Kinetix level, real rapier2d simulation and real gradient steps)
//! and `rtexpo demos --expert`: a short run saves its state, `--resume` goes on from it with
//! the next update number, the expert's demonstrations are an MCAP file, and bad inputs are
//! refused in one line.

use rtexpo_tests::{Scratch, ok, one_line_error, rtexpo};
use serde_json::Value;

const TASK: &str = "kinetix/h17_unicycle";

/// A PPO setting small enough for a test: 8 environments x 32 steps an update, evaluated
/// every update on 2 episodes.
const TINY: &str = r#"
task = "kinetix"
[expert]
envs = 8
rollout_steps = 32
minibatches = 2
epochs = 2
hidden = [16, 16]
eval_every = 1
eval_episodes = 2
"#;

fn progress(dir: &str) -> Vec<Value> {
    std::fs::read_to_string(format!("{dir}/progress.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn an_expert_trains_resumes_and_demonstrates() {
    let dir = Scratch::new("expert");
    let cfg = dir.path("tiny.toml");
    std::fs::write(&cfg, TINY).unwrap();
    let (cfg, out) = (cfg.to_str().unwrap(), dir.path("expert"));
    let out = out.to_str().unwrap();
    let run = |steps: &str, resume: bool| {
        let mut args = vec![
            "expert",
            "--task",
            TASK,
            "--config",
            cfg,
            "--out",
            out,
            "--env-steps",
            steps,
            "--json",
        ];
        if resume {
            args.push("--resume");
        }
        rtexpo(&args)
    };
    let first: Value = serde_json::from_str(ok(run("512", false)).trim()).unwrap();
    assert_eq!(first["updates"], 2, "{first}");
    assert_eq!(first["env_steps"], 512, "{first}");
    assert_eq!(first["stopped"], "budget", "{first}");
    let rows = progress(out);
    assert_eq!(rows.len(), 2);
    for r in &rows {
        assert!(r["eval_successes"].as_u64().unwrap() <= 2, "{r}");
        assert!(r["value_loss"].as_f64().unwrap().is_finite(), "{r}");
    }
    // A second start without --resume would lose the first: refused.
    let e = one_line_error(run("1024", false));
    assert!(e.contains("--resume"), "{e}");
    let second: Value = serde_json::from_str(ok(run("1024", true)).trim()).unwrap();
    assert_eq!(second["updates"], 4, "{second}");
    let updates: Vec<u64> = progress(out)
        .iter()
        .map(|r| r["update"].as_u64().unwrap())
        .collect();
    assert_eq!(
        updates,
        vec![1, 2, 3, 4],
        "numbering goes on from the saved state"
    );

    let state = format!("{out}/expert.state");
    let demos = dir.path("demos.mcap");
    let demos = demos.to_str().unwrap();
    let line = ok(rtexpo(&[
        "demos",
        "--task",
        TASK,
        "--expert",
        &state,
        "--episodes",
        "2",
        "--out",
        demos,
    ]));
    assert!(line.contains("2 episodes"), "{line}");
    let (_, episodes) = rtexpo_rollout::episodes::read_episodes(demos.as_ref()).unwrap();
    assert_eq!(episodes.len(), 2);
    assert!(episodes.iter().all(|e| !e.actions.is_empty()));

    // The expert of another task, and a corrupt state file: one line each.
    let e = one_line_error(rtexpo(&[
        "demos",
        "--task",
        "kinetix/car_launch",
        "--expert",
        &state,
        "--episodes",
        "1",
        "--out",
        demos,
    ]));
    assert!(e.contains("h17_unicycle"), "{e}");
    let mut bytes = std::fs::read(&state).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0xff;
    let bad = dir.path("bad.state");
    std::fs::write(&bad, bytes).unwrap();
    one_line_error(rtexpo(&[
        "demos",
        "--task",
        TASK,
        "--expert",
        bad.to_str().unwrap(),
        "--episodes",
        "1",
        "--out",
        demos,
    ]));
}
