//! Per-task configuration. Every value has the paper's number as its default (appendix tables
//! "Shared optimization hyperparameters", "Task-specific hyperparameters"); a task's TOML file
//! in `deploy/config/` is embedded in the binaries and may be replaced with `--config FILE`.
//! Unknown or ill-typed fields are refused with one line naming the file, line and field.

use std::path::Path;

use anyhow::{Result, anyhow, ensure};
use rtexpo_nets::FlowConfig;
use rtexpo_nets::bc::BcConfig;
use serde::{Deserialize, Serialize};

mod latency;
mod method;
mod timing;
pub use latency::Latency;
pub use method::{Acts, Method, MethodDef, Trains, Variant};
pub use timing::ChunkDelay;

/// Chunking and latency.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ChunkConfig {
    /// Chunk horizon H (actions per sampled chunk).
    pub horizon: usize,
    /// Execution horizon C (actions executed per chunk; replan every C steps).
    pub exec_horizon: usize,
    /// Deployment inference delay d in control steps.
    pub delay: usize,
    /// Largest prefix length d_max sampled in pretraining (d ~ U{0..d_max}).
    pub max_prefix: usize,
    /// Euler steps when sampling.
    pub flow_steps: usize,
}

impl Default for ChunkConfig {
    fn default() -> Self {
        Self {
            horizon: 16,
            exec_horizon: 8,
            delay: 5,
            max_prefix: 5,
            flow_steps: 10,
        }
    }
}

/// Sizes of the flow model (the RTC Kinetix mixer).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    pub channel_dim: usize,
    pub channel_hidden_dim: usize,
    pub token_hidden_dim: usize,
    pub num_blocks: usize,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            channel_dim: 256,
            channel_hidden_dim: 512,
            token_hidden_dim: 64,
            num_blocks: 4,
        }
    }
}

/// Demonstration collection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DemosConfig {
    pub episodes: usize,
    /// Seed of the first episode (episode i uses seed + i).
    pub seed: u64,
    /// Std of the Gaussian noise added to the demonstrator's actions when executed. The
    /// intended action is recorded as the imitation target (DART-style): the policy sees how to
    /// recover from perturbed states, and cannot imitate by copying the last action out of the
    /// plate velocity.
    pub action_noise: f32,
}

impl Default for DemosConfig {
    fn default() -> Self {
        Self {
            episodes: 200,
            seed: 0,
            action_noise: 0.0,
        }
    }
}

/// Offline pretraining of the base policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PretrainConfig {
    pub steps: usize,
    pub batch_size: usize,
    /// Train only on successful demonstrations.
    pub success_only: bool,
    pub seed: u64,
    /// Input augmentation: Gaussian noise (std in normalized units) added to ranges of the
    /// policy observation while training, e.g. proprioceptive velocities that would otherwise
    /// let the policy imitate by copying its previous command.
    pub obs_noise: Vec<ObsNoise>,
    /// Input augmentation: Gaussian noise (std in normalized action units) on the prefix
    /// actions a training example is conditioned on (0: none). In the demonstrations the
    /// prefix is the demonstrator's own reaction to the observation; at deployment it is the
    /// policy's earlier plan, made from an older one.
    pub prefix_noise: f32,
    /// AdamW settings (`[pretrain.optimizer]`).
    pub optimizer: BcConfig,
}

/// Noise on the policy-observation dimensions `start..end` (defined with the BC batches it
/// augments, [`rtexpo_nets::bc::add_obs_noise`]).
pub use rtexpo_nets::bc::ObsNoise;

impl Default for PretrainConfig {
    fn default() -> Self {
        Self {
            steps: 5000,
            batch_size: 128,
            success_only: true,
            seed: 0,
            obs_noise: Vec::new(),
            prefix_noise: 0.0,
            optimizer: BcConfig::default(),
        }
    }
}

/// Evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    pub episodes: usize,
    /// Seed of the first evaluation episode (disjoint from the demonstration seeds).
    pub seed: u64,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            episodes: 100,
            seed: 1_000_000,
        }
    }
}

/// Where prior (demonstration) data goes (paper, "Task-specific hyperparameters").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PriorData {
    /// Demonstration transitions are put into the online replay buffer once, at the start.
    SeededInBuffer,
    /// Half of every critic minibatch is drawn from the demonstrations.
    HalfOfEachBatch,
}

