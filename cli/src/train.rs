//! `rtexpo train`: launches one run of Real-Time EXPO-FT as real processes (the learner, the
//! inference server and `--actors` actors) in a fresh iceoryx2 domain, shows progress from
//! their control messages, stops them when every actor has used its env-step budget (or on
//! Ctrl-C), and prints the evaluation table.
//!
//! `--method` picks the member of the paper's comparison: the EXPO-FT family runs as the three
//! processes; `bc`, `bc-rtc-prefix` and `rtc` fine-tune nothing, so the run is the pretrained
//! checkpoint evaluated in-process under the same delay (the same summary either way).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use tracing::{info, warn};

use anyhow::{Context, Result, ensure};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rtexpo_config::{Latency, Method};
use rtexpo_ipc::{ControlCommand, Ipc, Role, SenderId, names, remove_domain};
use rtexpo_nets::{checkpoint, device};
use rtexpo_process::{TaskArgs, method_help};
use rtexpo_rollout::{ChunkDelay, ExecMode, PolicySource, run_episode};
use serde::Serialize;

use crate::report::{progress, wilson95};
use crate::supervise::{Exit, Happening, Policy, Restart, Supervisor};

/// What a training run starts from: `make pretrain` makes both.
#[derive(clap::Args)]
pub struct RunInputs {
    /// The pretrained base policy (`pretrain`'s checkpoint).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// The demonstrations the replay buffer starts with (`collect`'s MCAP file).
    #[arg(long)]
    pub demos: PathBuf,
}

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    task: TaskArgs,
    #[command(flatten)]
    run: RunInputs,
    /// Number of actor processes.
    #[arg(long, default_value_t = 1)]
    actors: u32,
    /// Number of inference servers: actor i asks server i mod K, and another while that one
    /// is down (it is restarted meanwhile).
    #[arg(long, default_value_t = 1)]
    servers: u32,
    /// Most requests in one forward pass of a server (default: --actors, so a server that
    /// takes over a gone one's actors batches them too; a batch also runs once every actor
    /// that asked in the last 2 s is in it, or before the earliest request's deadline).
    #[arg(long)]
    max_batch: Option<usize>,
    /// Seed of the learner (networks, minibatches).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Env-step budget of all actors together (default: rl.env_steps of the config).
    #[arg(long)]
    env_steps: Option<u64>,
    /// Folder for the logs, the final weights and summary.json (default:
    /// runs/<task>/train-seed<seed>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Evaluate the pretrained policy (rtc-prefix, no fine-tuning) on the same evaluation
    /// seeds first, for the table (0: skip).
    #[arg(long, default_value_t = 30)]
    baseline_episodes: usize,
    #[arg(long, default_value = "rt-expo-ft", long_help = method_help())]
    method: Method,
    /// Ablation: the learner decodes every backup noise seed instead of filtering with Q_f.
    #[arg(long)]
    no_noise_filter: bool,
    /// Evaluate every this many env steps (default: rl.eval_every).
    #[arg(long)]
    eval_every: Option<u64>,
    /// Episodes per intermediate evaluation (default: rl.eval_episodes).
    #[arg(long)]
    eval_episodes: Option<usize>,
    /// Episodes of the final evaluation (default: rl.final_eval_episodes).
    #[arg(long)]
    final_eval_episodes: Option<usize>,
    /// The actors' timeline: chunk-delay (lock-step on the paper's timeline, delay d from the
    /// config) or wall-clock (the control loop on the monotonic clock; the delay is the real
    /// latency plus --inject-latency-ms, at least the config's d). Both train and evaluate.
    #[arg(long, default_value = "chunk-delay")]
    latency: Latency,
    /// Wall-clock mode: extra latency added to every chunk, in milliseconds (the paper's robot
    /// experiments inject 100).
    #[arg(long, default_value_t = 0.0)]
    inject_latency_ms: f64,
    /// Print the summary as one JSON line on stdout instead of the table.
    #[arg(long)]
    json: bool,
    /// Continue the stopped run in --out (or this folder): the learner resumes from its state
    /// (replay log and checkpoint), each actor trains on for what is left of its budget.
    #[arg(long, value_name = "DIR")]
    resume: Option<PathBuf>,
    /// Write summary.json but print nothing (`rtexpo fault` prints its own table).
    #[arg(long, hide = true)]
    no_report: bool,
    /// The --actors actors run on other hosts (deploy/multihost/launch.sh actor-host starts
    /// them there with their env-step budgets): start the learner and the inference server
    /// only, count the actors' ActorDone (carried by the bridges) and send Shutdown when every
    /// one is done.
    #[arg(long)]
    remote_actors: bool,
    /// Service namespace of the run (default: one made up for this run). The bridges and
    /// processes on the other hosts must be given the same.
    #[arg(long)]
    namespace: Option<String>,
    /// Also start and supervise this host's bridge (`rtexpo-bridge --role learner-host`),
    /// listening on these Zenoh endpoints (e.g. tcp/0.0.0.0:7447).
    #[arg(long, value_name = "ENDPOINT")]
    bridge_listen: Vec<String>,
    /// Also start and supervise this host's bridge with this Zenoh configuration (json5).
    #[arg(long, value_name = "FILE")]
    bridge_config: Option<PathBuf>,
    #[command(flatten)]
    supervise: Policy,
    #[command(flatten)]
    faults: FaultArgs,
}

