//! `rtexpo bench bridge`: the same short training run twice, once on one host (`rtexpo train`)
//! and once split over two hosts joined by the bridge (`rtexpo train --remote-actors` with a
//! learner-host bridge on one, `rtexpo-bridge --role actor-host` and the actors on the other),
//! and what the bridge costs: the chunk round trip the actors measured (p50/p99) and
//! transitions stored per second, beside the delivery counts (sent, stored, lost, duplicated)
//! and the weights versions the actors ended with.
//!
//! The two "hosts" are two iceoryx2 domains (they share no service) on this machine, talking
//! TCP over the loopback; with `--netns` each is also a network namespace, joined by a veth pair
//! (needs root and `ip`), so the only way between them is the network.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail, ensure};
use rtexpo_ipc::remove_domain;
use rtexpo_process::{TaskArgs, sibling_binary};
use serde::Serialize;
use serde_json::Value;
use tracing::{info, warn};

use crate::fault::{Delivery, delivery};
use crate::train::RunInputs;

#[derive(clap::Args)]
pub struct BridgeArgs {
    #[command(flatten)]
    task: TaskArgs,
    #[command(flatten)]
    run: RunInputs,
    /// Actor processes in each run.
    #[arg(long, default_value_t = 2)]
    actors: u32,
    /// Env-step budget of all actors together, in each run.
    #[arg(long, default_value_t = 2000)]
    env_steps: u64,
    /// Episodes of each actor's final evaluation.
    #[arg(long, default_value_t = 0)]
    final_eval_episodes: usize,
    /// Put the two hosts into two network namespaces joined by a veth pair (root, `ip`).
    #[arg(long)]
    netns: bool,
    /// Only the run over the bridge (no local run to compare with).
    #[arg(long)]
    bridged_only: bool,
    /// Folder of the runs (default: a fresh one under the system's temporary folder).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Longest a run may take, in seconds.
    #[arg(long, default_value_t = 900.0)]
    timeout_s: f64,
    /// One JSON line instead of the table.
    #[arg(long)]
    json: bool,
}

/// One run's figures.
#[derive(Debug, Serialize)]
pub struct Row {
    pub setup: String,
    pub actors: u32,
    pub actors_done: usize,
    pub env_steps: u64,
    /// Transition records the actors published (each once; resends not counted).
    pub transitions_sent: u64,
    pub transitions_stored: u64,
    pub transitions_lost: u64,
    pub transitions_duplicated: u64,
    /// Sent again by the actors because no acknowledgement covered them (the learner dropped
    /// those it held already).
    pub transitions_resent: u64,
    /// Transitions stored per second of the actors' collection (first start of training to the
    /// last end; the processes' start and the bridges' connecting are left out).
    pub transitions_per_s: f64,
    pub chunk_rtt_ms_p50: f64,
    pub chunk_rtt_ms_p99: f64,
    pub chunk_rtt_minus_model_us_p50: f64,
    pub chunk_rtt_minus_model_us_p99: f64,
    /// The lowest weights version an actor ended with (1: the learner's first publication).
    pub weights_version_min: u64,
    pub update_calls: u64,
    pub seconds: f64,
    /// Processes that exited non-zero (any host).
    pub failed_exits: Vec<String>,
    /// Per bridge and service: exported, imported, refused, ignored.
    pub bridges: Value,
}

/// Two network namespaces joined by a veth pair, removed on drop (also on an error or panic).
struct Netns {
    names: [String; 2],
    addrs: [String; 2],
}

fn ip(args: &[&str]) -> Result<()> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .with_context(|| format!("running ip {}", args.join(" ")))?;
    ensure!(
        out.status.success(),
        "ip {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr).trim()
    );
    Ok(())
}

