//! `rtexpo-learner`: receives chunk transitions from the actors, runs update calls (UTD critic
//! steps, then base, edit and temperature steps) and publishes versioned weights: the base
//! policy to the inference server, the target critics + edit policy to the actors.
//!
//! Update-call schedule: one call is due per K online transitions; due calls run when an
//! episode ends (the robot is never paused mid-episode), and not before `start_after_episodes`
//! episodes (calls due until then are skipped). After every episode end the learner announces
//! how many online transitions its finished calls account for ([`ControlCommand::Progress`]);
//! actors in chunk-delay mode wait for it at their next episode end (less `rl.sync_slack`
//! transitions, one update call by default), so the learner stays within about one episode and
//! one call of the actors and the update-to-data ratio is the configured one.
//!
//! Actors on the wall clock do not wait: with `--keep-pace` a call that starts with more than
//! itself due runs `1 / lag` of the configured critic and policy steps (`lag`: the calls due
//! and not run, this one included), counted as cut calls and cut critic steps, so the learner
//! stays about one call behind the robot and stops soon after it.
//!
//! Nothing lost, nothing duplicated (ARCHITECTURE.md, "Faults"): every transition carries its
//! actor incarnation's sequence number; the intake thread ([`Intake`]) reads the stream while
//! update calls run, stores each transition once, appends it to the replay log in
//! `--state-dir`, syncs the log and only then acknowledges it ([`ControlCommand::Ack`]); the
//! main thread moves what it stored into the replay ([`Store`]) between update calls. After
//! every update call the learner checkpoints its whole training state atomically. `--resume`
//! continues from both: the same replay, the next weights version.

use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, ensure};
use clap::Parser;
use rtexpo_config::{Trains, Variant};
use rtexpo_ipc::{ControlCommand, ControlSubscriber, SenderId, names};
use rtexpo_learner::intake::{Arrival, Intake, IntakeSetup};
use rtexpo_learner::ledger::Ledger;
use rtexpo_learner::pace::Pace;
use rtexpo_learner::replay::Replay;
use rtexpo_learner::replay_log::ReplayLog;
use rtexpo_learner::sac::{Sac, SacSettings};
use rtexpo_learner::store::{Placed, Store};
use rtexpo_learner::update::{Learner, Update, UpdateStats};
use rtexpo_log::ScalarLog;
use rtexpo_nets::checkpoint::{self, CheckpointHeader};
use rtexpo_nets::device;
use rtexpo_nets::normalize::Stats;
use rtexpo_nets::state::{StateReader, StateWriter, write_atomic};
use rtexpo_process::{LogArgs, RunArgs, shutdown_flag};
use rtexpo_rollout::TransitionWire;
use rtexpo_rollout::episodes::read_episodes;
use rtexpo_rollout::transition::{episode_reward_windows, from_episode};
use rtexpo_select::actor_nets::WEIGHTS_FORMAT;
use rtexpo_select::{AgentDims, InputNorm};
use tracing::{info, warn};

/// Format code of base-policy weights on the weights channel (checkpoint bytes).
const BASE_FORMAT: u32 = 0x434B_5054; // "CKPT"

#[derive(Parser, Debug)]
#[command(
    name = "rtexpo-learner",
    version,
    about = "The learner process of Real-Time EXPO-FT"
)]
struct Args {
    #[command(flatten)]
    run: RunArgs,
    #[command(flatten)]
    output: LogArgs,
    /// Pretrained base-policy checkpoint.
    #[arg(long)]
    checkpoint: PathBuf,
    /// Demonstrations (prior data; `rtexpo demos`).
    #[arg(long)]
    demos: PathBuf,
    /// Seed of network initialization and minibatch sampling.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Write the final base checkpoint and actor networks here on exit.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Ablation: decode every backup noise seed instead of filtering them with Q_f.
    #[arg(long)]
    no_noise_filter: bool,
    /// Folder of the durable state: the replay log (synced before a transition is
    /// acknowledged) and the checkpoint of the whole training state (written after every
    /// update call). Without it the replay lives in memory and an acknowledgement means
    /// "received".
    #[arg(long)]
    state_dir: Option<PathBuf>,
    /// Continue from the state in --state-dir (a learner that stopped or was killed): the same
    /// replay, the same networks and optimizers, the next weights version.
    #[arg(long, requires = "state_dir")]
    resume: bool,
    /// Write the checkpoint at most every this many seconds (0: after every update call).
    #[arg(long, default_value_t = 0.0)]
    checkpoint_every_s: f64,
    /// The actors do not wait for update calls (the wall clock): a call that starts with
    /// more than itself due runs 1/lag of the configured steps (counted), so the learner keeps
    /// pace with the robot instead of falling further behind.
    #[arg(long)]
    keep_pace: bool,
    /// Fault injection (`rtexpo fault`): publish actor weights damaged from version V to the
    /// end of that burst of update calls (the actors refuse them and keep their last good
    /// weights; a burst, because an actor takes only the newest version of one).
    #[arg(long, value_name = "V")]
    fault_corrupt_weights_at: Option<u64>,
}

