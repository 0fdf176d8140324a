//! The results: what `runs/<id>.json` holds ([`RunResult`]), reading it back, and making it
//! from a finished run's `summary.json`.

use std::path::Path;

use anyhow::{Context, Result, ensure};
use serde::{Deserialize, Serialize};

use super::grid::{Grid, Spec};

/// What `runs/<id>.json` holds.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(super) struct RunResult {
    pub(super) id: String,
    pub(super) task: String,
    pub(super) method: String,
    pub(super) noise_filter: bool,
    pub(super) seed: u64,
    pub(super) delay: usize,
    pub(super) exec_horizon: usize,
    pub(super) env_steps: u64,
    pub(super) update_calls: u64,
    pub(super) final_successes: usize,
    pub(super) final_episodes: usize,
    pub(super) final_success_rate: f64,
    /// (env steps, learner compute seconds, success rate) of every evaluation.
    pub(super) curve: Vec<(u64, f64, f64)>,
    pub(super) seconds: f64,
    pub(super) commit: String,
}

pub(super) fn read_result(out: &Path, id: &str) -> Option<RunResult> {
    let text = std::fs::read_to_string(out.join("runs").join(format!("{id}.json"))).ok()?;
    serde_json::from_str(&text).ok()
}

/// Reads a finished run's `summary.json` into `runs/<id>.json` (a run stopped before its
/// budget is not finished).
pub(super) fn collect(spec: &Spec, grid: &Grid, out: &Path, commit: &str) -> Result<RunResult> {
    let id = spec.id();
    let path = out.join("work").join(&id).join("summary.json");
    let s: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(&path).with_context(|| format!("{}", path.display()))?,
    )
    .with_context(|| format!("{}: not JSON", path.display()))?;
    let final_eval = s["final_eval"]
        .as_array()
        .filter(|v| !v.is_empty())
        .ok_or_else(|| anyhow::anyhow!("{}: no final evaluation", path.display()))?;
    let (mut k, mut n) = (0usize, 0usize);
    for e in final_eval {
        k += e["successes"].as_u64().unwrap_or(0) as usize;
        n += e["episodes"].as_u64().unwrap_or(0) as usize;
    }
    let env_steps = s["env_steps"].as_u64().unwrap_or(0);
    let budget = grid.budget(&spec.task)?;
    ensure!(
        !spec.variant.method.learns() || env_steps >= budget,
        "stopped at {env_steps} of {budget} env steps"
    );
    let num = |v: &serde_json::Value| v.as_f64().unwrap_or(0.0);
    let curve = s["evals"]
        .as_array()
        .map(|v| {
            v.iter()
                .map(|e| {
                    (
                        e["env_steps"].as_u64().unwrap_or(0),
                        num(&e["learner_seconds"]),
                        num(&e["success_rate"]),
                    )
                })
                .collect()
        })
        .unwrap_or_default();
    let r = RunResult {
        id: id.clone(),
        task: spec.task.clone(),
        method: spec.variant.method.to_string(),
        noise_filter: spec.variant.noise_filter,
        seed: spec.seed,
        delay: s["delay"].as_u64().unwrap_or(0) as usize,
        exec_horizon: s["exec_horizon"].as_u64().unwrap_or(0) as usize,
        env_steps,
        update_calls: s["update_calls"].as_u64().unwrap_or(0),
        final_successes: k,
        final_episodes: n,
        final_success_rate: k as f64 / n.max(1) as f64,
        curve,
        seconds: num(&s["seconds"]),
        commit: commit.to_string(),
    };
    std::fs::write(
        out.join("runs").join(format!("{id}.json")),
        serde_json::to_string_pretty(&r)?,
    )?;
    Ok(r)
}
