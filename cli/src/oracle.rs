//! `rtexpo oracle`: how well critics rank the N base candidates of one chunk, against the
//! outcome each candidate actually leads to.
//!
//! For every evaluation seed, the base policy (rtc-prefix, one sample per chunk) runs up to
//! chunk `k`; there it proposes N candidates from the same delayed observation and prefix.
//! Each candidate is executed and the episode is finished with the base policy, `M` times with
//! different sampling noise: the candidate's success rate `p_j`. The task is deterministic
//! after its reset, so every branch replays the same states up to the boundary. Every critic
//! scores the same candidates on the latest observation at the boundary (as the actor does,
//! without edits), and the table reports:
//!
//! - `random`: the mean `p_j` (what one sample gets: rtc-prefix);
//! - `oracle`: what a ranking by measured outcomes gets, held out: the candidates with the best
//!   success rate over the first half of the continuations, scored on the second half (a lower
//!   bound on a perfect ranking; picking and scoring on the same continuations, the `best in
//!   sample` column, is biased upwards: with two continuations, one of 32 identical candidates
//!   at p = 0.2 succeeds twice with probability 0.7);
//! - per critic, `p` of its argmax by the ensemble mean and by the min of a sampled pair (the
//!   actor's rule), and the rank correlation (Spearman) of its scores with `p_j` over the seeds
//!   where the candidates' outcomes differ.

use rtexpo_process::TaskArgs;
use std::path::PathBuf;

use anyhow::{Context, Result, ensure};
use burn::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rtexpo_nets::argmax::best_in_groups;
use rtexpo_nets::{BasePolicy, ChunkRequest, checkpoint, device};
use rtexpo_rollout::{ChunkDelay, ChunkSource, NextChunk, run_episode};
use rtexpo_select::{ActorNets, sample_pair};
use rtexpo_tasks::Observation;
use serde::Serialize;

use crate::report::progress;

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    task: TaskArgs,
    /// The base policy that proposes the candidates and finishes the episodes.
    #[arg(long)]
    checkpoint: PathBuf,
    /// Critics to rank the candidates with (`<run>/final/actor.nets`, comma-separated).
    #[arg(long, value_delimiter = ',', required = true)]
    actor_nets: Vec<PathBuf>,
    /// Chunk indices to branch at (0: the episode's first chunk, d = 0), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "0,1")]
    chunk: Vec<usize>,
    /// Evaluation seeds per chunk index (seed, seed + 1, ...).
    #[arg(long, default_value_t = 30)]
    states: u64,
    /// Base candidates N.
    #[arg(long, default_value_t = 32)]
    candidates: usize,
    /// Continuations M per candidate (at least 2: the held-out oracle picks on half of them).
    #[arg(long, default_value_t = 2)]
    continuations: u64,
    #[arg(long, default_value_t = 1_000_000)]
    seed: u64,
    /// Print one JSON object per (chunk index, critic).
    #[arg(long)]
    json: bool,
    /// Also write every state's candidates, their success rates and each critic's scores to
    /// this file (JSON lines), for analysis beyond the table.
    #[arg(long)]
    dump: Option<PathBuf>,
}

/// Runs the base policy, swapping in candidate `j` of a fixed set at chunk `k`.
struct Branch<'p> {
    policy: &'p BasePolicy,
    seed: u64,
    k: usize,
    n: usize,
    candidates: Option<Vec<f32>>,
    j: usize,
    m: u64,
    last_index: usize,
    next: Option<Vec<f32>>,
    latest_at_k: Option<Vec<f32>>,
}

/// A generator for one (seed, chunk, ...) tuple: the same tuple gives the same stream.
fn stream(parts: &[u64]) -> ChaCha8Rng {
    let s = parts.iter().fold(0x9e37_79b9_7f4a_7c15u64, |s, &p| {
        (s ^ p).wrapping_mul(0x0100_0000_01b3).rotate_left(17)
    });
    ChaCha8Rng::seed_from_u64(s)
}

impl ChunkSource for Branch<'_> {
    fn request(&mut self, next: &NextChunk) -> Result<()> {
        self.last_index = next.index;
        let len = self.policy.chunk_len();
        let sample = |rng: &mut ChaCha8Rng, n: usize| -> Result<Vec<f32>> {
            let req = ChunkRequest {
                obs: &next.obs.policy,
                prefix: next.prefix,
                n,
                noise: None,
            };
            Ok(self.policy.sample(&[req], rng)?.remove(0).actions)
        };
        let index = next.index as u64;
        let chunk = if next.index < self.k {
            // Before the boundary every branch runs the same chunks.
            sample(&mut stream(&[self.seed, index]), 1)?
        } else if next.index == self.k {
            if self.candidates.is_none() {
                self.candidates = Some(sample(&mut stream(&[self.seed, u64::MAX]), self.n)?);
            }
            let all = self.candidates.as_ref().expect("sampled above");
            all[self.j * len..(self.j + 1) * len].to_vec()
        } else {
            sample(&mut stream(&[self.seed, index, self.j as u64, self.m]), 1)?
        };
        self.next = Some(chunk);
        Ok(())
    }

    fn take(&mut self, latest: &Observation) -> Result<Vec<f32>> {
        if self.last_index == self.k {
            self.latest_at_k = Some(latest.critic.clone());
        }
        self.next
            .take()
            .ok_or_else(|| anyhow::anyhow!("take() before request()"))
    }
}

