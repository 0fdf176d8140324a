//! The base policy as a chunk source, in one of the three execution modes compared in the
//! paper: naive (stale observation, no prefix), inference-time RTC (guided inpainting) and
//! training-time RTC (prefix conditioning).

use anyhow::{Result, bail};
use rand_chacha::ChaCha8Rng;
use rtexpo_nets::{BasePolicy, ChunkRequest, GuidedRequest};
use rtexpo_tasks::Observation;

use crate::schedule::{ChunkSource, NextChunk};

/// How the in-flight actions are taken into account.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExecMode {
    /// Ignore them: sample from the stale observation alone.
    Naive,
    /// Guided inpainting toward the previous chunk (Black et al. 2025).
    RtcGuided,
    /// Condition on them as a clean prefix (training-time RTC).
    RtcPrefix,
}

impl ExecMode {
    pub const NAMES: [&str; 3] = ["naive", "rtc-guided", "rtc-prefix"];

    pub fn name(self) -> &'static str {
        match self {
            Self::Naive => "naive",
            Self::RtcGuided => "rtc-guided",
            Self::RtcPrefix => "rtc-prefix",
        }
    }
}

impl std::str::FromStr for ExecMode {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        Ok(match s {
            "naive" => Self::Naive,
            "rtc-guided" => Self::RtcGuided,
            "rtc-prefix" => Self::RtcPrefix,
            other => bail!("unknown mode '{other}' (known: {})", Self::NAMES.join(", ")),
        })
    }
}

/// Samples one chunk from the base policy per request.
pub struct PolicySource<'p> {
    pub policy: &'p BasePolicy,
    pub mode: ExecMode,
    pub rng: ChaCha8Rng,
    next: Option<Vec<f32>>,
}

impl<'p> PolicySource<'p> {
    pub fn new(policy: &'p BasePolicy, mode: ExecMode, rng: ChaCha8Rng) -> Self {
        Self {
            policy,
            mode,
            rng,
            next: None,
        }
    }
}

impl ChunkSource for PolicySource<'_> {
    fn request(&mut self, next: &NextChunk) -> Result<()> {
        let obs = &next.obs.policy;
        let chunk = match self.mode {
            ExecMode::RtcGuided if !next.previous.is_empty() => {
                let h = self.policy.horizon() * self.policy.action_dim();
                let previous = &next.previous[..next.previous.len().min(h)];
                let req = GuidedRequest {
                    obs,
                    previous,
                    d: next.d,
                    n: 1,
                    noise: None,
                };
                self.policy.sample_guided(&req, &mut self.rng)?
            }
            mode => {
                let prefix = if mode == ExecMode::RtcPrefix {
                    next.prefix
                } else {
                    &[]
                };
                let req = ChunkRequest {
                    obs,
                    prefix,
                    n: 1,
                    noise: None,
                };
                self.policy.sample(&[req], &mut self.rng)?.remove(0)
            }
        };
        self.next = Some(chunk.actions);
        Ok(())
    }

    fn take(&mut self, _latest: &Observation) -> Result<Vec<f32>> {
        self.next
            .take()
            .ok_or_else(|| anyhow::anyhow!("take() before request()"))
    }
}