/// The checkpoint in the state folder, and what the loop adds to the learner's own state.
const CHECKPOINT: &str = "learner.state";
const REPLAY_LOG: &str = "replay.log";
const CHECKPOINT_KIND: &str = "rtexpo learner checkpoint";

fn main() -> std::process::ExitCode {
    let args = Args::parse();
    rtexpo_process::process_main("rtexpo-learner", args.output, || run(args))
}

fn run(args: Args) -> Result<()> {
    rtexpo_process::start_heartbeat(&args.run.ipc, SenderId::learner());
    // Batch work: the actors' control loops and the server's sampling come first; the learner's
    // threads (both cores when free) take what they leave idle.
    if let Err(e) = rtexpo_process::realtime::background_priority() {
        warn!(error = %e, "running at normal CPU priority (SCHED_IDLE refused)");
    }
    let stop = shutdown_flag()?;
    let config = args.run.task.load_config()?;
    let rl = config.rl.clone();
    let method = args.run.method;
    ensure!(
        method.learns(),
        "method {method} fine-tunes nothing: `rtexpo train --method {method}` evaluates it in-process"
    );
    let variant = Variant::new(method, !args.no_noise_filter)?;
    let spec = args.run.task.make_task()?.spec().clone();
    let (header, base) = checkpoint::load(&args.checkpoint, &device::inference())?;
    ensure!(
        base.config.obs_dim == spec.policy_obs_dim && base.config.action_dim == spec.action_dim,
        "checkpoint {} is for obs {} / action {}, task {} has {} / {}",
        args.checkpoint.display(),
        base.config.obs_dim,
        base.config.action_dim,
        spec.name,
        spec.policy_obs_dim,
        spec.action_dim
    );
    // A per-step method (RLPD) acts at zero delay: its transitions are one-step windows.
    let timing = method.timing(config.chunk.delay, config.chunk.exec_horizon);
    let dims = AgentDims {
        critic_obs_dim: spec.critic_obs_dim,
        policy_obs_dim: spec.policy_obs_dim,
        action_dim: spec.action_dim,
        horizon: base.config.horizon,
        exec_horizon: timing.exec_horizon,
        delay: timing.delay,
    };
    let a = dims.action_dim;

    // Prior data: the demonstrations, cut into chunk transitions with the deployment delay.
    let (_, episodes) = read_episodes(&args.demos)?;
    ensure!(
        !episodes.is_empty(),
        "{}: no episodes",
        args.demos.display()
    );
    let critic_stats = Stats::fit(
        dims.critic_obs_dim,
        episodes
            .iter()
            .flat_map(|e| e.critic_obs.iter().map(|o| o.as_slice())),
    );
    // Edits are measured in pi0.5's quantile-normalized action units (see RlConfig::edit_scale).
    let action_half_range = rl.edit_scale_in_quantile_units.then(|| {
        Stats::quantile_half_range(
            a,
            episodes
                .iter()
                .flat_map(|e| e.actions.iter().map(|x| x.as_slice())),
        )
    });
    let norm = InputNorm {
        critic_obs: critic_stats,
        action: base.norm.action.clone(),
        action_half_range,
    };
    let mut replay = Replay::new(dims.exec_horizon, rl.base_success_only);
    let prior: &[_] = if method.def().demos_in_replay {
        &episodes
    } else {
        &[]
    };
    let windows = rl.reward_windows_for(method);
    for e in prior {
        let mut ts = from_episode(
            e,
            dims.delay,
            dims.exec_horizon,
            rl.gamma,
            !method.acts_on_latest(),
        );
        ts.extend(episode_reward_windows(
            e,
            windows,
            dims.delay,
            dims.exec_horizon,
            rl.gamma,
        ));
        replay.add_demo_episode(ts, a);
    }
    info!(
        variant = %variant,
        terminal_windows = windows.terminal,
        every_step_windows = windows.every_step,
        demo_transitions = replay.demo_len(),
        demo_episodes = episodes.len(),
        bc_episodes = replay.bc_episodes(),
        update_every = rl.update_every,
        utd = rl.utd,
        "replay seeded"
    );
    let mut learner_rl = rl.clone();
    if let Some(p) = method.def().prior_data {
        learner_rl.prior_data = p;
    }
    let mut learner: Box<dyn Update> = match method.def().trains {
        Trains::NoiseSac | Trains::ActionSac => {
            let settings = if method.def().trains == Trains::NoiseSac {
                SacSettings::dsrl(&rl)
            } else {
                SacSettings::rlpd(&rl, dims.action_dim)
            };
            Box::new(Sac::new(
                learner_rl,
                settings,
                dims.clone(),
                norm,
                base,
                args.seed,
            ))
        }
        Trains::ExpoFt => {
            let l = Learner::new(
                learner_rl,
                dims.clone(),
                norm,
                base,
                &spec.action_mask,
                config.pretrain.obs_noise.clone(),
                args.seed,
            )?;
            Box::new(l.with_variant(variant))
        }
        Trains::Nothing { .. } => unreachable!("checked above: {method} learns"),
    };

    // The durable state: a fresh replay log, or the log and checkpoint of a stopped run.
    let descriptor = format!("{} {method} {dims:?}", spec.name);
    let mut skipped = 0u64; // calls due before training started
    let log = match &args.state_dir {
        None => None,
        Some(dir) => {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            let path = dir.join(REPLAY_LOG);
            if args.resume && path.exists() {
                let (log, entries) = ReplayLog::resume(&path, &descriptor)?;
                Some((log, entries))
            } else {
                if args.resume {
                    warn!(dir = %dir.display(), "nothing to resume in the state folder; starting afresh");
                }
                Some((ReplayLog::create(&path, &descriptor)?, Vec::new()))
            }
        }
    };
    let (log, entries) = match log {
        Some((l, e)) => (Some(l), e),
        None => (None, Vec::new()),
    };
    let mut store = Store::new(replay, a);
    let mut ledger = Ledger::default();
    store.restore(entries, &mut ledger);
    if let (true, Some(dir)) = (args.resume, &args.state_dir) {
        let path = dir.join(CHECKPOINT);
        if path.exists() || previous(&path).exists() {
            skipped = restore_latest(&path, learner.as_mut())?;
            // burn's device RNG is not in the state: reseeded from the seed and the call count.
            device::training().seed(args.seed.wrapping_add(learner.calls()));
            info!(
                update_calls = learner.calls(),
                critic_steps = learner.critic_steps(),
                next_weights_version = learner.calls() + 1,
                "resumed from the checkpoint"
            );
        }
    }

    let ipc = args.run.ipc(SenderId::learner())?;
    let mut control = ipc.control_subscriber()?;
    let mut announce = ipc.control_publisher()?;
    // This process's incarnation: actors resend what is unacknowledged when it changes.
    let incarnation = (rtexpo_ipc::now_ns() as u32) | 1;
    let base_bytes = |l: &dyn Update| -> Result<Vec<u8>> {
        let mut h: CheckpointHeader = header.clone();
        h.version = l.calls() + 1;
        checkpoint::encode(&h, l.base())
    };
    let first_base = base_bytes(learner.as_ref())?;
    let first_actor = learner.actor_nets().encode()?;
    let mut base_pub = ipc.weights_publisher(names::BASE_POLICY, first_base.len() * 5 / 4)?;
    let mut actor_pub = ipc.weights_publisher(names::ACTOR_NETS, first_actor.len() * 5 / 4)?;
    let first_version = learner.calls() + 1;
    base_pub.publish(first_version, BASE_FORMAT, &first_base)?;
    actor_pub.publish(first_version, WEIGHTS_FORMAT, &first_actor)?;
    // From here on transitions are stored and acknowledged as they come.
    let mut intake = Intake::spawn(IntakeSetup {
        ipc: args.run.ipc.clone(),
        wire: TransitionWire::new(&dims),
        ledger,
        log,
        incarnation,
    })?;

    let mut log = args
        .run
        .open_log("learner", serde_json::to_string(&config)?)?;
    if let Some(log) = &mut log {
        // Serving again: the replay restored, the next weights version published.
        log.scalar(
            "serving",
            learner.calls() as f64,
            store.replay.online_len() as u64,
        )?;
        log.flush()?;
    }

    let k = rl.update_every as u64;
    // A resumed learner runs the calls its restored episode ends made due, and tells the
    // actors, before anything new arrives (an actor may be waiting at an episode end).
    let mut restored_end = store.at_episode_end > 0;
    let (mut corrupting, mut corrupted) = (false, false);
    let started = Instant::now();
    let mut last_checkpoint: Option<Instant> = None;
    let mut shutdown = false;
    let mut pace = Pace::new(args.keep_pace);
    while !shutdown && !stop.load(Ordering::SeqCst) {
        let arrivals = intake.arrivals(Duration::from_millis(100))?;
        base_pub.serve()?;
        actor_pub.serve()?;
        shutdown |= shutdown_asked(&mut control);
        // An episode end makes update calls due (K transitions each).
        let ended = place(&mut store, arrivals, &mut log, learner.calls())?;
        if ended && let Some(log) = &mut log {
            log_cpu(log, store.replay.online_episodes)?;
        }
        if !(ended || std::mem::take(&mut restored_end)) {
            continue;
        }
        let mut due = store.at_episode_end / k;
        if store.replay.online_episodes < rl.start_after_episodes {
            skipped = due;
        }
        while learner.calls() + skipped < due && !stop.load(Ordering::SeqCst) && !shutdown {
            let lag = due - learner.calls() - skipped;
            let share = pace.share(lag, rl.utd);
            let stats = learner.update_call(&store.replay, share)?;
            // The call's log first, then the checkpoint, then the version: whatever a kill
            // interrupts, the log holds every call the checkpoint does (a call redone after a
            // resume is logged twice), and a version once published is never redone.
            if let Some(log) = &mut log {
                log_update(log, &stats, learner.calls(), &store.replay)?;
                log.scalar("call_lag", lag as f64, learner.calls())?;
                log_cpu(log, store.replay.online_episodes)?;
                log.flush()?;
            }
            if let Some(dir) = &args.state_dir {
                let every = Duration::from_secs_f64(args.checkpoint_every_s);
                if last_checkpoint.is_none_or(|t| t.elapsed() >= every) {
                    save_checkpoint(&dir.join(CHECKPOINT), learner.as_ref(), skipped)?;
                    last_checkpoint = Some(Instant::now());
                }
            }
            // What the intake stored meanwhile enters the replay; an episode that ended
            // meanwhile makes its calls due too.
            let arrived = intake.arrivals(Duration::ZERO)?;
            if place(&mut store, arrived, &mut log, learner.calls())? {
                due = store.at_episode_end / k;
            }
            let version = learner.calls() + 1;
            base_pub.publish(version, BASE_FORMAT, &base_bytes(learner.as_ref())?)?;
            let mut nets = learner.actor_nets().encode()?;
            if !corrupted && args.fault_corrupt_weights_at.is_some_and(|v| version >= v) {
                corrupting = true;
            }
            if corrupting {
                // This version reaches the actors damaged (they keep the last good one).
                let mid = nets.len() / 2;
                nets[mid..mid + 64].iter_mut().for_each(|b| *b ^= 0x5A);
                warn!(
                    version,
                    "fault injection: publishing corrupted actor weights"
                );
            }
            actor_pub.publish(version, WEIGHTS_FORMAT, &nets)?;
            shutdown |= shutdown_asked(&mut control);
            let replay = &store.replay;
            info!(
                call = learner.calls(),
                critic_steps = learner.critic_steps(),
                lag,
                share = format!("{share:.2}"),
                seconds = format!("{:.1}", stats.seconds),
                q = format!("{:.3}", stats.q_mean),
                target = format!("{:.3}", stats.target_mean),
                critic_loss = format!("{:.4}", stats.critic_loss),
                alpha = format!("{:.4}", stats.alpha),
                backup_edit_wins = format!("{:.2}", stats.backup_edit_wins),
                online_transitions = replay.online_len(),
                reward_windows = replay.online_windows(),
                episodes = replay.online_episodes,
                success = format!(
                    "{:.2}",
                    replay.online_successes as f64 / replay.online_episodes.max(1) as f64
                ),
                "update call done"
            );
        }
        // The fault lasts to the end of the burst of calls it started in (an actor takes the
        // newest version of a burst).
        corrupted |= std::mem::take(&mut corrupting);
        let accounted = if learner.calls() + skipped >= due {
            store.at_episode_end
        } else {
            (learner.calls() + skipped) * k
        };
        announce.send_with_arg(
            ControlCommand::Progress,
            accounted,
            learner.calls() as f64,
            0,
            learner.calls() + 1,
            incarnation as u64,
        )?;
    }
    // The intake's last read and sync; what it stored since enters the final counts.
    let (intake_report, rest) = intake.finish()?;
    place(&mut store, rest, &mut log, learner.calls())?;
    let ledger = &intake_report.ledger;
    // The final count, for whoever launched the run.
    let _ = announce.send_with_arg(
        ControlCommand::Progress,
        store.at_episode_end,
        learner.calls() as f64,
        0,
        learner.calls() + 1,
        incarnation as u64,
    );
    let replay = &store.replay;
    info!(
        update_calls = learner.calls(),
        online_transitions = replay.online_len(),
        reward_windows = replay.online_windows(),
        transitions_stored = ledger.stored(),
        duplicates_dropped = ledger.duplicates(),
        missing_in_gaps = ledger.gaps(),
        departed_episodes = store.departed,
        malformed_dropped = intake_report.malformed,
        overwritten_in_stream = intake_report.overwritten,
        calls_cut = pace.calls_cut,
        critic_steps_cut = pace.critic_steps_cut,
        seconds = format!("{:.0}", started.elapsed().as_secs_f64()),
        "stopping"
    );
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        std::fs::write(dir.join("base.ckpt"), base_bytes(learner.as_ref())?)?;
        std::fs::write(dir.join("actor.nets"), learner.actor_nets().encode()?)?;
        let counts = serde_json::json!({
            "update_calls": learner.calls(),
            "online_transitions": replay.online_len(),
            "transitions_stored": ledger.stored(),
            "duplicates_dropped": ledger.duplicates(),
            "missing_in_gaps": ledger.gaps(),
            "departed_episodes": store.departed,
            "malformed_dropped": intake_report.malformed,
            "overwritten_in_stream": intake_report.overwritten,
            "calls_cut": pace.calls_cut,
            "critic_steps_cut": pace.critic_steps_cut,
            "calls_due": store.at_episode_end / k,
            "stopped_ns": rtexpo_ipc::now_ns(),
            "episodes": replay.online_episodes,
        });
        std::fs::write(dir.join("learner-counts.json"), counts.to_string())?;
    }
    if let Some(log) = log {
        log.finish()?;
    }
    // Keep the publishers until here: a sample whose publisher is gone may be lost.
    drop((announce, base_pub, actor_pub));
    Ok(())
}

