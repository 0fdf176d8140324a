//! The base policy: the flow model with its normalization, and its three sampling modes.
//!
//! Flow convention (paper, eq. BC): `A^tau = tau * A + (1 - tau) * eps`, `tau = 1` is clean data,
//! the model's `v` estimates `eps - A`. Sampling integrates from `tau = 0` (noise) to `tau = 1`
//! with Euler steps `A <- A - dtau * v`.
//!
//! - **prefix** (training-time RTC): the `d` in-flight actions are written into positions
//!   `[0, d)` at flow time 1 before every step; the returned chunk holds them exactly.
//!   `d = 0` is naive sampling (no prefix).
//! - **guided** (inference-time RTC, Black et al. 2025): no conditioning input; every step is
//!   pulled toward the previous chunk by a vector-Jacobian product through the model, with
//!   per-position weights (1 on the prefix, decaying to 0 over the overlap).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};

use burn::prelude::*;
use rand::Rng;
use rand_distr::StandardNormal;

use crate::flow::{FlowConfig, FlowModel};
use crate::fused::{FusedFlow, Scratch};
use crate::normalize::Normalizer;

/// Largest guidance weight of guided inpainting (beta in Black et al. 2025).
pub const GUIDANCE_MAX_WEIGHT: f32 = 5.0;

/// One observation's request for `n` candidate chunks under prefix conditioning.
#[derive(Debug, Clone, Copy)]
pub struct ChunkRequest<'a> {
    /// Raw policy observation (`obs_dim`).
    pub obs: &'a [f32],
    /// Raw in-flight actions, `d * action_dim` values (empty for naive sampling).
    pub prefix: &'a [f32],
    /// Number of candidates.
    pub n: usize,
    /// Optional initial noise in normalized action space, `n * H * action_dim` values; fresh
    /// standard normal noise when `None`.
    pub noise: Option<&'a [f32]>,
}

/// One observation's request under guided inpainting.
#[derive(Debug, Clone, Copy)]
pub struct GuidedRequest<'a> {
    pub obs: &'a [f32],
    /// Raw actions of the previous chunk aligned with the new chunk's positions `[0, len)`
    /// (`len * action_dim` values, `len <= H`): the actions still to come from it.
    pub previous: &'a [f32],
    /// Number of in-flight actions (weight 1).
    pub d: usize,
    pub n: usize,
    pub noise: Option<&'a [f32]>,
}

/// Candidate chunks for one request.
#[derive(Debug, Clone, PartialEq)]
pub struct Chunks {
    /// Raw actions, `n * H * action_dim` values (candidate-major).
    pub actions: Vec<f32>,
    /// The initial noise each candidate was integrated from (normalized action space).
    pub noise: Vec<f32>,
}

/// The chunks of several requests in one buffer, request after request.
#[derive(Debug, Clone)]
pub struct SampledBatch {
    actions: Vec<f32>,
    noise: Vec<f32>,
    /// Where each request's values start, and the end.
    offsets: Vec<usize>,
}

impl SampledBatch {
    /// Raw actions of request `r`, `n * H * A` values (candidate-major).
    pub fn actions(&self, r: usize) -> &[f32] {
        &self.actions[self.offsets[r]..self.offsets[r + 1]]
    }
    /// The initial noise of request `r`'s candidates (normalized action space).
    pub fn noise(&self, r: usize) -> &[f32] {
        &self.noise[self.offsets[r]..self.offsets[r + 1]]
    }
}

/// The forward pass that sampling integrates with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Forward {
    /// [`crate::fused`]: no autodiff, fused elementwise passes.
    Fused,
    /// The burn model's `forward`, as training runs it.
    Burn,
}

/// The flow policy and everything needed to use it on raw observations and actions.
#[derive(Debug, Clone)]
pub struct BasePolicy {
    pub config: FlowConfig,
    pub norm: Normalizer,
    /// Set through [`Self::set_model`], which drops the fused copy of the old weights.
    model: FlowModel,
    /// Euler steps used by sampling.
    pub flow_steps: usize,
    /// The fused forward's copy of `model`'s weights, made at the first sample after the
    /// weights were set (clones share it: they hold the same weights).
    fused: FusedCache,
}

#[derive(Clone, Default)]
struct FusedCache(Arc<OnceLock<FusedFlow>>);