/// Most actors `rtexpo train` starts.
const MAX_ACTORS: usize = 64;

/// Most inference servers `rtexpo train` starts.
const MAX_SERVERS: u32 = 8;

/// The supervisor's name of inference server `k` of `servers`: `server` when there is one,
/// else `server<k>`.
pub fn server_name(k: u32, servers: u32) -> String {
    if servers == 1 {
        "server".into()
    } else {
        format!("server{k}")
    }
}

/// Faults injected into the processes on purpose (`rtexpo fault` sets these).
#[derive(clap::Args, Debug, Clone, Default)]
pub struct FaultArgs {
    #[command(flatten)]
    pub actor: rtexpo_process::ActorFaults,
    /// Fault injection: the learner publishes actor weights damaged from version V to the end
    /// of that burst of update calls.
    #[arg(long, value_name = "V")]
    pub fault_corrupt_weights_at: Option<u64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct EvalRow {
    pub env_steps: u64,
    /// Learner compute (update calls) behind these weights, in seconds.
    pub learner_seconds: f64,
    pub actor: u32,
    pub weights_version: u64,
    pub episodes: usize,
    pub successes: usize,
    pub success_rate: f64,
    pub ci95: [f64; 2],
}

#[derive(Debug, Serialize)]
struct Summary {
    task: String,
    method: Method,
    noise_filter: bool,
    seed: u64,
    actors: u32,
    env_steps: u64,
    delay: usize,
    exec_horizon: usize,
    latency: Latency,
    injected_latency_ms: f64,
    training_episodes: u64,
    training_successes: u64,
    update_calls: u64,
    seconds: f64,
    baseline: Option<EvalRow>,
    evals: Vec<EvalRow>,
    final_eval: Vec<EvalRow>,
    eval_seed: u64,
    /// Every exit of every incarnation of every process.
    exits: Vec<Exit>,
    /// What the supervisor saw and did: starts, exits, silences, restarts, faults injected.
    supervisor: Vec<Happening>,
    /// The learner's counts at its exit (transitions stored, duplicates dropped, ...).
    learner: Option<serde_json::Value>,
    /// Each actor's own summary (selection and round-trip times; in wall-clock mode the
    /// deadline counters: missed deadlines, jitter, chunk latency, late chunks, tail and hold
    /// steps).
    actor_summaries: Vec<serde_json::Value>,
    /// Inference servers.
    servers: u32,
    /// The most shared memory the run's iceoryx2 domain had resident (sampled every 100 ms),
    /// MiB.
    shm_peak_mib: f64,
}

/// Where actor `i` writes its own summary line.
fn actor_summary(out: &Path, i: u32) -> PathBuf {
    out.join(format!("actor{i}-summary.json"))
}

pub fn run(args: Args) -> Result<()> {
    run_with(args, &mut NoFaults)
}

/// [`run`] with `injector` acting on the processes while they run.
pub fn run_with(mut args: Args, injector: &mut dyn Injector) -> Result<()> {
    if let Some(dir) = &args.resume {
        args.out = Some(dir.clone());
    }
    let config = args.task.load_config()?;
    ensure!(args.actors >= 1, "--actors must be >= 1");
    ensure!(
        args.actors as usize <= MAX_ACTORS,
        "--actors {}: at most {MAX_ACTORS} (the services of a run are sized for them)",
        args.actors
    );
    ensure!(
        (1..=MAX_SERVERS).contains(&args.servers) && args.servers <= args.actors,
        "--servers {}: from 1 to min({MAX_SERVERS}, --actors {})",
        args.servers,
        args.actors
    );
    let total = args.env_steps.unwrap_or(config.rl.env_steps);
    let per_actor = total.div_ceil(args.actors as u64);
    let out = args.out.clone().unwrap_or_else(|| {
        PathBuf::from(format!("runs/{}/train-seed{}", args.task.name, args.seed))
    });
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    // Fail early on a bad checkpoint or demo file rather than in a child.
    checkpoint::load(&args.run.checkpoint, &device::inference())?;
    ensure!(
        args.run.demos.exists(),
        "{}: no such file",
        args.run.demos.display()
    );

    let timing = args
        .method
        .timing(config.chunk.delay, config.chunk.exec_horizon);
    let wall_clock = args.latency == Latency::WallClock;
    ensure!(
        !wall_clock || !args.method.per_step(),
        "--latency wall-clock needs a method with a chunk policy (not {}, which acts every step)",
        args.method
    );
    ensure!(
        !wall_clock || args.method.eval_mode() != Some("rtc-guided"),
        "--latency wall-clock --method {}: the inference server samples with prefix inpainting, \
         not guidance (bc-rtc-prefix is RTC on the clock)",
        args.method
    );
    // A method that fine-tunes nothing: evaluated in-process on the chunk-delay timeline; on
    // the clock, the server and actors run it without a learner.
    let learns = args.method.learns();
    if let (Some(mode), false) = (args.method.eval_mode(), wall_clock) {
        return run_pretrained(&args, &config, timing, mode.parse()?, &out);
    }
    let baseline = if args.baseline_episodes > 0 {
        let n = args.baseline_episodes;
        Some(evaluate_pretrained(
            &args,
            &config,
            timing,
            ExecMode::RtcPrefix,
            n,
        )?)
    } else {
        None
    };

    let tag = format!("{}{}", std::process::id(), args.seed);
    let namespace = args
        .namespace
        .clone()
        .unwrap_or_else(|| format!("train{tag}"));
    let bridged = !args.bridge_listen.is_empty() || args.bridge_config.is_some();
    let domain = format!("rtx{tag}_");
    let _ = remove_domain(&domain);
    // Where the three meet; the actor and the learner also get the task and the method.
    let max_actors = (args.actors as usize).max(5);
    let meet = vec![
        "--namespace".to_string(),
        namespace.clone(),
        "--ipc-domain".into(),
        domain.clone(),
        "--max-actors".into(),
        max_actors.to_string(),
        "--log-format".into(),
        rtexpo_process::log_format().name(),
    ];
    let mut common = meet.clone();
    common.extend([
        "--task".into(),
        args.task.name.clone(),
        "--method".into(),
        args.method.to_string(),
    ]);
    if let Some(c) = &args.task.config {
        common.extend(["--config".into(), c.display().to_string()]);
    }
    let resuming = args.resume.is_some();
    let state = out.join("state");
    if !resuming {
        // A fresh run: no state of an earlier run in this folder is continued, and no log of
        // a restarted incarnation of one is read as this run's.
        let _ = std::fs::remove_dir_all(&state);
        for entry in std::fs::read_dir(&out).into_iter().flatten().flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            let restarted = name
                .split_once("-r")
                .is_some_and(|(_, rest)| rest.starts_with(|c: char| c.is_ascii_digit()));
            if restarted && (name.ends_with(".mcap") || name.ends_with(".mcap.part")) {
                let _ = std::fs::remove_file(entry.path());
            }
        }
    }
    let mut launch = Launch {
        args: &args,
        out: out.clone(),
        state,
        meet,
        common,
        per_actor,
        steps: vec![0; args.actors as usize],
        offset: vec![0; args.actors as usize],
        resuming,
        logs_before: Default::default(),
    };
    if resuming {
        launch.steps_from_logs()?;
    }
    let ipc = Ipc::with_limits(
        &namespace,
        Some(&domain),
        rtexpo_ipc::Limits::for_actors(max_actors),
    )?
    .with_sender(SenderId::tool(0));
    let mut control = ipc.control_subscriber()?;
    let mut heartbeats = ipc.control_subscriber_on(names::HEARTBEAT)?;
    let mut shutdown = ipc.control_publisher()?;

    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the supervisor's runtime")?;
    let mut sup = Supervisor::new(args.supervise.clone(), &out, resuming);
    // The launcher's own log: the supervisor's warnings (restarts, silences, faults) as
    // foxglove.Log lines.
    let mut sup_log = rtexpo_process::open_log(
        Some(&out.join(log_name(
            "supervisor",
            if resuming {
                incarnation_logs(&out, "supervisor").len() as u32
            } else {
                0
            },
        ))),
        "supervisor",
        &args.task.name,
        serde_json::to_string(&config)?,
    )?;
    let mut flushed = Instant::now();
    let mut shm_peak_mib = 0f64;
    info!(
        "{} {}: {} actor(s) x {per_actor} env steps, d = {}, C = {}, seed {}; logs in {}",
        args.task.name,
        args.method,
        args.actors,
        timing.delay,
        timing.exec_horizon,
        args.seed,
        out.display()
    );
    let started = Instant::now();
    let total_budget = per_actor * args.actors as u64;
    let mut bar = progress(total_budget, "train");
    bar.inc(launch.steps.iter().sum::<u64>());
    let (mut episodes, mut successes, mut calls, mut recent) = (0u64, 0u64, 0u64, Vec::new());
    let mut evals: Vec<EvalRow> = Vec::new();
    let mut done: Vec<bool> = launch.steps.iter().map(|&s| s >= per_actor).collect();
    let mut interrupted = false;
    let outcome: Result<()> = runtime.block_on(async {
        use tokio::signal::unix::{SignalKind, signal};
        let mut sigint = signal(SignalKind::interrupt())?;
        let mut sigterm = signal(SignalKind::terminate())?;
        if bridged {
            sup.start("bridge", "rtexpo-bridge", &mut launch)?;
        }
        if learns {
            sup.start("learner", "rtexpo-learner", &mut launch)?;
        }
        for k in 0..args.servers {
            sup.start(
                &server_name(k, args.servers),
                "rtexpo-inference-server",
                &mut launch,
            )?;
        }
        for i in 0..args.actors {
            if done[i as usize] || args.remote_actors {
                continue;
            }
            sup.start(&format!("actor{i}"), "rtexpo-actor", &mut launch)?;
        }
        let mut tick = tokio::time::interval(Duration::from_millis(100));
        while !done.iter().all(|&d| d) {
            tokio::select! {
                _ = sigint.recv() => interrupted = true,
                _ = sigterm.recv() => interrupted = true,
                _ = tick.tick() => {}
            }
            if interrupted {
                break;
            }
            while let Ok(Some(m)) = heartbeats.try_recv() {
                sup.heartbeat(m.arg);
            }
            while let Ok(Some(m)) = control.try_recv() {
                let sender = m.sender();
                let actor = sender.index() as usize;
                match m.command() {
                    Some(ControlCommand::EpisodeEnd) if sender.role() == Role::Actor => {
                        episodes += 1;
                        successes += (m.flags & 1) as u64;
                        recent.push(m.flags & 1);
                        if actor < launch.steps.len() {
                            let now = (launch.offset[actor] + m.count).min(per_actor);
                            if now > launch.steps[actor] {
                                bar.inc(now - launch.steps[actor]);
                                launch.steps[actor] = now;
                            }
                        }
                    }
                    Some(ControlCommand::Progress) => calls = calls.max(m.value as u64),
                    Some(ControlCommand::Eval) => {
                        let (k, n) = (m.value as usize, m.flags as usize);
                        let ci = wilson95(k, n);
                        let row = EvalRow {
                            env_steps: launch.offset.get(actor).copied().unwrap_or(0) + m.count,
                            learner_seconds: 0.0,
                            actor: sender.index(),
                            weights_version: m.msg.policy_version,
                            episodes: n,
                            successes: k,
                            success_rate: k as f64 / n.max(1) as f64,
                            ci95: [ci.0, ci.1],
                        };
                        bar.println(&format!(
                            "eval at {} env steps (actor {}, weights {}): {k}/{n} = {:.0}%",
                            row.env_steps,
                            row.actor,
                            row.weights_version,
                            100.0 * row.success_rate
                        ));
                        evals.push(row);
                    }
                    Some(ControlCommand::ActorDone) if actor < done.len() => {
                        done[actor] = true;
                        let now = launch.offset[actor] + m.count;
                        launch.steps[actor] = launch.steps[actor].max(now);
                        sup.mark_done(&format!("actor{actor}"));
                    }
                    _ => {}
                }
            }
            let last: Vec<u32> = recent.iter().rev().take(20).copied().collect();
            bar.set_message(format!(
                "{episodes} episodes, last 20: {:.0}% success, {calls} update calls",
                100.0 * last.iter().sum::<u32>() as f64 / last.len().max(1) as f64
            ));
            let t = RunProgress {
                episodes,
                calls,
                elapsed: started.elapsed(),
            };
            injector.tick(&t, &mut sup)?;
            sup.tick(&mut launch)?;
            shm_peak_mib = shm_peak_mib.max(rtexpo_ipc::shm_usage(&domain).allocated_mib());
            if flushed.elapsed() >= Duration::from_secs(1) {
                if let Some(log) = &mut sup_log {
                    log.flush()?;
                }
                flushed = Instant::now();
            }
        }
        Ok(())
    });
    bar.finish();
    // Stop everyone and wait (children also see a terminal's Ctrl-C themselves).
    let _ = shutdown.shutdown();
    runtime.block_on(sup.stop(Duration::from_secs(60)))?;
    if let Some(log) = sup_log {
        log.finish()?;
    }
    while let Ok(Some(m)) = control.try_recv() {
        // The learner's last Progress message carries the final update-call count.
        if m.command() == Some(ControlCommand::Progress) {
            calls = calls.max(m.value as u64);
        }
    }
    drop((shutdown, control, heartbeats, ipc));
    let _ = remove_domain(&domain);
    recover_killed_logs(&out, args.actors, args.servers);
    let steps = launch.steps.clone();
    match update_seconds(&out) {
        _ if !learns => {}
        Ok(secs) => {
            for e in &mut evals {
                // Weights version v is the result of update calls 1..v-1.
                e.learner_seconds = secs
                    .iter()
                    .take(e.weights_version.saturating_sub(1) as usize)
                    .sum();
            }
        }
        Err(e) => warn!("no learner compute times ({e:#})"),
    }
    let final_eval: Vec<EvalRow> = {
        let mut last = std::collections::BTreeMap::new();
        for e in &evals {
            last.insert(e.actor, e.clone());
        }
        last.into_values().collect()
    };
    let summary = Summary {
        task: args.task.name.clone(),
        method: args.method,
        noise_filter: !args.no_noise_filter,
        seed: args.seed,
        actors: args.actors,
        env_steps: steps.iter().sum(),
        delay: timing.delay,
        exec_horizon: timing.exec_horizon,
        training_episodes: episodes,
        training_successes: successes,
        update_calls: calls,
        seconds: started.elapsed().as_secs_f64(),
        baseline,
        evals,
        final_eval,
        eval_seed: config.eval.seed,
        exits: sup.exits.clone(),
        supervisor: sup.happenings.clone(),
        learner: std::fs::read_to_string(out.join("final").join("learner-counts.json"))
            .ok()
            .and_then(|s| serde_json::from_str(&s).ok()),
        latency: args.latency,
        injected_latency_ms: args.inject_latency_ms,
        actor_summaries: (0..args.actors)
            .filter_map(|i| std::fs::read_to_string(actor_summary(&out, i)).ok())
            .filter_map(|line| serde_json::from_str(&line).ok())
            .collect(),
        servers: args.servers,
        shm_peak_mib,
    };
    if args.no_report {
        std::fs::write(
            out.join("summary.json"),
            serde_json::to_string_pretty(&summary)?,
        )?;
    } else {
        report(args.json, &summary, &out)?;
    }
    outcome?;
    if interrupted {
        warn!(
            "interrupted; logs and summary in {} (`rtexpo train --resume {}` goes on)",
            out.display(),
            out.display()
        );
        return Ok(());
    }
    // A process killed on purpose (a fault, or silence) was restarted; any other non-zero
    // exit is a failure of the run.
    let bad: Vec<String> = summary
        .exits
        .iter()
        .filter(|e| e.code != Some(0) && !e.killed)
        .map(|e| {
            format!(
                "{} (incarnation {}): {:?}",
                e.process, e.incarnation, e.code
            )
        })
        .collect();
    ensure!(
        bad.is_empty(),
        "processes did not exit cleanly: {}",
        bad.join(", ")
    );
    Ok(())
}

