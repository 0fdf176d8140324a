//! `rtexpo bench system`: the latencies and rates of the running system, measured on the real
//! parts in one run: the actor's edit + Q selection, the actor <-> inference-server round trip
//! (a real server process; the server's model time subtracted; measured as the wall-clock
//! actor runs, its thread at SCHED_FIFO and the CPUs' wake-up latency bounded by a PM QoS
//! request, and again without the PM QoS request),
//! the learner's update call,
//! and env steps per second with 1 and 2 actor processes sharing one inference server.
//! Beside them, the machine's own stalls (a thread per CPU reading the clock in a loop): on a
//! virtual machine the host takes the CPUs away for tens to hundreds of microseconds many times
//! a second, which sets a floor under every tail here.

use rtexpo_log::stats::percentile;
use rtexpo_process::{TaskArgs, spawn_binary};
use std::path::{Path, PathBuf};
use std::process::Child;
use std::time::{Duration, Instant};
use tracing::info;

use anyhow::{Context, Result, bail, ensure};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rtexpo_ipc::{ChunkRequest, ControlCommand, Ipc, Role, SenderId, names, remove_domain};
use rtexpo_learner::replay::Replay;
use rtexpo_learner::update::Learner;
use rtexpo_nets::{BasePolicy, FlowConfig, Normalizer, Stats, checkpoint, device};
use rtexpo_rollout::ChunkTransition;
use rtexpo_select::Chooser;
use rtexpo_select::{ActorNets, AgentDims, InputNorm};
use serde::Serialize;

#[derive(clap::Args)]
pub struct SystemArgs {
    #[command(flatten)]
    task: TaskArgs,
    /// Base-policy checkpoint for the update call and the env-step rates (the pretrained one;
    /// `make pretrain` makes it).
    #[arg(long, default_value = "runs/ball_balance/pretrained.ckpt")]
    checkpoint: PathBuf,
    /// Timed selections.
    #[arg(long, default_value_t = 1000)]
    selections: usize,
    /// Timed chunk round trips (each of the three rows); a p99 is their 10th-longest at the
    /// default.
    #[arg(long, default_value_t = 1000)]
    round_trips: usize,
    /// Timed update calls.
    #[arg(long, default_value_t = 1)]
    update_calls: usize,
    /// Env steps per actor in each env-step-rate measurement.
    #[arg(long, default_value_t = 480)]
    steps: u64,
    #[arg(long)]
    json: bool,
}

#[derive(Serialize)]
struct Report {
    /// With the CPU wake-up latency bounded, as the wall-clock actor selects.
    selection_ms_p50: f64,
    selection_ms_p99: f64,
    selection_candidates: usize,
    /// With the CPU wake-up latency bounded (as the wall-clock actor runs), if granted.
    round_trip_minus_model_us_p50: f64,
    round_trip_minus_model_us_p99: f64,
    round_trip_us_p50: f64,
    /// The wake-up latency request: `None` if granted, else why not.
    wake_latency_refused: Option<String>,
    /// Real-time priority (SCHED_FIFO) for the selecting and the round-trip client's thread,
    /// as the wall-clock actor's: `None` if granted, else why not.
    realtime_refused: Option<String>,
    /// Without the request: idle CPUs may halt between events.
    round_trip_minus_model_idle_us_p50: f64,
    round_trip_minus_model_idle_us_p99: f64,
    /// With the request, while a learner runs update calls on the same cores (at SCHED_IDLE,
    /// as the learner process runs).
    round_trip_minus_model_learning_us_p50: f64,
    round_trip_minus_model_learning_us_p99: f64,
    /// p99 of the two parts of the time that is not the model's, `[to the pass, back]`, in the
    /// three rows above (bounded wake-up, idle CPUs free to halt, beside a learner).
    round_trip_parts_us_p99: [[f64; 2]; 3],
    /// Update calls the background learner finished meanwhile.
    background_update_calls: usize,
    round_trip_payload_floats: usize,
    update_call_s: f64,
    critic_steps_per_s: f64,
    utd: usize,
    env_steps_per_s_1_actor: f64,
    env_steps_per_s_2_actors: f64,
    candidates: usize,
    rayon_threads: Option<String>,
    /// The machine's stalls, measured before the selections and after the quiet round trips.
    stalls: Stalls,
}

