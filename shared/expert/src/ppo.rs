//! PPO (clipped ratio, GAE, Robust Policy Optimization's perturbed mean) over [`Envs`].
//!
//! One update: `rollout_steps` steps of every environment with actions sampled from the
//! actor, GAE advantages from the critic, then `epochs` passes over the rollout in
//! `minibatches` minibatches:
//!
//! ```text
//! ratio = exp(log pi(u | s) - log pi_old(u | s))      pi's mean moved by U(-alpha, alpha)
//! L     = -E[min(ratio A, clip(ratio, 1 - eps, 1 + eps) A)] + c_v E[(V(s) - R)^2]
//! ```
//!
//! with `A` normalized per minibatch and `R = A_gae + V_old`.

use std::time::Instant;

use anyhow::{Context, Result, anyhow};
use burn::grad_clipping::GradientClippingConfig;
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use burn::tensor::Distribution;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rtexpo_config::ExpertConfig;
use rtexpo_nets::device;
use rtexpo_nets::state::{StateReader, StateWriter};
use serde::Serialize;

use crate::agent::{Agent, AgentConfig, gaussian_log_prob, gaussian_log_prob_row, varying_inputs};
use crate::envs::{Curriculum, Envs};

/// What the training state's bytes are called.
pub const STATE_KIND: &str = "ppo expert";
/// Seeds of training episodes start here (evaluation episodes use their own).
const TRAIN_SEED_BASE: u64 = 1 << 40;
/// Random-action episodes that find the observation's varying dimensions.
const INPUT_PROBE_EPISODES: usize = 32;

/// The result of one update.
#[derive(Debug, Clone, Default, Serialize)]
pub struct UpdateStats {
    pub update: u64,
    pub env_steps: u64,
    pub seconds: f64,
    /// The part of `seconds` spent acting in the environments (the rest is learning).
    pub rollout_seconds: f64,
    /// Training episodes that ended during this update's rollout, and how many at the goal.
    pub episodes: u64,
    pub successes: u64,
    pub mean_length: f64,
    /// Mean shaped return of those episodes.
    pub mean_return: f64,
    pub policy_loss: f32,
    pub value_loss: f32,
    pub approx_kl: f32,
    pub clip_fraction: f32,
    pub mean_log_std: f32,
    /// Episodes that started on a recorded one (the curriculum's), and how many reached the goal;
    /// `episodes` and `successes` count the others, which start as the task does.
    pub recorded_episodes: u64,
    pub recorded_successes: u64,
    /// How far before a recorded episode's end its starts now are.
    pub curriculum_back: Option<usize>,
}

/// Rollout buffers, row `t * N + i` for step `t` of environment `i`.
#[derive(Default)]
struct Rollout {
    obs: Vec<f32>,
    u: Vec<f32>,
    log_prob: Vec<f32>,
    value: Vec<f32>,
    reward: Vec<f32>,
    done: Vec<bool>,
}

pub struct Ppo {
    pub cfg: ExpertConfig,
    pub agent_cfg: AgentConfig,
    agent: Agent,
    opt: ModuleOptimizer,
    rng: ChaCha8Rng,
    envs: Envs,
    /// The task's policy observation size (before [`AgentConfig::select`]).
    policy_obs_dim: usize,
    pub updates: u64,
    pub env_steps: u64,
    /// Returns of the episodes in progress.
    returns: Vec<f32>,
    train: Device,
    infer: Device,
}

fn t2(v: Vec<f32>, cols: usize, dev: &Device) -> Tensor<2> {
    let rows = v.len() / cols;
    Tensor::from_data(TensorData::new(v, [rows, cols]), dev)
}

fn t1(v: Vec<f32>, dev: &Device) -> Tensor<1> {
    let n = v.len();
    Tensor::from_data(TensorData::new(v, [n]), dev)
}

fn read(t: Tensor<2>) -> Result<Vec<f32>> {
    t.try_into_vec_as::<f32>()
        .map_err(|e| anyhow!("reading a tensor: {e:?}"))
}