/// Writes `summary.json` into `out` and prints the table (or the JSON line with `--json`).
fn report(json: bool, summary: &Summary, out: &Path) -> Result<()> {
    std::fs::write(
        out.join("summary.json"),
        serde_json::to_string_pretty(summary)?,
    )?;
    if json {
        println!("{}", serde_json::to_string(summary)?);
    } else {
        print_table(summary);
    }
    Ok(())
}

/// Seconds of every update call in the learner logs of `out` (every incarnation's; a call
/// redone after a restart counts once, as its last run), in call order.
fn update_seconds(out: &Path) -> Result<Vec<f64>> {
    let mut by_call = std::collections::BTreeMap::new();
    for log in learner_logs(out) {
        // A killed incarnation may have logged no call.
        let calls =
            rtexpo_log::read_messages::<rtexpo_log::Scalar>(&log, "/learner/update_seconds")
                .unwrap_or_default();
        for (_, s) in calls {
            by_call.insert(s.step, s.value);
        }
    }
    anyhow::ensure!(
        !by_call.is_empty(),
        "no update calls logged in {}",
        out.display()
    );
    Ok(by_call.into_values().collect())
}

/// Finishes the MCAP logs of killed incarnations (`<name>.mcap.part`: everything up to their
/// last flush) into `<name>.mcap`, so that every log of the run reads as a whole file.
fn recover_killed_logs(out: &Path, actors: u32, servers: u32) {
    let names = std::iter::once("learner".to_string())
        .chain((0..servers).map(|k| server_name(k, servers)))
        .chain((0..actors).map(|i| format!("actor{i}")));
    for name in names {
        for log in incarnation_logs(out, &name) {
            let Some(finished) = log.to_str().and_then(|s| s.strip_suffix(".part")) else {
                continue;
            };
            // Into another name first: the recovered file's own `.part` is the input's name.
            let tmp = PathBuf::from(format!("{finished}.recovered"));
            let recovered = rtexpo_log::recover(&log, &tmp)
                .and_then(|r| Ok((r, std::fs::rename(&tmp, finished)?)));
            match recovered {
                Ok((r, ())) => {
                    info!(
                        log = finished,
                        messages = r.messages,
                        "recovered the log of a killed process"
                    );
                    let _ = std::fs::remove_file(&log);
                }
                Err(e) => {
                    warn!(log = %log.display(), error = format!("{e:#}"), "log not recovered")
                }
            }
        }
    }
}

