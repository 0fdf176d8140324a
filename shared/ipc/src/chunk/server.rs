//! The inference server's side of chunk sampling: [`ChunkServer`] (receives and validates
//! requests, answers each), [`IncomingChunkRequest`] (a validated request, read in place),
//! [`ChunkReply`] (what it answers with) and [`ChunkShape`] (the model's sizes it insists on).

use std::collections::HashMap;
use std::time::Duration;

use iceoryx2::active_request::ActiveRequest;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::server::Server;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;

use super::service::{
    Factory, open_chunk_service, request_event, response_event, response_event_name,
};
use super::wire::{ChunkRequestHeader, ChunkResponseHeader, ChunkStatus, REQUEST_NOISE};
use crate::error::{IpcError, ice};
use crate::header::{MsgHeader, MsgKind, SenderId, first_non_finite, now_ns};
use crate::ipc::{Ipc, Svc};
use crate::limits::Limits;
use crate::wait::{Wakeable, wait_until};

/// The model's fixed sizes; a server created with one rejects other shapes with
/// [`ChunkStatus::ShapeMismatch`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChunkShape {
    /// Observation length.
    pub obs_dim: usize,
    /// Horizon H.
    pub horizon: usize,
    /// Action dimension A.
    pub action_dim: usize,
}

type SrvPort = Server<Svc, [f32], ChunkRequestHeader, [f32], ChunkResponseHeader>;
type Active = ActiveRequest<Svc, [f32], ChunkRequestHeader, [f32], ChunkResponseHeader>;

/// A received, validated request; answer it with [`ChunkServer::respond`].
pub struct IncomingChunkRequest {
    active: Active,
    header: ChunkRequestHeader,
    received_ns: u64,
}

impl IncomingChunkRequest {
    /// The header as received.
    pub fn header(&self) -> &ChunkRequestHeader {
        &self.header
    }
    /// The observation.
    pub fn obs(&self) -> &[f32] {
        &self.active.payload()[self.header.obs_range()]
    }
    /// The prefix, `d * A` floats.
    pub fn prefix(&self) -> &[f32] {
        &self.active.payload()[self.header.prefix_range()]
    }
    /// The initial noise the client chose (`N * H * A` floats), if it sent one.
    pub fn noise(&self) -> Option<&[f32]> {
        self.header.noise_range().map(|r| &self.active.payload()[r])
    }
    /// The requesting sender.
    pub fn sender(&self) -> SenderId {
        self.header.msg.sender_id()
    }
    /// When the server took it out of the queue (`CLOCK_MONOTONIC` ns).
    pub fn received_ns(&self) -> u64 {
        self.received_ns
    }
    /// True if the client gave up on it (cancelled or gone): no need to compute it.
    pub fn is_cancelled(&self) -> bool {
        !self.active.is_connected()
    }
}

/// What the server sends back.
#[derive(Debug, Clone, Copy)]
pub struct ChunkReply<'a> {
    /// `N * H * A` floats.
    pub chunks: &'a [f32],
    /// `N * H * A` floats.
    pub noise: &'a [f32],
    /// Version of the base-policy weights used.
    pub policy_version: u64,
    /// Forward-pass time.
    pub infer_ms: f32,
    /// Requests in the same forward pass.
    pub batch_size: u32,
}

/// The inference server's side: receives requests (batch them by draining), answers each.
/// One per service: iceoryx2 delivers every request to every server connected to it, so each
/// inference server has its own (`chunk/<index>`).
pub struct ChunkServer {
    server: SrvPort,
    req_listener: Listener<Svc>,
    _factories: (Factory, EventFactory<Svc>),
    responders: HashMap<u128, (EventFactory<Svc>, Notifier<Svc>)>,
    ipc: Ipc,
    expected: Option<ChunkShape>,
    sender: SenderId,
    seq: u64,
    limits: Limits,
    service: String,
    rejected: u64,
}

impl ChunkServer {
    pub(crate) fn new(
        ipc: &Ipc,
        index: usize,
        expected: Option<ChunkShape>,
    ) -> Result<Self, IpcError> {
        let (factory, full) = open_chunk_service(ipc, index)?;
        let l = ipc.limits().clone();
        let server = factory
            .server_builder()
            .initial_max_slice_len(l.response_max_floats())
            .max_loaned_responses_per_request(1)
            .create()
            .map_err(ice(format!("create server on {full}")))?;
        let req_event = request_event(ipc, &full)?;
        let req_listener = Ipc::listener(&req_event, &full)?;
        Ok(Self {
            server,
            req_listener,
            _factories: (factory, req_event),
            responders: HashMap::new(),
            ipc: ipc.clone(),
            expected,
            sender: ipc.sender(),
            seq: 0,
            limits: l,
            service: full,
            rejected: 0,
        })
    }

