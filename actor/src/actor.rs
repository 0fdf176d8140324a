//! The actor's state and what it does at the events of an episode: take new weights, choose a
//! chunk at a boundary (the method's way of acting), open and close transitions, publish them.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Result;
use rtexpo_config::{Acts, Method};
use rtexpo_ipc::{
    ChunkClient, ChunkResponse, ControlCommand, ControlPublisher, ControlSubscriber,
    RecordPublisher, WeightsSubscriber,
};
use rtexpo_log::ScalarLog;
use rtexpo_nets::device;
use rtexpo_rollout::{ChunkTransition, TransitionWire};
use rtexpo_select::{ActorNets, AgentDims, Chooser};
use rtexpo_tasks::{Observation, Step};
use tracing::{info, warn};

use crate::builder::Builder;
use crate::outbox::{Outbox, Pending};

/// What went wrong and was lived through, counted (in the summary and the MCAP log).
#[derive(Debug, Default, Clone, serde::Serialize)]
pub(crate) struct Degraded {
    /// Episode-end waits for the learner that ran out (`--learner-timeout-s`); the actor went
    /// on with its last weights.
    pub learner_timeouts: u64,
    /// Weights blobs refused (corrupt, or of other sizes).
    pub weights_refused: u64,
    /// Observations with a non-finite value, replaced by the last finite one.
    pub bad_observations: u64,
    /// Chunk requests sent again (the server lost, refused or never answered one).
    pub chunk_resends: u64,
    /// Chunk responses dropped on purpose (fault injection).
    pub responses_dropped: u64,
    /// Times chunk requests moved to another inference server (away from a gone one, or
    /// back to the home server).
    pub server_failovers: u64,
}

/// Why acting stopped early.
#[derive(Debug)]
pub(crate) struct Stopped;
impl std::fmt::Display for Stopped {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "stopped")
    }
}
impl std::error::Error for Stopped {}

/// Everything an actor holds while it acts.
pub struct Actor {
    pub(crate) dims: AgentDims,
    pub(crate) method: Method,
    pub(crate) candidates: usize,
    pub(crate) client: ChunkClient,
    pub(crate) weights: WeightsSubscriber,
    pub(crate) control: ControlSubscriber,
    pub(crate) announce: ControlPublisher,
    pub(crate) transitions: RecordPublisher,
    /// The learner's acknowledgements of stored transitions.
    pub(crate) acks: ControlSubscriber,
    /// Sent, not yet acknowledged.
    pub(crate) outbox: Outbox,
    /// Resend the outbox at the next chance (a new learner incarnation appeared).
    pub(crate) resend_now: bool,
    /// How long an episode end waits for the learner before going on without it.
    pub(crate) learner_timeout: Duration,
    pub(crate) degraded: Degraded,
    /// This actor's index (its sender id).
    pub(crate) index: u32,
    /// Fault injection: the fraction of chunk responses dropped, the log-normal sigma of the
    /// injected latency, and their RNG.
    pub(crate) drop_responses: f64,
    pub(crate) inject_jitter: f64,
    pub(crate) fault_rng: rand_chacha::ChaCha8Rng,
    /// Non-finite sensor readings replaced (by the [`crate::sensor::Sensor`]).
    pub(crate) bad_observations: Arc<std::sync::atomic::AtomicU64>,
    pub(crate) wire: TransitionWire,
    pub(crate) chooser: Chooser,
    pub(crate) builder: Builder,
    pub(crate) log: Option<ScalarLog>,
    /// Log the robot scene at every control step (`/actor<i>/scene`, for Foxglove).
    pub(crate) log_scene: bool,
    pub(crate) stop: Arc<AtomicBool>,
    pub(crate) shutdown: bool,
    /// Publish transitions (false while evaluating).
    pub(crate) training: bool,
    pub(crate) train_enabled: bool,
    /// What the last request asked for (re-sent if the server lost it).
    pub(crate) last_request: Option<(Vec<f32>, Vec<f32>)>,
    /// DSRL: the initial noise of the request made last (sent with it and with any resend).
    pub(crate) request_noise: Option<Vec<f32>>,
    /// RLPD: the action its policy chose at the last request, held over the horizon.
    pub(crate) local_chunk: Option<Vec<f32>>,
    pub(crate) pending_d: usize,
    pub(crate) sent: u64,
    pub(crate) learner_accounted: u64,
    pub(crate) env_steps: u64,
    pub(crate) chunks: u64,
    pub(crate) edited_wins: u64,
    pub(crate) selection_ms: Vec<f64>,
    pub(crate) rtt_ms: Vec<f64>,
    pub(crate) rtt_minus_model_us: Vec<f64>,
}