/// The learner's MCAP logs in `out`, one per incarnation, in start order.
pub fn learner_logs(out: &Path) -> Vec<PathBuf> {
    incarnation_logs(out, "learner")
}

/// `<name>.mcap`, then `<name>-r1.mcap`, `<name>-r2.mcap`, ... while they exist.
pub fn incarnation_logs(out: &Path, name: &str) -> Vec<PathBuf> {
    (0..)
        .map(|n| out.join(log_name(name, n)))
        .take_while(|p| p.exists() || rtexpo_log::part_path(p).exists())
        .map(|p| {
            if p.exists() {
                p
            } else {
                rtexpo_log::part_path(&p)
            }
        })
        .collect()
}

/// The MCAP log file of incarnation `n` of process `name`.
fn log_name(name: &str, n: u32) -> String {
    if n == 0 {
        format!("{name}.mcap")
    } else {
        format!("{name}-r{n}.mcap")
    }
}

/// How far a run has come, for a fault injector.
pub struct RunProgress {
    pub episodes: u64,
    pub calls: u64,
    pub elapsed: Duration,
}

/// Something that acts on the running processes (`rtexpo fault`).
pub trait Injector {
    fn tick(&mut self, progress: &RunProgress, sup: &mut Supervisor) -> Result<()>;
}