/// What a thread spinning on each CPU saw of the machine: every gap between two consecutive
/// clock readings longer than [`Stalls::GAP_US`] is time the thread did not run (the host, an
/// interrupt or another task had the CPU).
#[derive(Serialize, Default)]
struct Stalls {
    seconds_per_cpu: f64,
    cpus: usize,
    /// Gaps over 50 us, per second and CPU.
    over_50us_per_s: f64,
    /// Gaps over 200 us, per second and CPU.
    over_200us_per_s: f64,
    longest_us: f64,
    /// The share of the time lost in gaps over [`Stalls::GAP_US`].
    lost_fraction: f64,
}

impl Stalls {
    const GAP_US: f64 = 10.0;

    /// One thread pinned to each CPU, each spinning for `time` at normal priority (a
    /// real-time spinner would be throttled by the kernel), at once.
    fn measure(time: Duration) -> Vec<f64> {
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        std::thread::scope(|scope| {
            let threads: Vec<_> = (0..cpus)
                .map(|cpu| scope.spawn(move || spin_gaps(cpu, time)))
                .collect();
            threads
                .into_iter()
                .flat_map(|t| t.join().expect("stall thread"))
                .collect()
        })
    }

    /// The summary of gaps `gaps_us` seen over `seconds_per_cpu` on each of `cpus`.
    fn of(gaps_us: &[f64], seconds_per_cpu: f64, cpus: usize) -> Self {
        let cpu_s = seconds_per_cpu * cpus as f64;
        let per_s = |over: f64| gaps_us.iter().filter(|&&g| g > over).count() as f64 / cpu_s;
        Self {
            seconds_per_cpu,
            cpus,
            over_50us_per_s: per_s(50.0),
            over_200us_per_s: per_s(200.0),
            longest_us: gaps_us.iter().copied().fold(0.0, f64::max),
            lost_fraction: gaps_us.iter().sum::<f64>() * 1e-6 / cpu_s,
        }
    }
}

/// The gaps (us) over [`Stalls::GAP_US`] between consecutive clock readings of a thread
/// spinning on `cpu` for `time`.
fn spin_gaps(cpu: usize, time: Duration) -> Vec<f64> {
    // SAFETY: a zeroed cpu_set_t is the empty set; CPU_SET stays inside it for cpu < 1024, and
    // sched_setaffinity(0, ..) pins the calling thread. Unpinned (the error ignored), the
    // spinner still sees the stalls of whichever CPU it is on.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if cpu < 1024 {
            libc::CPU_SET(cpu, &mut set);
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
        }
    }
    let start = Instant::now();
    let (mut last, mut gaps) = (start, Vec::new());
    while last - start < time {
        let now = Instant::now();
        let gap_us = (now - last).as_secs_f64() * 1e6;
        if gap_us > Stalls::GAP_US {
            gaps.push(gap_us);
        }
        last = now;
    }
    gaps
}

fn dims(config: &rtexpo_config::TaskConfig, spec: &rtexpo_tasks::TaskSpec) -> AgentDims {
    AgentDims {
        critic_obs_dim: spec.critic_obs_dim,
        policy_obs_dim: spec.policy_obs_dim,
        action_dim: spec.action_dim,
        horizon: config.chunk.horizon,
        exec_horizon: config.chunk.exec_horizon,
        delay: config.chunk.delay,
    }
}

fn actor_nets(config: &rtexpo_config::TaskConfig, spec: &rtexpo_tasks::TaskSpec) -> ActorNets {
    let d = dims(config, spec);
    let norm = InputNorm {
        critic_obs: Stats::identity(d.critic_obs_dim),
        action: Stats::identity(d.action_dim),
        action_half_range: None,
    };
    let rl = &config.rl;
    ActorNets::init(
        d,
        norm,
        &spec.action_mask,
        &rl.hidden,
        rl.ensemble,
        rl.edit_scale,
        &device::inference(),
    )
}

struct Domain {
    prefix: String,
    /// Each child with the file its stderr goes to.
    children: Vec<(Child, PathBuf)>,
}

