//! `rtexpo bench nets`: the network operations on the hot paths at ball-balancing sizes, beside
//! PyTorch on identical shapes and this machine's single-thread SGEMM rate, all measured in one
//! run where they can be (the PyTorch column comes from `make bench-torch`, a separate process
//! run just before). Prints a table (or JSON with `--json`); medians over repeated runs.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rtexpo_nets::bc::{BcBatch, BcConfig, BcTrainer};
use rtexpo_nets::critic::CriticConfig;
use rtexpo_nets::edit::EditConfig;
use rtexpo_nets::edit_fused::FusedEdit;
use rtexpo_nets::ensemble::{self, Ensemble};
use rtexpo_nets::flow_train::FlowTrainer;
use rtexpo_nets::{BasePolicy, ChunkRequest, FlowConfig, Forward, Normalizer, Stats, device};
use serde::Serialize;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Network operations (critic step, sampling, backup decode, BC step) beside PyTorch and
    /// the machine's single-thread SGEMM rate.
    Nets(NetsArgs),
    /// The running system: selection latency, chunk round trip, update call, env steps/s.
    System(crate::bench_system::SystemArgs),
    /// A grid of tasks x methods x seeds: runs, a table in the paper's layout, learning curves.
    Learn(crate::bench_learn::LearnArgs),
    /// Training runs with more and more actors: env steps/s, server batches and time per
    /// request, the FLOP bound, chunk round trip, learner lag, shared memory per actor.
    Scale(crate::bench_scale::ScaleArgs),
    /// A short training run on one host and again split over two hosts by the bridge: chunk
    /// round trip (p50/p99) and transitions/s, both ways, with the delivery counts.
    Bridge(crate::bench_bridge::BridgeArgs),
}

#[derive(clap::Args)]
pub struct NetsArgs {
    /// Timed repetitions per measurement (after 3 warm-up runs).
    #[arg(long, default_value_t = 20)]
    iters: usize,
    /// PyTorch timings of the same operations (`make bench-torch` writes it); the column is
    /// left empty when the file is missing.
    #[arg(long, default_value = "target/bench-torch.json")]
    torch: PathBuf,
    /// Only these operations (keys: critic_step, critic_step_burn, select_q, select_edit,
    /// select_edit_burn, sample32,
    /// sample32_burn, sample1, decode64, bc_step, bc_step_burn), e.g. to profile one.
    #[arg(long, value_delimiter = ',')]
    only: Vec<String>,
    #[arg(long)]
    json: bool,
}

/// Ball-balancing sizes: policy observation, action, horizon, prefix (d), critic input.
const OBS: usize = 18;
const ACT: usize = 7;
const H: usize = 16;
const PREFIX: usize = 5;
const CRITIC_IN: usize = 120;
const BATCH: usize = 64;
/// The SGEMM reference product, `[M, K] x [K, N]`.
const SGEMM: (usize, usize, usize) = (512, 256, 512);

/// One measured operation.
#[derive(Serialize)]
struct Op {
    /// Key shared with `scripts/bench-torch.py`'s JSON.
    key: &'static str,
    what: &'static str,
    threads: usize,
    ms: f64,
    /// SGEMM rate on as many threads, measured between its runs.
    sgemm_gflops: f64,
    /// Matmul work of one run (2 m n k summed), when counted.
    gflop: Option<f64>,
    torch_ms: Option<f64>,
}

/// An operation's median time, and the machine's SGEMM rate on as many threads measured between
/// its runs: the machine's speed drifts by up to 2x within a minute here, so each operation's
/// fraction of SGEMM compares two rates taken in the same seconds.
#[derive(Clone, Copy)]
struct Timing {
    ms: f64,
    sgemm_gflops: f64,
}

impl Timing {
    /// Not measured (`--only` left it out).
    const SKIPPED: Timing = Timing {
        ms: f64::NAN,
        sgemm_gflops: f64::NAN,
    };
}