fn read1(t: Tensor<1>) -> Result<Vec<f32>> {
    t.try_into_vec_as::<f32>()
        .map_err(|e| anyhow!("reading a tensor: {e:?}"))
}

/// Mean and log std (one row each) of the Gaussian at every row of `obs`, and the values.
pub fn forward(
    agent: &Agent,
    obs: Vec<f32>,
    obs_dim: usize,
    dev: &Device,
) -> Result<(Vec<f32>, Vec<f32>, Vec<f32>)> {
    let x = t2(obs, obs_dim, dev);
    let (mean, log_std) = agent.distribution(x.clone());
    let value = agent.value(x);
    Ok((read(mean)?, read1(log_std)?, read1(value)?))
}

impl Ppo {
    pub fn new(task: &str, cfg: ExpertConfig) -> Result<Self> {
        let probe = rtexpo_tasks::make_task(task)?;
        let spec = probe.spec().clone();
        let inputs = varying_inputs(task, INPUT_PROBE_EPISODES, cfg.seed)?;
        tracing::info!(
            "{task}: the networks read the {} of {} observation values that vary",
            inputs.len(),
            spec.policy_obs_dim
        );
        let agent_cfg = AgentConfig {
            task: task.to_string(),
            obs_dim: inputs.len(),
            inputs,
            action_dim: spec.action_dim,
            hidden: cfg.hidden.clone(),
            action_low: spec.action_low.clone(),
            action_high: spec.action_high.clone(),
            action_mask: spec.action_mask.clone(),
            initial_std: cfg.initial_std,
        };
        let train = device::training();
        train.seed(cfg.seed);
        let envs = Envs::new(task, cfg.envs, TRAIN_SEED_BASE + cfg.seed * (1 << 32))?;
        let opt = AdamConfig::new()
            .with_grad_clipping(Some(GradientClippingConfig::Norm(cfg.grad_clip)))
            .init();
        Ok(Self {
            agent: agent_cfg.init(&train),
            returns: vec![0.0; cfg.envs],
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            cfg,
            agent_cfg,
            opt,
            envs,
            policy_obs_dim: spec.policy_obs_dim,
            updates: 0,
            env_steps: 0,
            train,
            infer: device::inference(),
        })
    }

    /// Starts a share of the training episodes on these recorded successful episodes (critic
    /// observations step by step), moving back from their ends ([`Curriculum`]).
    pub fn set_curriculum(&mut self, episodes: Vec<Vec<Vec<f32>>>) -> Result<()> {
        let c = &self.cfg;
        self.envs.curriculum = Some(Curriculum::new(
            episodes,
            c.curriculum_share,
            c.curriculum_step,
            c.curriculum_threshold,
        )?);
        Ok(())
    }

    /// The actor and critic for acting (no autodiff).
    pub fn agent(&self) -> Agent {
        self.agent.valid()
    }