impl Domain {
    /// Starts `bin` with its stderr in `dir/<bin>-<k>.log`.
    fn spawn(&mut self, bin: &str, args: &[String], dir: &Path) -> Result<()> {
        let log = dir.join(format!("{bin}-{}.log", self.children.len()));
        let file =
            std::fs::File::create(&log).with_context(|| format!("creating {}", log.display()))?;
        self.children
            .push((spawn_binary(bin, args, file.into())?, log));
        Ok(())
    }

    /// Fails with the child's last stderr line if a child has exited.
    fn check(&mut self) -> Result<()> {
        for (c, log) in &mut self.children {
            if let Some(status) = c.try_wait()? {
                let text = std::fs::read_to_string(&*log).unwrap_or_default();
                let last = text.lines().last().unwrap_or("(no output)");
                bail!("a child process exited early ({status}): {last}");
            }
        }
        Ok(())
    }
}

impl Drop for Domain {
    fn drop(&mut self) {
        for (c, _) in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
        let _ = remove_domain(&self.prefix);
    }
}

/// The arguments that make a process join the run's services.
fn common(ns: &str, domain: &str) -> Vec<String> {
    ["--namespace", ns, "--ipc-domain", domain]
        .iter()
        .map(|s| s.to_string())
        .collect()
}

/// Round trips against a real server process serving a small model (its model time is
/// subtracted, so the model size does not matter; the payload is the real N x H x A).
fn round_trips(
    args: &SystemArgs,
    config: &rtexpo_config::TaskConfig,
    spec: &rtexpo_tasks::TaskSpec,
    tmp: &Path,
) -> Result<Trips> {
    let mut small = FlowConfig::new(spec.policy_obs_dim, spec.action_dim, config.chunk.horizon);
    (
        small.channel_dim,
        small.channel_hidden_dim,
        small.token_hidden_dim,
        small.num_blocks,
    ) = (16, 32, 8, 1);
    let policy = BasePolicy::new(
        small.clone(),
        Normalizer {
            obs: Stats::identity(spec.policy_obs_dim),
            action: Stats::identity(spec.action_dim),
        },
        small.init(&device::inference()),
        1,
    );
    let ckpt = tmp.join("small.ckpt");
    checkpoint::save(
        &ckpt,
        &args.task.name,
        &policy,
        0,
        serde_json::json!({"bench": true}),
    )?;
    let (ns, prefix) = (
        format!("bench{}", std::process::id()),
        format!("rtxbench{}_", std::process::id()),
    );
    let _ = remove_domain(&prefix);
    let mut dom = Domain {
        prefix: prefix.clone(),
        children: Vec::new(),
    };
    let mut a = common(&ns, &prefix);
    a.extend(["--checkpoint".into(), ckpt.display().to_string()]);
    dom.spawn("rtexpo-inference-server", &a, tmp)?;
    let ipc = Ipc::new(&ns, Some(&prefix))?.with_sender(SenderId::tool(1));
    let mut client = ipc.chunk_client()?;
    let obs = vec![0.1f32; spec.policy_obs_dim];
    let d = config.chunk.delay;
    let prefix_actions = vec![0.0f32; d * spec.action_dim];
    let req = ChunkRequest {
        obs: &obs,
        prefix: &prefix_actions,
        d: d as u32,
        n: config.rl.candidates as u32,
        horizon: config.chunk.horizon as u32,
        action_dim: spec.action_dim as u32,
        policy_version: 0,
        obs_stamp_ns: 0,
        slack_us: 0,
        noise: None,
    };
    // Wait for the server to come up.
    let start = Instant::now();
    loop {
        match client.call(&req, Duration::from_secs(5)) {
            Ok(_) => break,
            Err(_) if start.elapsed() < Duration::from_secs(30) => {
                std::thread::sleep(Duration::from_millis(100))
            }
            Err(e) => return Err(e).context("the inference server did not answer"),
        }
    }
    let mut trips = Trips::default();
    // The client at the wall-clock actor's priority; the server (started above) as it runs.
    let _rt = rtexpo_process::realtime::realtime_scope();
    // Untimed: every response sample of the pool touched once, as in a running system.
    for _ in 0..WARM_UP_TRIPS {
        client.call(&req, Duration::from_secs(5))?;
    }
    for _ in 0..args.round_trips {
        let r = client.call(&req, Duration::from_secs(5))?;
        let h = &r.header;
        let rtt_us = r.rtt_ms * 1e3;
        // the response was stamped when its sample was loaned, after the pass
        let server_us = h.msg.stamp_ns.saturating_sub(h.request_stamp_ns) as f64 * 1e-3;
        let infer_us = h.infer_ms as f64 * 1e3;
        trips.total.push(rtt_us);
        trips.net.push((rtt_us - infer_us).max(0.0));
        trips.to_pass.push((server_us - infer_us).max(0.0));
        trips.back.push((rtt_us - server_us).max(0.0));
    }
    drop(client);
    drop(ipc);
    drop(dom);
    Ok(trips)
}

