//! `rtexpo bench scale --actors 1,2,4,8,16 [--models paper,small] [--json]`: real training runs
//! (`rtexpo train`, chunk-delay, ball balancing) with more and more actors sharing the
//! inference servers, and per row what limits them: env steps/s, the servers' batch sizes and
//! time per request, the GFLOP/s their forward passes reached and the env steps/s that rate
//! allows (the FLOP bound: every core-second of the servers spent sampling), the chunk round
//! trip against the chunk's slack (d control periods), the learner's lag and the shared memory
//! per actor.
//!
//! The runs collect without waiting for the learner (`rl.sync_slack` unbounded): the learner
//! trains beside them at idle priority and its lag is a column, so the rows measure collection
//! and serving, not the update calls (`make run` keeps the sync). Two model sizes: the paper's
//! MLP-mixer (the task config's, its pretrained checkpoint) and a small one (channels 32, 2
//! blocks; pretrained here on the same demonstrations if missing).

use std::path::{Path, PathBuf};
use std::process::Stdio;

use anyhow::{Context, Result, ensure};
use rtexpo_config::{Latency, TaskConfig};
use rtexpo_log::Scalar;
use rtexpo_log::stats::percentile;
use serde::Serialize;
use tracing::info;

use crate::bench::flow_forward_gflop;

#[derive(clap::Args)]
pub struct ScaleArgs {
    /// Actor counts, one run each.
    #[arg(long, value_delimiter = ',', default_value = "1,2,4,8,16")]
    actors: Vec<u32>,
    /// Base-policy sizes: `paper` (the task config's model) and/or `small`.
    #[arg(long, value_delimiter = ',', default_value = "paper,small")]
    models: Vec<String>,
    /// Inference servers in every run.
    #[arg(long, default_value_t = 1)]
    servers: u32,
    /// Timelines: chunk-delay (collection as fast as the machine allows: the throughput
    /// rows) and/or wall-clock (every actor a 30 Hz robot: do the chunks keep within their
    /// slack).
    #[arg(long, value_delimiter = ',', default_value = "chunk-delay")]
    latency: Vec<Latency>,
    /// About how long each run collects, in seconds: its env-step budget is this times the
    /// rate of the run before it (30 Hz per actor on the clock).
    #[arg(long, default_value_t = 25.0)]
    seconds: f64,
    /// A fixed env-step budget per actor instead of --seconds.
    #[arg(long)]
    steps_per_actor: Option<u64>,
    /// Run nothing: the tables of the runs already in --out.
    #[arg(long)]
    report_only: bool,
    /// Where the demonstrations and the paper-size checkpoint are (`make pretrain`).
    #[arg(long, default_value = "runs/ball_balance")]
    data: PathBuf,
    /// Folder of the runs, the small model's config and checkpoint, and the table.
    #[arg(long, default_value = "results/scale")]
    out: PathBuf,
    #[arg(long)]
    json: bool,
}

/// One run's figures.
#[derive(Debug, Serialize)]
struct Row {
    model: String,
    latency: Latency,
    actors: u32,
    servers: u32,
    env_steps: u64,
    /// Env steps of all actors over the span of their training phases.
    env_steps_per_s: f64,
    /// Env steps/s the servers' measured GFLOP/s allows (C env steps per request).
    flop_bound_steps_per_s: f64,
    /// `env_steps_per_s / flop_bound_steps_per_s`.
    of_bound: f64,
    /// Requests per forward pass.
    batch_mean: f64,
    batch_max: f64,
    /// Server milliseconds of forward pass per request.
    server_ms_per_request: f64,
    /// Matmul GFLOP/s of the servers' forward passes.
    server_gflops: f64,
    /// Chunk round trip seen by the actors (median of their p50s, worst of their p99s).
    rtt_ms_p50: f64,
    rtt_ms_p99: f64,
    /// The chunk's slack: the d control periods until its boundary.
    slack_ms: f64,
    /// Responses sent after their deadline (the server's count).
    late_responses: u64,
    /// Wall-clock: ticks that held (no chunk in time), of all ticks.
    hold_fraction: Option<f64>,
    /// Update calls due by the transitions stored but not run when collection ended.
    learner_calls_behind: i64,
    update_calls: u64,
    /// Resident shared memory of the run's domain at its peak, per actor.
    shm_mib_per_actor: f64,
    /// Cores the processes kept busy over the collection (CPU seconds per second): the
    /// actors together, the servers together, the learner.
    cores: Cores,
    seconds: f64,
}