/// Online fine-tuning with Real-Time EXPO-FT (paper section 4 and appendix tables).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RlConfig {
    /// Env-step budget of a run (all actors together).
    pub env_steps: u64,
    /// Discount per control step; a chunk transition bootstraps with gamma^C.
    pub gamma: f32,
    /// Base candidates N sampled per chunk (each also edited: 2N scored).
    pub candidates: usize,
    /// Edit scale beta. With `edit_scale_in_quantile_units` (the default) an edit of 1 is half
    /// the demonstrations' 1st-to-99th percentile range of its action dimension, the unit of
    /// pi0.5's normalized actions, where the paper's edit scales apply; otherwise it is in the
    /// task's raw action units ([-1, 1]).
    pub edit_scale: f32,
    /// Measure `edit_scale` in the quantile-normalized action units (see `edit_scale`).
    pub edit_scale_in_quantile_units: bool,
    /// K: collected transitions per update call.
    pub update_every: usize,
    /// Critic gradient steps per update call, on disjoint minibatches (UTD).
    pub utd: usize,
    /// Critic minibatch size.
    pub batch_size: usize,
    /// Update calls start after this many episodes.
    pub start_after_episodes: u64,
    /// Chunk-delay mode: at an episode end an actor waits until the learner's finished update
    /// calls account for all but this many of the transitions it had sent by its previous
    /// episode end (0: strictly one episode behind; K lets one update call overlap acting).
    pub sync_slack: u64,
    pub prior_data: PriorData,
    /// Adam learning rate of critic, filter critic, edit policy and temperature.
    pub learning_rate: f64,
    /// Polyak rate of the target critic ensemble.
    pub tau_q: f32,
    pub initial_temperature: f32,
    /// Target entropy = -target_entropy_scale * D (D = C x action_dim): 0.5 gives -D/2.
    pub target_entropy_scale: f32,
    pub ensemble: usize,
    /// Hidden layers of the critics, the filter critic and the edit policy.
    pub hidden: Vec<usize>,
    /// Filter-critic ensemble size.
    pub filter_ensemble: usize,
    /// Noise seeds scored by the filter critic per backup.
    pub backup_seeds: usize,
    /// Base-policy BC uses only successful episodes (the real-robot setting).
    pub base_success_only: bool,
    /// Base-policy optimizer (AdamW, warmup) for the online BC step.
    pub base_optimizer: BcConfig,
    /// Polyak rate tau_pi of the deployed base policy (served to actors) towards the one the BC
    /// step trains (paper: "Base-policy Polyak copy", 1e-3; 1 deploys every BC step as it is).
    /// Backups always decode with the trained (live) base policy, as in the paper.
    pub base_polyak: f32,
    /// Edit-policy and temperature steps per update call, each on its own minibatch (paper: 1).
    pub edit_steps: usize,
    /// Start the edit policy at its target entropy, with edits centred at zero (pre-squash
    /// std ~0.15 for -D/2: edits of about 0.12 beta). The paper leaves the initialization
    /// open; the default one spreads the first edits over the whole [-beta, beta] range, where
    /// the argmax picks them by the untrained critic's errors (`docs/RESULTS.md`, F2).
    pub edit_init_at_target_entropy: bool,
    /// Start every critic's output layer at zero: all candidates score alike until the critics
    /// have learnt something, so the first selections are the base policy's own first sample
    /// (an argmax over untrained critics picks atypical chunks; docs/RESULTS.md, F11-DIAGNOSE).
    /// Not in the paper; off by default.
    pub zero_critic_head: bool,
    /// Also train the critic on the terminal reward windows of terminated episodes (every
    /// window of up to C steps that runs to the terminal step; target = its reward). The
    /// paper does this for Kick and Balance (appendix, "Value function").
    pub terminal_windows: bool,
    /// Also train the critic on the C-step reward window that starts at every control step
    /// (not only at chunk starts): `(s_t, a_{t:t+C}, sum_i gamma^i r_{t+i}, s_{t+C})`, with the
    /// next base sample's input as a replan at `t + C` would see it (`s_{t+C-d}` and the last d
    /// actions). The paper's appendix trains the critic on "reward windows"; these are
    /// critic-only, so K still counts executed chunks and the update calls stay the same.
    pub step_windows: bool,
    /// Evaluate every this many env steps (0: only at the end).
    pub eval_every: u64,
    /// Episodes per intermediate evaluation.
    pub eval_episodes: usize,
    /// Episodes of the final evaluation.
    pub final_eval_episodes: usize,
    /// Seed of the first training episode (evaluation uses `eval.seed`).
    pub train_seed: u64,
    /// Replay capacity in transitions (oldest online transitions dropped first).
    pub replay_capacity: usize,
    /// DSRL's settings (`--method dsrl | dsrl-rtc`; the critic settings above are shared).
    pub dsrl: DsrlConfig,
    /// RLPD's settings (`--method rlpd`; the critic settings above are shared).
    pub rlpd: RlpdConfig,
}

