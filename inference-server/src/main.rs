//! `rtexpo-inference-server`: the slow base policy. Gathers chunk requests (from any number of
//! actors) into one batched prefix-conditioned sampling call, up to `--max-batch` requests or
//! until the earliest request's deadline would be missed (`batching.rs`), splits the batch over
//! the cores, answers each request with its N chunks and the noise they were integrated from,
//! and swaps in new base weights from the learner between batches (a bad blob is refused and
//! the current weights kept). Server `--index k` of a run serves the service `chunk/<k>`.

mod batching;

use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use anyhow::Result;
use clap::Parser;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rtexpo_ipc::{
    ChunkReply, ChunkShape, ChunkStatus, ControlCommand, IncomingChunkRequest, SenderId, names,
    wait_any,
};
use rtexpo_nets::checkpoint;
use rtexpo_nets::{BasePolicy, ChunkRequest, Forward, SampledBatch, device};
use rtexpo_process::{IpcArgs, LogArgs, open_log, shutdown_flag};
use tracing::{info, warn};

use batching::{ActiveSenders, BatchPolicy, CostModel, Decision, Pending};

#[derive(Parser, Debug)]
#[command(
    name = "rtexpo-inference-server",
    version,
    about = "The inference server of Real-Time EXPO-FT: batched base-policy chunk sampling"
)]
struct Args {
    #[command(flatten)]
    ipc: IpcArgs,
    #[command(flatten)]
    output: LogArgs,
    /// MCAP log file of this process (`<file>.part` until it exits).
    #[arg(long)]
    log: Option<PathBuf>,
    /// Base-policy checkpoint served until the learner publishes weights.
    #[arg(long)]
    checkpoint: PathBuf,
    /// Most requests in one forward pass.
    #[arg(long, default_value_t = 16)]
    max_batch: usize,
    /// This server's index among the run's inference servers (it serves `chunk/<index>`).
    #[arg(long, default_value_t = 0)]
    index: u32,
    /// Milliseconds kept free before the earliest request's deadline beyond the predicted
    /// forward pass when gathering a batch.
    #[arg(long, default_value_t = 3.0)]
    deadline_margin_ms: f64,
    /// Seed of the sampling noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// After a batch, spin on the request queue this long (microseconds) before blocking on
    /// the request event: a chunk-delay actor asks again within a few control steps, and a
    /// blocked server takes tens of microseconds to wake. 0: block at once.
    #[arg(long, default_value_t = 2000)]
    spin_us: u64,
}

fn main() -> std::process::ExitCode {
    let args = Args::parse();
    rtexpo_process::process_main("rtexpo-inference-server", args.output, || run(args))
}