impl std::fmt::Debug for FusedCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let state = if self.0.get().is_some() {
            "made"
        } else {
            "not made"
        };
        write!(f, "FusedCache({state})")
    }
}

/// Prefix weights of guided inpainting for a chunk of `horizon` positions: 1 for `i < d`,
/// `c (e^c - 1) / (e - 1)` with `c = (len - i) / (len - d + 1)` for `d <= i < len`, 0 after.
pub fn guidance_weights(horizon: usize, d: usize, len: usize) -> Vec<f32> {
    (0..horizon)
        .map(|i| {
            if i < d {
                1.0
            } else if i < len {
                let c = (len - i) as f32 / (len - d + 1) as f32;
                c * (c.exp() - 1.0) / (std::f32::consts::E - 1.0)
            } else {
                0.0
            }
        })
        .collect()
}

/// Guidance weight at flow time `tau`: `min(((1-t)/t)(t^2+(1-t)^2)/(1-t)^2, beta)`.
pub fn guidance_strength(tau: f32) -> f32 {
    if tau <= 0.0 {
        return GUIDANCE_MAX_WEIGHT;
    }
    let one_minus = 1.0 - tau;
    let r2 = one_minus * one_minus / (tau * tau + one_minus * one_minus);
    (one_minus / (tau * r2)).min(GUIDANCE_MAX_WEIGHT)
}

fn fresh_noise(len: usize, rng: &mut impl Rng) -> Vec<f32> {
    (0..len).map(|_| rng.sample(StandardNormal)).collect()
}

impl BasePolicy {
    pub fn new(config: FlowConfig, norm: Normalizer, model: FlowModel, flow_steps: usize) -> Self {
        Self {
            config,
            norm,
            model,
            flow_steps,
            fused: FusedCache::default(),
        }
    }

    /// The flow model (burn): training, guided sampling, checkpoints.
    pub fn model(&self) -> &FlowModel {
        &self.model
    }

    /// Replaces the weights (and drops the fused copy of the old ones).
    pub fn set_model(&mut self, model: FlowModel) {
        self.model = model;
        self.fused = FusedCache::default();
    }

    /// The fused forward of the current weights, with the time conditioning of the Euler
    /// steps' flow times; made once per weights. Call it where new weights arrive to keep that
    /// copy off the first request's latency.
    pub fn fused(&self) -> &FusedFlow {
        self.fused.0.get_or_init(|| {
            let dt = 1.0 / self.flow_steps as f32;
            let taus: Vec<f32> = (0..self.flow_steps).map(|k| k as f32 * dt).collect();
            FusedFlow::new(&self.model, &taus)
        })
    }

    pub fn horizon(&self) -> usize {
        self.config.horizon
    }

    pub fn action_dim(&self) -> usize {
        self.config.action_dim
    }

    pub fn device(&self) -> Device {
        self.model.devices()[0].clone()
    }

    /// Values in one chunk.
    pub fn chunk_len(&self) -> usize {
        self.config.horizon * self.config.action_dim
    }

    fn check_obs(&self, obs: &[f32]) -> anyhow::Result<()> {
        anyhow::ensure!(
            obs.len() == self.config.obs_dim,
            "observation has {} values, the policy expects {}",
            obs.len(),
            self.config.obs_dim
        );
        Ok(())
    }

    fn check_noise(&self, noise: Option<&[f32]>, n: usize) -> anyhow::Result<()> {
        if let Some(noise) = noise {
            anyhow::ensure!(
                noise.len() == n * self.chunk_len(),
                "noise has {} values, expected n x H x A = {}",
                noise.len(),
                n * self.chunk_len()
            );
        }
        Ok(())
    }

