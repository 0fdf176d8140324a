//! How imitable a PPO expert is, measured as `rtexpo-tasks`'s `labeller_probe` measures the
//! planner: `cargo run --release -p rtexpo-expert --example expert_probe -- EXPERT.state EPISODES`.
//!
//! The expert (sampling its Gaussian, as its demonstrations are recorded) drives EPISODES
//! episodes; at every state two more samples are drawn at the same state. Printed: the mean
//! absolute difference of the two samples' actions over the level's active dimensions, as a
//! fraction of each dimension's range (two independent uniform random actions: 1/3); the two
//! means differ by 0. The difference is zero-mean noise of a known spread around one function of
//! the state, which a flow policy learns as the label's distribution.

use rtexpo_expert::ExpertDemonstrator;

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let episodes: usize = a[2].parse()?;
    let std: Option<f32> = a.get(3).map(|s| s.parse()).transpose()?;
    let load = |seed| -> anyhow::Result<ExpertDemonstrator> {
        let e = ExpertDemonstrator::load(a[1].as_ref())?.sampling(seed);
        Ok(match std {
            Some(s) => e.with_sample_std(s),
            None => e,
        })
    };
    let (mut actor, mut asked) = (load(1)?, load(2)?);
    let cfg = actor.config.clone();
    let mut task = rtexpo_tasks::make_task(&cfg.task)?;
    let (mut sum, mut count, mut states, mut successes) = (0.0f64, 0usize, 0usize, 0usize);
    for e in 0..episodes {
        let mut obs = task.reset(e as u64).policy;
        loop {
            let pair = asked.act_batch([obs.clone(), obs.clone()].concat())?;
            for (i, (a, b)) in pair[0].iter().zip(&pair[1]).enumerate() {
                if cfg.action_mask[i] > 0.0 {
                    let range = f64::from(cfg.action_high[i] - cfg.action_low[i]);
                    sum += f64::from((a - b).abs()) / range;
                    count += 1;
                }
            }
            states += 1;
            let action = actor.act_batch(obs.clone())?.remove(0);
            let step = task.step(&action);
            if step.done() {
                successes += step.success as usize;
                break;
            }
            obs = step.obs.policy;
        }
    }
    println!(
        "{}: expert success {successes}/{episodes}; {states} states; two samples' actions differ by {:.3} (fraction of range), the means by 0, uniform random 0.333",
        cfg.task,
        sum / count.max(1) as f64
    );
    Ok(())
}
