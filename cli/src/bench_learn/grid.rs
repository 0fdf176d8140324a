//! The grid schema: the TOML of `deploy/grids/*.toml` ([`Grid`]), the runs it expands to
//! ([`Spec`]), the table rows it makes and the task config of a run with its own delay.

use std::path::{Path, PathBuf};

use anyhow::Result;
use rtexpo_config::Variant;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub(super) enum CurveX {
    EnvSteps,
    LearnerSeconds,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct Grid {
    pub(super) tasks: Vec<String>,
    pub(super) methods: Vec<String>,
    pub(super) seeds: Vec<u64>,
    /// Env steps of every RL run; absent: each task's own budget (its config's `rl.env_steps`).
    pub(super) env_steps: Option<u64>,
    #[serde(default = "default_eval")]
    pub(super) eval_episodes: usize,
    #[serde(default)]
    pub(super) curve_every: u64,
    #[serde(default = "default_curve_episodes")]
    pub(super) curve_episodes: usize,
    #[serde(default)]
    pub(super) delays: Vec<usize>,
    pub(super) config: Option<PathBuf>,
    #[serde(default = "default_data")]
    pub(super) data: PathBuf,
    /// Every task's demonstrations and pretrained checkpoint are this task's (one base policy
    /// fine-tuned on each of a task's variants); absent: each task's own.
    pub(super) base_task: Option<String>,
    #[serde(default = "default_curve_x")]
    pub(super) curve_x: CurveX,
}

impl Grid {
    /// The env steps of an RL run on `task`.
    pub(super) fn budget(&self, task: &str) -> Result<u64> {
        match self.env_steps {
            Some(n) => Ok(n),
            None => Ok(rtexpo_config::load(task, self.config.as_deref())?
                .rl
                .env_steps),
        }
    }

    /// The task whose demonstrations and pretrained checkpoint `task`'s runs start from.
    pub(super) fn base_of<'a>(&'a self, task: &'a str) -> &'a str {
        self.base_task.as_deref().unwrap_or(task)
    }

    /// The budgets as the table says them: one number, or "each task's config budget".
    pub(super) fn budget_text(&self) -> String {
        match self.env_steps {
            Some(n) => format!("{n} env steps per RL run"),
            None => "each task's configured env steps per RL run".into(),
        }
    }
}

fn default_eval() -> usize {
    30
}
fn default_curve_episodes() -> usize {
    10
}
fn default_data() -> PathBuf {
    PathBuf::from("runs")
}
fn default_curve_x() -> CurveX {
    CurveX::EnvSteps
}

/// One run of the grid.
#[derive(Debug, Clone)]
pub(super) struct Spec {
    pub(super) task: String,
    pub(super) variant: Variant,
    pub(super) seed: u64,
    /// `None`: the task config's delay.
    pub(super) delay: Option<usize>,
}

impl Spec {
    pub(super) fn id(&self) -> String {
        let d = self.delay.map(|d| format!("__d{d}")).unwrap_or_default();
        format!(
            "{}{d}__{}__s{}",
            self.task.replace('/', "-"),
            self.variant.label(),
            self.seed
        )
    }

    /// The table row this run belongs to.
    pub(super) fn row(&self) -> String {
        match self.delay {
            Some(d) => format!("{} (d={d})", self.task),
            None => self.task.clone(),
        }
    }
}

pub(super) fn rows(grid: &Grid) -> Vec<String> {
    let mut out = Vec::new();
    for task in &grid.tasks {
        if grid.delays.is_empty() {
            out.push(task.clone());
        } else {
            out.extend(grid.delays.iter().map(|d| format!("{task} (d={d})")));
        }
    }
    out
}

/// The task config with the run's delay (written beside the results for the processes).
pub(super) fn config_for(
    spec: &Spec,
    config: Option<&Path>,
    out: &Path,
) -> Result<Option<PathBuf>> {
    let Some(d) = spec.delay else {
        return Ok(config.map(Path::to_path_buf));
    };
    let mut c = rtexpo_config::load(&spec.task, config)?;
    c.chunk.delay = d;
    // A delay-conditioned base is trained on prefixes up to the delay; one that is not
    // (`max_prefix = 0`, the Kinetix base policies) stays so.
    if c.chunk.max_prefix > 0 {
        c.chunk.max_prefix = c.chunk.max_prefix.max(d);
    }
    let path = out
        .join("configs")
        .join(format!("{}-d{d}.toml", spec.task.replace('/', "-")));
    std::fs::write(&path, toml::to_string(&c)?)?;
    Ok(Some(path))
}

/// A grid from TOML text and its methods' variants (the tests of the table and the figures).
#[cfg(test)]
pub(super) fn test_grid(text: &str) -> (Grid, Vec<Variant>) {
    use std::str::FromStr;
    let grid: Grid = toml::from_str(text).unwrap();
    let variants = grid
        .methods
        .iter()
        .map(|m| Variant::from_str(m).unwrap())
        .collect();
    (grid, variants)
}

/// A finished run of `method` on `task` (at `delay`, else the config's, 4) with final success
/// `rate` over 10 episodes (the tests of the table and the figures).
#[cfg(test)]
pub(super) fn test_run(
    task: &str,
    method: &str,
    seed: u64,
    delay: Option<usize>,
    rate: f64,
) -> (Spec, super::results::RunResult) {
    use std::str::FromStr;
    let spec = Spec {
        task: task.into(),
        variant: Variant::from_str(method).unwrap(),
        seed,
        delay,
    };
    let r = super::results::RunResult {
        id: spec.id(),
        task: task.into(),
        method: method.into(),
        noise_filter: true,
        seed,
        delay: delay.unwrap_or(4),
        exec_horizon: 4,
        env_steps: 10,
        update_calls: 1,
        final_successes: (rate * 10.0) as usize,
        final_episodes: 10,
        final_success_rate: rate,
        curve: vec![(0, 0.0, 0.1), (10, 1.0, rate)],
        seconds: 1.0,
        commit: "x".into(),
    };
    (spec, r)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::str::FromStr;

    #[test]
    fn the_shipped_grids_parse_and_a_delay_override_round_trips() {
        for (name, text) in [
            ("quick", include_str!("../../../deploy/grids/quick.toml")),
            (
                "paper-kinetix",
                include_str!("../../../deploy/grids/paper-kinetix.toml"),
            ),
            (
                "paper-arm",
                include_str!("../../../deploy/grids/paper-arm.toml"),
            ),
            (
                "varying-delay",
                include_str!("../../../deploy/grids/varying-delay.toml"),
            ),
            (
                "noise-filter",
                include_str!("../../../deploy/grids/noise-filter.toml"),
            ),
            (
                "kinetix-reduced",
                include_str!("../../../deploy/grids/kinetix-reduced.toml"),
            ),
            (
                "paper-arm-small",
                include_str!("../../../deploy/grids/paper-arm-small.toml"),
            ),
            (
                "passing-speed",
                include_str!("../../../deploy/grids/passing-speed.toml"),
            ),
        ] {
            let grid: Grid = toml::from_str(text).unwrap_or_else(|e| panic!("{name}: {e}"));
            for m in &grid.methods {
                Variant::from_str(m).unwrap_or_else(|e| panic!("{name}: {e}"));
            }
            for t in &grid.tasks {
                rtexpo_config::load(t, None).unwrap_or_else(|e| panic!("{name}: {e}"));
            }
        }
        let dir = std::env::temp_dir().join(format!("rtexpo-grid-cfg-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("configs")).unwrap();
        let spec = Spec {
            task: "kinetix/h17_unicycle".into(),
            variant: Variant::from_str("rt-expo-ft").unwrap(),
            seed: 0,
            delay: Some(2),
        };
        let path = config_for(&spec, None, &dir).unwrap().unwrap();
        let back = rtexpo_config::load(&spec.task, Some(&path)).unwrap();
        let mut want = rtexpo_config::load(&spec.task, None).unwrap();
        want.chunk.delay = 2;
        assert_eq!(back, want);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn every_shipped_grid_parses_and_gives_each_task_a_budget() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/grids");
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            let text = std::fs::read_to_string(&path).unwrap();
            let mut grid: Grid =
                toml::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            grid.config = grid.config.take().map(|c| dir.join(c));
            for task in &grid.tasks {
                let budget = grid
                    .budget(task)
                    .unwrap_or_else(|e| panic!("{}: {task}: {e:#}", path.display()));
                assert!(budget > 0, "{}: {task}", path.display());
                for name in [task.as_str(), grid.base_of(task)] {
                    let made = rtexpo_tasks::make_task(name);
                    assert!(
                        made.is_ok(),
                        "{}: {name}: {:#}",
                        path.display(),
                        made.err().unwrap()
                    );
                }
            }
        }
        let arm: Grid =
            toml::from_str(&std::fs::read_to_string(dir.join("paper-arm.toml")).unwrap()).unwrap();
        assert_eq!(
            arm.budget("object_passing").unwrap(),
            5000,
            "the task's own budget"
        );
    }
}