impl Actor {
    pub(crate) fn stopping(&mut self) -> bool {
        while let Ok(Some(m)) = self.control.try_recv() {
            match m.command() {
                Some(ControlCommand::Shutdown) => self.shutdown = true,
                Some(ControlCommand::Progress) => {
                    if self.outbox.learner_seen(m.arg) {
                        // A restarted learner starts its count from what it resumed.
                        self.learner_accounted = m.count;
                        self.resend_now = true;
                    }
                    self.learner_accounted = self.learner_accounted.max(m.count)
                }
                _ => {}
            }
        }
        self.pump_outbox();
        self.shutdown || self.stop.load(Ordering::SeqCst)
    }

    /// Takes the learner's acknowledgements and sends again what is due (see [`Outbox`]).
    pub(crate) fn pump_outbox(&mut self) {
        let (me, incarnation) = (self.index, self.transitions.incarnation());
        while let Ok(Some(m)) = self.acks.try_recv() {
            if m.command() == Some(ControlCommand::Ack)
                && m.flags == me
                && m.arg == incarnation as u64
            {
                self.resend_now |= self.outbox.ack(m.count, m.value as u64);
            }
        }
        let now = std::mem::take(&mut self.resend_now);
        let (wire, publisher) = (&self.wire, &mut self.transitions);
        let mut resent = 0;
        for p in self.outbox.due(now) {
            match wire.republish(publisher, &p.t, p.index, p.seq) {
                Ok(_) => resent += 1,
                Err(e) => {
                    warn!(error = %e, seq = p.seq, "transition not sent again");
                    break;
                }
            }
        }
        if resent > 0 {
            info!(
                resent,
                unacked = self.outbox.len(),
                acked = self.outbox.acked(),
                "transitions sent again (not acknowledged by the learner)"
            );
            if let Some(log) = &mut self.log {
                let _ = log.scalar("transitions_resent", resent as f64, self.env_steps);
            }
        }
    }

    /// Waits until the learner has acknowledged every transition sent, giving up once `limit`
    /// has passed without an acknowledgement (the end of training: nothing is left only in
    /// this process; a learner still storing a backlog is waited for).
    pub(crate) fn flush_outbox(&mut self, limit: Duration) {
        let start = std::time::Instant::now();
        self.outbox.finishing(Duration::from_secs(2));
        while self.outbox.len() > 0 && self.outbox.since_ack() < limit && !self.stopping() {
            let _ = self.acks.wait(Duration::from_millis(100));
        }
        if self.outbox.len() > 0 {
            warn!(
                unacked = self.outbox.len(),
                waited_s = start.elapsed().as_secs(),
                "transitions still unacknowledged"
            );
        }
    }

    /// Takes new critic/edit weights if the learner published some (between chunks).
    pub(crate) fn refresh_weights(&mut self) -> Result<()> {
        let dev = device::inference();
        match self
            .weights
            .try_recv_with(|h, b| (h.msg.policy_version, ActorNets::decode(b, &dev)))
        {
            Ok(Some((_, Ok(nets)))) => {
                if nets.header.dims == self.dims {
                    let v = nets.version();
                    self.chooser.set_nets(nets);
                    if let Some(log) = &mut self.log {
                        log.scalar("weights_version", v as f64, self.env_steps)?;
                    }
                } else {
                    self.degraded.weights_refused += 1;
                    warn!(
                        version = nets.version(),
                        "refused actor weights: sizes differ from the task's"
                    );
                }
            }
            Ok(Some((v, Err(e)))) => {
                self.degraded.weights_refused += 1;
                warn!(
                    version = v,
                    error = format!("{e:#}"),
                    "refused actor weights; keeping the last ones"
                );
            }
            Ok(None) => {}
            Err(e) => warn!(error = %e, "actor weights not received"),
        }
        Ok(())
    }