    /// Requests rejected so far (each also answered with an error status and logged).
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// Clients connected to this server's service (actors, tools, a bridge).
    pub fn clients(&self) -> usize {
        use iceoryx2::service::port_factory::PortFactory;
        self._factories.0.dynamic_config().number_of_clients()
    }

    /// True if a request is waiting.
    pub fn has_requests(&self) -> bool {
        self.server.has_requests().unwrap_or(true)
    }

    /// Waits (on the request event, no spinning) until a request is waiting or the timeout.
    pub fn wait(&self, timeout: Duration) -> Result<bool, IpcError> {
        wait_until(&self.req_listener, timeout, || self.has_requests())
    }

    /// Takes one request; never blocks. A request that fails validation is answered with an
    /// error status (so the actor does not wait for nothing) and reported as
    /// `Err(IpcError::Invalid)`; keep calling.
    pub fn try_recv(&mut self) -> Result<Option<IncomingChunkRequest>, IpcError> {
        let Some(active) = self
            .server
            .receive()
            .map_err(ice(format!("receive request on {}", self.service)))?
        else {
            return Ok(None);
        };
        let header = *active.user_header();
        match self.validate(&header, active.payload()) {
            Ok(()) => Ok(Some(IncomingChunkRequest {
                active,
                header,
                received_ns: now_ns(),
            })),
            Err((status, reason)) => {
                self.rejected += 1;
                let req = IncomingChunkRequest {
                    active,
                    header,
                    received_ns: now_ns(),
                };
                if let Err(e) = self.respond_status(req, status) {
                    tracing::warn!(error = %e, "could not send the error response");
                }
                Err(IpcError::invalid(
                    "chunk request",
                    header.msg.sender,
                    reason,
                ))
            }
        }
    }

    /// Takes up to `max` requests (one batch); invalid ones are answered, logged and skipped.
    pub fn drain(
        &mut self,
        max: usize,
        out: &mut Vec<IncomingChunkRequest>,
    ) -> Result<usize, IpcError> {
        let mut got = 0;
        while got < max {
            match self.try_recv() {
                Ok(Some(r)) => {
                    out.push(r);
                    got += 1;
                }
                Ok(None) => break,
                Err(e) if e.is_invalid_message() => continue,
                Err(e) => return Err(e),
            }
        }
        Ok(got)
    }

    fn validate(
        &self,
        h: &ChunkRequestHeader,
        payload: &[f32],
    ) -> Result<(), (ChunkStatus, String)> {
        let bad = |m: String| Err((ChunkStatus::BadRequest, m));
        if let Err(m) = h.msg.check(MsgKind::ChunkRequest) {
            return bad(m);
        }
        let l = &self.limits;
        let (obs_dim, d, n, hh, a) = (
            h.obs_dim as usize,
            h.d as usize,
            h.n as usize,
            h.horizon as usize,
            h.action_dim as usize,
        );
        if obs_dim == 0 || obs_dim > l.max_obs_dim {
            return bad(format!("obs_dim {obs_dim} not in 1..={}", l.max_obs_dim));
        }
        if n == 0 || n > l.max_candidates {
            return bad(format!("n {n} not in 1..={}", l.max_candidates));
        }
        if hh == 0 || hh > l.max_horizon {
            return bad(format!("horizon {hh} not in 1..={}", l.max_horizon));
        }
        if a == 0 || a > l.max_action_dim {
            return bad(format!("action_dim {a} not in 1..={}", l.max_action_dim));
        }
        if d >= hh {
            return bad(format!("d {d} must be < horizon {hh}"));
        }
        if h.flags & !REQUEST_NOISE != 0 {
            return bad(format!("unknown flags {:#x}", h.flags));
        }
        if payload.len() != h.payload_len() {
            return bad(format!(
                "payload has {} floats, header says obs_dim + d * A + noise = {}",
                payload.len(),
                h.payload_len()
            ));
        }
        if let Some(i) = first_non_finite(payload) {
            return bad(format!("payload[{i}] = {} is not finite", payload[i]));
        }
        if let Some(e) = self.expected
            && (e.obs_dim, e.horizon, e.action_dim) != (obs_dim, hh, a)
        {
            return Err((
                ChunkStatus::ShapeMismatch,
                format!(
                    "(obs_dim, H, A) = ({obs_dim}, {hh}, {a}), model has ({}, {}, {})",
                    e.obs_dim, e.horizon, e.action_dim
                ),
            ));
        }
        Ok(())
    }

