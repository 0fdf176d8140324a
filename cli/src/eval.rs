//! `rtexpo eval`: success of a checkpoint under the chunk-delay condition, for one or more
//! delays and execution modes (a table, or JSON lines with `--json`).

use rtexpo_process::TaskArgs;
use std::path::PathBuf;

use anyhow::{Result, ensure};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rtexpo_nets::{BasePolicy, ChunkRequest};
use rtexpo_nets::{checkpoint, device};
use rtexpo_rollout::{ChunkDelay, ChunkSource, ExecMode, NextChunk, PolicySource, run_episode};
use rtexpo_select::ActorNets;
use rtexpo_select::Chooser;
use rtexpo_tasks::Observation;
use serde::Serialize;

use crate::report::{progress, wilson95};

/// A `--delay` value: a number of control steps or the task config's `chunk.delay`.
#[derive(Debug, Clone, Copy)]
enum Delay {
    Steps(usize),
    Config,
}

impl std::str::FromStr for Delay {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "config" => Ok(Self::Config),
            _ => s
                .parse()
                .map(Self::Steps)
                .map_err(|_| format!("'{s}' is neither a number of control steps nor 'config'")),
        }
    }
}

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    task: TaskArgs,
    #[arg(long)]
    checkpoint: PathBuf,
    /// Inference delay d in control steps, or `config` for the task config's deployment delay
    /// (comma-separated for several).
    #[arg(long, value_delimiter = ',', default_value = "0")]
    delay: Vec<Delay>,
    /// Execution horizon C (default: the task config's).
    #[arg(long)]
    exec_horizon: Option<usize>,
    /// naive | rtc-guided | rtc-prefix (comma-separated for several).
    #[arg(long, value_delimiter = ',', default_value = "rtc-prefix")]
    mode: Vec<ExecMode>,
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Seed of the first episode (episode i uses seed + i; the same seeds for every cell).
    #[arg(long, default_value_t = 1_000_000)]
    seed: u64,
    /// Print one JSON object per cell.
    #[arg(long)]
    json: bool,
    /// Also evaluate the execution-time system of a fine-tuned run with these actor networks
    /// (`<run>/final/actor.nets`; pass the run's `final/base.ckpt` as --checkpoint): N
    /// prefix-conditioned candidates, edits, min-of-2 Q selection on the latest observation.
    #[arg(long)]
    actor_nets: Option<PathBuf>,
    /// With --actor-nets: what to select among (comma-separated): `edit` (the 2N base and
    /// edited windows, as the actor does), `base` (the N base windows only, by Q).
    #[arg(long, value_delimiter = ',', default_value = "edit")]
    select: Vec<String>,
    /// With --actor-nets: base candidates per chunk.
    #[arg(long, default_value_t = 32)]
    candidates: usize,
}

/// One cell: `args.episodes` episodes of `source` on the evaluation seeds.
#[allow(clippy::too_many_arguments)]
fn run_cell(
    args: &Args,
    task: &mut dyn rtexpo_tasks::Task,
    source: &mut dyn ChunkSource,
    timing: ChunkDelay,
    horizon: usize,
    mode: &str,
    version: u64,
    bar: &mut crate::report::Progress,
) -> Result<Cell> {
    let (mut successes, mut length) = (0usize, 0usize);
    for i in 0..args.episodes {
        let outcome = run_episode(task, source, timing, horizon, args.seed + i as u64)?;
        successes += outcome.success as usize;
        length += outcome.length;
        bar.inc(1);
        bar.set_message(format!("{mode} d={}: {successes}/{}", timing.delay, i + 1));
    }
    let (lo, hi) = wilson95(successes, args.episodes);
    let cell = Cell {
        task: args.task.name.clone(),
        mode: mode.to_string(),
        delay: timing.delay,
        exec_horizon: timing.exec_horizon,
        episodes: args.episodes,
        successes,
        success_rate: successes as f64 / args.episodes as f64,
        ci95: [lo, hi],
        mean_length: length as f64 / args.episodes as f64,
        seed: args.seed,
        policy_version: version,
        checkpoint: args.checkpoint.display().to_string(),
    };
    if args.json {
        bar.suspend(|| println!("{}", serde_json::to_string(&cell).expect("serializable")));
    }
    Ok(cell)
}

/// The actor's execution-time system in-process: N candidates from the base policy, then the
/// actor's edit + Q selection on the latest observation.
struct SelectSource<'p> {
    policy: &'p BasePolicy,
    chooser: Chooser,
    n: usize,
    rng: ChaCha8Rng,
    pending: Option<(Vec<f32>, usize)>,
}

