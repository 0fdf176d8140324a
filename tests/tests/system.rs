//! The three real processes (learner, inference server, actor) in an isolated iceoryx2 domain:
//! transitions reach the learner, update calls happen, increasing weight versions reach the
//! actor and the server, and all three exit 0 on SIGINT leaving finished MCAP files (read back
//! here with the `mcap` crate directly, not through rtexpo's reader).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use prost::Message;
use rtexpo_log::Scalar;
use rtexpo_tests::{FAST_RL, SMALL, Scratch, bin, launcher_inputs, ok, rtexpo};

fn spawn(name: &str, args: &[String], dir: &Scratch) -> Child {
    let err = std::fs::File::create(dir.path(&format!("{name}.stderr"))).unwrap();
    Command::new(bin(name))
        .args(args)
        .stdout(Stdio::null())
        .stderr(err)
        .spawn()
        .unwrap_or_else(|e| panic!("start {name}: {e}"))
}

/// The run's processes and domain: whatever is still running when the test ends (a failed
/// assertion included) is killed and the domain's files are removed, so nothing is left behind.
struct Run {
    procs: Vec<(&'static str, Child)>,
    domain: String,
}

impl Drop for Run {
    fn drop(&mut self) {
        for (_, p) in &mut self.procs {
            if let Ok(None) = p.try_wait() {
                let _ = p.kill();
                let _ = p.wait();
            }
        }
        let _ = rtexpo_ipc::remove_domain(&self.domain);
    }
}

fn stderr_of(dir: &Scratch, name: &str) -> String {
    std::fs::read_to_string(dir.path(&format!("{name}.stderr"))).unwrap_or_default()
}

/// `(step, value)` of every `rtexpo.Scalar` on `topic`, read with the `mcap` crate.
fn scalars(path: &Path, topic: &str) -> Vec<(u64, f64)> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut out = Vec::new();
    for m in mcap::MessageStream::new(&bytes).expect("a finished MCAP file") {
        let m = m.expect("a valid MCAP message");
        if m.channel.topic == topic {
            let schema = m.channel.schema.as_ref().expect("schema");
            assert_eq!(schema.name, "rtexpo.Scalar");
            assert_eq!(schema.encoding, "protobuf");
            let s = Scalar::decode(&m.data[..]).expect("protobuf Scalar");
            out.push((s.step, s.value));
        }
    }
    out
}

/// The largest value on `topic` readable so far in a log being written (0 if none).
fn latest_scalar(part: &Path, topic: &str) -> f64 {
    let mut best = 0.0f64;
    let _ = rtexpo_log::scan(part, |m| {
        if m.channel.topic == topic
            && let Ok(s) = Scalar::decode(&m.data[..])
        {
            best = best.max(s.value);
        }
        Ok(())
    });
    best
}

