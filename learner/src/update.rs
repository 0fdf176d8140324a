//! One update call of Real-Time EXPO-FT (paper section 4 and appendix "Detailed Training
//! Settings"): UTD critic steps on disjoint minibatches, then one base-policy step, one
//! edit-policy step and one temperature step.
//!
//! Critic step, on a minibatch of chunk transitions `(s_t, a, r, s_{t+C}, s_{t+C-d}, a^prev)`:
//!
//! ```text
//! eps_i ~ N(0, I), i = 1..32                                  noise seeds (H x A)
//! eps*  = argmax_i Q_f(s_{t+C}, s_{t+C-d}, eps_i)             noise filter        (eq. noise)
//! a'    = [pi_base(s_{t+C-d}, a^prev, eps*)]_{d:d+C}          decoded once by the live base,
//!                                                             prefix-conditioned
//! e'    ~ pi_edit(. | s_{t+C}, a')                            one edit
//! Q*    = max_{x in {a', a'+e'}} min(Q'_i, Q'_k)(s_{t+C}, x)  target ensemble, pair sampled
//! y     = r + gamma^len (1 - terminated) Q*                   chunk-level TD target
//!                                                             (len = C actions but in a
//!                                                             last terminal window; crate::td)
//! L_Q   = sum_j (Q_j(s_t, a) - y)^2                           every member on the same y
//! L_f   = sum_f (Q_f(s_{t+C}, s_{t+C-d}, eps*) - sg(Q*))^2    filter regression, no target net
//! phi'  <- (1 - tau_Q) phi' + tau_Q phi                       Polyak
//! ```
//!
//! Then, once per call:
//!
//! ```text
//! L_base  = prefix-conditioned flow BC on successful episodes   (eq. BC; d = 0 on first chunks)
//! L_edit  = E[ alpha log pi_edit(e | s, a) - min(Q_i, Q_k)(s, a + e) ],  a = base window
//! L_alpha = -log(alpha) (log pi_edit + H_target),  H_target = -D/2   (crate::temperature;
//!           log pi_edit of the edit's [-1, 1]^D output, before the scale beta)
//! ```
//!
//! The a' decode and the edit-and-select of the backup go through the same functions as the
//! actor ([`BasePolicy::sample`], [`edit_and_select`]).
//!
//! Variants ([`Variant`]): a method without prefix inpainting (`expo-ft`) decodes the backup
//! and trains BC with d = 0 (the chunk from the stale observation alone; the window it
//! executes still starts at the timeline's d); `--no-noise-filter` decodes all 32 seeds
//! and takes the argmax of the target pair over their 64 windows and edits (no Q_f).

use std::time::Instant;

use anyhow::Result;
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rtexpo_config::{ObsNoise, RlConfig};
use rtexpo_nets::argmax::best_in_groups;
use rtexpo_nets::bc::add_obs_noise;
use rtexpo_nets::critic::{CriticConfig, CriticEnsemble};
use rtexpo_nets::edit::{EditPolicy, std_at_log_prob};
use rtexpo_nets::edit_fused::FusedEdit;
use rtexpo_nets::ensemble::{self, Ensemble};
use rtexpo_nets::flow_train::FlowTrainer;
use rtexpo_nets::state::{StateReader, StateWriter};
use rtexpo_nets::{BasePolicy, ChunkRequest, Forward, device};
use rtexpo_select::actor_nets::ActorNetsHeader;
use rtexpo_select::edit_select::Scorer;
use rtexpo_select::{ActorNets, AgentDims, InputNorm, edit_and_select, sample_pair};

use crate::replay::Replay;
use crate::td::{td_targets, transition_discount};
use crate::temperature::{Temperature, target_entropy, unit_log_prob};
use rtexpo_nets::polyak::soft_update;

/// What one update call measured (logged by the learner).
#[derive(Debug, Clone, Default)]
pub struct UpdateStats {
    pub critic_loss: f32,
    pub q_mean: f32,
    pub target_mean: f32,
    pub filter_loss: f32,
    pub edit_loss: f32,
    pub log_pi: f32,
    pub alpha: f32,
    pub bc_loss: Option<f32>,
    /// Fraction of backups whose argmax was the edited window.
    pub backup_edit_wins: f32,
    /// Mean |edit| of the edit step (edit units, `InputNorm::action_half_range`).
    pub edit_size: f32,
    pub critic_steps: usize,
    pub seconds: f64,
    /// Seconds spent decoding survivors with the base policy.
    pub decode_seconds: f64,
}

/// `share` of `steps` (rounded, at least one): the steps of a call that was cut short.
pub fn steps_at_share(steps: usize, share: f64) -> usize {
    ((steps as f64 * share).round() as usize).clamp(1, steps.max(1))
}

/// Which member of the EXPO-FT family the learner trains (defined with the methods).
pub use rtexpo_config::Variant;

