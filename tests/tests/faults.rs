//! Faults on real runs (`rtexpo fault`, the supervisor of `rtexpo train`): each of the three
//! processes is SIGKILLed mid-run and restarted, and the counts come out whole: every
//! transition an actor sent is in the learner's replay log on disk exactly once, and no process
//! but the killed one exits non-zero. A killed learner resumes from its checkpoint and its
//! replay log: the same replay, and the update calls (weights versions) go on from where its
//! checkpoint left them, with no call number skipped or repeated.

use std::collections::BTreeSet;
use std::path::Path;

use rtexpo_tests::{Scratch, launcher_inputs, ok, rtexpo};
use serde_json::Value;

/// `rtexpo fault` on the tiny config, chunk-delay timeline: its rows by scenario, and the
/// folder of the runs.
fn fault_rows(dir: &Scratch, scenarios: &str) -> (Vec<Value>, String) {
    fault_rows_with(dir, scenarios, "", 1500)
}

/// [`fault_rows`] with `rl_lines` added to the config's `[rl]` table (its last), over
/// `env_steps` environment steps.
fn fault_rows_with(
    dir: &Scratch,
    scenarios: &str,
    rl_lines: &str,
    env_steps: u64,
) -> (Vec<Value>, String) {
    let (cfg, demos, ckpt, _) = launcher_inputs(dir);
    if !rl_lines.is_empty() {
        let text = std::fs::read_to_string(&cfg).unwrap();
        std::fs::write(&cfg, format!("{text}{rl_lines}\n")).unwrap();
    }
    let out = dir.path("fault").to_str().unwrap().to_string();
    let stdout = ok(rtexpo(&[
        "fault",
        "--config",
        &cfg,
        "--checkpoint",
        &ckpt,
        "--demos",
        &demos,
        "--latency",
        "chunk-delay",
        "--scenario",
        scenarios,
        "--env-steps",
        &env_steps.to_string(),
        "--final-eval-episodes",
        "2",
        "--fault-after-episodes",
        "3",
        "--fault-delay-ms",
        "100",
        "--out",
        &out,
        "--json",
    ]));
    let v: Value = serde_json::from_str(stdout.trim()).expect("one JSON line");
    (v["rows"].as_array().unwrap().clone(), out)
}

fn u(v: &Value, k: &str) -> u64 {
    v[k].as_u64().unwrap_or_else(|| panic!("{k} in {v}"))
}

/// A row's process exits, `name#incarnation=status` each.
fn exits(row: &Value) -> Vec<&str> {
    row["exits"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e.as_str().unwrap())
        .collect()
}

/// Nothing lost, nothing duplicated, only the killed process exited non-zero.
fn assert_whole(row: &Value) {
    assert!(row["error"].is_null(), "{row}");
    assert!(u(row, "transitions_sent") > 0, "{row}");
    assert_eq!(u(row, "transitions_lost"), 0, "{row}");
    assert_eq!(u(row, "transitions_duplicated"), 0, "{row}");
    assert_eq!(
        u(row, "transitions_stored"),
        u(row, "transitions_sent"),
        "{row}"
    );
    assert_eq!(u(row, "unexpected_exits"), 0, "{row}");
}

#[test]
fn each_process_killed_mid_run_is_restarted_and_nothing_is_lost_or_duplicated() {
    let dir = Scratch::new("faultkill");
    let (rows, _) = fault_rows(&dir, "kill-server,kill-actor");
    assert_eq!(rows.len(), 2);
    for row in &rows {
        assert_whole(row);
        let exits = exits(row);
        let killed = if row["scenario"] == "kill-server" {
            "server"
        } else {
            "actor0"
        };
        assert!(
            exits.contains(&format!("{killed}#0=signal 9 (killed)").as_str())
                && exits.contains(&format!("{killed}#1=0").as_str()),
            "killed once, restarted once, then exited 0: {row}"
        );
        let detect = row["detect_s"].as_f64().expect("detected");
        let recover = row["recover_s"].as_f64().expect("recovered");
        assert!(detect < 1.0 && recover < 10.0, "{row}");
    }
    let server = &rows[0];
    let fresh = server["after_restart_s"].as_f64().unwrap();
    assert!(
        fresh < 2.0,
        "fresh chunks within 2 s of the restart: {server}"
    );
}