/// Spearman rank correlation (average ranks for ties); `None` if either side is constant.
fn spearman(x: &[f32], y: &[f32]) -> Option<f64> {
    fn ranks(v: &[f32]) -> Vec<f64> {
        let mut idx: Vec<usize> = (0..v.len()).collect();
        idx.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
        let mut r = vec![0.0; v.len()];
        let mut i = 0;
        while i < idx.len() {
            let mut j = i;
            while j + 1 < idx.len() && v[idx[j + 1]] == v[idx[i]] {
                j += 1;
            }
            for &t in &idx[i..=j] {
                r[t] = (i + j) as f64 / 2.0;
            }
            i = j + 1;
        }
        r
    }
    let (rx, ry) = (ranks(x), ranks(y));
    let n = x.len() as f64;
    let (mx, my) = (rx.iter().sum::<f64>() / n, ry.iter().sum::<f64>() / n);
    let cov: f64 = rx.iter().zip(&ry).map(|(a, b)| (a - mx) * (b - my)).sum();
    let vx: f64 = rx.iter().map(|a| (a - mx).powi(2)).sum();
    let vy: f64 = ry.iter().map(|b| (b - my).powi(2)).sum();
    (vx > 0.0 && vy > 0.0).then(|| cov / (vx * vy).sqrt())
}

/// One boundary state: its candidates' success rates and what the boundary looked like.
struct State {
    seed: u64,
    /// Success rate of each candidate over all its continuations.
    p: Vec<f32>,
    /// The same over the first half of the continuations (selects the held-out oracle's pick)
    /// and over the second half (scores it).
    p_first: Vec<f32>,
    p_second: Vec<f32>,
    candidates: Vec<f32>,
    latest: Vec<f32>,
}

impl State {
    /// Candidate `j`'s executed window `[d, d + C)` of its `H x A` chunk (raw actions).
    fn window(&self, j: usize, timing: ChunkDelay, horizon: usize, action_dim: usize) -> &[f32] {
        let at = (j * horizon + timing.delay) * action_dim;
        &self.candidates[at..at + timing.exec_horizon * action_dim]
    }
}

/// Branches seed `seed` at chunk `k`; `None` if the episode ended before it.
fn branch(
    task: &mut dyn rtexpo_tasks::Task,
    policy: &BasePolicy,
    timing: ChunkDelay,
    args: &Args,
    seed: u64,
    k: usize,
) -> Result<Option<State>> {
    let mut br = Branch {
        policy,
        seed,
        k,
        n: args.candidates,
        candidates: None,
        j: 0,
        m: 0,
        last_index: 0,
        next: None,
        latest_at_k: None,
    };
    let n = args.candidates;
    let half = args.continuations / 2;
    let (mut p, mut p_first, mut p_second) = (vec![0f32; n], vec![0f32; n], vec![0f32; n]);
    for j in 0..n {
        for m in 0..args.continuations {
            (br.j, br.m, br.latest_at_k) = (j, m, None);
            let out = run_episode(task, &mut br, timing, policy.horizon(), seed)?;
            if br.latest_at_k.is_none() {
                return Ok(None);
            }
            let won = out.success as u8 as f32;
            p[j] += won / args.continuations as f32;
            if m < half {
                p_first[j] += won / half as f32;
            } else {
                p_second[j] += won / (args.continuations - half) as f32;
            }
        }
    }
    Ok(Some(State {
        seed,
        p,
        p_first,
        p_second,
        candidates: br.candidates.expect("chunk k was reached"),
        latest: br.latest_at_k.expect("chunk k was reached"),
    }))
}

/// What a ranking by the measured outcomes gets, without the selection bias of picking and
/// scoring on the same rollouts: the candidates with the best success rate over the first half
/// of the continuations, scored (ties averaged) on the second half.
fn held_out_oracle(first: &[f32], second: &[f32]) -> f64 {
    let best = first.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
    let picked: Vec<f32> = first
        .iter()
        .zip(second)
        .filter(|(f, _)| **f == best)
        .map(|(_, s)| *s)
        .collect();
    picked.iter().map(|&s| s as f64).sum::<f64>() / picked.len() as f64
}