fn run(args: Args) -> Result<()> {
    let me = SenderId::server(args.index);
    rtexpo_process::start_heartbeat(&args.ipc, me);
    let stop = shutdown_flag()?;
    rtexpo_process::realtime::precise_sleeps();
    let dev = device::inference();
    let (header, mut policy) = checkpoint::load(&args.checkpoint, &dev)?;
    policy.fused();
    let mut version = 0u64;
    let ipc = args.ipc.ipc(me)?;
    let shape = ChunkShape {
        obs_dim: policy.config.obs_dim,
        horizon: policy.config.horizon,
        action_dim: policy.config.action_dim,
    };
    let mut server = ipc.chunk_server_on(args.index as usize, Some(shape))?;
    let policy_rule = BatchPolicy {
        max_batch: args.max_batch.max(1),
        margin: Duration::from_secs_f64(args.deadline_margin_ms.max(0.0) * 1e-3),
    };
    let mut cost = CostModel::new();
    let mut active = ActiveSenders::default();
    let mut weights = ipc.weights_subscriber(names::BASE_POLICY)?;
    let mut control = ipc.control_subscriber()?;
    let mut log = open_log(args.log.as_deref(), "server", &header.task, String::new())?;
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed);
    let mut batch: Vec<IncomingChunkRequest> = Vec::new();
    let mut spin_us = 0;
    let (mut batches, mut served, mut swaps, mut late) = (0u64, 0u64, 0u64, 0u64);
    let mut abandoned = 0u64;
    info!(
        index = args.index,
        max_batch = args.max_batch,
        checkpoint = %args.checkpoint.display(),
        obs = shape.obs_dim,
        horizon = shape.horizon,
        action_dim = shape.action_dim,
        "serving"
    );
    loop {
        if stop.load(Ordering::SeqCst) {
            break;
        }
        if !poll_requests(&server, Duration::from_micros(spin_us)) {
            wait_any(&[&server, &weights, &control], Duration::from_millis(100))?;
        }
        // Spin only right after a batch (not in an idle server's every wait).
        spin_us = 0;
        let mut shutdown = false;
        while let Some(m) = control.try_recv().unwrap_or(None) {
            shutdown |= m.command() == Some(ControlCommand::Shutdown);
        }
        if shutdown {
            break;
        }
        // Hot swap between batches.
        match weights
            .try_recv_with(|h, bytes| (h.msg.policy_version, checkpoint::decode(bytes, &dev)))
        {
            Ok(Some((v, Ok((_, p))))) => {
                if p.config == policy.config {
                    // The fused forward's copy of the new weights, made now rather than in the
                    // next request's latency.
                    p.fused();
                    policy = p;
                    version = v;
                    swaps += 1;
                    if let Some(log) = &mut log {
                        log.scalar("weights_version", v as f64, swaps)?;
                    }
                } else {
                    warn!(version = v, "refused weights: model config differs");
                }
            }
            Ok(Some((v, Err(e)))) => {
                warn!(version = v, error = %e, "refused weights");
            }
            Ok(None) => {}
            Err(e) => warn!(error = %e, "weights not received"),
        }
        batch.clear();
        server.drain(policy_rule.max_batch, &mut batch)?;
        if batch.is_empty() {
            continue;
        }
        let gathered = gather(
            &mut server,
            &mut batch,
            &policy_rule,
            &cost,
            &mut active,
            &stop,
        )?;
        spin_us = args.spin_us;
        let n_req = batch.len();
        let waited: Vec<f64> = batch.iter().map(request_age_ms).collect();
        let deadlines: Vec<Option<u64>> = batch.iter().map(request_deadline).collect();
        let candidates: usize = batch.iter().map(|r| r.header().n as usize).sum();
        let start = Instant::now();
        let result = sample(&policy, &batch, &mut rng);
        let infer_ms = start.elapsed().as_secs_f64() * 1e3;
        match result {
            Ok(None) => {
                // Nobody waits for it: no answers, and no cost sample (the pass was cut short).
                abandoned += 1;
                batch.clear();
                if let Some(log) = &mut log {
                    log.scalar("abandoned_passes", abandoned as f64, batches)?;
                }
                continue;
            }
            Ok(Some(sampled)) => {
                cost.observe(candidates, infer_ms);
                // Each request's chunks go from the batch's buffer straight into its loaned
                // response sample.
                for (r, (req, queue_ms)) in batch.drain(..).zip(&waited).enumerate() {
                    let reply = ChunkReply {
                        chunks: sampled.actions(r),
                        noise: sampled.noise(r),
                        policy_version: version,
                        infer_ms: infer_ms as f32,
                        batch_size: n_req as u32,
                    };
                    if let Err(e) = server.respond(req, &reply) {
                        warn!(error = %e, "response not sent");
                    }
                    if deadlines[r].is_some_and(|d| rtexpo_ipc::now_ns() > d) {
                        late += 1;
                    }
                    if let Some(log) = &mut log {
                        log.scalar("wait_before_batch_ms", *queue_ms, served)?;
                    }
                    served += 1;
                }
            }
            Err(e) => {
                warn!(requests = n_req, error = format!("{e:#}"), "batch failed");
                for req in batch.drain(..) {
                    let _ = server.respond_status(req, ChunkStatus::ServerError);
                }
            }
        }
        batches += 1;
        if let Some(log) = &mut log {
            log.scalar("infer_ms", infer_ms, batches)?;
            log.scalar("batch_size", n_req as f64, batches)?;
            log.scalar("batch_candidates", candidates as f64, batches)?;
            log.scalar("gather_ms", gathered.as_secs_f64() * 1e3, batches)?;
            log.scalar("late_responses", late as f64, batches)?;
            // the cores it kept busy between two batches (`rtexpo bench scale`)
            log.scalar("cpu_s", rtexpo_ipc::process_cpu_ns() as f64 * 1e-9, batches)?;
            log.scalar("clock_s", rtexpo_ipc::now_ns() as f64 * 1e-9, batches)?;
            if batches % 50 == 0 {
                log.flush()?;
            }
        }
    }
    info!(
        requests = served,
        batches,
        late,
        abandoned,
        weights_version = version,
        swaps,
        "stopping"
    );
    if let Some(log) = log {
        log.finish()?;
    }
    Ok(())
}

