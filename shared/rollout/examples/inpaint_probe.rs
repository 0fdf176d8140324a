//! How closely each execution mode's chunks follow the actions in flight:
//! `cargo run --release -p rtexpo-rollout --example inpaint_probe -- TASK CKPT EPISODES D C`
//!
//! Per mode, over every chunk boundary with actions in flight (chunk-delay, delay D, execution
//! horizon C): the mean absolute difference between the new chunk's positions [0, D) and the
//! in-flight actions (how well it is inpainted), the jump from the last in-flight action to the
//! first executed one, and, for scale, the mean step between consecutive actions inside chunks.
//! Raw action units, averaged over the action's dimensions. Evaluation seeds 1000000...

use anyhow::Result;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rtexpo_nets::{checkpoint, device};
use rtexpo_rollout::{ChunkDelay, ChunkSource, ExecMode, NextChunk, PolicySource, run_episode};
use rtexpo_tasks::Observation;

/// Wraps a source and measures its chunks against the in-flight actions.
struct Measured<'p> {
    inner: PolicySource<'p>,
    action_dim: usize,
    in_flight: Vec<f32>,
    sums: [f64; 3],
    counts: [usize; 3],
    successes: usize,
}

impl ChunkSource for Measured<'_> {
    fn request(&mut self, next: &NextChunk) -> Result<()> {
        self.in_flight = next.prefix.to_vec();
        self.inner.request(next)
    }

    fn take(&mut self, latest: &Observation) -> Result<Vec<f32>> {
        let chunk = self.inner.take(latest)?;
        let (a, p) = (self.action_dim, &self.in_flight);
        let mean_abs = |x: &[f32], y: &[f32]| -> f64 {
            x.iter()
                .zip(y)
                .map(|(u, v)| f64::from((u - v).abs()))
                .sum::<f64>()
                / x.len() as f64
        };
        if !p.is_empty() {
            let d = p.len() / a;
            self.sums[0] += mean_abs(&chunk[..p.len()], p);
            self.counts[0] += 1;
            self.sums[1] += mean_abs(&chunk[d * a..(d + 1) * a], &p[(d - 1) * a..]);
            self.counts[1] += 1;
        }
        for pair in chunk.chunks(a).collect::<Vec<_>>().windows(2) {
            self.sums[2] += mean_abs(pair[1], pair[0]);
            self.counts[2] += 1;
        }
        Ok(chunk)
    }
}

fn main() -> Result<()> {
    let a: Vec<String> = std::env::args().collect();
    anyhow::ensure!(a.len() == 6, "usage: inpaint_probe TASK CKPT EPISODES D C");
    let (task_name, ckpt) = (&a[1], &a[2]);
    let episodes: u64 = a[3].parse()?;
    let timing = ChunkDelay {
        delay: a[4].parse()?,
        exec_horizon: a[5].parse()?,
    };
    let (_, policy) = checkpoint::load(ckpt.as_ref(), &device::inference())?;
    let mut task = rtexpo_tasks::make_task(task_name)?;
    for mode in [ExecMode::Naive, ExecMode::RtcGuided, ExecMode::RtcPrefix] {
        let mut source = Measured {
            inner: PolicySource::new(&policy, mode, ChaCha8Rng::seed_from_u64(0)),
            action_dim: policy.action_dim(),
            in_flight: Vec::new(),
            sums: [0.0; 3],
            counts: [0; 3],
            successes: 0,
        };
        for e in 0..episodes {
            let outcome = run_episode(
                task.as_mut(),
                &mut source,
                timing,
                policy.horizon(),
                1_000_000 + e,
            )?;
            source.successes += usize::from(outcome.success);
        }
        let m = |i: usize| source.sums[i] / source.counts[i].max(1) as f64;
        println!(
            "{task_name} d={} C={} {}: {}/{episodes} at the goal; chunk vs in-flight {:.3}, jump at the switch {:.3}, step inside chunks {:.3}",
            timing.delay,
            timing.exec_horizon,
            mode.name(),
            source.successes,
            m(0),
            m(1),
            m(2)
        );
    }
    Ok(())
}