/// A critic's scores of the state's candidates: (ensemble mean, min of a sampled pair).
fn scores(
    nets: &ActorNets,
    state: &State,
    timing: ChunkDelay,
    horizon: usize,
    rng: &mut ChaCha8Rng,
) -> Result<(Vec<f32>, Vec<f32>)> {
    let dims = &nets.header.dims;
    let norm = &nets.header.norm;
    let n = state.p.len();
    // The first chunk of an episode executes from position 0 (d = 0).
    let obs = norm.critic_obs(&state.latest);
    let mut rows = Vec::with_capacity(n * dims.critic_input_dim());
    for j in 0..n {
        rows.extend(&obs);
        rows.extend(norm.actions(state.window(j, timing, horizon, dims.action_dim)));
    }
    let dev = device::inference();
    let x = Tensor::<2>::from_data(TensorData::new(rows, [n, dims.critic_input_dim()]), &dev);
    let all = nets.critic.forward_all(x.clone());
    let read = |t: Tensor<1>| -> Result<Vec<f32>> {
        t.try_into_vec_as::<f32>()
            .map_err(|e| anyhow::anyhow!("reading Q: {e:?}"))
    };
    let mean = read(all.mean_dim(0).reshape([n]))?;
    let pair = read(
        nets.critic
            .min_pair(x, sample_pair(nets.header.critic.ensemble, rng)),
    )?;
    Ok((mean, pair))
}

/// One state scored by one critic (`--dump`).
#[derive(Debug, Serialize)]
struct Dumped<'a> {
    chunk: usize,
    seed: u64,
    critic: &'a str,
    /// Success rate of each candidate.
    p: &'a [f32],
    q_mean: &'a [f32],
    q_pair: &'a [f32],
    /// The latest critic observation at the boundary (raw).
    latest: &'a [f32],
    /// Each candidate's executed window, raw (`N x C x A`).
    windows: Vec<f32>,
}

/// One row of the table.
#[derive(Debug, Serialize)]
struct Row {
    task: String,
    chunk: usize,
    states: usize,
    candidates: usize,
    continuations: u64,
    seed: u64,
    random: f64,
    /// The held-out oracle ([`held_out_oracle`]).
    oracle: f64,
    /// The best candidate's success rate picked and scored on the same continuations: biased
    /// upwards (with few continuations a lucky candidate looks perfect).
    best_in_sample: f64,
    critic: String,
    argmax_mean: f64,
    argmax_pair: f64,
    spearman: Option<f64>,
    /// States whose candidates' outcomes differ (where a ranking can matter).
    informative_states: usize,
}

