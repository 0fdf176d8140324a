//! The two SAC baselines of the paper (appendix "Baseline Implementations" and "State-Based
//! Baselines"), one update rule over a tanh-Gaussian policy `x = scale tanh(u)` of `A` values
//! and a REDQ critic `Q(s, x)`:
//!
//! - DSRL (Wagenmaker et al. 2025): `x` is a noise vector for the frozen base policy (scale
//!   M = 1.5), tiled over the horizon as its initial noise; `s` is the observation the request
//!   is made from; target entropy 0; no demonstrations.
//! - RLPD (Ball et al. 2023): `x` is the action itself, queried every control step at zero
//!   delay (chunk transitions of one step, gamma per step); target entropy -A/2, initial
//!   temperature 0.1; half of every critic batch from the demonstrations.
//!
//! One update call: UTD critic steps on disjoint minibatches, then one policy step and one
//! temperature step:
//!
//! ```text
//! x'    ~ pi(. | s')
//! y     = r + gamma^len (1 - terminated) min(Q'_i, Q'_k)(s', x')     no entropy term
//! L_Q   = sum_j (Q_j(s, x) - y)^2
//! L_pi  = E[ alpha log pi(x | s) - min(Q_i, Q_k)(s, x) ],  x ~ pi(. | s)
//! L_alpha = -log(alpha) (log pi + H_target)     (log pi of the [-1, 1]^A output)
//! ```
//!
//! The base policy is never updated (the server keeps the checkpoint).

use std::time::Instant;

use anyhow::{Result, anyhow};
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rtexpo_config::RlConfig;
use rtexpo_nets::critic::CriticEnsemble;
use rtexpo_nets::edit::EditPolicy;
use rtexpo_nets::state::{StateReader, StateWriter};
use rtexpo_nets::{BasePolicy, device};
use rtexpo_select::actor_nets::ActorNetsHeader;
use rtexpo_select::{ActorNets, AgentDims, InputNorm, sample_pair};

use crate::replay::Replay;
use crate::td::{td_targets, transition_discount};
use crate::temperature::{Temperature, unit_log_prob};
use crate::update::{Update, UpdateStats, regress_ensemble, steps_at_share};
use rtexpo_nets::polyak::soft_update;

/// What distinguishes the two SAC baselines.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SacSettings {
    /// `x = scale tanh(u)`.
    pub scale: f32,
    pub actor_learning_rate: f64,
    pub target_entropy: f32,
    pub initial_temperature: f32,
    /// `x` is the executed action (RLPD) rather than the transition's noise vector (DSRL).
    pub on_actions: bool,
}

impl SacSettings {
    /// DSRL: SAC on the base policy's initial noise `M tanh(u)` (`rl.dsrl`).
    pub fn dsrl(rl: &RlConfig) -> Self {
        Self {
            scale: rl.dsrl.noise_scale,
            actor_learning_rate: rl.dsrl.actor_learning_rate,
            target_entropy: rl.dsrl.target_entropy,
            initial_temperature: rl.initial_temperature,
            on_actions: false,
        }
    }

    /// RLPD: SAC on the executed actions of `action_dim` values (`rl.rlpd`).
    pub fn rlpd(rl: &RlConfig, action_dim: usize) -> Self {
        Self {
            scale: 1.0,
            actor_learning_rate: rl.rlpd.actor_learning_rate,
            target_entropy: -rl.rlpd.target_entropy_scale * action_dim as f32,
            initial_temperature: rl.rlpd.initial_temperature,
            on_actions: true,
        }
    }
}

/// What one SAC critic step measured (before the step).
#[derive(Debug, Clone, Copy, Default)]
struct SacCriticStats {
    /// `sum_j mean (Q_j(s, x) - y)^2`.
    critic_loss: f32,
    q_mean: f32,
    /// Mean TD target y.
    target_mean: f32,
}

pub struct Sac {
    cfg: RlConfig,
    settings: SacSettings,
    dims: AgentDims,
    norm: InputNorm,
    base: BasePolicy,
    critic: CriticEnsemble,
    target: CriticEnsemble,
    policy: EditPolicy,
    header: ActorNetsHeader,
    temperature: Temperature,
    critic_opt: ModuleOptimizer,
    policy_opt: ModuleOptimizer,
    train: Device,
    infer: Device,
    rng: ChaCha8Rng,
    calls: u64,
    critic_steps: u64,
}

