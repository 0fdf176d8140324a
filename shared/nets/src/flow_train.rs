//! The behaviour-cloning step of [`FlowModel`] on plain `f32` buffers, with a hand-written
//! backward pass and burn's AdamW reproduced exactly.
//!
//! [`FlowTrainer`] holds the model's parameters in one flat buffer (every burn parameter a
//! contiguous range, weights row-major `[inputs, outputs]` as burn stores them), the gradient and
//! the two AdamW moments in buffers of the same layout, and every activation the backward needs.
//! One [`FlowTrainer::step`] is the same computation as [`BcTrainer::step`](crate::bc::BcTrainer):
//! the same random draws ([`draw_noise`]), the same loss ([`bc_loss`](crate::bc::bc_loss)), the same
//! gradient, per-parameter norm clipping and AdamW update. Convert from and back to a
//! [`FlowModel`] with [`FlowTrainer::new`] and [`FlowTrainer::write_to`] / [`FlowTrainer::to_model`]
//! (exact weights), so checkpoints and sampling keep using the burn model.
//!
//! # Notation
//!
//! `B` examples, `H` tokens, `A` action size, `C` channels, `F` channel-MLP hidden width, `T`
//! token-MLP hidden width, `R = B H` token rows. Row-major buffers `[R, C]` are example-major
//! (row `r = e H + t`); the token-mixing MLP works in a token-major layout `[H, B C]` (row `t`,
//! column `e C + c`), where it is two matmuls from the left over many examples at once (in
//! column chunks of whole examples, so the hidden activations stay in cache). The channel MLP
//! is one `[B H, C] x [C, F]` product; weight gradients are `X^T dY` products over all rows.
//!
//! # Forward (saved activations in brackets)
//!
//! ```text
//! time:    E = sincos(tau_e) (rows e < B; row B is the prefix time 1)
//!          a1 = E W_ti + b,  t1 = silu(a1),  a2 = t1 W_to + b,  k = silu(a2)      [a1 t1 a2 k]
//!          M_j = k W_j + b_j  for every adaLN layer j: [B + 1, 3C] (scale | shift | gate)
//!          per row r of example e with prefix mask m_r:  M_r = M_e + m_r (M_B - M_e)
//! input:   h = x W_a + b_a + obs_e W_o
//! block:   n1 = LN(h), y1 = n1 (1 + s1_r) + sh1_r                                      [n1 rstd1 y1]
//!          U = W_in^T Y1 + b, G = gelu(U), O = W_out^T G + b   (token-major)   [gelu'(U) G O]
//!          h += g1_r O_r
//!          n2 = LN(h), y2 = n2 (1 + s2_r) + sh2_r                                      [n2 rstd2 y2]
//!          u = y2 W_ci + b, q = gelu(u), o = q W_co + b                          [gelu'(u) q o]
//!          h += g2_r o_r
//! final:   nf = LN(h), yf = nf (1 + sf_r) + shf_r,  v = yf W_out + b                    [nf rstdf yf]
//! loss:    err = lm (v - (eps - A)),  L = sum err^2 / max(A sum lm, 1)
//! ```
//!
//! The backward of each piece is documented at its function: `dense_backward`,
//! `dense_backward_left` (token-mixing transposes), `gelu_forward` (GELU derivative),
//! `gate_backward`, `norm_modulate_backward` (adaLN modulation and LayerNorm),
//! `add_mod_grad` (the prefix/postfix blend), `silu_backward` (time MLP). The optimizer is
//! at `FlowTrainer::apply_adamw`: burn clips each parameter tensor on its own norm.
//!
//! Scratch buffers are sized on the first step (again only if a bigger batch comes), so steps
//! do not allocate.

use std::ops::Range;

use burn::module::Param;
use burn::nn::Linear;
use burn::prelude::*;
use rand::Rng;

use crate::bc::{BcBatch, BcConfig, draw_noise};
use crate::flow::{FlowConfig, FlowModel, LAYER_NORM_EPS, time_frequencies};
use crate::fused::{erf, values};
use crate::matmul::{Operand, matmul};
use crate::state::{StateReader, StateWriter};

/// burn's `AdamWConfig` defaults (beta_1, beta_2, epsilon), which [`BcTrainer`] keeps.
///
/// [`BcTrainer`]: crate::bc::BcTrainer
const BETA_1: f32 = 0.9;
const BETA_2: f32 = 0.999;
const ADAM_EPSILON: f32 = 1e-5;

/// A dense layer inside the flat parameter buffer: `y = x W + b`, `W` row-major
/// `[inputs, outputs]` at offset `w`, `b` at offset `b` (absent for `obs_proj`).
#[derive(Debug, Clone, Copy)]
struct Lin {
    w: usize,
    b: Option<usize>,
    inputs: usize,
    outputs: usize,
}

impl Lin {
    fn weight(self) -> Range<usize> {
        self.w..self.w + self.inputs * self.outputs
    }

    fn bias(self) -> Option<Range<usize>> {
        self.b.map(|b| b..b + self.outputs)
    }
}

/// The layers in the canonical order of [`linears`].
struct Layers {
    action_proj: Lin,
    obs_proj: Lin,
    time_in: Lin,
    time_out: Lin,
    blocks: Vec<BlockLayers>,
    final_adaln: Lin,
    out_proj: Lin,
}

struct BlockLayers {
    token_in: Lin,
    token_out: Lin,
    channel_in: Lin,
    channel_out: Lin,
    adaln_token: Lin,
    adaln_channel: Lin,
}

/// Every linear layer of the model, in the order the flat buffer stores them: `action_proj`,
/// `obs_proj`, `time_in`, `time_out`, per block `token_in`, `token_out`, `channel_in`,
/// `channel_out`, `adaln_token`, `adaln_channel`, then `final_adaln`, `out_proj`.
fn linears(model: &FlowModel) -> Vec<&Linear> {
    let mut out = vec![
        &model.action_proj,
        &model.obs_proj,
        &model.time_in,
        &model.time_out,
    ];
    for b in &model.blocks {
        out.extend([
            &b.token_in,
            &b.token_out,
            &b.channel_in,
            &b.channel_out,
            &b.adaln_token,
            &b.adaln_channel,
        ]);
    }
    out.extend([&model.final_adaln, &model.out_proj]);
    out
}

/// [`linears`], mutably.
fn linears_mut(model: &mut FlowModel) -> Vec<&mut Linear> {
    let mut out = vec![
        &mut model.action_proj,
        &mut model.obs_proj,
        &mut model.time_in,
        &mut model.time_out,
    ];
    for b in &mut model.blocks {
        out.extend([
            &mut b.token_in,
            &mut b.token_out,
            &mut b.channel_in,
            &mut b.channel_out,
            &mut b.adaln_token,
            &mut b.adaln_channel,
        ]);
    }
    out.extend([&mut model.final_adaln, &mut model.out_proj]);
    out
}

/// Activations of one mixer block saved for the backward.
#[derive(Default)]
struct BlockSaved {
    /// `[R, C]` LayerNorm output and `[R]` inverse std before the token branch.
    n1: Vec<f32>,
    rstd1: Vec<f32>,
    /// `[H, B C]` modulated token-branch input (token-major).
    y1: Vec<f32>,
    /// `[T, B C]` GELU derivative at the token-MLP pre-activation, and the GELU output.
    tu: Vec<f32>,
    tg: Vec<f32>,
    /// `[H, B C]` token-MLP output.
    to: Vec<f32>,
    /// `[R, C]`, `[R]`, `[R, C]`: the same for the channel branch.
    n2: Vec<f32>,
    rstd2: Vec<f32>,
    y2: Vec<f32>,
    /// `[R, F]` GELU derivative at the channel-MLP pre-activation, and the GELU output.
    cu: Vec<f32>,
    cg: Vec<f32>,
    /// `[R, C]` channel-MLP output.
    co: Vec<f32>,
}