/// RLPD (paper appendix "Baseline Implementations": SAC, tanh-Gaussian single-step policy).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RlpdConfig {
    pub initial_temperature: f32,
    /// Target entropy = -target_entropy_scale * A.
    pub target_entropy_scale: f32,
    pub actor_learning_rate: f64,
}

impl Default for RlpdConfig {
    fn default() -> Self {
        Self {
            initial_temperature: 0.1,
            target_entropy_scale: 0.5,
            actor_learning_rate: 3e-4,
        }
    }
}

/// DSRL (paper appendix "State-Based Baselines" and "Baseline Implementations").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DsrlConfig {
    /// M: the noise vector is `M tanh(u)`.
    pub noise_scale: f32,
    /// Adam learning rate of the noise policy.
    pub actor_learning_rate: f64,
    /// SAC target entropy of the noise policy (on its `[-1, 1]^A` output).
    pub target_entropy: f32,
}

impl Default for DsrlConfig {
    fn default() -> Self {
        Self {
            noise_scale: 1.5,
            actor_learning_rate: 1e-4,
            target_entropy: 0.0,
        }
    }
}

/// The critic-only reward windows an episode yields besides its executed chunks
/// (`rtexpo_rollout::transition::reward_windows`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RewardWindows {
    /// Windows of up to C steps that run to the terminal step of a terminated episode.
    pub terminal: bool,
    /// The full C-step window starting at every step that is not a chunk start.
    pub every_step: bool,
}

impl RewardWindows {
    pub fn any(self) -> bool {
        self.terminal || self.every_step
    }
}

impl RlConfig {
    /// Which critic-only reward windows `method` trains on: the configured ones when its
    /// critic sees the latest observation (a window's critic observation is the one at its
    /// first step), none otherwise.
    pub fn reward_windows_for(&self, method: Method) -> RewardWindows {
        let on = method.acts_on_latest();
        RewardWindows {
            terminal: self.terminal_windows && on,
            every_step: self.step_windows && on,
        }
    }
}

impl Default for RlConfig {
    fn default() -> Self {
        Self {
            env_steps: 18_000,
            gamma: 0.99,
            candidates: 32,
            edit_scale: 0.1,
            edit_scale_in_quantile_units: true,
            update_every: 30,
            utd: 20,
            batch_size: 64,
            start_after_episodes: 10,
            sync_slack: 30,
            prior_data: PriorData::SeededInBuffer,
            learning_rate: 3e-4,
            tau_q: 5e-3,
            initial_temperature: 0.01,
            target_entropy_scale: 0.5,
            ensemble: 10,
            hidden: vec![256, 256, 256],
            filter_ensemble: 2,
            backup_seeds: 32,
            base_success_only: true,
            base_optimizer: BcConfig::default(),
            base_polyak: 1e-3,
            edit_steps: 1,
            edit_init_at_target_entropy: true,
            zero_critic_head: false,
            terminal_windows: false,
            step_windows: false,
            eval_every: 3000,
            eval_episodes: 10,
            final_eval_episodes: 30,
            train_seed: 2_000_000,
            replay_capacity: 1_000_000,
            dsrl: DsrlConfig::default(),
            rlpd: RlpdConfig::default(),
        }
    }
}

/// Everything configurable about one task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskConfig {
    pub task: String,
    #[serde(default)]
    pub chunk: ChunkConfig,
    #[serde(default)]
    pub model: ModelConfig,
    #[serde(default)]
    pub demos: DemosConfig,
    #[serde(default)]
    pub pretrain: PretrainConfig,
    #[serde(default)]
    pub eval: EvalConfig,
    #[serde(default)]
    pub rl: RlConfig,
    #[serde(default)]
    pub expert: ExpertConfig,
}