/// CPU seconds per second of collection, by role (`NaN`: not measured).
#[derive(Debug, Clone, Copy, Serialize)]
struct Cores {
    actors: f64,
    servers: f64,
    learner: f64,
}

/// Time per request against batch size, over every batch of a model's runs.
#[derive(Debug, Serialize)]
struct BatchRow {
    model: String,
    latency: Latency,
    batch: usize,
    batches: usize,
    infer_ms: f64,
    ms_per_request: f64,
}

pub fn run(args: ScaleArgs) -> Result<()> {
    ensure!(!args.actors.is_empty(), "--actors: give at least one count");
    let demos = args.data.join("demos.mcap");
    let paper_ckpt = args.data.join("pretrained.ckpt");
    ensure!(
        demos.exists() && paper_ckpt.exists(),
        "{} and {} are needed: run `make pretrain` first",
        demos.display(),
        paper_ckpt.display()
    );
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let mut rows = Vec::new();
    let mut batches = Vec::new();
    if !args.json {
        println!("{HEADER}");
    }
    for (model, &latency) in args
        .models
        .iter()
        .flat_map(|m| args.latency.iter().map(move |l| (m, l)))
    {
        let (config, config_path, ckpt) = prepare(model, &args, &demos, &paper_ckpt)?;
        // a first guess of one actor's rate (env steps/s), then each run's measured rate
        let mut rate_per_actor = match (latency, model.as_str()) {
            (Latency::WallClock, _) => 30.0,
            (_, "paper") => 25.0,
            _ => 800.0,
        };
        let mut by_batch: std::collections::BTreeMap<usize, Vec<f64>> = Default::default();
        for &n in &args.actors {
            let per_actor = args
                .steps_per_actor
                .unwrap_or((args.seconds * rate_per_actor).ceil() as u64)
                .max(60);
            let dir = args.out.join(format!("{model}-{latency}-a{n}"));
            info!(model, %latency, actors = n, env_steps = per_actor * n as u64, "run");
            let row = one_run(
                &args,
                Run {
                    model,
                    latency,
                    actors: n,
                    per_actor,
                },
                &config,
                &config_path,
                &ckpt,
                &demos,
                &dir,
            )?;
            if latency == Latency::ChunkDelay {
                // the next run shares the machine among more actors: at most this total rate
                rate_per_actor = row.env_steps_per_s / n as f64;
            }
            for log in server_logs(&dir) {
                let sizes = scalars(&log, "/server/batch_size");
                let times = scalars(&log, "/server/infer_ms");
                for (b, t) in sizes.iter().zip(&times) {
                    by_batch.entry(*b as usize).or_default().push(*t);
                }
            }
            if !args.json {
                println!("{}", row_line(&row));
            }
            rows.push(row);
        }
        for (batch, times) in by_batch {
            let infer_ms = times.iter().sum::<f64>() / times.len() as f64;
            batches.push(BatchRow {
                model: model.clone(),
                latency,
                batch,
                batches: times.len(),
                infer_ms,
                ms_per_request: infer_ms / batch as f64,
            });
        }
    }
    if args.json {
        println!(
            "{}",
            serde_json::json!({ "rows": rows, "server_time_by_batch": batches })
        );
    } else {
        print_batches(&batches);
        print_checks(&rows);
    }
    std::fs::write(
        args.out.join("scale.json"),
        serde_json::to_string_pretty(&serde_json::json!({
            "rows": rows, "server_time_by_batch": batches
        }))?,
    )?;
    Ok(())
}