/// Every buffer of a step; sized on the first step (and again only when the batch grows).
#[derive(Default)]
struct Work {
    tau: Vec<f32>,
    eps: Vec<f32>,
    /// `[R, A]` the model input (noisy postfix, clean prefix).
    x: Vec<f32>,
    /// `[R]` prefix mask (flow time 1) and loss mask.
    prefix: Vec<f32>,
    loss_mask: Vec<f32>,
    /// `[B + 1, C]` time-MLP activations.
    emb: Vec<f32>,
    a1: Vec<f32>,
    t1: Vec<f32>,
    a2: Vec<f32>,
    cond: Vec<f32>,
    /// Per adaLN layer (block `l`: `2 l` token, `2 l + 1` channel; last: final) `[B + 1, parts C]`.
    mods: Vec<Vec<f32>>,
    /// `[B, C]` observation embedding, then its gradient.
    obs_emb: Vec<f32>,
    /// `[R, C]` the residual stream.
    h: Vec<f32>,
    blocks: Vec<BlockSaved>,
    nf: Vec<f32>,
    rstdf: Vec<f32>,
    yf: Vec<f32>,
    /// `[R, A]` velocity, then its gradient.
    v: Vec<f32>,
    /// `[R, C]` gradient of the residual stream.
    dh: Vec<f32>,
    /// `[R, C]` gradient of a branch output / input (either layout).
    dbranch: Vec<f32>,
    /// `[R, F]` channel-MLP hidden gradient.
    dhidden: Vec<f32>,
    /// `[T, B C]` token-MLP hidden gradient.
    dtoken: Vec<f32>,
    /// `[H, B C]` gradient of the token-MLP input.
    dtoken_in: Vec<f32>,
    /// `[B + 1, 3C]` gradient of one adaLN layer's output.
    dmod: Vec<f32>,
    /// `[B + 1, C]` gradients in the time MLP.
    dcond: Vec<f32>,
    dt1: Vec<f32>,
    /// One row's blended modulation `[3C]`, and a `[C]` temporary.
    row_mod: Vec<f32>,
    row_tmp: Vec<f32>,
}

/// AdamW BC training of the flow model on plain `f32` buffers. See the module docs.
pub struct FlowTrainer {
    pub config: BcConfig,
    /// Optimizer steps taken.
    pub steps: usize,
    flow: FlowConfig,
    /// The time embedding's angular frequencies.
    freqs: Vec<f32>,
    layers: Layers,
    /// The range of every burn parameter (weight, then bias, per layer) in the flat buffers.
    tensors: Vec<Range<usize>>,
    params: Vec<f32>,
    grads: Vec<f32>,
    moment_1: Vec<f32>,
    moment_2: Vec<f32>,
    work: Work,
}

impl FlowTrainer {
    /// Copies the model's weights. The AdamW moments start at zero, as a fresh
    /// [`BcTrainer`](crate::bc::BcTrainer)'s do; `steps` starts at 0 (set it to resume the
    /// warmup schedule).
    pub fn new(model: &FlowModel, config: BcConfig) -> Self {
        let [action_dim, channel_dim] = model.action_proj.weight.dims();
        let [obs_dim, _] = model.obs_proj.weight.dims();
        let [horizon, token_hidden_dim] = model.blocks[0].token_in.weight.dims();
        let [_, channel_hidden_dim] = model.blocks[0].channel_in.weight.dims();
        let flow = FlowConfig {
            obs_dim,
            action_dim,
            horizon,
            channel_dim,
            channel_hidden_dim,
            token_hidden_dim,
            num_blocks: model.blocks.len(),
        };
        let mut params = Vec::new();
        let mut tensors = Vec::new();
        let mut lins = Vec::new();
        for layer in linears(model) {
            let [inputs, outputs] = layer.weight.dims();
            let w = params.len();
            params.extend(values(layer.weight.val()));
            tensors.push(w..params.len());
            let b = layer.bias.as_ref().map(|bias| {
                let b = params.len();
                params.extend(values(bias.val()));
                tensors.push(b..params.len());
                b
            });
            lins.push(Lin {
                w,
                b,
                inputs,
                outputs,
            });
        }
        let mut lins = lins.into_iter();
        let mut next = || lins.next().expect("a layer per linear");
        let (action_proj, obs_proj, time_in, time_out) = (next(), next(), next(), next());
        let blocks = (0..flow.num_blocks)
            .map(|_| BlockLayers {
                token_in: next(),
                token_out: next(),
                channel_in: next(),
                channel_out: next(),
                adaln_token: next(),
                adaln_channel: next(),
            })
            .collect();
        let layers = Layers {
            action_proj,
            obs_proj,
            time_in,
            time_out,
            blocks,
            final_adaln: next(),
            out_proj: next(),
        };
        let n = params.len();
        Self {
            config,
            steps: 0,
            freqs: time_frequencies(flow.channel_dim),
            flow,
            layers,
            tensors,
            params,
            grads: vec![0.0; n],
            moment_1: vec![0.0; n],
            moment_2: vec![0.0; n],
            work: Work::default(),
        }
    }

    /// The sizes of the model being trained.
    pub fn flow_config(&self) -> &FlowConfig {
        &self.flow
    }

    /// Learning rate of the next step: the same linear warmup as
    /// [`BcTrainer::learning_rate`](crate::bc::BcTrainer::learning_rate).
    pub fn learning_rate(&self) -> f64 {
        let warm = self.config.warmup_steps.max(1) as f64;
        self.config.learning_rate * ((self.steps + 1) as f64 / warm).min(1.0)
    }

    /// Saves the weights, AdamW's moments and the step count as sections `name.*`.
    pub fn save(&self, w: &mut StateWriter, name: &str) {
        w.floats(&format!("{name}.params"), &self.params);
        w.floats(&format!("{name}.m"), &self.moment_1);
        w.floats(&format!("{name}.v"), &self.moment_2);
        w.u64s(&format!("{name}.steps"), &[self.steps as u64]);
    }

    /// Restores what [`Self::save`] wrote (a trainer of the same sizes).
    pub fn restore(&mut self, r: &StateReader, name: &str) -> anyhow::Result<()> {
        r.floats_into(&format!("{name}.params"), &mut self.params)?;
        r.floats_into(&format!("{name}.m"), &mut self.moment_1)?;
        r.floats_into(&format!("{name}.v"), &mut self.moment_2)?;
        let [steps] = r.u64s(&format!("{name}.steps"))?;
        self.steps = steps as usize;
        Ok(())
    }

    /// Writes the current weights into `model` (same sizes), keeping its parameter ids, devices
    /// and gradient settings.
    pub fn write_to(&self, mut model: FlowModel) -> FlowModel {
        let mut ranges = self.tensors.iter();
        for layer in linears_mut(&mut model) {
            let range = ranges.next().expect("a model of the trainer's sizes");
            replace(&mut layer.weight, &self.params[range.clone()]);
            if let Some(bias) = layer.bias.as_mut() {
                let range = ranges.next().expect("a model of the trainer's sizes");
                replace(bias, &self.params[range.clone()]);
            }
        }
        assert!(ranges.next().is_none(), "a model of the trainer's sizes");
        model
    }

    /// A new [`FlowModel`] on `device` with the current weights.
    pub fn to_model(&self, device: &Device) -> FlowModel {
        self.write_to(self.flow.init(device))
    }

    /// One AdamW step on the BC loss of `batch`, as [`BcTrainer::step`] does: draws `tau` and
    /// `eps` from `rng` (through [`draw_noise`]), computes the loss and its gradient, clips every
    /// parameter's gradient to norm `grad_clip`, and updates with the warmed-up learning rate.
    /// Returns the loss.
    ///
    /// [`BcTrainer::step`]: crate::bc::BcTrainer::step
    pub fn step(
        &mut self,
        batch: &BcBatch,
        horizon: usize,
        action_dim: usize,
        rng: &mut impl Rng,
    ) -> f32 {
        let loss = self.loss_and_grads(batch, horizon, action_dim, rng);
        self.apply_adamw();
        loss
    }