/// What the learner process drives: Real-Time EXPO-FT's [`Learner`] (and its EXPO-FT
/// variants) or the SAC baselines' [`crate::sac::Sac`].
pub trait Update {
    /// One update call on the replay, running `share` of the configured critic and policy
    /// steps (1: all of them; less when the learner keeps pace with wall-clock actors, see
    /// [`steps_at_share`]).
    fn update_call(&mut self, replay: &Replay, share: f64) -> Result<UpdateStats>;
    /// The networks actors run, version = update calls + 1.
    fn actor_nets(&self) -> ActorNets;
    /// The base policy the server should serve.
    fn base(&self) -> &BasePolicy;
    fn calls(&self) -> u64;
    fn critic_steps(&self) -> u64;
    /// The whole training state as bytes: every network and target, every optimizer's
    /// moments, the temperature, the minibatch RNG and the counters.
    fn save_state(&self) -> Result<Vec<u8>>;
    /// Restores what [`Update::save_state`] wrote (into a learner made with the same
    /// settings and sizes). burn's device RNG (the edit policy's sampling noise) is not part of
    /// it: the caller reseeds it.
    fn restore_state(&mut self, bytes: &[u8]) -> Result<()>;
}

/// Learner state: every network, optimizer and the update counters.
pub struct Learner {
    pub cfg: RlConfig,
    pub variant: Variant,
    pub dims: AgentDims,
    pub norm: InputNorm,
    /// The deployed base policy: the Polyak copy (tau_pi) of the trained one, served to actors.
    pub base: BasePolicy,
    /// The live base policy (inference copy of the trained weights): backup decodes. The
    /// paper's appendix: the Polyak copy "is not used by the current Bellman backup, which
    /// samples next actions from the live base policy".
    live: BasePolicy,
    /// The trained base policy's weights and AdamW state (BC with the hand-written backward).
    base_trainer: FlowTrainer,
    obs_noise: Vec<ObsNoise>,
    /// The critic ensemble, the noise filter and the target critics on plain buffers, trained
    /// with the hand-written backward and burn's Adam ([`rtexpo_nets::ensemble`]).
    critic: Ensemble,
    /// The target critics, with the buffers of the backup's selection.
    target: Scorer,
    filter: Ensemble,
    filter_scratch: ensemble::Scratch,
    edit: EditPolicy,
    /// The backup's copy of `edit` on plain buffers (remade after every edit step).
    fused_edit: FusedEdit,
    header: ActorNetsHeader,
    temperature: Temperature,
    critic_opt: ensemble::Trainer,
    filter_opt: ensemble::Trainer,
    edit_opt: ModuleOptimizer,
    train: Device,
    infer: Device,
    rng: ChaCha8Rng,
    /// Update calls done.
    pub calls: u64,
    pub critic_steps: u64,
}

/// The backup of one critic step (paper section 4, the noise filter and the edit-and-select
/// of the next chunk).
#[derive(Debug, Clone)]
struct Backup {
    /// The noise seeds decoded, `[B, per, H x A]`: the filter's best of `backup_seeds` per
    /// transition, or all of them without the filter.
    survivors: Vec<f32>,
    /// `Q*` per transition: `max_{x in {a', a'+e'}} min(Q'_i, Q'_k)(s_{t+C}, x)`.
    q_star: Vec<f32>,
    /// Fraction of transitions whose argmax was an edited window.
    edit_wins: f64,
    /// Seconds spent decoding the survivors.
    decode_seconds: f64,
}

/// What one critic step computed and measured.
#[derive(Debug, Clone)]
struct CriticStepStats {
    /// Critic loss `sum_j mean (Q_j(s, a) - y)^2`, before the step.
    critic_loss: f32,
    /// Mean Q of the ensemble over the minibatch, before the step.
    q_mean: f32,
    /// Filter loss `sum_f mean (Q_f(s_{t+C}, s_{t+C-d}, eps*) - Q*)^2` (0 without the filter).
    filter_loss: f32,
    /// The TD targets y.
    targets: Vec<f32>,
    backup: Backup,
}

/// Sums of [`CriticStepStats`] over the critic steps of one update call.
#[derive(Debug, Default)]
struct CriticStepMeans {
    critic_loss: f64,
    q_mean: f64,
    target_mean: f64,
    filter_loss: f64,
    edit_wins: f64,
    decode_seconds: f64,
}

impl CriticStepMeans {
    fn add(&mut self, s: &CriticStepStats) {
        self.critic_loss += s.critic_loss as f64;
        self.q_mean += s.q_mean as f64;
        self.target_mean += mean(&s.targets) as f64;
        self.filter_loss += s.filter_loss as f64;
        self.edit_wins += s.backup.edit_wins;
        self.decode_seconds += s.backup.decode_seconds;
    }
}

/// Standardized tensors of one minibatch.
struct Minibatch {
    s: Vec<f32>,
    a: Vec<f32>,
    a_base: Vec<f32>,
    r: Vec<f32>,
    /// gamma^len (1 - terminated)
    disc: Vec<f32>,
    s2: Vec<f32>,
    p2: Vec<f32>,
    b: usize,
}

