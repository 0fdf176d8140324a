//! `rtexpo expert`: trains an RL expert on a task by PPO (`rtexpo_expert`), whose mean action
//! `rtexpo demos --expert` records as demonstrations. The training state (weights, Adam
//! moments, random stream, counters) is saved to `OUT/expert.state` every `--save-every`
//! updates, at the end and on SIGINT; `--resume` continues from it (its environments start new
//! episodes). Every update appends a line to `OUT/progress.jsonl`; every `eval_every` updates
//! the mean policy plays `eval_episodes` episodes of fixed seeds, and two such evaluations in a
//! row at `stop_success` or above end the training.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::Instant;

use anyhow::{Context, Result};
use rtexpo_expert::ppo::Ppo;
use rtexpo_expert::{ExpertDemonstrator, eval};
use rtexpo_nets::state::write_atomic;
use rtexpo_process::TaskArgs;
use serde_json::json;
use tracing::info;

use crate::report::{progress, wilson95};

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    task: TaskArgs,
    /// Folder of the expert: `expert.state` and `progress.jsonl`.
    #[arg(long)]
    out: PathBuf,
    /// Simulation budget (default: the config's `[expert] env_steps`); with `--resume`, the
    /// total including what the saved state has done.
    #[arg(long)]
    env_steps: Option<u64>,
    /// Continue from `OUT/expert.state` if there is one.
    #[arg(long)]
    resume: bool,
    /// Updates between two saves of the state.
    #[arg(long, default_value_t = 10)]
    save_every: u64,
    /// Recorded demonstrations (`rtexpo demos`) whose successful episodes a share of the
    /// training episodes start part-way along, moved back from their ends as the expert learns
    /// (the config's `curriculum_*`); give the same file again with `--resume`.
    #[arg(long)]
    starts: Option<PathBuf>,
    /// Print one JSON object with the final figures on stdout.
    #[arg(long)]
    json: bool,
}

fn state_path(out: &Path) -> PathBuf {
    out.join("expert.state")
}

pub fn run(args: Args) -> Result<()> {
    let config = args.task.load_config()?;
    let cfg = config.expert.clone();
    let budget = args.env_steps.unwrap_or(cfg.env_steps);
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let state = state_path(&args.out);
    if state.exists() && !args.resume {
        anyhow::bail!(
            "{} exists: pass --resume to continue it, or remove it to start afresh",
            state.display()
        );
    }
    let mut ppo = Ppo::new(&args.task.name, cfg.clone())?;
    if let Some(path) = &args.starts {
        let (_, episodes) = rtexpo_rollout::episodes::read_episodes(path)
            .with_context(|| format!("reading the starts {}", path.display()))?;
        let recorded: Vec<Vec<Vec<f32>>> = episodes
            .into_iter()
            .filter(|e| e.success)
            .map(|e| e.critic_obs)
            .collect();
        info!(
            "{} successful recorded episodes to start from ({})",
            recorded.len(),
            path.display()
        );
        ppo.set_curriculum(recorded)?;
    }
    if args.resume && state.exists() {
        let bytes = std::fs::read(&state)?;
        ppo.restore(&bytes)
            .with_context(|| format!("resuming from {}", state.display()))?;
        info!(
            "resuming at update {} ({} env steps)",
            ppo.updates, ppo.env_steps
        );
    }
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(args.out.join("progress.jsonl"))?;
    let stop = rtexpo_process::shutdown_flag()?;
    let mut bar = progress(budget, "expert");
    bar.set_position(ppo.env_steps);
    let started = Instant::now();
    let mut last_eval = None;
    // Consecutive evaluations at `stop_success` or above.
    let mut good_evals = 0;
    let save = |ppo: &Ppo| -> Result<()> { write_atomic(&state, &ppo.save()?) };
    while ppo.env_steps < budget && !stop.load(Ordering::SeqCst) {
        let s = ppo.update()?;
        let mut line = serde_json::to_value(&s)?;
        if cfg.eval_every > 0 && s.update.is_multiple_of(cfg.eval_every) {
            let mut expert = ExpertDemonstrator::new(ppo.agent_cfg.clone(), ppo.agent())?;
            let ok = eval::successes(
                &mut expert,
                &args.task.name,
                cfg.eval_episodes,
                eval::EVAL_SEED,
            )?;
            line["eval_successes"] = json!(ok);
            line["eval_episodes"] = json!(cfg.eval_episodes);
            last_eval = Some(ok);
            if ok as f64 >= cfg.stop_success * cfg.eval_episodes as f64 {
                good_evals += 1;
            } else {
                good_evals = 0;
            }
            bar.suspend(|| {
                info!(
                    update = s.update,
                    env_steps = s.env_steps,
                    "evaluation: {ok}/{} at the goal",
                    cfg.eval_episodes
                )
            });
        }
        writeln!(log, "{line}")?;
        if s.update.is_multiple_of(args.save_every) {
            save(&ppo)?;
        }
        bar.set_position(ppo.env_steps);
        if good_evals >= 2 {
            bar.suspend(|| {
                info!(
                    "two evaluations in a row at {:.0}% or above: done",
                    100.0 * cfg.stop_success
                )
            });
            break;
        }
        bar.set_message(format!(
            "update {} train {}/{} recorded starts {}/{} back {} eval {} kl {:.3} std {:.2}",
            s.update,
            s.successes,
            s.episodes,
            s.recorded_successes,
            s.recorded_episodes,
            s.curriculum_back.map_or("-".into(), |b| b.to_string()),
            last_eval.map_or("-".into(), |k| format!("{k}/{}", cfg.eval_episodes)),
            s.approx_kl,
            s.mean_log_std.exp()
        ));
    }
    bar.finish();
    save(&ppo)?;
    // Why training ended: the evaluations reached `stop_success`, the budget ran out, or a signal.
    let stopped = if good_evals >= 2 {
        "goal"
    } else if ppo.env_steps >= budget {
        "budget"
    } else {
        "signal"
    };
    let mut expert = ExpertDemonstrator::new(ppo.agent_cfg.clone(), ppo.agent())?;
    let episodes = cfg.eval_episodes.max(1);
    let ok = eval::successes(&mut expert, &args.task.name, episodes, eval::EVAL_SEED)?;
    let (lo, hi) = wilson95(ok, episodes);
    let summary = json!({
        "task": args.task.name,
        "state": state.display().to_string(),
        "updates": ppo.updates,
        "env_steps": ppo.env_steps,
        "seconds": started.elapsed().as_secs_f64(),
        "successes": ok,
        "episodes": episodes,
        "success_ci95": [lo, hi],
        "stopped": stopped,
    });
    if args.json {
        println!("{summary}");
    } else {
        println!(
            "{}: {} updates, {} env steps; the mean policy {ok}/{episodes} at the goal [95% CI {:.0}-{:.0}%]",
            state.display(),
            ppo.updates,
            ppo.env_steps,
            100.0 * lo,
            100.0 * hi
        );
    }
    Ok(())
}