/// Spins on the request queue for up to `spin`; true if a request came. A busy loop rather
/// than short sleeps: a timer wake-up on a virtual CPU alone took longer than the rest of the
/// way to the pass (`rtexpo bench system` splits it out). It holds a core only right after a
/// batch and never longer than `--spin-us`; the wall-clock actor (SCHED_FIFO) preempts it, and
/// the learner (SCHED_IDLE) gets the core back the moment it ends.
fn poll_requests(server: &rtexpo_ipc::ChunkServer, spin: Duration) -> bool {
    let start = Instant::now();
    while start.elapsed() < spin {
        if server.has_requests() {
            return true;
        }
        std::hint::spin_loop();
    }
    false
}

/// Waits for more requests while [`BatchPolicy::decide`] says so (at most until the earliest
/// deadline less the predicted forward pass); returns how long it gathered.
fn gather(
    server: &mut rtexpo_ipc::ChunkServer,
    batch: &mut Vec<IncomingChunkRequest>,
    rule: &BatchPolicy,
    cost: &CostModel,
    active: &mut ActiveSenders,
    stop: &std::sync::atomic::AtomicBool,
) -> Result<Duration> {
    let start = Instant::now();
    let mut noted = 0;
    loop {
        let now = rtexpo_ipc::now_ns();
        for r in &batch[noted..] {
            active.note(r.header().msg.sender, now);
        }
        noted = batch.len();
        let pending: Vec<Pending> = batch
            .iter()
            .map(|r| Pending {
                sender: r.header().msg.sender,
                deadline_ns: request_deadline(r),
                candidates: r.header().n as usize,
            })
            .collect();
        let expected = active.count(now);
        match rule.decide(&pending, expected, now, cost) {
            Decision::Run => return Ok(start.elapsed()),
            Decision::WaitUntil(t) => {
                if stop.load(Ordering::SeqCst) {
                    return Ok(start.elapsed());
                }
                server.wait(Duration::from_nanos(t - now))?;
                server.drain(rule.max_batch - batch.len(), batch)?;
            }
        }
    }
}

/// When `req`'s answer is due, if it says (see [`batching::deadline_ns`]).
fn request_deadline(req: &IncomingChunkRequest) -> Option<u64> {
    let h = req.header();
    batching::deadline_ns(h.msg.stamp_ns, h.slack_us, req.received_ns())
}

/// Milliseconds between the request's send and now (how long it waited for this batch).
fn request_age_ms(req: &IncomingChunkRequest) -> f64 {
    rtexpo_ipc::now_ns().saturating_sub(req.header().msg.stamp_ns) as f64 * 1e-6
}

/// The batch's chunks; `None` when every request of it was cancelled before the pass ended
/// (it is given up at the next Euler step: an actor whose episode ended asks anew at once).
fn sample(
    policy: &BasePolicy,
    batch: &[IncomingChunkRequest],
    rng: &mut ChaCha8Rng,
) -> Result<Option<SampledBatch>> {
    let requests: Vec<ChunkRequest> = batch
        .iter()
        .map(|r| ChunkRequest {
            obs: r.obs(),
            prefix: r.prefix(),
            n: r.header().n as usize,
            noise: r.noise(),
        })
        .collect();
    // One batch over every core: the actors' control loops preempt it (real-time priority),
    // the learner gives way to it (SCHED_IDLE).
    let mut wanted = || batch.iter().any(|r| !r.is_cancelled());
    policy.sample_batch_while(
        Forward::Fused,
        &requests,
        rng,
        device::compute_threads(),
        &mut wanted,
    )
}
