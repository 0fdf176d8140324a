//! `rtexpo-actor`: one simulated robot. At every chunk boundary it edits the window of each of
//! the N base chunks the inference server sent, scores the 2N candidates with two sampled
//! critics on the latest observation and executes the best (paper section 4.2); every executed
//! window goes to the learner as a chunk transition; new critic/edit weights are taken between
//! chunks.
//!
//! Latency conditions (ARCHITECTURE.md, "The chunk-delay timeline"): `chunk-delay` runs lock-step on the paper's timeline (the
//! next chunk is requested when d steps of the window remain, the simulation waits for it);
//! `wall-clock` runs the 30 Hz loop on the monotonic clock and never waits (see
//! [`wallclock`]).

mod actor;
mod args;
mod builder;
mod chunk_delay;
mod outbox;
mod requests;
mod sensor;
mod summary;
mod wallclock;

use std::sync::atomic::Ordering;
use std::time::Duration;

use anyhow::Result;
use clap::Parser;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rtexpo_config::{Acts, Latency};
use rtexpo_ipc::{ControlCommand, SenderId, names};
use rtexpo_nets::device;
use rtexpo_process::{realtime, shutdown_flag};
use rtexpo_rollout::TransitionWire;
use rtexpo_select::{ActorNets, Chooser};
use rtexpo_tasks::Task;
use tracing::warn;

use crate::actor::{Actor, Patience, Stopped};
use crate::args::Args;
use crate::builder::Builder;
use crate::outbox::Outbox;
use crate::sensor::Sensor;

fn main() -> std::process::ExitCode {
    let args = Args::parse();
    rtexpo_process::process_main("rtexpo-actor", args.output, || {
        rtexpo_process::start_heartbeat(&args.run.ipc, SenderId::actor(args.index));
        // Held for the whole run: the kernel drops the request when it is dropped.
        let mut _wake = None;
        if args.latency == Latency::WallClock && !args.no_realtime {
            if let Err(e) = realtime::realtime_priority() {
                warn!(error = %e, "no real-time priority for the control loop; jitter will show it");
            }
            match realtime::request_wake_latency(0) {
                Ok(w) => _wake = Some(w),
                Err(e) => warn!(
                    error = %e,
                    "CPUs may sleep deeply between events; chunk round trips will show it"
                ),
            }
        }
        run(args)
    })
}