/// Writes the whole training state and the loop's counters to `path` atomically; the one
/// before stays as `<path>.prev` (the fallback should this one be unreadable).
fn save_checkpoint(path: &std::path::Path, learner: &dyn Update, skipped: u64) -> Result<()> {
    let mut w = StateWriter::new(CHECKPOINT_KIND);
    w.bytes("learner", learner.save_state()?);
    w.u64s("loop", &[skipped]);
    if path.exists() {
        std::fs::rename(path, previous(path))?;
    }
    write_atomic(path, &w.finish())
}

fn previous(path: &std::path::Path) -> PathBuf {
    path.with_extension("state.prev")
}

/// [`restore_checkpoint`] of `path`, else of the one before it (a damaged checkpoint is said
/// in one line; the learner resumes one update call further back).
fn restore_latest(path: &std::path::Path, learner: &mut dyn Update) -> Result<u64> {
    match restore_checkpoint(path, learner) {
        Ok(skipped) => Ok(skipped),
        Err(e) if previous(path).exists() => {
            warn!(
                checkpoint = %path.display(),
                error = format!("{e:#}"),
                "checkpoint unreadable; resuming from the one before it"
            );
            restore_checkpoint(&previous(path), learner)
                .with_context(|| format!("checkpoint {}", previous(path).display()))
        }
        Err(e) => Err(e.context(format!("checkpoint {}", path.display()))),
    }
}