    /// The gradient of the last [`Self::loss_and_grads`] (before clipping) of the burn
    /// parameter with this index in [`linears`] order (weight, then bias, per layer).
    #[cfg(test)]
    fn grad(&self, tensor: usize) -> &[f32] {
        &self.grads[self.tensors[tensor].clone()]
    }

    /// Per-parameter gradient-norm clipping and AdamW, exactly as burn's `ModuleOptimizer`
    /// with `AdamWConfig::new().with_weight_decay(wd).with_grad_clipping(Norm(clip))`:
    ///
    /// ```text
    /// per parameter tensor (burn clips each tensor on its own norm, not the global norm):
    ///   g  <- g * min(clip / (||g||_2 + f32::MIN_POSITIVE), 1)
    ///   m  <- beta1 m + (1 - beta1) g,   v <- beta2 v + (1 - beta2) g^2     (zero at start)
    ///   d  =  (m / (1 - beta1^t)) / (sqrt(v / (1 - beta2^t)) + 1e-5)         (t = step + 1)
    ///   p  <- p (1 - lr wd) - lr d                                            (decoupled decay)
    /// ```
    fn apply_adamw(&mut self) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2.
            return unsafe { self.apply_adamw_avx2() };
        }
        self.apply_adamw_portable()
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn apply_adamw_avx2(&mut self) {
        self.apply_adamw_portable()
    }

    #[inline(always)]
    fn apply_adamw_portable(&mut self) {
        let lr = self.learning_rate();
        let time = (self.steps + 1) as i32;
        let clip = self.config.grad_clip;
        let decay = (1.0 - lr * self.config.weight_decay as f64) as f32;
        let lr = lr as f32;
        let (c1, c2) = (1.0 - BETA_1.powi(time), 1.0 - BETA_2.powi(time));
        let (f1, f2) = (1.0 - BETA_1, 1.0 - BETA_2);
        for range in &self.tensors {
            let g = &self.grads[range.clone()];
            let norm = sum_sq(g).sqrt();
            let coef = (clip / (norm + f32::MIN_POSITIVE)).min(1.0);
            let p = &mut self.params[range.clone()];
            let m = &mut self.moment_1[range.clone()];
            let v = &mut self.moment_2[range.clone()];
            for (((p, m), v), &g) in p.iter_mut().zip(m).zip(v).zip(g) {
                let g = g * coef;
                *m = *m * BETA_1 + g * f1;
                *v = *v * BETA_2 + g * g * f2;
                let delta = (*m / c1) / ((*v / c2).sqrt() + ADAM_EPSILON);
                *p = *p * decay - delta * lr;
            }
        }
        self.steps += 1;
    }

    /// The BC loss of `batch` (random draws as in [`bc_loss`](crate::bc::bc_loss)) and its
    /// gradient with respect to every parameter, left in `self.grads`.
    fn loss_and_grads(
        &mut self,
        batch: &BcBatch,
        horizon: usize,
        action_dim: usize,
        rng: &mut impl Rng,
    ) -> f32 {
        let (h, a) = (self.flow.horizon, self.flow.action_dim);
        let o_dim = self.flow.obs_dim;
        let b = batch.len();
        assert!(b > 0, "BC batch: no examples");
        assert_eq!(
            horizon, h,
            "BC step: horizon {horizon} but the model has {h} tokens"
        );
        assert_eq!(
            action_dim, a,
            "BC step: action_dim {action_dim} but the model has {a}"
        );
        assert_eq!(
            batch.obs.len(),
            b * o_dim,
            "BC batch: obs has {} values, expected {b} x {o_dim}",
            batch.obs.len()
        );
        assert_eq!(
            batch.actions.len(),
            b * h * a,
            "BC batch: actions has {} values, expected {b} x {h} x {a}",
            batch.actions.len()
        );
        assert_eq!(
            batch.valid.len(),
            b * h,
            "BC batch: valid has {} values, expected {b} x {h}",
            batch.valid.len()
        );
        let w = &mut self.work;
        draw_noise(b, h * a, &self.config, rng, &mut w.tau, &mut w.eps);
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2.
            return unsafe { self.compute_avx2(batch) };
        }
        self.compute(batch)
    }

    /// [`Self::compute`] with AVX2 enabled for its elementwise loops (the matmuls dispatch on
    /// their own).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn compute_avx2(&mut self, batch: &BcBatch) -> f32 {
        self.compute(batch)
    }

    /// The loss and gradients once `tau` and `eps` are drawn (sizes checked by the caller).
    #[inline(always)]
    fn compute(&mut self, batch: &BcBatch) -> f32 {
        let Self {
            flow,
            freqs,
            layers,
            params: p,
            grads: g,
            work: w,
            ..
        } = self;
        let (h, a, c) = (flow.horizon, flow.action_dim, flow.channel_dim);
        let b = batch.len();
        let rows = b * h;
        let bc = b * c;
        let nblocks = flow.num_blocks;
        let t_hid = flow.token_hidden_dim;
        w.size(b, flow);
        g.fill(0.0);

        // Inputs, as bc_loss builds them.
        for e in 0..b {
            let d = batch.prefix_len[e].min(h);
            let tau = w.tau[e];
            for t in 0..h {
                let r = e * h + t;
                let pm = if t < d { 1.0 } else { 0.0 };
                w.prefix[r] = pm;
                w.loss_mask[r] = if t < d { 0.0 } else { batch.valid[r] };
                for k in r * a..(r + 1) * a {
                    let clean = batch.actions[k];
                    let noisy = clean * tau + w.eps[k] * (1.0 - tau);
                    w.x[k] = noisy + (clean - noisy) * pm;
                }
            }
        }

        // Time conditioning: rows 0..B the examples' tau, row B the prefix time 1.
        let half = c / 2;
        for e in 0..=b {
            let tau = if e < b { w.tau[e] } else { 1.0 };
            let row = &mut w.emb[e * c..(e + 1) * c];
            for (i, fr) in freqs.iter().enumerate() {
                let arg = tau * fr;
                row[i] = arg.sin();
                row[half + i] = arg.cos();
            }
        }
        dense_forward(p, layers.time_in, &w.emb, &mut w.a1);
        silu_into(&w.a1, &mut w.t1);
        dense_forward(p, layers.time_out, &w.t1, &mut w.a2);
        silu_into(&w.a2, &mut w.cond);
        for (l, blk) in layers.blocks.iter().enumerate() {
            dense_forward(p, blk.adaln_token, &w.cond, &mut w.mods[2 * l]);
            dense_forward(p, blk.adaln_channel, &w.cond, &mut w.mods[2 * l + 1]);
        }
        dense_forward(p, layers.final_adaln, &w.cond, &mut w.mods[2 * nblocks]);

        // Input projection.
        dense_forward(p, layers.obs_proj, &batch.obs, &mut w.obs_emb);
        dense_forward(p, layers.action_proj, &w.x, &mut w.h);
        for (tokens, emb) in w.h.chunks_exact_mut(h * c).zip(w.obs_emb.chunks_exact(c)) {
            for row in tokens.chunks_exact_mut(c) {
                row.iter_mut().zip(emb).for_each(|(v, e)| *v += e);
            }
        }

        let token_major = |r: usize| ((r % h) * b + r / h) * c;
        let row_major = |r: usize| r * c;
        for (l, blk) in layers.blocks.iter().enumerate() {
            let s = &mut w.blocks[l];
            let (mt, mc) = (&w.mods[2 * l], &w.mods[2 * l + 1]);
            // Token mixing.
            norm_modulate(
                &w.h,
                mt,
                &w.prefix,
                h,
                c,
                &mut s.n1,
                &mut s.rstd1,
                &mut s.y1,
                token_major,
                &mut w.row_mod,
            );
            // The token MLP in column chunks of whole examples, so each chunk's hidden
            // activations are still in cache for the GELU and the second matmul.
            for cols in column_chunks(b, c) {
                dense_forward_left(p, blk.token_in, &s.y1, bc, cols.clone(), &mut s.tu);
                for row in 0..t_hid {
                    let range = row * bc + cols.start..row * bc + cols.end;
                    gelu_forward(&mut s.tu[range.clone()], &mut s.tg[range]);
                }
                dense_forward_left(p, blk.token_out, &s.tg, bc, cols, &mut s.to);
            }
            gate_add(
                &mut w.h,
                &s.to,
                mt,
                &w.prefix,
                h,
                c,
                token_major,
                &mut w.row_mod,
            );
            // Channel mixing.
            norm_modulate(
                &w.h,
                mc,
                &w.prefix,
                h,
                c,
                &mut s.n2,
                &mut s.rstd2,
                &mut s.y2,
                row_major,
                &mut w.row_mod,
            );
            dense_forward(p, blk.channel_in, &s.y2, &mut s.cu);
            gelu_forward(&mut s.cu, &mut s.cg);
            dense_forward(p, blk.channel_out, &s.cg, &mut s.co);
            gate_add(
                &mut w.h,
                &s.co,
                mc,
                &w.prefix,
                h,
                c,
                row_major,
                &mut w.row_mod,
            );
        }
        norm_modulate(
            &w.h,
            &w.mods[2 * nblocks],
            &w.prefix,
            h,
            c,
            &mut w.nf,
            &mut w.rstdf,
            &mut w.yf,
            row_major,
            &mut w.row_mod,
        );
        dense_forward(p, layers.out_proj, &w.yf, &mut w.v);

        // Loss, and its gradient dL/dv = 2 lm err / denom (written over v).
        let denom = (w.loss_mask.iter().sum::<f32>() * a as f32).max(1.0);
        let mut sum = 0.0f64;
        for r in 0..rows {
            let lm = w.loss_mask[r];
            for k in r * a..(r + 1) * a {
                let target = w.eps[k] - batch.actions[k];
                let err = (w.v[k] - target) * lm;
                sum += (err * err) as f64;
                w.v[k] = 2.0 * err * lm / denom;
            }
        }
        let loss = (sum / denom as f64) as f32;

        // Backward.
        w.dcond.fill(0.0);
        w.dh.fill(0.0);
        dense_backward(
            p,
            g,
            layers.out_proj,
            &w.yf,
            &w.v,
            Some((&mut w.dbranch, false)),
        );
        let width = 2 * c;
        w.dmod[..(b + 1) * width].fill(0.0);
        norm_modulate_backward(
            &w.dbranch,
            &w.nf,
            &w.rstdf,
            &w.mods[2 * nblocks],
            &w.prefix,
            h,
            c,
            width,
            &mut w.dmod[..(b + 1) * width],
            &mut w.dh,
            row_major,
            &mut w.row_mod,
            &mut w.row_tmp,
        );
        dense_backward(
            p,
            g,
            layers.final_adaln,
            &w.cond,
            &w.dmod[..(b + 1) * width],
            Some((&mut w.dcond, true)),
        );
        let width = 3 * c;
        for (l, blk) in layers.blocks.iter().enumerate().rev() {
            let s = &w.blocks[l];
            let (mt, mc) = (&w.mods[2 * l], &w.mods[2 * l + 1]);
            // Channel branch.
            w.dmod.fill(0.0);
            gate_backward(
                &w.dh,
                &s.co,
                mc,
                &w.prefix,
                h,
                c,
                &mut w.dmod,
                &mut w.dbranch,
                row_major,
                &mut w.row_mod,
                &mut w.row_tmp,
            );
            dense_backward(
                p,
                g,
                blk.channel_out,
                &s.cg,
                &w.dbranch,
                Some((&mut w.dhidden, false)),
            );
            mul_assign(&mut w.dhidden, &s.cu);
            dense_backward(
                p,
                g,
                blk.channel_in,
                &s.y2,
                &w.dhidden,
                Some((&mut w.dbranch, false)),
            );
            norm_modulate_backward(
                &w.dbranch,
                &s.n2,
                &s.rstd2,
                mc,
                &w.prefix,
                h,
                c,
                width,
                &mut w.dmod,
                &mut w.dh,
                row_major,
                &mut w.row_mod,
                &mut w.row_tmp,
            );
            dense_backward(
                p,
                g,
                blk.adaln_channel,
                &w.cond,
                &w.dmod,
                Some((&mut w.dcond, true)),
            );
            // Token branch (dbranch token-major).
            w.dmod.fill(0.0);
            gate_backward(
                &w.dh,
                &s.to,
                mt,
                &w.prefix,
                h,
                c,
                &mut w.dmod,
                &mut w.dbranch,
                token_major,
                &mut w.row_mod,
                &mut w.row_tmp,
            );
            for cols in column_chunks(b, c) {
                dense_backward_left(
                    p,
                    g,
                    blk.token_out,
                    &s.tg,
                    &w.dbranch,
                    bc,
                    cols.clone(),
                    &mut w.dtoken,
                );
                for row in 0..t_hid {
                    let range = row * bc + cols.start..row * bc + cols.end;
                    mul_assign(&mut w.dtoken[range.clone()], &s.tu[range]);
                }
                dense_backward_left(
                    p,
                    g,
                    blk.token_in,
                    &s.y1,
                    &w.dtoken,
                    bc,
                    cols,
                    &mut w.dtoken_in,
                );
            }
            norm_modulate_backward(
                &w.dtoken_in,
                &s.n1,
                &s.rstd1,
                mt,
                &w.prefix,
                h,
                c,
                width,
                &mut w.dmod,
                &mut w.dh,
                token_major,
                &mut w.row_mod,
                &mut w.row_tmp,
            );
            dense_backward(
                p,
                g,
                blk.adaln_token,
                &w.cond,
                &w.dmod,
                Some((&mut w.dcond, true)),
            );
        }
        // Input projection: d obs_emb_e = sum over the example's tokens of dh.
        dense_backward(p, g, layers.action_proj, &w.x, &w.dh, None);
        for (demb, tokens) in w.obs_emb.chunks_exact_mut(c).zip(w.dh.chunks_exact(h * c)) {
            demb.fill(0.0);
            for row in tokens.chunks_exact(c) {
                demb.iter_mut().zip(row).for_each(|(d, v)| *d += v);
            }
        }
        dense_backward(p, g, layers.obs_proj, &batch.obs, &w.obs_emb, None);
        // Time MLP: d a = d out * silu'(a).
        silu_backward(&w.a2, &mut w.dcond);
        dense_backward(
            p,
            g,
            layers.time_out,
            &w.t1,
            &w.dcond,
            Some((&mut w.dt1, false)),
        );
        silu_backward(&w.a1, &mut w.dt1);
        dense_backward(p, g, layers.time_in, &w.emb, &w.dt1, None);
        loss
    }
}

