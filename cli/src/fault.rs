//! `rtexpo fault` (`make fault-test`): the fault-injection latency tests. Each scenario is a
//! short real training run (`rtexpo train`: the learner, the inference server and one actor,
//! supervised) with one fault injected; the table gives, per scenario, the time to detect and
//! to recover, the actor's deadline counters, the transitions sent / stored / lost /
//! duplicated (read back from the learner's replay log on disk), every process's exits, and
//! the final success against the fault-free run.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Parser;
use rtexpo_learner::replay_log::ReplayLog;
use rtexpo_process::TaskArgs;
use serde::Serialize;
use serde_json::Value;
use tracing::{info, warn};

use crate::supervise::Supervisor;
use crate::train::{self, Injector, RunInputs, RunProgress, incarnation_logs};

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    task: TaskArgs,
    #[command(flatten)]
    run: RunInputs,
    /// Scenarios to run, comma-separated (default: all; `rtexpo fault --list` names them).
    #[arg(long, value_delimiter = ',')]
    scenario: Vec<String>,
    /// List the scenarios and exit.
    #[arg(long)]
    list: bool,
    /// Env steps of each scenario's training run.
    #[arg(long, default_value_t = 600)]
    env_steps: u64,
    /// Episodes of each run's final evaluation.
    #[arg(long, default_value_t = 10)]
    final_eval_episodes: usize,
    /// The actors' timeline for the scenarios that are not a latency sweep (the sweep always
    /// runs on the clock).
    #[arg(long, default_value = "wall-clock")]
    latency: rtexpo_config::Latency,
    /// Latency injected into every chunk on the clock, except in the sweep (ms).
    #[arg(long, default_value_t = 100.0)]
    inject_latency_ms: f64,
    /// Seed of the learner.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// A fault strikes after this many episode ends (a learner kill also waits for its first
    /// update call) ...
    #[arg(long, default_value_t = 3)]
    fault_after_episodes: u64,
    /// ... and this many milliseconds more (mid-episode, or mid-update-call).
    #[arg(long, default_value_t = 300)]
    fault_delay_ms: u64,
    /// Folder of the runs (one subfolder per scenario) and fault.json.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print one JSON line instead of the table.
    #[arg(long)]
    json: bool,
}

/// What a scenario does to the run.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Fault {
    None,
    /// Injected latency (ms) on the clock, for a method.
    Latency(f64, rtexpo_config::Method),
    Jitter,
    StallServer,
    DropResponses,
    Kill(&'static str),
    CorruptWeights,
    NanObservation,
}

fn scenarios() -> Vec<(String, Fault)> {
    use rtexpo_config::Method;
    let mut v = vec![("fault-free".to_string(), Fault::None)];
    // The sweep per method: Real-Time EXPO-FT, RTC (the base policy with prefix inpainting,
    // what the inference server samples) and naive execution (no prefix), all on the clock.
    for (method, suffix) in [
        (Method::RtExpoFt, ""),
        (Method::BcRtcPrefix, "-rtc"),
        (Method::Bc, "-naive"),
    ] {
        for ms in [0.0, 50.0, 100.0, 150.0, 200.0, 300.0, 400.0] {
            v.push((format!("latency-{ms}{suffix}"), Fault::Latency(ms, method)));
        }
    }
    v.extend([
        ("jitter".to_string(), Fault::Jitter),
        ("stall-server".into(), Fault::StallServer),
        ("drop-responses".into(), Fault::DropResponses),
        ("kill-server".into(), Fault::Kill("server")),
        // Two servers, two actors: server 0's actor asks server 1 until server 0 is back.
        ("kill-server-of-2".into(), Fault::Kill("server0")),
        ("kill-learner".into(), Fault::Kill("learner")),
        ("kill-actor".into(), Fault::Kill("actor0")),
        ("corrupt-weights".into(), Fault::CorruptWeights),
        ("nan-observation".into(), Fault::NanObservation),
    ]);
    v
}