/// Restores what [`save_checkpoint`] wrote; returns the skipped calls.
fn restore_checkpoint(path: &std::path::Path, learner: &mut dyn Update) -> Result<u64> {
    let bytes = std::fs::read(path)?;
    let r = StateReader::parse(&bytes, CHECKPOINT_KIND)?;
    learner.restore_state(r.bytes("learner")?)?;
    let [skipped] = r.u64s("loop")?;
    Ok(skipped)
}

/// Moves what the intake stored into the replay; true if one of them ended an episode.
/// `calls`: update calls done (for the policy lag).
fn place(
    store: &mut Store,
    arrivals: Vec<Arrival>,
    log: &mut Option<ScalarLog>,
    calls: u64,
) -> Result<bool> {
    let mut ended = false;
    for Arrival { admitted, t, .. } in arrivals {
        let lag = calls + 1 - t.policy_version.min(calls + 1);
        ended |= store.place(admitted, t) == Placed::EndedEpisode;
        if let Some(log) = log {
            let n = store.replay.online_len() as u64;
            log.scalar("policy_lag", lag as f64, n)?;
        }
    }
    Ok(ended)
}

/// True if a Shutdown is among the waiting control messages.
fn shutdown_asked(control: &mut ControlSubscriber) -> bool {
    let mut asked = false;
    while let Some(m) = control.try_recv().unwrap_or(None) {
        asked |= m.command() == Some(ControlCommand::Shutdown);
    }
    asked
}