impl Netns {
    fn new() -> Result<Self> {
        let pid = std::process::id();
        let net = format!("10.{}.{}", 200 + (pid / 250) % 50, pid % 250);
        let ns = Self {
            names: [format!("rtexpo-a-{pid}"), format!("rtexpo-b-{pid}")],
            addrs: [format!("{net}.1"), format!("{net}.2")],
        };
        let veth = [
            format!("rxa{}", pid % 1_000_000),
            format!("rxb{}", pid % 1_000_000),
        ];
        for n in &ns.names {
            ip(&["netns", "add", n])?;
        }
        ip(&[
            "link",
            "add",
            &veth[0],
            "netns",
            &ns.names[0],
            "type",
            "veth",
            "peer",
            "name",
            &veth[1],
            "netns",
            &ns.names[1],
        ])?;
        for ((name, addr), veth) in ns.names.iter().zip(&ns.addrs).zip(&veth) {
            let cidr = format!("{addr}/24");
            ip(&["-n", name, "addr", "add", &cidr, "dev", veth])?;
            ip(&["-n", name, "link", "set", veth, "up"])?;
            ip(&["-n", name, "link", "set", "lo", "up"])?;
        }
        info!(a = %ns.names[0], b = %ns.names[1], "network namespaces joined by a veth pair");
        Ok(ns)
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        for n in &self.names {
            // deleting a namespace deletes its end of the veth pair, and so the pair
            let _ = Command::new("ip").args(["netns", "del", n]).output();
        }
    }
}

/// Where the two hosts run: a command prefix (`ip netns exec NAME`) and an address each.
struct Hosts {
    netns: Option<Netns>,
}

impl Hosts {
    fn command(&self, host: usize, bin: &Path) -> Command {
        match &self.netns {
            Some(ns) => {
                let mut c = Command::new("ip");
                c.args(["netns", "exec", &ns.names[host]]).arg(bin);
                c
            }
            None => Command::new(bin),
        }
    }
    fn learner_addr(&self) -> String {
        match &self.netns {
            Some(ns) => ns.addrs[0].clone(),
            None => "127.0.0.1".into(),
        }
    }
}

fn free_port() -> Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("finding a free TCP port")?;
    Ok(l.local_addr()?.port())
}

fn spawn(mut c: Command, stderr: &Path) -> Result<Child> {
    let f =
        std::fs::File::create(stderr).with_context(|| format!("creating {}", stderr.display()))?;
    c.stdout(Stdio::null())
        .stderr(f)
        .spawn()
        .with_context(|| format!("starting {c:?}"))
}