/// Standardized observations, noise actions and targets' ingredients of one minibatch.
struct Batch {
    s: Vec<f32>,
    eps: Vec<f32>,
    r: Vec<f32>,
    disc: Vec<f32>,
    s2: Vec<f32>,
    b: usize,
}

impl Sac {
    pub fn new(
        cfg: RlConfig,
        settings: SacSettings,
        dims: AgentDims,
        norm: InputNorm,
        base: BasePolicy,
        seed: u64,
    ) -> Self {
        let train = device::training();
        train.seed(seed);
        let nets = ActorNets::init_noise_space(
            dims.clone(),
            norm.clone(),
            &cfg.hidden,
            cfg.ensemble,
            settings.scale,
            &train,
        );
        let adam = || AdamConfig::new().init();
        Self {
            temperature: Temperature::new(settings.initial_temperature),
            settings,
            target: nets.critic.valid(),
            critic: nets.critic,
            policy: nets.edit,
            header: nets.header,
            cfg,
            dims,
            norm,
            base,
            critic_opt: adam(),
            policy_opt: adam(),
            train,
            infer: device::inference(),
            rng: ChaCha8Rng::seed_from_u64(seed),
            calls: 0,
            critic_steps: 0,
        }
    }

    fn t2(v: Vec<f32>, cols: usize, dev: &Device) -> Tensor<2> {
        let rows = v.len() / cols;
        Tensor::from_data(TensorData::new(v, [rows, cols]), dev)
    }

    fn batch(&self, replay: &Replay, idx: &[usize]) -> Batch {
        let a = self.dims.action_dim;
        let mut m = Batch {
            s: Vec::new(),
            eps: Vec::new(),
            r: Vec::new(),
            disc: Vec::new(),
            s2: Vec::new(),
            b: idx.len(),
        };
        for &i in idx {
            let t = replay.get(i);
            m.s.extend(self.norm.critic_obs(&t.critic_obs));
            let mut eps = if self.settings.on_actions {
                t.action[..a.min(t.action.len())].to_vec()
            } else {
                t.latent.clone()
            };
            eps.resize(a, 0.0);
            m.eps.extend(eps);
            m.r.push(t.reward);
            m.disc.push(transition_discount(t, a, self.cfg.gamma));
            m.s2.extend(self.norm.critic_obs(&t.next_critic_obs));
        }
        m
    }

    fn noise(&mut self, rows: usize) -> Vec<f32> {
        (0..rows * self.dims.action_dim)
            .map(|_| self.rng.sample(StandardNormal))
            .collect()
    }

    /// One critic step.
    fn critic_step(&mut self, replay: &Replay, idx: &[usize]) -> Result<SacCriticStats> {
        let m = self.batch(replay, idx);
        let (o, a, b) = (self.dims.critic_obs_dim, self.dims.action_dim, m.b);
        let infer = self.infer.clone();
        let s2 = Self::t2(m.s2, o, &infer);
        let z = Self::t2(self.noise(b), a, &infer);
        let next = self
            .policy
            .valid()
            .sample_obs(s2.clone(), z, self.settings.scale)
            .edit;
        let pair = sample_pair(self.cfg.ensemble, &mut self.rng);
        let q_next: Vec<f32> = self
            .target
            .min_pair(Tensor::cat(vec![s2, next], 1), pair)
            .try_into_vec_as::<f32>()
            .map_err(|e| anyhow!("target Q: {e:?}"))?;
        let y = td_targets(&m.r, &m.disc, &q_next);
        let train = self.train.clone();
        let x = Tensor::cat(
            vec![Self::t2(m.s, o, &train), Self::t2(m.eps, a, &train)],
            1,
        );
        let lr = self.cfg.learning_rate;
        let (critic, loss_v, q_mean) =
            regress_ensemble(self.critic.clone(), &mut self.critic_opt, lr, x, &y);
        self.critic = critic;
        self.target = soft_update(self.target.clone(), &self.critic.valid(), self.cfg.tau_q);
        self.critic_steps += 1;
        Ok(SacCriticStats {
            critic_loss: loss_v,
            q_mean,
            target_mean: y.iter().sum::<f32>() / b as f32,
        })
    }