    /// Normalized observations `[R, O]` of several requests.
    fn obs_tensor<'a>(&self, obs: impl Iterator<Item = &'a [f32]>, device: &Device) -> Tensor<2> {
        let rows = self.normalized_obs(obs);
        let r = rows.len() / self.config.obs_dim;
        Tensor::from_data(TensorData::new(rows, [r, self.config.obs_dim]), device)
    }

    /// Normalized observations of several requests, row after row.
    fn normalized_obs<'a>(&self, obs: impl Iterator<Item = &'a [f32]>) -> Vec<f32> {
        let mut rows: Vec<f32> = obs.flat_map(|o| o.iter().copied()).collect();
        self.norm.obs(&mut rows);
        rows
    }

    /// Prefix-conditioned sampling (training-time RTC) of several requests in one batched call:
    /// each observation is encoded once and shared by its candidates and all Euler steps.
    /// Runs the fused forward ([`crate::fused`]).
    pub fn sample(
        &self,
        requests: &[ChunkRequest],
        rng: &mut impl Rng,
    ) -> anyhow::Result<Vec<Chunks>> {
        self.sample_with(Forward::Fused, requests, rng)
    }

    /// [`Self::sample`] with the forward pass of choice: the fused one, or the burn model's
    /// (the reference the fused one is tested and benchmarked against).
    pub fn sample_with(
        &self,
        forward: Forward,
        requests: &[ChunkRequest],
        rng: &mut impl Rng,
    ) -> anyhow::Result<Vec<Chunks>> {
        self.sample_on(forward, requests, rng, crate::device::compute_threads())
    }

    /// [`Self::sample_with`] with the fused forward's batch spread over `threads` threads.
    pub fn sample_on(
        &self,
        forward: Forward,
        requests: &[ChunkRequest],
        rng: &mut impl Rng,
        threads: usize,
    ) -> anyhow::Result<Vec<Chunks>> {
        let all = self.sample_batch(forward, requests, rng, threads)?;
        Ok((0..requests.len())
            .map(|r| Chunks {
                actions: all.actions(r).to_vec(),
                noise: all.noise(r).to_vec(),
            })
            .collect())
    }

    /// [`Self::sample_on`] with every request's chunks in one buffer (what the inference
    /// server writes into its response samples, with no copy per request in between).
    pub fn sample_batch(
        &self,
        forward: Forward,
        requests: &[ChunkRequest],
        rng: &mut impl Rng,
        threads: usize,
    ) -> anyhow::Result<SampledBatch> {
        self.sample_batch_while(forward, requests, rng, threads, &mut || true)
            .map(|s| s.expect("never abandoned"))
    }

    /// [`Self::sample_batch`] that asks `wanted` before every Euler step (on the calling
    /// thread; the fused forward only) and gives the pass up, `Ok(None)`, once it says no:
    /// the inference server stops a pass whose every request was cancelled (an actor whose
    /// episode ended), so the next episode's first request does not wait behind it.
    pub fn sample_batch_while(
        &self,
        forward: Forward,
        requests: &[ChunkRequest],
        rng: &mut impl Rng,
        threads: usize,
        wanted: &mut dyn FnMut() -> bool,
    ) -> anyhow::Result<Option<SampledBatch>> {
        let (h, a) = (self.config.horizon, self.config.action_dim);
        let mut row_of = Vec::new(); // request index of every candidate row
        let mut prefix = Vec::new(); // [B, H, A] normalized prefix (0 beyond d)
        let mut mask = Vec::new(); // [B, H]
        let mut noise = Vec::new();
        for (r, req) in requests.iter().enumerate() {
            self.check_obs(req.obs)?;
            self.check_noise(req.noise, req.n)?;
            anyhow::ensure!(
                req.prefix.len() % a == 0 && req.prefix.len() <= h * a,
                "prefix has {} values: not a whole number of actions (A = {a}) up to H = {h}",
                req.prefix.len()
            );
            let d = req.prefix.len() / a;
            let mut p = req.prefix.to_vec();
            self.norm.action.normalize(&mut p);
            p.resize(h * a, 0.0);
            for _ in 0..req.n {
                row_of.push(r);
                prefix.extend_from_slice(&p);
                mask.extend((0..h).map(|i| if i < d { 1.0f32 } else { 0.0 }));
            }
            match req.noise {
                Some(given) => noise.extend_from_slice(given),
                None => noise.extend(fresh_noise(req.n * h * a, rng)),
            }
        }
        let b = row_of.len();
        let len = h * a;
        let offsets: Vec<usize> = requests
            .iter()
            .scan(0, |at, req| {
                let start = *at;
                *at += req.n * len;
                Some(start)
            })
            .chain(std::iter::once(b * len))
            .collect();
        if b == 0 {
            return Ok(Some(SampledBatch {
                actions: vec![],
                noise,
                offsets,
            }));
        }
        let mut out = noise.clone();
        match forward {
            Forward::Fused => {
                let fused = self.fused();
                let per_request =
                    fused.encode_obs(&self.normalized_obs(requests.iter().map(|r| r.obs)));
                let c = fused.channels();
                let obs_emb: Vec<f32> = row_of
                    .iter()
                    .flat_map(|&r| per_request[r * c..(r + 1) * c].iter().copied())
                    .collect();
                // Every example integrates independently: split the rows over the threads,
                // each integrating its share through all Euler steps.
                let parts = threads.clamp(1, b);
                let (per, extra) = (b / parts, b % parts);
                let ranges: Vec<std::ops::Range<usize>> = (0..parts)
                    .scan(0, |start, p| {
                        let len = per + usize::from(p < extra);
                        let r = *start..*start + len;
                        *start += len;
                        Some(r)
                    })
                    .collect();
                // Set by the calling thread when `wanted` says no; every thread stops at its
                // next Euler step.
                let abandoned = AtomicBool::new(false);
                let run = |rows: std::ops::Range<usize>,
                           x: &mut [f32],
                           go_on: &mut dyn FnMut() -> bool| {
                    let mask = &mask[rows.start * h..rows.end * h];
                    let emb = &obs_emb[rows.start * c..rows.end * c];
                    let clean = &prefix[rows.start * h * a..rows.end * h * a];
                    let mut scratch = Scratch::default();
                    self.integrate(x, clean, mask, |x, tau, v| {
                        if !go_on() {
                            return Err(Abandoned.into());
                        }
                        fused.velocity(emb, x, tau, mask, &mut scratch, v);
                        Ok(())
                    })
                };
                let mut asks = || {
                    let go_on = wanted();
                    if !go_on {
                        abandoned.store(true, Ordering::Relaxed);
                    }
                    go_on
                };
                let done = std::thread::scope(|scope| {
                    let mut rest = out.as_mut_slice();
                    let mut shares = Vec::with_capacity(parts);
                    for rows in &ranges {
                        let (mine, tail) = rest.split_at_mut(rows.len() * h * a);
                        rest = tail;
                        shares.push((rows.clone(), mine));
                    }
                    let (first_rows, first) = shares.remove(0);
                    let others: Vec<_> = shares
                        .into_iter()
                        .map(|(rows, x)| {
                            scope.spawn(|| run(rows, x, &mut || !abandoned.load(Ordering::Relaxed)))
                        })
                        .collect();
                    let first = run(first_rows, first, &mut asks);
                    others
                        .into_iter()
                        .try_for_each(|t| {
                            t.join()
                                .map_err(|_| anyhow::anyhow!("a sampling thread panicked"))?
                        })
                        .and(first)
                });
                if abandoned.load(Ordering::Relaxed) {
                    return Ok(None);
                }
                done?;
            }
            Forward::Burn => {
                let device = self.device();
                let obs = self.obs_tensor(requests.iter().map(|r| r.obs), &device);
                let rows: Vec<i64> = row_of.iter().map(|&r| r as i64).collect();
                let rows = Tensor::<1, Int>::from_data(TensorData::new(rows, [b]), &device);
                let obs_emb = self.model.encode_obs(obs).select(0, rows);
                let mask_t =
                    Tensor::<3>::from_data(TensorData::new(mask.clone(), [b, h, 1]), &device);
                self.integrate(&mut out, &prefix, &mask, |x, tau, v| {
                    let x = Tensor::<3>::from_data(TensorData::new(x.to_vec(), [b, h, a]), &device);
                    let tau = Tensor::<1>::full([b], tau, &device);
                    let velocity = self
                        .model
                        .forward(obs_emb.clone(), x, tau, mask_t.clone())
                        .try_into_vec_as::<f32>()
                        .map_err(|e| anyhow::anyhow!("reading the velocity: {e:?}"))?;
                    v.copy_from_slice(&velocity);
                    Ok(())
                })?;
            }
        }
        self.norm.action.denormalize(&mut out);
        // The prefix positions hold the caller's actions exactly.
        for (req, &start) in requests.iter().zip(&offsets) {
            for cand in out[start..start + req.n * len].chunks_mut(len) {
                cand[..req.prefix.len()].copy_from_slice(req.prefix);
            }
        }
        Ok(Some(SampledBatch {
            actions: out,
            noise,
            offsets,
        }))
    }

    /// Euler integration of `x` in place from the noise it holds (tau = 0) to tau = 1, the
    /// prefix tokens (mask 1) held at their clean values before every step:
    /// `x <- x - dtau v(x, tau)`; `velocity(x, tau, v)` writes `v`.
    fn integrate(
        &self,
        x: &mut [f32],
        clean_prefix: &[f32],
        mask: &[f32],
        mut velocity: impl FnMut(&[f32], f32, &mut [f32]) -> anyhow::Result<()>,
    ) -> anyhow::Result<()> {
        let a = self.config.action_dim;
        let dt = 1.0 / self.flow_steps as f32;
        let mut v = vec![0.0; x.len()];
        for k in 0..self.flow_steps {
            for ((token, clean), &m) in x
                .chunks_exact_mut(a)
                .zip(clean_prefix.chunks_exact(a))
                .zip(mask)
            {
                if m == 1.0 {
                    token.copy_from_slice(clean);
                }
            }
            velocity(x, k as f32 * dt, &mut v)?;
            x.iter_mut().zip(&v).for_each(|(x, v)| *x -= v * dt);
        }
        Ok(())
    }

    /// Guided inpainting (inference-time RTC).
    pub fn sample_guided(&self, req: &GuidedRequest, rng: &mut impl Rng) -> anyhow::Result<Chunks> {
        let (h, a, n) = (self.config.horizon, self.config.action_dim, req.n);
        self.check_obs(req.obs)?;
        self.check_noise(req.noise, n)?;
        anyhow::ensure!(
            req.previous.len().is_multiple_of(a) && req.previous.len() <= h * a,
            "previous chunk has {} values: not a whole number of actions up to H",
            req.previous.len()
        );
        let len = req.previous.len() / a;
        anyhow::ensure!(
            req.d <= len,
            "guided: d = {} exceeds the {len} previous actions",
            req.d
        );
        let device = self.device();
        let noise = match req.noise {
            Some(given) => given.to_vec(),
            None => fresh_noise(n * h * a, rng),
        };
        let mut target = req.previous.to_vec();
        self.norm.action.normalize(&mut target);
        target.resize(h * a, 0.0);
        let target = Tensor::<3>::from_data(TensorData::new(target, [1, h, a]), &device);
        let weights = guidance_weights(h, req.d, len);
        let weights = Tensor::<3>::from_data(TensorData::new(weights, [1, h, 1]), &device);
        let obs = self.obs_tensor(std::iter::once(req.obs), &device);
        let obs_emb = self.model.encode_obs(obs).repeat_dim(0, n);
        let no_prefix = Tensor::<3>::zeros([n, h, 1], &device);
        let mut x = Tensor::<3>::from_data(TensorData::new(noise.clone(), [n, h, a]), &device);
        let dt = 1.0 / self.flow_steps as f32;
        for k in 0..self.flow_steps {
            let tau = k as f32 * dt;
            let x_ad = x.clone().autodiff().require_grad();
            let tau_t = Tensor::<1>::full([n], tau, &device);
            let v = self
                .model
                .forward(obs_emb.clone(), x_ad.clone(), tau_t, no_prefix.clone());
            // Predicted clean chunk f(x) = x - (1 - tau) v, and its weighted error to the target.
            let predicted = x_ad.clone() - v.clone() * (1.0 - tau);
            let err = target.clone() - predicted;
            let loss = (err.clone() * err * weights.clone()).sum() * 0.5;
            let grads = loss.backward();
            // g = e^T W df/dx = -d loss / dx
            let g = x_ad
                .grad(&grads)
                .ok_or_else(|| anyhow::anyhow!("guided: no gradient for the chunk"))?
                .neg();
            let v = v.without_autodiff();
            x = x + (v.neg() + g * guidance_strength(tau)) * dt;
        }
        let mut actions: Vec<f32> = x
            .try_into_vec_as::<f32>()
            .map_err(|e| anyhow::anyhow!("reading the sampled chunk: {e:?}"))?;
        self.norm.action.denormalize(&mut actions);
        Ok(Chunks { actions, noise })
    }
}

/// A sampling pass given up because nobody wanted its answers any more.
#[derive(Debug)]
struct Abandoned;

impl std::fmt::Display for Abandoned {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("sampling pass abandoned: every request was cancelled")
    }
}

impl std::error::Error for Abandoned {}
