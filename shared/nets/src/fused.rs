//! The flow model's forward pass for sampling, on plain `f32` buffers.
//!
//! The same network and weights as [`FlowModel::forward`], without autodiff and with the
//! elementwise work fused into single passes: LayerNorm with its adaLN modulation, bias with
//! GELU (a vectorizable rational erf, within 5e-7 of libm's), gate with residual. The token-mixing
//! MLP multiplies each example's `[H, C]` tokens from the left, so nothing is transposed. The
//! matmuls go to `gemm`, the kernel burn's CPU backend calls, on the calling thread: the caller
//! spreads a batch over threads by splitting its examples (every example is independent), which
//! keeps each product large and needs no synchronization between Euler steps.
//!
//! What does not change between Euler steps or candidates is done once: the weights are copied
//! when a policy's weights are set (and kept until they change), the time conditioning (adaLN
//! modulations) of every Euler step's flow time is computed with them, and an observation's
//! embedding is shared by its candidates. A forward pass allocates nothing once its [`Scratch`]
//! has grown to the batch.
//!
//! [`BasePolicy::sample`](crate::BasePolicy::sample) integrates with this forward; training and
//! guided sampling, which need gradients, use the burn model. The tests pin both to the same
//! velocities.

use burn::nn::Linear;
use burn::prelude::*;

use crate::flow::{FlowModel, LAYER_NORM_EPS, MixerBlock, time_frequencies};
use crate::matmul::{Operand, matmul};

/// A dense layer's weights: `y = x W + b`, `W` row-major `[inputs, outputs]` as burn stores it.
struct Dense {
    w: Vec<f32>,
    b: Vec<f32>,
    inputs: usize,
    outputs: usize,
}

pub(crate) fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.try_into_vec_as::<f32>().expect("f32 weights")
}

impl Dense {
    fn new(layer: &Linear) -> Self {
        let [inputs, outputs] = layer.weight.dims();
        Self {
            w: values(layer.weight.val()),
            b: match &layer.bias {
                Some(b) => values(b.val()),
                None => vec![0.0; outputs],
            },
            inputs,
            outputs,
        }
    }

    /// `out[r] = x[r] W + b` for every row of `x`.
    fn forward(&self, x: &[f32], out: &mut [f32]) {
        self.matmul(x, out);
        let rows = x.len() / self.inputs;
        for row in out[..rows * self.outputs].chunks_exact_mut(self.outputs) {
            row.iter_mut().zip(&self.b).for_each(|(v, b)| *v += b);
        }
    }

    /// `out[r] = x[r] W` (without the bias: the pass after it adds [`Self::b`]).
    fn matmul(&self, x: &[f32], out: &mut [f32]) {
        let rows = x.len() / self.inputs;
        let (k, n) = (self.inputs, self.outputs);
        matmul(
            &mut out[..rows * n],
            n,
            Operand::new(x, rows, k, k, 1),
            Operand::new(&self.w, k, n, n, 1),
            false,
        );
    }

    /// The layer's weights applied to the columns of `x: [inputs, cols]`, without the bias:
    /// `out[o, j] = sum_i W[i, o] x[i, j]`, so `out: [outputs, cols]`.
    fn matmul_left(&self, x: &[f32], cols: usize, out: &mut [f32]) {
        let (k, m) = (self.inputs, self.outputs);
        matmul(
            &mut out[..m * cols],
            cols,
            Operand::new(&self.w, m, k, 1, m),
            Operand::new(x, k, cols, cols, 1),
            false,
        );
    }
}

