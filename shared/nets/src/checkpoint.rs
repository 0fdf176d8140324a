//! Base-policy checkpoints: one file holding the model config, the normalization statistics,
//! metadata and the weights (burnpack), checked by a CRC so a damaged file is refused with a
//! clear error instead of loading garbage.
//!
//! Layout (little endian):
//! `b"RTXPCKPT" | u32 format | u32 header_len | header JSON | u64 weights_len | weights | u32 crc32`
//! where the CRC covers everything before it.

use std::path::Path;

use anyhow::{Context, Result, anyhow, bail, ensure};
use burn::module::Module;
use burn::prelude::*;
use burn::store::ModuleRecord;
use burn::tensor::Bytes;
use serde::{Deserialize, Serialize};

use crate::flow::FlowConfig;
use crate::normalize::Normalizer;
use crate::policy::BasePolicy;

const MAGIC: &[u8; 8] = b"RTXPCKPT";
const FORMAT: u32 = 1;

/// Everything in a checkpoint besides the weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointHeader {
    /// The task the policy was trained on.
    pub task: String,
    pub model: FlowConfig,
    pub norm: Normalizer,
    /// Euler steps used when sampling.
    pub flow_steps: usize,
    /// Policy version (0 = pretrained; the learner increments it).
    pub version: u64,
    /// Free-form provenance (command, steps, loss).
    #[serde(default)]
    pub meta: serde_json::Value,
}

/// Writes `policy` to `path` atomically (a temporary file renamed into place).
pub fn save(
    path: &Path,
    task: &str,
    policy: &BasePolicy,
    version: u64,
    meta: serde_json::Value,
) -> Result<()> {
    let header = CheckpointHeader {
        task: task.to_string(),
        model: policy.config.clone(),
        norm: policy.norm.clone(),
        flow_steps: policy.flow_steps,
        version,
        meta,
    };
    crate::state::write_atomic(path, &encode(&header, policy)?)
}

/// Serializes a policy into checkpoint bytes.
pub fn encode(header: &CheckpointHeader, policy: &BasePolicy) -> Result<Vec<u8>> {
    let header_json = serde_json::to_vec(header)?;
    let weights = policy
        .model()
        .clone()
        .into_record()
        .into_bytes()
        .map_err(|e| anyhow!("serializing weights: {e:?}"))?;
    let mut out = Vec::with_capacity(weights.len() + header_json.len() + 32);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&FORMAT.to_le_bytes());
    out.extend_from_slice(&(header_json.len() as u32).to_le_bytes());
    out.extend_from_slice(&header_json);
    out.extend_from_slice(&(weights.len() as u64).to_le_bytes());
    out.extend_from_slice(&weights);
    let crc = crc32fast::hash(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    Ok(out)
}

/// Reads a checkpoint onto `device`. Every failure is one line naming the file and the problem.
pub fn load(path: &Path, device: &Device) -> Result<(CheckpointHeader, BasePolicy)> {
    let bytes = std::fs::read(path)
        .with_context(|| format!("checkpoint {}: cannot read", path.display()))?;
    decode(&bytes, device).map_err(|e| anyhow!("checkpoint {}: {e}", path.display()))
}

/// Parses checkpoint bytes.
pub fn decode(bytes: &[u8], device: &Device) -> Result<(CheckpointHeader, BasePolicy)> {
    let mut cur = Cursor { bytes, at: 0 };
    if cur.take(8, "magic number")? != MAGIC {
        bail!("not an rtexpo checkpoint (bad magic number)");
    }
    let format = u32::from_le_bytes(cur.take(4, "format")?.try_into()?);
    ensure!(
        format == FORMAT,
        "unsupported checkpoint format {format} (this build reads {FORMAT})"
    );
    let header_len = u32::from_le_bytes(cur.take(4, "header length")?.try_into()?) as usize;
    let header_bytes = cur.take(header_len, "header")?;
    let weights_len = u64::from_le_bytes(cur.take(8, "weights length")?.try_into()?) as usize;
    let weights = cur.take(weights_len, "weights")?.to_vec();
    let body_len = cur.at;
    let crc = u32::from_le_bytes(cur.take(4, "checksum")?.try_into()?);
    ensure!(
        cur.at == bytes.len(),
        "{} unexpected bytes after the checksum",
        bytes.len() - cur.at
    );
    ensure!(
        crc32fast::hash(&bytes[..body_len]) == crc,
        "checksum mismatch (the file is corrupt)"
    );
    let header: CheckpointHeader =
        serde_json::from_slice(header_bytes).map_err(|e| anyhow!("header: {e}"))?;
    header.model.validate()?;
    header
        .norm
        .validate(header.model.obs_dim, header.model.action_dim)?;
    ensure!(header.flow_steps > 0, "header: flow_steps must be > 0");
    let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(weights))
        .map_err(|e| anyhow!("weights: {e:?}"))?;
    let model = header
        .model
        .init(device)
        .try_load_record(record)
        .map_err(|e| anyhow!("weights do not match the model config: {e:?}"))?;
    let policy = BasePolicy::new(
        header.model.clone(),
        header.norm.clone(),
        model,
        header.flow_steps,
    );
    Ok((header, policy))
}

/// Reads consecutive fields of a byte buffer.
struct Cursor<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8]> {
        ensure!(
            self.bytes.len().saturating_sub(self.at) >= n,
            "truncated file (ends inside the {what})"
        );
        let s = &self.bytes[self.at..self.at + n];
        self.at += n;
        Ok(s)
    }
}