/// An RL expert trained by PPO on the task (`rtexpo expert`), whose actions a base policy can
/// imitate: it sees the policy observation only, and acts with the mean of its Gaussian. The
/// defaults follow the RTC Kinetix benchmark's PPO experts (its `train_expert.py`) where this
/// machine allows, and say where they do not.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExpertConfig {
    /// Simulation budget (the benchmark: 1000 updates of 256 x 256 steps, 65.5M a level).
    pub env_steps: u64,
    /// Environments stepped side by side (the benchmark: 256).
    pub envs: usize,
    /// Steps per environment between updates (the benchmark: 256).
    pub rollout_steps: usize,
    /// Passes over each rollout (the benchmark: 4).
    pub epochs: usize,
    /// Minibatches per pass (the benchmark: 8).
    pub minibatches: usize,
    pub gamma: f32,
    pub gae_lambda: f32,
    /// PPO's ratio clip.
    pub clip: f32,
    pub value_coef: f32,
    /// Robust Policy Optimization: the mean is moved by U(-alpha, alpha) in the loss.
    pub rpo_alpha: f32,
    /// The Gaussian's standard deviation at the start (before the squash; the benchmark: 1).
    pub initial_std: f32,
    /// Hidden widths of the actor and of the critic (tanh; the benchmark: 256, 256). 128 here:
    /// an update of 4096 steps took 0.55 s against 1.05 s at 256 on this machine (two short
    /// runs one after the other, nothing else running).
    pub hidden: Vec<usize>,
    pub learning_rate: f64,
    /// Gradient norm clip (per parameter tensor: burn's clipping).
    pub grad_clip: f32,
    /// With recorded successful episodes to start from (`rtexpo expert --starts`): the share of
    /// training episodes that start part-way along one, up to `curriculum_step` control steps
    /// (and as many more) before its end at first, that range moved `curriculum_step` further
    /// back whenever at least `curriculum_threshold` of 32 such episodes reached the goal. Not
    /// in the benchmark, whose GPU PPO runs 65.5M steps a level; here it is what makes a few
    /// hundred thousand enough (docs/RESULTS.md, F9-EXPERT: plain PPO found the goal 2 times in
    /// 1.3M steps on car_launch and never in 1.5M on h17_unicycle). The others start as the
    /// task does; they are long, so they take about half of the steps.
    pub curriculum_share: f64,
    pub curriculum_step: usize,
    pub curriculum_threshold: f64,
    /// Deterministic evaluation episodes every `eval_every` updates (0: none).
    pub eval_every: u64,
    pub eval_episodes: usize,
    /// Training stops once two evaluations in a row reach this success rate (above 1: never).
    pub stop_success: f64,
    pub seed: u64,
}

impl Default for ExpertConfig {
    fn default() -> Self {
        Self {
            env_steps: 5_000_000,
            envs: 32,
            rollout_steps: 128,
            epochs: 4,
            minibatches: 4,
            gamma: 0.995,
            gae_lambda: 0.9,
            clip: 0.2,
            value_coef: 0.5,
            rpo_alpha: 0.3,
            initial_std: 1.0,
            hidden: vec![128, 128],
            learning_rate: 3e-4,
            grad_clip: 1.0,
            curriculum_share: 0.8,
            curriculum_step: 16,
            curriculum_threshold: 0.6,
            eval_every: 20,
            eval_episodes: 32,
            stop_success: 0.95,
            seed: 0,
        }
    }
}

impl TaskConfig {
    /// The flow model's config for a task with these sizes.
    pub fn flow(&self, obs_dim: usize, action_dim: usize) -> FlowConfig {
        FlowConfig {
            obs_dim,
            action_dim,
            horizon: self.chunk.horizon,
            channel_dim: self.model.channel_dim,
            channel_hidden_dim: self.model.channel_hidden_dim,
            token_hidden_dim: self.model.token_hidden_dim,
            num_blocks: self.model.num_blocks,
        }
    }

