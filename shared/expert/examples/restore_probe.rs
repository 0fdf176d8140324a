//! How faithful a restored start is: for every successful recorded episode of a demos file,
//! restore the state `back` steps before its end and replay the recorded actions from there
//! without the task's action noise; the share that still reaches the goal.
//!
//! `cargo run --release -p rtexpo-expert --example restore_probe -- TASK DEMOS.mcap BACK...`

use rtexpo_tasks::Task;
use rtexpo_tasks::kinetix::KinetixTask;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let (task, demos) = (&args[1], &args[2]);
    let level = task.strip_prefix("kinetix/").expect("a kinetix task");
    let (_, episodes) = rtexpo_rollout::episodes::read_episodes(demos.as_ref())?;
    for back in args[3..].iter().map(|b| b.parse::<usize>().unwrap()) {
        let (mut tried, mut reached, mut noisy) = (0, 0, 0);
        for e in episodes.iter().filter(|e| e.success) {
            let at = e.critic_obs.len().saturating_sub(back);
            for noise in [0.0, 0.1] {
                let mut t = KinetixTask::new(level)?;
                t.set_action_noise(noise);
                t.reset(e.seed);
                t.restore(&e.critic_obs[at]).expect("restorable");
                let mut ok = false;
                for a in &e.actions[at..] {
                    let s = t.step(a);
                    if s.done() {
                        ok = s.success;
                        break;
                    }
                }
                if noise == 0.0 {
                    tried += 1;
                    reached += ok as usize;
                } else {
                    noisy += ok as usize;
                }
            }
        }
        println!(
            "{task} back {back}: {reached}/{tried} replayed noiselessly reach the goal, {noisy}/{tried} with the task's noise"
        );
    }
    Ok(())
}
