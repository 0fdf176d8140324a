//! The critic ensemble on plain `f32` buffers: inference, and the critic regression step with a
//! hand-written backward pass and burn's Adam.
//!
//! The same networks and weights as [`CriticEnsemble`] (round trip with [`Ensemble::from_burn`]
//! and [`Ensemble::to_burn`]); the tests pin the forward, the gradients and the Adam updates to
//! burn's. Every member `j` is
//!
//! ```text
//! h_0 = x                                                    [B, in]
//! u_l = h_{l-1} W_l + b_l                                    [B, n_l],   l = 1..L
//! mu = mean_k u_l[b, k],  s = 1 / sqrt(mean_k (u_l[b, k] - mu)^2 + eps)     (eps = 1e-5)
//! xh_l = (u_l - mu) s                                        LayerNorm, biased variance
//! z_l = xh_l gamma_l + beta_l
//! h_l = max(z_l, 0)
//! Q_j = h_L w + c                                            [B]
//! ```
//!
//! The training step minimizes the learner's critic loss (`regress_ensemble`: the mean over
//! `[E, B]` times `E`),
//!
//! ```text
//! loss = sum_j (1/B) sum_b (Q_j(x_b) - y_b)^2
//! ```
//!
//! with the gradient, member by member and row by row (`.` elementwise, sums over rows `b`):
//!
//! ```text
//! dQ_b   = 2 (Q_b - y_b) / B
//! dw     = sum_b dQ_b h_L[b],   dc = sum_b dQ_b,   dh_L[b] = dQ_b w
//! dz_l   = dh_l . [h_l > 0]                                  ReLU
//! dgamma = sum_b dz_l . xh_l,   dbeta = sum_b dz_l
//! dxh    = dz_l . gamma_l
//! du_l   = s (dxh - mean_k dxh - xh_l mean_k (dxh . xh_l))   LayerNorm (per row)
//! dW_l   = h_{l-1}^T du_l,      db_l = sum_b du_l
//! dh_{l-1} = du_l W_l^T                                      (not for l = 1: x needs none)
//! ```
//!
//! and burn's Adam ([`AdamConfig`](burn::optim::AdamConfig) defaults: `beta1 = 0.9`,
//! `beta2 = 0.999`, `eps = 1e-5`), in burn's order of `f32` operations, at step `t`:
//!
//! ```text
//! m <- beta1 m + (1 - beta1) g
//! v <- beta2 v + (1 - beta2) g^2
//! r = sqrt(1 - beta2^t),   f = r / (1 - beta1^t)
//! p <- p - lr (m f) / (sqrt(v) + eps r)
//! ```
//!
//! Members are independent, so a step runs member after member: forward, backward, and each
//! layer's Adam update as soon as its gradient is complete and its weights are no longer needed
//! (the layer's weights and gradient are still in cache; the gradient lives in one member-sized
//! buffer unless [`Trainer::with_recorded_gradient`] keeps all of it). With `threads > 1` the
//! members are split over scoped threads, each with its own scratch; the result does not depend
//! on the thread count. The matmuls go to `gemm` on the calling thread
//! (`gemm::Parallelism::None`).

use burn::module::Param;
use burn::nn::{LayerNormConfig, Linear};
use burn::prelude::*;

use crate::critic::{Critic, CriticEnsemble};
use crate::matmul::{Operand, matmul};
use crate::state::{StateReader, StateWriter};

/// LayerNorm's epsilon: [`LayerNormConfig`]'s default, which [`crate::critic::CriticConfig`]
/// uses (burn keeps the field private).
pub const LAYER_NORM_EPS: f32 = 1e-5;

/// burn's Adam defaults ([`burn::optim::AdamConfig::new`]).
const BETA1: f32 = 0.9;
const BETA2: f32 = 0.999;
const ADAM_EPS: f32 = 1e-5;

/// Offsets of one hidden layer's parameters inside a member's block, stored consecutively:
/// `W: [inputs, outputs]` row-major (burn's `Linear` layout), `b`, `gamma`, `beta`: `[outputs]`.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Hidden {
    pub(crate) inputs: usize,
    pub(crate) outputs: usize,
    /// Offset of `W`; `b`, `gamma`, `beta` follow it.
    start: usize,
}

/// Consecutive hidden layers of the given widths from `input` values, packed from offset 0;
/// returns them and the number of parameters they hold.
pub(crate) fn hidden_layout(input: usize, widths: &[usize]) -> (Vec<Hidden>, usize) {
    let mut hidden = Vec::with_capacity(widths.len());
    let (mut start, mut inputs) = (0, input);
    for &outputs in widths {
        hidden.push(Hidden {
            inputs,
            outputs,
            start,
        });
        start += inputs * outputs + 3 * outputs;
        inputs = outputs;
    }
    (hidden, start)
}

/// Copies burn's hidden `Linear` + `LayerNorm` layers into `block` at the offsets of `hidden`
/// (a missing bias or LayerNorm beta reads as zeros). Panics if a shape differs.
pub(crate) fn pack_hidden(
    block: &mut [f32],
    hidden: &[Hidden],
    layers: &[burn::nn::Linear],
    norms: &[burn::nn::LayerNorm],
) {
    assert_eq!(layers.len(), hidden.len(), "hidden layers differ in depth");
    for ((layer, norm), h) in layers.iter().zip(norms).zip(hidden) {
        assert_eq!(
            layer.weight.dims(),
            [h.inputs, h.outputs],
            "hidden layers differ in shape"
        );
        assert_eq!(
            norm.gamma.dims(),
            [h.outputs],
            "LayerNorm width differs from its layer"
        );
        block[h.w()].copy_from_slice(&values(layer.weight.val()));
        if let Some(b) = &layer.bias {
            block[h.b()].copy_from_slice(&values(b.val()));
        }
        block[h.gamma()].copy_from_slice(&values(norm.gamma.val()));
        if let Some(beta) = &norm.beta {
            block[h.beta()].copy_from_slice(&values(beta.val()));
        }
    }
}

/// The hidden stack `h_l = relu(LayerNorm(h_{l-1} W_l + b_l))` of the layers `hidden` in the
/// parameters `p`, from `x: [rows, inputs]`, alternating between the buffers `a` and `b`
/// (each at least `rows` x the widest layer); returns `h_L` (`x` without layers).
#[inline(always)]
pub(crate) fn hidden_stack<'s>(
    hidden: &[Hidden],
    p: &[f32],
    x: &'s [f32],
    rows: usize,
    a: &'s mut [f32],
    b: &'s mut [f32],
) -> &'s [f32] {
    // Layer l reads h_{l-1} from one buffer (x for the first) and writes u_l, then h_l in
    // place, to the other.
    for (l, layer) in hidden.iter().enumerate() {
        let n = layer.outputs;
        let (input, u): (&[f32], &mut [f32]) = match l {
            0 => (x, &mut a[..rows * n]),
            _ if l % 2 == 1 => (&a[..rows * layer.inputs], &mut b[..rows * n]),
            _ => (&b[..rows * layer.inputs], &mut a[..rows * n]),
        };
        matmul(
            u,
            n,
            Operand::rows(input, rows, layer.inputs),
            Operand::rows(&p[layer.w()], layer.inputs, n),
            false,
        );
        for row in u.chunks_exact_mut(n) {
            norm_relu_inplace(row, p, layer);
        }
    }
    match hidden.last() {
        None => x,
        Some(last) if hidden.len() % 2 == 1 => &a[..rows * last.outputs],
        Some(last) => &b[..rows * last.outputs],
    }
}

