//! The wall-clock condition: the 30 Hz control loop on the monotonic clock. Nothing in the
//! loop waits for the network: a chunk request is sent when `d` steps of the current window
//! remain, with `d = max(--delay, floor(latency x f) + 1)` from the time chunks took to become
//! usable so far (their arrival, or the injected latency if later; an average), capped at C;
//! a response is used at the first tick at or after its boundary and no earlier
//! than `--inject-latency-ms` after its request. A chunk that is late lets the loop continue
//! the current chunk's tail, then a hold action (zero velocity); both are counted.
//! A tick whose work ends after the next tick's deadline is a missed control deadline; the
//! loop jitter is how late each tick starts against its deadline.

use std::time::{Duration, Instant};

use anyhow::Result;
use rtexpo_config::TaskConfig;
use rtexpo_ipc::ChunkResponse;
use rtexpo_rollout::{ChunkSource, NextChunk};
use rtexpo_tasks::Task;

use rtexpo_log::stats::percentile;
use tracing::{info, warn};

use crate::actor::{Actor, Stopped};
use crate::args::Args;
use crate::requests::retry_delay;
use crate::summary::write_summary;

/// The shortest wait for a chunk response before it is given up and asked for again.
const RESPONSE_DEADLINE: Duration = Duration::from_millis(500);

struct Pending {
    sent: Instant,
    /// The latency injected into this chunk (the same for every chunk unless jittered).
    inject: Duration,
    t_req: usize,
    d: usize,
    /// The response and when it arrived.
    ready: Option<(ChunkResponse, Instant)>,
}

/// Loop statistics of a wall-clock run.
#[derive(Default)]
struct Stats {
    ticks: u64,
    missed_deadlines: u64,
    late_chunks: u64,
    dropped_chunks: u64,
    hold_steps: u64,
    tail_steps: u64,
    jitter_ms: Vec<f64>,
    work_ms: Vec<f64>,
    latency_ms: Vec<f64>,
    d_used: Vec<f64>,
    episodes: u64,
    successes: u64,
}

/// What one wall-clock episode ended with (`None` from [`episode`]: stopped or out of time).
struct Outcome {
    success: bool,
    episode_return: f32,
}

/// The clock's fixed settings of a run.
struct Clock {
    period: Duration,
    control_hz: f64,
    inject: Duration,
    min_delay: usize,
    run_for: Option<Duration>,
    started: Instant,
    /// The actor's index (episode records).
    actor: u32,
}

