//! The networks the actor runs at every chunk boundary, and their wire format.
//!
//! Inputs are standardized: the critic observation with statistics of the demonstrations, the
//! action windows per action dimension with the base policy's action statistics (tiled over
//! the C steps of a window). An edit is measured in edit units: by default (config
//! `rl.edit_scale_in_quantile_units`) half the demonstrations' 1st-to-99th percentile range of
//! each action dimension, the quantile normalization of pi0.5, the paper's base policy, so that
//! `beta = 0.1` means the same on every task; without it, raw action units. Edits are zero on
//! masked action dimensions; in the standardized window an edit `e` is `e * mask * unit / std`
//! ([`ActorNetsHeader::edit_gain`]).

use anyhow::{Context, Result, anyhow, bail, ensure};
use burn::module::Module;
use burn::prelude::*;
use burn::store::ModuleRecord;
use burn::tensor::Bytes;
use rtexpo_nets::critic::{CriticConfig, CriticEnsemble};
use rtexpo_nets::edit::{EditConfig, EditPolicy};
use rtexpo_nets::normalize::Stats;
use serde::{Deserialize, Serialize};

pub use rtexpo_rollout::AgentDims;

/// Input standardization shared by critic, filter and edit policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InputNorm {
    pub critic_obs: Stats,
    /// Per action dimension (the base policy's action statistics).
    pub action: Stats,
    /// Per action dimension, half the demonstrations' 1st-to-99th percentile range: the unit
    /// of edits. pi0.5, the paper's base policy, normalizes actions with these quantiles
    /// ([q01, q99] -> [-1, 1]) and the edit scale beta applies there. `None`: edits in raw
    /// action units.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub action_half_range: Option<Vec<f32>>,
}

impl InputNorm {
    /// Standardized critic observations (rows concatenated), clipped like policy observations.
    pub fn critic_obs(&self, raw: &[f32]) -> Vec<f32> {
        let mut x = raw.to_vec();
        self.critic_obs.normalize(&mut x);
        for v in &mut x {
            *v = v.clamp(-10.0, 10.0);
        }
        x
    }
    /// Standardized actions (any whole number of actions).
    pub fn actions(&self, raw: &[f32]) -> Vec<f32> {
        let mut x = raw.to_vec();
        self.action.normalize(&mut x);
        x
    }
    /// Raw actions from standardized ones.
    pub fn raw_actions(&self, normalized: &[f32]) -> Vec<f32> {
        let mut x = normalized.to_vec();
        self.action.denormalize(&mut x);
        x
    }
}

/// What the actor needs from the learner: the target critic ensemble (every execution-time Q
/// evaluation samples two of its members), the edit policy, and how to standardize inputs.
#[derive(Debug, Clone)]
pub struct ActorNets {
    pub header: ActorNetsHeader,
    pub critic: CriticEnsemble,
    pub edit: EditPolicy,
}

/// The JSON header of the actor-weights blob.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActorNetsHeader {
    pub dims: AgentDims,
    pub critic: CriticConfig,
    pub edit: EditConfig,
    pub norm: InputNorm,
    /// Per window value (D = C x A): how an edit (edit policy output) moves the standardized
    /// window, `mask x unit / std` of its action dimension (0 on masked dimensions; `unit`
    /// is [`InputNorm::action_half_range`], or 1).
    pub edit_gain: Vec<f32>,
    /// Weights version (update calls done + 1).
    pub version: u64,
}

const MAGIC: &[u8; 8] = b"RTXPACTR";
const FORMAT: u32 = 1;

/// Serialization format code of the actor-weights blob on the weights channel.
pub const WEIGHTS_FORMAT: u32 = 0x4143_5452; // "ACTR"

fn module_bytes<M: Module>(m: &M) -> Result<Vec<u8>> {
    m.clone()
        .into_record()
        .into_bytes()
        .map(|b| b.to_vec())
        .map_err(|e| anyhow!("serializing weights: {e:?}"))
}