/// One row of the table.
#[derive(Debug, Serialize)]
pub struct Row {
    pub scenario: String,
    pub method: String,
    pub latency: String,
    pub injected_latency_ms: f64,
    /// From the fault to the supervisor's seeing it (a kill: the exit reaped).
    pub detect_s: Option<f64>,
    /// From the fault to acting normally again (a kill of the server or the actor: the first
    /// chunk response after the restart in an actor's log; of the learner: the restarted one
    /// serving again; a stall: the first response after SIGCONT).
    pub recover_s: Option<f64>,
    /// The part of `recover_s` after the restart (kill-server: acting on fresh chunks again).
    pub after_restart_s: Option<f64>,
    pub missed_deadlines: u64,
    pub late_chunks: u64,
    pub tail_steps: u64,
    pub hold_steps: u64,
    pub ticks: u64,
    pub transitions_sent: u64,
    pub transitions_stored: u64,
    pub transitions_lost: u64,
    pub transitions_duplicated: u64,
    /// Resends the learner dropped because it held them already.
    pub resends_dropped: u64,
    pub degraded: BTreeMap<String, u64>,
    pub update_calls: u64,
    /// `process#incarnation=code` (or `signal N`), killed ones marked.
    pub exits: Vec<String>,
    /// Exits other than 0 of processes not killed on purpose.
    pub unexpected_exits: usize,
    pub success_rate: f64,
    pub success_vs_fault_free: Option<f64>,
    pub error: Option<String>,
}

/// Acts once the run has reached `after_episodes` episode ends (and, for the learner, an
/// update call), `delay` later.
struct Trigger {
    fault: Fault,
    after_episodes: u64,
    delay: Duration,
    armed_at: Option<Duration>,
    fired: bool,
    resumed: bool,
}

impl Injector for Trigger {
    fn tick(&mut self, p: &RunProgress, sup: &mut Supervisor) -> Result<()> {
        let ready = p.episodes >= self.after_episodes
            && (self.fault != Fault::Kill("learner") || p.calls >= 1);
        if ready && self.armed_at.is_none() {
            self.armed_at = Some(p.elapsed);
        }
        let Some(armed) = self.armed_at else {
            return Ok(());
        };
        let since = p.elapsed.saturating_sub(armed);
        if !self.fired && since >= self.delay {
            self.fired = true;
            match self.fault {
                Fault::Kill(name) => sup.signal(name, libc::SIGKILL, "fault_kill")?,
                Fault::StallServer => sup.signal("server", libc::SIGSTOP, "fault_stall")?,
                _ => {}
            }
        }
        if self.fault == Fault::StallServer
            && self.fired
            && !self.resumed
            && since >= self.delay + Duration::from_secs(2)
        {
            self.resumed = true;
            sup.signal("server", libc::SIGCONT, "fault_resume")?;
        }
        Ok(())
    }
}

/// `train::Args` from a command line (they are clap arguments of `rtexpo train`).
#[derive(Parser)]
struct TrainLine {
    #[command(flatten)]
    args: train::Args,
}

