//! The flow-matching action-chunk model: the MLP-mixer of the RTC Kinetix benchmark.
//!
//! Input: a (normalized) policy observation and a noisy chunk `A^tau` of `H` actions, each token
//! with its own flow time (prefix tokens are clean at `tau = 1`, the postfix shares the example's
//! `tau`). Output: the velocity `v`, regressed onto `eps - A` (paper, eq. BC).
//!
//! Blocks: token-mixing MLP (H -> token_hidden -> H) and channel-mixing MLP (C -> hidden -> C),
//! each after a parameter-free LayerNorm modulated by adaLN-zero (scale, shift, gate from the
//! time embedding; zero-initialized so every block starts as the identity).

use burn::nn::{Initializer, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::{gelu, silu};
use serde::{Deserialize, Serialize};

/// Sizes of the flow model. The defaults are the RTC Kinetix benchmark's mixer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FlowConfig {
    /// Size of the policy observation.
    pub obs_dim: usize,
    /// Size of one action.
    pub action_dim: usize,
    /// Chunk length H (tokens).
    pub horizon: usize,
    /// Channel width of every token.
    #[serde(default = "defaults::channel_dim")]
    pub channel_dim: usize,
    /// Hidden width of the channel-mixing MLP.
    #[serde(default = "defaults::channel_hidden_dim")]
    pub channel_hidden_dim: usize,
    /// Hidden width of the token-mixing MLP.
    #[serde(default = "defaults::token_hidden_dim")]
    pub token_hidden_dim: usize,
    /// Number of mixer blocks.
    #[serde(default = "defaults::num_blocks")]
    pub num_blocks: usize,
}

mod defaults {
    pub fn channel_dim() -> usize {
        256
    }
    pub fn channel_hidden_dim() -> usize {
        512
    }
    pub fn token_hidden_dim() -> usize {
        64
    }
    pub fn num_blocks() -> usize {
        4
    }
}

impl FlowConfig {
    /// The benchmark's sizes for a task with these dimensions.
    pub fn new(obs_dim: usize, action_dim: usize, horizon: usize) -> Self {
        Self {
            obs_dim,
            action_dim,
            horizon,
            channel_dim: defaults::channel_dim(),
            channel_hidden_dim: defaults::channel_hidden_dim(),
            token_hidden_dim: defaults::token_hidden_dim(),
            num_blocks: defaults::num_blocks(),
        }
    }

    /// Checks the sizes make a model.
    pub fn validate(&self) -> anyhow::Result<()> {
        let fields = [
            ("obs_dim", self.obs_dim),
            ("action_dim", self.action_dim),
            ("horizon", self.horizon),
            ("channel_dim", self.channel_dim),
            ("channel_hidden_dim", self.channel_hidden_dim),
            ("token_hidden_dim", self.token_hidden_dim),
            ("num_blocks", self.num_blocks),
        ];
        for (name, value) in fields {
            anyhow::ensure!(value > 0, "model config: {name} must be > 0");
        }
        anyhow::ensure!(
            self.channel_dim.is_multiple_of(2),
            "model config: channel_dim must be even (sin/cos time embedding)"
        );
        Ok(())
    }

    pub fn init(&self, device: &Device) -> FlowModel {
        let c = self.channel_dim;
        let linear = |i, o| LinearConfig::new(i, o).init(device);
        let zero = |i, o| {
            LinearConfig::new(i, o)
                .with_initializer(Initializer::Zeros)
                .init(device)
        };
        let blocks = (0..self.num_blocks)
            .map(|_| MixerBlock {
                token_in: linear(self.horizon, self.token_hidden_dim),
                token_out: linear(self.token_hidden_dim, self.horizon),
                channel_in: linear(c, self.channel_hidden_dim),
                channel_out: linear(self.channel_hidden_dim, c),
                adaln_token: zero(c, 3 * c),
                adaln_channel: zero(c, 3 * c),
            })
            .collect();
        FlowModel {
            action_proj: linear(self.action_dim, c),
            obs_proj: LinearConfig::new(self.obs_dim, c)
                .with_bias(false)
                .init(device),
            time_in: linear(c, c),
            time_out: linear(c, c),
            blocks,
            final_adaln: zero(c, 2 * c),
            out_proj: linear(c, self.action_dim),
        }
    }
}