    fn validate(&self) -> Result<()> {
        let c = &self.chunk;
        ensure!(
            c.horizon > 0 && c.exec_horizon > 0 && c.flow_steps > 0,
            "chunk: horizon, exec_horizon and flow_steps must be > 0"
        );
        ensure!(
            c.delay <= c.exec_horizon,
            "chunk: delay ({}) must not exceed exec_horizon ({})",
            c.delay,
            c.exec_horizon
        );
        ensure!(
            c.delay + c.exec_horizon <= c.horizon,
            "chunk: delay + exec_horizon must fit in horizon ({})",
            c.horizon
        );
        ensure!(
            c.max_prefix < c.horizon,
            "chunk: max_prefix must be < horizon"
        );
        ensure!(
            self.pretrain.batch_size > 0,
            "pretrain: batch_size must be > 0"
        );
        let e = &self.expert;
        ensure!(
            e.envs > 0 && e.rollout_steps > 0 && e.epochs > 0 && e.minibatches > 0,
            "expert: envs, rollout_steps, epochs and minibatches must be > 0"
        );
        ensure!(
            e.initial_std > 0.0 && e.initial_std.is_finite(),
            "expert: initial_std must be > 0"
        );
        ensure!(
            (e.envs * e.rollout_steps).is_multiple_of(e.minibatches),
            "expert: envs x rollout_steps ({}) must divide into {} minibatches",
            e.envs * e.rollout_steps,
            e.minibatches
        );
        let rl = &self.rl;
        ensure!(
            rl.candidates > 0 && rl.update_every > 0 && rl.utd > 0 && rl.batch_size > 0,
            "rl: candidates, update_every, utd and batch_size must be > 0"
        );
        ensure!(
            rl.ensemble >= 2 && rl.filter_ensemble >= 1 && rl.backup_seeds >= 1,
            "rl: ensemble must be >= 2 (two members are sampled), filter_ensemble and backup_seeds >= 1"
        );
        ensure!(
            rl.edit_scale > 0.0 && rl.gamma > 0.0 && rl.gamma <= 1.0,
            "rl: edit_scale must be > 0 and gamma in (0, 1]"
        );
        ensure!(
            rl.tau_q > 0.0 && rl.tau_q <= 1.0 && rl.initial_temperature > 0.0,
            "rl: tau_q must be in (0, 1] and initial_temperature > 0"
        );
        ensure!(
            rl.base_polyak > 0.0 && rl.base_polyak <= 1.0 && rl.edit_steps >= 1,
            "rl: base_polyak must be in (0, 1] and edit_steps >= 1"
        );
        Ok(())
    }
}

/// Parses a config from TOML text; `origin` names it in errors.
pub fn parse(text: &str, origin: &str) -> Result<TaskConfig> {
    let config: TaskConfig = toml::from_str(text).map_err(|e| {
        let line = e
            .span()
            .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1);
        let message = e.message().replace('\n', " ");
        match line {
            Some(line) => anyhow!("config {origin}:{line}: {message}"),
            None => anyhow!("config {origin}: {message}"),
        }
    })?;
    config
        .validate()
        .map_err(|e| anyhow!("config {origin}: {e}"))?;
    Ok(config)
}

/// The task's configuration: `path` if given, else the embedded default of `task`.
pub fn load(task: &str, path: Option<&Path>) -> Result<TaskConfig> {
    let family = rtexpo_tasks::family(task)?;
    let config = match path {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .map_err(|e| anyhow!("config {}: cannot read: {e}", path.display()))?;
            parse(&text, &path.display().to_string())?
        }
        None => parse(family.config, &format!("(embedded {}.toml)", family.name))?,
    };
    ensure!(
        config.task == task || config.task == family.name,
        "config is for task '{}', not '{task}'",
        config.task
    );
    Ok(TaskConfig {
        task: task.to_string(),
        ..config
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_default_parses() {
        let c = load("ball_balance", None).unwrap();
        assert_eq!(
            (c.chunk.horizon, c.chunk.exec_horizon, c.chunk.delay),
            (16, 8, 5)
        );
    }

    #[test]
    fn malformed_config_is_one_line_naming_file_line_and_field() {
        let text = "task = \"ball_balance\"\n[chunk]\nhorizon = 16\nexec_horizn = 8\n";
        let err = parse(text, "my.toml").unwrap_err().to_string();
        assert!(err.starts_with("config my.toml:4:"), "{err}");
        assert!(err.contains("exec_horizn"), "{err}");
        assert!(!err.contains('\n'), "{err}");
        let err = parse(
            "task = \"ball_balance\"\n[pretrain]\nsteps = \"many\"\n",
            "x.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("x.toml:3") && !err.contains('\n'), "{err}");
        let err = parse("task = \"ball_balance\"\n[chunk]\ndelay = 9\n", "y.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("delay (9) must not exceed"), "{err}");
    }
}