    /// One noise-policy step and one temperature step; returns (loss, unit log pi, mean |eps|).
    fn policy_step(&mut self, replay: &Replay, idx: &[usize]) -> (f32, f32, f32) {
        let m = self.batch(replay, idx);
        let (o, a, b) = (self.dims.critic_obs_dim, self.dims.action_dim, m.b);
        let train = self.train.clone();
        let s = Self::t2(m.s, o, &train);
        let z = Self::t2(self.noise(b), a, &train);
        let scale = self.settings.scale;
        let sample = self.policy.sample_obs(s.clone(), z, scale);
        let pair = sample_pair(self.cfg.ensemble, &mut self.rng);
        let q = self
            .critic
            .min_pair(Tensor::cat(vec![s, sample.edit.clone()], 1), pair);
        let alpha = self.temperature.alpha();
        let log_pi = sample.log_prob.clone().mean().into_scalar::<f32>();
        let size = sample.edit.clone().abs().mean().into_scalar::<f32>();
        let loss = (sample.log_prob.mul_scalar(alpha) - q).mean();
        let loss_v = loss.clone().into_scalar::<f32>();
        let grads = GradientsParams::from_grads(loss.backward(), &self.policy);
        self.policy = self.policy_opt.step(
            self.settings.actor_learning_rate,
            self.policy.clone(),
            grads,
        );
        // The target entropy is on the [-1, 1]^A output, before the scale M.
        let log_pi_unit = unit_log_prob(log_pi, a, scale);
        self.temperature.step(
            log_pi_unit,
            self.settings.target_entropy,
            self.cfg.learning_rate,
        );
        (loss_v, log_pi_unit, size)
    }
}

/// What [`Sac`]'s training state is called in its bytes.
const STATE_KIND: &str = "sac learner";

impl Update for Sac {
    fn update_call(&mut self, replay: &Replay, share: f64) -> Result<UpdateStats> {
        let start = Instant::now();
        let (utd, bs) = (steps_at_share(self.cfg.utd, share), self.cfg.batch_size);
        let batches = replay.critic_batches(self.cfg.prior_data, utd + 1, bs, &mut self.rng);
        let mut mean = SacCriticStats::default();
        for idx in &batches[..utd] {
            let s = self.critic_step(replay, idx)?;
            let w = 1.0 / utd as f32;
            mean.critic_loss += w * s.critic_loss;
            mean.q_mean += w * s.q_mean;
            mean.target_mean += w * s.target_mean;
        }
        let (edit_loss, log_pi, edit_size) = self.policy_step(replay, &batches[utd]);
        self.calls += 1;
        let stats = UpdateStats {
            critic_loss: mean.critic_loss,
            q_mean: mean.q_mean,
            target_mean: mean.target_mean,
            edit_loss,
            log_pi,
            alpha: self.temperature.alpha(),
            edit_size,
            critic_steps: utd,
            seconds: start.elapsed().as_secs_f64(),
            ..Default::default()
        };
        anyhow::ensure!(
            stats.critic_loss.is_finite() && stats.edit_loss.is_finite(),
            "update call {}: a loss became non-finite (critic {}, policy {})",
            self.calls,
            stats.critic_loss,
            stats.edit_loss
        );
        Ok(stats)
    }

    fn actor_nets(&self) -> ActorNets {
        let mut header = self.header.clone();
        header.version = self.calls + 1;
        ActorNets {
            header,
            critic: self.target.clone(),
            edit: self.policy.valid(),
        }
    }

    fn base(&self) -> &BasePolicy {
        &self.base
    }

    fn calls(&self) -> u64 {
        self.calls
    }

    fn critic_steps(&self) -> u64 {
        self.critic_steps
    }
    fn save_state(&self) -> Result<Vec<u8>> {
        let mut w = StateWriter::new(STATE_KIND);
        w.module("critic", &self.critic)?;
        w.module("target", &self.target)?;
        w.module("policy", &self.policy)?;
        w.optimizer("critic_opt", &self.critic_opt)?;
        w.optimizer("policy_opt", &self.policy_opt)?;
        self.temperature.save(&mut w, "temperature");
        w.rng("rng", &self.rng);
        w.u64s("counters", &[self.calls, self.critic_steps]);
        Ok(w.finish())
    }
    fn restore_state(&mut self, bytes: &[u8]) -> Result<()> {
        let r = StateReader::parse(bytes, STATE_KIND)?;
        self.critic = r.module("critic", self.critic.clone())?;
        self.target = r.module("target", self.target.clone())?;
        self.policy = r.module("policy", self.policy.clone())?;
        self.critic_opt = r.optimizer("critic_opt", self.critic_opt.clone())?;
        self.policy_opt = r.optimizer("policy_opt", self.policy_opt.clone())?;
        self.temperature.restore(&r, "temperature")?;
        self.rng = r.rng("rng")?;
        [self.calls, self.critic_steps] = r.u64s("counters")?;
        Ok(())
    }
}