/// Times `f` `iters` times after 3 warm-up runs, a one-thread SGEMM sample after each run.
fn median_ms(iters: usize, mut f: impl FnMut()) -> Timing {
    median_ms_each(iters, &[1], |_| f())[0]
}

/// [`median_ms`] of variants of one operation on `threads[v]` threads each (`f(v)` runs
/// variant `v`), run in turn within each repetition, so that their ratio (e.g. two threads
/// against one) is taken over the same seconds; each run is followed by an SGEMM sample on as
/// many threads.
fn median_ms_each(iters: usize, threads: &[usize], mut f: impl FnMut(usize)) -> Vec<Timing> {
    for _ in 0..3 {
        (0..threads.len()).for_each(&mut f);
    }
    let mut sgemm = Sgemm::new(threads.iter().copied().max().unwrap_or(1));
    let mut samples = vec![(Vec::new(), Vec::new()); threads.len()];
    for _ in 0..iters.max(1) {
        for (v, (times, rates)) in samples.iter_mut().enumerate() {
            let t = Instant::now();
            f(v);
            times.push(t.elapsed().as_secs_f64() * 1e3);
            rates.push(sgemm.gflops(threads[v]));
        }
    }
    samples
        .iter_mut()
        .map(|(times, rates)| Timing {
            ms: median(times),
            sgemm_gflops: median(rates),
        })
        .collect()
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// SGEMM with the kernel the fused forward uses (`gemm`) on [`SGEMM`]'s shape, one product per
/// thread at once (each thread its own operands).
struct Sgemm {
    products: Vec<Product>,
}

struct Product {
    a: Vec<f32>,
    b: Vec<f32>,
    c: Vec<f32>,
}

impl Product {
    fn new() -> Self {
        let (m, k, n) = SGEMM;
        Self {
            a: vec![0.5f32; m * k],
            b: vec![0.25f32; k * n],
            c: vec![0f32; m * n],
        }
    }

    /// An untimed product (the operation before has evicted the operands), then
    /// [`Sgemm::REPS`] timed ones after `start` lets every thread go; GFLOP/s.
    fn gflops(&mut self, start: &std::sync::Barrier) -> f64 {
        let (m, k, n) = SGEMM;
        self.multiply();
        start.wait();
        let t = Instant::now();
        for _ in 0..Sgemm::REPS {
            self.multiply();
        }
        2.0 * (m * k * n * Sgemm::REPS) as f64 / t.elapsed().as_secs_f64() / 1e9
    }

    fn multiply(&mut self) {
        let (m, k, n) = SGEMM;
        // SAFETY: the three buffers are row-major m x k, k x n and m x n, as described.
        unsafe {
            gemm::gemm(
                m,
                n,
                k,
                self.c.as_mut_ptr(),
                1,
                n as isize,
                false,
                self.a.as_ptr(),
                1,
                k as isize,
                self.b.as_ptr(),
                1,
                n as isize,
                0.0,
                1.0,
                false,
                false,
                false,
                gemm::Parallelism::None,
            );
        }
    }
}

impl Sgemm {
    /// Products per thread and sample: a few ms, short beside the operations it is
    /// interleaved with.
    const REPS: usize = 4;

    fn new(threads: usize) -> Self {
        Self {
            products: (0..threads.max(1)).map(|_| Product::new()).collect(),
        }
    }

    /// One sample over `threads` threads at once, in GFLOP/s summed over them: what that many
    /// cores give right now (a virtual machine's second core is not always a whole core).
    fn gflops(&mut self, threads: usize) -> f64 {
        let (first, rest) = self.products[..threads]
            .split_first_mut()
            .expect("a product");
        let start = std::sync::Barrier::new(threads);
        std::thread::scope(|scope| {
            let others: Vec<_> = rest
                .iter_mut()
                .map(|p| scope.spawn(|| p.gflops(&start)))
                .collect();
            first.gflops(&start)
                + others
                    .into_iter()
                    .map(|h| h.join().expect("SGEMM thread"))
                    .sum::<f64>()
        })
    }
}

/// One thread, and every core when there are more.
fn thread_counts(threads: usize) -> Vec<usize> {
    if threads > 1 {
        vec![1, threads]
    } else {
        vec![1]
    }
}

/// Matmul GFLOP of one flow-model forward over `examples` examples (`requests` observations
/// encoded), plus the time conditioning, which is computed once per flow time.
pub(crate) fn flow_forward_gflop(c: &FlowConfig, examples: usize, requests: usize) -> f64 {
    let (h, ch, hid, t) = (
        c.horizon,
        c.channel_dim,
        c.channel_hidden_dim,
        c.token_hidden_dim,
    );
    let per_example = 2 * h * c.action_dim * ch // action_proj
        + c.num_blocks * (2 * 2 * t * h * ch + 2 * 2 * h * ch * hid) // token + channel MLPs
        + 2 * h * ch * c.action_dim; // out_proj
    (per_example * examples + 2 * c.obs_dim * ch * requests) as f64 / 1e9
}

/// PyTorch milliseconds by operation key, with the torch version.
fn torch_times(path: &PathBuf) -> Result<(String, serde_json::Map<String, serde_json::Value>)> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
    let version = v["torch_version"].as_str().unwrap_or("?").to_string();
    let ops = v["ms"]
        .as_object()
        .cloned()
        .with_context(|| format!("{}: no \"ms\" object", path.display()))?;
    Ok((version, ops))
}

