//! `rtexpo bench nets`: the network operations on the hot paths, per CPU backend built in.
//! Prints a table (or JSON with `--json`); medians over repeated runs, measured in one process
//! so the ratios between backends are comparable.

use std::time::Instant;

use anyhow::Result;
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rtexpo_nets::bc::{BcBatch, BcConfig, BcTrainer};
use rtexpo_nets::critic::CriticConfig;
use rtexpo_nets::{BasePolicy, ChunkRequest, FlowConfig, Forward, Normalizer, Stats};
use serde::Serialize;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Critic train step, chunk sampling and BC step on every CPU backend built in.
    Nets(NetsArgs),
    /// The running system: selection latency, chunk round trip, update call, env steps/s.
    System(crate::bench_system::SystemArgs),
    /// A grid of tasks x methods x seeds: runs, a table in the paper's layout, learning curves.
    Learn(crate::bench_learn::LearnArgs),
}

#[derive(clap::Args)]
pub struct NetsArgs {
    /// Timed repetitions per measurement (after 3 warm-up runs).
    #[arg(long, default_value_t = 20)]
    iters: usize,
    #[arg(long)]
    json: bool,
}

#[derive(Serialize)]
struct Row {
    backend: &'static str,
    /// REDQ-10 critic train step: batch 64, input 120, 3x256 LayerNorm, Adam.
    critic_step_ms: f64,
    /// 32 candidates x 10 Euler steps of the ball-balance flow policy (H=16, prefix d=5).
    sample32_ms: f64,
    /// The same through the burn model's forward (the reference of the fused one).
    sample32_burn_ms: f64,
    /// 1 candidate x 10 Euler steps.
    sample1_ms: f64,
    /// One prefix-conditioned BC step, batch 64.
    bc_step_ms: f64,
}

fn backends() -> Vec<(&'static str, Device)> {
    #[allow(unused_mut)]
    let mut list = vec![("flex", Device::flex())];
    #[cfg(feature = "ndarray")]
    list.push(("ndarray", Device::ndarray()));
    list
}

fn median_ms(iters: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..3 {
        f();
    }
    let mut times: Vec<f64> = (0..iters.max(1))
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

fn bench_backend(name: &'static str, device: Device, iters: usize) -> Result<Row> {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let train = device.clone().autodiff();

    // Critic ensemble step.
    let (batch, input) = (64, 120);
    let mut critics = CriticConfig::new(input).init(&train);
    let mut adam = AdamConfig::new().init();
    let x: Vec<f32> = (0..batch * input)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let y: Vec<f32> = (0..batch).map(|_| rng.random_range(-1.0..1.0)).collect();
    let x = Tensor::<2>::from_data(TensorData::new(x, [batch, input]), &train);
    let y = Tensor::<1>::from_data(TensorData::new(y, [batch]), &train);
    let critic_step_ms = median_ms(iters, || {
        let q = critics.forward_all(x.clone()); // [10, B]
        let err = q - y.clone().unsqueeze_dim(0);
        let loss = (err.clone() * err).mean();
        let grads = GradientsParams::from_grads(loss.backward(), &critics);
        critics = adam.step(3e-4, critics.clone(), grads);
    });

    // Flow policy sampling (ball-balance sizes).
    let config = FlowConfig::new(18, 7, 16);
    let policy = BasePolicy {
        model: config.init(&device),
        norm: Normalizer {
            obs: Stats::identity(18),
            action: Stats::identity(7),
        },
        config: config.clone(),
        flow_steps: 10,
    };
    let obs = vec![0.1f32; 18];
    let prefix = vec![0.2f32; 5 * 7];
    let mut sample32 = |forward| {
        median_ms(iters, || {
            let req = ChunkRequest {
                obs: &obs,
                prefix: &prefix,
                n: 32,
                noise: None,
            };
            policy
                .sample_with(forward, &[req], &mut rng)
                .expect("sampling");
        })
    };
    let sample32_ms = sample32(Forward::Fused);
    let sample32_burn_ms = sample32(Forward::Burn);
    let sample1_ms = median_ms(iters, || {
        let req = ChunkRequest {
            obs: &obs,
            prefix: &prefix,
            n: 1,
            noise: None,
        };
        policy.sample(&[req], &mut rng).expect("sampling");
    });

    // BC step.
    let mut model = config.init(&train);
    let mut trainer = BcTrainer::new(BcConfig::default());
    let b = 64;
    let bc_batch = BcBatch {
        obs: (0..b * 18).map(|_| rng.random_range(-1.0..1.0)).collect(),
        actions: (0..b * 16 * 7)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect(),
        valid: vec![1.0; b * 16],
        prefix_len: (0..b).map(|_| rng.random_range(0..=5)).collect(),
    };
    let mut step_rng = ChaCha8Rng::seed_from_u64(1);
    let bc_step_ms = median_ms(iters, || {
        let m = model.clone();
        (model, _) = trainer.step(m, &bc_batch, 16, 7, &mut step_rng);
    });
    Ok(Row {
        backend: name,
        critic_step_ms,
        sample32_ms,
        sample32_burn_ms,
        sample1_ms,
        bc_step_ms,
    })
}

pub fn run(cmd: Command) -> Result<()> {
    let args = match cmd {
        Command::Nets(args) => args,
        Command::System(args) => return crate::bench_system::run(args),
        Command::Learn(args) => return crate::bench_learn::run(args),
    };
    let rows: Vec<Row> = backends()
        .into_iter()
        .map(|(name, device)| bench_backend(name, device, args.iters))
        .collect::<Result<_>>()?;
    if args.json {
        println!(
            "{}",
            serde_json::to_string(&serde_json::json!({
                "rayon_threads": std::env::var("RAYON_NUM_THREADS").ok(),
                "iters": args.iters,
                "rows": rows,
            }))?
        );
        return Ok(());
    }
    println!(
        "| backend | REDQ-10 critic step (B=64, in 120, 3x256 LN) | sample 32 x 10 Euler | same, burn forward | sample 1 x 10 Euler | BC step (B=64) |"
    );
    println!("|---|---|---|---|---|---|");
    for r in &rows {
        println!(
            "| {} | {:.1} ms | {:.1} ms | {:.1} ms | {:.1} ms | {:.1} ms |",
            r.backend,
            r.critic_step_ms,
            r.sample32_ms,
            r.sample32_burn_ms,
            r.sample1_ms,
            r.bc_step_ms
        );
    }
    println!(
        "medians of {} runs; RAYON_NUM_THREADS={}; backends built in: {} (build with `--features ndarray` to add ndarray)",
        args.iters,
        std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "unset".into()),
        backends()
            .iter()
            .map(|(n, _)| *n)
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(())
}
