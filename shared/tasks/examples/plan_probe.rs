//! Tunes the Kinetix planner: `cargo run --release -p rtexpo-tasks --example plan_probe --
//! LEVEL EPISODES KNOT KNOTS CANDIDATES [ROLLOUTS]` prints the success rate and the time per episode
//! (`MARGIN=M` sets the planner's margin).

use std::time::Instant;

use rtexpo_tasks::kinetix::planner::{Planner, PlannerParams};
use rtexpo_tasks::kinetix::{KinetixTask, load_level};
use rtexpo_tasks::{Demonstrator, Task};

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let level = load_level(&a[1]).expect("level");
    let episodes: usize = a[2].parse().unwrap();
    let mut params = PlannerParams::for_level(&a[1]);
    if a.len() > 5 {
        params = PlannerParams {
            knot: a[3].parse().unwrap(),
            knots: a[4].parse().unwrap(),
            candidates: a[5].parse().unwrap(),
            rollouts: a.get(6).map_or(1, |r| r.parse().unwrap()),
            ..params
        };
    }
    if let Ok(m) = std::env::var("MARGIN") {
        params.margin = m.parse().expect("MARGIN");
    }
    let mut task = KinetixTask::from_level(level.clone());
    if let Ok(std) = std::env::var("NOISE") {
        task.set_action_noise(std.parse().unwrap());
    }
    let verbose = std::env::var("VERBOSE").is_ok();
    let mut planner = Planner::with_params(level, params);
    let start = Instant::now();
    let (mut ok, mut fail, mut len) = (0, 0, 0);
    for e in 0..episodes {
        planner.reset();
        let mut obs = task.reset(e as u64);
        loop {
            let step = task.step(&planner.act(&obs));
            len += 1;
            if verbose && len % 8 == 0 {
                let st = task.world().state();
                let d = task.world().green_blue_distance();
                let xs: Vec<String> = (0..16)
                    .filter(|i| st[i * 6] != 0.0)
                    .map(|i| {
                        format!(
                            "{i}:({:.2},{:.2},{:.2})",
                            st[i * 6],
                            st[i * 6 + 1],
                            st[i * 6 + 2]
                        )
                    })
                    .collect();
                println!("t={len} d={d:.2} {}", xs.join(" "));
            }
            obs = step.obs.clone();
            if step.done() {
                ok += step.success as usize;
                fail += (step.terminated && !step.success) as usize;
                if verbose {
                    println!(
                        "episode {e}: success {} terminated {}",
                        step.success, step.terminated
                    );
                }
                break;
            }
        }
    }
    let secs = start.elapsed().as_secs_f64();
    println!(
        "{} {params:?}: success {ok}/{episodes}, failure {fail}, mean length {:.0}, {:.2} s/episode",
        a[1],
        len as f64 / episodes as f64,
        secs / episodes as f64
    );
}