    /// One rollout and its PPO passes.
    pub fn update(&mut self) -> Result<UpdateStats> {
        let start = Instant::now();
        let (n, o, a) = (
            self.envs.len(),
            self.agent_cfg.obs_dim,
            self.agent_cfg.action_dim,
        );
        let mut stats = UpdateStats::default();
        let mut ro = Rollout::default();
        let acting = self.agent.valid();
        let mut lengths = 0u64;
        let mut returns = 0.0f64;
        for _ in 0..self.cfg.rollout_steps {
            let obs = self
                .agent_cfg
                .select(&self.envs.observations(), self.policy_obs_dim);
            let (mean, log_std, value) = forward(&acting, obs.clone(), o, &self.infer)?;
            ro.obs.extend(obs);
            ro.value.extend(value);
            for i in 0..n {
                let m = &mean[i * a..(i + 1) * a];
                let u: Vec<f32> = (0..a)
                    .map(|j| {
                        let z: f32 = self.rng.sample(StandardNormal);
                        m[j] + log_std[j].exp() * z
                    })
                    .collect();
                ro.log_prob.push(gaussian_log_prob_row(
                    &u,
                    m,
                    &log_std,
                    &self.agent_cfg.action_mask,
                ));
                let out = self.envs.step(i, &self.agent_cfg.squash(&u));
                ro.u.extend(u);
                ro.reward.push(out.reward);
                ro.done.push(out.done);
                self.returns[i] += out.reward;
                if out.done && out.recorded_start {
                    stats.recorded_episodes += 1;
                    stats.recorded_successes += out.success as u64;
                } else if out.done {
                    stats.episodes += 1;
                    stats.successes += out.success as u64;
                    lengths += out.length as u64;
                    returns += f64::from(self.returns[i]);
                }
                if out.done {
                    self.returns[i] = 0.0;
                }
            }
        }
        let last = self
            .agent_cfg
            .select(&self.envs.observations(), self.policy_obs_dim);
        let (_, _, last_value) = forward(&acting, last, o, &self.infer)?;
        stats.rollout_seconds = start.elapsed().as_secs_f64();
        let (adv, ret) = self.advantages(&ro, &last_value);
        self.learn(&ro, &adv, &ret, &mut stats)?;
        if let Some(c) = self.envs.curriculum.as_mut() {
            c.advance();
            stats.curriculum_back = Some(c.back);
        }
        self.updates += 1;
        self.env_steps += (n * self.cfg.rollout_steps) as u64;
        stats.update = self.updates;
        stats.env_steps = self.env_steps;
        stats.mean_length = lengths as f64 / stats.episodes.max(1) as f64;
        stats.mean_return = returns / stats.episodes.max(1) as f64;
        stats.seconds = start.elapsed().as_secs_f64();
        Ok(stats)
    }

    /// GAE advantages and the value targets (advantage + old value).
    fn advantages(&self, ro: &Rollout, last_value: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let n = self.envs.len();
        let (g, l) = (self.cfg.gamma, self.cfg.gae_lambda);
        let rows = ro.reward.len();
        let mut adv = vec![0.0f32; rows];
        let mut next_adv = vec![0.0f32; n];
        let mut next_value = last_value.to_vec();
        for t in (0..self.cfg.rollout_steps).rev() {
            for i in 0..n {
                let k = t * n + i;
                let live = if ro.done[k] { 0.0 } else { 1.0 };
                let delta = ro.reward[k] + g * live * next_value[i] - ro.value[k];
                adv[k] = delta + g * l * live * next_adv[i];
                next_adv[i] = adv[k];
                next_value[i] = ro.value[k];
            }
        }
        let ret = adv.iter().zip(&ro.value).map(|(a, v)| a + v).collect();
        (adv, ret)
    }