/// How long each stall measurement spins on every CPU.
const STALL_TIME: Duration = Duration::from_secs(1);

/// Round trips made before the timed ones.
const WARM_UP_TRIPS: usize = 50;

/// Round-trip times (us), and the two parts of the time that is not the model's.
#[derive(Default)]
struct Trips {
    total: Vec<f64>,
    /// `total` less the server's model time.
    net: Vec<f64>,
    /// Request written -> response loaned, less the model time: the server waking, taking the
    /// request and setting up the pass.
    to_pass: Vec<f64>,
    /// Response loaned -> response taken: the payload written, sent, the actor woken.
    back: Vec<f64>,
}

/// Synthetic transitions of the right sizes (the update call's cost does not depend on values).
fn synthetic_replay(d: &AgentDims, rng: &mut ChaCha8Rng) -> Replay {
    let mut replay = Replay::new(d.exec_horizon, true);
    let mut v = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-0.5..0.5)).collect() };
    for e in 0..40u64 {
        let mut ep = Vec::new();
        for k in 0..8 {
            ep.push(ChunkTransition {
                policy_obs: v(d.policy_obs_dim),
                prefix: if k == 0 {
                    vec![]
                } else {
                    v(d.delay * d.action_dim)
                },
                critic_obs: v(d.critic_obs_dim),
                action: v(d.window_dim()),
                base_action: v(d.window_dim()),
                reward: if k == 7 { 1.0 } else { 0.0 },
                next_critic_obs: v(d.critic_obs_dim),
                next_policy_obs: v(d.policy_obs_dim),
                next_prefix: v(d.delay * d.action_dim),
                terminated: k == 7,
                success: k == 7,
                episode: e,
                ..Default::default()
            });
        }
        replay.add_demo_episode(ep, d.action_dim);
    }
    replay
}

/// A learner with the checkpoint's base policy (or a fresh one of the configured size), for
/// update calls on synthetic data.
fn learner(
    config: &rtexpo_config::TaskConfig,
    spec: &rtexpo_tasks::TaskSpec,
    checkpoint: &Path,
) -> Result<Learner> {
    let a = spec.action_dim;
    let base = match checkpoint::load(checkpoint, &device::inference()) {
        Ok((_, p)) => p,
        Err(e) => {
            info!("{e}; timing a freshly initialized base policy of the configured size");
            let f = config.flow(spec.policy_obs_dim, spec.action_dim);
            BasePolicy::new(
                f.clone(),
                Normalizer {
                    obs: Stats::identity(spec.policy_obs_dim),
                    action: Stats::identity(a),
                },
                f.init(&device::inference()),
                config.chunk.flow_steps,
            )
        }
    };
    let d = dims(config, spec);
    let norm = InputNorm {
        critic_obs: Stats::identity(d.critic_obs_dim),
        action: base.norm.action.clone(),
        action_half_range: None,
    };
    Learner::new(
        config.rl.clone(),
        d,
        norm,
        base,
        &spec.action_mask,
        vec![],
        0,
    )
}