/// No faults.
pub struct NoFaults;
impl Injector for NoFaults {
    fn tick(&mut self, _: &RunProgress, _: &mut Supervisor) -> Result<()> {
        Ok(())
    }
}

/// The command lines of a run's processes, for their first start and every restart.
struct Launch<'a> {
    args: &'a Args,
    out: PathBuf,
    state: PathBuf,
    meet: Vec<String>,
    common: Vec<String>,
    per_actor: u64,
    /// Env steps of each actor index so far (its episodes' ends).
    steps: Vec<u64>,
    /// Env steps of each actor index before its running incarnation started.
    offset: Vec<u64>,
    resuming: bool,
    /// Per process: logs a stopped run left (a resumed run's incarnations number after them).
    logs_before: std::collections::HashMap<String, u32>,
}

impl Launch<'_> {
    /// A resumed run: each actor's env steps from its logs' episode ends.
    fn steps_from_logs(&mut self) -> Result<()> {
        for i in 0..self.steps.len() {
            let mut total = 0u64;
            for log in incarnation_logs(&self.out, &format!("actor{i}")) {
                let ends = rtexpo_log::read_messages::<rtexpo_log::EpisodeEnd>(
                    &log,
                    &format!("/actor{i}/episode"),
                )
                .unwrap_or_default();
                total += ends
                    .iter()
                    .filter(|(_, e)| e.episode < u64::MAX / 2)
                    .map(|(_, e)| e.length as u64)
                    .sum::<u64>();
            }
            self.steps[i] = total.min(self.per_actor);
        }
        Ok(())
    }

    fn log(&mut self, name: &str, n: u32) -> Vec<String> {
        // A resumed run's incarnations write new logs after the stopped run's (counted once,
        // when the first starts).
        let out = &self.out;
        let before = *self.logs_before.entry(name.to_string()).or_insert_with(|| {
            if self.resuming {
                incarnation_logs(out, name).len() as u32
            } else {
                0
            }
        });
        let path = self.out.join(log_name(name, n + before));
        vec!["--log".into(), path.display().to_string()]
    }
}