pub fn run(args: Args) -> Result<()> {
    let all = scenarios();
    if args.list {
        for (name, _) in &all {
            println!("{name}");
        }
        return Ok(());
    }
    let chosen: Vec<(String, Fault)> = if args.scenario.is_empty() {
        all
    } else {
        let mut v = Vec::new();
        for s in &args.scenario {
            match all.iter().find(|(n, _)| n == s) {
                Some(x) => v.push(x.clone()),
                None => bail!(
                    "unknown scenario {s:?}: {}",
                    all.iter()
                        .map(|(n, _)| n.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            }
        }
        v
    };
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/{}/fault", args.task.name)));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let mut rows: Vec<Row> = Vec::new();
    for (name, fault) in &chosen {
        info!(scenario = %name, "fault scenario");
        let dir = out.join(name);
        let _ = std::fs::remove_dir_all(&dir);
        let result = run_scenario(&args, *fault, &dir);
        let mut row = read_row(name, *fault, &dir);
        if let Err(e) = result {
            warn!(scenario = %name, error = format!("{e:#}"), "scenario failed");
            row.error = Some(format!("{e:#}"));
        }
        rows.push(row);
    }
    // Success against the fault-free run of the same timeline.
    let base = rows
        .iter()
        .find(|r| r.scenario == "fault-free")
        .map(|r| r.success_rate);
    for r in &mut rows {
        if let (Some(b), true) = (base, r.scenario != "fault-free") {
            r.success_vs_fault_free = Some(r.success_rate - b);
        }
    }
    let json = serde_json::json!({
        "task": args.task.name,
        "env_steps": args.env_steps,
        "final_eval_episodes": args.final_eval_episodes,
        "seed": args.seed,
        "rows": rows,
    });
    std::fs::write(out.join("fault.json"), serde_json::to_string_pretty(&json)?)?;
    if args.json {
        println!("{json}");
    } else {
        print_table(&rows, &args);
    }
    Ok(())
}

fn run_scenario(args: &Args, fault: Fault, dir: &Path) -> Result<()> {
    let (latency, inject, method) = match fault {
        Fault::Latency(ms, m) => ("wall-clock".to_string(), ms, m),
        // Jitter is a property of the clock.
        Fault::Jitter => (
            "wall-clock".to_string(),
            args.inject_latency_ms,
            rtexpo_config::Method::RtExpoFt,
        ),
        _ => (
            args.latency.to_string(),
            args.inject_latency_ms,
            rtexpo_config::Method::RtExpoFt,
        ),
    };
    let mut line: Vec<String> = [
        "train",
        "--task",
        &args.task.name,
        "--checkpoint",
        &args.run.checkpoint.display().to_string(),
        "--demos",
        &args.run.demos.display().to_string(),
        "--env-steps",
        &args.env_steps.to_string(),
        "--final-eval-episodes",
        &args.final_eval_episodes.to_string(),
        "--baseline-episodes",
        "0",
        "--seed",
        &args.seed.to_string(),
        "--method",
        &method.to_string(),
        "--latency",
        &latency,
        "--inject-latency-ms",
        &inject.to_string(),
        "--out",
        &dir.display().to_string(),
        "--no-report",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    if let Some(c) = &args.task.config {
        line.extend(["--config".into(), c.display().to_string()]);
    }
    match fault {
        Fault::Jitter => line.extend(["--inject-jitter".into(), "0.5".into()]),
        Fault::DropResponses => line.extend(["--fault-drop-responses".into(), "0.1".into()]),
        // Version 2: the first an update call makes (a short run on the clock makes few).
        Fault::CorruptWeights => line.extend(["--fault-corrupt-weights-at".into(), "2".into()]),
        Fault::NanObservation => line.extend(["--fault-nan-obs-at".into(), "50".into()]),
        Fault::Kill("server0") => {
            line.extend(["--actors", "2", "--servers", "2"].map(String::from))
        }
        _ => {}
    }
    let train_args = TrainLine::try_parse_from(&line)
        .map_err(|e| anyhow::anyhow!("{e}"))?
        .args;
    let mut trigger = Trigger {
        fault,
        after_episodes: args.fault_after_episodes,
        delay: Duration::from_millis(args.fault_delay_ms),
        armed_at: None,
        fired: false,
        resumed: false,
    };
    train::run_with(train_args, &mut trigger)
}

/// Transitions of a run: sent, stored, lost and duplicated.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Delivery {
    pub sent: u64,
    pub stored: u64,
    pub lost: u64,
    pub duplicated: u64,
}

/// What each actor incarnation sent (`actors`: their summaries; a killed one left none: the
/// highest sequence number that reached the learner) against the replay log of the run in
/// `dir` on disk (`state/replay.log`).
pub(crate) fn delivery(dir: &Path, actors: &[Value]) -> Delivery {
    let n = |v: &Value, k: &str| v.get(k).and_then(Value::as_u64).unwrap_or(0);
    let mut held: BTreeMap<(u32, u32), (u64, std::collections::BTreeSet<u64>, u64)> =
        BTreeMap::new();
    if let Ok((_, entries)) = ReplayLog::read(&dir.join("state").join("replay.log")) {
        for e in entries {
            let h = held.entry((e.t.actor, e.t.incarnation)).or_default();
            h.0 += 1;
            h.1.insert(e.seq);
            h.2 = h.2.max(e.seq);
        }
    }
    let mut sent = 0;
    let mut lost = 0;
    for ((actor, incarnation), (_, distinct, top)) in &held {
        let published = actors
            .iter()
            .find(|a| n(a, "actor") == *actor as u64 && n(a, "incarnation") == *incarnation as u64)
            .map(|a| n(a, "transitions_published"))
            .unwrap_or(*top);
        sent += published;
        lost += published.saturating_sub(distinct.len() as u64);
    }
    let stored: u64 = held.values().map(|h| h.1.len() as u64).sum();
    let duplicated: u64 = held.values().map(|h| h.0 - h.1.len() as u64).sum();
    Delivery {
        sent,
        stored,
        lost,
        duplicated,
    }
}

/// The row of a finished (or failed) scenario, from what its run left on disk.
fn read_row(name: &str, fault: Fault, dir: &Path) -> Row {
    let summary: Value = std::fs::read_to_string(dir.join("summary.json"))
        .ok()
        .and_then(|s| serde_json::from_str(&s).ok())
        .unwrap_or(Value::Null);
    let n = |v: &Value, k: &str| v.get(k).and_then(Value::as_u64).unwrap_or(0);
    let actors: Vec<Value> = summary["actor_summaries"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    let sum = |k: &str| actors.iter().map(|a| n(a, k)).sum::<u64>();
    let mut degraded = BTreeMap::new();
    for a in &actors {
        if let Some(d) = a["degraded"].as_object() {
            for (k, v) in d {
                *degraded.entry(k.clone()).or_insert(0) += v.as_u64().unwrap_or(0);
            }
        }
    }
    let Delivery {
        sent,
        stored,
        lost,
        duplicated,
    } = delivery(dir, &actors);
    let happenings = summary["supervisor"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    let at = |what: &str, process: Option<&str>| -> Option<u64> {
        happenings
            .iter()
            .find(|h| h["what"] == what && process.is_none_or(|p| h["process"].as_str() == Some(p)))
            .and_then(|h| h["at_ns"].as_u64())
    };
    let fault_ns = at("fault_kill", None).or(at("fault_stall", None));
    let (mut detect_s, mut recover_s, mut fresh) = (None, None, None);
    if let Fault::Kill(process) = fault {
        let exited = happenings
            .iter()
            .filter(|h| h["what"] == "exited" && h["process"].as_str() == Some(process))
            .filter_map(|h| h["at_ns"].as_u64())
            .find(|&t| fault_ns.is_some_and(|f| t >= f));
        detect_s = secs_between(fault_ns, exited);
        let restarted = happenings
            .iter()
            .filter(|h| h["what"] == "started" && h["process"].as_str() == Some(process))
            .filter_map(|h| h["at_ns"].as_u64())
            .find(|&t| fault_ns.is_some_and(|f| t > f));
        // Recovered: the restarted learner serves again (replay restored, weights published);
        // an actor acts on a chunk that came after the restart.
        let next = match process {
            "learner" => first_after(dir, "learner", "/learner/serving", restarted),
            // one of two servers: acting again on the other one, or on the restarted one
            "server0" => first_after(dir, "actor0", "/actor0/chunk_rtt_ms", fault_ns),
            _ => first_after(dir, "actor0", "/actor0/chunk_rtt_ms", restarted),
        };
        recover_s = secs_between(fault_ns, next);
        fresh = secs_between(restarted, next);
    } else if fault == Fault::StallServer {
        let resumed = at("fault_resume", None);
        recover_s = secs_between(
            fault_ns,
            first_after(dir, "actor0", "/actor0/chunk_rtt_ms", resumed),
        );
    }
    let exits: Vec<Value> = summary["exits"].as_array().cloned().unwrap_or_default();
    let final_eval = summary["final_eval"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    let (ok, eps) = final_eval.iter().fold((0, 0), |(k, e), r| {
        (k + n(r, "successes"), e + n(r, "episodes"))
    });
    let learner = &summary["learner"];
    Row {
        scenario: name.to_string(),
        method: summary["method"].as_str().unwrap_or("?").to_string(),
        latency: summary["latency"].as_str().unwrap_or("?").to_string(),
        injected_latency_ms: summary["injected_latency_ms"].as_f64().unwrap_or(0.0),
        detect_s,
        recover_s,
        after_restart_s: fresh,
        missed_deadlines: sum("missed_deadlines"),
        late_chunks: sum("late_chunks"),
        tail_steps: sum("tail_steps"),
        hold_steps: sum("hold_steps"),
        ticks: sum("ticks"),
        transitions_sent: sent,
        transitions_stored: stored,
        transitions_lost: lost,
        transitions_duplicated: duplicated,
        resends_dropped: n(learner, "duplicates_dropped"),
        degraded,
        update_calls: n(&summary, "update_calls"),
        exits: exits
            .iter()
            .map(|e| {
                let code = match (e["code"].as_i64(), e["signal"].as_i64()) {
                    (Some(c), _) => c.to_string(),
                    (None, Some(s)) => format!("signal {s}"),
                    _ => "?".into(),
                };
                let killed = if e["killed"] == true { " (killed)" } else { "" };
                format!(
                    "{}#{}={code}{killed}",
                    e["process"].as_str().unwrap_or("?"),
                    e["incarnation"]
                )
            })
            .collect(),
        unexpected_exits: exits
            .iter()
            .filter(|e| e["code"].as_i64() != Some(0) && e["killed"] != true)
            .count(),
        success_rate: ok as f64 / eps.max(1) as f64,
        success_vs_fault_free: None,
        error: None,
    }
}

fn secs_between(a: Option<u64>, b: Option<u64>) -> Option<f64> {
    match (a, b) {
        (Some(a), Some(b)) if b >= a => Some((b - a) as f64 * 1e-9),
        _ => None,
    }
}

/// The log time of the first message on `topic` after `after_ns` in any log of `process`.
fn first_after(dir: &Path, process: &str, topic: &str, after_ns: Option<u64>) -> Option<u64> {
    let after = after_ns?;
    incarnation_logs(dir, process)
        .iter()
        .flat_map(|log| {
            rtexpo_log::read_messages::<rtexpo_log::Scalar>(log, topic).unwrap_or_default()
        })
        .map(|(t, _)| t)
        .filter(|&t| t > after)
        .min()
}

fn print_table(rows: &[Row], args: &Args) {
    println!(
        "\n{}: {} env steps per scenario, {} final-evaluation episodes, learner seed {}\n",
        args.task.name, args.env_steps, args.final_eval_episodes, args.seed
    );
    println!(
        "| scenario | method | timeline | injected ms | detect s | recover s | missed deadlines | late chunks | tail / hold steps (ticks) | sent / stored / lost / dup | degraded | update calls | exits | success (vs fault-free) |"
    );
    println!("|---|---|---|---:|---:|---:|---:|---:|---|---|---|---:|---|---:|");
    let s = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.2}"));
    for r in rows {
        let degraded: Vec<String> = r
            .degraded
            .iter()
            .filter(|(_, v)| **v > 0)
            .map(|(k, v)| format!("{k} {v}"))
            .chain(
                (r.resends_dropped > 0).then(|| format!("resends_dropped {}", r.resends_dropped)),
            )
            .collect();
        let degraded = if degraded.is_empty() {
            "-".to_string()
        } else {
            degraded.join(", ")
        };
        let vs = r
            .success_vs_fault_free
            .map_or(String::new(), |d| format!(" ({:+.0} pp)", 100.0 * d));
        println!(
            "| {}{} | {} | {} | {:.0} | {} | {} | {} | {} | {} / {} ({}) | {} / {} / {} / {} | {} | {} | {} | {:.0}%{vs} |",
            r.scenario,
            if r.error.is_some() { " (failed)" } else { "" },
            r.method,
            r.latency,
            r.injected_latency_ms,
            s(r.detect_s),
            match (r.recover_s, r.after_restart_s) {
                (Some(x), Some(y)) => format!("{x:.2} ({y:.2} after restart)"),
                (x, _) => s(x),
            },
            r.missed_deadlines,
            r.late_chunks,
            r.tail_steps,
            r.hold_steps,
            r.ticks,
            r.transitions_sent,
            r.transitions_stored,
            r.transitions_lost,
            r.transitions_duplicated,
            degraded,
            r.update_calls,
            r.exits.join(" "),
            100.0 * r.success_rate
        );
    }
    for r in rows.iter().filter(|r| r.error.is_some()) {
        println!("\n{}: {}", r.scenario, r.error.as_deref().unwrap_or(""));
    }
}