/// Env steps per second of `n` actor processes (chunk-delay, no training) sharing one server.
fn env_rate(
    args: &SystemArgs,
    config: &rtexpo_config::TaskConfig,
    spec: &rtexpo_tasks::TaskSpec,
    n: u32,
    tmp: &Path,
) -> Result<f64> {
    let (ns, prefix) = (
        format!("benchenv{}{n}", std::process::id()),
        format!("rtxbenv{}{n}_", std::process::id()),
    );
    let _ = remove_domain(&prefix);
    let mut dom = Domain {
        prefix: prefix.clone(),
        children: Vec::new(),
    };
    let ipc = Ipc::new(&ns, Some(&prefix))?.with_sender(SenderId::tool(2));
    let mut control = ipc.control_subscriber()?;
    let mut shutdown = ipc.control_publisher()?;
    let blob = actor_nets(config, spec).encode()?;
    let mut weights = ipc.weights_publisher(names::ACTOR_NETS, blob.len() * 5 / 4)?;
    weights.publish(1, rtexpo_select::actor_nets::WEIGHTS_FORMAT, &blob)?;
    let mut a = common(&ns, &prefix);
    a.extend(["--checkpoint".into(), args.checkpoint.display().to_string()]);
    dom.spawn("rtexpo-inference-server", &a, tmp)?;
    let start = Instant::now();
    for i in 0..n {
        let mut a = common(&ns, &prefix);
        a.extend([
            "--task".into(),
            args.task.name.clone(),
            "--index".into(),
            i.to_string(),
            "--no-train".into(),
            "--env-steps".into(),
            args.steps.to_string(),
            "--eval-every".into(),
            "0".into(),
            "--final-eval-episodes".into(),
            "0".into(),
        ]);
        if let Some(config) = &args.task.config {
            a.extend(["--config".into(), config.display().to_string()]);
        }
        dom.spawn("rtexpo-actor", &a, tmp)?;
    }
    let (mut done, mut steps) = (0, vec![0u64; n as usize]);
    while done < n {
        dom.check()?;
        weights.serve()?;
        let _ = control.wait(Duration::from_millis(100));
        while let Ok(Some(m)) = control.try_recv() {
            if m.sender().role() != Role::Actor {
                continue;
            }
            if m.command() == Some(ControlCommand::ActorDone) {
                done += 1;
                steps[m.sender().index() as usize] = m.count;
            }
        }
        ensure!(
            start.elapsed() < Duration::from_secs(900),
            "actors did not finish in 15 minutes"
        );
    }
    let rate = steps.iter().sum::<u64>() as f64 / start.elapsed().as_secs_f64();
    let _ = shutdown.shutdown();
    std::thread::sleep(Duration::from_millis(500));
    // Our ports go first, then `dom` stops the children and removes the domain.
    drop((shutdown, weights, control, ipc));
    drop(dom);
    Ok(rate)
}