/// One mixer block.
#[derive(Module, Debug)]
pub struct MixerBlock {
    pub(crate) token_in: Linear,
    pub(crate) token_out: Linear,
    pub(crate) channel_in: Linear,
    pub(crate) channel_out: Linear,
    /// adaLN-zero modulation (scale, shift, gate) of the token-mixing branch.
    pub(crate) adaln_token: Linear,
    /// adaLN-zero modulation of the channel-mixing branch.
    pub(crate) adaln_channel: Linear,
}

/// The flow model. See the module docs.
#[derive(Module, Debug)]
pub struct FlowModel {
    /// The noisy action's share of the input projection (concat(action, obs) -> C, split).
    pub(crate) action_proj: Linear,
    /// The observation's share: computed once per observation, shared by candidates and steps.
    pub(crate) obs_proj: Linear,
    pub(crate) time_in: Linear,
    pub(crate) time_out: Linear,
    pub(crate) blocks: Vec<MixerBlock>,
    pub(crate) final_adaln: Linear,
    pub(crate) out_proj: Linear,
}

/// Time conditioning of a batch: one embedding for the postfix time `tau` of every example and
/// one for the clean prefix (`tau = 1`), blended per token by the prefix mask. Per-token time
/// takes only these two values, so the adaLN layers run on `[B, 1, C]` instead of `[B, H, C]`.
struct TimeCond {
    /// `[B, 1, C]`: embedding of each example's `tau`.
    postfix: Tensor<3>,
    /// `[1, 1, C]`: embedding of `tau = 1`.
    prefix: Tensor<3>,
    /// `[B, H, 1]`: 1 on prefix tokens.
    mask: Tensor<3>,
}

impl TimeCond {
    /// Applies an adaLN linear layer and splits its output in `parts` per-token tensors
    /// `[B, H, C]`.
    fn modulation(&self, layer: &Linear, parts: usize) -> Vec<Tensor<3>> {
        let post = layer.forward(self.postfix.clone());
        let pre = layer.forward(self.prefix.clone());
        // m * pre + (1 - m) * post == post + m * (pre - post)
        let blended = post.clone() + self.mask.clone() * (pre - post);
        blended.chunk(parts, 2)
    }
}

/// Sinusoidal embedding of flow times `t: [B]` into `dim` channels (periods 4e-3 .. 4).
pub fn time_embedding(t: Tensor<1>, dim: usize) -> Tensor<2> {
    let device = t.device();
    let freqs = time_frequencies(dim);
    let half = freqs.len();
    let freqs = Tensor::<1>::from_data(TensorData::new(freqs, [half]), &device).unsqueeze_dim(0);
    let arg = t.unsqueeze_dim(1) * freqs; // [B, half]
    Tensor::cat(vec![arg.clone().sin(), arg.cos()], 1)
}

/// The `dim / 2` angular frequencies of [`time_embedding`].
pub(crate) fn time_frequencies(dim: usize) -> Vec<f32> {
    let half = dim / 2;
    let (min_period, max_period) = (4e-3f32, 4.0f32);
    (0..half)
        .map(|i| {
            let fraction = if half > 1 {
                i as f32 / (half - 1) as f32
            } else {
                0.0
            };
            let period = min_period * (max_period / min_period).powf(fraction);
            2.0 * std::f32::consts::PI / period
        })
        .collect()
}

/// Epsilon of the parameter-free LayerNorm.
pub(crate) const LAYER_NORM_EPS: f32 = 1e-6;

/// LayerNorm over the last dimension without learned scale or bias.
fn layer_norm(x: Tensor<3>) -> Tensor<3> {
    let (var, mean) = x.clone().var_mean_bias(2);
    (x - mean) / var.add_scalar(LAYER_NORM_EPS).sqrt()
}