impl Learner {
    pub fn new(
        cfg: RlConfig,
        dims: AgentDims,
        norm: InputNorm,
        base: BasePolicy,
        action_mask: &[f32],
        obs_noise: Vec<ObsNoise>,
        seed: u64,
    ) -> Result<Self> {
        let train = device::training();
        let infer = device::inference();
        train.seed(seed);
        let nets = ActorNets::init(
            dims.clone(),
            norm.clone(),
            action_mask,
            &cfg.hidden,
            cfg.ensemble,
            cfg.edit_scale,
            &train,
        );
        let nets = if cfg.edit_init_at_target_entropy {
            nets.with_initial_edit_std(std_at_log_prob(cfg.target_entropy_scale), &train)
        } else {
            nets
        };
        let nets = if cfg.zero_critic_head {
            nets.with_zero_critic_heads(&train)
        } else {
            nets
        };
        let critic = Ensemble::from_burn(&nets.critic);
        let target = Scorer::new(critic.clone());
        let mut fcfg = CriticConfig::new(dims.filter_input_dim());
        fcfg.hidden = cfg.hidden.clone();
        fcfg.ensemble = cfg.filter_ensemble;
        let filter = Ensemble::from_burn(&fcfg.init(&train));
        // Members split over the cores (the learner runs at SCHED_IDLE: only idle time).
        let threads = device::compute_threads();
        let critic_opt = ensemble::Trainer::new(&critic).with_threads(threads);
        let filter_opt = ensemble::Trainer::new(&filter).with_threads(threads);
        let adam = || AdamConfig::new().init();
        Ok(Self {
            temperature: Temperature::new(cfg.initial_temperature),
            base_trainer: FlowTrainer::new(base.model(), cfg.base_optimizer.clone()),
            cfg,
            variant: Variant::default(),
            dims,
            norm,
            live: base.clone(),
            base,
            obs_noise,
            critic,
            target,
            filter,
            fused_edit: FusedEdit::from_burn(&nets.edit.valid()),
            edit: nets.edit,
            header: nets.header,
            critic_opt,
            filter_opt,
            filter_scratch: ensemble::Scratch::default(),
            edit_opt: adam(),
            train,
            infer,
            rng: ChaCha8Rng::seed_from_u64(seed),
            calls: 0,
            critic_steps: 0,
        })
    }

    /// Trains `variant` instead of Real-Time EXPO-FT with the noise filter.
    pub fn with_variant(mut self, variant: Variant) -> Self {
        self.variant = variant;
        self
    }

    pub fn alpha(&self) -> f32 {
        self.temperature.alpha()
    }

    /// The networks actors run: target critics + edit policy, version = `calls + 1`.
    pub fn actor_nets(&self) -> ActorNets {
        let mut header = self.header.clone();
        header.version = self.calls + 1;
        ActorNets {
            header,
            critic: self.target.critic.to_burn(&self.infer),
            edit: self.edit.valid(),
        }
    }

    fn t2(&self, v: Vec<f32>, cols: usize, dev: &Device) -> Tensor<2> {
        let rows = v.len() / cols;
        Tensor::from_data(TensorData::new(v, [rows, cols]), dev)
    }

    /// Standardized window of `C x A` (a shorter terminal window is padded with the mean action).
    fn window(&self, raw: &[f32]) -> Vec<f32> {
        let mut w = self.norm.actions(raw);
        w.resize(self.dims.window_dim(), 0.0);
        w
    }

    fn minibatch(&self, replay: &Replay, idx: &[usize]) -> Minibatch {
        let mut m = Minibatch {
            s: Vec::new(),
            a: Vec::new(),
            a_base: Vec::new(),
            r: Vec::new(),
            disc: Vec::new(),
            s2: Vec::new(),
            p2: Vec::new(),
            b: idx.len(),
        };
        for &i in idx {
            let t = replay.get(i);
            m.s.extend(self.norm.critic_obs(&t.critic_obs));
            m.a.extend(self.window(&t.action));
            m.a_base.extend(self.window(&t.base_action));
            m.r.push(t.reward);
            m.disc
                .push(transition_discount(t, self.dims.action_dim, self.cfg.gamma));
            m.s2.extend(self.norm.critic_obs(&t.next_critic_obs));
            let mut p = t.next_policy_obs.clone();
            self.base.norm.obs(&mut p);
            m.p2.extend(p);
        }
        m
    }

    /// The backup of the minibatch `m` (transitions `idx`): the noise seeds that survive the
    /// filter, decoded once by the live base policy, one edit each, and `Q*`, the target pair's
    /// max over `{a', a' + e'}`.
    fn backup(&mut self, replay: &Replay, idx: &[usize], m: &Minibatch) -> Result<Backup> {
        let (b, seeds) = (m.b, self.cfg.backup_seeds);
        let noise_len = self.dims.horizon * self.dims.action_dim;
        let eps: Vec<f32> = (0..b * seeds * noise_len)
            .map(|_| self.rng.sample(StandardNormal))
            .collect();
        // Noise filter: the best of `seeds` raw seeds by Q_f on the delayed next observation
        // (without the filter every seed survives).
        let survivors = if self.variant.noise_filter {
            self.filtered_seeds(m, &eps)
        } else {
            eps
        };
        let per = survivors.len() / (b * noise_len);

        // Decode each survivor once with the live base policy (not the deployed Polyak copy)
        // and the next prefix (none for a method without prefix inpainting).
        let decode_start = Instant::now();
        let use_prefix = self.variant.method.prefix();
        let requests: Vec<ChunkRequest> = idx
            .iter()
            .enumerate()
            .map(|(g, &i)| {
                let t = replay.get(i);
                ChunkRequest {
                    obs: &t.next_policy_obs,
                    prefix: if use_prefix { &t.next_prefix } else { &[] },
                    n: per,
                    noise: Some(&survivors[g * per * noise_len..(g + 1) * per * noise_len]),
                }
            })
            .collect();
        let chunks = self.live.sample_batch(
            Forward::Fused,
            &requests,
            &mut self.rng,
            device::compute_threads(),
        )?;
        let decode_seconds = decode_start.elapsed().as_secs_f64();
        let (a, h) = (self.dims.action_dim, self.dims.horizon);
        let window = self.dims.window_dim();
        let mut next_windows = Vec::with_capacity(b * per * window);
        for (g, &i) in idx.iter().enumerate() {
            let delay = replay.get(i).next_prefix.len() / a;
            let c = chunks.actions(g);
            for k in 0..per {
                let at = k * h * a + delay * a;
                next_windows.extend(self.window(&c[at..at + self.dims.exec_horizon * a]));
            }
        }

        // One edit, argmax of the target pair over {a', a' + e'}.
        let pair = sample_pair(self.cfg.ensemble, &mut self.rng);
        let sel = edit_and_select(
            &mut self.target,
            pair,
            &mut self.fused_edit,
            self.cfg.edit_scale,
            &self.header.edit_gain,
            &m.s2,
            &next_windows,
            per,
            &mut self.rng,
        )?;
        let edit_wins = sel.best.iter().filter(|&&i| i >= per).count() as f64 / b as f64;
        Ok(Backup {
            survivors,
            q_star: sel.q,
            edit_wins,
            decode_seconds,
        })
    }