    /// Fault injection: whether to drop the response just received.
    pub(crate) fn drop_response(&mut self) -> bool {
        use rand::Rng;
        let drop =
            self.drop_responses > 0.0 && self.fault_rng.random::<f64>() < self.drop_responses;
        if drop {
            self.degraded.responses_dropped += 1;
            warn!(
                dropped = self.degraded.responses_dropped,
                "chunk response dropped (fault injection)"
            );
        }
        drop
    }

    /// The latency to inject into the next chunk: `base`, times a log-normal factor with
    /// median 1 when jittered.
    pub(crate) fn injected(&mut self, base: Duration) -> Duration {
        use rand::Rng;
        if self.inject_jitter <= 0.0 {
            return base;
        }
        let z: f64 = self.fault_rng.sample(rand_distr::StandardNormal);
        base.mul_f64((self.inject_jitter * z).exp())
    }

    /// The counters of what went wrong, as they stand.
    pub(crate) fn degraded(&self) -> Degraded {
        let mut d = self.degraded.clone();
        d.bad_observations = self.bad_observations.load(Ordering::Relaxed);
        d.server_failovers = self.client.failovers();
        d
    }

    pub fn version(&self) -> u64 {
        self.chooser.nets().version()
    }

    pub(crate) fn publish(&mut self, t: Option<ChunkTransition>) -> Result<()> {
        let Some(mut t) = t else { return Ok(()) };
        if !(self.training && self.train_enabled) {
            return Ok(());
        }
        t.policy_version = self.version();
        let index = self.builder.chunk_index;
        match self.wire.publish(&mut self.transitions, &t, index) {
            Ok(seq) => {
                // Terminal reward windows are not counted: the learner's K counts executed
                // chunks.
                self.sent += !t.critic_only as u64;
                self.outbox.push(Pending { seq, index, t })?;
            }
            Err(e) => warn!(error = %e, "transition not sent"),
        }
        self.pump_outbox();
        Ok(())
    }

    pub(crate) fn note_response(&mut self, resp: &ChunkResponse) {
        self.rtt_ms.push(resp.rtt_ms);
        let model = resp.header.infer_ms as f64;
        let version = self.version();
        self.rtt_minus_model_us
            .push((resp.rtt_ms - model).max(0.0) * 1e3);
        if let Some(log) = &mut self.log {
            let s = self.env_steps;
            let _ = log.scalar("chunk_rtt_ms", resp.rtt_ms, s);
            let _ = log.scalar("server_infer_ms", model, s);
            let _ = log.scalar("server_queue_ms", resp.header.queue_ms as f64, s);
            let _ = log.scalar(
                "base_policy_lag",
                version.saturating_sub(resp.policy_version()) as f64,
                s,
            );
        }
    }

    /// Chooses among the response's chunks on the latest observation (or, for the delayed
    /// methods, on the one the request was made from); opens the transition.
    pub(crate) fn choose(
        &mut self,
        latest: &Observation,
        resp: &ChunkResponse,
        d: usize,
    ) -> Result<Vec<f32>> {
        match self.method.def().acts {
            Acts::EditAndSelect => {}
            // The one chunk sampled runs as it is (the base policy alone, on the clock; DSRL's
            // chunk decoded from its noise policy's noise).
            Acts::NoisePolicy | Acts::Base => return self.run_decoded(latest, resp, d),
            // A step policy's chunk is its own (taken before any response).
            Acts::StepPolicy => {
                anyhow::bail!("method {} does not choose among chunks", self.method)
            }
        }
        let n = resp.header.n as usize;
        let seen = self.builder.selection_obs(latest);
        let chosen = self.chooser.choose(seen, resp.chunks(), n, d)?;
        self.start_chunk(latest, &chosen.base_window)?;
        self.edited_wins += chosen.edited as u64;
        self.selection_ms.push(chosen.ms);
        if let Some(log) = &mut self.log {
            let s = self.env_steps;
            log.scalar("selection_ms", chosen.ms, s)?;
            log.scalar("selected_q", chosen.q as f64, s)?;
            log.scalar("edited_wins", chosen.edited as u8 as f64, s)?;
            log.scalar("edit_size", chosen.edit_size as f64, s)?;
        }
        Ok(chosen.chunk)
    }

