//! Execution-time edit + Q selection over the N base chunks of one response (paper 4.2):
//! what the actor runs at every chunk boundary (and `rtexpo bench system` times).

use std::time::Instant;

use crate::actor_nets::ActorNets;
use crate::edit_select::{Scorer, edit_and_select, sample_pair};
use anyhow::{Result, anyhow};
use burn::prelude::*;
use rand_chacha::ChaCha8Rng;
use rtexpo_nets::edit_fused::FusedEdit;
use rtexpo_nets::ensemble::Ensemble;

/// The chunk to execute and how it was chosen.
#[derive(Debug, Clone)]
pub struct Chosen {
    /// `H x A` raw actions: the chosen base chunk with its window `[d, d + C)` replaced by the
    /// chosen (possibly edited) window.
    pub chunk: Vec<f32>,
    /// The base policy's window `[d, d + C)` of that chunk, before any edit (raw).
    pub base_window: Vec<f32>,
    /// The chosen candidate was an edited window.
    pub edited: bool,
    /// Its score, min of the two sampled critics.
    pub q: f32,
    /// Mean |edit| of the chosen candidate's edit (edit units, `InputNorm::action_half_range`; 0 for a base
    /// window).
    pub edit_size: f32,
    /// Selection time (edits + Q evaluations + argmax).
    pub ms: f64,
}

pub struct Chooser {
    /// Set through [`Self::set_nets`] (the critics' plain copy goes with them).
    nets: ActorNets,
    /// The critics of `nets` on plain buffers.
    scorer: Scorer,
    /// The edit policy of `nets` on plain buffers.
    edit: FusedEdit,
    rng: ChaCha8Rng,
    device: Device,
}

impl Chooser {
    pub fn new(nets: ActorNets, rng: ChaCha8Rng) -> Self {
        Self {
            scorer: Scorer::new(Ensemble::from_burn(&nets.critic)),
            edit: FusedEdit::from_burn(&nets.edit),
            nets,
            rng,
            device: rtexpo_nets::device::inference(),
        }
    }

    pub fn nets(&self) -> &ActorNets {
        &self.nets
    }

    /// New weights (from the learner).
    pub fn set_nets(&mut self, nets: ActorNets) {
        // the scorer's buffers stay: no allocation on the first selection after new weights
        self.scorer.critic = Ensemble::from_burn(&nets.critic);
        self.edit = FusedEdit::from_burn(&nets.edit);
        self.nets = nets;
    }

    /// DSRL: the noise policy's action on `critic_obs` (`M tanh(u)`, `A` values) and the
    /// base policy's initial noise it stands for, tiled over the horizon (`H x A`).
    pub fn latent(&mut self, critic_obs: &[f32]) -> Result<(Vec<f32>, Vec<f32>)> {
        use rand::Rng;
        let header = &self.nets.header;
        let (h, a) = (header.dims.horizon, header.dims.action_dim);
        let obs = header.norm.critic_obs(critic_obs);
        let o = obs.len();
        let obs = Tensor::<2>::from_data(TensorData::new(obs, [1, o]), &self.device);
        let z: Vec<f32> = (0..a)
            .map(|_| self.rng.sample(rand_distr::StandardNormal))
            .collect();
        let z = Tensor::<2>::from_data(TensorData::new(z, [1, a]), &self.device);
        let latent: Vec<f32> = self
            .nets
            .edit
            .sample_obs(obs, z, header.edit.scale)
            .edit
            .try_into_vec_as::<f32>()
            .map_err(|e| anyhow!("reading the noise action: {e:?}"))?;
        let noise = latent.iter().copied().cycle().take(h * a).collect();
        Ok((latent, noise))
    }

    /// Edits the window `[d, d + C)` of each of the `n` chunks (`n x H x A` raw) on the latest
    /// critic observation and returns the best of the 2n.
    pub fn choose(
        &mut self,
        latest_critic: &[f32],
        chunks: &[f32],
        n: usize,
        d: usize,
    ) -> Result<Chosen> {
        let start = Instant::now();
        let dims = &self.nets.header.dims;
        let (h, a, c) = (dims.horizon, dims.action_dim, dims.exec_horizon);
        anyhow::ensure!(
            chunks.len() == n * h * a,
            "{} chunk values, expected N x H x A = {}",
            chunks.len(),
            n * h * a
        );
        anyhow::ensure!(d + c <= h, "d + C = {} exceeds H = {h}", d + c);
        let norm = &self.nets.header.norm;
        let dd = c * a;
        let mut windows = Vec::with_capacity(n * dd);
        for k in 0..n {
            let w = &chunks[k * h * a + d * a..k * h * a + (d + c) * a];
            windows.extend(norm.actions(w));
        }
        let obs = norm.critic_obs(latest_critic);
        let pair = sample_pair(self.nets.header.critic.ensemble, &mut self.rng);
        let sel = edit_and_select(
            &mut self.scorer,
            pair,
            &mut self.edit,
            self.nets.header.edit.scale,
            &self.nets.header.edit_gain,
            &obs,
            &windows,
            n,
            &mut self.rng,
        )?;
        let best = sel.best[0];
        let base = best % n;
        let window = &sel.window;
        let q = sel.scores[best];
        let edit_size = if best >= n {
            let e = &sel.edits[base * dd..(base + 1) * dd];
            e.iter().map(|v| v.abs()).sum::<f32>() / dd as f32
        } else {
            0.0
        };
        let mut chunk = chunks[base * h * a..(base + 1) * h * a].to_vec();
        let base_window = chunk[d * a..(d + c) * a].to_vec();
        chunk[d * a..(d + c) * a].copy_from_slice(&norm.raw_actions(window));
        Ok(Chosen {
            chunk,
            base_window,
            edited: best >= n,
            q,
            edit_size,
            ms: start.elapsed().as_secs_f64() * 1e3,
        })
    }
}