fn bench(iters: usize, only: &[String]) -> Result<Vec<Op>> {
    let want = |key: &str| only.is_empty() || only.iter().any(|k| k == key);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let device = device::inference();
    let train = device::training();
    let mut ops = Vec::new();
    let op = |key, what, threads, t: Timing, gflop| Op {
        key,
        what,
        threads,
        ms: t.ms,
        sgemm_gflops: t.sgemm_gflops,
        gflop,
        torch_ms: None,
    };

    // Critic ensemble step.
    let mut critics = CriticConfig::new(CRITIC_IN).init(&train);
    let critic_gflop = {
        let c = CriticConfig::new(CRITIC_IN);
        let mut w = c.input_dim;
        let mut macs = 0;
        for &h in &c.hidden {
            macs += w * h;
            w = h;
        }
        // forward, and the backward's two products per layer
        3.0 * 2.0 * (BATCH * (macs + w) * c.ensemble) as f64 / 1e9
    };
    let mut adam = AdamConfig::new().init();
    let x: Vec<f32> = (0..BATCH * CRITIC_IN)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let y: Vec<f32> = (0..BATCH).map(|_| rng.random_range(-1.0..1.0)).collect();
    // What the learner runs: the plain ensemble with the hand-written backward.
    let threads = device::compute_threads();
    let mut plain = Ensemble::from_burn(&critics);
    let counts = thread_counts(threads);
    let mut trainers: Vec<_> = counts
        .iter()
        .map(|&t| ensemble::Trainer::new(&plain).with_threads(t))
        .collect();
    let times = if !want("critic_step") {
        vec![Timing::SKIPPED; counts.len()]
    } else {
        median_ms_each(iters, &counts, |v| {
            trainers[v].step(&mut plain, &x, &y, 3e-4);
        })
    };
    for (&t, ms) in counts.iter().zip(times) {
        ops.push(op(
            "critic_step",
            if t == 1 {
                "REDQ-10 critic step, B=64, in 120, 3x256 LN, Adam (hand-written backward)"
            } else {
                "the same, members split over the threads"
            },
            t,
            ms,
            Some(critic_gflop),
        ));
    }
    let xt = Tensor::<2>::from_data(TensorData::new(x, [BATCH, CRITIC_IN]), &train);
    let yt = Tensor::<1>::from_data(TensorData::new(y, [BATCH]), &train);
    let ms = if !want("critic_step_burn") {
        Timing::SKIPPED
    } else {
        median_ms(iters, || {
            // The learner's loss: sum_j mean_b (Q_j - y)^2.
            let q = critics.forward_all(xt.clone()); // [10, B]
            let err = q - yt.clone().unsqueeze_dim(0);
            let loss = (err.clone() * err).mean() * 10.0;
            let grads = GradientsParams::from_grads(loss.backward(), &critics);
            critics = adam.step(3e-4, critics.clone(), grads);
        })
    };
    ops.push(op(
        "critic_step_burn",
        "the same through burn's autodiff and Adam",
        1,
        ms,
        Some(critic_gflop),
    ));
    // The actor's selection critics: min of a pair on 2 x 32 candidates.
    let rows = 64;
    let sel_x: Vec<f32> = (0..rows * CRITIC_IN)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let mut q = vec![0.0; rows];
    let mut scratch = plain.scratch(rows);
    let ms = if !want("select_q") {
        Timing::SKIPPED
    } else {
        median_ms(iters, || {
            plain.min_pair(&sel_x, rows, (0, 1), &mut q, &mut scratch);
        })
    };
    ops.push(op(
        "select_q",
        "selection's Q: min of 2 critics on 64 candidates (plain forward)",
        1,
        ms,
        Some(critic_gflop / 3.0 / 10.0 * 2.0),
    ));

    // The actor's selection edits: the edit policy on the 32 base windows.
    let edit_rows = rows / 2;
    let window = CRITIC_IN - 64;
    let edit_policy = EditConfig::new(CRITIC_IN - window, window, 0.1).init(&device);
    let mut fused_edit = FusedEdit::from_burn(&edit_policy);
    let edit_x: Vec<f32> = sel_x[..edit_rows * CRITIC_IN].to_vec();
    let edit_noise: Vec<f32> = (0..edit_rows * window)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    // hidden 3 x 256, heads 2 x D
    let edit_gflop =
        2.0 * edit_rows as f64 * (CRITIC_IN * 256 + 2 * 256 * 256 + 256 * 2 * window) as f64 / 1e9;
    let ms = if !want("select_edit") {
        Timing::SKIPPED
    } else {
        median_ms(iters, || {
            fused_edit.sample(&edit_x, edit_rows, &edit_noise, 0.1);
        })
    };
    ops.push(op(
        "select_edit",
        "selection's edits: the edit policy on 32 windows (plain forward)",
        1,
        ms,
        Some(edit_gflop),
    ));
    let t2 = |v: &[f32], cols: usize| {
        Tensor::<2>::from_data(TensorData::new(v.to_vec(), [edit_rows, cols]), &device)
    };
    let (eo, ew, en) = (
        t2(&sel_x[..edit_rows * CRITIC_IN], CRITIC_IN).slice([0..edit_rows, 0..CRITIC_IN - window]),
        t2(&sel_x[..edit_rows * CRITIC_IN], CRITIC_IN)
            .slice([0..edit_rows, CRITIC_IN - window..CRITIC_IN]),
        t2(&edit_noise, window),
    );
    let ms = if !want("select_edit_burn") {
        Timing::SKIPPED
    } else {
        median_ms(iters, || {
            let e = edit_policy
                .sample(eo.clone(), ew.clone(), en.clone(), 0.1)
                .edit;
            let _ = e.try_into_vec_as::<f32>();
        })
    };
    ops.push(op(
        "select_edit_burn",
        "the same through burn (the selection's edit path before)",
        1,
        ms,
        Some(edit_gflop),
    ));

    // Flow policy sampling and the learner's backup decode.
    let config = FlowConfig::new(OBS, ACT, H);
    let policy = BasePolicy::new(
        config.clone(),
        Normalizer {
            obs: Stats::identity(OBS),
            action: Stats::identity(ACT),
        },
        config.init(&device),
        10,
    );
    policy.fused();
    let obs = vec![0.1f32; OBS];
    let prefix = vec![0.2f32; PREFIX * ACT];
    let steps = policy.flow_steps as f64;
    let one = |n| ChunkRequest {
        obs: &obs,
        prefix: &prefix,
        n,
        noise: None,
    };
    let mut sample_rng = ChaCha8Rng::seed_from_u64(2);
    // One timing per thread count, the counts run in turn.
    let mut time_sample = |key: &str, forward, requests: &[ChunkRequest], counts: &[usize]| {
        if !want(key) {
            return vec![Timing::SKIPPED; counts.len()];
        }
        median_ms_each(iters, counts, |v| {
            policy
                .sample_on(forward, requests, &mut sample_rng, counts[v])
                .expect("sampling");
        })
    };
    let g32 = steps * flow_forward_gflop(&config, 32, 1);
    let counts = thread_counts(threads);
    let s32 = time_sample("sample32", Forward::Fused, &[one(32)], &counts);
    for (&t, ms) in counts.iter().zip(s32) {
        ops.push(op(
            "sample32",
            if t == 1 {
                "sample 32 x 10 Euler, H=16, mixer 256/512/64 x 4 (fused)"
            } else {
                "the same, batch split over the threads"
            },
            t,
            ms,
            Some(g32),
        ));
    }
    let ms = time_sample("sample32_burn", Forward::Burn, &[one(32)], &[1])[0];
    ops.push(op(
        "sample32_burn",
        "the same through the burn model's forward",
        1,
        ms,
        Some(g32),
    ));
    let ms = time_sample("sample1", Forward::Fused, &[one(1)], &[1])[0];
    ops.push(op(
        "sample1",
        "sample 1 x 10 Euler (fused)",
        1,
        ms,
        Some(steps * flow_forward_gflop(&config, 1, 1)),
    ));
    // Backup decode: one survivor for each of 64 transitions, each its own observation.
    let observations: Vec<Vec<f32>> = (0..BATCH)
        .map(|_| (0..OBS).map(|_| rng.random_range(-1.0..1.0)).collect())
        .collect();
    let decode: Vec<ChunkRequest> = observations
        .iter()
        .map(|o| ChunkRequest {
            obs: o,
            prefix: &prefix,
            n: 1,
            noise: None,
        })
        .collect();
    let g64 = steps * flow_forward_gflop(&config, BATCH, BATCH);
    let times = time_sample("decode64", Forward::Fused, &decode, &counts);
    for (&t, ms) in counts.iter().zip(times) {
        ops.push(op(
            "decode64",
            "backup decode: 64 transitions x 1 survivor x 10 Euler (fused)",
            t,
            ms,
            Some(g64),
        ));
    }

    // BC step: what pretraining and the learner run (hand-written backward), and burn's.
    let bc_batch = BcBatch {
        obs: (0..BATCH * OBS)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect(),
        actions: (0..BATCH * H * ACT)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect(),
        valid: vec![1.0; BATCH * H],
        prefix_len: (0..BATCH).map(|_| rng.random_range(0..=PREFIX)).collect(),
    };
    let bc_gflop = Some(3.0 * flow_forward_gflop(&config, BATCH, BATCH));
    let mut step_rng = ChaCha8Rng::seed_from_u64(1);
    let mut fast = FlowTrainer::new(&config.init(&device), BcConfig::default());
    let ms = if !want("bc_step") {
        Timing::SKIPPED
    } else {
        median_ms(iters, || {
            fast.step(&bc_batch, H, ACT, &mut step_rng);
        })
    };
    ops.push(op(
        "bc_step",
        "BC step, B=64, AdamW + clip (hand-written backward)",
        1,
        ms,
        bc_gflop,
    ));
    let mut model = config.init(&train);
    let mut trainer = BcTrainer::new(BcConfig::default());
    let ms = if !want("bc_step_burn") {
        Timing::SKIPPED
    } else {
        median_ms(iters, || {
            let m = model.clone();
            (model, _) = trainer.step(m, &bc_batch, H, ACT, &mut step_rng);
        })
    };
    ops.push(op(
        "bc_step_burn",
        "the same through burn's autodiff and AdamW",
        1,
        ms,
        bc_gflop,
    ));
    Ok(ops)
}