    fn learn(
        &mut self,
        ro: &Rollout,
        adv: &[f32],
        ret: &[f32],
        stats: &mut UpdateStats,
    ) -> Result<()> {
        let (o, a) = (self.agent_cfg.obs_dim, self.agent_cfg.action_dim);
        let rows = adv.len();
        let size = rows / self.cfg.minibatches;
        let mask = t1(self.agent_cfg.action_mask.clone(), &self.train);
        let mut order: Vec<usize> = (0..rows).collect();
        let (mut pl, mut vl, mut kl, mut cf, mut k) = (0.0, 0.0, 0.0, 0.0, 0.0f32);
        for _ in 0..self.cfg.epochs {
            order.shuffle(&mut self.rng);
            for mb in order.chunks(size) {
                let pick = |v: &[f32], w: usize| -> Vec<f32> {
                    mb.iter()
                        .flat_map(|&r| &v[r * w..(r + 1) * w])
                        .copied()
                        .collect()
                };
                let mut advs = pick(adv, 1);
                let m = advs.iter().sum::<f32>() / advs.len() as f32;
                let sd =
                    (advs.iter().map(|x| (x - m).powi(2)).sum::<f32>() / advs.len() as f32).sqrt();
                advs.iter_mut().for_each(|x| *x = (*x - m) / (sd + 1e-8));
                let obs = t2(pick(&ro.obs, o), o, &self.train);
                let u = t2(pick(&ro.u, a), a, &self.train);
                let old = t1(pick(&ro.log_prob, 1), &self.train);
                let advs = t1(advs, &self.train);
                let targets = t1(pick(ret, 1), &self.train);
                let (mean, log_std) = self.agent.distribution(obs.clone());
                let alpha = self.cfg.rpo_alpha;
                let mean = if alpha > 0.0 {
                    let shift = Tensor::<2>::random(
                        [mb.len(), a],
                        Distribution::Uniform(-f64::from(alpha), f64::from(alpha)),
                        &self.train,
                    );
                    mean + shift
                } else {
                    mean
                };
                let log_prob = gaussian_log_prob(u, mean, log_std.clone(), mask.clone());
                let log_ratio = log_prob - old;
                let ratio = log_ratio.clone().exp();
                let eps = self.cfg.clip;
                let clipped = ratio.clone().clamp(1.0 - eps, 1.0 + eps) * advs.clone();
                let policy_loss = (ratio.clone() * advs).min_pair(clipped).mean().neg();
                let value_loss = (self.agent.value(obs) - targets).powi_scalar(2).mean();
                let loss = policy_loss.clone() + value_loss.clone().mul_scalar(self.cfg.value_coef);
                // Diagnostics: approximate KL (E[(r - 1) - log r]) and the clipped share.
                let r = read1(ratio.clone().detach())?;
                let lr = read1(log_ratio.detach())?;
                kl += r.iter().zip(&lr).map(|(r, l)| (r - 1.0) - l).sum::<f32>() / r.len() as f32;
                cf += r.iter().filter(|r| (**r - 1.0).abs() > eps).count() as f32 / r.len() as f32;
                pl += policy_loss.clone().into_scalar::<f32>();
                vl += value_loss.clone().into_scalar::<f32>();
                k += 1.0;
                let grads = GradientsParams::from_grads(loss.backward(), &self.agent);
                self.agent = self
                    .opt
                    .step(self.cfg.learning_rate, self.agent.clone(), grads);
            }
        }
        let log_std = read1(self.agent.log_std().detach())?;
        stats.mean_log_std = log_std.iter().sum::<f32>() / a as f32;
        stats.policy_loss = pl / k;
        stats.value_loss = vl / k;
        stats.approx_kl = kl / k;
        stats.clip_fraction = cf / k;
        Ok(())
    }

    /// The training state: the agent's config, its weights, the optimizer, the RNG, the counters.
    pub fn save(&self) -> Result<Vec<u8>> {
        let mut w = StateWriter::new(STATE_KIND);
        w.bytes("agent_config", serde_json::to_vec(&self.agent_cfg)?);
        w.module("agent", &self.agent)?;
        w.optimizer("optimizer", &self.opt)?;
        w.rng("rng", &self.rng);
        let back = self.envs.curriculum.as_ref().map_or(0, |c| c.back as u64);
        w.u64s(
            "counters",
            &[self.updates, self.env_steps, self.envs.next_seed(), back],
        );
        Ok(w.finish())
    }

    /// Restores a state [`Self::save`] made; its environments start new episodes (the
    /// curriculum set before, if any, where the state left it).
    pub fn restore(&mut self, bytes: &[u8]) -> Result<()> {
        let r = StateReader::parse(bytes, STATE_KIND)?;
        let saved: AgentConfig =
            serde_json::from_slice(r.bytes("agent_config")?).context("the saved agent config")?;
        anyhow::ensure!(
            saved == self.agent_cfg,
            "the saved expert ({} {:?}) is not this config's ({} {:?})",
            saved.task,
            saved.hidden,
            self.agent_cfg.task,
            self.agent_cfg.hidden
        );
        self.agent = r.module("agent", self.agent.clone())?;
        self.opt = r.optimizer("optimizer", self.opt.clone())?;
        self.rng = r.rng("rng")?;
        let [updates, env_steps, next_seed, back] = r.u64s::<4>("counters")?;
        self.updates = updates;
        self.env_steps = env_steps;
        let curriculum = self.envs.curriculum.take();
        self.envs = Envs::new(&self.agent_cfg.task, self.cfg.envs, next_seed)?;
        self.envs.curriculum = curriculum.map(|mut c| {
            c.back = (back as usize).max(c.back);
            c
        });
        self.returns = vec![0.0; self.cfg.envs];
        Ok(())
    }
}