pub fn run(args: SystemArgs) -> Result<()> {
    let config = args.task.load_config()?;
    let spec = args.task.make_task()?.spec().clone();
    let tmp = std::env::temp_dir().join(format!("rtexpo-bench-{}", std::process::id()));
    std::fs::create_dir_all(&tmp)?;
    let n = config.rl.candidates;
    let (h, a) = (config.chunk.horizon, spec.action_dim);
    let mut rng = ChaCha8Rng::seed_from_u64(0);

    info!("the machine's stalls, a spinning thread per CPU for 1 s");
    let mut stall_gaps = Stalls::measure(STALL_TIME);
    info!(
        "selection ({n} edits + {} Q evaluations) x {}",
        2 * n * 2,
        args.selections
    );
    // As the wall-clock actor runs: no CPU takes longer than the shallowest idle state to wake,
    // and the selecting thread at real-time priority.
    let wake = rtexpo_process::realtime::request_wake_latency(0);
    let mut chooser = Chooser::new(actor_nets(&config, &spec), ChaCha8Rng::seed_from_u64(1));
    let chunks: Vec<f32> = (0..n * h * a)
        .map(|_| rng.random_range(-0.3..0.3))
        .collect();
    let obs: Vec<f32> = (0..spec.critic_obs_dim)
        .map(|_| rng.random_range(-0.3..0.3))
        .collect();
    for _ in 0..10 {
        chooser.choose(&obs, &chunks, n, config.chunk.delay)?;
    }
    let rt = rtexpo_process::realtime::realtime_scope();
    let realtime_refused = rt.as_ref().err().cloned();
    let sel: Vec<f64> = (0..args.selections)
        .map(|_| {
            chooser
                .choose(&obs, &chunks, n, config.chunk.delay)
                .map(|c| c.ms)
        })
        .collect::<Result<_>>()?;
    drop(rt);

    info!("{} chunk round trips to a server process", args.round_trips);
    let quiet = round_trips(&args, &config, &spec, &tmp)?;
    info!("the machine's stalls again");
    stall_gaps.extend(Stalls::measure(STALL_TIME));
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let stalls = Stalls::of(&stall_gaps, 2.0 * STALL_TIME.as_secs_f64(), cpus);
    let wake_latency_refused = wake.err();
    info!(
        "{} chunk round trips again, idle CPUs free to halt",
        args.round_trips
    );
    let idle = round_trips(&args, &config, &spec, &tmp)?;

    info!(
        "{} learner update call(s) (UTD {})",
        args.update_calls, config.rl.utd
    );
    let mut learner = learner(&config, &spec, &args.checkpoint)?;
    let replay = synthetic_replay(&learner.dims, &mut rng);
    let mut calls = Vec::new();
    for _ in 0..args.update_calls.max(1) {
        calls.push(learner.update_call(&replay, 1.0)?.seconds);
    }
    let update_call_s = calls.iter().sum::<f64>() / calls.len() as f64;

    info!(
        "{} chunk round trips while the learner runs update calls at SCHED_IDLE",
        args.round_trips
    );
    let wake = rtexpo_process::realtime::request_wake_latency(0);
    let stop = std::sync::atomic::AtomicBool::new(false);
    let (learning, background_update_calls) = std::thread::scope(|scope| {
        let busy = scope.spawn(|| -> Result<usize> {
            // Per thread on Linux: this thread and the decode threads it starts.
            let _ = rtexpo_process::realtime::background_priority();
            let mut n = 0;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                learner.update_call(&replay, 1.0)?;
                n += 1;
            }
            Ok(n)
        });
        // Let the learner get going first.
        std::thread::sleep(Duration::from_secs(1));
        let trips = round_trips(&args, &config, &spec, &tmp);
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        let calls = busy
            .join()
            .map_err(|_| anyhow::anyhow!("the background learner panicked"))?;
        anyhow::Ok((trips?, calls?))
    })?;
    drop(wake);
    drop(learner);

    let has_ckpt = args.checkpoint.exists();
    let (r1, r2) = if has_ckpt {
        info!("env steps/s, 1 actor ({} steps)", args.steps);
        let r1 = env_rate(&args, &config, &spec, 1, &tmp)?;
        info!("env steps/s, 2 actors ({} steps each)", args.steps);
        (r1, env_rate(&args, &config, &spec, 2, &tmp)?)
    } else {
        info!(
            "{} missing: env-step rates skipped (make pretrain)",
            args.checkpoint.display()
        );
        (f64::NAN, f64::NAN)
    };
    let _ = std::fs::remove_dir_all(&tmp);
    let report = Report {
        selection_ms_p50: percentile(&sel, 0.5),
        selection_ms_p99: percentile(&sel, 0.99),
        selection_candidates: 2 * n,
        round_trip_minus_model_us_p50: percentile(&quiet.net, 0.5),
        round_trip_minus_model_us_p99: percentile(&quiet.net, 0.99),
        round_trip_us_p50: percentile(&quiet.total, 0.5),
        wake_latency_refused,
        realtime_refused,
        round_trip_minus_model_idle_us_p50: percentile(&idle.net, 0.5),
        round_trip_minus_model_idle_us_p99: percentile(&idle.net, 0.99),
        round_trip_minus_model_learning_us_p50: percentile(&learning.net, 0.5),
        round_trip_minus_model_learning_us_p99: percentile(&learning.net, 0.99),
        round_trip_parts_us_p99: [&quiet, &idle, &learning]
            .map(|t| [percentile(&t.to_pass, 0.99), percentile(&t.back, 0.99)]),
        background_update_calls,
        round_trip_payload_floats: 2 * n * h * a,
        update_call_s,
        critic_steps_per_s: config.rl.utd as f64 / update_call_s,
        utd: config.rl.utd,
        env_steps_per_s_1_actor: r1,
        env_steps_per_s_2_actors: r2,
        candidates: n,
        rayon_threads: std::env::var("RAYON_NUM_THREADS").ok(),
        stalls,
    };
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    println!("| measurement | p50 | p99 | p99 to the pass / back | target |");
    println!("|---|---:|---:|---:|---|");
    let parts = |i: usize| {
        let [to, back] = report.round_trip_parts_us_p99[i];
        format!("{to:.0} / {back:.0} us")
    };
    println!(
        "| actor selection: {} edits + {} Q evaluations (2 critics x {} candidates), {} | {:.2} ms | {:.2} ms | | p99 <= 1 ms |",
        n,
        4 * n,
        2 * n,
        match &report.realtime_refused {
            None => "SCHED_FIFO and CPU wake-up latency bounded, as the wall-clock actor runs",
            Some(_) => "CPU wake-up latency bounded (real-time priority refused)",
        },
        report.selection_ms_p50,
        report.selection_ms_p99
    );
    // the same privilege as the selection's: the round trips' scope got what it got
    let client = match &report.realtime_refused {
        None => "client at SCHED_FIFO",
        Some(_) => "client at normal priority (real-time refused)",
    };
    let wake = match &report.wake_latency_refused {
        None => format!(
            "{client}, CPU wake-up latency bounded (PM QoS 0 us), as the wall-clock actor runs"
        ),
        Some(e) => format!("{client}, PM QoS request refused: {e}"),
    };
    println!(
        "| actor <-> server chunk round trip minus model time (N={n}, {} floats back), {wake} | {:.0} us | {:.0} us | {} | p99 <= 100 us |",
        report.round_trip_payload_floats,
        report.round_trip_minus_model_us_p50,
        report.round_trip_minus_model_us_p99,
        parts(0)
    );
    println!(
        "| the same round trip, idle CPUs free to halt (no PM QoS request) | {:.0} us | {:.0} us | {} | |",
        report.round_trip_minus_model_idle_us_p50,
        report.round_trip_minus_model_idle_us_p99,
        parts(1)
    );
    println!(
        "| the same round trip (PM QoS) while a learner runs update calls at SCHED_IDLE on the same cores ({} calls meanwhile) | {:.0} us | {:.0} us | {} | p99 <= 200 us |",
        report.background_update_calls,
        report.round_trip_minus_model_learning_us_p50,
        report.round_trip_minus_model_learning_us_p99,
        parts(2)
    );
    println!();
    println!("| measurement | value |");
    println!("|---|---:|");
    println!(
        "| learner update call (UTD {}, batch {}; target <= 6 s) | {:.1} s |",
        config.rl.utd, config.rl.batch_size, update_call_s
    );
    println!(
        "| critic steps/s inside update calls | {:.2} |",
        report.critic_steps_per_s
    );
    println!("| env steps/s, 1 actor (chunk-delay, N={n}) | {:.1} |", r1);
    println!("| env steps/s, 2 actors sharing one server | {:.1} |", r2);
    let st = &report.stalls;
    println!(
        "| the machine's stalls (a thread spinning on each of {} CPUs, {:.0} s each, before the selections and after the quiet round trips): gaps over 50 us / over 200 us per second and CPU; longest; time lost | {:.0} / {:.1} per s; {:.0} us; {:.2}% |",
        st.cpus,
        st.seconds_per_cpu,
        st.over_50us_per_s,
        st.over_200us_per_s,
        st.longest_us,
        100.0 * st.lost_fraction
    );
    println!(
        "RAYON_NUM_THREADS={}; {} selections, {} round trips, {} update call(s), {} env steps per actor",
        report.rayon_threads.as_deref().unwrap_or("unset"),
        args.selections,
        args.round_trips,
        calls.len(),
        args.steps
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stalls_count_gaps_per_second_and_cpu() {
        // 2 CPUs for 1 s each: 4 gaps, two over 50 us and one over 200 us.
        let s = Stalls::of(&[20.0, 60.0, 300.0, 20.0], 1.0, 2);
        assert_eq!(s.over_50us_per_s, 1.0);
        assert_eq!(s.over_200us_per_s, 0.5);
        assert_eq!(s.longest_us, 300.0);
        assert!((s.lost_fraction - 400e-6 / 2.0).abs() < 1e-12);
    }

    #[test]
    fn a_spinning_thread_sees_its_gaps() {
        let gaps = spin_gaps(0, Duration::from_millis(20));
        assert!(gaps.iter().all(|&g| g > Stalls::GAP_US));
    }
}