/// `erf(x)` as an odd rational function on `[-4, 4]` (`|erf(4)| = 1` in f32), within 5e-7 of
/// libm's `erff`. Branch-free, so loops over it vectorize; `FMA` evaluates the polynomials
/// with fused multiply-adds (for code compiled with the `fma` target feature).
#[inline(always)]
pub(crate) fn erf_with<const FMA: bool>(x: f32) -> f32 {
    const P: [f32; 7] = [
        -1.609_603_3e-2,
        -2.954_6e-3,
        -7.349_906_3e-4,
        -5.692_506_4e-5,
        -2.101_024e-6,
        2.770_681_4e-8,
        -2.726_142_3e-10,
    ];
    const Q: [f32; 5] = [
        -1.426_474e-2,
        -7.373_329e-3,
        -1.682_827e-3,
        -2.133_740_6e-4,
        -1.456_607_2e-5,
    ];
    let madd = |a: f32, b: f32, c: f32| if FMA { a.mul_add(b, c) } else { a * b + c };
    let x = x.clamp(-4.0, 4.0);
    let x2 = x * x;
    let p = P.iter().rev().fold(0.0, |acc, &c| madd(acc, x2, c));
    let q = Q.iter().rev().fold(0.0, |acc, &c| madd(acc, x2, c));
    x * p / q
}

/// [`erf_with`] without fused multiply-adds.
pub(crate) fn erf(x: f32) -> f32 {
    erf_with::<false>(x)
}

/// Where an elementwise pass takes the bias of the matmul before it (the matmuls write
/// `x W` only, so the output is not filled with the bias first and read back).
#[derive(Clone, Copy)]
enum Bias<'a> {
    /// One value per column: the rows are `[.., len]` rows of a row-major output.
    Cols(&'a [f32]),
    /// One value per row of `cols` values (the matmuls from the left).
    Rows(&'a [f32], usize),
}

/// Exact GELU of `x + bias`, `v (1 + erf(v / sqrt 2)) / 2`, in place; 16 lanes wide where the
/// CPU has AVX-512, 8 where it has AVX2, with fused multiply-adds on both (the same value in
/// every lane either way: the arithmetic per element does not change).
fn bias_gelu(x: &mut [f32], bias: Bias) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::is_x86_feature_detected as has;
        if has!("avx512f") && has!("avx2") && has!("fma") {
            // SAFETY: the CPU supports AVX-512F, AVX2 and FMA.
            return unsafe { bias_gelu_avx512(x, bias) };
        }
        if has!("avx2") && has!("fma") {
            // SAFETY: the CPU supports AVX2 and FMA.
            return unsafe { bias_gelu_avx2(x, bias) };
        }
    }
    bias_gelu_with::<false>(x, bias)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