impl Restart for Launch<'_> {
    fn args(&mut self, process: &str, n: u32) -> Vec<String> {
        let path = |p: &Path| p.display().to_string();
        let args = self.args;
        match process {
            "learner" => {
                let mut a = self.common.clone();
                a.extend(self.log("learner", n));
                a.extend([
                    "--checkpoint".into(),
                    path(&args.run.checkpoint),
                    "--demos".into(),
                    path(&args.run.demos),
                    "--seed".into(),
                    args.seed.to_string(),
                    "--out".into(),
                    path(&self.out.join("final")),
                    "--state-dir".into(),
                    path(&self.state),
                ]);
                if n > 0 || self.resuming {
                    a.push("--resume".into());
                }
                if args.no_noise_filter {
                    a.push("--no-noise-filter".into());
                }
                if args.latency == Latency::WallClock {
                    // The robot does not wait for update calls: the learner keeps pace.
                    a.push("--keep-pace".into());
                }
                if let Some(v) = args.faults.fault_corrupt_weights_at {
                    a.extend(["--fault-corrupt-weights-at".into(), v.to_string()]);
                }
                a
            }
            "bridge" => {
                let mut a = self.meet.clone();
                a.extend([
                    "--role".into(),
                    "learner-host".into(),
                    "--summary".into(),
                    path(&self.out.join("bridge.json")),
                    "--servers".into(),
                    args.servers.to_string(),
                ]);
                for e in &args.bridge_listen {
                    a.extend(["--listen".into(), e.clone()]);
                }
                if let Some(c) = &args.bridge_config {
                    a.extend(["--zenoh-config".into(), path(c)]);
                }
                a
            }
            server if server.starts_with("server") => {
                let k: u32 = server["server".len()..].parse().unwrap_or(0);
                let max_batch = args.max_batch.unwrap_or(args.actors as usize);
                let mut a = self.meet.clone();
                a.extend(self.log(server, n));
                a.extend([
                    "--checkpoint".into(),
                    path(&args.run.checkpoint),
                    // each server its own noise
                    "--seed".into(),
                    (args.seed + k as u64).to_string(),
                    "--index".into(),
                    k.to_string(),
                    "--max-batch".into(),
                    max_batch.max(1).to_string(),
                ]);
                a
            }
            actor => {
                let i: usize = actor.trim_start_matches("actor").parse().expect("actor<i>");
                // A restarted actor trains for what is left of its index's budget.
                self.offset[i] = self.steps[i];
                let left = self.per_actor.saturating_sub(self.steps[i]).max(1);
                let mut a = self.common.clone();
                a.extend(self.log(actor, n));
                a.extend([
                    "--index".into(),
                    i.to_string(),
                    "--servers".into(),
                    args.servers.to_string(),
                    "--env-steps".into(),
                    left.to_string(),
                    "--latency".into(),
                    args.latency.to_string(),
                    "--inject-latency-ms".into(),
                    args.inject_latency_ms.to_string(),
                    "--summary".into(),
                    path(&actor_summary(&self.out, i as u32)),
                ]);
                a.extend(args.faults.actor.to_args(i == 0));
                for (flag, v) in [
                    ("--eval-every", args.eval_every.map(|v| v.to_string())),
                    ("--eval-episodes", args.eval_episodes.map(|v| v.to_string())),
                    (
                        "--final-eval-episodes",
                        args.final_eval_episodes.map(|v| v.to_string()),
                    ),
                ] {
                    if let Some(v) = v {
                        a.extend([flag.to_string(), v]);
                    }
                }
                a
            }
        }
    }
}