    /// The one chunk in the response runs as it is (DSRL: decoded from the noise policy's
    /// noise; a base-only method: the base policy's sample).
    fn run_decoded(
        &mut self,
        latest: &Observation,
        resp: &ChunkResponse,
        d: usize,
    ) -> Result<Vec<f32>> {
        let (h, a, c) = (
            self.dims.horizon,
            self.dims.action_dim,
            self.dims.exec_horizon,
        );
        let chunk = resp.chunks()[..h * a].to_vec();
        self.start_chunk(latest, &chunk[d * a..(d + c) * a])?;
        Ok(chunk)
    }

    /// A chunk whose base window is `base_window` starts executing: the window still open is
    /// closed and published.
    pub(crate) fn start_chunk(&mut self, latest: &Observation, base_window: &[f32]) -> Result<()> {
        let version = self.version();
        let closed = self.builder.started(latest, base_window, version);
        self.chunks += 1;
        self.publish(closed)
    }

    /// Logs the scene (if scenes are logged).
    pub fn log_scene(&mut self, primitives: &[rtexpo_tasks::scene::Primitive]) {
        if let (true, Some(log)) = (self.log_scene, self.log.as_mut()) {
            let update = rtexpo_rollout::scene::scene_update(primitives, rtexpo_log::now_ns());
            if let Err(e) = log.scene(&update) {
                warn!(error = format!("{e:#}"), "scene not logged");
            }
        }
    }

    pub(crate) fn stepped(&mut self, action: &[f32], step: &Step) -> Result<()> {
        self.env_steps += self.training as u64;
        let closed = self.builder.stepped(action, step);
        self.publish(closed)?;
        for w in self.builder.take_windows() {
            self.publish(Some(w))?;
        }
        Ok(())
    }

    /// Waits until the learner's finished update calls account for `sent` transitions (the
    /// chunk-delay sync at episode ends), at most `learner_timeout`: then it goes on with its
    /// last weights (counted; the transitions wait in the outbox for a learner to store them).
    pub(crate) fn wait_for_learner(&mut self, sent: u64) -> Result<()> {
        let start = std::time::Instant::now();
        let mut patience = Patience::new(Duration::from_secs(15));
        while self.learner_accounted < sent {
            if self.stopping() {
                return Err(Stopped.into());
            }
            if start.elapsed() >= self.learner_timeout {
                self.degraded.learner_timeouts += 1;
                warn!(
                    waited_s = start.elapsed().as_secs(),
                    accounted = self.learner_accounted,
                    sent,
                    unacked = self.outbox.len(),
                    "no word from the learner; going on with the last weights"
                );
                if let Some(log) = &mut self.log {
                    log.scalar("learner_timeout", 1.0, self.env_steps)?;
                }
                return Ok(());
            }
            if let Some(waited) = patience.due() {
                warn!(
                    waited_s = waited,
                    accounted = self.learner_accounted,
                    sent,
                    "still waiting for the learner's update calls"
                );
            }
            let _ = self.control.wait(Duration::from_millis(100));
        }
        Ok(())
    }
}

/// When a long wait should be reported: after `every`, then at every further `every`.
pub(crate) struct Patience {
    start: std::time::Instant,
    every: Duration,
    next: Duration,
}

impl Patience {
    pub(crate) fn new(every: Duration) -> Self {
        Self {
            start: std::time::Instant::now(),
            every,
            next: every,
        }
    }

    /// The seconds waited so far, once per `every`.
    pub(crate) fn due(&mut self) -> Option<u64> {
        let waited = self.start.elapsed();
        (waited >= self.next).then(|| {
            self.next += self.every;
            waited.as_secs()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patience_reports_once_per_interval() {
        let mut p = Patience::new(Duration::from_secs(3600));
        assert_eq!(p.due(), None, "not before the first interval");
        let mut p = Patience::new(Duration::ZERO);
        assert!(p.due().is_some());
        p.every = Duration::from_secs(3600);
        p.next = p.start.elapsed() + p.every;
        assert_eq!(p.due(), None, "the next report waits a full interval");
    }
}