pub fn run(
    actor: &mut Actor,
    task: &mut dyn Task,
    args: &Args,
    config: &TaskConfig,
    min_delay: usize,
) -> Result<()> {
    let f = task.spec().control_hz;
    let start_cpu_ns = rtexpo_ipc::process_cpu_ns();
    let clock = Clock {
        period: Duration::from_secs_f64(1.0 / f),
        control_hz: f,
        inject: Duration::from_secs_f64(args.inject_latency_ms.max(0.0) / 1e3),
        min_delay,
        run_for: args.duration_s.map(Duration::from_secs_f64),
        started: Instant::now(),
        actor: args.index,
    };
    let rl = &config.rl;
    let budget = args.env_steps.unwrap_or(rl.env_steps);
    // A timed run (`--duration-s`) only acts; a budgeted one also evaluates, in this mode.
    let evaluates = clock.run_for.is_none();
    let eval_every = args.eval_every.unwrap_or(rl.eval_every);
    let eval_episodes = args.eval_episodes.unwrap_or(rl.eval_episodes);
    let final_eval = args.final_eval_episodes.unwrap_or(rl.final_eval_episodes);
    let mut next_eval = if evaluates && eval_every > 0 {
        eval_every
    } else {
        u64::MAX
    };
    let mut st = Stats::default();
    let mut latency_est = args.inject_latency_ms / 1e3;
    let over = |actor: &Actor, st: &Stats| {
        let done = match clock.run_for {
            Some(dur) => clock.started.elapsed() >= dur,
            None => actor.env_steps >= budget,
        };
        done || st.ticks == u64::MAX
    };
    let mut id = 0u64;
    while !over(actor, &st) && !actor.stopping() {
        // New critic/edit weights are taken between episodes (decoding them inside a tick
        // would eat into its deadline).
        actor.refresh_weights()?;
        let seed = rl.train_seed + 1_000_000 * args.index as u64 + id;
        let Some(outcome) = episode(
            actor,
            task,
            &clock,
            &mut st,
            &mut latency_est,
            seed,
            id,
            &over,
        )?
        else {
            break;
        };
        st.episodes += 1;
        st.successes += outcome.success as u64;
        id += 1;
        let v = actor.version();
        actor.announce.send(
            rtexpo_ipc::ControlCommand::EpisodeEnd,
            actor.env_steps,
            outcome.episode_return as f64,
            outcome.success as u32,
            v,
        )?;
        if actor.env_steps >= next_eval && actor.env_steps < budget {
            evaluate(
                actor,
                task,
                &clock,
                &mut st,
                &mut latency_est,
                config,
                eval_episodes,
            )?;
            next_eval += eval_every;
        }
    }
    if evaluates && !actor.stopping() {
        evaluate(
            actor,
            task,
            &clock,
            &mut st,
            &mut latency_est,
            config,
            final_eval,
        )?;
    }
    let p = |v: &[f64], q| percentile(v, q);
    let started = clock.started;
    info!(
        actor = args.index,
        ticks = st.ticks,
        seconds = format!("{:.0}", started.elapsed().as_secs_f64()),
        episodes = st.episodes,
        successes = st.successes,
        missed_deadlines = st.missed_deadlines,
        jitter_ms_p50 = format!("{:.3}", p(&st.jitter_ms, 0.5)),
        jitter_ms_p99 = format!("{:.3}", p(&st.jitter_ms, 0.99)),
        jitter_ms_max = format!("{:.3}", st.jitter_ms.iter().cloned().fold(0.0, f64::max)),
        tick_work_ms_p99 = format!("{:.2}", p(&st.work_ms, 0.99)),
        chunk_latency_ms_p50 = format!("{:.0}", p(&st.latency_ms, 0.5)),
        chunk_latency_ms_p99 = format!("{:.0}", p(&st.latency_ms, 0.99)),
        injected_latency_ms = args.inject_latency_ms,
        d_p50 = p(&st.d_used, 0.5),
        late_chunks = st.late_chunks,
        dropped_chunks = st.dropped_chunks,
        tail_steps = st.tail_steps,
        hold_steps = st.hold_steps,
        "wall-clock run done"
    );
    let now_ns = rtexpo_ipc::now_ns();
    let extra = serde_json::json!({
        "mode": "wall-clock",
        "seconds": started.elapsed().as_secs_f64(),
        "train_start_ns": now_ns - started.elapsed().as_nanos() as u64,
        "train_end_ns": now_ns,
        "train_cpu_s": (rtexpo_ipc::process_cpu_ns() - start_cpu_ns) as f64 * 1e-9,
        "ticks": st.ticks,
        "episodes": st.episodes,
        "successes": st.successes,
        "missed_deadlines": st.missed_deadlines,
        "jitter_ms_p50": p(&st.jitter_ms, 0.5),
        "jitter_ms_p99": p(&st.jitter_ms, 0.99),
        "tick_work_ms_p99": p(&st.work_ms, 0.99),
        "chunk_latency_ms_p50": p(&st.latency_ms, 0.5),
        "chunk_latency_ms_p99": p(&st.latency_ms, 0.99),
        "injected_latency_ms": args.inject_latency_ms,
        "d_p50": p(&st.d_used, 0.5),
        "late_chunks": st.late_chunks,
        "dropped_chunks": st.dropped_chunks,
        "tail_steps": st.tail_steps,
        "hold_steps": st.hold_steps,
    });
    // Done only once the learner has stored every transition (nothing left only here).
    actor.flush_outbox(Duration::from_secs(30));
    write_summary(actor, args, Some(extra))?;
    let v = actor.version();
    actor.announce.send(
        rtexpo_ipc::ControlCommand::ActorDone,
        actor.env_steps,
        0.0,
        0,
        v,
    )?;
    Ok(())
}