impl Work {
    /// Sizes every buffer for a batch of `b` examples.
    fn size(&mut self, b: usize, flow: &FlowConfig) {
        let (h, a, c) = (flow.horizon, flow.action_dim, flow.channel_dim);
        let (f, t) = (flow.channel_hidden_dim, flow.token_hidden_dim);
        let rows = b * h;
        let set = |v: &mut Vec<f32>, n: usize| v.resize(n, 0.0);
        set(&mut self.x, rows * a);
        set(&mut self.prefix, rows);
        set(&mut self.loss_mask, rows);
        for v in [
            &mut self.emb,
            &mut self.a1,
            &mut self.t1,
            &mut self.a2,
            &mut self.cond,
            &mut self.dcond,
            &mut self.dt1,
        ] {
            set(v, (b + 1) * c);
        }
        self.mods.resize_with(2 * flow.num_blocks + 1, Vec::new);
        for (j, m) in self.mods.iter_mut().enumerate() {
            let parts = if j == 2 * flow.num_blocks { 2 } else { 3 };
            set(m, (b + 1) * parts * c);
        }
        set(&mut self.dmod, (b + 1) * 3 * c);
        set(&mut self.obs_emb, b * c);
        for v in [
            &mut self.h,
            &mut self.nf,
            &mut self.yf,
            &mut self.dh,
            &mut self.dbranch,
            &mut self.dtoken_in,
        ] {
            set(v, rows * c);
        }
        set(&mut self.rstdf, rows);
        set(&mut self.v, rows * a);
        set(&mut self.dhidden, rows * f);
        set(&mut self.dtoken, t * b * c);
        set(&mut self.row_mod, 3 * c);
        set(&mut self.row_tmp, c);
        self.blocks
            .resize_with(flow.num_blocks, BlockSaved::default);
        for s in &mut self.blocks {
            for v in [
                &mut s.n1, &mut s.y1, &mut s.to, &mut s.n2, &mut s.y2, &mut s.co,
            ] {
                set(v, rows * c);
            }
            set(&mut s.rstd1, rows);
            set(&mut s.rstd2, rows);
            set(&mut s.tu, t * b * c);
            set(&mut s.tg, t * b * c);
            set(&mut s.cu, rows * f);
            set(&mut s.cg, rows * f);
        }
    }
}