fn wait(child: &mut Child, name: &str, until: Instant) -> Result<std::process::ExitStatus> {
    loop {
        if let Some(s) = child.try_wait()? {
            return Ok(s);
        }
        if Instant::now() >= until {
            let _ = child.kill();
            let _ = child.wait();
            bail!("{name} did not finish in time (killed)");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

impl BridgeArgs {
    fn train_args(&self, out: &Path) -> Vec<String> {
        let mut a = vec![
            "train".to_string(),
            "--task".into(),
            self.task.name.clone(),
            "--checkpoint".into(),
            self.run.checkpoint.display().to_string(),
            "--demos".into(),
            self.run.demos.display().to_string(),
            "--actors".into(),
            self.actors.to_string(),
            "--env-steps".into(),
            self.env_steps.to_string(),
            "--final-eval-episodes".into(),
            self.final_eval_episodes.to_string(),
            "--baseline-episodes".into(),
            "0".into(),
            "--out".into(),
            out.display().to_string(),
            "--no-report".into(),
        ];
        if let Some(c) = &self.task.config {
            a.extend(["--config".into(), c.display().to_string()]);
        }
        a
    }
}

/// Runs `rtexpo train` on one host.
fn local_run(args: &BridgeArgs, out: &Path) -> Result<Row> {
    std::fs::create_dir_all(out)?;
    let mut c = Command::new(std::env::current_exe()?);
    c.args(args.train_args(out));
    let mut child = spawn(c, &out.join("train.stderr"))?;
    let until = Instant::now() + Duration::from_secs_f64(args.timeout_s);
    let status = wait(&mut child, "rtexpo train", until)?;
    ensure!(
        status.success(),
        "the local run failed ({status}): see {}",
        out.join("train.stderr").display()
    );
    row("local", args, out, vec![])
}

/// The learner host (learner, server, bridge under `rtexpo train --remote-actors`) and the
/// actor host (bridge and actors), each in its own iceoryx2 domain.
fn bridged_run(args: &BridgeArgs, out: &Path, hosts: &Hosts) -> Result<Row> {
    std::fs::create_dir_all(out)?;
    let pid = std::process::id();
    let namespace = format!("bridged{pid}");
    let actor_domain = format!("rtxb{pid}_");
    let _ = remove_domain(&actor_domain);
    let port = if hosts.netns.is_some() {
        7447
    } else {
        free_port()?
    };
    let endpoint = format!("tcp/{}:{port}", hosts.learner_addr());
    let max_actors = (args.actors as usize).max(5).to_string();
    let until = Instant::now() + Duration::from_secs_f64(args.timeout_s);

    let mut train = hosts.command(0, &std::env::current_exe()?);
    train.args(args.train_args(out)).args([
        "--remote-actors",
        "--namespace",
        &namespace,
        "--bridge-listen",
        &endpoint,
    ]);
    let mut learner_host = spawn(train, &out.join("train.stderr"))?;

    let meet = [
        "--namespace",
        &namespace,
        "--ipc-domain",
        &actor_domain,
        "--max-actors",
        &max_actors,
    ];
    let mut bridge = hosts.command(1, &sibling_binary("rtexpo-bridge")?);
    let actor_bridge_summary = out.join("bridge-actor-host.json");
    bridge.args(meet).args([
        "--role",
        "actor-host",
        "--connect",
        &endpoint,
        "--summary",
        &actor_bridge_summary.display().to_string(),
    ]);
    let mut children = vec![(
        "bridge (actor host)".to_string(),
        spawn(bridge, &out.join("bridge-actor-host.stderr"))?,
    )];
    let per_actor = args.env_steps.div_ceil(args.actors as u64);
    for i in 0..args.actors {
        let mut a = hosts.command(1, &sibling_binary("rtexpo-actor")?);
        a.args(meet).args([
            "--task",
            &args.task.name,
            "--index",
            &i.to_string(),
            "--env-steps",
            &per_actor.to_string(),
            "--final-eval-episodes",
            &args.final_eval_episodes.to_string(),
            "--log",
            &out.join(format!("actor{i}.mcap")).display().to_string(),
            "--summary",
            &out.join(format!("actor{i}-summary.json"))
                .display()
                .to_string(),
        ]);
        if let Some(c) = &args.task.config {
            a.arg("--config").arg(c);
        }
        children.push((
            format!("actor{i}"),
            spawn(a, &out.join(format!("actor{i}.stderr")))?,
        ));
    }
    let learner_status = wait(&mut learner_host, "rtexpo train (learner host)", until);
    let mut failed = Vec::new();
    // The actor host's processes end on the Shutdown the bridge carries over.
    let after = Instant::now() + Duration::from_secs(30);
    for (name, child) in &mut children {
        match wait(child, name, after.min(until.max(after))) {
            Ok(s) if s.success() => {}
            Ok(s) => failed.push(format!("{name}: {s}")),
            Err(e) => failed.push(format!("{e:#}")),
        }
    }
    if let Err(e) = remove_domain(&actor_domain) {
        warn!(error = %e, "actor host's domain not removed");
    }
    let status = learner_status?;
    ensure!(
        status.success(),
        "the learner host's run failed ({status}): see {}",
        out.join("train.stderr").display()
    );
    row("bridged", args, out, failed)
}

fn row(setup: &str, args: &BridgeArgs, out: &Path, mut failed: Vec<String>) -> Result<Row> {
    let path = out.join("summary.json");
    let summary: Value = serde_json::from_str(
        &std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?,
    )?;
    let actors: Vec<Value> = summary["actor_summaries"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    let f = |v: &Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    let u = |v: &Value, k: &str| v[k].as_u64().unwrap_or(0);
    let median = |k: &str| {
        let mut v: Vec<f64> = actors.iter().map(|a| f(a, k)).collect();
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
    };
    let worst = |k: &str| actors.iter().map(|a| f(a, k)).fold(f64::NAN, f64::max);
    let Delivery {
        sent,
        stored,
        lost,
        duplicated,
    } = delivery(out, &actors);
    let seconds = f(&summary, "seconds");
    for e in summary["exits"].as_array().into_iter().flatten() {
        if e["code"].as_i64() != Some(0) {
            failed.push(format!("{}: {}", e["process"], e["code"]));
        }
    }
    let read = |name: &str| {
        std::fs::read_to_string(out.join(name))
            .ok()
            .and_then(|s| serde_json::from_str::<Value>(&s).ok())
            .unwrap_or(Value::Null)
    };
    Ok(Row {
        setup: setup.into(),
        actors: args.actors,
        actors_done: actors.len(),
        env_steps: u(&summary, "env_steps"),
        transitions_sent: sent,
        transitions_stored: stored,
        transitions_lost: lost,
        transitions_duplicated: duplicated,
        transitions_resent: actors.iter().map(|a| u(a, "transitions_resent")).sum(),
        transitions_per_s: stored as f64 / crate::bench_scale::collection_seconds(&actors),
        chunk_rtt_ms_p50: median("rtt_ms_p50"),
        chunk_rtt_ms_p99: worst("rtt_ms_p99"),
        chunk_rtt_minus_model_us_p50: median("rtt_minus_model_us_p50"),
        chunk_rtt_minus_model_us_p99: worst("rtt_minus_model_us_p99"),
        weights_version_min: actors
            .iter()
            .map(|a| u(a, "weights_version"))
            .min()
            .unwrap_or(0),
        update_calls: u(&summary, "update_calls"),
        seconds,
        failed_exits: failed,
        bridges: serde_json::json!({
            "learner_host": read("bridge.json"),
            "actor_host": read("bridge-actor-host.json"),
        }),
    })
}

pub fn run(args: BridgeArgs) -> Result<()> {
    let scratch = args.out.clone().unwrap_or_else(|| {
        std::env::temp_dir().join(format!("rtexpo-bench-bridge-{}", std::process::id()))
    });
    std::fs::create_dir_all(&scratch).with_context(|| format!("creating {}", scratch.display()))?;
    let mut rows = Vec::new();
    if !args.bridged_only {
        rows.push(local_run(&args, &scratch.join("local"))?);
    }
    let hosts = Hosts {
        netns: if args.netns {
            Some(Netns::new().context("network namespaces")?)
        } else {
            None
        },
    };
    rows.push(bridged_run(&args, &scratch.join("bridged"), &hosts)?);
    drop(hosts);
    if args.json {
        println!(
            "{}",
            serde_json::json!({ "rows": rows, "netns": args.netns })
        );
        return Ok(());
    }
    println!(
        "rtexpo bench bridge: {} actors, {} env steps per run, {}; runs in {}",
        args.actors,
        args.env_steps,
        if args.netns {
            "two network namespaces joined by a veth pair"
        } else {
            "two iceoryx2 domains over TCP on the loopback"
        },
        scratch.display()
    );
    println!();
    println!(
        "| setup | stored / sent | lost | duplicated | resent | transitions/s | chunk rtt p50 ms | p99 ms | rtt - model p50 us | p99 us | weights version (min) | update calls | seconds |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for r in &rows {
        println!(
            "| {} | {} / {} | {} | {} | {} | {:.1} | {:.2} | {:.2} | {:.0} | {:.0} | {} | {} | {:.1} |",
            r.setup,
            r.transitions_stored,
            r.transitions_sent,
            r.transitions_lost,
            r.transitions_duplicated,
            r.transitions_resent,
            r.transitions_per_s,
            r.chunk_rtt_ms_p50,
            r.chunk_rtt_ms_p99,
            r.chunk_rtt_minus_model_us_p50,
            r.chunk_rtt_minus_model_us_p99,
            r.weights_version_min,
            r.update_calls,
            r.seconds
        );
    }
    for r in rows.iter().filter(|r| !r.failed_exits.is_empty()) {
        println!(
            "{}: exits not clean: {}",
            r.setup,
            r.failed_exits.join(", ")
        );
    }
    Ok(())
}
