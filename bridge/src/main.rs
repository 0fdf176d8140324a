//! `rtexpo-bridge`: one host's side of a run spread over several hosts. See the crate docs and
//! ARCHITECTURE.md ("Bridge").

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use anyhow::{Context, Result, anyhow};
use clap::Parser;
use rtexpo_bridge::counters::Counters;
use rtexpo_bridge::link::{Deliver, Keys};
use rtexpo_bridge::local::{self, LocalArgs};
use rtexpo_bridge::net;
use rtexpo_bridge::plan::{HostRole, Plan};
use rtexpo_ipc::SenderId;
use rtexpo_process::{IpcArgs, LogArgs, shutdown_flag};
use tracing::info;

#[derive(Parser, Debug)]
#[command(
    name = "rtexpo-bridge",
    version,
    about = "Carries this host's services of a run to Zenoh and back (actors, learner and \
             inference server on different hosts)"
)]
struct Args {
    #[command(flatten)]
    ipc: IpcArgs,
    #[command(flatten)]
    output: LogArgs,
    /// What runs on this host: learner-host (learner + inference server), server-host (an
    /// inference server only) or actor-host (actors only).
    #[arg(long, value_enum)]
    role: HostRole,
    /// learner-host: the inference server runs on a server host (the base weights go there).
    #[arg(long)]
    server_elsewhere: bool,
    /// Zenoh configuration file (json5); default: Zenoh's defaults, multicast scouting off.
    #[arg(long, value_name = "FILE")]
    zenoh_config: Option<PathBuf>,
    /// Zenoh endpoints to listen on, e.g. tcp/0.0.0.0:7447 (added to the configuration).
    #[arg(long, value_name = "ENDPOINT")]
    listen: Vec<String>,
    /// Zenoh endpoints to connect to, e.g. tcp/10.0.0.1:7447 (added to the configuration).
    #[arg(long, value_name = "ENDPOINT")]
    connect: Vec<String>,
    /// How long the bridge goes on carrying after a Shutdown before it exits, in seconds.
    #[arg(long, default_value_t = 1.0)]
    linger_s: f64,
    /// Inference servers of the run (each has its own chunk service; the actors are given the
    /// same number).
    #[arg(long, default_value_t = 1)]
    servers: usize,
    /// Write the counts (per service: exported, imported, refused, ignored) as JSON here at exit.
    #[arg(long, value_name = "FILE")]
    summary: Option<PathBuf>,
}

fn main() -> std::process::ExitCode {
    let args = Args::parse();
    rtexpo_process::process_main("rtexpo-bridge", args.output, || run(args))
}

fn run(args: Args) -> Result<()> {
    let sender = SenderId::bridge(std::process::id());
    rtexpo_process::start_heartbeat(&args.ipc, sender);
    let stop = shutdown_flag()?;
    let plan = Plan::new(args.role, args.server_elsewhere);
    let keys = Keys::new(&args.ipc.namespace);
    let zconfig = net::config(args.zenoh_config.as_deref(), &args.listen, &args.connect)?;
    let counters = Arc::new(Counters::default());
    let (in_tx, in_rx) = std::sync::mpsc::channel();
    let (out_tx, out_rx) = tokio::sync::mpsc::unbounded_channel();
    let (ring_tx, ring_rx) = std::sync::mpsc::sync_channel(1);
    let local_args = {
        let (ipc, plan, counters, stop) = (
            args.ipc.clone(),
            plan.clone(),
            counters.clone(),
            stop.clone(),
        );
        move || -> Result<()> {
            let ipc = ipc.ipc(sender)?;
            local::run(
                LocalArgs {
                    ipc,
                    plan,
                    inbound: in_rx,
                    outbound: out_tx,
                    counters,
                    stop,
                    linger: Duration::from_secs_f64(args.linger_s.max(0.0)),
                    servers: args.servers,
                },
                ring_tx,
            )
        }
    };
    let ipc_thread = std::thread::Builder::new()
        .name("bridge-ipc".into())
        .spawn(local_args)
        .context("starting the IPC thread")?;
    let Ok(bell) = ring_rx.recv() else {
        // the IPC thread ended before its ports were open: its error says why
        return ipc_thread
            .join()
            .map_err(|_| anyhow!("the IPC thread panicked"))?
            .and(Err(anyhow!("the IPC thread ended at start")));
    };
    // zenoh needs a multi-thread scheduler; one worker is enough (zenoh runs its own too)
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .context("starting the bridge's runtime")?;
    let deliver = Deliver { tx: in_tx, bell };
    info!(role = ?args.role, namespace = %args.ipc.namespace, "bridge starting");
    let net_result = runtime.block_on(async {
        let session = zenoh::open(zconfig)
            .await
            .map_err(|e| anyhow!("opening the zenoh session: {e}"))?;
        info!(zid = %session.zid(), "zenoh session open");
        net::run(session, keys, plan, out_rx, deliver, args.servers).await
    });
    if net_result.is_err() {
        stop.store(true, Ordering::SeqCst);
    }
    let local_result = ipc_thread
        .join()
        .map_err(|_| anyhow!("the IPC thread panicked"))?;
    counters.log();
    if let Some(path) = &args.summary {
        std::fs::write(path, serde_json::to_string(&counters.snapshot())?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    net_result.and(local_result)
}
