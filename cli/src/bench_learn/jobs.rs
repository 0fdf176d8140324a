//! The job pool: the prior data and checkpoints made first, then the runs, each one
//! `rtexpo train` process group, `--jobs` J at a time, with Ctrl-C handling and progress.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use tracing::{info, warn};

use anyhow::{Context, Result, ensure};
use rtexpo_process::sibling_binary;

use super::LearnArgs;
use super::grid::{Grid, Spec, config_for};
use super::results::collect;

/// `<data>/<task>/{demos.mcap, pretrained.ckpt}`, made with `rtexpo demos` / `rtexpo pretrain`
/// when missing.
pub(super) fn prepare(
    task: &str,
    data: &Path,
    config: Option<&Path>,
) -> Result<(PathBuf, PathBuf)> {
    let dir = data.join(task);
    let (demos, ckpt) = (dir.join("demos.mcap"), dir.join("pretrained.ckpt"));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let cfg: Vec<String> = config
        .map(|c| vec!["--config".to_string(), c.display().to_string()])
        .unwrap_or_default();
    let step = |what: &str, args: Vec<String>| -> Result<()> {
        info!("{task}: making {what}");
        let status = Command::new(sibling_binary("rtexpo")?)
            .args(&args)
            .args(&cfg)
            .stdout(Stdio::null())
            .status()
            .with_context(|| format!("running rtexpo {}", args[0]))?;
        ensure!(status.success(), "{task}: making {what} failed ({status})");
        Ok(())
    };
    let p = |x: &Path| x.display().to_string();
    if !demos.exists() {
        let args = ["demos", "--task", task, "--out", &p(&demos)];
        step("the demonstrations", args.map(String::from).to_vec())?;
    }
    if !ckpt.exists() {
        let args = [
            "pretrain",
            "--task",
            task,
            "--demos",
            &p(&demos),
            "--out",
            &p(&ckpt),
        ];
        step("the pretrained checkpoint", args.map(String::from).to_vec())?;
    }
    Ok((demos, ckpt))
}

struct Running {
    spec: Spec,
    child: Child,
    started: Instant,
}

pub(super) fn run_all(
    args: &LearnArgs,
    grid: &Grid,
    out: &Path,
    todo: &[Spec],
    data: &BTreeMap<String, (PathBuf, PathBuf)>,
    config: Option<&Path>,
    commit: &str,
) -> Result<Finished> {
    let started = Instant::now();
    // Ctrl-C: the runs in progress stop themselves (same terminal) and are not recorded; no
    // new run starts; a later call runs what is missing.
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    {
        let s = stop.clone();
        ctrlc::set_handler(move || s.store(true, std::sync::atomic::Ordering::SeqCst))
            .context("installing the Ctrl-C handler")?;
    }
    let mut queue: std::collections::VecDeque<Spec> = todo.iter().cloned().collect();
    let mut running: Vec<Running> = Vec::new();
    let (mut done, mut failures) = (0usize, Vec::new());
    while !queue.is_empty() || !running.is_empty() {
        if stop.load(std::sync::atomic::Ordering::SeqCst) && !queue.is_empty() {
            warn!(
                "interrupted; waiting for {} run(s) to stop, {} not started",
                running.len(),
                queue.len()
            );
            queue.clear();
        }
        while running.len() < args.jobs
            && let Some(spec) = queue.pop_front()
        {
            let (demos, ckpt) = &data[&spec.task];
            running.push(start(grid, out, &spec, demos, ckpt, config)?);
        }
        std::thread::sleep(Duration::from_millis(200));
        let mut i = 0;
        while i < running.len() {
            let Some(status) = running[i].child.try_wait()? else {
                i += 1;
                continue;
            };
            let r = running.swap_remove(i);
            done += 1;
            let id = r.spec.id();
            let secs = r.started.elapsed().as_secs_f64();
            let outcome = if stop.load(std::sync::atomic::Ordering::SeqCst) {
                Err(anyhow::anyhow!("interrupted (not recorded)"))
            } else if status.success() {
                collect(&r.spec, grid, out, commit)
            } else {
                Err(anyhow::anyhow!("exit {status}"))
            };
            let left = todo.len() - done;
            let per = started.elapsed().as_secs_f64() / done as f64 * args.jobs as f64;
            let eta = per * left as f64 / args.jobs as f64;
            match outcome {
                Ok(res) => info!(
                    "[{done}/{}] {id}: {}/{} = {:.0}% in {secs:.0} s; eta {}",
                    todo.len(),
                    res.final_successes,
                    res.final_episodes,
                    100.0 * res.final_success_rate,
                    clock(eta)
                ),
                Err(e) => {
                    warn!(
                        "[{done}/{}] {id} FAILED ({e:#}); log {}",
                        todo.len(),
                        out.join("work").join(&id).join("train.log").display()
                    );
                    failures.push(id);
                }
            }
        }
    }
    Ok(Finished {
        failures,
        interrupted: stop.load(std::sync::atomic::Ordering::SeqCst),
        ended: done,
    })
}

/// How a call's runs ended.
pub(super) struct Finished {
    /// Ids of the runs that failed.
    pub failures: Vec<String>,
    /// Ctrl-C stopped the call; the runs it did not finish are not recorded.
    pub interrupted: bool,
    /// Runs that ended (finished, failed or stopped).
    pub ended: usize,
}

fn clock(secs: f64) -> String {
    let s = secs.max(0.0).round() as u64;
    format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
}

fn start(
    grid: &Grid,
    out: &Path,
    spec: &Spec,
    demos: &Path,
    ckpt: &Path,
    config: Option<&Path>,
) -> Result<Running> {
    let work = out.join("work").join(spec.id());
    let _ = std::fs::remove_dir_all(&work);
    std::fs::create_dir_all(&work)?;
    let p = |x: &Path| x.display().to_string();
    let mut a: Vec<String> = [
        "train",
        "--task",
        &spec.task,
        "--method",
        spec.variant.method.name(),
        "--seed",
        &spec.seed.to_string(),
        "--env-steps",
        &grid.budget(&spec.task)?.to_string(),
        "--final-eval-episodes",
        &grid.eval_episodes.to_string(),
        "--eval-every",
        &grid.curve_every.to_string(),
        "--eval-episodes",
        &grid.curve_episodes.to_string(),
        "--baseline-episodes",
        "0",
        "--checkpoint",
        &p(ckpt),
        "--demos",
        &p(demos),
        "--out",
        &p(&work),
        "--json",
    ]
    .map(String::from)
    .to_vec();
    if !spec.variant.noise_filter {
        a.push("--no-noise-filter".into());
    }
    if let Some(c) = config_for(spec, config, out)? {
        a.extend(["--config".into(), p(&c)]);
    }
    let log = std::fs::File::create(work.join("train.log"))?;
    let child = Command::new(sibling_binary("rtexpo")?)
        .args(&a)
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .context("starting rtexpo train")?;
    Ok(Running {
        spec: spec.clone(),
        child,
        started: Instant::now(),
    })
}