    /// The best of every transition's `backup_seeds` noise seeds in `eps` by the filter
    /// critic's score on its next and delayed next observation.
    fn filtered_seeds(&mut self, m: &Minibatch, eps: &[f32]) -> Vec<f32> {
        let (b, seeds) = (m.b, self.cfg.backup_seeds);
        let (o, p) = (self.dims.critic_obs_dim, self.dims.policy_obs_dim);
        let noise_len = self.dims.horizon * self.dims.action_dim;
        let rep = |x: &[f32], cols: usize| -> Vec<f32> {
            x.chunks_exact(cols)
                .flat_map(|row| std::iter::repeat_n(row, seeds).flatten().copied())
                .collect()
        };
        let fin = concat_rows(&[(&rep(&m.s2, o), o), (&rep(&m.p2, p), p), (eps, noise_len)]);
        let mut fscore = vec![0.0; b * seeds];
        filter_score(&self.filter, &fin, &mut fscore, &mut self.filter_scratch);
        let best = best_in_groups(&fscore, seeds);
        best.iter()
            .enumerate()
            .flat_map(|(g, &i)| {
                let at = (g * seeds + i) * noise_len;
                eps[at..at + noise_len].iter().copied()
            })
            .collect()
    }

    /// The filter critic's input of every surviving seed: `(s_{t+C}, s_{t+C-d}, eps*)`.
    fn filter_input(&self, m: &Minibatch, survivors: &[f32]) -> Vec<f32> {
        let (o, p) = (self.dims.critic_obs_dim, self.dims.policy_obs_dim);
        let noise_len = self.dims.horizon * self.dims.action_dim;
        concat_rows(&[(&m.s2, o), (&m.p2, p), (survivors, noise_len)])
    }

    /// One critic + filter step on the transitions `idx`.
    fn critic_step(&mut self, replay: &Replay, idx: &[usize]) -> Result<CriticStepStats> {
        let m = self.minibatch(replay, idx);
        let backup = self.backup(replay, idx, &m)?;
        let y = td_targets(&m.r, &m.disc, &backup.q_star);

        // Critic regression: every member onto y.
        let (o, window) = (self.dims.critic_obs_dim, self.dims.window_dim());
        let x = concat_rows(&[(&m.s, o), (&m.a, window)]);
        let lr = self.cfg.learning_rate;
        let (critic_loss, q_mean) = self.critic_opt.step(&mut self.critic, &x, &y, lr);

        // Filter regression onto Q* of the surviving seed (stop-gradient: plain data; no
        // target filter).
        let filter_loss = if self.variant.noise_filter {
            let fx = self.filter_input(&m, &backup.survivors);
            self.filter_opt
                .step(&mut self.filter, &fx, &backup.q_star, lr)
                .0
        } else {
            0.0
        };

        self.target.critic.polyak(&self.critic, self.cfg.tau_q);
        self.critic_steps += 1;
        Ok(CriticStepStats {
            critic_loss,
            q_mean,
            filter_loss,
            targets: y,
            backup,
        })
    }