fn run(args: Args) -> Result<()> {
    let stop = shutdown_flag()?;
    let config = args.run.task.load_config()?;
    let rl = config.rl.clone();
    let method = args.run.method;
    // A method that fine-tunes nothing acts with the base policy alone: on the clock only
    // (on the chunk-delay timeline `rtexpo train` evaluates it in-process), without a learner.
    let base_only = method.def().acts == Acts::Base;
    anyhow::ensure!(
        !base_only || args.latency == Latency::WallClock,
        "method {method} fine-tunes nothing: `rtexpo train --method {method}` evaluates it \
         in-process (an actor runs it only with --latency wall-clock)"
    );
    anyhow::ensure!(
        method.eval_mode() != Some("rtc-guided"),
        "method {method}: the inference server samples with prefix inpainting, not guidance \
         (use bc-rtc-prefix on the clock)"
    );
    let mut task = Sensor::new(args.run.task.make_task()?, args.faults.fault_nan_obs_at);
    let bad_observations = task.bad.clone();
    let spec = task.spec().clone();
    let delay = args.delay.unwrap_or(config.chunk.delay);
    anyhow::ensure!(
        !method.per_step() || args.latency == Latency::ChunkDelay,
        "method {method} acts every step at zero delay: use --latency chunk-delay"
    );
    let timing = method.timing(delay, config.chunk.exec_horizon);
    timing.validate(config.chunk.horizon)?;
    let max = args.run.ipc.max_actors;
    anyhow::ensure!(
        (args.index as usize) < max,
        "--index {}: the run is sized for --max-actors {max} (indices 0..{max})",
        args.index
    );
    let ipc = args.run.ipc(SenderId::actor(args.index))?;
    let mut weights = ipc.weights_subscriber(names::ACTOR_NETS)?;
    let mut control = ipc.control_subscriber()?;
    let announce = ipc.control_publisher()?;
    // The learner publishes the first weights when it starts: wait for them (a base-only
    // method has no learner: its selection networks are never used).
    let dev = device::inference();
    let nets = if base_only {
        local_nets(&config, &spec, timing, &dev)
    } else {
        let mut patience = Patience::new(Duration::from_secs(30));
        loop {
            if stop.load(Ordering::SeqCst) {
                return Ok(());
            }
            if let Some(waited) = patience.due() {
                warn!(waited_s = waited, "no weights from a learner yet; waiting");
            }
            while let Ok(Some(m)) = control.try_recv() {
                if m.command() == Some(ControlCommand::Shutdown) {
                    return Ok(());
                }
            }
            weights.wait(Duration::from_millis(100))?;
            if let Some(r) = weights.try_recv_with(|_, b| ActorNets::decode(b, &dev))? {
                break r?;
            }
        }
    };
    let dims = nets.header.dims.clone();
    anyhow::ensure!(
        dims.critic_obs_dim == spec.critic_obs_dim
            && dims.policy_obs_dim == spec.policy_obs_dim
            && dims.action_dim == spec.action_dim,
        "the learner's networks do not fit task {}",
        spec.name
    );
    let wire = TransitionWire::new(&dims);
    let mut log = args.run.open_log(
        &format!("actor{}", args.index),
        serde_json::to_string(&config)?,
    )?;
    if let Some(log) = &mut log {
        log.scalar("weights_version", nets.version() as f64, 0)?;
    }
    let mut actor = Actor {
        // A noise policy decodes one chunk from its own noise; the base policy alone runs the
        // first it samples.
        candidates: if matches!(method.def().acts, Acts::NoisePolicy | Acts::Base) {
            1
        } else {
            args.candidates.unwrap_or(rl.candidates)
        },
        client: ipc.chunk_client_of(
            args.servers.max(1),
            args.index as usize % args.servers.max(1),
        )?,
        weights,
        control,
        announce,
        // This process's incarnation: with the index it names the transitions' sequence.
        transitions: ipc
            .record_publisher(names::TRANSITIONS)?
            .with_incarnation((rtexpo_ipc::now_ns() as u32 ^ std::process::id()) | 1),
        acks: ipc.control_subscriber_on(names::ACKS)?,
        outbox: Outbox::new(
            args.max_unacked,
            Duration::from_secs_f64(args.resend_after_s.max(0.1)),
        ),
        resend_now: false,
        learner_timeout: Duration::from_secs_f64(args.learner_timeout_s.max(0.0)),
        degraded: Default::default(),
        index: args.index,
        drop_responses: args.faults.fault_drop_responses.clamp(0.0, 1.0),
        inject_jitter: args.faults.inject_jitter.max(0.0),
        fault_rng: ChaCha8Rng::seed_from_u64(0xFA17 + args.index as u64),
        bad_observations,
        wire,
        chooser: Chooser::new(nets, ChaCha8Rng::seed_from_u64(0xAC70 + args.index as u64)),
        builder: Builder::new(
            rl.gamma,
            dims.exec_horizon,
            args.index,
            !method.acts_on_latest(),
        )
        .with_reward_windows(rl.reward_windows_for(method), dims.delay),
        dims,
        method,
        log,
        log_scene: !args.no_scene,
        stop,
        shutdown: false,
        training: true,
        train_enabled: !args.no_train && !base_only,
        last_request: None,
        request_noise: None,
        local_chunk: None,
        pending_d: 0,
        sent: 0,
        learner_accounted: 0,
        env_steps: 0,
        chunks: 0,
        edited_wins: 0,
        selection_ms: Vec::new(),
        rtt_ms: Vec::new(),
        rtt_minus_model_us: Vec::new(),
    };
    let result = match args.latency {
        Latency::ChunkDelay => {
            chunk_delay::train_chunk_delay(&mut actor, &mut task, timing, &args, &config)
        }
        Latency::WallClock => wallclock::run(&mut actor, &mut task, &args, &config, delay),
    };
    match result {
        Ok(()) => {}
        Err(e) if e.is::<Stopped>() => {}
        Err(e) => return Err(e),
    }
    // Stay until told to stop, so the last messages reach their readers; an actor started
    // by hand for a fixed time (`--duration-s`) leaves 2 s after its summary.
    let linger = args
        .duration_s
        .map(|_| std::time::Instant::now() + Duration::from_secs(2));
    while !actor.stopping() && linger.is_none_or(|t| std::time::Instant::now() < t) {
        let _ = actor.control.wait(Duration::from_millis(100));
    }
    if let Some(log) = actor.log.take() {
        log.finish()?;
    }
    Ok(())
}

/// Untrained selection networks of the run's sizes, for an actor whose method acts with the
/// base policy alone (they are never used to choose).
fn local_nets(
    config: &rtexpo_config::TaskConfig,
    spec: &rtexpo_tasks::TaskSpec,
    timing: rtexpo_rollout::ChunkDelay,
    dev: &burn::prelude::Device,
) -> ActorNets {
    use rtexpo_nets::Stats;
    let dims = rtexpo_select::AgentDims {
        critic_obs_dim: spec.critic_obs_dim,
        policy_obs_dim: spec.policy_obs_dim,
        action_dim: spec.action_dim,
        horizon: config.chunk.horizon,
        exec_horizon: timing.exec_horizon,
        delay: timing.delay,
    };
    let norm = rtexpo_select::InputNorm {
        critic_obs: Stats::identity(dims.critic_obs_dim),
        action: Stats::identity(dims.action_dim),
        action_half_range: None,
    };
    let rl = &config.rl;
    ActorNets::init(
        dims,
        norm,
        &spec.action_mask,
        &rl.hidden,
        rl.ensemble,
        rl.edit_scale,
        dev,
    )
}
