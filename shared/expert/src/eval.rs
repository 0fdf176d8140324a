//! Deterministic evaluation of an expert: episodes run side by side, every action the mean.

use anyhow::Result;
use rtexpo_tasks::Task;

use crate::ExpertDemonstrator;

/// Seeds of evaluation episodes start here (training episodes use their own).
pub const EVAL_SEED: u64 = 1_000_000;

/// Successes of `episodes` episodes (seeds `seed`, `seed + 1`, ...) of `task` with the expert.
pub fn successes(
    expert: &mut ExpertDemonstrator,
    task: &str,
    episodes: usize,
    seed: u64,
) -> Result<usize> {
    let mut tasks: Vec<Box<dyn Task>> = Vec::with_capacity(episodes);
    let mut obs = Vec::with_capacity(episodes);
    for i in 0..episodes {
        let mut t = rtexpo_tasks::make_task(task)?;
        obs.push(t.reset(seed + i as u64).policy);
        tasks.push(t);
    }
    let mut live: Vec<usize> = (0..episodes).collect();
    let mut ok = 0;
    while !live.is_empty() {
        let actions = expert.act_batch(live.iter().flat_map(|&i| obs[i].clone()).collect())?;
        let mut still = Vec::with_capacity(live.len());
        for (&i, a) in live.iter().zip(actions) {
            let step = tasks[i].step(&a);
            if step.done() {
                ok += step.success as usize;
            } else {
                obs[i] = step.obs.policy;
                still.push(i);
            }
        }
        live = still;
    }
    Ok(ok)
}