    /// Edit-policy and temperature steps on the transitions `idx`; `critic` is the online
    /// ensemble on the training device (the edit's gradient flows through it).
    fn edit_step(
        &mut self,
        replay: &Replay,
        idx: &[usize],
        critic: &CriticEnsemble,
    ) -> Result<(f32, f32, f32)> {
        let m = self.minibatch(replay, idx);
        let (o, window) = (self.dims.critic_obs_dim, self.dims.window_dim());
        let train = self.train.clone();
        let s = self.t2(m.s, o, &train);
        let a = self.t2(m.a_base, window, &train);
        let noise: Vec<f32> = (0..m.b * window)
            .map(|_| self.rng.sample(StandardNormal))
            .collect();
        let sample = self.edit.sample(
            s.clone(),
            a.clone(),
            self.t2(noise, window, &train),
            self.cfg.edit_scale,
        );
        let pair = sample_pair(self.cfg.ensemble, &mut self.rng);
        let gain = Tensor::<2>::from_data(
            TensorData::new(self.header.edit_gain.clone(), [1, window]),
            &train,
        );
        let q = critic.min_pair(
            Tensor::cat(vec![s, a + sample.edit.clone() * gain], 1),
            pair,
        );
        let alpha = self.alpha();
        let log_pi = sample.log_prob.clone().mean().into_scalar::<f32>();
        let edit_size = sample.edit.clone().abs().mean().into_scalar::<f32>();
        let loss = (sample.log_prob.mul_scalar(alpha) - q).mean();
        let loss_v = loss.clone().into_scalar::<f32>();
        let grads = GradientsParams::from_grads(loss.backward(), &self.edit);
        self.edit = self
            .edit_opt
            .step(self.cfg.learning_rate, self.edit.clone(), grads);
        self.fused_edit = FusedEdit::from_burn(&self.edit.valid());
        // Temperature: d/d(log alpha) of -log(alpha) (log pi + H_target), with the entropy of
        // the edit policy's [-1, 1]^D output (before the edit scale, as in the paper's
        // appendix): the scaled edit's log-density is larger by D ln(1/beta), which would put
        // -D/2 out of reach for beta < e^-1/2 and grow alpha without bound.
        let target_entropy = target_entropy(self.cfg.target_entropy_scale, window);
        let log_pi_unit = unit_log_prob(log_pi, window, self.cfg.edit_scale);
        self.temperature
            .step(log_pi_unit, target_entropy, self.cfg.learning_rate);
        Ok((loss_v, log_pi_unit, edit_size))
    }

    /// One prefix-conditioned BC step of the base policy on successful episodes.
    fn base_step(&mut self, replay: &Replay) -> Option<f32> {
        let (h, a) = (self.dims.horizon, self.dims.action_dim);
        let use_prefix = self.variant.method.prefix();
        let mut batch = replay.bc_batch(
            self.cfg.batch_size,
            h,
            a,
            &self.base.norm,
            use_prefix,
            &mut self.rng,
        )?;
        let o = self.dims.policy_obs_dim;
        for row in batch.obs.chunks_mut(o) {
            add_obs_noise(row, &self.obs_noise, &mut self.rng);
        }
        let loss = self.base_trainer.step(&batch, h, a, &mut self.rng);
        // Written into the live model, whose parameter ids the deployed copy shares (the
        // Polyak average pairs parameters by id).
        let live = self.base_trainer.write_to(self.live.model().clone());
        self.base.set_model(soft_update(
            self.base.model().clone(),
            &live,
            self.cfg.base_polyak,
        ));
        self.live.set_model(live);
        Some(loss)
    }

    /// One update call: UTD critic steps on disjoint minibatches, then one base step and
    /// `edit_steps` (paper: 1) edit and temperature steps; `share` of both step counts.
    pub fn update_call(&mut self, replay: &Replay, share: f64) -> Result<UpdateStats> {
        let start = Instant::now();
        let utd = steps_at_share(self.cfg.utd, share);
        let edits = steps_at_share(self.cfg.edit_steps, share);
        let bs = self.cfg.batch_size;
        let batches = replay.critic_batches(self.cfg.prior_data, utd + edits, bs, &mut self.rng);
        let mut acc = CriticStepMeans::default();
        for idx in &batches[..utd] {
            acc.add(&self.critic_step(replay, idx)?);
        }
        let n = utd as f64;
        let bc_loss = self.base_step(replay);
        let mut edit_acc = [0f32; 3];
        // The online critics in burn for the edit steps' gradient (fixed meanwhile).
        let critic = self.critic.to_burn(&self.train);
        for idx in &batches[utd..] {
            let v = self.edit_step(replay, idx, &critic)?;
            for (a, x) in edit_acc.iter_mut().zip([v.0, v.1, v.2]) {
                *a += x / edits as f32;
            }
        }
        let [edit_loss, log_pi, edit_size] = edit_acc;
        self.calls += 1;
        let stats = UpdateStats {
            critic_loss: (acc.critic_loss / n) as f32,
            q_mean: (acc.q_mean / n) as f32,
            target_mean: (acc.target_mean / n) as f32,
            filter_loss: (acc.filter_loss / n) as f32,
            backup_edit_wins: (acc.edit_wins / n) as f32,
            decode_seconds: acc.decode_seconds,
            edit_loss,
            log_pi,
            alpha: self.alpha(),
            bc_loss,
            edit_size,
            critic_steps: utd,
            seconds: start.elapsed().as_secs_f64(),
        };
        anyhow::ensure!(
            stats.critic_loss.is_finite() && stats.edit_loss.is_finite(),
            "update call {}: a loss became non-finite (critic {}, edit {})",
            self.calls,
            stats.critic_loss,
            stats.edit_loss
        );
        Ok(stats)
    }
}