pub fn run(cmd: Command) -> Result<()> {
    let args = match cmd {
        Command::Nets(args) => args,
        Command::System(args) => return crate::bench_system::run(args),
        Command::Learn(args) => return crate::bench_learn::run(args),
        Command::Scale(args) => return crate::bench_scale::run(args),
        Command::Bridge(args) => return crate::bench_bridge::run(args),
    };
    let torch = torch_times(&args.torch);
    let mut ops = bench(args.iters, &args.only)?;
    if let Ok((_, t)) = &torch {
        for op in &mut ops {
            // The PyTorch script runs on one thread.
            if op.threads == 1 {
                op.torch_ms = t.get(op.key).and_then(|v| v.as_f64());
            }
        }
    }
    let torch_label = match &torch {
        Ok((version, _)) => format!("PyTorch {version} ({})", args.torch.display()),
        Err(e) => format!("PyTorch: none ({e:#}; `make bench-torch` makes it)"),
    };
    ops.retain(|op| !op.ms.is_nan());
    if args.json {
        println!(
            "{}",
            serde_json::to_string(&serde_json::json!({
                "iters": args.iters,
                "sgemm_shape": [SGEMM.0, SGEMM.1, SGEMM.2],
                "compute_threads": device::compute_threads(),
                "torch": torch_label,
                "ops": ops,
            }))?
        );
        return Ok(());
    }
    println!(
        "| operation | threads | rtexpo | {torch_label} | rtexpo / PyTorch | GFLOP | GFLOP/s | of SGEMM |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|");
    for op in &ops {
        let rate = op.gflop.map(|g| g / (op.ms * 1e-3));
        println!(
            "| {} | {} | {:.2} ms | {} | {} | {} | {} | {} |",
            op.what,
            op.threads,
            op.ms,
            op.torch_ms.map_or("–".into(), |t| format!("{t:.2} ms")),
            op.torch_ms
                .map_or("–".into(), |t| format!("{:.2}x", op.ms / t)),
            op.gflop.map_or("–".into(), |g| format!("{g:.2}")),
            rate.map_or("–".into(), |r| format!("{r:.0}")),
            rate.map_or("–".into(), |r| format!(
                "{:.0}%",
                100.0 * r / op.sgemm_gflops
            )),
        );
    }
    // every core against one, the two run in turn
    let split: Vec<String> = ops
        .iter()
        .filter(|op| op.threads > 1)
        .filter_map(|many| {
            let one = ops.iter().find(|o| o.key == many.key && o.threads == 1)?;
            Some(format!(
                "{} {:.2}x (SGEMM meanwhile {:.2}x)",
                many.key,
                many.ms / one.ms,
                one.sgemm_gflops / many.sgemm_gflops
            ))
        })
        .collect();
    if !split.is_empty() {
        println!(
            "{} threads against 1, timed in turn in each repetition: {}",
            device::compute_threads(),
            split.join(", ")
        );
    }
    let rates = ops.iter().map(|op| op.sgemm_gflops);
    let (lo, hi) = rates.fold((f64::INFINITY, 0f64), |(lo, hi), r| (lo.min(r), hi.max(r)));
    println!(
        "rtexpo: this build, medians of {} runs; SGEMM {}x{}x{} with gemm (the fused forward's kernel, one thread per product), sampled after each timed run of each operation on as many threads at once and compared with that operation: {lo:.1}-{hi:.1} GFLOP/s over the rows; GFLOP counts matmuls only (2mnk); threads > 1 split the batch",
        args.iters, SGEMM.0, SGEMM.1, SGEMM.2
    );
    Ok(())
}
