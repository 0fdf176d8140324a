//! `rtexpo bench learn --grid FILE.toml [--jobs J]`: runs a grid of tasks x methods x seeds
//! (x delays) at a budget of env steps, each run one `rtexpo train --method M` process group
//! with its own iceoryx2 domain, and writes under `results/<grid>/`:
//!
//! - `runs/<id>.json`: one per finished run (its final evaluation and learning curve); a run
//!   whose JSON exists is not redone when the grid is run again;
//! - `table.md`: success % averaged over seeds in the paper's layout (a row per task, a column
//!   per method; bold = within 0.95x of the best RL method of the row);
//! - `curves.png`: success vs env steps per task (vs learner compute seconds with
//!   `curve_x = "learner-seconds"`, the noise-filter ablation's axis);
//! - `final.png`: final success per table row (in grid order, e.g. the delays of
//!   `varying-delay.toml` or the speeds of `passing-speed.toml`), a line per method;
//! - `work/<id>/`: each run's logs (`train.log`, the three processes' MCAP logs).
//!
//! Grid file (`deploy/grids/*.toml`):
//!
//! ```toml
//! tasks = ["ball_balance", "kinetix/h17_unicycle"]
//! methods = ["bc", "rt-expo-ft", "rt-expo-ft+no-noise-filter"]   # "+no-noise-filter": ablation
//! seeds = [0, 1]
//! env_steps = 6000        # per RL run (absent: each task's configured `rl.env_steps`)
//! eval_episodes = 30      # final evaluation, under the delay the run trained with
//! curve_every = 2000      # evaluations during training (0: final only)
//! curve_episodes = 10
//! delays = [1, 2, 3, 4]   # optional: one run per delay (default: the task config's)
//! config = "small.toml"   # optional: a task config for every task (relative to the grid file)
//! data = "runs"           # <data>/<task>/{demos.mcap,pretrained.ckpt}, made if missing
//! base_task = "object_passing"  # optional: every task starts from this task's demos and
//!                               # checkpoint (variants of one task, e.g. its speeds)
//! curve_x = "env-steps"   # or "learner-seconds"
//! ```
//!
//! Here: the arguments and [`run`]; the grid schema in [`grid`], the job pool in [`jobs`], the
//! per-run JSON in [`results`], `table.md` in [`table`] and `curves.png` and `final.png` in
//! [`plot`].

mod grid;
mod jobs;
mod plot;
mod results;
mod table;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use tracing::info;

use anyhow::{Context, Result, bail, ensure};
use std::str::FromStr;

use rtexpo_config::Variant;

use grid::{Grid, Spec};
use jobs::{prepare, run_all};
use plot::{plot_curves, plot_final};
use results::{RunResult, read_result};
use table::render_table;

#[derive(clap::Args)]
pub struct LearnArgs {
    /// The grid file.
    #[arg(long)]
    grid: PathBuf,
    /// Runs at a time (each a learner, a server and an actor).
    #[arg(long, default_value_t = 1)]
    jobs: usize,
    /// Folder of the results (default: results/<grid file stem>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print the runs and the table as one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn run(args: LearnArgs) -> Result<()> {
    let text = std::fs::read_to_string(&args.grid)
        .with_context(|| format!("grid {}: cannot read", args.grid.display()))?;
    let mut grid: Grid = toml::from_str(&text)
        .map_err(|e| anyhow::anyhow!("grid {}: {}", args.grid.display(), one_line(&e)))?;
    ensure!(
        !grid.tasks.is_empty() && !grid.methods.is_empty() && !grid.seeds.is_empty(),
        "grid {}: tasks, methods and seeds must not be empty",
        args.grid.display()
    );
    ensure!(args.jobs >= 1, "--jobs must be >= 1");
    let variants: Vec<Variant> = grid
        .methods
        .iter()
        .map(|m| Variant::from_str(m).with_context(|| format!("grid {}", args.grid.display())))
        .collect::<Result<_>>()?;
    let name = args
        .grid
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_else(|| "grid".into());
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("results").join(&name));
    let base_dir = args.grid.parent().unwrap_or(Path::new("."));
    // A config relative to the grid file, from here on as a path from here.
    grid.config = grid.config.take().map(|c| base_dir.join(c));
    let config = grid.config.clone();
    for dir in ["runs", "work", "configs"] {
        std::fs::create_dir_all(out.join(dir))
            .with_context(|| format!("creating {}", out.join(dir).display()))?;
    }
    let delays: Vec<Option<usize>> = if grid.delays.is_empty() {
        vec![None]
    } else {
        grid.delays.iter().map(|&d| Some(d)).collect()
    };
    let mut specs = Vec::new();
    for task in &grid.tasks {
        rtexpo_config::load(task, config.as_deref())?;
        for &delay in &delays {
            for &variant in &variants {
                for &seed in &grid.seeds {
                    specs.push(Spec {
                        task: task.clone(),
                        variant,
                        seed,
                        delay,
                    });
                }
            }
        }
    }
    let commit = rtexpo_process::git_commit();
    let todo: Vec<Spec> = specs
        .iter()
        .filter(|s| read_result(&out, &s.id()).is_none())
        .cloned()
        .collect();
    info!(
        "{} runs ({} done before, {} to run), {} job(s), {}; results in {}",
        specs.len(),
        specs.len() - todo.len(),
        todo.len(),
        args.jobs,
        grid.budget_text(),
        out.display()
    );
    // Prior data and checkpoints first (sequentially: they take the whole machine).
    let mut data = BTreeMap::new();
    for task in &grid.tasks {
        if todo.iter().any(|s| &s.task == task) {
            let base = grid.base_of(task);
            data.insert(task.clone(), prepare(base, &grid.data, config.as_deref())?);
        }
    }
    let finished = run_all(&args, &grid, &out, &todo, &data, config.as_deref(), &commit)?;
    let failures = finished.failures;
    // A stopped call still writes the table and figures of every run finished so far.

    let results: Vec<(Spec, RunResult)> = specs
        .iter()
        .filter_map(|s| read_result(&out, &s.id()).map(|r| (s.clone(), r)))
        .collect();
    let table = render_table(&grid, &variants, &results, &commit);
    std::fs::write(out.join("table.md"), &table)?;
    plot_curves(&grid, &variants, &results, &out.join("curves.png"))?;
    plot_final(&name, &grid, &variants, &results, &out.join("final.png"))?;
    if args.json {
        let runs: Vec<&RunResult> = results.iter().map(|(_, r)| r).collect();
        println!(
            "{}",
            serde_json::json!({"grid": name, "runs": runs, "table": table, "failed": failures})
        );
    } else {
        println!("{table}");
        println!(
            "runs: {}/runs/*.json, curves: {}, final: {}",
            out.display(),
            out.join("curves.png").display(),
            out.join("final.png").display()
        );
    }
    if finished.interrupted {
        bail!(
            "interrupted: {} run(s) ended; the table has the finished ones; run the grid again to do the rest",
            finished.ended
        );
    }
    if !failures.is_empty() {
        bail!(
            "{} run(s) failed: {} (see work/<id>/train.log)",
            failures.len(),
            failures.join(", ")
        );
    }
    Ok(())
}

fn one_line(e: &dyn std::fmt::Display) -> String {
    e.to_string()
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ")
}