impl Hidden {
    fn w(&self) -> std::ops::Range<usize> {
        self.start..self.start + self.inputs * self.outputs
    }
    fn b(&self) -> std::ops::Range<usize> {
        let s = self.start + self.inputs * self.outputs;
        s..s + self.outputs
    }
    fn gamma(&self) -> std::ops::Range<usize> {
        let s = self.b().end;
        s..s + self.outputs
    }
    fn beta(&self) -> std::ops::Range<usize> {
        let s = self.gamma().end;
        s..s + self.outputs
    }
    /// Every parameter of the layer.
    fn all(&self) -> std::ops::Range<usize> {
        self.start..self.beta().end
    }
}

/// Where every parameter of one member lives; members are consecutive blocks of `per_member`.
#[derive(Debug, Clone, PartialEq)]
struct Layout {
    input: usize,
    hidden: Vec<Hidden>,
    /// Offset of the head's `w: [n_L]`, followed by its bias `c`.
    head: usize,
    per_member: usize,
}

impl Layout {
    fn new(input: usize, widths: &[usize]) -> Self {
        assert!(!widths.is_empty(), "critic without hidden layers");
        let (hidden, start) = hidden_layout(input, widths);
        let inputs = hidden[hidden.len() - 1].outputs;
        Self {
            input,
            hidden,
            head: start,
            per_member: start + inputs + 1,
        }
    }

    fn last_width(&self) -> usize {
        self.hidden[self.hidden.len() - 1].outputs
    }

    fn max_width(&self) -> usize {
        self.hidden.iter().map(|h| h.outputs).max().unwrap_or(0)
    }

    fn head_w(&self) -> std::ops::Range<usize> {
        self.head..self.head + self.last_width()
    }

    fn head_all(&self) -> std::ops::Range<usize> {
        self.head..self.per_member
    }
}

/// The critic ensemble's weights in one flat buffer, member after member.
#[derive(Debug, Clone, PartialEq)]
pub struct Ensemble {
    members: usize,
    layout: Layout,
    params: Vec<f32>,
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.try_into_vec_as::<f32>().expect("f32 weights")
}

fn param<const D: usize>(v: &[f32], shape: [usize; D], device: &Device) -> Param<Tensor<D>> {
    Param::from_data(TensorData::new(v.to_vec(), shape), device)
}

impl Ensemble {
    /// The weights of `e` (a missing bias or LayerNorm beta reads as zeros).
    ///
    /// Panics if the members differ in shape or a LayerNorm does not match its layer.
    pub fn from_burn(e: &CriticEnsemble) -> Self {
        assert!(!e.members.is_empty(), "Ensemble::from_burn: empty ensemble");
        let (layers, _, _) = e.members[0].parts();
        assert!(!layers.is_empty(), "Ensemble::from_burn: no hidden layers");
        let input = layers[0].weight.dims()[0];
        let widths: Vec<usize> = layers.iter().map(|l| l.weight.dims()[1]).collect();
        let layout = Layout::new(input, &widths);
        let mut params = vec![0.0; layout.per_member * e.members.len()];
        for (member, block) in e
            .members
            .iter()
            .zip(params.chunks_exact_mut(layout.per_member))
        {
            let (layers, norms, head) = member.parts();
            pack_hidden(block, &layout.hidden, layers, norms);
            assert_eq!(
                head.weight.dims(),
                [layout.last_width(), 1],
                "Ensemble::from_burn: head is not [last hidden, 1]"
            );
            block[layout.head_w()].copy_from_slice(&values(head.weight.val()));
            if let Some(c) = &head.bias {
                block[layout.head_w().end] = values(c.val())[0];
            }
        }
        Self {
            members: e.members.len(),
            layout,
            params,
        }
    }

    /// The same weights as a burn module on `device` (fresh parameter ids, every bias present).
    pub fn to_burn(&self, device: &Device) -> CriticEnsemble {
        let l = &self.layout;
        let members = self
            .params
            .chunks_exact(l.per_member)
            .map(|block| {
                let mut layers = Vec::with_capacity(l.hidden.len());
                let mut norms = Vec::with_capacity(l.hidden.len());
                for h in &l.hidden {
                    layers.push(Linear {
                        weight: param(&block[h.w()], [h.inputs, h.outputs], device),
                        bias: Some(param(&block[h.b()], [h.outputs], device)),
                    });
                    let mut norm = LayerNormConfig::new(h.outputs)
                        .with_epsilon(LAYER_NORM_EPS as f64)
                        .init(device);
                    norm.gamma = param(&block[h.gamma()], [h.outputs], device);
                    norm.beta = Some(param(&block[h.beta()], [h.outputs], device));
                    norms.push(norm);
                }
                let head = Linear {
                    weight: param(&block[l.head_w()], [l.last_width(), 1], device),
                    bias: Some(param(&block[l.head_w().end..l.per_member], [1], device)),
                };
                Critic::from_parts(layers, norms, head)
            })
            .collect();
        CriticEnsemble { members }
    }

    /// Ensemble size `E`.
    pub fn members(&self) -> usize {
        self.members
    }

    pub fn input_dim(&self) -> usize {
        self.layout.input
    }

    /// Hidden widths.
    pub fn hidden(&self) -> Vec<usize> {
        self.layout.hidden.iter().map(|h| h.outputs).collect()
    }

    /// Every parameter, member after member (per member: each hidden layer's `W, b, gamma,
    /// beta`, then the head's `w, c`).
    pub fn params(&self) -> &[f32] {
        &self.params
    }

    fn member(&self, j: usize) -> &[f32] {
        let n = self.layout.per_member;
        &self.params[j * n..(j + 1) * n]
    }

    /// A scratch for [`Self::forward`] and [`Self::min_pair`] on up to `rows` rows.
    pub fn scratch(&self, rows: usize) -> Scratch {
        let mut s = Scratch::default();
        s.reserve(&self.layout, rows);
        s
    }