impl ActorNets {
    /// Fresh networks on `device`.
    pub fn init(
        dims: AgentDims,
        norm: InputNorm,
        action_mask: &[f32],
        hidden: &[usize],
        ensemble: usize,
        edit_scale: f32,
        device: &Device,
    ) -> Self {
        assert_eq!(
            action_mask.len(),
            dims.action_dim,
            "one mask value per action dimension"
        );
        let edit_gain = (0..dims.window_dim())
            .map(|i| {
                let j = i % dims.action_dim;
                let unit = norm.action_half_range.as_ref().map_or(1.0, |r| r[j]);
                action_mask[j] * unit / norm.action.std[j].max(1e-3)
            })
            .collect();
        let edit = EditConfig::new(dims.critic_obs_dim, dims.window_dim(), edit_scale);
        let critic_input = dims.critic_input_dim();
        Self::build(
            dims,
            norm,
            critic_input,
            edit,
            edit_gain,
            hidden,
            ensemble,
            device,
        )
    }

    /// The same networks with a fresh edit policy whose first edits are centred at zero with
    /// pre-squash standard deviation `std` ([`EditConfig::initial_std`]).
    pub fn with_initial_edit_std(mut self, std: f32, device: &Device) -> Self {
        self.header.edit.initial_std = Some(std);
        self.edit = self.header.edit.init(device);
        self
    }

    /// The same networks with every critic's output layer at zero ([`CriticEnsemble::with_zero_heads`]).
    pub fn with_zero_critic_heads(mut self, device: &Device) -> Self {
        self.critic = self.critic.with_zero_heads(device);
        self
    }

    /// Fresh DSRL networks: the noise policy (observation -> `M tanh(u)`, one noise vector of
    /// `A` values) in the edit slot and the critic Q(s, eps) over it.
    pub fn init_noise_space(
        dims: AgentDims,
        norm: InputNorm,
        hidden: &[usize],
        ensemble: usize,
        noise_scale: f32,
        device: &Device,
    ) -> Self {
        let edit = EditConfig {
            obs_only: true,
            ..EditConfig::new(dims.critic_obs_dim, dims.action_dim, noise_scale)
        };
        let critic_input = dims.critic_obs_dim + dims.action_dim;
        let gain = vec![0.0; dims.window_dim()];
        Self::build(
            dims,
            norm,
            critic_input,
            edit,
            gain,
            hidden,
            ensemble,
            device,
        )
    }

    #[allow(clippy::too_many_arguments)]
    fn build(
        dims: AgentDims,
        norm: InputNorm,
        critic_input: usize,
        mut edit: EditConfig,
        edit_gain: Vec<f32>,
        hidden: &[usize],
        ensemble: usize,
        device: &Device,
    ) -> Self {
        let mut critic = CriticConfig::new(critic_input);
        critic.hidden = hidden.to_vec();
        critic.ensemble = ensemble;
        edit.hidden = hidden.to_vec();
        Self {
            critic: critic.init(device),
            edit: edit.init(device),
            header: ActorNetsHeader {
                dims,
                critic,
                edit,
                norm,
                edit_gain,
                version: 0,
            },
        }
    }