/// One episode on the clock (seed `seed`, log id `id`), training or evaluating as
/// `actor.training` says; `None` when stopped or out of time (`over`) before its end.
#[allow(clippy::too_many_arguments)]
fn episode(
    actor: &mut Actor,
    task: &mut dyn Task,
    clock: &Clock,
    st: &mut Stats,
    latency_est: &mut f64,
    seed: u64,
    id: u64,
    over: &dyn Fn(&Actor, &Stats) -> bool,
) -> Result<Option<Outcome>> {
    let (h, a, c) = (
        actor.dims.horizon,
        actor.dims.action_dim,
        actor.dims.exec_horizon,
    );
    let (f, period, inject, min_delay) = (
        clock.control_hz,
        clock.period,
        clock.inject,
        clock.min_delay,
    );
    let hold = vec![0f32; a];
    let mut obs = task.reset(seed);
    actor.builder.reset(id, &obs);
    // Episode start (the robot is at rest): the first chunk, d = 0, waited for before the
    // clock starts (asking again, with backoff, while no server answers).
    actor.client.cancel_all();
    let first = NextChunk {
        obs: &obs,
        prefix: &[],
        previous: &[],
        d: 0,
        index: 0,
    };
    ChunkSource::request(actor, &first)?;
    let mut active = ChunkSource::take(actor, &obs)?;
    let mut active_start = 0usize;
    let mut window_end = c;
    let mut requested_for = usize::MAX; // window_end a request was made for
    let mut pending: Option<Pending> = None;
    let (mut failures, mut retry_at) = (0u32, Instant::now());
    let mut next_tick = Instant::now();
    let mut ret = 0f32;
    let mut outcome = None;
    for t in 0usize.. {
        let work_start = Instant::now();
        // Ask for the next chunk when d steps of the window remain.
        let d_now = ((*latency_est * f).floor() as usize + 1)
            .max(min_delay)
            .min(c)
            .min(h - c);
        if pending.is_none() && requested_for != window_end && t + d_now >= window_end {
            let off = t - active_start;
            let mut prefix: Vec<f32> = Vec::with_capacity(d_now * a);
            for i in off..off + d_now {
                prefix.extend_from_slice(if i < h {
                    &active[i * a..(i + 1) * a]
                } else {
                    &hold
                });
            }
            if Instant::now() >= retry_at {
                actor.prepare_request(&obs, &prefix)?;
                // Due when the boundary's tick is scheduled to start (this tick's scheduled
                // start is `next_tick`): the actor looks for it then, so an answer a moment
                // later waits a whole period. Counted from the send, so the time this tick
                // has already taken (its wake-up late, its work) is not given to the server.
                let boundary = next_tick + period * window_end.saturating_sub(t) as u32;
                let slack = boundary.saturating_duration_since(Instant::now());
                match actor.send_request(&obs.policy, &prefix, slack) {
                    Ok(_) => {
                        failures = 0;
                        pending = Some(Pending {
                            sent: Instant::now(),
                            inject: actor.injected(inject),
                            t_req: t,
                            d: d_now,
                            ready: None,
                        });
                        requested_for = window_end;
                    }
                    Err(e) => {
                        // No server (restarting): hold, and ask again after a backoff.
                        failures += 1;
                        if failures.is_power_of_two() {
                            warn!(error = %e, attempts = failures, "chunk request not sent; holding");
                        }
                        retry_at = Instant::now() + retry_delay(failures);
                    }
                }
            }
        }
        // A response that has not come within its deadline is given up and asked for again
        // (a server that died, stalled or lost it).
        if let Some(p) = &pending
            && p.ready.is_none()
            && p.sent.elapsed()
                > (p.inject + Duration::from_secs_f64(3.0 * *latency_est)).max(RESPONSE_DEADLINE)
        {
            actor.client.cancel_all();
            actor.degraded.chunk_resends += 1;
            warn!(
                waited_ms = p.sent.elapsed().as_millis() as u64,
                "no chunk response in time; asking again"
            );
            pending = None;
            requested_for = usize::MAX;
        }
        // Collect a response without waiting.
        if let Some(p) = &mut pending
            && p.ready.is_none()
            && actor.client.has_response()
        {
            match actor.client.try_take() {
                Ok(Some(_)) if actor.drop_response() => {}
                Ok(Some(r)) => p.ready = Some((r, Instant::now())),
                Ok(None) => {}
                Err(e) => {
                    warn!(error = %e, "chunk request failed");
                    pending = None;
                    requested_for = usize::MAX;
                }
            }
        }
        // Switch at (or after) the boundary once the injected latency has passed.
        if let Some(p) = &pending
            && p.ready.is_some()
            && p.sent.elapsed() >= p.inject
            && t >= p.t_req + p.d
        {
            let p = pending.take().expect("checked");
            // What the chunk took to become usable (arrival, or the injected latency if
            // later) drives d; the time to its use also includes the wait for its boundary,
            // which d itself sets, so it must not (d would only ever grow).
            let (resp, arrived) = p.ready.expect("checked");
            let usable = (arrived - p.sent).max(p.inject).as_secs_f64();
            let lat = p.sent.elapsed().as_secs_f64();
            st.latency_ms.push(lat * 1e3);
            *latency_est = 0.8 * *latency_est + 0.2 * usable;
            actor.note_response(&resp);
            let late = t - (p.t_req + p.d);
            if late > 0 {
                st.late_chunks += 1;
            }
            if let Some(log) = actor.log.as_mut() {
                let n = st.latency_ms.len() as u64;
                log.scalar("chunk_latency_ms", lat * 1e3, n)?;
                log.scalar("chunk_late_steps", late as f64, n)?;
            }
            if t - p.t_req < p.d + c {
                active = actor.choose(&obs, &resp, p.d)?;
                active_start = p.t_req;
                window_end = p.t_req + p.d + c;
                st.d_used.push(p.d as f64);
            } else {
                st.dropped_chunks += 1;
            }
        }
        let i = t - active_start;
        let (tail, held) = (i < h && t >= window_end, i >= h);
        st.tail_steps += tail as u64;
        st.hold_steps += held as u64;
        let action: Vec<f32> = if held {
            hold.clone()
        } else {
            active[i * a..(i + 1) * a].to_vec()
        };
        let step = task.step(&action);
        ret += step.reward;
        actor.stepped(&action, &step)?;
        if actor.log_scene {
            actor.log_scene(&task.scene());
        }
        obs = step.obs.clone();
        st.ticks += 1;
        st.work_ms.push(work_start.elapsed().as_secs_f64() * 1e3);
        if let Some(log) = actor.log.as_mut() {
            log.scalar("tail_step", f64::from(u8::from(tail)), st.ticks)?;
            log.scalar("hold_step", f64::from(u8::from(held)), st.ticks)?;
        }
        if step.done() {
            if let Some(log) = actor.log.as_mut() {
                log.episode(&rtexpo_log::EpisodeEnd {
                    episode: id,
                    seed,
                    length: (t + 1) as u32,
                    episode_return: ret,
                    success: step.success,
                    actor_id: clock.actor,
                })?;
                log.flush()?;
            }
            outcome = Some(Outcome {
                success: step.success,
                episode_return: ret,
            });
            break;
        }
        if actor.stopping() || over(actor, st) {
            break;
        }
        // Wait for the next tick.
        next_tick += period;
        let now = Instant::now();
        let missed = now > next_tick;
        if missed {
            st.missed_deadlines += 1;
            st.jitter_ms.push((now - next_tick).as_secs_f64() * 1e3);
            next_tick = now;
        } else {
            std::thread::sleep(next_tick - now);
            st.jitter_ms.push(
                Instant::now()
                    .saturating_duration_since(next_tick)
                    .as_secs_f64()
                    * 1e3,
            );
        }
        if let Some(log) = actor.log.as_mut() {
            let jitter = *st.jitter_ms.last().expect("pushed above");
            log.scalar("loop_jitter_ms", jitter, st.ticks)?;
            log.scalar("deadline_missed", f64::from(u8::from(missed)), st.ticks)?;
        }
    }
    actor.client.cancel_all();
    Ok(outcome)
}

/// Evaluation episodes (seeds `eval.seed ..`) on the clock: the full execution-time system,
/// no transitions; the result goes to the log and the control service as in chunk-delay mode.
fn evaluate(
    actor: &mut Actor,
    task: &mut dyn Task,
    clock: &Clock,
    st: &mut Stats,
    latency_est: &mut f64,
    config: &TaskConfig,
    episodes: usize,
) -> Result<()> {
    if episodes == 0 {
        return Ok(());
    }
    actor.training = false;
    let never = |_: &Actor, _: &Stats| false;
    let mut ok = 0;
    for i in 0..episodes {
        let seed = config.eval.seed + i as u64;
        match episode(
            actor,
            task,
            clock,
            st,
            latency_est,
            seed,
            u64::MAX - i as u64,
            &never,
        ) {
            Ok(Some(o)) => ok += o.success as usize,
            Ok(None) => {
                actor.training = true;
                return Err(Stopped.into());
            }
            Err(e) => {
                actor.training = true;
                return Err(e);
            }
        }
    }
    actor.training = true;
    crate::summary::report_eval(actor, ok, episodes)
}