impl FlowModel {
    /// Projects normalized observations `[B, O]` to their token contribution `[B, 1, C]`.
    /// Computed once per observation and reused for every candidate and Euler step.
    pub fn encode_obs(&self, obs: Tensor<2>) -> Tensor<3> {
        self.obs_proj.forward(obs).unsqueeze_dim(1)
    }

    fn time_mlp(&self, t: Tensor<1>) -> Tensor<2> {
        let c = self.time_in.weight.dims()[0];
        let emb = time_embedding(t, c);
        silu(self.time_out.forward(silu(self.time_in.forward(emb))))
    }

    /// The velocity field.
    ///
    /// - `obs_emb`: `[B, 1, C]` from [`Self::encode_obs`] (rows may repeat across candidates).
    /// - `x`: `[B, H, A]`, the noisy chunk (prefix tokens already clean).
    /// - `tau`: `[B]`, the postfix flow time of each example.
    /// - `prefix_mask`: `[B, H, 1]`, 1 on prefix tokens (their flow time is 1).
    ///
    /// Returns `v: [B, H, A]`, the model's estimate of `eps - A`.
    pub fn forward(
        &self,
        obs_emb: Tensor<3>,
        x: Tensor<3>,
        tau: Tensor<1>,
        prefix_mask: Tensor<3>,
    ) -> Tensor<3> {
        let device = x.device();
        let cond = TimeCond {
            postfix: self.time_mlp(tau).unsqueeze_dim(1),
            prefix: self
                .time_mlp(Tensor::<1>::ones([1], &device))
                .unsqueeze_dim(1),
            mask: prefix_mask,
        };
        let [b, h, a] = x.dims();
        let c = self.time_in.weight.dims()[0];
        let mut h = self
            .action_proj
            .forward(x.reshape([b * h, a]))
            .reshape([b, h, c])
            + obs_emb;
        for block in &self.blocks {
            h = block.forward(h, &cond);
        }
        let [scale, shift]: [Tensor<3>; 2] = cond
            .modulation(&self.final_adaln, 2)
            .try_into()
            .expect("two parts");
        let y = layer_norm(h) * scale.add_scalar(1.0) + shift;
        let [b, h, c] = y.dims();
        self.out_proj
            .forward(y.reshape([b * h, c]))
            .reshape([b, h, a])
    }
}

impl MixerBlock {
    fn forward(&self, x: Tensor<3>, cond: &TimeCond) -> Tensor<3> {
        let [scale1, shift1, gate1]: [Tensor<3>; 3] = cond
            .modulation(&self.adaln_token, 3)
            .try_into()
            .expect("three parts");
        let [scale2, shift2, gate2]: [Tensor<3>; 3] = cond
            .modulation(&self.adaln_channel, 3)
            .try_into()
            .expect("three parts");
        // Token mixing: MLP across the H tokens of every channel.
        let [b, h, c] = x.dims();
        let y = layer_norm(x.clone()) * scale1.add_scalar(1.0) + shift1;
        let y = y.swap_dims(1, 2).reshape([b * c, h]);
        let y = self.token_out.forward(gelu(self.token_in.forward(y)));
        let x = x + gate1 * y.reshape([b, c, h]).swap_dims(1, 2);
        // Channel mixing: MLP across the C channels of every token.
        let y = layer_norm(x.clone()) * scale2.add_scalar(1.0) + shift2;
        let y = y.reshape([b * h, c]);
        let y = self.channel_out.forward(gelu(self.channel_in.forward(y)));
        x + gate2 * y.reshape([b, h, c])
    }
}

/// A model whose adaLN layers are not zero, so every block and modulation is exercised (the
/// tests of the plain-buffer forward and backward).
#[cfg(test)]
pub(crate) fn busy_model(config: &FlowConfig, device: &Device) -> FlowModel {
    let mut model = config.init(device);
    let c = config.channel_dim;
    for block in &mut model.blocks {
        block.adaln_token = LinearConfig::new(c, 3 * c).init(device);
        block.adaln_channel = LinearConfig::new(c, 3 * c).init(device);
    }
    model.final_adaln = LinearConfig::new(c, 2 * c).init(device);
    model
}