/// The model's config (collection not gated by the learner), written beside the runs, and
/// its checkpoint (pretrained for the small model if missing).
fn prepare(
    model: &str,
    args: &ScaleArgs,
    demos: &Path,
    paper_ckpt: &Path,
) -> Result<(TaskConfig, PathBuf, PathBuf)> {
    let mut c = rtexpo_config::load("ball_balance", None)?;
    c.rl.sync_slack = u64::MAX / 4;
    c.rl.start_after_episodes = 1;
    c.rl.eval_every = 0;
    let ckpt = match model {
        "paper" => paper_ckpt.to_path_buf(),
        "small" => {
            c.model.channel_dim = 32;
            c.model.channel_hidden_dim = 64;
            c.model.token_hidden_dim = 16;
            c.model.num_blocks = 2;
            args.out.join("small-pretrained.ckpt")
        }
        other => anyhow::bail!("--models: {other} is not paper or small"),
    };
    let path = args.out.join(format!("ball_balance-{model}.toml"));
    std::fs::write(&path, toml::to_string(&c)?)?;
    if !ckpt.exists() && !args.report_only {
        info!(checkpoint = %ckpt.display(), "pretraining the small base policy");
        let status = std::process::Command::new(std::env::current_exe()?)
            .args(["pretrain", "--task", "ball_balance", "--config"])
            .arg(&path)
            .arg("--demos")
            .arg(demos)
            .arg("--out")
            .arg(&ckpt)
            .status()
            .context("starting rtexpo pretrain")?;
        ensure!(status.success(), "pretraining the small model failed");
    }
    Ok((c, path, ckpt))
}

/// What one run is.
struct Run<'a> {
    model: &'a str,
    latency: Latency,
    actors: u32,
    per_actor: u64,
}

fn one_run(
    args: &ScaleArgs,
    run: Run<'_>,
    config: &TaskConfig,
    config_path: &Path,
    ckpt: &Path,
    demos: &Path,
    dir: &Path,
) -> Result<Row> {
    let (model, n, per_actor) = (run.model, run.actors, run.per_actor);
    let servers = args.servers.min(n);
    if !args.report_only {
        let _ = std::fs::remove_dir_all(dir);
        let status = std::process::Command::new(std::env::current_exe()?)
            .args(["train", "--task", "ball_balance", "--config"])
            .arg(config_path)
            .arg("--checkpoint")
            .arg(ckpt)
            .arg("--demos")
            .arg(demos)
            .arg("--out")
            .arg(dir)
            .args([
                "--actors".to_string(),
                n.to_string(),
                "--servers".into(),
                servers.to_string(),
                "--env-steps".into(),
                (per_actor * n as u64).to_string(),
                "--baseline-episodes".into(),
                "0".into(),
                "--final-eval-episodes".into(),
                "0".into(),
                "--no-report".into(),
                "--latency".into(),
                run.latency.to_string(),
            ])
            .stdout(Stdio::null())
            .status()
            .context("starting rtexpo train")?;
        ensure!(status.success(), "rtexpo train with {n} actors failed");
    }
    let text = std::fs::read_to_string(dir.join("summary.json"))
        .with_context(|| format!("{}: no run there", dir.display()))?;
    let s: serde_json::Value = serde_json::from_str(&text)?;
    let actors = s["actor_summaries"].as_array().cloned().unwrap_or_default();
    let f = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    let env_steps: u64 = actors
        .iter()
        .map(|a| a["env_steps"].as_u64().unwrap_or(0))
        .sum();
    let span_s = collection_seconds(&actors);
    let env_steps_per_s = env_steps as f64 / span_s;

    // the servers' forward passes
    let flow = config.flow(18, 7);
    let steps = config.chunk.flow_steps as f64;
    let (mut sizes, mut infer_ms, mut gflop, mut late) = (Vec::new(), 0.0, 0.0, 0u64);
    for log in server_logs(dir) {
        let b = scalars(&log, "/server/batch_size");
        let cands = scalars(&log, "/server/batch_candidates");
        let t = scalars(&log, "/server/infer_ms");
        infer_ms += t.iter().sum::<f64>();
        for (req, cand) in b.iter().zip(&cands) {
            gflop += steps * flow_forward_gflop(&flow, *cand as usize, *req as usize);
        }
        late += scalars(&log, "/server/late_responses")
            .last()
            .copied()
            .unwrap_or(0.0) as u64;
        sizes.extend(b);
    }
    let requests: f64 = sizes.iter().sum();
    let (start_s, end_s) = collection_span_s(&actors);
    let cores = Cores {
        actors: actors.iter().map(|a| f(a, "train_cpu_s")).sum::<f64>() / span_s,
        servers: server_logs(dir)
            .iter()
            .map(|log| busy_cores(log, "server", start_s, end_s))
            .sum(),
        learner: busy_cores(&dir.join("learner.mcap"), "learner", start_s, end_s),
    };
    let server_gflops = gflop / (infer_ms * 1e-3);
    let candidates = config.rl.candidates;
    let per_request_gflop = steps * flow_forward_gflop(&flow, candidates, 1);
    // a server busy all the time at the rate its passes reached (its passes use every core;
    // several servers share them)
    let flop_bound = server_gflops / per_request_gflop * config.chunk.exec_horizon as f64;
    let p50s: Vec<f64> = actors.iter().map(|a| f(a, "rtt_ms_p50")).collect();
    let calls = s["update_calls"].as_u64().unwrap_or(0);
    let stored = s["learner"]["online_transitions"].as_u64().unwrap_or(0);
    let ticks: f64 = actors.iter().map(|a| f(a, "ticks")).sum();
    let holds: f64 = actors.iter().map(|a| f(a, "hold_steps")).sum();
    let hold_fraction = (run.latency == Latency::WallClock).then(|| holds / ticks.max(1.0));
    Ok(Row {
        model: model.to_string(),
        latency: run.latency,
        actors: n,
        servers,
        env_steps,
        env_steps_per_s,
        flop_bound_steps_per_s: flop_bound,
        // wall clock: a hold tick runs without the model (the clock goes on either way)
        of_bound: env_steps_per_s * (1.0 - hold_fraction.unwrap_or(0.0)) / flop_bound,
        batch_mean: requests / sizes.len().max(1) as f64,
        batch_max: sizes.iter().copied().fold(0.0, f64::max),
        server_ms_per_request: infer_ms / requests.max(1.0),
        server_gflops,
        rtt_ms_p50: percentile(&p50s, 0.5),
        rtt_ms_p99: actors
            .iter()
            .map(|a| f(a, "rtt_ms_p99"))
            .fold(0.0, f64::max),
        // the d the wall-clock actors used (from their measured latency), else the config's
        slack_ms: {
            let d: Vec<f64> = actors
                .iter()
                .map(|a| f(a, "d_p50"))
                .filter(|d| d.is_finite())
                .collect();
            let d = if d.is_empty() {
                config.chunk.delay as f64
            } else {
                percentile(&d, 0.5)
            };
            d * 1e3 / 30.0
        },
        late_responses: late,
        hold_fraction,
        learner_calls_behind: (stored / config.rl.update_every.max(1) as u64) as i64 - calls as i64,
        update_calls: calls,
        shm_mib_per_actor: f(&s, "shm_peak_mib") / n as f64,
        cores,
        seconds: f(&s, "seconds"),
    })
}

