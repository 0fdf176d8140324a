//! How much observation delay alone costs on a level, measured with a PPO expert's mean:
//! `cargo run --release -p rtexpo-expert --example delay_probe -- EXPERT.state EPISODES K...`
//!
//! For each delay k, two ways of acting:
//! - feedback: every step, the action the expert takes at the observation k steps old;
//! - chunks (H = 8, C = 4, naive execution as the benchmark's): every C steps, the expert's
//!   own noise-free continuation from the state k steps old (the level restored to it and the
//!   expert rolled H steps ahead in the simulator), of which the actions k..k + C are executed.
//!   This is the chunk a perfect clone of the expert would propose at delay k: what BC at
//!   d = k can reach at best without inpainting. At k = 0 it replans every C steps on the
//!   latest state.
//! - inpainted chunks: the same, but the continuation first replays the k in-flight actions (the
//!   ones the last chunk executes while this one is computed) from the state k steps old, and
//!   the expert acts from the state they lead to: the chunk a perfect real-time-chunking clone
//!   would propose (its prefix what was executed, the rest the expert's answer to where that
//!   prefix leads).
//!
//! Episodes use the evaluation seeds 1000000...

use std::collections::VecDeque;

use rtexpo_expert::ExpertDemonstrator;
use rtexpo_tasks::Task;
use rtexpo_tasks::kinetix::KinetixTask;

const EVAL_SEED: u64 = 1_000_000;
const HORIZON: usize = 8;
const EXEC: usize = 4;

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    anyhow::ensure!(
        a.len() >= 4,
        "usage: delay_probe EXPERT.state EPISODES K..."
    );
    let episodes: u64 = a[2].parse()?;
    let mut expert = ExpertDemonstrator::load(a[1].as_ref())?;
    let name = expert.config.task.clone();
    let mut task = rtexpo_tasks::make_task(&name)?;
    let level = name
        .strip_prefix("kinetix/")
        .ok_or_else(|| anyhow::anyhow!("{name}: the chunks need a Kinetix level to restore"))?;
    let mut scratch = KinetixTask::new(level)?;
    scratch.set_action_noise(0.0);
    for k in a[3..].iter().map(|s| s.parse::<usize>()) {
        let k = k?;
        anyhow::ensure!(
            k + EXEC <= HORIZON,
            "k = {k}: the chunk has {HORIZON} actions"
        );
        let (mut feedback, mut chunks, mut inpainted) = (0, 0, 0);
        for e in 0..episodes {
            let seed = EVAL_SEED + e;
            feedback += u64::from(feedback_episode(&mut expert, task.as_mut(), seed, k)?);
            for (count, inpaint) in [(&mut chunks, false), (&mut inpainted, true)] {
                let ok = chunk_episode(&mut expert, task.as_mut(), &mut scratch, seed, k, inpaint)?;
                *count += u64::from(ok);
            }
        }
        println!(
            "{name}: observations {k} steps old: feedback {feedback}/{episodes}, chunks (C = {EXEC}) {chunks}/{episodes}, inpainted chunks {inpainted}/{episodes} at the goal"
        );
    }
    Ok(())
}

fn feedback_episode(
    expert: &mut ExpertDemonstrator,
    task: &mut dyn Task,
    seed: u64,
    k: usize,
) -> anyhow::Result<bool> {
    // The last k + 1 observations; the oldest is acted on (the first repeated at the start).
    let first = task.reset(seed).policy;
    let mut seen: VecDeque<Vec<f32>> = std::iter::repeat_n(first, k + 1).collect();
    loop {
        let step = task.step(&expert.act_batch(seen[0].clone())?.remove(0));
        if step.done() {
            return Ok(step.success);
        }
        seen.pop_front();
        seen.push_back(step.obs.policy);
    }
}

fn chunk_episode(
    expert: &mut ExpertDemonstrator,
    task: &mut dyn Task,
    scratch: &mut KinetixTask,
    seed: u64,
    k: usize,
    inpaint: bool,
) -> anyhow::Result<bool> {
    let first = task.reset(seed).critic;
    let mut states: VecDeque<Vec<f32>> = std::iter::repeat_n(first, k + 1).collect();
    // The actions the last chunk executes next (the in-flight ones at the next boundary).
    let mut in_flight: Vec<Vec<f32>> = Vec::new();
    loop {
        let prefix = if inpaint { &in_flight[..] } else { &[] };
        let chunk = continuation(expert, scratch, seed, &states[0], prefix)?;
        in_flight = chunk[EXEC..EXEC + k].to_vec();
        for action in &chunk[k..k + EXEC] {
            let step = task.step(action);
            if step.done() {
                return Ok(step.success);
            }
            states.pop_front();
            states.push_back(step.obs.critic);
        }
    }
}

/// H actions from the restored state, rolled ahead in `scratch` without noise: `prefix` first,
/// then the expert's (past the episode's end the last action is repeated).
fn continuation(
    expert: &mut ExpertDemonstrator,
    scratch: &mut KinetixTask,
    seed: u64,
    critic_obs: &[f32],
    prefix: &[Vec<f32>],
) -> anyhow::Result<Vec<Vec<f32>>> {
    scratch.reset(seed);
    let mut obs = scratch
        .restore(critic_obs)
        .ok_or_else(|| anyhow::anyhow!("the task cannot be restored"))?
        .policy;
    let mut chunk = Vec::with_capacity(HORIZON);
    while chunk.len() < HORIZON {
        let action = match prefix.get(chunk.len()) {
            Some(a) => a.clone(),
            None => expert.act_batch(obs.clone())?.remove(0),
        };
        let step = scratch.step(&action);
        chunk.push(action);
        if step.done() {
            break;
        }
        obs = step.obs.policy;
    }
    while chunk.len() < HORIZON {
        chunk.push(chunk[chunk.len() - 1].clone());
    }
    Ok(chunk)
}