/// Replaces a parameter's value, keeping its id, device and gradient setting.
fn replace<const D: usize>(param: &mut Param<Tensor<D>>, data: &[f32]) {
    *param = param.clone().map(|old| {
        let shape: [usize; D] = old.dims();
        assert_eq!(
            shape.iter().product::<usize>(),
            data.len(),
            "parameter of shape {shape:?} written with {} values",
            data.len()
        );
        let grad = old.is_require_grad();
        Tensor::<D>::from_data(TensorData::new(data.to_vec(), shape), &old.device())
            .set_require_grad(grad)
    });
}

/// `out = x W + b` for the rows of `x: [rows, inputs]`, `out: [rows, outputs]`.
#[inline(always)]
fn dense_forward(p: &[f32], l: Lin, x: &[f32], out: &mut [f32]) {
    let (k, n) = (l.inputs, l.outputs);
    let rows = x.len() / k;
    assert_eq!(
        x.len(),
        rows * k,
        "dense layer input: {} values for {k} inputs",
        x.len()
    );
    let out = &mut out[..rows * n];
    match l.bias() {
        Some(bias) => out
            .chunks_exact_mut(n)
            .for_each(|row| row.copy_from_slice(&p[bias.clone()])),
        None => out.fill(0.0),
    }
    matmul(
        out,
        n,
        Operand::new(x, rows, k, k, 1),
        Operand::new(&p[l.weight()], k, n, n, 1),
        true,
    );
}

/// Backward of [`dense_forward`]: with `dY = dL/d out`,
///
/// ```text
/// dW += X^T dY      ([inputs, rows] x [rows, outputs])
/// db += sum_r dY_r
/// dX  = dY W^T      ([rows, outputs] x [outputs, inputs]), added to dx when the flag is set
/// ```
#[inline(always)]
fn dense_backward(
    p: &[f32],
    g: &mut [f32],
    l: Lin,
    x: &[f32],
    dy: &[f32],
    dx: Option<(&mut [f32], bool)>,
) {
    let (k, n) = (l.inputs, l.outputs);
    let rows = x.len() / k;
    assert_eq!(x.len(), rows * k, "dense backward: {} inputs", x.len());
    assert_eq!(
        dy.len(),
        rows * n,
        "dense backward: {} output grads",
        dy.len()
    );
    matmul(
        &mut g[l.weight()],
        n,
        Operand::new(x, k, rows, 1, k),
        Operand::new(dy, rows, n, n, 1),
        true,
    );
    if let Some(bias) = l.bias() {
        let db = &mut g[bias];
        for row in dy.chunks_exact(n) {
            db.iter_mut().zip(row).for_each(|(d, v)| *d += v);
        }
    }
    if let Some((dx, accumulate)) = dx {
        matmul(
            &mut dx[..rows * k],
            k,
            Operand::new(dy, rows, n, n, 1),
            Operand::new(&p[l.weight()], n, k, 1, n),
            accumulate,
        );
    }
}

/// Column chunks of a token-major `[_, B C]` buffer: whole examples, about 2048 columns each
/// (measured: the token matmuls run about 1.3x faster than over all `B C` columns at once).
fn column_chunks(batch: usize, c: usize) -> impl Iterator<Item = Range<usize>> {
    let per_chunk = (2048 / c).max(1) * c;
    let total = batch * c;
    (0..total)
        .step_by(per_chunk)
        .map(move |start| start..(start + per_chunk).min(total))
}

/// The layer applied to the columns `cols` of `x: [inputs, width]` (the token MLP,
/// token-major): `out[:, cols] = W^T x[:, cols] + b 1^T`, `out: [outputs, width]`.
#[inline(always)]
fn dense_forward_left(
    p: &[f32],
    l: Lin,
    x: &[f32],
    width: usize,
    cols: Range<usize>,
    out: &mut [f32],
) {
    let (k, m) = (l.inputs, l.outputs);
    assert_eq!(x.len(), k * width, "token layer input: {} values", x.len());
    assert!(cols.end <= width, "token layer columns");
    let out = &mut out[..m * width];
    let bias = l.bias().expect("token layers have a bias");
    for (row, &v) in out.chunks_exact_mut(width).zip(&p[bias]) {
        row[cols.clone()].fill(v);
    }
    matmul(
        &mut out[cols.start..],
        width,
        Operand::new(&p[l.weight()], m, k, 1, m),
        Operand::new(&x[cols.start..], k, cols.len(), width, 1),
        true,
    );
}

/// Backward of [`dense_forward_left`] on the columns `cols` (the token-mixing transposes):
/// with `dY = dL/d out` `[outputs, width]`,
///
/// ```text
/// dW += X dY^T      ([inputs, cols] x [cols, outputs]; W is [inputs, outputs])
/// db += dY 1        (row sums)
/// dX  = W dY        ([inputs, outputs] x [outputs, cols])
/// ```
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn dense_backward_left(
    p: &[f32],
    g: &mut [f32],
    l: Lin,
    x: &[f32],
    dy: &[f32],
    width: usize,
    cols: Range<usize>,
    dx: &mut [f32],
) {
    let (k, m) = (l.inputs, l.outputs);
    assert_eq!(x.len(), k * width, "token backward: {} inputs", x.len());
    assert_eq!(
        dy.len(),
        m * width,
        "token backward: {} output grads",
        dy.len()
    );
    assert!(cols.end <= width, "token backward columns");
    let n = cols.len();
    matmul(
        &mut g[l.weight()],
        m,
        Operand::new(&x[cols.start..], k, n, width, 1),
        Operand::new(&dy[cols.start..], n, m, 1, width),
        true,
    );
    let bias = l.bias().expect("token layers have a bias");
    for (d, row) in g[bias].iter_mut().zip(dy.chunks_exact(width)) {
        *d += sum(&row[cols.clone()]);
    }
    matmul(
        &mut dx[cols.start..k * width],
        width,
        Operand::new(&p[l.weight()], k, m, m, 1),
        Operand::new(&dy[cols.start..], m, n, width, 1),
        false,
    );
}

/// Row `r`'s modulation from the adaLN output `mods: [B + 1, width]` (rows `e < B` the
/// examples' postfix time, row `B` the prefix time): `post_e + m_r (pre - post_e)`, as
/// [`FlowModel::forward`] blends them: `post_e` itself when `m_r = 0` (exactly the blend),
/// otherwise written to `out[..width]`.
#[inline(always)]
fn blend<'a>(
    mods: &'a [f32],
    width: usize,
    e: usize,
    batch: usize,
    m: f32,
    out: &'a mut [f32],
) -> &'a [f32] {
    let post = &mods[e * width..(e + 1) * width];
    if m == 0.0 {
        return post;
    }
    let pre = &mods[batch * width..(batch + 1) * width];
    for ((o, &a), &b) in out[..width].iter_mut().zip(post).zip(pre) {
        *o = a + m * (b - a);
    }
    &out[..width]
}

