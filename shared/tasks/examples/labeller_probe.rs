//! How imitable the Kinetix planner is as a function of the state:
//! `cargo run --release -p rtexpo-tasks --example labeller_probe -- LEVEL EPISODES [HORIZON]`.
//!
//! The planner drives EPISODES episodes. At every replan, two copies of it, given other
//! random streams, are asked about the same state: `warm` copies keep the plan it would
//! warm-start from (what a DAgger round's labeller sees: the planner planning alongside the
//! policy), `cold` copies forget it (a labeller asked about a state out of the blue). Printed:
//! the mean absolute difference of their first actions and of their first HORIZON actions
//! (default 8, the Kinetix chunk), over the level's active dimensions, as a fraction of each
//! dimension's range; next to it the same for two independent uniform random actions (1/3).
//! Also printed: the planner's own success. `MARGIN=M` sets the planner's margin, `CANDIDATES=N` its plans per replan.

use rtexpo_tasks::kinetix::planner::{Planner, PlannerParams};
use rtexpo_tasks::kinetix::{KinetixTask, action_mask, load_level};
use rtexpo_tasks::{Demonstrator, Observation, Task};

/// Mean over active dimensions of |a - b| / range, over the first `n` steps of two plans.
fn gap(a: &[[f32; 6]], b: &[[f32; 6]], n: usize, mask: &[f32]) -> f64 {
    let range = [2.0, 2.0, 2.0, 2.0, 1.0, 1.0];
    let (mut sum, mut count) = (0.0, 0usize);
    for (x, y) in a.iter().zip(b).take(n) {
        for i in 0..6 {
            if mask[i] > 0.0 {
                sum += ((x[i] - y[i]).abs() / range[i]) as f64;
                count += 1;
            }
        }
    }
    sum / count.max(1) as f64
}

fn ask(planner: &Planner, seed: u64, cold: bool, obs: &Observation) -> Vec<[f32; 6]> {
    let mut p = planner.clone();
    p.reseed(seed);
    if cold {
        p.forget_plan();
    }
    p.act(obs);
    p.plan_actions()
}

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let name = &a[1];
    let level = load_level(name).expect("level");
    let episodes: usize = a[2].parse().expect("EPISODES");
    let horizon: usize = a.get(3).map_or(8, |h| h.parse().expect("HORIZON"));
    let mask = action_mask(&level);
    let mut task = KinetixTask::from_level(level.clone());
    let mut params = PlannerParams::for_level(name);
    if let Ok(m) = std::env::var("MARGIN") {
        params.margin = m.parse().expect("MARGIN");
    }
    if let Ok(c) = std::env::var("CANDIDATES") {
        params.candidates = c.parse().expect("CANDIDATES");
    }
    let mut planner = Planner::with_params(level, params);
    let (mut warm, mut cold, mut states, mut successes) = ([0.0; 2], [0.0; 2], 0usize, 0usize);
    let mut seed = 1u64 << 40;
    for e in 0..episodes {
        planner.reset();
        let mut obs = task.reset(e as u64);
        let mut t = 0;
        loop {
            if t % planner.knot() == 0 {
                seed += 2;
                let (w1, w2) = (
                    ask(&planner, seed, false, &obs),
                    ask(&planner, seed + 1, false, &obs),
                );
                let (c1, c2) = (
                    ask(&planner, seed, true, &obs),
                    ask(&planner, seed + 1, true, &obs),
                );
                warm[0] += gap(&w1, &w2, 1, &mask);
                warm[1] += gap(&w1, &w2, horizon, &mask);
                cold[0] += gap(&c1, &c2, 1, &mask);
                cold[1] += gap(&c1, &c2, horizon, &mask);
                states += 1;
            }
            let step = task.step(&planner.act(&obs));
            t += 1;
            obs = step.obs.clone();
            if step.done() {
                successes += step.success as usize;
                break;
            }
        }
    }
    let n = states as f64;
    println!(
        "{name}: planner success {successes}/{episodes}; {states} states; first action / first {horizon} actions differ by (fraction of range): warm {:.3} / {:.3}, cold {:.3} / {:.3}, uniform random 0.333",
        warm[0] / n,
        warm[1] / n,
        cold[0] / n,
        cold[1] / n
    );
}