/// The inference servers' MCAP logs of a run (`server*.mcap`).
fn server_logs(dir: &Path) -> Vec<PathBuf> {
    let mut logs: Vec<PathBuf> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
            name.starts_with("server") && name.ends_with(".mcap")
        })
        .collect();
    logs.sort();
    logs
}

/// Cores the process logging to `log` (scope `scope`) kept busy from `start_s` to `end_s`
/// (monotonic seconds): its `cpu_s` and `clock_s` scalars, logged together, from the first
/// pair inside the span to the last. `NaN` without two pairs there.
fn busy_cores(log: &Path, scope: &str, start_s: f64, end_s: f64) -> f64 {
    let cpu = scalars(log, &format!("/{scope}/cpu_s"));
    let clock = scalars(log, &format!("/{scope}/clock_s"));
    let inside: Vec<(f64, f64)> = clock
        .into_iter()
        .zip(cpu)
        .filter(|(t, _)| (start_s..=end_s).contains(t))
        .collect();
    match (inside.first(), inside.last()) {
        (Some(a), Some(b)) if b.0 > a.0 => (b.1 - a.1) / (b.0 - a.0),
        _ => f64::NAN,
    }
}

fn scalars(log: &Path, topic: &str) -> Vec<f64> {
    rtexpo_log::read_messages::<Scalar>(log, topic)
        .unwrap_or_default()
        .into_iter()
        .map(|(_, s)| s.value)
        .collect()
}

const HEADER: &str = "| model | timeline | actors | servers | env steps/s | FLOP bound | of bound | batch mean / max | server ms/request | server GFLOP/s | chunk RTT p50 / p99 ms | slack ms | late | hold ticks | learner calls behind | shm MiB/actor | cores: actors / server / learner |\n|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|";

