//! An RL expert per task: PPO on the project's simulators, with the RTC Kinetix benchmark's
//! dense reward ([`envs::shaped_reward`]), whose actions a base policy can imitate.
//!
//! The benchmark's base policies clone PPO experts; a sampling planner's action is partly
//! chance (docs/RESULTS.md, "How much of the planner's action is chance"), which a policy
//! cannot predict from the state. The expert sees exactly what the base policy sees (the policy
//! observation) and, as a demonstrator ([`ExpertDemonstrator`]), acts with its Gaussian's mean:
//! asked twice about one state it answers the same.
//!
//! `rtexpo expert` trains one ([`ppo::Ppo`]), resuming from its own state file;
//! `rtexpo demos --expert FILE` records its demonstrations.

pub mod agent;
pub mod envs;
pub mod eval;
pub mod ppo;

use std::path::Path;

use anyhow::{Context, Result, ensure};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rtexpo_nets::device;
use rtexpo_nets::state::StateReader;
use rtexpo_tasks::{Demonstrator, Observation};

use agent::{Agent, AgentConfig};

/// A trained expert, acting with its mean action (on the inference device), or with samples
/// of its Gaussian ([`Self::sampling`]).
pub struct ExpertDemonstrator {
    pub config: AgentConfig,
    agent: Agent,
    device: burn::prelude::Device,
    /// The task's policy observation size.
    policy_obs_dim: usize,
    /// Draws of the Gaussian's noise when sampling.
    sampler: Option<ChaCha8Rng>,
    /// The standard deviation sampled with instead of the expert's own (pre-squash).
    sample_std: Option<f32>,
}

impl ExpertDemonstrator {
    /// The expert in the training state file `path` (`rtexpo expert`'s `expert.state`).
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path)
            .with_context(|| format!("reading the expert {}", path.display()))?;
        Self::from_state(&bytes).with_context(|| format!("the expert {}", path.display()))
    }

    pub fn from_state(bytes: &[u8]) -> Result<Self> {
        let r = StateReader::parse(bytes, ppo::STATE_KIND)?;
        let config: AgentConfig = serde_json::from_slice(r.bytes("agent_config")?)?;
        let agent = r.module("agent", config.init(&device::inference()))?;
        Self::new(config, agent)
    }

    /// The expert of these networks (on the inference device, as `Ppo::agent` gives them).
    pub fn new(config: AgentConfig, agent: Agent) -> Result<Self> {
        let policy_obs_dim = rtexpo_tasks::make_task(&config.task)?.spec().policy_obs_dim;
        Ok(Self {
            config,
            agent,
            device: device::inference(),
            policy_obs_dim,
            sampler: None,
            sample_std: None,
        })
    }

    /// Acts with a sample of its Gaussian instead of the mean, as the RTC Kinetix benchmark
    /// records its experts' data: the labels then vary around the mean by the expert's own
    /// standard deviation.
    pub fn sampling(mut self, seed: u64) -> Self {
        self.sampler = Some(ChaCha8Rng::seed_from_u64(seed));
        self
    }

    /// Samples with this standard deviation (before the squash) instead of the expert's own,
    /// as the benchmark's `action_sample_std` does.
    pub fn with_sample_std(mut self, std: f32) -> Self {
        self.sample_std = Some(std);
        self
    }

    /// Errors unless the expert was trained on `task`.
    pub fn ensure_task(&self, task: &str) -> Result<()> {
        ensure!(
            self.config.task == task,
            "the expert was trained on {}, not {task}",
            self.config.task
        );
        Ok(())
    }

    /// The actions at observations `obs` (rows of the policy observation).
    pub fn act_batch(&mut self, obs: Vec<f32>) -> Result<Vec<Vec<f32>>> {
        ensure!(
            obs.len().is_multiple_of(self.policy_obs_dim),
            "observation rows of {} values expected",
            self.policy_obs_dim
        );
        let x = self.config.select(&obs, self.policy_obs_dim);
        let (mean, log_std, _) = ppo::forward(&self.agent, x, self.config.obs_dim, &self.device)?;
        Ok(mean
            .chunks(self.config.action_dim)
            .map(|m| match self.sampler.as_mut() {
                None => self.config.squash(m),
                Some(rng) => {
                    let u: Vec<f32> = m
                        .iter()
                        .zip(&log_std)
                        .map(|(m, s)| {
                            let std = self.sample_std.unwrap_or(s.exp());
                            m + std * rng.sample::<f32, _>(StandardNormal)
                        })
                        .collect();
                    self.config.squash(&u)
                }
            })
            .collect())
    }
}

impl Demonstrator for ExpertDemonstrator {
    fn reset(&mut self) {}

    fn act(&mut self, obs: &Observation) -> Vec<f32> {
        self.act_batch(obs.policy.clone())
            .map(|mut rows| rows.remove(0))
            .unwrap_or_else(|e| {
                tracing::warn!("expert forward failed ({e:#}); acting with zeros");
                vec![0.0; self.config.action_dim]
            })
    }
}
