//! Chunk request -> response round trip over iceoryx2 with event-based waiting (no spinning).
//!
//! ```text
//! cargo run --release -p rtexpo-ipc --example roundtrip -- [--iters N] [--threads-only] [--work-us W]
//! ```
//!
//! `--work-us W`: the server computes for W us before it answers (a stand-in for the model;
//! the client meanwhile sleeps on its event, as the actor does) and the rows subtract it, as
//! `rtexpo bench system` subtracts the model time.
//!
//! Runs an echo inference server in a thread (then in a child process) and one actor that
//! sends a request, blocks on its response event, checks the answer and repeats. Prints p50 /
//! p90 / p99 / max round-trip time and the actor's CPU time per round trip for three response
//! sizes, the middle one being 14 KiB (N = 32, H = 8, A = 7: chunks + noise = 14,336 bytes).

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use rtexpo_ipc::{
    ChunkReply, ChunkRequest, ControlCommand, Ipc, SenderId, remove_domain, thread_cpu_ns, wait_any,
};

const OBS: usize = 18;

fn serve(ns: &str, prefix: &str, work: Duration, ready: impl FnOnce()) {
    let ipc = Ipc::new(ns, Some(prefix))
        .expect("server ipc")
        .with_sender(SenderId::server(0));
    let mut srv = ipc.chunk_server(None).expect("server");
    let mut ctl = ipc.control_subscriber().expect("control");
    ready();
    let mut batch = Vec::new();
    let mut out = Vec::new();
    loop {
        wait_any(&[&srv, &ctl], Duration::from_secs(60)).expect("wait");
        while let Some(m) = ctl.try_recv().expect("control") {
            if m.command() == Some(ControlCommand::Shutdown) {
                return;
            }
        }
        batch.clear();
        srv.drain(64, &mut batch).expect("drain");
        for req in batch.drain(..) {
            let h = *req.header();
            let start = Instant::now();
            let mut x = 0u64;
            while start.elapsed() < work {
                x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
            }
            let len = (h.n * h.horizon * h.action_dim) as usize;
            out.clear();
            out.resize(len, req.obs()[0]);
            srv.respond(
                req,
                &ChunkReply {
                    chunks: &out,
                    noise: &out,
                    policy_version: 1,
                    infer_ms: start.elapsed().as_secs_f32() * 1e3,
                    batch_size: 1,
                },
            )
            .expect("respond");
        }
    }
}

struct Row {
    label: String,
    bytes: usize,
    p: [f64; 4],
    cpu_us: f64,
}

fn client_run(ipc: &Ipc, label: &str, n: u32, h: u32, a: u32, iters: usize) -> Row {
    let mut client = ipc.chunk_client().expect("client");
    let obs = [0.5f32; OBS];
    let prefix = vec![0.1f32; 2 * a as usize];
    let mut rtts = Vec::with_capacity(iters);
    let warmup = iters / 10;
    let mut cpu = 0u64;
    for i in 0..iters + warmup {
        let mut o = obs;
        o[0] = i as f32;
        let req = ChunkRequest {
            obs: &o,
            prefix: &prefix,
            d: 2,
            n,
            horizon: h,
            action_dim: a,
            policy_version: 0,
            obs_stamp_ns: 0,
            slack_us: 0,
            noise: None,
        };
        let (t0, c0) = (Instant::now(), thread_cpu_ns());
        client.request(&req).expect("request");
        let resp = client
            .wait(Duration::from_secs(5))
            .expect("wait")
            .expect("response within 5 s");
        let dt = t0.elapsed().as_secs_f64() * 1e6 - resp.header.infer_ms as f64 * 1e3;
        let dc = thread_cpu_ns() - c0;
        assert_eq!(resp.chunks()[0], i as f32);
        if i >= warmup {
            rtts.push(dt);
            cpu += dc;
        }
    }
    rtts.sort_by(|x, y| x.partial_cmp(y).unwrap());
    let q = |f: f64| rtts[((rtts.len() - 1) as f64 * f).round() as usize];
    Row {
        label: label.to_string(),
        bytes: 2 * (n * h * a) as usize * 4,
        p: [q(0.5), q(0.9), q(0.99), *rtts.last().unwrap()],
        cpu_us: cpu as f64 / iters as f64 / 1e3,
    }
}

fn shapes() -> [(&'static str, u32, u32, u32); 3] {
    [
        ("N=1 H=8 A=7", 1, 8, 7),
        ("N=32 H=8 A=7 (14 KiB)", 32, 8, 7),
        ("N=64 H=16 A=8", 64, 16, 8),
    ]
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let work_us: u64 = args
        .iter()
        .position(|a| a == "--work-us")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    let work = Duration::from_micros(work_us);
    if args.get(1).map(String::as_str) == Some("--serve") {
        let (ns, prefix) = (&args[2], &args[3]);
        serve(ns, prefix, work, || println!("READY"));
        return;
    }
    let iters = args
        .iter()
        .position(|a| a == "--iters")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(2000usize);
    let threads_only = args.iter().any(|a| a == "--threads-only");
    let prefix = format!("rtxbench{}_", std::process::id());
    let ns = "roundtrip";
    let mut rows = Vec::new();

    // server in a thread of this process
    {
        let (tx, rx) = std::sync::mpsc::channel();
        let p = prefix.clone();
        let server = std::thread::spawn(move || serve(ns, &p, work, || tx.send(()).unwrap()));
        rx.recv().unwrap();
        let ipc = Ipc::new(ns, Some(&prefix)).unwrap();
        for (label, n, h, a) in shapes() {
            rows.push(client_run(
                &ipc,
                &format!("thread  {label}"),
                n,
                h,
                a,
                iters,
            ));
        }
        // keep the publisher alive until the server is gone: a sample whose publisher is dropped
        // before the subscriber connected to it is lost
        let mut ctl = ipc.control_publisher().unwrap();
        ctl.shutdown().unwrap();
        server.join().unwrap();
    }
    // server in a child process
    if !threads_only {
        let mut child = Command::new(std::env::current_exe().unwrap())
            .args(["--serve", ns, &prefix, "--work-us", &work_us.to_string()])
            .stdout(Stdio::piped())
            .spawn()
            .unwrap();
        let mut line = String::new();
        std::io::BufRead::read_line(
            &mut std::io::BufReader::new(child.stdout.take().unwrap()),
            &mut line,
        )
        .unwrap();
        assert_eq!(line.trim(), "READY");
        let ipc = Ipc::new(ns, Some(&prefix)).unwrap();
        for (label, n, h, a) in shapes() {
            rows.push(client_run(
                &ipc,
                &format!("process {label}"),
                n,
                h,
                a,
                iters,
            ));
        }
        let mut ctl = ipc.control_publisher().unwrap();
        ctl.shutdown().unwrap();
        child.wait().unwrap();
    }
    remove_domain(&prefix).ok();

    println!(
        "chunk round trip, request -> response, event wake-ups, {iters} iterations each, server work {work_us} us subtracted"
    );
    println!();
    println!(
        "| server in / shape | response bytes | p50 us | p90 us | p99 us | max us | client CPU us/rt |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|");
    for r in rows {
        println!(
            "| {} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} |",
            r.label, r.bytes, r.p[0], r.p[1], r.p[2], r.p[3], r.cpu_us
        );
    }
}