/// A method that fine-tunes nothing: the pretrained checkpoint in its execution mode under the
/// run's delay, on the final-evaluation episodes; the same summary as a training run.
fn run_pretrained(
    args: &Args,
    config: &rtexpo_config::TaskConfig,
    timing: ChunkDelay,
    mode: ExecMode,
    out: &Path,
) -> Result<()> {
    let started = Instant::now();
    let n = args
        .final_eval_episodes
        .unwrap_or(config.rl.final_eval_episodes);
    info!(
        "{} {}: nothing to fine-tune; the pretrained policy ({}) on {n} episodes, d = {}, C = {}",
        args.task.name,
        args.method,
        mode.name(),
        timing.delay,
        timing.exec_horizon
    );
    let row = evaluate_pretrained(args, config, timing, mode, n)?;
    let summary = Summary {
        task: args.task.name.clone(),
        method: args.method,
        noise_filter: !args.no_noise_filter,
        seed: args.seed,
        actors: 0,
        env_steps: 0,
        delay: timing.delay,
        exec_horizon: timing.exec_horizon,
        training_episodes: 0,
        training_successes: 0,
        update_calls: 0,
        seconds: started.elapsed().as_secs_f64(),
        baseline: None,
        evals: vec![row.clone()],
        final_eval: vec![row],
        eval_seed: config.eval.seed,
        exits: Vec::new(),
        supervisor: Vec::new(),
        learner: None,
        latency: Latency::ChunkDelay,
        injected_latency_ms: 0.0,
        actor_summaries: Vec::new(),
        servers: 0,
        shm_peak_mib: 0.0,
    };
    report(args.json, &summary, out)?;
    Ok(())
}