impl Update for Learner {
    fn update_call(&mut self, replay: &Replay, share: f64) -> Result<UpdateStats> {
        Learner::update_call(self, replay, share)
    }
    fn actor_nets(&self) -> ActorNets {
        Learner::actor_nets(self)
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
        w.module("base", self.base.model())?;
        self.base_trainer.save(&mut w, "base_trainer");
        self.critic.save(&mut w, "critic");
        self.target.critic.save(&mut w, "target");
        self.filter.save(&mut w, "filter");
        self.critic_opt.save(&mut w, "critic_opt");
        self.filter_opt.save(&mut w, "filter_opt");
        w.module("edit", &self.edit)?;
        w.optimizer("edit_opt", &self.edit_opt)?;
        self.temperature.save(&mut w, "temperature");
        w.rng("rng", &self.rng);
        w.u64s("counters", &[self.calls, self.critic_steps]);
        Ok(w.finish())
    }
    fn restore_state(&mut self, bytes: &[u8]) -> Result<()> {
        let r = StateReader::parse(bytes, STATE_KIND)?;
        self.base
            .set_model(r.module("base", self.base.model().clone())?);
        self.base_trainer.restore(&r, "base_trainer")?;
        // The live copy shares the deployed copy's parameter ids (Polyak pairs by id).
        self.live = self.base.clone();
        let live = self.base_trainer.write_to(self.live.model().clone());
        self.live.set_model(live);
        self.critic.restore(&r, "critic")?;
        self.target.critic.restore(&r, "target")?;
        self.filter.restore(&r, "filter")?;
        self.critic_opt.restore(&r, "critic_opt")?;
        self.filter_opt.restore(&r, "filter_opt")?;
        self.edit = r.module("edit", self.edit.clone())?;
        self.fused_edit = FusedEdit::from_burn(&self.edit.valid());
        self.edit_opt = r.optimizer("edit_opt", self.edit_opt.clone())?;
        self.temperature.restore(&r, "temperature")?;
        self.rng = r.rng("rng")?;
        [self.calls, self.critic_steps] = r.u64s("counters")?;
        Ok(())
    }
}

/// What [`Learner`]'s training state is called in its bytes.
const STATE_KIND: &str = "rt-expo-ft learner";

/// One Adam step of every ensemble member onto the same targets `y` (`L = sum_j mean (Q_j(x) -
/// y)^2`); returns the stepped ensemble, the loss and the mean Q before the step.
pub(crate) fn regress_ensemble(
    critic: CriticEnsemble,
    opt: &mut ModuleOptimizer,
    lr: f64,
    x: Tensor<2>,
    y: &[f32],
) -> (CriticEnsemble, f32, f32) {
    let q_all = critic.forward_all(x);
    let [e, b] = q_all.dims();
    let q_mean = q_all.clone().mean().into_scalar::<f32>();
    let yt =
        Tensor::<1>::from_data(TensorData::new(y.to_vec(), [b]), &q_all.device()).reshape([1, b]);
    let diff = q_all - yt;
    let loss = (diff.clone() * diff).mean() * e as f32;
    let loss_v = loss.clone().into_scalar::<f32>();
    let grads = GradientsParams::from_grads(loss.backward(), &critic);
    (opt.step(lr, critic, grads), loss_v, q_mean)
}

/// Filter score of every row of `x`: the minimum over the first two filter members (one
/// member: its value).
fn filter_score(filter: &Ensemble, x: &[f32], out: &mut [f32], scratch: &mut ensemble::Scratch) {
    let rows = out.len();
    if filter.members() >= 2 {
        filter.min_pair(x, rows, (0, 1), out, scratch);
    } else {
        filter.forward(&[0], x, rows, out, scratch);
    }
}

/// The mean of `v` (0 if empty).
fn mean(v: &[f32]) -> f32 {
    if v.is_empty() {
        0.0
    } else {
        v.iter().sum::<f32>() / v.len() as f32
    }
}