fn bias_gelu_avx512(x: &mut [f32], bias: Bias) {
    bias_gelu_with::<true>(x, bias)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn bias_gelu_avx2(x: &mut [f32], bias: Bias) {
    bias_gelu_with::<true>(x, bias)
}

#[inline(always)]
fn bias_gelu_with<const FMA: bool>(x: &mut [f32], bias: Bias) {
    let gelu = |v: f32| v * (erf_with::<FMA>(v * std::f32::consts::FRAC_1_SQRT_2) + 1.0) * 0.5;
    // 32 values at a time: four independent 8-lane polynomial chains in flight, so the FMA
    // latency of one is hidden behind the others.
    const UNROLL: usize = 32;
    match bias {
        Bias::Cols(b) => {
            for row in x.chunks_exact_mut(b.len()) {
                let mut vs = row.chunks_exact_mut(UNROLL);
                let mut bs = b.chunks_exact(UNROLL);
                for (v, b) in (&mut vs).zip(&mut bs) {
                    for (v, b) in v.iter_mut().zip(b) {
                        *v = gelu(*v + b);
                    }
                }
                let (v, b) = (vs.into_remainder(), bs.remainder());
                v.iter_mut().zip(b).for_each(|(v, b)| *v = gelu(*v + b));
            }
        }
        Bias::Rows(b, cols) => {
            for (row, &b) in x.chunks_exact_mut(cols).zip(b) {
                let mut vs = row.chunks_exact_mut(UNROLL);
                for v in &mut vs {
                    for v in v.iter_mut() {
                        *v = gelu(*v + b);
                    }
                }
                vs.into_remainder()
                    .iter_mut()
                    .for_each(|v| *v = gelu(*v + b));
            }
        }
    }
}

/// `sum_i f(row_i)` in 8 lanes, so the loop vectorizes (a plain f32 sum is kept in order).
#[inline(always)]
fn lanes_sum(row: &[f32], f: impl Fn(f32) -> f32) -> f32 {
    let mut acc = [0f32; 8];
    let chunks = row.chunks_exact(8);
    let tail: f32 = chunks.remainder().iter().map(|&v| f(v)).sum();
    for c in chunks {
        for (a, &v) in acc.iter_mut().zip(c) {
            *a += f(v);
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// Mean and `1 / sqrt(var + eps)` of a row.
#[inline(always)]
fn mean_inv_std(row: &[f32]) -> (f32, f32) {
    let n = row.len() as f32;
    let mean = lanes_sum(row, |v| v) / n;
    let var = lanes_sum(row, |v| (v - mean) * (v - mean)) / n;
    (mean, 1.0 / (var + LAYER_NORM_EPS).sqrt())
}

fn silu(x: &mut [f32]) {
    for v in x {
        *v /= 1.0 + (-*v).exp();
    }
}

/// The adaLN outputs of one flow time: per block (token branch, channel branch), each
/// `[scale, shift, gate]` of `C` values, and the final `[scale, shift]`.
struct Modulation {
    blocks: Vec<(Vec<f32>, Vec<f32>)>,
    last: Vec<f32>,
}

struct Block {
    token_in: Dense,
    token_out: Dense,
    channel_in: Dense,
    channel_out: Dense,
    adaln_token: Dense,
    adaln_channel: Dense,
}

impl Block {
    fn new(block: &MixerBlock) -> Self {
        Self {
            token_in: Dense::new(&block.token_in),
            token_out: Dense::new(&block.token_out),
            channel_in: Dense::new(&block.channel_in),
            channel_out: Dense::new(&block.channel_out),
            adaln_token: Dense::new(&block.adaln_token),
            adaln_channel: Dense::new(&block.adaln_channel),
        }
    }
}

/// Buffers of one forward pass, reused across Euler steps (one per thread).
#[derive(Default)]
pub struct Scratch {
    h: Vec<f32>,
    y: Vec<f32>,
    hidden: Vec<f32>,
    token: Vec<f32>,
    /// One token's blended modulation (only for a prefix mask strictly between 0 and 1).
    blend: Vec<f32>,
}

/// The flow model's weights laid out for [`FusedFlow::velocity`].
pub struct FusedFlow {
    channels: usize,
    horizon: usize,
    action_dim: usize,
    freqs: Vec<f32>,
    action_proj: Dense,
    obs_proj: Dense,
    time_in: Dense,
    time_out: Dense,
    blocks: Vec<Block>,
    final_adaln: Dense,
    out_proj: Dense,
    /// The modulation of prefix tokens (flow time 1), the same at every step.
    prefix: Modulation,
    /// The modulations of the flow times given to [`Self::new`] (the Euler steps' times).
    steps: Vec<(f32, Modulation)>,
}

impl FusedFlow {
    /// Copies the model's current weights and computes the time conditioning of the flow times
    /// `taus` (other times are computed when asked for).
    pub fn new(model: &FlowModel, taus: &[f32]) -> Self {
        let [action_dim, channels] = model.action_proj.weight.dims();
        let [horizon, _] = model.blocks[0].token_in.weight.dims();
        let mut fused = Self {
            channels,
            horizon,
            action_dim,
            freqs: time_frequencies(channels),
            action_proj: Dense::new(&model.action_proj),
            obs_proj: Dense::new(&model.obs_proj),
            time_in: Dense::new(&model.time_in),
            time_out: Dense::new(&model.time_out),
            blocks: model.blocks.iter().map(Block::new).collect(),
            final_adaln: Dense::new(&model.final_adaln),
            out_proj: Dense::new(&model.out_proj),
            prefix: Modulation {
                blocks: vec![],
                last: vec![],
            },
            steps: Vec::new(),
        };
        fused.prefix = fused.modulation(1.0);
        fused.steps = taus.iter().map(|&t| (t, fused.modulation(t))).collect();
        fused
    }

    pub fn channels(&self) -> usize {
        self.channels
    }

    /// Observation embeddings `[R, C]` of normalized observations `[R, O]`.
    pub fn encode_obs(&self, obs: &[f32]) -> Vec<f32> {
        let rows = obs.len() / self.obs_proj.inputs;
        let mut out = vec![0.0; rows * self.channels];
        self.obs_proj.forward(obs, &mut out);
        out
    }

    fn modulation(&self, tau: f32) -> Modulation {
        let c = self.channels;
        let half = c / 2;
        let mut emb = vec![0.0; c];
        for (i, f) in self.freqs.iter().enumerate() {
            let arg = tau * f;
            emb[i] = arg.sin();
            emb[half + i] = arg.cos();
        }
        let mut t = vec![0.0; c];
        self.time_in.forward(&emb, &mut t);
        silu(&mut t);
        self.time_out.forward(&t, &mut emb);
        silu(&mut emb);
        let apply = |layer: &Dense| {
            let mut out = vec![0.0; layer.outputs];
            layer.forward(&emb, &mut out);
            out
        };
        Modulation {
            blocks: self
                .blocks
                .iter()
                .map(|b| (apply(&b.adaln_token), apply(&b.adaln_channel)))
                .collect(),
            last: apply(&self.final_adaln),
        }
    }

    /// The velocity `v: [B, H, A]` at postfix flow time `tau` (the same for every example),
    /// written into `v`.
    ///
    /// - `obs_emb`: `[B, C]` from [`Self::encode_obs`] (rows may repeat across candidates).
    /// - `x`: `[B, H, A]`, the noisy chunk (prefix tokens already clean).
    /// - `prefix_mask`: `[B, H]`, 1 on prefix tokens (their flow time is 1).
    pub fn velocity(
        &self,
        obs_emb: &[f32],
        x: &[f32],
        tau: f32,
        prefix_mask: &[f32],
        s: &mut Scratch,
        v: &mut [f32],
    ) {
        let (c, h) = (self.channels, self.horizon);
        let rows = prefix_mask.len();
        let batch = rows / h;
        assert_eq!(x.len(), rows * self.action_dim, "chunk size");
        assert_eq!(v.len(), rows * self.action_dim, "velocity size");
        assert_eq!(obs_emb.len(), batch * c, "observation embedding size");
        let computed;
        let post = match self.steps.iter().find(|(t, _)| *t == tau) {
            Some((_, m)) => m,
            None => {
                computed = self.modulation(tau);
                &computed
            }
        };
        s.blend.resize(3 * c, 0.0);
        s.h.resize(rows * c, 0.0);
        s.y.resize(rows * c, 0.0);
        s.hidden
            .resize(rows * self.blocks[0].channel_in.outputs, 0.0);
        s.token
            .resize(self.blocks[0].token_in.outputs * batch * c, 0.0);

        self.action_proj.forward(x, &mut s.h);
        for (tokens, emb) in s.h.chunks_exact_mut(h * c).zip(obs_emb.chunks_exact(c)) {
            for row in tokens.chunks_exact_mut(c) {
                row.iter_mut().zip(emb).for_each(|(v, e)| *v += e);
            }
        }
        let m = Blend {
            mask: prefix_mask,
            channels: c,
            horizon: h,
        };
        for (i, block) in self.blocks.iter().enumerate() {
            let (post_token, post_channel) = &post.blocks[i];
            let (pre_token, pre_channel) = &self.prefix.blocks[i];
            // Token mixing: the normalized tokens are written token-major, `[H, B C]`, so the MLP
            // across tokens is two matmuls from the left over all examples at once:
            // `[T, B C] = W_in^T [H, B C]`, then `[H, B C] = W_out^T [T, B C]`.
            let token_major = |r: usize| (r % h) * batch + r / h;
            let b = &mut s.blend;
            m.norm_modulate(&s.h, post_token, pre_token, &mut s.y, token_major, b);
            let bc = batch * c;
            block.token_in.matmul_left(&s.y, bc, &mut s.token);
            bias_gelu(&mut s.token, Bias::Rows(&block.token_in.b, bc));
            block.token_out.matmul_left(&s.token, bc, &mut s.y);
            let bias = GateBias::Token(&block.token_out.b);
            m.gate_add(&mut s.h, &s.y, post_token, pre_token, token_major, bias, b);
            // Channel mixing: one [B H, C] x [C, hidden] x [hidden, C] MLP.
            m.norm_modulate(&s.h, post_channel, pre_channel, &mut s.y, same_row, b);
            block.channel_in.matmul(&s.y, &mut s.hidden);
            bias_gelu(&mut s.hidden, Bias::Cols(&block.channel_in.b));
            block.channel_out.matmul(&s.hidden, &mut s.y);
            let bias = GateBias::Channel(&block.channel_out.b);
            m.gate_add(&mut s.h, &s.y, post_channel, pre_channel, same_row, bias, b);
        }
        let b = &mut s.blend;
        m.norm_modulate(&s.h, &post.last, &self.prefix.last, &mut s.y, same_row, b);
        self.out_proj.forward(&s.y, v);
    }
}

/// The row layout of an example-major `[B H, C]` buffer.
fn same_row(r: usize) -> usize {
    r
}

/// Per-token adaLN modulation: a token with prefix-mask value `m` gets
/// `post + m (pre - post)` (as [`FlowModel::forward`] blends them).
struct Blend<'a> {
    mask: &'a [f32],
    channels: usize,
    horizon: usize,
}

/// The bias of the branch output [`Blend::gate_add`] adds (the matmul before it leaves it out).
#[derive(Clone, Copy)]
enum GateBias<'a> {
    /// The channel MLP's: one value per channel.
    Channel(&'a [f32]),
    /// The token MLP's: one value per token position (row `r` is token `r % H`).
    Token(&'a [f32]),
}

impl Blend<'_> {
    /// The `part`-th `C` values of the modulation of a token with mask value `m`: `post` (m = 0)
    /// and `pre` (m = 1) as they are, anything between blended into `buf`.
    fn part<'b>(
        &self,
        m: f32,
        post: &'b [f32],
        pre: &'b [f32],
        part: usize,
        buf: &'b mut [f32],
    ) -> &'b [f32] {
        let range = part * self.channels..(part + 1) * self.channels;
        if m == 0.0 {
            return &post[range];
        }
        if m == 1.0 {
            return &pre[range];
        }
        let out = &mut buf[range.clone()];
        for ((o, &a), &b) in out.iter_mut().zip(&post[range.clone()]).zip(&pre[range]) {
            *o = a + m * (b - a);
        }
        out
    }

    /// `out[to(r)] = LN(x[r]) (1 + scale_r) + shift_r` for the rows `r` of `x`.
    fn norm_modulate(
        &self,
        x: &[f32],
        post: &[f32],
        pre: &[f32],
        out: &mut [f32],
        to: impl Fn(usize) -> usize,
        buf: &mut [f32],
    ) {
        let c = self.channels;
        let (scale_buf, shift_buf) = buf[..2 * c].split_at_mut(c);
        for (r, (row, &m)) in x.chunks_exact(c).zip(self.mask).enumerate() {
            let o = &mut out[to(r) * c..(to(r) + 1) * c];
            let scale = self.part(m, post, pre, 0, scale_buf);
            let shift = self.part(m, &post[c..], &pre[c..], 0, shift_buf);
            let (mean, inv) = mean_inv_std(row);
            for (((o, &v), &sc), &sh) in o.iter_mut().zip(row).zip(scale).zip(shift) {
                *o = (v - mean) * inv * (sc + 1.0) + sh;
            }
        }
    }

    /// `x[r] += gate_r (y[from(r)] + bias)` for the rows `r` of `x`.
    #[allow(clippy::too_many_arguments)]
    fn gate_add(
        &self,
        x: &mut [f32],
        y: &[f32],
        post: &[f32],
        pre: &[f32],
        from: impl Fn(usize) -> usize,
        bias: GateBias,
        buf: &mut [f32],
    ) {
        let c = self.channels;
        for (r, (row, &m)) in x.chunks_exact_mut(c).zip(self.mask).enumerate() {
            let y = &y[from(r) * c..(from(r) + 1) * c];
            let gate = self.part(m, post, pre, 2, buf);
            match bias {
                GateBias::Channel(b) => {
                    for ((v, &y), (&g, &b)) in row.iter_mut().zip(y).zip(gate.iter().zip(b)) {
                        *v += g * (y + b);
                    }
                }
                GateBias::Token(b) => {
                    let b = b[r % self.horizon];
                    for ((v, &y), &g) in row.iter_mut().zip(y).zip(gate) {
                        *v += g * (y + b);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flow::FlowConfig;
    use burn::tensor::Distribution;

    #[test]
    fn erf_matches_libm() {
        let device = Device::flex();
        let xs: Vec<f32> = (-60_000..=60_000).map(|i| i as f32 * 1e-4).collect();
        let n = xs.len();
        let reference =
            values(Tensor::<1>::from_data(TensorData::new(xs.clone(), [n]), &device).erf());
        for fma in [false, true] {
            let worst = xs
                .iter()
                .zip(&reference)
                .map(|(&x, &r)| {
                    let e = if fma { erf_with::<true>(x) } else { erf(x) };
                    (e - r).abs()
                })
                .fold(0.0f32, f32::max);
            assert!(worst < 5e-7, "max |erf - libm erff| = {worst} (fma {fma})");
        }
        // The GELU pass with its bias, as the forward runs it (AVX2 + FMA where present).
        let mut v: Vec<f32> = xs.iter().map(|x| x * 1.5).collect();
        let bias = [0.25f32];
        bias_gelu(&mut v, Bias::Cols(&bias));
        for (&x, &g) in xs.iter().zip(&v).step_by(97) {
            let u = (x * 1.5 + 0.25) as f64;
            let exact = u * (1.0 + libm_erf(u / std::f64::consts::SQRT_2)) / 2.0;
            assert!(
                (g as f64 - exact).abs() < 2e-6 * (1.0 + u.abs()),
                "gelu({u}) = {g}, not {exact}"
            );
        }
    }

    /// erf in f64 (Abramowitz-Stegun 7.1.26 is too coarse; this is the series/continued
    /// fraction pair, accurate to ~1e-12 on the range used).
    fn libm_erf(x: f64) -> f64 {
        if x.abs() < 3.0 {
            // Maclaurin series.
            let (mut term, mut sum, x2) = (x, x, x * x);
            for n in 1..200 {
                term *= -x2 / n as f64;
                sum += term / (2 * n + 1) as f64;
            }
            sum * 2.0 / std::f64::consts::PI.sqrt()
        } else {
            // Continued fraction for erfc.
            let mut f = 0.0;
            for n in (1..60).rev() {
                f = (n as f64 / 2.0) / (x.abs() + f);
            }
            let erfc = (-x * x).exp() / std::f64::consts::PI.sqrt() / (x.abs() + f);
            x.signum() * (1.0 - erfc)
        }
    }

    use crate::flow::busy_model;

    #[test]
    fn fused_velocity_matches_the_burn_forward() {
        let device = Device::flex();
        let mut config = FlowConfig::new(5, 3, 8);
        config.channel_dim = 32;
        config.channel_hidden_dim = 48;
        config.token_hidden_dim = 12;
        config.num_blocks = 2;
        let model = busy_model(&config, &device);
        let (b, h, a) = (6, 8, 3);
        let tau = 0.3;
        let fused = FusedFlow::new(&model, &[tau]);
        let obs = Tensor::<2>::random([b, 5], Distribution::Normal(0.0, 1.0), &device);
        let x = Tensor::<3>::random([b, h, a], Distribution::Normal(0.0, 1.0), &device);
        // Examples with 0, 1, .. prefix tokens.
        let mask: Vec<f32> = (0..b)
            .flat_map(|e| (0..h).map(move |i| if i < e { 1.0 } else { 0.0 }))
            .collect();
        let expected = values(model.forward(
            model.encode_obs(obs.clone()),
            x.clone(),
            Tensor::<1>::full([b], tau, &device),
            Tensor::<3>::from_data(TensorData::new(mask.clone(), [b, h, 1]), &device),
        ));
        let obs_emb = fused.encode_obs(&values(obs));
        let x = values(x);
        let mut got = vec![0.0; x.len()];
        fused.velocity(&obs_emb, &x, tau, &mask, &mut Scratch::default(), &mut got);
        // A flow time not computed in advance gives the same velocities.
        let mut again = vec![0.0; x.len()];
        FusedFlow::new(&model, &[]).velocity(
            &obs_emb,
            &x,
            tau,
            &mask,
            &mut Scratch::default(),
            &mut again,
        );
        assert_eq!(got, again, "precomputed and on-demand time conditioning");
        let scale = expected.iter().map(|v| v.abs()).fold(0.0f32, f32::max);
        let worst = expected
            .iter()
            .zip(&got)
            .map(|(e, g)| (e - g).abs())
            .fold(0.0f32, f32::max);
        assert!(scale > 0.1, "a velocity of real size (max |v| = {scale})");
        assert!(
            worst < 1e-5 * scale.max(1.0),
            "max |fused - burn| = {worst} (max |v| = {scale})"
        );
    }

    #[test]
    fn fused_sampling_matches_burn_sampling() {
        use crate::{BasePolicy, ChunkRequest, Forward, Normalizer, Stats};
        use rand::SeedableRng;
        let device = Device::flex();
        let config = FlowConfig::new(4, 2, 16);
        let policy = BasePolicy::new(
            config.clone(),
            Normalizer {
                obs: Stats::identity(4),
                action: Stats::identity(2),
            },
            busy_model(&config, &device),
            10,
        );
        let (obs_a, obs_b) = ([0.3, -0.2, 0.5, 1.0], [-1.0, 0.1, 0.0, 0.4]);
        let prefix = [0.5, -0.5, 0.25, 0.0, 0.1, 0.2];
        let requests = [
            ChunkRequest {
                obs: &obs_a,
                prefix: &prefix,
                n: 3,
                noise: None,
            },
            ChunkRequest {
                obs: &obs_b,
                prefix: &[],
                n: 2,
                noise: None,
            },
        ];
        let sample = |forward| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
            policy.sample_with(forward, &requests, &mut rng).unwrap()
        };
        let (fused, burn) = (sample(Forward::Fused), sample(Forward::Burn));
        for (f, b) in fused.iter().zip(&burn) {
            assert_eq!(f.noise, b.noise);
            let worst = f
                .actions
                .iter()
                .zip(&b.actions)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0f32, f32::max);
            assert!(worst < 1e-4, "max |fused - burn| over the chunks = {worst}");
        }
        assert_eq!(
            &fused[0].actions[..6],
            &prefix,
            "the prefix is held exactly"
        );
        // The batch split over threads gives the chunks of one thread.
        for threads in [2, 3, 5] {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
            let split = policy
                .sample_on(Forward::Fused, &requests, &mut rng, threads)
                .unwrap();
            for (s, f) in split.iter().zip(&fused) {
                let worst = s
                    .actions
                    .iter()
                    .zip(&f.actions)
                    .map(|(x, y)| (x - y).abs())
                    .fold(0.0f32, f32::max);
                assert!(
                    worst < 1e-6,
                    "{threads} threads: max |split - one| = {worst}"
                );
            }
        }
        // A pass nobody wants any more stops at the next Euler step, on every thread; one
        // still wanted gives the chunks of a plain pass.
        for threads in [1, 2] {
            let mut asked = 0;
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
            let given_up = policy
                .sample_batch_while(Forward::Fused, &requests, &mut rng, threads, &mut || {
                    asked += 1;
                    asked <= 3
                })
                .unwrap();
            assert!(given_up.is_none(), "{threads} threads: abandoned");
            assert_eq!(asked, 4, "asked before each step until it said no");
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
            let kept = policy
                .sample_batch_while(Forward::Fused, &requests, &mut rng, threads, &mut || true)
                .unwrap()
                .expect("wanted");
            let worst = kept
                .actions(0)
                .iter()
                .zip(&fused[0].actions)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0f32, f32::max);
            assert!(
                worst < 1e-6,
                "{threads} threads: max |kept - plain| = {worst}"
            );
        }
        // New weights replace the fused copy of the old ones.
        let mut other = policy.clone();
        other.set_model(config_model(&policy));
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let changed = other.sample(&requests, &mut rng).unwrap();
        assert_ne!(
            changed[0].actions, fused[0].actions,
            "sampled with the new weights"
        );
    }

    fn config_model(policy: &crate::BasePolicy) -> FlowModel {
        busy_model(&policy.config, &Device::flex())
    }
}