    /// Answers `req` with chunks and noise. `Ok(false)`: the client had cancelled, nothing sent.
    /// Non-finite or wrongly sized chunks are not sent: the client gets
    /// [`ChunkStatus::ServerError`] and this returns `Err(IpcError::Limit)`.
    pub fn respond(
        &mut self,
        req: IncomingChunkRequest,
        reply: &ChunkReply<'_>,
    ) -> Result<bool, IpcError> {
        let h = req.header;
        let one = h.candidates_len();
        let problem = if reply.chunks.len() != one || reply.noise.len() != one {
            Some(format!(
                "reply has {} chunk / {} noise floats, N * H * A = {one}",
                reply.chunks.len(),
                reply.noise.len()
            ))
        } else {
            first_non_finite(reply.chunks)
                .map(|i| format!("chunks[{i}] is not finite"))
                .or_else(|| {
                    first_non_finite(reply.noise).map(|i| format!("noise[{i}] is not finite"))
                })
        };
        if let Some(p) = problem {
            self.respond_status(req, ChunkStatus::ServerError)?;
            return Err(IpcError::Limit(p));
        }
        self.send(req, ChunkStatus::Ok, Some(reply))
    }

    /// Answers `req` with an error status and no payload. `Ok(false)`: client had cancelled.
    pub fn respond_status(
        &mut self,
        req: IncomingChunkRequest,
        status: ChunkStatus,
    ) -> Result<bool, IpcError> {
        self.send(req, status, None)
    }

    fn send(
        &mut self,
        req: IncomingChunkRequest,
        status: ChunkStatus,
        reply: Option<&ChunkReply<'_>>,
    ) -> Result<bool, IpcError> {
        if req.is_cancelled() {
            return Ok(false);
        }
        let h = req.header;
        let len = reply.map_or(0, |r| r.chunks.len() + r.noise.len());
        let mut resp = req
            .active
            .loan_slice_uninit(len)
            .map_err(ice(format!("loan response on {}", self.service)))?;
        self.seq += 1;
        let now = now_ns();
        let infer_ms = reply.map_or(0.0, |r| r.infer_ms);
        let server_ms = now.saturating_sub(h.msg.stamp_ns) as f64 * 1e-6;
        *resp.user_header_mut() = ChunkResponseHeader {
            msg: MsgHeader {
                stamp_ns: now,
                ..MsgHeader::new(
                    MsgKind::ChunkResponse,
                    self.sender,
                    self.seq,
                    reply.map_or(0, |r| r.policy_version),
                )
            },
            request_seq: h.msg.seq,
            request_stamp_ns: h.msg.stamp_ns,
            status: status as u32,
            n: h.n,
            horizon: h.horizon,
            action_dim: h.action_dim,
            d: h.d,
            batch_size: reply.map_or(0, |r| r.batch_size),
            queue_ms: (server_ms - infer_ms as f64).max(0.0) as f32,
            infer_ms,
        };
        // the response payload layout (see `wire`): chunks ++ noise
        let resp = match reply {
            Some(r) => {
                let (chunks, noise) = resp.payload_mut().split_at_mut(r.chunks.len());
                // two straight copies (a per-element closure with a branch took several us)
                for (to, from) in [(chunks, r.chunks), (noise, r.noise)] {
                    to.iter_mut().zip(from).for_each(|(t, &f)| {
                        t.write(f);
                    });
                }
                // SAFETY: `len` is `chunks.len() + noise.len()`, and both parts were written.
                unsafe { resp.assume_init() }
            }
            None => resp.write_from_fn(|_| 0.0),
        };
        resp.send()
            .map_err(ice(format!("send response on {}", self.service)))?;
        let client = req.active.origin().value();
        drop(req);
        self.wake(client)?;
        Ok(true)
    }

    fn wake(&mut self, client: u128) -> Result<(), IpcError> {
        if self.responders.len() > 4 * self.limits.max_chunk_clients {
            self.responders.clear();
        }
        if !self.responders.contains_key(&client) {
            let full = response_event_name(&self.ipc, client);
            let factory = response_event(&self.ipc, &full)?;
            let notifier = Ipc::notifier(&factory, &full)?;
            self.responders.insert(client, (factory, notifier));
        }
        let (_, notifier) = &self.responders[&client];
        match notifier.notify() {
            Ok(0) => {
                // the client is gone; forget its event service
                self.responders.remove(&client);
            }
            Ok(_) => {}
            Err(e) => {
                self.responders.remove(&client);
                return Err(ice("notify chunk client")(e));
            }
        }
        Ok(())
    }

    /// The shape this server insists on, if any.
    pub fn expected_shape(&self) -> Option<ChunkShape> {
        self.expected
    }
}

impl Wakeable for ChunkServer {
    fn listener(&self) -> &Listener<Svc> {
        &self.req_listener
    }
    fn is_ready(&self) -> bool {
        self.has_requests()
    }
}