#[test]
fn a_killed_server_of_two_leaves_its_actor_to_the_other_and_nothing_is_lost() {
    let dir = Scratch::new("faultkill2");
    // The actor never waits for the learner at an episode end: its requests go on every chunk,
    // so one is sent while server 0 is gone (waiting on a slow learner, the actor could miss
    // the whole outage and meet the restarted server 0, and the failover would not be tested).
    // Not waiting, two actors go through 1500 steps of the tiny config in about 0.2 s, before
    // the kill (3 episodes and 100 ms, read at the supervisor's ticks) strikes: the run is ten
    // times longer so that the kill finds them acting.
    let (rows, _) = fault_rows_with(&dir, "kill-server-of-2", "sync_slack = 1000000", 20000);
    let row = &rows[0];
    assert_whole(row);
    let exits = exits(row);
    assert!(
        exits.contains(&"server0#0=signal 9 (killed)") && exits.contains(&"server1#0=0"),
        "server 0 killed, server 1 served on: {row}"
    );
    assert!(
        u(&row["degraded"], "server_failovers") >= 1,
        "actor 0 asked the other server: {row}"
    );
    let recover = row["recover_s"].as_f64().expect("recovered");
    assert!(recover < 5.0, "acting again within 5 s: {row}");
}

#[test]
fn a_killed_learner_resumes_with_the_same_replay_and_the_next_weights_version() {
    let dir = Scratch::new("faultlearner");
    let (rows, out) = fault_rows(&dir, "kill-learner");
    let row = &rows[0];
    assert_whole(row);
    let recover = row["recover_s"].as_f64().expect("serving again");
    assert!(recover < 30.0, "{row}");
    let run = Path::new(&out).join("kill-learner");
    // The replay the learner ends with holds every transition the actor sent (the replay
    // log is checked against the actor's count above; the learner's own count agrees).
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    let learner = &summary["learner"];
    let actor = &summary["actor_summaries"][0];
    assert_eq!(
        u(learner, "online_transitions"),
        u(actor, "transitions_sent"),
        "replay size: {summary}"
    );
    // Weights versions: the calls logged by both incarnations are 1..=N with none skipped
    // (the log is written before the checkpoint, so it holds every call the checkpoint
    // does; the resumed learner redoes only a call the checkpoint had not covered, which the
    // first incarnation may have logged too).
    let mut calls = Vec::new();
    for log in ["learner.mcap", "learner-r1.mcap"] {
        let path = run.join(log);
        assert!(path.exists(), "{log}");
        let logged: Vec<u64> =
            rtexpo_log::read_messages::<rtexpo_log::Scalar>(&path, "/learner/update_seconds")
                .unwrap_or_default()
                .into_iter()
                .map(|(_, s)| s.step)
                .collect();
        calls.push(logged);
    }
    let (before, after) = (&calls[0], &calls[1]);
    assert!(!after.is_empty(), "the resumed learner ran update calls");
    let first_after = after[0];
    assert!(
        first_after <= before.last().copied().unwrap_or(0) + 1,
        "no call number skipped: {before:?} then {after:?}"
    );
    let all: BTreeSet<u64> = before
        .iter()
        .filter(|&&c| c < first_after)
        .chain(after)
        .copied()
        .collect();
    let n = u(&summary, "update_calls");
    assert_eq!(
        all,
        (1..=n).collect::<BTreeSet<u64>>(),
        "calls 1..={n}, none skipped"
    );
    assert!(
        after.windows(2).all(|w| w[1] == w[0] + 1),
        "the resumed calls follow each other: {after:?}"
    );
    // The actor saw the versions in order.
    let versions: Vec<f64> = rtexpo_log::read_messages::<rtexpo_log::Scalar>(
        run.join("actor0.mcap"),
        "/actor0/weights_version",
    )
    .unwrap()
    .into_iter()
    .map(|(_, s)| s.value)
    .collect();
    assert!(
        versions.windows(2).all(|w| w[1] >= w[0]),
        "weights versions never go back: {versions:?}"
    );

    // A damaged checkpoint: the learner says so in one line and resumes from the one before.
    let state = run.join("state");
    let ckpt = state.join("learner.state");
    let mut bytes = std::fs::read(&ckpt).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0xFF;
    std::fs::write(&ckpt, bytes).unwrap();
    assert!(state.join("learner.state.prev").exists());
    let domain = format!("rtxfaultresume{}_", std::process::id());
    let stderr = dir.path("resume.stderr");
    let mut learner = std::process::Command::new(rtexpo_tests::bin("rtexpo-learner"))
        .args([
            "--config",
            dir.path("tiny.toml").to_str().unwrap(),
            "--checkpoint",
            dir.path("p.ckpt").to_str().unwrap(),
            "--demos",
            dir.path("demos.mcap").to_str().unwrap(),
            "--state-dir",
            state.to_str().unwrap(),
            "--resume",
            "--namespace",
            "resume",
            "--ipc-domain",
            &domain,
        ])
        .stderr(std::fs::File::create(&stderr).unwrap())
        .spawn()
        .unwrap();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    let text = loop {
        let text = std::fs::read_to_string(&stderr).unwrap_or_default();
        if text.contains("resumed from the checkpoint") || std::time::Instant::now() > deadline {
            break text;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    };
    let _ = std::process::Command::new("kill")
        .args(["-INT", &learner.id().to_string()])
        .status();
    let status = learner.wait().unwrap();
    let _ = rtexpo_ipc::remove_domain(&domain);
    let warned: Vec<&str> = text
        .lines()
        .filter(|l| l.contains("checkpoint unreadable; resuming from the one before it"))
        .collect();
    assert_eq!(warned.len(), 1, "one line: {text}");
    assert!(text.contains("resumed from the checkpoint"), "{text}");
    assert!(status.success(), "{status}: {text}");
}

#[test]
fn bad_inputs_are_refused_in_one_line_and_the_run_goes_on() {
    let dir = Scratch::new("faultinput");
    let (rows, out) = fault_rows(&dir, "corrupt-weights,nan-observation,drop-responses");
    for row in &rows {
        assert_whole(row);
        let exits = row["exits"].as_array().unwrap();
        assert_eq!(exits.len(), 3, "nothing restarted: {row}");
    }
    let degraded = |i: usize, k: &str| u(&rows[i]["degraded"], k);
    assert!(degraded(0, "weights_refused") >= 1, "{}", rows[0]);
    assert_eq!(degraded(1, "bad_observations"), 1, "{}", rows[1]);
    assert!(degraded(2, "responses_dropped") >= 1, "{}", rows[2]);
    assert!(degraded(2, "chunk_resends") >= degraded(2, "responses_dropped"));
    // Each refusal is one line in the actor's log (a burst of damaged versions may be met
    // more than once: one line each).
    for (i, scenario, counter, line) in [
        (
            0,
            "corrupt-weights",
            "weights_refused",
            "refused actor weights; keeping the last ones",
        ),
        (
            1,
            "nan-observation",
            "bad_observations",
            "observation with a non-finite value; using the last finite one",
        ),
    ] {
        let stderr =
            std::fs::read_to_string(Path::new(&out).join(scenario).join("actor0.stderr")).unwrap();
        let hits: Vec<&str> = stderr.lines().filter(|l| l.contains(line)).collect();
        assert_eq!(
            hits.len() as u64,
            degraded(i, counter),
            "{scenario}: one line per refusal, got {hits:?}"
        );
    }
}