/// The process's CPU seconds beside the monotonic clock, at each episode end and update call:
/// the cores the learner kept busy over a span (`rtexpo bench scale`).
fn log_cpu(log: &mut ScalarLog, episodes: u64) -> Result<()> {
    log.scalar(
        "cpu_s",
        rtexpo_ipc::process_cpu_ns() as f64 * 1e-9,
        episodes,
    )?;
    log.scalar("clock_s", rtexpo_ipc::now_ns() as f64 * 1e-9, episodes)
}

fn log_update(log: &mut ScalarLog, s: &UpdateStats, step: u64, r: &Replay) -> Result<()> {
    for (name, v) in [
        ("critic_loss", s.critic_loss as f64),
        ("q_mean", s.q_mean as f64),
        ("target_mean", s.target_mean as f64),
        ("filter_loss", s.filter_loss as f64),
        ("edit_loss", s.edit_loss as f64),
        ("log_pi", s.log_pi as f64),
        ("alpha", s.alpha as f64),
        ("edit_size", s.edit_size as f64),
        ("backup_edit_wins", s.backup_edit_wins as f64),
        ("update_seconds", s.seconds),
        ("decode_seconds", s.decode_seconds),
        (
            "critic_steps_per_s",
            s.critic_steps as f64 / s.seconds.max(1e-9),
        ),
        ("online_transitions", r.online_len() as f64),
        ("online_reward_windows", r.online_windows() as f64),
        ("episodes", r.online_episodes as f64),
    ] {
        log.scalar(name, v, step)?;
    }
    if let Some(bc) = s.bc_loss {
        log.scalar("bc_loss", bc as f64, step)?;
    }
    Ok(())
}