    /// `out[i * rows + r] = Q_{members[i]}(x_r)` for `x: [rows, input]` row-major, so
    /// `out: [members.len(), rows]`. No allocation once `scratch` has seen `rows` rows.
    pub fn forward(
        &self,
        members: &[usize],
        x: &[f32],
        rows: usize,
        out: &mut [f32],
        scratch: &mut Scratch,
    ) {
        assert_eq!(
            x.len(),
            rows * self.layout.input,
            "Ensemble::forward: x is not [rows, input]"
        );
        assert_eq!(
            out.len(),
            members.len() * rows,
            "Ensemble::forward: out is not [members, rows]"
        );
        if rows == 0 {
            return;
        }
        scratch.reserve(&self.layout, rows);
        for (&j, q) in members.iter().zip(out.chunks_exact_mut(rows)) {
            assert!(
                j < self.members,
                "Ensemble::forward: member {j} out of range"
            );
            infer_member(&self.layout, self.member(j), x, rows, q, scratch);
        }
    }

    /// `out[r] = min(Q_i, Q_k)(x_r)` for `pair = (i, k)`, as [`CriticEnsemble::min_pair`].
    pub fn min_pair(
        &self,
        x: &[f32],
        rows: usize,
        pair: (usize, usize),
        out: &mut [f32],
        scratch: &mut Scratch,
    ) {
        assert_eq!(out.len(), rows, "Ensemble::min_pair: out is not [rows]");
        self.forward(&[pair.0], x, rows, out, scratch);
        let mut q1 = std::mem::take(&mut scratch.q);
        q1.resize(rows, 0.0);
        self.forward(&[pair.1], x, rows, &mut q1, scratch);
        for (a, &b) in out.iter_mut().zip(&q1) {
            *a = a.min(b);
        }
        scratch.q = q1;
    }

    /// Polyak averaging, `self <- (1 - tau) self + tau online`, parameter by parameter with the
    /// same `f32` operations as [`crate::polyak::soft_update`].
    pub fn polyak(&mut self, online: &Ensemble, tau: f32) {
        assert!(
            self.members == online.members && self.layout == online.layout,
            "Ensemble::polyak: target and online networks differ in shape"
        );
        polyak(&mut self.params, &online.params, tau);
    }

    /// Saves the weights as section `name` of a training state.
    pub fn save(&self, w: &mut StateWriter, name: &str) {
        w.floats(name, &self.params);
    }

    /// Restores the weights from section `name` (an ensemble of the same sizes).
    pub fn restore(&mut self, r: &StateReader, name: &str) -> anyhow::Result<()> {
        r.floats_into(name, &mut self.params)
    }
}

/// Reusable buffers of the inference forward.
#[derive(Debug, Default, Clone)]
pub struct Scratch {
    a: Vec<f32>,
    b: Vec<f32>,
    q: Vec<f32>,
}