pub fn run(args: Args) -> Result<()> {
    ensure!(args.states > 0, "--states must be > 0");
    ensure!(
        args.continuations >= 2,
        "--continuations must be >= 2 (the oracle picks on half of them and scores on the rest)"
    );
    ensure!(args.candidates > 0, "--candidates must be > 0");
    let dev = device::inference();
    let (header, policy) = checkpoint::load(&args.checkpoint, &dev)?;
    args.task
        .ensure_checkpoint_fits(&args.checkpoint, &header.task)?;
    let cfg = args.task.load_config()?;
    let nets: Vec<ActorNets> = args
        .actor_nets
        .iter()
        .map(|p: &PathBuf| -> Result<ActorNets> {
            let bytes = std::fs::read(p).with_context(|| p.display().to_string())?;
            ActorNets::decode(&bytes, &dev).with_context(|| p.display().to_string())
        })
        .collect::<Result<_>>()?;
    let mut task = args.task.make_task()?;
    let delayed = ChunkDelay {
        delay: cfg.chunk.delay,
        exec_horizon: cfg.chunk.exec_horizon,
    };
    delayed.validate(policy.horizon())?;
    for n in &nets {
        let dims = &n.header.dims;
        ensure!(
            (dims.delay, dims.exec_horizon, dims.action_dim, dims.horizon)
                == (
                    delayed.delay,
                    delayed.exec_horizon,
                    policy.action_dim(),
                    policy.horizon()
                ),
            "actor nets (d {}, C {}, A {}, H {}) do not fit the task config and checkpoint",
            dims.delay,
            dims.exec_horizon,
            dims.action_dim,
            dims.horizon
        );
    }
    let per_state = args.candidates as u64 * args.continuations;
    let mut bar = progress(args.chunk.len() as u64 * args.states * per_state, "oracle");
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed);
    let mut rows = Vec::new();
    let mut dump = match &args.dump {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p).with_context(|| p.display().to_string())?,
        )),
        None => None,
    };
    for &k in &args.chunk {
        let mut states = Vec::new();
        for i in 0..args.states {
            let seed = args.seed + i;
            if let Some(s) = branch(task.as_mut(), &policy, delayed, &args, seed, k)? {
                states.push(s);
            }
            bar.inc(per_state);
            bar.set_message(format!("chunk {k}: {} states", states.len()));
        }
        ensure!(!states.is_empty(), "no episode reached chunk {k}");
        let ns = states.len() as f64;
        let random = states
            .iter()
            .map(|s| s.p.iter().sum::<f32>() as f64 / s.p.len() as f64)
            .sum::<f64>()
            / ns;
        let oracle = states
            .iter()
            .map(|s| held_out_oracle(&s.p_first, &s.p_second))
            .sum::<f64>()
            / ns;
        let best_in_sample = states
            .iter()
            .map(|s| s.p.iter().cloned().fold(0.0, f32::max) as f64)
            .sum::<f64>()
            / ns;
        // The first chunk executes from position 0; later ones from d.
        let timing = ChunkDelay {
            delay: if k == 0 { 0 } else { delayed.delay },
            ..delayed
        };
        for (net, path) in nets.iter().zip(&args.actor_nets) {
            let (mut pm, mut pp, mut rho, mut informative) = (0.0, 0.0, 0.0, 0usize);
            for s in &states {
                let (mean, pair) = scores(net, s, timing, policy.horizon(), &mut rng)?;
                if let Some(w) = &mut dump {
                    use std::io::Write;
                    let (h, a) = (policy.horizon(), policy.action_dim());
                    let windows = (0..s.p.len())
                        .flat_map(|j| s.window(j, timing, h, a).iter().copied())
                        .collect();
                    let line = Dumped {
                        chunk: k,
                        seed: s.seed,
                        critic: &path.display().to_string(),
                        p: &s.p,
                        q_mean: &mean,
                        q_pair: &pair,
                        latest: &s.latest,
                        windows,
                    };
                    writeln!(w, "{}", serde_json::to_string(&line)?)?;
                }
                let n = s.p.len();
                pm += s.p[best_in_groups(&mean, n)[0]] as f64;
                pp += s.p[best_in_groups(&pair, n)[0]] as f64;
                if let Some(r) = spearman(&mean, &s.p) {
                    rho += r;
                    informative += 1;
                }
            }
            rows.push(Row {
                task: args.task.name.clone(),
                chunk: k,
                states: states.len(),
                candidates: args.candidates,
                continuations: args.continuations,
                seed: args.seed,
                random,
                oracle,
                best_in_sample,
                critic: path.display().to_string(),
                argmax_mean: pm / ns,
                argmax_pair: pp / ns,
                spearman: (informative > 0).then(|| rho / informative as f64),
                informative_states: informative,
            });
        }
    }
    bar.finish();
    if let Some(w) = &mut dump {
        std::io::Write::flush(w)?;
    }
    print_rows(&rows, args.json)
}

fn print_rows(rows: &[Row], json: bool) -> Result<()> {
    if json {
        for r in rows {
            println!("{}", serde_json::to_string(r)?);
        }
        return Ok(());
    }
    println!(
        "| chunk | states (informative) | random pick | oracle pick (held out) | best in sample (biased) | critic | argmax of ensemble mean | argmax of min pair | Spearman |"
    );
    println!("|---:|---:|---:|---:|---:|---|---:|---:|---:|");
    for r in rows {
        println!(
            "| {} | {} ({}) | {:.2} | {:.2} | {:.2} | `{}` | {:.2} | {:.2} | {} |",
            r.chunk,
            r.states,
            r.informative_states,
            r.random,
            r.oracle,
            r.best_in_sample,
            r.critic,
            r.argmax_mean,
            r.argmax_pair,
            r.spearman.map_or("-".into(), |v| format!("{v:.2}"))
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::{held_out_oracle, spearman};

    #[test]
    fn held_out_oracle_scores_the_first_halfs_best_on_the_second() {
        // Candidates 1 and 2 tie on the first half; their second halves average.
        let v = held_out_oracle(&[0.0, 1.0, 1.0, 0.5], &[1.0, 0.0, 1.0, 1.0]);
        assert!((v - 0.5).abs() < 1e-9);
        // A lucky first half is not rewarded by the score.
        assert_eq!(held_out_oracle(&[1.0, 0.0], &[0.0, 1.0]), 0.0);
    }

    #[test]
    fn spearman_ranks_with_ties_and_constant_sides() {
        let r = spearman(&[0.1, 0.2, 0.3, 0.4], &[0.0, 0.0, 1.0, 1.0]).unwrap();
        assert!((r - 0.894_427).abs() < 1e-5, "{r}");
        let r = spearman(&[4.0, 3.0, 2.0, 1.0], &[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert!((r + 1.0).abs() < 1e-9);
        assert!(spearman(&[1.0, 2.0], &[0.5, 0.5]).is_none());
    }
}