#[test]
fn three_processes_train_and_exit_cleanly_on_sigint() {
    let dir = Scratch::new("system");
    let cfg = dir.path("tiny.toml");
    std::fs::write(&cfg, format!("{SMALL}{FAST_RL}")).unwrap();
    let (cfg, demos, ckpt) = (
        cfg.to_str().unwrap().to_string(),
        dir.path("demos.mcap").to_str().unwrap().to_string(),
        dir.path("p.ckpt").to_str().unwrap().to_string(),
    );
    ok(rtexpo(&["demos", "--out", &demos, "--config", &cfg]));
    ok(rtexpo(&[
        "pretrain", "--demos", &demos, "--out", &ckpt, "--config", &cfg,
    ]));

    let prefix = format!("rtxtest{}_", std::process::id());
    let _ = rtexpo_ipc::remove_domain(&prefix);
    let log = |n: &str| dir.path(&format!("{n}.mcap")).to_str().unwrap().to_string();
    // The server only joins the run's services; the learner and the actor read the config.
    let common = ["--namespace", "system", "--ipc-domain", &prefix];
    let with = |extra: &[&str]| -> Vec<String> {
        common.iter().chain(extra).map(|s| s.to_string()).collect()
    };
    let (ll, sl, al) = (log("learner"), log("server"), log("actor"));
    let learner_args = with(&[
        "--config",
        &cfg,
        "--checkpoint",
        &ckpt,
        "--demos",
        &demos,
        "--log",
        &ll,
    ]);
    let server_args = with(&["--checkpoint", &ckpt, "--log", &sl]);
    let actor_args = with(&["--config", &cfg, "--log", &al]);
    let mut run = Run {
        procs: vec![
            (
                "rtexpo-learner",
                spawn("rtexpo-learner", &learner_args, &dir),
            ),
            (
                "rtexpo-inference-server",
                spawn("rtexpo-inference-server", &server_args, &dir),
            ),
            ("rtexpo-actor", spawn("rtexpo-actor", &actor_args, &dir)),
        ],
        domain: prefix.clone(),
    };
    let procs = &mut run.procs;

    // Wait for a few update calls and for the actor to have taken their weights (its log is
    // flushed at every episode end; reading the `.part` avoids racing the SIGINT below).
    let start = Instant::now();
    let actor_part = PathBuf::from(format!("{al}.part"));
    loop {
        let learner = stderr_of(&dir, "rtexpo-learner");
        if learner.contains("update call done call=4 ")
            && latest_scalar(&actor_part, "/actor0/weights_version") >= 3.0
        {
            break;
        }
        for (name, p) in procs.iter_mut() {
            if let Ok(Some(s)) = p.try_wait() {
                panic!("{name} exited early with {s}: {}", stderr_of(&dir, name));
            }
        }
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "no 4th update call reaching the actor within 300 s; learner said: {learner}"
        );
        std::thread::sleep(Duration::from_millis(200));
    }

    // SIGINT to all three; each must finish its log and exit 0.
    for (_, p) in procs.iter() {
        let st = Command::new("kill")
            .args(["-INT", &p.id().to_string()])
            .status()
            .unwrap();
        assert!(st.success());
    }
    for (name, p) in procs.iter_mut() {
        let deadline = Instant::now() + Duration::from_secs(60);
        let status = loop {
            if let Some(s) = p.try_wait().unwrap() {
                break s;
            }
            if Instant::now() > deadline {
                let _ = p.kill();
                panic!("{name} did not exit within 60 s of SIGINT");
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        assert_eq!(status.code(), Some(0), "{name}: {}", stderr_of(&dir, name));
    }
    for l in [&ll, &sl, &al] {
        assert!(Path::new(l).exists(), "{l} finished");
        assert!(
            !Path::new(&format!("{l}.part")).exists(),
            "{l}.part renamed"
        );
    }

    // Transitions reached the learner and update calls happened.
    let online = scalars(Path::new(&ll), "/learner/online_transitions");
    assert!(online.len() >= 4, "update calls logged: {online:?}");
    assert!(
        online.last().unwrap().1 > 0.0,
        "online transitions: {online:?}"
    );
    let critic = scalars(Path::new(&ll), "/learner/critic_loss");
    assert!(critic.iter().all(|(_, v)| v.is_finite()), "{critic:?}");
    // Increasing weight versions reached the actor and the server.
    for (file, topic) in [
        (&al, "/actor0/weights_version"),
        (&sl, "/server/weights_version"),
    ] {
        let v: Vec<f64> = scalars(Path::new(file), topic)
            .into_iter()
            .map(|(_, v)| v)
            .collect();
        assert!(
            v.windows(2).all(|w| w[1] > w[0]),
            "{topic} increases: {v:?}"
        );
        assert!(v.len() >= 2 && *v.last().unwrap() >= 3.0, "{topic}: {v:?}");
    }
    // The actor selected among edited candidates: one selection per chunk, each logged with
    // whether an edited window won (0 or 1) and the winner's edit size (0 for a base window);
    // edited windows won some of them, each with a non-zero edit.
    let sel = scalars(Path::new(&al), "/actor0/selection_ms");
    let wins = scalars(Path::new(&al), "/actor0/edited_wins");
    let sizes = scalars(Path::new(&al), "/actor0/edit_size");
    assert!(!sel.is_empty(), "no selection logged");
    assert_eq!((wins.len(), sizes.len()), (sel.len(), sel.len()));
    for (&(_, won), &(_, size)) in wins.iter().zip(&sizes) {
        assert!(won == 0.0 || won == 1.0, "edited_wins {won}");
        assert_eq!(won == 1.0, size > 0.0, "edited {won}, edit size {size}");
    }
    let edited = wins.iter().filter(|&&(_, won)| won == 1.0).count();
    assert!(
        edited > 0,
        "no edited window won any of {} selections",
        wins.len()
    );
    // An independent reader (Python `mcap` + `mcap-protobuf-support`) decodes every message of
    // the three logs, CRCs checked, with the counts `rtexpo inspect summary` reports; the
    // actor logged the robot scene at every control step.
    let files = [Path::new(&ll), Path::new(&sl), Path::new(&al)];
    rtexpo_tests::assert_logs_agree(&files);
    let actor = &rtexpo_tests::inspect_counts(&[Path::new(&al)])[0];
    assert!(
        actor.get("/actor0/scene").copied().unwrap_or(0) > 10,
        "{actor:?}"
    );

    eprintln!("learner: {}", stderr_of(&dir, "rtexpo-learner"));
    eprintln!(
        "actor versions: {:?}",
        scalars(Path::new(&al), "/actor0/weights_version")
    );
    // Nothing of the domain is left once the processes are gone.
    let _ = rtexpo_ipc::remove_domain(&prefix);
    let left = rtexpo_ipc::leftover_resources(&prefix);
    assert!(left.is_empty(), "left behind: {left:?}");
}

/// Every process of the run in summary `s` exited 0, once.
fn assert_clean_exits(s: &serde_json::Value) {
    let exits = s["exits"].as_array().unwrap();
    assert_eq!(exits.len(), 3, "learner, server, actor: {s}");
    for e in exits {
        assert_eq!(e["code"], 0, "{e}");
    }
}

/// `rtexpo train` (what `make run` calls): launches the three processes, stops them when the
/// actor has used its budget, prints the summary, leaves logs and final weights.
#[test]
fn train_launcher_runs_a_budget_and_reports() {
    let dir = Scratch::new("train");
    let (cfg, demos, ckpt, out) = launcher_inputs(&dir);
    let stdout = ok(rtexpo(&[
        "train",
        "--config",
        &cfg,
        "--checkpoint",
        &ckpt,
        "--demos",
        &demos,
        // Several episodes: the learner (SCHED_IDLE) runs while the actor waits for it at an
        // episode end; a one-episode run may end before its first update call.
        "--env-steps",
        "400",
        "--baseline-episodes",
        "2",
        "--out",
        &out,
        "--json",
    ]));
    let s: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON line");
    assert!(s["env_steps"].as_u64().unwrap() >= 400, "{s}");
    assert!(s["update_calls"].as_u64().unwrap() >= 1, "{s}");
    assert_eq!(s["baseline"]["episodes"], 2);
    assert_eq!(s["final_eval"][0]["episodes"], 2, "{s}");
    assert_clean_exits(&s);
    for f in [
        "learner.mcap",
        "server.mcap",
        "actor0.mcap",
        "summary.json",
        "final/actor.nets",
        "final/base.ckpt",
    ] {
        assert!(Path::new(&out).join(f).exists(), "{f}");
    }
}

/// `rtexpo train --latency wall-clock` (what `make run LATENCY=wall-clock` calls): the actor
/// trains and evaluates on the 30 Hz clock with latency injected, its deadline counters reach
/// the summary and `rtexpo inspect latency`, and the learner keeps pace (its own counters).
#[test]
fn train_launcher_runs_wall_clock_mode() {
    let dir = Scratch::new("trainwall");
    let (cfg, demos, ckpt, out) = launcher_inputs(&dir);
    let stdout = ok(rtexpo(&[
        "train",
        "--config",
        &cfg,
        "--checkpoint",
        &ckpt,
        "--demos",
        &demos,
        "--env-steps",
        "150",
        "--baseline-episodes",
        "0",
        "--latency",
        "wall-clock",
        "--inject-latency-ms",
        "50",
        "--out",
        &out,
        "--json",
    ]));
    let s: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON line");
    assert_eq!(s["latency"], "wall-clock", "{s}");
    assert_eq!(s["injected_latency_ms"], 50.0, "{s}");
    assert!(s["env_steps"].as_u64().unwrap() >= 150, "{s}");
    assert_eq!(
        s["final_eval"][0]["episodes"], 2,
        "evaluated on the clock: {s}"
    );
    let a = &s["actor_summaries"][0];
    assert_eq!(a["mode"], "wall-clock", "{s}");
    assert!(a["ticks"].as_u64().unwrap() >= 150, "{a}");
    for k in [
        "missed_deadlines",
        "late_chunks",
        "tail_steps",
        "hold_steps",
    ] {
        assert!(a[k].is_u64(), "{k} counted: {a}");
    }
    // The chunks arrive no earlier than the injected latency after their requests.
    assert!(a["chunk_latency_ms_p50"].as_f64().unwrap() >= 50.0, "{a}");
    // The learner's intake stored what the actor built as it came: nothing resent, nothing
    // overwritten; and it stopped soon after the actor.
    let l = &s["learner"];
    // Published: chunk transitions and reward windows, each once (resends not counted).
    assert_eq!(l["transitions_stored"], a["transitions_published"], "{s}");
    assert_eq!(a["transitions_resent"], 0, "{a}");
    assert_eq!(l["overwritten_in_stream"], 0, "{l}");
    for k in ["calls_due", "calls_cut", "critic_steps_cut"] {
        assert!(l[k].is_u64(), "{k} counted: {l}");
    }
    let after_s = (l["stopped_ns"].as_f64().unwrap() - a["train_end_ns"].as_f64().unwrap()) * 1e-9;
    assert!(
        after_s < 60.0,
        "the learner stopped {after_s:.0} s after the actor"
    );
    let latency = ok(rtexpo(&[
        "inspect",
        "latency",
        "--json",
        &format!("{out}/actor0.mcap"),
    ]));
    let l: serde_json::Value = serde_json::from_str(latency.trim()).unwrap();
    let counters: Vec<&str> = l["deadline_counters"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["counter"].as_str().unwrap())
        .collect();
    for c in [
        "deadline_missed",
        "tail_step",
        "hold_step",
        "chunk_late_steps",
    ] {
        assert!(counters.contains(&c), "{c} in the log: {l}");
    }
    assert_clean_exits(&s);
}

/// `rtexpo bench system` end to end on the tiny config: every measurement comes out, the
/// env-step rates included (those start an inference server and actors of their own, sized for
/// the default `--max-actors`, beside the bench's node on the default limits).
#[test]
fn bench_system_measures_every_row() {
    let dir = Scratch::new("bench-system");
    let (cfg, _, ckpt, _) = launcher_inputs(&dir);
    let out = ok(rtexpo(&[
        "bench",
        "system",
        "--config",
        &cfg,
        "--checkpoint",
        &ckpt,
        "--selections",
        "20",
        "--round-trips",
        "20",
        "--steps",
        "48",
        "--json",
    ]));
    let v: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    for k in [
        "selection_ms_p99",
        "round_trip_minus_model_us_p99",
        "update_call_s",
        "env_steps_per_s_1_actor",
        "env_steps_per_s_2_actors",
    ] {
        let x = v[k].as_f64().unwrap_or_else(|| panic!("{k} in {v}"));
        assert!(x.is_finite() && x > 0.0, "{k} = {x}: {v}");
    }
    // The machine's stalls: measured on every CPU for 2 s, a fraction of that time lost.
    let stalls = &v["stalls"];
    assert_eq!(stalls["seconds_per_cpu"].as_f64(), Some(2.0), "{v}");
    assert!(stalls["cpus"].as_u64().is_some_and(|c| c >= 1), "{v}");
    let lost = stalls["lost_fraction"].as_f64().expect("lost_fraction");
    assert!((0.0..1.0).contains(&lost), "lost fraction {lost}: {v}");
}