/// The pretrained checkpoint in `mode` on `n` evaluation episodes.
fn evaluate_pretrained(
    args: &Args,
    config: &rtexpo_config::TaskConfig,
    timing: ChunkDelay,
    mode: ExecMode,
    n: usize,
) -> Result<EvalRow> {
    let (header, policy) = checkpoint::load(&args.run.checkpoint, &device::inference())?;
    let mut task = args.task.make_task()?;
    let mut bar = progress(n as u64, "pretrained");
    let mut k = 0;
    for i in 0..n {
        let seed = config.eval.seed + i as u64;
        let mut src = PolicySource::new(&policy, mode, ChaCha8Rng::seed_from_u64(seed));
        k += run_episode(task.as_mut(), &mut src, timing, policy.horizon(), seed)?.success as usize;
        bar.inc(1);
    }
    bar.finish();
    let ci = wilson95(k, n);
    Ok(EvalRow {
        env_steps: 0,
        learner_seconds: 0.0,
        actor: 0,
        weights_version: header.version,
        episodes: n,
        successes: k,
        success_rate: k as f64 / n as f64,
        ci95: [ci.0, ci.1],
    })
}

fn print_table(s: &Summary) {
    let timeline = match s.latency {
        Latency::ChunkDelay => "chunk-delay d=".to_string(),
        Latency::WallClock => format!("wall-clock ({} ms injected) d>=", s.injected_latency_ms),
    };
    println!(
        "\n{} {timeline}{} C={}, learner seed {}, {} actor(s), {} env steps, {} training episodes ({} successes), {} update calls, {:.0} s",
        s.task,
        s.delay,
        s.exec_horizon,
        s.seed,
        s.actors,
        s.env_steps,
        s.training_episodes,
        s.training_successes,
        s.update_calls,
        s.seconds
    );
    println!(
        "evaluation seeds {}.. (the same for every row)\n",
        s.eval_seed
    );
    println!("| policy | env steps | weights | success | 95% CI |");
    println!("|---|---:|---:|---:|---|");
    let row = |name: &str, r: &EvalRow| {
        println!(
            "| {name} | {} | {} | {}/{} = {:.0}% | [{:.0}%, {:.0}%] |",
            r.env_steps,
            r.weights_version,
            r.successes,
            r.episodes,
            100.0 * r.success_rate,
            100.0 * r.ci95[0],
            100.0 * r.ci95[1]
        )
    };
    if let Some(b) = &s.baseline {
        row("pretrained (rtc-prefix)", b);
    }
    for e in &s.evals {
        row(&format!("{} actor {}", s.method, e.actor), e);
    }
    if s.latency == Latency::WallClock {
        if s.baseline.is_some() {
            println!(
                "\nThe pretrained row ran in chunk-delay mode (in-process); the actors' rows on the clock."
            );
        }
        println!(
            "\n| actor | ticks | missed deadlines | jitter p99 | chunk latency p50 / p99 | d p50 | late chunks | tail steps | hold steps |"
        );
        println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|");
        for a in &s.actor_summaries {
            let n = |k: &str| a.get(k).and_then(|v| v.as_f64()).unwrap_or(f64::NAN);
            println!(
                "| {} | {} | {} | {:.2} ms | {:.0} / {:.0} ms | {} | {} | {} | {} ({:.2}%) |",
                n("actor"),
                n("ticks"),
                n("missed_deadlines"),
                n("jitter_ms_p99"),
                n("chunk_latency_ms_p50"),
                n("chunk_latency_ms_p99"),
                n("d_p50"),
                n("late_chunks"),
                n("tail_steps"),
                n("hold_steps"),
                100.0 * n("hold_steps") / n("ticks").max(1.0)
            );
        }
        if let Some(l) = &s.learner {
            print_learner_pace(l, &s.actor_summaries);
        }
    }
}

/// Whether the learner kept pace with actors on the clock: what the actors built against what
/// it stored, the resends, the update calls it ran, cut short or left due, and how long after
/// the last actor's end it stopped.
fn print_learner_pace(l: &serde_json::Value, actors: &[serde_json::Value]) {
    let n = |v: &serde_json::Value, k: &str| v.get(k).and_then(|x| x.as_f64()).unwrap_or(f64::NAN);
    let sum = |k: &str| actors.iter().map(|a| n(a, k)).sum::<f64>();
    let actors_end = actors
        .iter()
        .map(|a| n(a, "train_end_ns"))
        .fold(f64::NAN, f64::max);
    println!(
        "
| transitions built (actors) | stored (learner) | resent | overwritten in stream | update calls run / due | calls cut (critic steps cut) | learner stopped after the actors |"
    );
    println!("|---:|---:|---:|---:|---:|---:|---:|");
    println!(
        "| {} | {} | {} | {} | {} / {} | {} ({}) | {:.1} s |",
        sum("transitions_published"),
        n(l, "transitions_stored"),
        sum("transitions_resent"),
        n(l, "overwritten_in_stream"),
        n(l, "update_calls"),
        n(l, "calls_due"),
        n(l, "calls_cut"),
        n(l, "critic_steps_cut"),
        (n(l, "stopped_ns") - actors_end) * 1e-9
    );
}
