//! `rtexpo bench learn` end to end on a tiny grid: it makes the prior data, runs every method
//! as real processes (two at a time), and the table, the run JSON files and the curves agree;
//! a second call redoes nothing; a bad grid is one line.

use std::collections::BTreeMap;

use rtexpo_tests::{FAST_RL, SMALL, Scratch, ok, one_line_error, rtexpo};

#[test]
fn a_tiny_grid_runs_end_to_end_and_its_outputs_agree() {
    let dir = Scratch::new("grid");
    let rl = FAST_RL
        .replace("final_eval_episodes = 0", "final_eval_episodes = 2")
        .replace("eval_every = 0", "eval_every = 60");
    std::fs::write(dir.path("tiny.toml"), format!("{SMALL}{rl}")).unwrap();
    let grid = dir.path("tiny-grid.toml");
    std::fs::write(
        &grid,
        r#"
tasks = ["ball_balance"]
methods = ["bc", "rt-expo-ft", "expo-ft", "rt-expo-ft+no-noise-filter", "dsrl-rtc", "rlpd"]
seeds = [0]
# Several episodes: the learner runs at the lowest CPU priority and only gets the cores while
# an actor waits for it at an episode end, so a one-episode run may end before any update call.
env_steps = 400
eval_episodes = 2
curve_every = 60
curve_episodes = 1
config = "tiny.toml"
data = "data"
"#,
    )
    .unwrap();
    let out = dir.path("results");
    let (g, o) = (grid.to_str().unwrap(), out.to_str().unwrap());
    // `data` is relative to the working directory: run from the scratch folder.
    let run = || {
        std::process::Command::new(rtexpo_tests::bin("rtexpo"))
            .args([
                "bench", "learn", "--grid", g, "--jobs", "2", "--out", o, "--json",
            ])
            .current_dir(&dir.0)
            .output()
            .unwrap()
    };
    let stdout = ok(run());
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON object");
    assert_eq!(v["failed"].as_array().unwrap().len(), 0, "{v}");

    let mut rates = BTreeMap::new();
    for entry in std::fs::read_dir(out.join("runs")).unwrap() {
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(entry.unwrap().path()).unwrap()).unwrap();
        let label = if r["noise_filter"].as_bool().unwrap() {
            r["method"].as_str().unwrap().to_string()
        } else {
            format!("{}+no-noise-filter", r["method"].as_str().unwrap())
        };
        assert_eq!(r["final_episodes"], 2, "{r}");
        if label != "bc" {
            assert!(r["env_steps"].as_u64().unwrap() >= 400, "{r}");
            assert!(r["update_calls"].as_u64().unwrap() >= 1, "{r}");
            assert!(!r["curve"].as_array().unwrap().is_empty(), "{r}");
        }
        rates.insert(label, 100.0 * r["final_success_rate"].as_f64().unwrap());
    }
    assert_eq!(rates.len(), 6, "{rates:?}");

    // The table's row holds each run's success (one seed: the mean is the run's).
    let table = std::fs::read_to_string(out.join("table.md")).unwrap();
    assert_eq!(table, v["table"].as_str().unwrap());
    let header = table.lines().find(|l| l.starts_with("| task |")).unwrap();
    let row = table
        .lines()
        .find(|l| l.starts_with("| ball_balance |"))
        .unwrap();
    let cols: Vec<&str> = header.split('|').map(str::trim).collect();
    let vals: Vec<&str> = row.split('|').map(str::trim).collect();
    for (label, rate) in &rates {
        let i = cols
            .iter()
            .position(|c| c == label)
            .unwrap_or_else(|| panic!("{label}"));
        assert_eq!(
            vals[i].trim_matches('*'),
            format!("{rate:.1}"),
            "{label}: {table}"
        );
    }
    let png = std::fs::read(out.join("curves.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");

    // Run again: every run is done, nothing restarts.
    let again = run();
    let err = String::from_utf8_lossy(&again.stderr).to_string();
    ok(again);
    assert!(err.contains("(6 done before, 0 to run)"), "{err}");

    // A second seed, stopped by Ctrl-C (SIGINT to the process group, as a terminal sends it)
    // while its runs go: the call fails saying so, and still writes the table of what finished.
    let text = std::fs::read_to_string(&grid).unwrap();
    std::fs::write(&grid, text.replace("seeds = [0]", "seeds = [0, 1]")).unwrap();
    std::fs::remove_file(out.join("table.md")).unwrap();
    let mut child = {
        use std::os::unix::process::CommandExt;
        std::process::Command::new(rtexpo_tests::bin("rtexpo"))
            .args(["bench", "learn", "--grid", g, "--jobs", "2", "--out", o])
            .current_dir(&dir.0)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .process_group(0)
            .spawn()
            .unwrap()
    };
    // Strike as soon as the first run of the new seed has started (its work folder exists):
    // with six runs to go two at a time, some are still to come.
    let started = std::time::Instant::now();
    let work = out.join("work");
    let new_run_started = || {
        std::fs::read_dir(&work)
            .map(|d| {
                d.flatten()
                    .any(|e| e.file_name().to_string_lossy().ends_with("__s1"))
            })
            .unwrap_or(false)
    };
    while !new_run_started() {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the grid ended before a run of the new seed started"
        );
        assert!(
            started.elapsed().as_secs() < 120,
            "no run of the new seed started"
        );
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    assert!(
        child.try_wait().unwrap().is_none(),
        "the grid ended before the interrupt could strike"
    );
    // The child leads its own process group (`process_group(0)`): its id is the group's.
    let group = child.id() as libc::pid_t;
    assert_eq!(unsafe { libc::killpg(group, libc::SIGINT) }, 0, "killpg");
    let stopped = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&stopped.stderr).to_string();
    assert!(!stopped.status.success(), "{err}");
    assert!(err.contains("interrupted"), "{err}");
    let table = std::fs::read_to_string(out.join("table.md")).unwrap();
    assert!(table.contains("| ball_balance |"), "{table}");
    // The interrupt struck: not every run of the new seed was recorded.
    let recorded = std::fs::read_dir(out.join("runs")).unwrap().count();
    assert!(
        recorded < 12,
        "all {recorded} runs recorded: the interrupt did not strike"
    );
    std::fs::write(&grid, text).unwrap();

    // A grid with an unknown method is refused with one line naming the file.
    std::fs::write(
        &grid,
        "tasks = [\"ball_balance\"]\nmethods = [\"dqn\"]\nseeds = [0]\nenv_steps = 1\n",
    )
    .unwrap();
    let e = one_line_error(rtexpo(&["bench", "learn", "--grid", g, "--out", o]));
    assert!(
        e.contains("tiny-grid.toml") && e.contains("unknown method 'dqn'"),
        "{e}"
    );
}