fn row_line(r: &Row) -> String {
    format!(
        "| {} | {} | {} | {} | {:.1} | {:.1} | {:.0}% | {:.1} / {:.0} | {:.1} | {:.1} | {:.1} / {:.1} | {:.0} | {} | {} | {} | {:.2} | {} / {} / {} |",
        r.model,
        r.latency,
        r.actors,
        r.servers,
        r.env_steps_per_s,
        r.flop_bound_steps_per_s,
        100.0 * r.of_bound,
        r.batch_mean,
        r.batch_max,
        r.server_ms_per_request,
        r.server_gflops,
        r.rtt_ms_p50,
        r.rtt_ms_p99,
        r.slack_ms,
        r.late_responses,
        r.hold_fraction
            .map_or("-".to_string(), |h| format!("{:.1}%", 100.0 * h)),
        r.learner_calls_behind,
        r.shm_mib_per_actor,
        cores(r.cores.actors),
        cores(r.cores.servers),
        cores(r.cores.learner)
    )
}

/// A cores figure, `-` where not measured (a learner that ran fewer than two update calls in
/// the span).
fn cores(c: f64) -> String {
    if c.is_finite() {
        format!("{c:.2}")
    } else {
        "-".into()
    }
}

fn print_batches(batches: &[BatchRow]) {
    println!();
    println!("| model | timeline | batch (requests) | batches | forward ms | ms per request |");
    println!("|---|---|---:|---:|---:|---:|");
    for b in batches {
        println!(
            "| {} | {} | {} | {} | {:.1} | {:.2} |",
            b.model, b.latency, b.batch, b.batches, b.infer_ms, b.ms_per_request
        );
    }
}

/// Seconds from the first actor's start of training to the last one's end (their summaries'
/// `train_start_ns` / `train_end_ns`, one monotonic clock): the span the actors collected in,
/// without the processes' start and the final evaluation.
pub fn collection_seconds(actors: &[serde_json::Value]) -> f64 {
    let (start, end) = collection_span_s(actors);
    end - start
}

/// That span's start and end, monotonic seconds.
fn collection_span_s(actors: &[serde_json::Value]) -> (f64, f64) {
    let f = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    let start = actors
        .iter()
        .map(|a| f(a, "train_start_ns"))
        .fold(f64::INFINITY, f64::min);
    let end = actors
        .iter()
        .map(|a| f(a, "train_end_ns"))
        .fold(0.0, f64::max);
    (start * 1e-9, end * 1e-9)
}

/// Per model and timeline: 8 actors against 1, 8 actors against the FLOP bound, and the actor
/// counts whose round trip p99 kept within the slack.
fn print_checks(rows: &[Row]) {
    println!();
    println!(
        "| model | timeline | env steps/s, 8 actors / 1 | the cores allow | 8 actors, of the FLOP bound | RTT p99 within slack at actors |"
    );
    println!("|---|---|---:|---:|---:|---|");
    let machine = std::thread::available_parallelism().map_or(1, |n| n.get()) as f64;
    let mut seen: Vec<(&str, Latency)> = Vec::new();
    for r in rows {
        let key = (r.model.as_str(), r.latency);
        if seen.contains(&key) {
            continue;
        }
        seen.push(key);
        let of = |n: u32| {
            rows.iter()
                .find(|x| (x.model.as_str(), x.latency) == key && x.actors == n)
        };
        let ratio = match (of(8), of(1)) {
            (Some(a), Some(b)) => format!("{:.2}x", a.env_steps_per_s / b.env_steps_per_s),
            _ => "-".into(),
        };
        // 8 actors at the CPU per env step of one: the machine's cores over those one actor
        // and its server kept busy (batching can lower the server's share, nothing else)
        let cores_allow = of(1)
            .map(|b| machine / (b.cores.actors + b.cores.servers))
            .filter(|x| x.is_finite())
            .map_or("-".into(), |x| format!("{x:.2}x"));
        let bound = of(8).map_or("-".into(), |a| format!("{:.0}%", 100.0 * a.of_bound));
        let within: Vec<String> = rows
            .iter()
            .filter(|x| (x.model.as_str(), x.latency) == key)
            .map(|x| {
                // a wall-clock actor sees answers at its ticks: one seen at the deadline tick
                // measures the slack itself and is in time
                let ok = x.rtt_ms_p99 <= x.slack_ms + 0.5;
                format!("{}{}", x.actors, if ok { " yes" } else { " no" })
            })
            .collect();
        println!(
            "| {} | {} | {ratio} | {cores_allow} | {bound} | {} |",
            r.model,
            r.latency,
            within.join(", ")
        );
    }
}