/// `sum_i x_i` in 8 interleaved partial sums (so the loop vectorizes).
#[inline(always)]
fn sum(x: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let chunks = x.chunks_exact(8);
    let tail = chunks.remainder().iter().sum::<f32>();
    for chunk in chunks {
        for (a, &v) in acc.iter_mut().zip(chunk) {
            *a += v;
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// `sum_i x_i^2`, as [`sum`].
#[inline(always)]
fn sum_sq(x: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let chunks = x.chunks_exact(8);
    let tail = chunks.remainder().iter().map(|v| v * v).sum::<f32>();
    for chunk in chunks {
        for (a, &v) in acc.iter_mut().zip(chunk) {
            *a += v * v;
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// `sum_i (x_i - mean)^2`, as [`sum`].
#[inline(always)]
fn sum_sq_dev(x: &[f32], mean: f32) -> f32 {
    let mut acc = [0.0f32; 8];
    let chunks = x.chunks_exact(8);
    let tail = chunks
        .remainder()
        .iter()
        .map(|v| (v - mean) * (v - mean))
        .sum::<f32>();
    for chunk in chunks {
        for (a, &v) in acc.iter_mut().zip(chunk) {
            *a += (v - mean) * (v - mean);
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// LayerNorm with adaLN modulation of every row `r` of the residual stream `x: [R, C]`:
/// `n_r = (x_r - mean) rstd_r`, `rstd_r = 1 / sqrt(var_r + eps)` (biased variance), and
/// `y[to(r)] = n_r (1 + scale_r) + shift_r`. Saves `n` (row-major), `rstd`, `y` (layout `to`).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn norm_modulate(
    x: &[f32],
    mods: &[f32],
    prefix: &[f32],
    h: usize,
    c: usize,
    n: &mut [f32],
    rstd: &mut [f32],
    y: &mut [f32],
    to: impl Fn(usize) -> usize,
    row_mod: &mut [f32],
) {
    let batch = prefix.len() / h;
    let width = mods.len() / (batch + 1);
    for (r, (row, &m)) in x.chunks_exact(c).zip(prefix).enumerate() {
        let md = blend(mods, width, r / h, batch, m, row_mod);
        let (scale, shift) = (&md[..c], &md[c..2 * c]);
        let mean = sum(row) / c as f32;
        let var = sum_sq_dev(row, mean) / c as f32;
        let inv = 1.0 / (var + LAYER_NORM_EPS).sqrt();
        rstd[r] = inv;
        let n = &mut n[r * c..(r + 1) * c];
        let y = &mut y[to(r)..to(r) + c];
        for ((((n, y), &v), &sc), &sh) in n.iter_mut().zip(y).zip(row).zip(scale).zip(shift) {
            *n = (v - mean) * inv;
            *y = *n * (sc + 1.0) + sh;
        }
    }
}

/// `x_r += gate_r o[from(r)]` for every row of the residual stream.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn gate_add(
    x: &mut [f32],
    o: &[f32],
    mods: &[f32],
    prefix: &[f32],
    h: usize,
    c: usize,
    from: impl Fn(usize) -> usize,
    row_mod: &mut [f32],
) {
    let batch = prefix.len() / h;
    let width = mods.len() / (batch + 1);
    for (r, (row, &m)) in x.chunks_exact_mut(c).zip(prefix).enumerate() {
        let md = blend(mods, width, r / h, batch, m, row_mod);
        let gate = &md[2 * c..3 * c];
        let o = &o[from(r)..from(r) + c];
        for ((v, &o), &gt) in row.iter_mut().zip(o).zip(gate) {
            *v += gt * o;
        }
    }
}

/// `dst += weight src`, skipped when the weight is 0 (the prefix mask is 0 or 1).
#[inline(always)]
fn add_scaled(dst: &mut [f32], weight: f32, src: &[f32]) {
    if weight != 0.0 {
        dst.iter_mut().zip(src).for_each(|(d, s)| *d += weight * s);
    }
}

/// Adds a row's modulation gradient `d: [C]` (one part, at `offset` in the row) to the adaLN
/// output gradient `dmod: [B + 1, width]`. From `M_r = post_e + m_r (pre - post_e)`:
/// `d post_e += (1 - m_r) d`, `d pre += m_r d`.
#[inline(always)]
fn add_mod_grad(dmod: &mut [f32], width: usize, e: usize, m: f32, offset: usize, d: &[f32]) {
    let batch = dmod.len() / width - 1;
    let (posts, pre) = dmod.split_at_mut(batch * width);
    let c = d.len();
    add_scaled(
        &mut posts[e * width + offset..e * width + offset + c],
        1.0 - m,
        d,
    );
    add_scaled(&mut pre[offset..offset + c], m, d);
}

/// Backward of [`norm_modulate`]: with `dy = dL/dy_r` (read at `to(r)`),
///
/// ```text
/// adaLN modulation  y = n (1 + s) + sh:   ds = dy n,  dsh = dy,  dn = dy (1 + s)
/// LayerNorm         n = (x - mean) rstd:   dx = rstd (dn - mean(dn) - n mean(dn n))
/// ```
///
/// `dx` is added to the residual gradient `dh`, `ds`, `dsh` to the adaLN gradient `dmod`
/// (scale at offset 0, shift at `C`) through [`add_mod_grad`].
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn norm_modulate_backward(
    dy: &[f32],
    n: &[f32],
    rstd: &[f32],
    mods: &[f32],
    prefix: &[f32],
    h: usize,
    c: usize,
    width: usize,
    dmod: &mut [f32],
    dh: &mut [f32],
    to: impl Fn(usize) -> usize,
    row_mod: &mut [f32],
    row_tmp: &mut [f32],
) {
    let batch = prefix.len() / h;
    assert_eq!(mods.len(), (batch + 1) * width, "adaLN output size");
    assert_eq!(dmod.len(), (batch + 1) * width, "adaLN gradient size");
    for (r, (dx, &m)) in dh.chunks_exact_mut(c).zip(prefix).enumerate() {
        let e = r / h;
        let md = blend(mods, width, e, batch, m, row_mod);
        let scale = &md[..c];
        let dy = &dy[to(r)..to(r) + c];
        let n = &n[r * c..(r + 1) * c];
        add_mod_grad(dmod, width, e, m, c, dy);
        // row_tmp = dy n (the scale gradient); 8 interleaved partial sums of dn and dn n.
        let (mut acc_dn, mut acc_dn_n) = ([0.0f32; 8], [0.0f32; 8]);
        let tmp = &mut row_tmp[..c];
        for (((t, dy), n), sc) in tmp
            .chunks_exact_mut(8)
            .zip(dy.chunks_exact(8))
            .zip(n.chunks_exact(8))
            .zip(scale.chunks_exact(8))
        {
            for i in 0..8 {
                t[i] = dy[i] * n[i];
                let dn = dy[i] * (1.0 + sc[i]);
                acc_dn[i] += dn;
                acc_dn_n[i] += dn * n[i];
            }
        }
        let (mut sum_dn, mut sum_dn_n) = (sum(&acc_dn), sum(&acc_dn_n));
        for i in c - c % 8..c {
            tmp[i] = dy[i] * n[i];
            let dn = dy[i] * (1.0 + scale[i]);
            sum_dn += dn;
            sum_dn_n += dn * n[i];
        }
        add_mod_grad(dmod, width, e, m, 0, tmp);
        let (mean_dn, mean_dn_n) = (sum_dn / c as f32, sum_dn_n / c as f32);
        let inv = rstd[r];
        for (((dx, &dy), &n), &sc) in dx.iter_mut().zip(dy).zip(n).zip(scale) {
            *dx += inv * (dy * (1.0 + sc) - mean_dn - n * mean_dn_n);
        }
    }
}

/// Backward of [`gate_add`] (`x_r += g_r o_r`): the residual gradient `dh` passes through
/// unchanged, `do_r = dh_r g_r` (written at `to(r)` of `dout`), and `dg_r = dh_r o_r` goes to
/// the gate part (offset `2C`) of `dmod`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn gate_backward(
    dh: &[f32],
    o: &[f32],
    mods: &[f32],
    prefix: &[f32],
    h: usize,
    c: usize,
    dmod: &mut [f32],
    dout: &mut [f32],
    to: impl Fn(usize) -> usize,
    row_mod: &mut [f32],
    row_tmp: &mut [f32],
) {
    let batch = prefix.len() / h;
    let width = mods.len() / (batch + 1);
    for (r, (dh, &m)) in dh.chunks_exact(c).zip(prefix).enumerate() {
        let e = r / h;
        let md = blend(mods, width, e, batch, m, row_mod);
        let gate = &md[2 * c..3 * c];
        let (o, dout) = (&o[to(r)..to(r) + c], &mut dout[to(r)..to(r) + c]);
        for ((((t, d), &dh), &o), &gt) in row_tmp.iter_mut().zip(dout).zip(dh).zip(o).zip(gate) {
            *d = dh * gt;
            *t = dh * o;
        }
        add_mod_grad(dmod, width, e, m, 2 * c, row_tmp);
    }
}

/// `out = silu(a) = a sigmoid(a)`.
#[inline(always)]
fn silu_into(a: &[f32], out: &mut [f32]) {
    for (o, &v) in out.iter_mut().zip(a) {
        *o = v / (1.0 + (-v).exp());
    }
}

/// `d *= silu'(a)`, `silu'(a) = sigmoid(a) (1 + a (1 - sigmoid(a)))`.
#[inline(always)]
fn silu_backward(a: &[f32], d: &mut [f32]) {
    for (d, &v) in d.iter_mut().zip(a) {
        let s = 1.0 / (1.0 + (-v).exp());
        *d *= s * (1.0 + v * (1.0 - s));
    }
}

/// `e^x` for `x <= 0` (clamped at -87), branch-free so loops over it vectorize: `x = k ln 2 + r`
/// (Cody-Waite, `|r| <= ln 2 / 2`), `e^x = 2^k p(r)` with the degree-6 Taylor polynomial
/// (relative error under 2e-7).
#[inline(always)]
fn exp_neg(x: f32) -> f32 {
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let x = x.max(-87.0);
    let k = (x * std::f32::consts::LOG2_E + 0.5).floor();
    let r = x - k * LN2_HI - k * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    // 2^k without a float-to-int conversion (which does not vectorize): in `k + 2^23 + 127`
    // (exact, as k is an integer in [-126, 0]) the low mantissa bits hold `k + 127`, and the
    // shift moves them into the exponent field (the higher bits shift out).
    p * f32::from_bits((k + 8_388_735.0).to_bits() << 23)
}

/// `g = gelu(u) = u (1 + erf(u / sqrt 2)) / 2` (the arithmetic of [`crate::fused`]'s GELU),
/// and `u` overwritten with the GELU derivative the backward needs,
/// `gelu'(u) = (1 + erf(u / sqrt 2)) / 2 + u exp(-u^2 / 2) / sqrt(2 pi)` (`Phi(u) + u phi(u)`,
/// the exact derivative, as burn's autodiff takes it), so the erf is evaluated once.
#[inline(always)]
fn gelu_forward(u: &mut [f32], g: &mut [f32]) {
    assert_eq!(u.len(), g.len(), "gelu buffers");
    const INV_SQRT_2PI: f32 = 0.398_942_3;
    for (g, u) in g.iter_mut().zip(u) {
        let x = *u;
        let cdf = 0.5 * (1.0 + erf(x * std::f32::consts::FRAC_1_SQRT_2));
        *g = x * cdf;
        *u = cdf + x * INV_SQRT_2PI * exp_neg(-0.5 * x * x);
    }
}

/// `d *= factor` elementwise (the chain rule through a saved derivative).
#[inline(always)]
fn mul_assign(d: &mut [f32], factor: &[f32]) {
    let d = &mut d[..factor.len()];
    d.iter_mut().zip(factor).for_each(|(d, f)| *d *= f);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bc::{BcTrainer, bc_loss};
    use burn::tensor::Distribution;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use crate::flow::busy_model;

    fn small_config() -> FlowConfig {
        let mut config = FlowConfig::new(5, 3, 8);
        config.channel_dim = 32;
        config.channel_hidden_dim = 48;
        config.token_hidden_dim = 12;
        config.num_blocks = 2;
        config
    }

    /// A batch with prefix lengths 0..=H (cycling) and some invalid (past-the-end) positions.
    fn batch(config: &FlowConfig, b: usize, seed: u64) -> BcBatch {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (h, a, o) = (config.horizon, config.action_dim, config.obs_dim);
        let normal = |rng: &mut ChaCha8Rng, n: usize| -> Vec<f32> {
            (0..n)
                .map(|_| rng.sample::<f32, _>(rand_distr::StandardNormal))
                .collect()
        };
        let obs = normal(&mut rng, b * o);
        let actions = normal(&mut rng, b * h * a);
        // Example e ends after h - (e % 3) positions.
        let valid = (0..b)
            .flat_map(|e| (0..h).map(move |t| if t + e % 3 < h { 1.0 } else { 0.0 }))
            .collect();
        let prefix_len = (0..b).map(|e| e % (h + 1)).collect();
        BcBatch {
            obs,
            actions,
            valid,
            prefix_len,
        }
    }

    /// `max |x - y| / max |y|`.
    fn rel_err(x: &[f32], y: &[f32]) -> f32 {
        assert_eq!(x.len(), y.len(), "compared buffers differ in size");
        let scale = y.iter().map(|v| v.abs()).fold(0.0f32, f32::max);
        let worst = x
            .iter()
            .zip(y)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        worst / scale.max(f32::MIN_POSITIVE)
    }

    /// The flat parameter values of a burn model in the trainer's order.
    fn model_values(model: &FlowModel) -> Vec<Vec<f32>> {
        let mut out = vec![];
        for l in linears(model) {
            out.push(values(l.weight.val()));
            if let Some(b) = &l.bias {
                out.push(values(b.val()));
            }
        }
        out
    }

    #[test]
    fn loss_and_gradients_match_burn_autodiff() {
        let device = Device::flex().autodiff();
        let config = small_config();
        let model = busy_model(&config, &device);
        let bc = BcConfig::default();
        // 67 examples: the token MLP runs in two column chunks (64 and 3 examples).
        let batch = batch(&config, 67, 3);
        let (h, a) = (config.horizon, config.action_dim);
        assert!(batch.valid.contains(&0.0) && batch.prefix_len.contains(&h));
        assert_eq!(column_chunks(67, config.channel_dim).count(), 2);

        let mut rng = ChaCha8Rng::seed_from_u64(17);
        let loss = bc_loss(&model, &batch, h, a, &bc, &mut rng, &device);
        let burn_loss = loss.clone().into_scalar::<f32>();
        let grads = loss.backward();
        let mut expected = vec![];
        for l in linears(&model) {
            expected.push(values(l.weight.grad(&grads).expect("weight gradient")));
            if let Some(b) = &l.bias {
                expected.push(values(b.grad(&grads).expect("bias gradient")));
            }
        }

        let mut trainer = FlowTrainer::new(&model, bc);
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        let ours = trainer.loss_and_grads(&batch, h, a, &mut rng);
        assert!(
            (ours - burn_loss).abs() <= 1e-5 * burn_loss.abs(),
            "loss: ours {ours}, burn {burn_loss}"
        );
        assert_eq!(expected.len(), trainer.tensors.len(), "parameter count");
        let mut worst = 0.0f32;
        for (i, e) in expected.iter().enumerate() {
            let scale = e.iter().map(|v| v.abs()).fold(0.0f32, f32::max);
            assert!(
                scale > 1e-6,
                "parameter {i}: a gradient of real size ({scale})"
            );
            let err = rel_err(trainer.grad(i), e);
            worst = worst.max(err);
            assert!(
                err < 1e-4,
                "parameter {i} ({} values): max |ours - burn| / max |burn| = {err}",
                e.len()
            );
        }
        eprintln!("loss ours {ours} burn {burn_loss}; worst relative gradient error {worst:e}");
    }

    #[test]
    fn trainer_steps_match_bc_trainer() {
        let device = Device::flex().autodiff();
        let config = small_config();
        let model = busy_model(&config, &device);
        let bc = BcConfig {
            learning_rate: 1e-3,
            // Large enough that the decay moves weights by more than the tolerance below.
            weight_decay: 0.5,
            // Small enough that most parameters' gradients are clipped (asserted below).
            grad_clip: 0.01,
            warmup_steps: 4,
            ..BcConfig::default()
        };
        let (h, a) = (config.horizon, config.action_dim);
        let mut trainer = FlowTrainer::new(&model, bc.clone());
        let mut burn_trainer = BcTrainer::new(bc);
        let mut burn_model = model;
        let mut rng_ours = ChaCha8Rng::seed_from_u64(5);
        let mut rng_burn = ChaCha8Rng::seed_from_u64(5);
        for step in 0..3 {
            let batch = batch(&config, 9, 100 + step);
            assert_eq!(trainer.learning_rate(), burn_trainer.learning_rate());
            let lr = trainer.learning_rate();
            let ours = trainer.step(&batch, h, a, &mut rng_ours);
            let clipped = trainer
                .tensors
                .iter()
                .filter(|r| {
                    let g = &trainer.grads[(*r).clone()];
                    g.iter().map(|v| v * v).sum::<f32>().sqrt() > trainer.config.grad_clip
                })
                .count();
            assert!(
                2 * clipped > trainer.tensors.len(),
                "step {step}: clipping active on {clipped} of {} parameters",
                trainer.tensors.len()
            );
            let (next, theirs) = burn_trainer.step(burn_model, &batch, h, a, &mut rng_burn);
            burn_model = next;
            assert!(
                (ours - theirs).abs() <= 1e-5 * theirs.abs(),
                "step {step}: loss ours {ours}, burn {theirs}"
            );
            // Each AdamW step moves a weight by about lr (1e-3 here).
            let burn_values = model_values(&burn_model);
            let mut worst = 0.0f32;
            for (i, e) in burn_values.iter().enumerate() {
                let got = &trainer.params[trainer.tensors[i].clone()];
                for (x, y) in got.iter().zip(e) {
                    worst = worst.max((x - y).abs());
                }
            }
            eprintln!("step {step}: lr {lr}, max |ours - burn| over the weights {worst:e}");
            assert!(
                worst < 1e-2 * lr as f32,
                "step {step}: max |ours - burn| over the weights = {worst} (lr {lr})"
            );
        }
        assert_eq!(trainer.steps, 3);
        assert_eq!(burn_trainer.steps, 3);
    }

    #[test]
    fn model_round_trip_is_exact() {
        let device = Device::flex().autodiff();
        let config = small_config();
        let model = busy_model(&config, &device);
        let trainer = FlowTrainer::new(&model, BcConfig::default());
        assert_eq!(trainer.flow_config(), &config);
        let original = model_values(&model);
        let written = trainer.write_to(busy_model(&config, &device));
        assert_eq!(model_values(&written), original, "write_to");
        let fresh = trainer.to_model(&Device::flex());
        assert_eq!(model_values(&fresh), original, "to_model");
        // The written model still trains in burn: its parameters require gradients.
        let x = Tensor::<3>::random([2, 8, 3], Distribution::Normal(0.0, 1.0), &device);
        let obs = Tensor::<2>::random([2, 5], Distribution::Normal(0.0, 1.0), &device);
        let v = written.forward(
            written.encode_obs(obs),
            x,
            Tensor::<1>::full([2], 0.5, &device),
            Tensor::<3>::zeros([2, 8, 1], &device),
        );
        let grads = v.sum().backward();
        for l in linears(&written) {
            assert!(l.weight.grad(&grads).is_some(), "the written weights train");
        }
    }

    #[test]
    fn gelu_and_its_derivative_match_burn() {
        let device = Device::flex().autodiff();
        let us: Vec<f32> = (-700..=700).map(|i| i as f32 * 0.01).collect();
        let n = us.len();
        let x = Tensor::<1>::from_data(TensorData::new(us.clone(), [n]), &device).require_grad();
        let grads = burn::tensor::activation::gelu(x.clone()).sum().backward();
        let expected = values(x.grad(&grads).expect("gradient"));
        let expected_gelu = values(burn::tensor::activation::gelu(x.clone().inner()));
        let (mut d, mut g) = (us.clone(), vec![0.0; n]);
        gelu_forward(&mut d, &mut g);
        let worst_gelu = g
            .iter()
            .zip(&expected_gelu)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst_gelu < 1e-6, "max |gelu - burn's| = {worst_gelu}");
        let worst = d
            .iter()
            .zip(&expected)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-6, "max |gelu' - burn's| = {worst}");
        for i in 0..870 {
            let x = -(i as f32) * 0.1;
            let rel = (exp_neg(x) / x.exp() - 1.0).abs();
            assert!(rel < 3e-7, "exp({x}): relative error {rel}");
        }
    }

    /// Nanoseconds this thread has been on a CPU (`/proc/thread-self/schedstat`), so the timing
    /// below is not inflated by other processes on the shared machine.
    fn thread_cpu_ns() -> Option<u64> {
        let stat = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
        stat.split_whitespace().next()?.parse().ok()
    }

    /// Milliseconds per BC step at the ball-balancing sizes (obs 18, action 7, horizon 16, the
    /// default mixer), batch 64: this trainer against `BcTrainer::step`, wall clock and this
    /// thread's CPU time (the latter only meaningful single-threaded). Run with
    /// `RAYON_NUM_THREADS=1 cargo test --release -p rtexpo-nets bc_step_timing -- --ignored
    /// --nocapture`.
    #[test]
    #[ignore]
    fn bc_step_timing() {
        let device = Device::flex().autodiff();
        let config = FlowConfig::new(18, 7, 16);
        let model = config.init(&device);
        let batch = batch(&config, 64, 1);
        let (h, a) = (config.horizon, config.action_dim);
        let mut trainer = FlowTrainer::new(&model, BcConfig::default());
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let time = |n: usize, f: &mut dyn FnMut()| {
            f();
            let (start, cpu) = (std::time::Instant::now(), thread_cpu_ns());
            for _ in 0..n {
                f();
            }
            let wall = start.elapsed().as_secs_f64() * 1e3 / n as f64;
            let cpu = cpu
                .zip(thread_cpu_ns())
                .map(|(a, b)| (b - a) as f64 * 1e-6 / n as f64);
            (wall, cpu.unwrap_or(f64::NAN))
        };
        let steps: usize = std::env::var("BC_TIMING_STEPS")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(20);
        let (ours, ours_cpu) = time(steps, &mut || {
            trainer.step(&batch, h, a, &mut rng);
        });
        println!("flow_train: {ours:.1} ms/step wall, {ours_cpu:.1} ms/step thread CPU");
        let mut burn_trainer = BcTrainer::new(BcConfig::default());
        let mut burn_model = Some(model);
        let (theirs, theirs_cpu) = time(steps.div_ceil(4), &mut || {
            let m = burn_model.take().unwrap();
            let (m, _) = burn_trainer.step(m, &batch, h, a, &mut rng);
            burn_model = Some(m);
        });
        println!("burn BcTrainer: {theirs:.1} ms/step wall, {theirs_cpu:.1} ms/step thread CPU");
        println!(
            "BC step, batch 64, ball-balancing sizes, {} rayon threads: speedup {:.2}x wall, \
             {:.2}x CPU",
            rayon_threads(),
            theirs / ours,
            theirs_cpu / ours_cpu
        );
    }

    fn rayon_threads() -> String {
        std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "default".into())
    }
}