/// Row-wise concatenation of `[rows, cols_i]` row-major blocks into `[rows, sum cols_i]`.
fn concat_rows(blocks: &[(&[f32], usize)]) -> Vec<f32> {
    let rows = blocks.first().map_or(0, |(v, c)| v.len() / c);
    let width: usize = blocks.iter().map(|(_, c)| c).sum();
    let mut out = Vec::with_capacity(rows * width);
    for r in 0..rows {
        for &(v, c) in blocks {
            out.extend_from_slice(&v[r * c..(r + 1) * c]);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rtexpo_nets::{FlowConfig, Normalizer, Stats};
    use rtexpo_rollout::ChunkTransition;

    const GAMMA: f32 = 0.5;

    /// Observations of 2 values, actions of 1, H = 4, C = 2, d = 1.
    fn dims() -> AgentDims {
        AgentDims {
            critic_obs_dim: 2,
            policy_obs_dim: 2,
            action_dim: 1,
            horizon: 4,
            exec_horizon: 2,
            delay: 1,
        }
    }

    fn config() -> RlConfig {
        RlConfig {
            gamma: GAMMA,
            ensemble: 2,
            hidden: vec![16, 16],
            backup_seeds: 4,
            batch_size: 4,
            utd: 1,
            ..Default::default()
        }
    }

    /// A learner with a tiny freshly initialized base policy and identity normalizations.
    fn learner(cfg: RlConfig, variant: Variant) -> Learner {
        seeded_learner(cfg, variant, 7)
    }

    fn seeded_learner(cfg: RlConfig, variant: Variant, seed: u64) -> Learner {
        let d = dims();
        let mut flow = FlowConfig::new(d.policy_obs_dim, d.action_dim, d.horizon);
        (flow.channel_dim, flow.channel_hidden_dim) = (8, 8);
        (flow.token_hidden_dim, flow.num_blocks) = (4, 1);
        let norm = Normalizer {
            obs: Stats::identity(d.policy_obs_dim),
            action: Stats::identity(d.action_dim),
        };
        let base = BasePolicy::new(flow.clone(), norm, flow.init(&device::inference()), 2);
        let input = InputNorm {
            critic_obs: Stats::identity(d.critic_obs_dim),
            action: Stats::identity(d.action_dim),
            action_half_range: None,
        };
        Learner::new(cfg, d, input, base, &[1.0], vec![], seed)
            .expect("a tiny learner")
            .with_variant(variant)
    }

    /// Transition `k` of the hand-made replay: a window of `len` actions, reward `1 + k`.
    fn transition(k: usize, len: usize, terminated: bool) -> ChunkTransition {
        let x = k as f32;
        ChunkTransition {
            policy_obs: vec![0.1 * x, -0.2],
            critic_obs: vec![0.3 * x, 0.5],
            action: vec![0.2 * x - 0.3; len],
            base_action: vec![0.1 * x; len],
            reward: 1.0 + x,
            next_critic_obs: vec![0.3 * x + 0.1, -0.5],
            next_policy_obs: vec![0.1 * x + 0.1, 0.2],
            next_prefix: if terminated { vec![] } else { vec![0.4] },
            terminated,
            success: terminated,
            episode: k as u64,
            ..Default::default()
        }
    }

    /// Two full windows that bootstrap, a full terminal window and a shorter terminal one
    /// (one action), one episode each.
    fn replay() -> Replay {
        let mut r = Replay::new(2, false);
        for (k, (len, terminated)) in [(2, false), (2, false), (2, true), (1, true)]
            .into_iter()
            .enumerate()
        {
            r.add_demo_episode(vec![transition(k, len, terminated)], 1);
        }
        r
    }

    const ALL: [usize; 4] = [0, 1, 2, 3];

    fn close(a: f32, b: f32, tol: f32) -> bool {
        (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
    }

    #[test]
    fn critic_targets_are_the_reward_plus_gamma_to_the_window_length_of_q_star() {
        let r = replay();
        let mut l = learner(config(), Variant::default());
        let s = l.critic_step(&r, &ALL).unwrap();
        assert_eq!((s.targets.len(), s.backup.q_star.len()), (4, 4));
        for (i, (&y, &q)) in s.targets.iter().zip(&s.backup.q_star).enumerate() {
            let t = r.get(i);
            assert!(q.abs() > 1e-4, "an untrained critic's Q* is not 0: {q}");
            let expected = if t.terminated {
                t.reward
            } else {
                t.reward + GAMMA.powi(2) * q
            };
            assert!(
                close(y, expected, 1e-6),
                "transition {i}: y = {y}, expected {expected}"
            );
        }
    }

    /// `sum_f mean_b (Q_f(x_b) - target_b)^2` of the filter `f` on `x`.
    fn regression_loss(f: &Ensemble, x: &[f32], target: &[f32]) -> f32 {
        let rows = target.len();
        let members: Vec<usize> = (0..f.members()).collect();
        let mut q = vec![0.0; members.len() * rows];
        f.forward(&members, x, rows, &mut q, &mut ensemble::Scratch::default());
        q.chunks_exact(rows)
            .map(|qf| {
                qf.iter()
                    .zip(target)
                    .map(|(a, b)| (a - b).powi(2))
                    .sum::<f32>()
                    / rows as f32
            })
            .sum()
    }

    #[test]
    fn the_filter_is_regressed_onto_q_star_of_its_surviving_seed() {
        let r = replay();
        let mut l = learner(config(), Variant::default());
        let before = l.filter.clone();
        let s = l.critic_step(&r, &ALL).unwrap();
        let noise_len = l.dims.horizon * l.dims.action_dim;
        assert_eq!(
            s.backup.survivors.len(),
            4 * noise_len,
            "one seed per transition"
        );
        // The loss the step reported is the filter's own (no target filter) before the step,
        // against Q* (not y, which differs by the rewards).
        let m = l.minibatch(&r, &ALL);
        let x = l.filter_input(&m, &s.backup.survivors);
        let onto_q_star = regression_loss(&before, &x, &s.backup.q_star);
        let onto_y = regression_loss(&before, &x, &s.targets);
        assert!(
            close(s.filter_loss, onto_q_star, 1e-4),
            "filter loss {} vs {onto_q_star} onto Q* ({onto_y} onto y)",
            s.filter_loss
        );
        assert!(!close(onto_q_star, onto_y, 1e-2));
        assert_ne!(l.filter.params(), before.params(), "the filter was stepped");
    }

    #[test]
    fn without_the_filter_every_seed_is_decoded_and_the_filter_is_untouched() {
        let r = replay();
        let variant = Variant {
            noise_filter: false,
            ..Variant::default()
        };
        let mut l = learner(config(), variant);
        let before = l.filter.clone();
        let s = l.critic_step(&r, &ALL).unwrap();
        let noise_len = l.dims.horizon * l.dims.action_dim;
        assert_eq!(s.backup.survivors.len(), 4 * l.cfg.backup_seeds * noise_len);
        assert_eq!(s.filter_loss, 0.0);
        let stats = l.update_call(&r, 1.0).unwrap();
        assert_eq!((stats.filter_loss, stats.critic_steps), (0.0, 1));
        assert_eq!(
            l.filter.params(),
            before.params(),
            "filter weights unchanged"
        );
    }

    /// Trains the online critic towards `Q(s, a) = slope * sum(a)` on random inputs.
    fn critic_preferring(l: &mut Learner, slope: f32) {
        let (o, w) = (l.dims.critic_obs_dim, l.dims.window_dim());
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut opt = ensemble::Trainer::new(&l.critic);
        for _ in 0..300 {
            let x: Vec<f32> = (0..64 * (o + w))
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let y: Vec<f32> = x
                .chunks_exact(o + w)
                .map(|row| slope * row[o..].iter().sum::<f32>())
                .collect();
            opt.step(&mut l.critic, &x, &y, 1e-2);
        }
    }

    /// Mean over the minibatch of the edit policy's deterministic unit edit `tanh(mu)`.
    fn mean_edit(l: &Learner, r: &Replay) -> f32 {
        let m = l.minibatch(r, &ALL);
        let (o, w) = (l.dims.critic_obs_dim, l.dims.window_dim());
        let s = l.t2(m.s, o, &l.train);
        let a = l.t2(m.a_base, w, &l.train);
        let (mu, _) = l.edit.distribution(s, a);
        mu.tanh().mean().into_scalar::<f32>()
    }

    #[test]
    fn a_restored_learner_goes_on_exactly_as_the_one_it_saved() {
        let r = replay();
        let cfg = config();
        let mut a = seeded_learner(cfg.clone(), Variant::default(), 7);
        a.update_call(&r, 1.0).unwrap();
        let state = a.save_state().unwrap();
        let mut b = seeded_learner(cfg, Variant::default(), 8);
        assert_ne!(b.critic.params(), a.critic.params(), "another start");
        b.restore_state(&state).unwrap();
        assert_eq!(b.calls, 1);
        for l in [&mut a, &mut b] {
            l.update_call(&r, 1.0).unwrap();
        }
        assert_eq!(a.critic.params(), b.critic.params(), "critic");
        assert_eq!(a.target.critic.params(), b.target.critic.params(), "target");
        assert_eq!(a.filter.params(), b.filter.params(), "filter");
        assert_eq!(a.alpha(), b.alpha(), "temperature");
        assert_eq!(mean_edit(&a, &r), mean_edit(&b, &r), "edit policy");
        let (sa, sb) = (a.save_state().unwrap(), b.save_state().unwrap());
        let (ra, rb) = (
            StateReader::parse(&sa, STATE_KIND).unwrap(),
            StateReader::parse(&sb, STATE_KIND).unwrap(),
        );
        // burn writes an optimizer's moments in hash-map order, so those bytes may differ in
        // order; the moments are keyed by parameter id, and the restored edit policy has the
        // saved ids, so the restored moments are the ones its steps use (the edit policies
        // stay equal below, step after step; fresh moments would take another first step).
        assert_eq!(
            ra.differing(&rb)
                .into_iter()
                .filter(|s| s != "edit_opt")
                .collect::<Vec<_>>(),
            Vec::<String>::new(),
            "every other section of the state, Adam moments and RNG included"
        );
        assert_eq!(
            burn::module::list_param_ids(&a.edit),
            burn::module::list_param_ids(&b.edit)
        );
        for l in [&mut a, &mut b] {
            for _ in 0..3 {
                l.update_call(&r, 1.0).unwrap();
            }
        }
        assert_eq!(
            mean_edit(&a, &r),
            mean_edit(&b, &r),
            "edit policy, 3 calls on"
        );
        let garbage = b"RTXSTATE and then nothing";
        let err = b.restore_state(garbage).unwrap_err().to_string();
        assert!(err.contains("checksum"), "{err}");
    }

    #[test]
    fn an_edit_step_moves_the_edit_towards_what_the_critic_prefers() {
        let r = replay();
        for slope in [5.0, -5.0] {
            // A negligible temperature: the critic's gradient alone.
            let cfg = RlConfig {
                initial_temperature: 1e-6,
                learning_rate: 1e-3,
                ..config()
            };
            let mut l = learner(cfg, Variant::default());
            critic_preferring(&mut l, slope);
            let critic = l.critic.to_burn(&l.train);
            let before = mean_edit(&l, &r);
            l.edit_step(&r, &ALL, &critic).unwrap();
            let moved = mean_edit(&l, &r) - before;
            assert!(
                moved * slope > 0.0,
                "slope {slope}: the mean edit moved by {moved}"
            );
        }
    }

    #[test]
    fn a_temperature_step_follows_the_unit_entropy_against_the_target() {
        let r = replay();
        // Edits spread over [-beta, beta] (the default initialization): the unit output's
        // entropy estimate is above -D/2, so alpha falls; it would rise on the scaled edit's
        // log-density (larger by D ln(1/beta) = 4.6 at beta = 0.1, D = 2).
        for (entropy_scale, rises) in [(0.5, false), (-3.0, true)] {
            let cfg = RlConfig {
                edit_init_at_target_entropy: false,
                edit_scale: 0.1,
                target_entropy_scale: entropy_scale,
                ..config()
            };
            let mut l = learner(cfg, Variant::default());
            let critic = l.critic.to_burn(&l.train);
            let before = l.alpha();
            let (_, log_pi_unit, _) = l.edit_step(&r, &ALL, &critic).unwrap();
            let h = target_entropy(entropy_scale, l.dims.window_dim());
            assert_eq!(
                -log_pi_unit < h,
                rises,
                "entropy {} vs target {h}",
                -log_pi_unit
            );
            assert_eq!(l.alpha() > before, rises, "alpha {before} -> {}", l.alpha());
        }
    }
}