impl Scratch {
    fn reserve(&mut self, layout: &Layout, rows: usize) {
        let n = rows * layout.max_width();
        if self.a.len() < n {
            self.a.resize(n, 0.0);
            self.b.resize(n, 0.0);
        }
        if self.q.len() < rows {
            self.q.resize(rows, 0.0);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Kernels. The elementwise ones are `#[inline(always)]` and reached through one AVX2 entry per
// member, so they are compiled 8 lanes wide where the CPU has AVX2 (no FMA contraction: the
// arithmetic is the portable one).

/// `sum_k a[k]`, 8 partial sums (vectorizes).
#[inline(always)]
fn sum(a: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let chunks = a.chunks_exact(8);
    let tail: f32 = chunks.remainder().iter().sum();
    for c in chunks {
        for i in 0..8 {
            acc[i] += c[i];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// `sum_k a[k] b[k]`, 8 partial sums.
#[inline(always)]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for i in 0..8 {
            acc[i] += x[i] * y[i];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// `u <- u + b` for one row, then its LayerNorm statistics `(mu, s)`: the mean and
/// `1 / sqrt(var + eps)` with the biased, centred variance (burn's two passes).
#[inline(always)]
fn bias_moments(u: &mut [f32], b: &[f32]) -> (f32, f32) {
    let n = u.len() as f32;
    for (v, &bk) in u.iter_mut().zip(b) {
        *v += bk;
    }
    let mu = sum(u) / n;
    let mut acc = [0.0f32; 8];
    let chunks = u.chunks_exact(8);
    let tail: f32 = chunks
        .remainder()
        .iter()
        .map(|&v| (v - mu) * (v - mu))
        .sum();
    for c in chunks {
        for i in 0..8 {
            let d = c[i] - mu;
            acc[i] += d * d;
        }
    }
    let var = (acc.iter().sum::<f32>() + tail) / n;
    (mu, 1.0 / (var + LAYER_NORM_EPS).sqrt())
}

/// Training forward of one row: `u` (without bias) becomes `xh = (u + b - mu) s` in place and
/// `h = max(xh gamma + beta, 0)`. Returns `s`.
#[inline(always)]
fn norm_relu_train(u: &mut [f32], h: &mut [f32], p: &[f32], layer: &Hidden) -> f32 {
    let (gamma, beta) = (&p[layer.gamma()], &p[layer.beta()]);
    let (mu, s) = bias_moments(u, &p[layer.b()]);
    for k in 0..u.len() {
        let x = (u[k] - mu) * s;
        u[k] = x;
        h[k] = (x * gamma[k] + beta[k]).max(0.0);
    }
    s
}

/// Inference forward of one row: `u` (without bias) becomes `h` in place, the same arithmetic
/// as [`norm_relu_train`].
#[inline(always)]
fn norm_relu_inplace(u: &mut [f32], p: &[f32], layer: &Hidden) {
    let (gamma, beta) = (&p[layer.gamma()], &p[layer.beta()]);
    let (mu, s) = bias_moments(u, &p[layer.b()]);
    for k in 0..u.len() {
        u[k] = ((u[k] - mu) * s * gamma[k] + beta[k]).max(0.0);
    }
}

/// Backward of one row through ReLU and LayerNorm. `d` holds `dh` on entry and `du` on exit;
/// `dgamma`, `dbeta` and `db` accumulate this row's contributions:
///
/// ```text
/// dz = dh . [h > 0],  dgamma += dz . xh,  dbeta += dz,  dxh = dz . gamma
/// du = s (dxh - mean_k dxh - xh mean_k (dxh . xh)),  db += du
/// ```
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn norm_relu_backward_row(
    d: &mut [f32],
    h: &[f32],
    xh: &[f32],
    s: f32,
    gamma: &[f32],
    dgamma: &mut [f32],
    dbeta: &mut [f32],
    db: &mut [f32],
) {
    let n = d.len();
    for k in 0..n {
        let dz = if h[k] > 0.0 { d[k] } else { 0.0 };
        dgamma[k] += dz * xh[k];
        dbeta[k] += dz;
        d[k] = dz * gamma[k];
    }
    let mean_d = sum(d) / n as f32;
    let mean_dx = dot(d, xh) / n as f32;
    for k in 0..n {
        let du = s * (d[k] - mean_d - xh[k] * mean_dx);
        d[k] = du;
        db[k] += du;
    }
}

/// `q[r] = h[r] w + c` for the head.
#[inline(always)]
fn head_rows(p: &[f32], layout: &Layout, h: &[f32], q: &mut [f32]) {
    let w = &p[layout.head_w()];
    let c = p[layout.head_w().end];
    for (qr, hr) in q.iter_mut().zip(h.chunks_exact(w.len())) {
        *qr = dot(hr, w) + c;
    }
}

/// Inference forward of one member (`p`: its parameter block) into `q: [rows]`.
fn infer_member(
    layout: &Layout,
    p: &[f32],
    x: &[f32],
    rows: usize,
    q: &mut [f32],
    s: &mut Scratch,
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU supports AVX2 and FMA.
        return unsafe { infer_member_avx2(layout, p, x, rows, q, s) };
    }
    infer_member_portable(layout, p, x, rows, q, s)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn infer_member_avx2(
    layout: &Layout,
    p: &[f32],
    x: &[f32],
    rows: usize,
    q: &mut [f32],
    s: &mut Scratch,
) {
    infer_member_portable(layout, p, x, rows, q, s)
}

#[inline(always)]
fn infer_member_portable(
    layout: &Layout,
    p: &[f32],
    x: &[f32],
    rows: usize,
    q: &mut [f32],
    s: &mut Scratch,
) {
    let last = hidden_stack(&layout.hidden, p, x, rows, &mut s.a, &mut s.b);
    head_rows(p, layout, last, q);
}

fn polyak(target: &mut [f32], online: &[f32], tau: f32) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2.
        return unsafe { polyak_avx2(target, online, tau) };
    }
    polyak_portable(target, online, tau)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn polyak_avx2(target: &mut [f32], online: &[f32], tau: f32) {
    polyak_portable(target, online, tau)
}

#[inline(always)]
fn polyak_portable(target: &mut [f32], online: &[f32], tau: f32) {
    let keep = 1.0 - tau;
    for (t, &o) in target.iter_mut().zip(online) {
        *t = *t * keep + o * tau;
    }
}

// ---------------------------------------------------------------------------------------------
// Training.

/// The scalars of one Adam step (burn's `AdaptiveMomentum::transform`, in `f32`).
#[derive(Debug, Clone, Copy)]
struct AdamStep {
    /// `f = sqrt(1 - beta2^t) / (1 - beta1^t)`
    factor: f32,
    /// `eps sqrt(1 - beta2^t)`
    eps: f32,
    lr: f32,
}

impl AdamStep {
    fn new(t: i32, lr: f64) -> Self {
        let r = (1.0 - BETA2.powi(t)).sqrt();
        Self {
            factor: r / (1.0 - BETA1.powi(t)),
            eps: ADAM_EPS * r,
            lr: lr as f32,
        }
    }
}

/// Adam on one contiguous run of parameters with their gradients and moments.
#[inline(always)]
fn adam(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], st: AdamStep) {
    let n = p.len();
    let (g, m, v) = (&g[..n], &mut m[..n], &mut v[..n]);
    for i in 0..n {
        let gi = g[i];
        m[i] = m[i] * BETA1 + gi * (1.0 - BETA1);
        v[i] = v[i] * BETA2 + gi * gi * (1.0 - BETA2);
        p[i] -= m[i] * st.factor / (v[i].sqrt() + st.eps) * st.lr;
    }
}

/// One member's buffers for a training step: per hidden layer `xh_l: [B, n_l]` (first `u_l`),
/// `h_l: [B, n_l]` and `s_l: [B]`; the member's `Q` (then `dQ`); two `[B, max n]` gradients.
#[derive(Debug, Default, Clone)]
struct TrainScratch {
    rows: usize,
    xh: Vec<Vec<f32>>,
    h: Vec<Vec<f32>>,
    s: Vec<Vec<f32>>,
    q: Vec<f32>,
    da: Vec<f32>,
    db: Vec<f32>,
}

impl TrainScratch {
    fn fit(&mut self, layout: &Layout, rows: usize) {
        if self.rows == rows && self.xh.len() == layout.hidden.len() {
            return;
        }
        let per_layer = |n: usize| vec![0.0; rows * n];
        self.xh = layout.hidden.iter().map(|h| per_layer(h.outputs)).collect();
        self.h = layout.hidden.iter().map(|h| per_layer(h.outputs)).collect();
        self.s = layout.hidden.iter().map(|_| vec![0.0; rows]).collect();
        self.q = vec![0.0; rows];
        self.da = per_layer(layout.max_width());
        self.db = per_layer(layout.max_width());
        self.rows = rows;
    }
}

/// The critic regression of the learner (`regress_ensemble`) on an [`Ensemble`]: Adam's
/// moments, the last step's gradient and every scratch buffer.
#[derive(Debug, Clone)]
pub struct Trainer {
    /// Adam's first and second moments, laid out as [`Ensemble::params`].
    m: Vec<f32>,
    v: Vec<f32>,
    /// The gradient of the last step's loss at the weights before the step, when recorded
    /// (zero pages otherwise: `vec![0.0; n]` is not touched).
    grad: Vec<f32>,
    record_gradient: bool,
    /// One member's gradient, one per thread, when the gradient is not recorded (it stays in
    /// cache between the backward and Adam).
    member_grad: Vec<Vec<f32>>,
    steps: i32,
    threads: usize,
    /// One per thread.
    scratch: Vec<TrainScratch>,
    /// Each member's loss and sum of Q in the last step (summed in member order, so the result
    /// does not depend on the number of threads).
    member_stats: Vec<(f32, f32)>,
}

impl Trainer {
    /// Fresh Adam state for `net`, one thread.
    pub fn new(net: &Ensemble) -> Self {
        let n = net.params.len();
        Self {
            m: vec![0.0; n],
            v: vec![0.0; n],
            grad: vec![0.0; n],
            record_gradient: false,
            member_grad: vec![vec![0.0; net.layout.per_member]],
            steps: 0,
            threads: 1,
            scratch: vec![TrainScratch::default()],
            member_stats: vec![(0.0, 0.0); net.members],
        }
    }

    /// Saves Adam's moments and step count as sections `name.m`, `name.v`, `name.steps`.
    pub fn save(&self, w: &mut StateWriter, name: &str) {
        w.floats(&format!("{name}.m"), &self.m);
        w.floats(&format!("{name}.v"), &self.v);
        w.u64s(&format!("{name}.steps"), &[self.steps as u64]);
    }

    /// Restores what [`Self::save`] wrote (a trainer of the same sizes).
    pub fn restore(&mut self, r: &StateReader, name: &str) -> anyhow::Result<()> {
        r.floats_into(&format!("{name}.m"), &mut self.m)?;
        r.floats_into(&format!("{name}.v"), &mut self.v)?;
        let [steps] = r.u64s(&format!("{name}.steps"))?;
        self.steps = steps as i32;
        Ok(())
    }

    /// Splits the members over `threads` threads (at least 1) in each step.
    pub fn with_threads(mut self, threads: usize) -> Self {
        self.set_threads(threads);
        self
    }

    pub fn set_threads(&mut self, threads: usize) {
        self.threads = threads.max(1);
        self.scratch
            .resize_with(self.threads, TrainScratch::default);
        let per_member = self.member_grad[0].len();
        self.member_grad.resize(self.threads, vec![0.0; per_member]);
    }

    /// Keeps every step's full gradient for [`Self::gradient`] (off by default: the backward
    /// then writes one member's gradient at a time into a buffer that stays in cache).
    pub fn with_recorded_gradient(mut self) -> Self {
        self.record_gradient = true;
        self
    }

    pub fn threads(&self) -> usize {
        self.threads
    }

    /// Adam steps taken.
    pub fn steps(&self) -> usize {
        self.steps as usize
    }

    /// The last step's gradient (at the weights before that step), laid out as
    /// [`Ensemble::params`], if recorded ([`Self::with_recorded_gradient`]).
    pub fn gradient(&self) -> Option<&[f32]> {
        (self.record_gradient && self.steps > 0).then_some(&self.grad[..])
    }

    /// One Adam step at learning rate `lr` on `loss = sum_j mean_b (Q_j(x_b) - y_b)^2` for
    /// `x: [B, input]` row-major and `y: [B]`. Returns the loss and the mean of `Q` over
    /// `[E, B]`, both before the step (as `regress_ensemble`). No allocation with one thread
    /// once the batch size has been seen (more threads spawn scoped threads).
    pub fn step(&mut self, net: &mut Ensemble, x: &[f32], y: &[f32], lr: f64) -> (f32, f32) {
        let rows = y.len();
        let layout = &net.layout;
        assert!(rows > 0, "Trainer::step: empty batch");
        assert_eq!(
            x.len(),
            rows * layout.input,
            "Trainer::step: x is not [y.len(), input]"
        );
        assert_eq!(
            self.grad.len(),
            net.params.len(),
            "Trainer::step: trainer made for another ensemble"
        );
        self.steps += 1;
        let st = AdamStep::new(self.steps, lr);
        let per = layout.per_member;
        let group = net.members.div_ceil(self.threads);
        let chunk = group * per;
        let groups = net
            .params
            .chunks_mut(chunk)
            .zip(self.grad.chunks_mut(chunk))
            .zip(self.m.chunks_mut(chunk))
            .zip(self.v.chunks_mut(chunk))
            .zip(self.member_stats.chunks_mut(group))
            .zip(self.scratch.iter_mut().zip(self.member_grad.iter_mut()));
        type Group<'a> = (
            (
                (
                    ((&'a mut [f32], &'a mut [f32]), &'a mut [f32]),
                    &'a mut [f32],
                ),
                &'a mut [(f32, f32)],
            ),
            (&'a mut TrainScratch, &'a mut Vec<f32>),
        );
        let record = self.record_gradient;
        let run = move |(((((p, g), m), v), stats), (s, member_grad)): Group| {
            s.fit(layout, rows);
            for ((((p, g), m), v), stat) in p
                .chunks_exact_mut(per)
                .zip(g.chunks_exact_mut(per))
                .zip(m.chunks_exact_mut(per))
                .zip(v.chunks_exact_mut(per))
                .zip(stats)
            {
                let g = if record { g } else { &mut member_grad[..] };
                *stat = train_member(layout, p, g, m, v, x, y, s, st);
            }
        };
        if self.threads == 1 {
            groups.for_each(run);
        } else {
            std::thread::scope(|scope| {
                let mut groups = groups;
                let first = groups.next();
                for g in groups {
                    scope.spawn(move || run(g));
                }
                if let Some(g) = first {
                    run(g);
                }
            });
        }
        let (loss, q_sum) = self
            .member_stats
            .iter()
            .fold((0.0f32, 0.0f32), |a, b| (a.0 + b.0, a.1 + b.1));
        (loss, q_sum / (net.members * rows) as f32)
    }
}

/// Forward, backward and Adam of one member (`p, g, m, v`: its blocks). Returns the member's
/// `mean_b (Q_b - y_b)^2` and `sum_b Q_b`.
#[allow(clippy::too_many_arguments)]
fn train_member(
    layout: &Layout,
    p: &mut [f32],
    g: &mut [f32],
    m: &mut [f32],
    v: &mut [f32],
    x: &[f32],
    y: &[f32],
    s: &mut TrainScratch,
    st: AdamStep,
) -> (f32, f32) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU supports AVX2 and FMA.
        return unsafe { train_member_avx2(layout, p, g, m, v, x, y, s, st) };
    }
    train_member_portable(layout, p, g, m, v, x, y, s, st)
}

#[allow(clippy::too_many_arguments)]
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn train_member_avx2(
    layout: &Layout,
    p: &mut [f32],
    g: &mut [f32],
    m: &mut [f32],
    v: &mut [f32],
    x: &[f32],
    y: &[f32],
    s: &mut TrainScratch,
    st: AdamStep,
) -> (f32, f32) {
    train_member_portable(layout, p, g, m, v, x, y, s, st)
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn train_member_portable(
    layout: &Layout,
    p: &mut [f32],
    g: &mut [f32],
    m: &mut [f32],
    v: &mut [f32],
    x: &[f32],
    y: &[f32],
    s: &mut TrainScratch,
    st: AdamStep,
) -> (f32, f32) {
    let rows = y.len();
    let depth = layout.hidden.len();

    // Forward, keeping xh_l, h_l and s_l.
    for (l, layer) in layout.hidden.iter().enumerate() {
        let n = layer.outputs;
        let (before, after) = s.h.split_at_mut(l);
        let input: &[f32] = if l == 0 { x } else { &before[l - 1] };
        let (xh, h, sl) = (&mut s.xh[l], &mut after[0], &mut s.s[l]);
        matmul(
            xh,
            n,
            Operand::rows(input, rows, layer.inputs),
            Operand::rows(&p[layer.w()], layer.inputs, n),
            false,
        );
        for ((u, hr), sr) in xh
            .chunks_exact_mut(n)
            .zip(h.chunks_exact_mut(n))
            .zip(sl.iter_mut())
        {
            *sr = norm_relu_train(u, hr, p, layer);
        }
    }
    let h_last = &s.h[depth - 1];
    head_rows(p, layout, h_last, &mut s.q);

    // Loss, then dQ_b = 2 (Q_b - y_b) / B in place of Q.
    let (mut loss, mut q_sum) = (0.0f32, 0.0f32);
    for (q, &yb) in s.q.iter_mut().zip(y) {
        let d = *q - yb;
        loss += d * d;
        q_sum += *q;
        *q = 2.0 * d / rows as f32;
    }
    loss /= rows as f32;

    // Head: dw = sum_b dQ_b h_L[b], dc = sum_b dQ_b, dh_L[b] = dQ_b w.
    let width = layout.last_width();
    let (mut cur, mut next) = (&mut s.da, &mut s.db);
    {
        let w = &p[layout.head_w()];
        let (gw, gc) = g[layout.head_all()].split_at_mut(width);
        gw.fill(0.0);
        let mut dc = 0.0f32;
        for ((&dq, hr), dh) in
            s.q.iter()
                .zip(h_last.chunks_exact(width))
                .zip(cur.chunks_exact_mut(width))
        {
            for k in 0..width {
                gw[k] += dq * hr[k];
                dh[k] = dq * w[k];
            }
            dc += dq;
        }
        gc[0] = dc;
    }
    let head = layout.head_all();
    adam(
        &mut p[head.clone()],
        &g[head.clone()],
        &mut m[head.clone()],
        &mut v[head],
        st,
    );

    // Hidden layers, last to first.
    for (l, layer) in layout.hidden.iter().enumerate().rev() {
        let n = layer.outputs;
        let du = &mut cur[..rows * n];
        {
            let gamma = &p[layer.gamma()];
            let (gb, rest) = g[layer.b().start..layer.beta().end].split_at_mut(n);
            let (ggamma, gbeta) = rest.split_at_mut(n);
            gb.fill(0.0);
            ggamma.fill(0.0);
            gbeta.fill(0.0);
            for (((d, hr), xr), &sr) in du
                .chunks_exact_mut(n)
                .zip(s.h[l].chunks_exact(n))
                .zip(s.xh[l].chunks_exact(n))
                .zip(&s.s[l])
            {
                norm_relu_backward_row(d, hr, xr, sr, gamma, ggamma, gbeta, gb);
            }
        }
        let input: &[f32] = if l == 0 { x } else { &s.h[l - 1] };
        // dW_l = h_{l-1}^T du_l
        matmul(
            &mut g[layer.w()],
            n,
            Operand::transposed(input, layer.inputs, rows),
            Operand::rows(du, rows, n),
            false,
        );
        if l > 0 {
            // dh_{l-1} = du_l W_l^T
            matmul(
                &mut next[..rows * layer.inputs],
                layer.inputs,
                Operand::rows(du, rows, n),
                Operand::transposed(&p[layer.w()], n, layer.inputs),
                false,
            );
        }
        let all = layer.all();
        adam(
            &mut p[all.clone()],
            &g[all.clone()],
            &mut m[all.clone()],
            &mut v[all],
            st,
        );
        std::mem::swap(&mut cur, &mut next);
    }
    (loss, q_sum)
}

#[cfg(test)]
mod tests {
    use std::time::Instant;

    use burn::module::Module;
    use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::StandardNormal;

    use super::*;
    use crate::critic::CriticConfig;
    use crate::device;

    fn normal(rng: &mut ChaCha8Rng, n: usize, scale: f32) -> Vec<f32> {
        (0..n)
            .map(|_| scale * rng.sample::<f32, _>(StandardNormal))
            .collect()
    }

    /// The learner's critic sizes on ball balancing.
    fn full_config() -> CriticConfig {
        CriticConfig::new(120)
    }

    /// Odd widths (not multiples of 8) and a depth of 2.
    fn odd_config() -> CriticConfig {
        CriticConfig {
            input_dim: 7,
            hidden: vec![13, 21],
            ensemble: 3,
        }
    }

    /// A burn ensemble on `device` with weights drawn from `seed` (burn's initializer draws
    /// from the device's shared RNG, which parallel tests would make order-dependent): burn's
    /// `U(-1/sqrt(in), 1/sqrt(in))` for the linear layers, LayerNorm gammas `1 + N(0, 0.3^2)`
    /// and betas `N(0, 0.2^2)` (off their initial 1 and 0, so their gradients matter).
    fn busy(cfg: &CriticConfig, device: &Device, seed: u64) -> CriticEnsemble {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let layout = Layout::new(cfg.input_dim, &cfg.hidden);
        let mut params = vec![0.0; layout.per_member * cfg.ensemble];
        let mut uniform = |out: &mut [f32], fan_in: usize| {
            let k = 1.0 / (fan_in as f32).sqrt();
            for v in out {
                *v = rng.random_range(-k..k);
            }
        };
        for block in params.chunks_exact_mut(layout.per_member) {
            for h in &layout.hidden {
                uniform(&mut block[h.w()], h.inputs);
                uniform(&mut block[h.b()], h.inputs);
            }
            uniform(&mut block[layout.head_all()], layout.last_width());
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x9e37);
        for block in params.chunks_exact_mut(layout.per_member) {
            for h in &layout.hidden {
                for (g, n) in block[h.gamma()]
                    .iter_mut()
                    .zip(normal(&mut rng, h.outputs, 0.3))
                {
                    *g = 1.0 + n;
                }
                block[h.beta()].copy_from_slice(&normal(&mut rng, h.outputs, 0.2));
            }
        }
        Ensemble {
            members: cfg.ensemble,
            layout,
            params,
        }
        .to_burn(device)
    }

    fn batch(cfg: &CriticConfig, rows: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (
            normal(&mut rng, rows * cfg.input_dim, 1.0),
            normal(&mut rng, rows, 1.0),
        )
    }

    fn tensor2(x: &[f32], rows: usize, device: &Device) -> Tensor<2> {
        let cols = x.len() / rows;
        Tensor::from_data(TensorData::new(x.to_vec(), [rows, cols]), device)
    }

    /// `max_i |a_i - b_i| / max_i |b_i|`.
    fn rel_err(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len(), "compared buffers differ in length");
        let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-30);
        let diff = a
            .iter()
            .zip(b)
            .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
        diff / scale
    }

    fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len(), "compared buffers differ in length");
        a.iter()
            .zip(b)
            .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()))
    }

    /// The gradients of `e`'s parameters in [`Ensemble::params`]' layout.
    fn flat_grads(e: &CriticEnsemble, grads: &GradientsParams) -> Vec<f32> {
        let dev = device::inference();
        let g1 = |p: &Param<Tensor<1>>| Param::from_tensor(grads.get::<1>(p.id).expect("grad"));
        let g2 = |p: &Param<Tensor<2>>| Param::from_tensor(grads.get::<2>(p.id).expect("grad"));
        let members = e
            .members
            .iter()
            .map(|m| {
                let (layers, norms, head) = m.parts();
                let linear = |l: &Linear| Linear {
                    weight: g2(&l.weight),
                    bias: l.bias.as_ref().map(g1),
                };
                let norms = norms
                    .iter()
                    .map(|n| {
                        let mut out = LayerNormConfig::new(n.gamma.dims()[0]).init(&dev);
                        out.gamma = g1(&n.gamma);
                        out.beta = n.beta.as_ref().map(g1);
                        out
                    })
                    .collect();
                Critic::from_parts(layers.iter().map(linear).collect(), norms, linear(head))
            })
            .collect();
        Ensemble::from_burn(&CriticEnsemble { members }).params
    }

    /// `regress_ensemble` of the learner, also returning the gradient (flat).
    fn burn_step(
        critic: CriticEnsemble,
        opt: &mut ModuleOptimizer,
        lr: f64,
        x: &[f32],
        y: &[f32],
    ) -> (CriticEnsemble, f32, f32, Vec<f32>) {
        let dev = device::training();
        let q_all = critic.forward_all(tensor2(x, y.len(), &dev));
        let [e, b] = q_all.dims();
        let q_mean = q_all.clone().mean().into_scalar::<f32>();
        let yt = Tensor::<1>::from_data(TensorData::new(y.to_vec(), [b]), &dev).reshape([1, b]);
        let diff = q_all - yt;
        let loss = (diff.clone() * diff).mean() * e as f32;
        let loss_v = loss.clone().into_scalar::<f32>();
        let grads = GradientsParams::from_grads(loss.backward(), &critic);
        let flat = flat_grads(&critic, &grads);
        (opt.step(lr, critic, grads), loss_v, q_mean, flat)
    }

    #[test]
    fn forward_and_min_pair_match_burn() {
        let dev = device::inference();
        for (cfg, rows) in [(full_config(), 64), (odd_config(), 5), (full_config(), 1)] {
            let burn = busy(&cfg, &dev, 1);
            let net = Ensemble::from_burn(&burn);
            let (x, _) = batch(&cfg, rows, 2);
            let want: Vec<f32> = burn
                .forward_all(tensor2(&x, rows, &dev))
                .try_into_vec_as()
                .unwrap();
            let all: Vec<usize> = (0..cfg.ensemble).collect();
            let mut got = vec![0.0; cfg.ensemble * rows];
            let mut scratch = Scratch::default();
            net.forward(&all, &x, rows, &mut got, &mut scratch);
            let err = rel_err(&got, &want);
            assert!(err < 1e-5, "forward_all differs from burn: {err:e}");

            // A subset in another order, through the same (already grown) scratch.
            let some = [2, 0];
            let mut sub = vec![0.0; 2 * rows];
            net.forward(&some, &x, rows, &mut sub, &mut scratch);
            for (i, &j) in some.iter().enumerate() {
                assert_eq!(sub[i * rows..(i + 1) * rows], got[j * rows..(j + 1) * rows]);
            }

            let pair = (1, 2);
            let want: Vec<f32> = burn
                .min_pair(tensor2(&x, rows, &dev), pair)
                .try_into_vec_as()
                .unwrap();
            let mut got = vec![0.0; rows];
            net.min_pair(&x, rows, pair, &mut got, &mut scratch);
            let err = rel_err(&got, &want);
            assert!(err < 1e-5, "min_pair differs from burn: {err:e}");
        }
    }

    #[test]
    fn burn_round_trip_is_exact() {
        let dev = device::inference();
        for cfg in [full_config(), odd_config()] {
            let burn = busy(&cfg, &dev, 3);
            let net = Ensemble::from_burn(&burn);
            let back = net.to_burn(&dev);
            assert_eq!(
                Ensemble::from_burn(&back),
                net,
                "weights changed in the round trip"
            );
            // The burn modules agree parameter by parameter too.
            struct Collect(Vec<Vec<f32>>);
            impl burn::module::ModuleVisitor for Collect {
                fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                    self.0.push(values(param.val()));
                }
            }
            let flat = |e: &CriticEnsemble| {
                let mut c = Collect(Vec::new());
                e.visit(&mut c);
                c.0
            };
            assert_eq!(flat(&back), flat(&burn), "burn parameters changed");
        }
    }

    /// Five consecutive steps against burn's autodiff and Adam (the moments accumulate on
    /// both sides): the loss, the mean Q, the raw gradient and the updated weights.
    ///
    /// The gradients agree to about 1e-6 of each tensor's scale. Where a ReLU input is within
    /// rounding of 0 the two sides can take different masks, which moves a gradient by 1e-3 or
    /// more; the weights here are seeded (not burn's shared RNG), so the test is deterministic,
    /// and 16 seeds checked at step 0 showed no such case (worst 1.2e-6).
    #[test]
    fn training_steps_match_burn_autodiff_and_adam() {
        let dev = device::training();
        for (cfg, rows) in [(full_config(), 64), (odd_config(), 9)] {
            let mut burn = busy(&cfg, &dev, 4);
            let mut net = Ensemble::from_burn(&burn);
            let mut opt = AdamConfig::new().init();
            let mut trainer = Trainer::new(&net).with_recorded_gradient();
            assert!(trainer.gradient().is_none(), "a gradient before any step");
            let lr = 3e-4;
            for step in 0..5 {
                let (x, y) = batch(&cfg, rows, 10 + step);
                let (next, loss_b, q_b, grad_b) = burn_step(burn, &mut opt, lr, &x, &y);
                burn = next;
                let (loss, q_mean) = trainer.step(&mut net, &x, &y, lr);
                assert!(
                    (loss - loss_b).abs() <= 1e-5 * loss_b.abs(),
                    "step {step}: loss {loss} against burn's {loss_b}"
                );
                assert!(
                    (q_mean - q_b).abs() <= 1e-5 * (1.0 + q_b.abs()),
                    "step {step}: mean Q {q_mean} against burn's {q_b}"
                );
                // The gradient, tensor by tensor (each relative to its own scale).
                let l = &net.layout;
                for j in 0..cfg.ensemble {
                    let base = j * l.per_member;
                    let mut ranges: Vec<(String, std::ops::Range<usize>)> = Vec::new();
                    for (i, h) in l.hidden.iter().enumerate() {
                        ranges.push((format!("W{i}"), h.w()));
                        ranges.push((format!("b{i}"), h.b()));
                        ranges.push((format!("gamma{i}"), h.gamma()));
                        ranges.push((format!("beta{i}"), h.beta()));
                    }
                    ranges.push(("head".into(), l.head_all()));
                    let grad = trainer.gradient().expect("recorded gradient");
                    for (name, r) in ranges {
                        let r = base + r.start..base + r.end;
                        let err = rel_err(&grad[r.clone()], &grad_b[r]);
                        assert!(
                            err < 1e-5,
                            "step {step}, member {j}: gradient of {name} off by {err:e}"
                        );
                    }
                }
                // The weights after Adam: the update is about lr per parameter, so a wrong
                // moment, bias correction or epsilon moves weights by a fraction of lr.
                let want = Ensemble::from_burn(&burn);
                let diff = max_abs_diff(&net.params, &want.params);
                assert!(
                    diff < 5e-3 * lr as f32,
                    "step {step}: weights off burn's by {diff:e} (lr {lr})"
                );
                // The next step starts from burn's weights (Adam's moments stay each side's
                // own): drifting apart by rounding would let a ReLU input near 0 change sign
                // on one side only, which moves a gradient by far more than rounding.
                net = want;
            }
            assert_eq!(trainer.steps(), 5);
        }
    }

    #[test]
    fn more_threads_give_the_one_thread_step() {
        // 10 members on 2 threads (5 + 5); 3 members on 2 (2 + 1) and on 4 (one thread idle).
        for (cfg, threads, rows) in [
            (full_config(), 2, 64),
            (odd_config(), 2, 9),
            (odd_config(), 4, 9),
        ] {
            let start = Ensemble::from_burn(&busy(&cfg, &device::inference(), 5));
            let (mut one, mut many) = (start.clone(), start);
            let mut t1 = Trainer::new(&one);
            let mut tn = Trainer::new(&many).with_threads(threads);
            for step in 0..3 {
                let (x, y) = batch(&cfg, rows, 20 + step);
                let a = t1.step(&mut one, &x, &y, 3e-4);
                let b = tn.step(&mut many, &x, &y, 3e-4);
                assert_eq!(
                    a, b,
                    "loss and mean Q differ between 1 and {threads} threads"
                );
                assert!(
                    one == many,
                    "weights differ between 1 and {threads} threads"
                );
            }
        }
    }

    #[test]
    fn polyak_matches_soft_update() {
        use crate::polyak::soft_update;
        let dev = device::inference();
        let cfg = full_config();
        let online_burn = busy(&cfg, &dev, 6);
        let target_burn = online_burn.clone();
        // Move the online network so that the blend is not trivial; the ids stay shared.
        struct Shift;
        impl burn::module::ModuleMapper for Shift {
            fn map_float<const D: usize>(&mut self, p: Param<Tensor<D>>) -> Param<Tensor<D>> {
                p.map(|t| t.clone().mul_scalar(1.1).add_scalar(0.05))
            }
        }
        let online_burn = online_burn.map(&mut Shift);
        let online = Ensemble::from_burn(&online_burn);
        let mut target = Ensemble::from_burn(&target_burn);
        let (mut want_burn, tau) = (target_burn, 0.005);
        for _ in 0..3 {
            want_burn = soft_update(want_burn, &online_burn, tau);
            target.polyak(&online, tau);
        }
        let want = Ensemble::from_burn(&want_burn);
        let diff = max_abs_diff(&target.params, &want.params);
        assert!(diff <= 1e-7, "polyak differs from soft_update by {diff:e}");
        assert!(target != Ensemble::from_burn(&online_burn.clone().map(&mut Shift)));
        let mut copy = target.clone();
        copy.polyak(&online, 1.0);
        assert_eq!(copy, online, "tau = 1 copies");
        let mut kept = target.clone();
        kept.polyak(&online, 0.0);
        assert_eq!(kept, target, "tau = 0 keeps");
    }

    /// CPU time of this process so far (every thread, finished ones included), in ms, from
    /// `/proc/self/stat` (clock ticks, usually 10 ms): timings on a shared machine then count our
    /// work, not the time others ran. `NaN` where unavailable.
    fn cpu_ms() -> f64 {
        let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
            return f64::NAN;
        };
        // Fields after the parenthesized command: state is field 3; utime, stime are 14, 15.
        let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) else {
            return f64::NAN;
        };
        let f: Vec<&str> = rest.split_whitespace().collect();
        let ticks = |i: usize| f.get(i - 3).and_then(|v| v.parse::<f64>().ok());
        match (ticks(14), ticks(15)) {
            (Some(u), Some(s)) => (u + s) * 10.0,
            _ => f64::NAN,
        }
    }

    /// Milliseconds per critic step at the learner's sizes (B = 64, in = 120, E = 10, 3 x 256):
    /// `cargo test --release -p rtexpo-nets time_critic_step -- --ignored --nocapture`
    /// (with `RAYON_NUM_THREADS=1` for burn on one thread).
    #[test]
    #[ignore]
    fn time_critic_step() {
        let cfg = full_config();
        let (steps, warm, rounds) = (50usize, 3usize, 3);
        let batches: Vec<_> = (0..steps + warm)
            .map(|i| batch(&cfg, 64, 100 + i as u64))
            .collect();
        let dev = device::training();
        // (wall ms, CPU ms) per step of `run` over the batches after the warm-up ones.
        let time = |run: &mut dyn FnMut(&[f32], &[f32])| {
            let (mut wall, mut cpu) = (Instant::now(), cpu_ms());
            for (i, (x, y)) in batches.iter().enumerate() {
                if i == warm {
                    (wall, cpu) = (Instant::now(), cpu_ms());
                }
                run(x, y);
            }
            let per = |v: f64| v / steps as f64;
            (per(wall.elapsed().as_secs_f64() * 1e3), per(cpu_ms() - cpu))
        };
        let mut best = [(f64::MAX, f64::MAX); 3];
        for _ in 0..rounds {
            let mut burn = busy(&cfg, &dev, 7);
            let mut opt = AdamConfig::new().init();
            let t = time(&mut |x, y| {
                let q_all = burn.clone().forward_all(tensor2(x, 64, &dev));
                let [e, b] = q_all.dims();
                let _q_mean = q_all.clone().mean().into_scalar::<f32>();
                let yt =
                    Tensor::<1>::from_data(TensorData::new(y.to_vec(), [b]), &dev).reshape([1, b]);
                let diff = q_all - yt;
                let loss = (diff.clone() * diff).mean() * e as f32;
                let _ = loss.clone().into_scalar::<f32>();
                let grads = GradientsParams::from_grads(loss.backward(), &burn);
                burn = opt.step(3e-4, burn.clone(), grads);
            });
            best[0] = (best[0].0.min(t.0), best[0].1.min(t.1));
            for threads in [1, 2] {
                let mut net = Ensemble::from_burn(&busy(&cfg, &device::inference(), 7));
                let mut trainer = Trainer::new(&net).with_threads(threads);
                let t = time(&mut |x, y| {
                    trainer.step(&mut net, x, y, 3e-4);
                });
                best[threads] = (best[threads].0.min(t.0), best[threads].1.min(t.1));
            }
        }
        println!(
            "best of {rounds} rounds of {steps} steps, wall ms / CPU ms (all threads) per step:"
        );
        println!(
            "  burn regress_ensemble: {:.2} / {:.2}",
            best[0].0, best[0].1
        );
        for threads in [1, 2] {
            let (w, c) = best[threads];
            println!("  Ensemble + Trainer, {threads} thread(s): {w:.2} / {c:.2}");
        }
        let online = Ensemble::from_burn(&busy(&cfg, &device::inference(), 7));
        let mut target = online.clone();
        let t = Instant::now();
        for _ in 0..steps {
            target.polyak(&online, 0.005);
        }
        let ms = t.elapsed().as_secs_f64() * 1e3 / steps as f64;
        println!("  polyak: {ms:.2} ms");
        for rows in [64, 128] {
            let (x, _) = batch(&cfg, rows, 9);
            let mut scratch = online.scratch(rows);
            let mut out = vec![0.0; rows];
            let t = Instant::now();
            for _ in 0..steps {
                online.min_pair(&x, rows, (3, 7), &mut out, &mut scratch);
            }
            let ms = t.elapsed().as_secs_f64() * 1e3 / steps as f64;
            println!("  min_pair, {rows} rows: {ms:.3} ms");
        }
    }
}