    /// The blob: magic, format, header JSON, critic record, edit record, CRC32 of it all.
    pub fn encode(&self) -> Result<Vec<u8>> {
        let header = serde_json::to_vec(&self.header)?;
        let critic = module_bytes(&self.critic)?;
        let edit = module_bytes(&self.edit)?;
        let mut out = Vec::with_capacity(header.len() + critic.len() + edit.len() + 64);
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&FORMAT.to_le_bytes());
        for part in [&header, &critic, &edit] {
            out.extend_from_slice(&(part.len() as u64).to_le_bytes());
            out.extend_from_slice(part);
        }
        let crc = crc32fast::hash(&out);
        out.extend_from_slice(&crc.to_le_bytes());
        Ok(out)
    }

    /// Parses a blob onto `device`; every failure is one line.
    pub fn decode(bytes: &[u8], device: &Device) -> Result<Self> {
        ensure!(
            bytes.len() >= 16,
            "actor weights: truncated ({} bytes)",
            bytes.len()
        );
        let (body, crc) = bytes.split_at(bytes.len() - 4);
        ensure!(
            crc32fast::hash(body) == u32::from_le_bytes(crc.try_into()?),
            "actor weights: checksum mismatch"
        );
        if &body[..8] != MAGIC {
            bail!("actor weights: bad magic number");
        }
        let format = u32::from_le_bytes(body[8..12].try_into()?);
        ensure!(
            format == FORMAT,
            "actor weights: unsupported format {format}"
        );
        let mut at = 12;
        let mut parts = Vec::new();
        for what in ["header", "critic", "edit"] {
            ensure!(
                body.len() >= at + 8,
                "actor weights: truncated before the {what}"
            );
            let len = u64::from_le_bytes(body[at..at + 8].try_into()?) as usize;
            at += 8;
            ensure!(
                body.len() >= at + len,
                "actor weights: truncated inside the {what}"
            );
            parts.push(&body[at..at + len]);
            at += len;
        }
        ensure!(at == body.len(), "actor weights: trailing bytes");
        let header: ActorNetsHeader =
            serde_json::from_slice(parts[0]).context("actor weights: header")?;
        let load = |b: &[u8]| {
            ModuleRecord::from_bytes(Bytes::from_bytes_vec(b.to_vec()))
                .map_err(|e| anyhow!("actor weights: {e:?}"))
        };
        let critic = header
            .critic
            .init(device)
            .try_load_record(load(parts[1])?)
            .map_err(|e| anyhow!("actor weights: critic does not match its config: {e:?}"))?;
        let edit = header
            .edit
            .init(device)
            .try_load_record(load(parts[2])?)
            .map_err(|e| anyhow!("actor weights: edit policy does not match its config: {e:?}"))?;
        Ok(Self {
            header,
            critic,
            edit,
        })
    }

    pub fn version(&self) -> u64 {
        self.header.version
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn nets() -> ActorNets {
        let dims = AgentDims {
            critic_obs_dim: 5,
            policy_obs_dim: 4,
            action_dim: 3,
            horizon: 6,
            exec_horizon: 2,
            delay: 1,
        };
        let norm = InputNorm {
            critic_obs: Stats::identity(5),
            action: Stats {
                mean: vec![0.0; 3],
                std: vec![0.5, 0.25, 1.0],
            },
            action_half_range: None,
        };
        ActorNets::init(
            dims,
            norm,
            &[1.0, 1.0, 0.0],
            &[8],
            3,
            0.1,
            &crate::tests_device(),
        )
    }

    #[test]
    fn blob_round_trips_and_damage_is_one_line() {
        let n = nets();
        assert_eq!(n.header.edit_gain, vec![2.0, 4.0, 0.0, 2.0, 4.0, 0.0]);
        // In quantile units an edit of 1 moves the action by its half range.
        let mut norm = n.header.norm.clone();
        norm.action_half_range = Some(vec![0.25, 0.5, 1.0]);
        let q = ActorNets::init(
            n.header.dims.clone(),
            norm,
            &[1.0, 1.0, 0.0],
            &[8],
            3,
            0.1,
            &crate::tests_device(),
        );
        assert_eq!(q.header.edit_gain, vec![0.5, 2.0, 0.0, 0.5, 2.0, 0.0]);
        let bytes = n.encode().unwrap();
        let back = ActorNets::decode(&bytes, &crate::tests_device()).unwrap();
        assert_eq!(back.header, n.header);
        let mut bad = bytes.clone();
        bad[bytes.len() / 2] ^= 0xFF;
        let e = ActorNets::decode(&bad, &crate::tests_device())
            .unwrap_err()
            .to_string();
        assert!(e.contains("checksum") && !e.contains('\n'), "{e}");
        let e = ActorNets::decode(&bytes[..100], &crate::tests_device())
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("actor weights:"), "{e}");
    }
}
