//! The request protocol with the inference server: what a request carries for the method, and
//! the actor as the timeline's [`ChunkSource`] (ask, then take the response at the boundary,
//! asking again if the server lost or refused it).

use std::time::Duration;

use anyhow::{Result, anyhow};
use rtexpo_config::Acts;
use rtexpo_ipc::{ChunkRequest, IpcError};
use rtexpo_rollout::{ChunkSource, NextChunk};
use rtexpo_tasks::{Observation, Step};
use tracing::warn;

use crate::actor::{Actor, Stopped};

impl Actor {
    /// Notes a request about to be made from `obs` with `prefix` in flight; DSRL picks the
    /// noise it is sent with.
    pub(crate) fn prepare_request(&mut self, obs: &Observation, prefix: &[f32]) -> Result<()> {
        self.builder.requested(obs, prefix);
        if self.method.def().acts == Acts::NoisePolicy {
            let (latent, noise) = self.chooser.latent(&obs.critic)?;
            self.builder.requested_latent(&latent);
            self.request_noise = Some(noise);
        }
        Ok(())
    }

    /// Sends a chunk request (the server answers asynchronously) whose answer is due `slack`
    /// from now (zero: at once). Methods without prefix inpainting send none (d = 0 to the
    /// base policy; the window still starts at the timeline's d).
    pub(crate) fn send_request(
        &mut self,
        obs: &[f32],
        prefix: &[f32],
        slack: Duration,
    ) -> Result<u64, IpcError> {
        // whole microseconds (0 on the wire: at once)
        let slack_us = slack.as_micros().min(u32::MAX as u128) as u32;
        let prefix = if self.method.prefix() { prefix } else { &[] };
        let req = ChunkRequest {
            obs,
            prefix,
            d: (prefix.len() / self.dims.action_dim) as u32,
            n: self.candidates as u32,
            horizon: self.dims.horizon as u32,
            action_dim: self.dims.action_dim as u32,
            policy_version: self.version(),
            obs_stamp_ns: 0,
            slack_us,
            noise: self.request_noise.as_deref(),
        };
        self.client.request(&req)
    }
}

/// How long to wait before asking again after `failures` failed attempts in a row (at least
/// 1): 100 ms doubling to 1.6 s.
pub(crate) fn retry_delay(failures: u32) -> Duration {
    Duration::from_millis(100 << failures.saturating_sub(1).min(4))
}

impl Actor {
    /// Asks again for the last request's chunk. While that fails (no server to ask), it waits
    /// between attempts, 100 ms doubling to 1.6 s, and says so at attempts 1, 2, 4, 8, ...
    /// (`failures` counts them; a sent request resets it).
    fn resend(&mut self, failures: &mut u32) -> Result<()> {
        let (o, p) = self
            .last_request
            .clone()
            .ok_or_else(|| anyhow!("take() before request()"))?;
        self.degraded.chunk_resends += 1;
        // the boundary it was for has passed: at once
        match self.send_request(&o, &p, Duration::ZERO) {
            Ok(_) => *failures = 0,
            Err(e) => {
                *failures += 1;
                if failures.is_power_of_two() {
                    warn!(error = %e, attempts = *failures, "chunk request not sent; retrying");
                }
                std::thread::sleep(retry_delay(*failures));
            }
        }
        Ok(())
    }
}

impl ChunkSource for Actor {
    fn request(&mut self, next: &NextChunk) -> Result<()> {
        self.refresh_weights()?;
        if self.method.def().acts == Acts::StepPolicy {
            // RLPD: its own policy on the current observation (d = 0), no server.
            self.builder.requested(next.obs, next.prefix);
            let (_, held) = self.chooser.latent(&next.obs.critic)?;
            self.local_chunk = Some(held);
            return Ok(());
        }
        self.prepare_request(next.obs, next.prefix)?;
        self.last_request = Some((next.obs.policy.clone(), next.prefix.to_vec()));
        self.pending_d = next.d;
        let mut attempts = 0u32;
        loop {
            // No slack: on the chunk-delay timeline the actor waits for the answer (simulated
            // time stands still), so every millisecond a server waits for a bigger batch is
            // lost. A wall-clock actor sends the time to its boundary (`wallclock.rs`).
            match self.send_request(&next.obs.policy, next.prefix, Duration::ZERO) {
                Ok(_) => return Ok(()),
                Err(IpcError::NoServer(e)) => {
                    if self.stopping() {
                        return Err(Stopped.into());
                    }
                    attempts += 1;
                    // Quiet while a server starts up (about 1 s), then at doubling intervals.
                    if attempts >= 16 && attempts.is_power_of_two() {
                        warn!(error = %e, attempts, "no inference server yet; waiting for one");
                    }
                    std::thread::sleep(Duration::from_millis(50));
                }
                Err(e) => return Err(e.into()),
            }
        }
    }

    fn take(&mut self, latest: &Observation) -> Result<Vec<f32>> {
        if let Some(chunk) = self.local_chunk.take() {
            self.start_chunk(latest, &chunk[..self.dims.action_dim])?;
            return Ok(chunk);
        }
        let mut failures = 0u32;
        let mut waited = 0u32;
        let resp = loop {
            match self.client.wait(Duration::from_millis(100)) {
                // Fault injection: as if the server had lost it (asked again below).
                Ok(Some(_)) if self.drop_response() => self.resend(&mut failures)?,
                Ok(Some(r)) => break r,
                Ok(None) => {
                    if self.stopping() {
                        return Err(Stopped.into());
                    }
                    // Every 300 ms without an answer: a killed server's port looks connected
                    // until its node is cleaned up; then its requests read as dropped.
                    waited += 1;
                    if waited.is_multiple_of(3) {
                        self.client.reap_dead_servers();
                    }
                    if self.client.in_flight() == 0 {
                        self.resend(&mut failures)?;
                    }
                }
                Err(e) => {
                    // Rejected, dropped or malformed: ask again (the server may have restarted).
                    warn!(error = %e, "chunk request failed; asking again");
                    if self.stopping() {
                        return Err(Stopped.into());
                    }
                    std::thread::sleep(Duration::from_millis(50));
                    self.resend(&mut failures)?;
                }
            }
        };
        self.note_response(&resp);
        let d = self.pending_d;
        self.choose(latest, &resp, d)
    }

    fn observe(&mut self, action: &[f32], step: &Step) {
        if let Err(e) = self.stepped(action, step) {
            warn!(error = format!("{e:#}"), "step not recorded");
        }
    }
}