impl ChunkSource for SelectSource<'_> {
    fn request(&mut self, next: &NextChunk) -> Result<()> {
        let req = ChunkRequest {
            obs: &next.obs.policy,
            prefix: next.prefix,
            n: self.n,
            noise: None,
        };
        let c = self.policy.sample(&[req], &mut self.rng)?.remove(0);
        self.pending = Some((c.actions, next.d));
        Ok(())
    }
    fn take(&mut self, latest: &Observation) -> Result<Vec<f32>> {
        let (chunks, d) = self
            .pending
            .take()
            .ok_or_else(|| anyhow::anyhow!("take() before request()"))?;
        Ok(self
            .chooser
            .choose(&latest.critic, &chunks, self.n, d)?
            .chunk)
    }
}

/// One cell of the evaluation table.
#[derive(Debug, Serialize)]
pub struct Cell {
    pub task: String,
    pub mode: String,
    pub delay: usize,
    pub exec_horizon: usize,
    pub episodes: usize,
    pub successes: usize,
    pub success_rate: f64,
    pub ci95: [f64; 2],
    pub mean_length: f64,
    pub seed: u64,
    pub policy_version: u64,
    pub checkpoint: String,
}

pub fn run(args: Args) -> Result<()> {
    ensure!(args.episodes > 0, "--episodes must be > 0");
    let (header, policy) = checkpoint::load(&args.checkpoint, &device::inference())?;
    args.task
        .ensure_checkpoint_fits(&args.checkpoint, &header.task)?;
    let mut task = args.task.make_task()?;
    let chunk = args.task.load_config()?.chunk;
    let exec_horizon = args.exec_horizon.unwrap_or(chunk.exec_horizon);
    let delays: Vec<usize> = args
        .delay
        .iter()
        .map(|d| match *d {
            Delay::Steps(n) => n,
            Delay::Config => chunk.delay,
        })
        .collect();
    ensure!(
        task.spec().policy_obs_dim == policy.config.obs_dim
            && task.spec().action_dim == policy.config.action_dim,
        "checkpoint {} does not fit task {} (obs/action sizes differ)",
        args.checkpoint.display(),
        args.task.name
    );
    let nets = match &args.actor_nets {
        Some(p) => {
            let bytes = std::fs::read(p).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
            Some(
                ActorNets::decode(&bytes, &device::inference())
                    .map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?,
            )
        }
        None => None,
    };
    for s in &args.select {
        ensure!(
            s == "edit" || s == "base",
            "unknown --select '{s}' (known: edit, base)"
        );
    }
    let extra = if nets.is_some() { args.select.len() } else { 0 };
    let cells = delays.len() * (args.mode.len() + extra);
    let mut bar = progress((cells * args.episodes) as u64, "eval");
    let mut rows = Vec::new();
    for &delay in &delays {
        let timing = ChunkDelay {
            delay,
            exec_horizon,
        };
        timing.validate(policy.horizon())?;
        for &mode in &args.mode {
            // Every cell sees the same episode seeds and sampling noise stream.
            let mut source = PolicySource::new(&policy, mode, ChaCha8Rng::seed_from_u64(args.seed));
            let cell = run_cell(
                &args,
                task.as_mut(),
                &mut source,
                timing,
                policy.horizon(),
                mode.name(),
                header.version,
                &mut bar,
            )?;
            rows.push(cell);
        }
        for sel in args.select.iter().filter(|_| nets.is_some()) {
            let mut n = nets.clone().expect("filtered");
            if sel == "base" {
                n.header.edit_gain.iter_mut().for_each(|g| *g = 0.0);
            }
            let mut source = SelectSource {
                policy: &policy,
                chooser: Chooser::new(n, ChaCha8Rng::seed_from_u64(args.seed ^ 0x5E1E)),
                n: args.candidates,
                rng: ChaCha8Rng::seed_from_u64(args.seed),
                pending: None,
            };
            let name = format!("rt-expo select={sel} N={}", args.candidates);
            let cell = run_cell(
                &args,
                task.as_mut(),
                &mut source,
                timing,
                policy.horizon(),
                &name,
                header.version,
                &mut bar,
            )?;
            rows.push(cell);
        }
    }
    bar.finish();
    if !args.json {
        println!("| mode | d | C | success | 95% CI | mean length |");
        println!("|---|---|---|---|---|---|");
        for c in &rows {
            println!(
                "| {} | {} | {} | {}/{} = {:.0}% | {:.0}-{:.0}% | {:.1} |",
                c.mode,
                c.delay,
                c.exec_horizon,
                c.successes,
                c.episodes,
                100.0 * c.success_rate,
                100.0 * c.ci95[0],
                100.0 * c.ci95[1],
                c.mean_length
            );
        }
        println!(
            "task {}, checkpoint {} (version {}), episodes seeds {}..{}",
            args.task.name,
            args.checkpoint.display(),
            header.version,
            args.seed,
            args.seed + args.episodes as u64
        );
    }
    Ok(())
}
