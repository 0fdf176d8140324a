//! Chunk sampling, actor -> inference server -> actor, over iceoryx2 request-response.
//!
//! * Service `rtexpo/<ns>/chunk`: `request_response::<[f32], [f32]>()` with user headers
//!   [`ChunkRequestHeader`] / [`ChunkResponseHeader`]. Request payload: `obs (obs_dim) ++ prefix
//!   (d * A)`, with [`REQUEST_NOISE`] in its flags followed by `noise (N * H * A)`. Response
//!   payload: `chunks (N * H * A) ++ noise (N * H * A)`, row-major `[candidate][step][action]`.
//! * Routing is done by iceoryx2: a response goes to the [`PendingResponse`] of the request it
//!   answers, so concurrent actors never see each other's chunks.
//! * Waking: the client notifies the event service `rtexpo/<ns>/chunk` after each send (the
//!   server listens); the server notifies the client's own event service
//!   `rtexpo/<ns>/chunk/response/<client id>` after each response. The client id is iceoryx2's
//!   `UniqueClientId` (`ActiveRequest::origin()`), unique per client port, so an actor only wakes
//!   for its own responses.

use std::collections::{HashMap, VecDeque};
use std::time::Duration;

use iceoryx2::active_request::ActiveRequest;
use iceoryx2::pending_response::PendingResponse;
use iceoryx2::port::client::Client;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::server::Server;
use iceoryx2::prelude::ZeroCopySend;
use iceoryx2::response::Response;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::request_response::PortFactory as RrFactory;

use crate::error::{IpcError, ice};
use crate::header::{MsgHeader, MsgKind, SenderId, first_non_finite, now_ns};
use crate::ipc::{Ipc, Svc, names, retry_in_flux};
use crate::limits::Limits;
use crate::wait::{Wakeable, wait_until};

/// User header of a chunk request.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("rtexpo::ChunkRequestHeader")]
#[repr(C)]
pub struct ChunkRequestHeader {
    /// Common header; `policy_version` is the actor's current (edit/critic) version.
    pub msg: MsgHeader,
    /// When the observation was taken (`CLOCK_MONOTONIC` ns).
    pub obs_stamp_ns: u64,
    /// Observation length.
    pub obs_dim: u32,
    /// Prefix length in actions (the in-flight actions inpainted at flow time 1).
    pub d: u32,
    /// Number of candidate chunks N.
    pub n: u32,
    /// Chunk horizon H.
    pub horizon: u32,
    /// Action dimension A.
    pub action_dim: u32,
    /// Bit [`REQUEST_NOISE`]: the payload ends with the initial noise of every candidate.
    pub flags: u32,
}

/// [`ChunkRequestHeader::flags`] bit: the request carries the initial noise to integrate from
/// (`N * H * A` floats, normalized action space) instead of letting the server draw it.
pub const REQUEST_NOISE: u32 = 1;

/// User header of a chunk response.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("rtexpo::ChunkResponseHeader")]
#[repr(C)]
pub struct ChunkResponseHeader {
    /// Common header; `policy_version` is the version of the base-policy weights used.
    pub msg: MsgHeader,
    /// `msg.seq` of the request this answers.
    pub request_seq: u64,
    /// `msg.stamp_ns` of the request this answers.
    pub request_stamp_ns: u64,
    /// A [`ChunkStatus`] as `u32`; the payload is empty unless it is `Ok`.
    pub status: u32,
    /// N.
    pub n: u32,
    /// H.
    pub horizon: u32,
    /// A.
    pub action_dim: u32,
    /// d of the request.
    pub d: u32,
    /// How many requests shared the forward pass.
    pub batch_size: u32,
    /// Server-side time that was not inference: request sent -> response written, minus
    /// `infer_ms` (transport + waiting for the batch).
    pub queue_ms: f32,
    /// Forward-pass time reported by the server.
    pub infer_ms: f32,
}

const _: () = assert!(std::mem::size_of::<MsgHeader>() == 40);
const _: () = assert!(std::mem::size_of::<ChunkRequestHeader>() == 72);
const _: () = assert!(std::mem::size_of::<ChunkResponseHeader>() == 88);

/// Outcome code of a chunk response.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum ChunkStatus {
    /// Chunks and noise follow.
    Ok = 0,
    /// The request failed validation (lengths, limits, non-finite values, schema).
    BadRequest = 1,
    /// Obs dim, H or A differ from the server's model.
    ShapeMismatch = 2,
    /// The server refused to serve now (e.g. no weights yet, shutting down).
    Unavailable = 3,
    /// The server failed while computing (e.g. the model produced non-finite values).
    ServerError = 4,
    /// A status this build does not know.
    Unknown = u32::MAX,
}

impl ChunkStatus {
    /// The status for a raw code.
    pub fn from_u32(v: u32) -> Self {
        match v {
            0 => Self::Ok,
            1 => Self::BadRequest,
            2 => Self::ShapeMismatch,
            3 => Self::Unavailable,
            4 => Self::ServerError,
            _ => Self::Unknown,
        }
    }
}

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

type ReqPort = Client<Svc, [f32], ChunkRequestHeader, [f32], ChunkResponseHeader>;
type SrvPort = Server<Svc, [f32], ChunkRequestHeader, [f32], ChunkResponseHeader>;
type Pending = PendingResponse<Svc, [f32], ChunkRequestHeader, [f32], ChunkResponseHeader>;
type Active = ActiveRequest<Svc, [f32], ChunkRequestHeader, [f32], ChunkResponseHeader>;
type Factory = RrFactory<Svc, [f32], ChunkRequestHeader, [f32], ChunkResponseHeader>;

fn open_chunk_service(ipc: &Ipc) -> Result<(Factory, String), IpcError> {
    let full = ipc.service_name(names::CHUNK);
    let name = ipc.iox_name(&full)?;
    let l = ipc.limits();
    let f = retry_in_flux(|| {
        ipc.node
            .service_builder(&name)
            .request_response::<[f32], [f32]>()
            .request_user_header::<ChunkRequestHeader>()
            .response_user_header::<ChunkResponseHeader>()
            .max_clients(l.max_chunk_clients)
            .max_servers(l.max_chunk_servers)
            .max_nodes(l.max_chunk_clients + l.max_chunk_servers + 4)
            .max_active_requests_per_client(l.max_in_flight)
            .max_response_buffer_size(1)
            .max_borrowed_responses_per_pending_response(1)
            .max_loaned_requests(1)
            // a request whose PendingResponse was dropped (cancelled) is not served
            .enable_fire_and_forget_requests(false)
            .enable_safe_overflow_for_requests(true)
            .enable_safe_overflow_for_responses(true)
            .open_or_create()
            .map_err(ice(format!("open service {full}")))
    })?;
    Ok((f, full))
}

fn request_event(ipc: &Ipc, full: &str) -> Result<EventFactory<Svc>, IpcError> {
    let l = ipc.limits();
    ipc.event_service(full, l.max_chunk_clients, l.max_chunk_servers)
}

fn response_event_name(ipc: &Ipc, client_id: u128) -> String {
    ipc.service_name(&format!("{}/{client_id:032x}", names::CHUNK_RESPONSE))
}

fn response_event(ipc: &Ipc, full: &str) -> Result<EventFactory<Svc>, IpcError> {
    ipc.event_service(full, ipc.limits().max_chunk_servers, 1)
}

/// What an actor asks for.
#[derive(Debug, Clone, Copy)]
pub struct ChunkRequest<'a> {
    /// The (delayed) policy observation s_t.
    pub obs: &'a [f32],
    /// The d in-flight actions, `d * action_dim` floats (empty for d = 0).
    pub prefix: &'a [f32],
    /// Prefix length in actions.
    pub d: u32,
    /// Number of candidates N.
    pub n: u32,
    /// Horizon H.
    pub horizon: u32,
    /// Action dimension A.
    pub action_dim: u32,
    /// The actor's current policy version (for lag measurement).
    pub policy_version: u64,
    /// When `obs` was observed (`CLOCK_MONOTONIC` ns); 0 means "now".
    pub obs_stamp_ns: u64,
    /// The initial noise of every candidate (`N * H * A` floats, normalized action space), e.g.
    /// chosen by a noise-space policy; `None`: the server draws it.
    pub noise: Option<&'a [f32]>,
}

/// A validated response, read in place: it holds the response sample in shared memory (no
/// copy-out), released when it is dropped.
#[derive(Debug)]
pub struct ChunkResponse {
    /// The header as received.
    pub header: ChunkResponseHeader,
    sample: Response<Svc, [f32], ChunkResponseHeader>,
    /// Client-measured round trip, request written -> response taken.
    pub rtt_ms: f64,
}

impl ChunkResponse {
    /// The request's sequence number (as returned by [`ChunkClient::request`]).
    pub fn seq(&self) -> u64 {
        self.header.request_seq
    }
    /// The base-policy version that produced the chunks.
    pub fn policy_version(&self) -> u64 {
        self.header.msg.policy_version
    }
    fn chunk_len(&self) -> usize {
        self.header.horizon as usize * self.header.action_dim as usize
    }
    /// `N * H * A` floats, `[candidate][step][action]`, in the response sample.
    pub fn chunks(&self) -> &[f32] {
        let one = self.header.n as usize * self.chunk_len();
        &self.sample.payload()[..one]
    }
    /// The noise each candidate was integrated from, same layout, in the response sample.
    pub fn noise(&self) -> &[f32] {
        let one = self.header.n as usize * self.chunk_len();
        &self.sample.payload()[one..]
    }
    /// Candidate `i` (`H * A` floats).
    pub fn chunk(&self, i: usize) -> &[f32] {
        let l = self.chunk_len();
        &self.chunks()[i * l..(i + 1) * l]
    }
    /// The noise of candidate `i` (`H * A` floats).
    pub fn noise_of(&self, i: usize) -> &[f32] {
        let l = self.chunk_len();
        &self.noise()[i * l..(i + 1) * l]
    }
}

struct InFlight {
    seq: u64,
    sent_ns: u64,
    n: u32,
    horizon: u32,
    action_dim: u32,
    d: u32,
    pending: Pending,
}

/// The actor's side: sends requests without blocking, collects responses.
pub struct ChunkClient {
    client: ReqPort,
    req_notifier: Notifier<Svc>,
    resp_listener: Listener<Svc>,
    _factories: (Factory, EventFactory<Svc>, EventFactory<Svc>),
    in_flight: VecDeque<InFlight>,
    sender: SenderId,
    seq: u64,
    limits: Limits,
    service: String,
}

impl ChunkClient {
    /// Creates a client (see [`Ipc::chunk_client`]).
    pub(crate) fn new(ipc: &Ipc) -> Result<Self, IpcError> {
        let (factory, full) = open_chunk_service(ipc)?;
        let l = ipc.limits().clone();
        let client = factory
            .client_builder()
            .initial_max_slice_len(l.request_max_floats())
            .max_active_requests(l.max_in_flight)
            .create()
            .map_err(ice(format!("create client on {full}")))?;
        let req_event = request_event(ipc, &full)?;
        let req_notifier = Ipc::notifier(&req_event, &full)?;
        let resp_name = response_event_name(ipc, client.id().value());
        let resp_event = response_event(ipc, &resp_name)?;
        let resp_listener = Ipc::listener(&resp_event, &resp_name)?;
        Ok(Self {
            client,
            req_notifier,
            resp_listener,
            _factories: (factory, req_event, resp_event),
            in_flight: VecDeque::new(),
            sender: ipc.sender(),
            seq: 0,
            limits: l,
            service: full,
        })
    }

    /// Number of requests sent and not yet answered.
    pub fn in_flight(&self) -> usize {
        self.in_flight.len()
    }

    /// Sequence numbers of the outstanding requests, oldest first.
    pub fn in_flight_seqs(&self) -> Vec<u64> {
        self.in_flight.iter().map(|f| f.seq).collect()
    }

    /// Sends a request and returns its sequence number; never blocks. Fails with
    /// [`IpcError::NoServer`] if no inference server is connected, [`IpcError::TooManyInFlight`]
    /// if `Limits::max_in_flight` requests are outstanding, [`IpcError::Limit`] if the request is
    /// inconsistent or too large.
    pub fn request(&mut self, r: &ChunkRequest<'_>) -> Result<u64, IpcError> {
        let l = &self.limits;
        let (obs_dim, d, n, h, a) = (
            r.obs.len(),
            r.d as usize,
            r.n as usize,
            r.horizon as usize,
            r.action_dim as usize,
        );
        let bad = |m: String| Err(IpcError::Limit(m));
        if obs_dim == 0 || obs_dim > l.max_obs_dim {
            return bad(format!("obs_dim {obs_dim} not in 1..={}", l.max_obs_dim));
        }
        if n == 0 || n > l.max_candidates {
            return bad(format!("n {n} not in 1..={}", l.max_candidates));
        }
        if h == 0 || h > l.max_horizon {
            return bad(format!("horizon {h} not in 1..={}", l.max_horizon));
        }
        if a == 0 || a > l.max_action_dim {
            return bad(format!("action_dim {a} not in 1..={}", l.max_action_dim));
        }
        if d >= h {
            return bad(format!("d {d} must be < horizon {h}"));
        }
        if r.prefix.len() != d * a {
            return bad(format!(
                "prefix has {} floats, d * A = {}",
                r.prefix.len(),
                d * a
            ));
        }
        if let Some(i) = first_non_finite(r.obs) {
            return bad(format!("obs[{i}] = {} is not finite", r.obs[i]));
        }
        if let Some(i) = first_non_finite(r.prefix) {
            return bad(format!("prefix[{i}] = {} is not finite", r.prefix[i]));
        }
        let noise = r.noise.unwrap_or(&[]);
        if r.noise.is_some() && noise.len() != n * h * a {
            return bad(format!(
                "noise has {} floats, N * H * A = {}",
                noise.len(),
                n * h * a
            ));
        }
        if let Some(i) = first_non_finite(noise) {
            return bad(format!("noise[{i}] = {} is not finite", noise[i]));
        }
        if self.in_flight.len() >= l.max_in_flight {
            return Err(IpcError::TooManyInFlight(self.in_flight.len()));
        }
        self.seq += 1;
        let seq = self.seq;
        let header = ChunkRequestHeader {
            msg: MsgHeader::new(MsgKind::ChunkRequest, self.sender, seq, r.policy_version),
            obs_stamp_ns: 0,
            obs_dim: obs_dim as u32,
            d: r.d,
            n: r.n,
            horizon: r.horizon,
            action_dim: r.action_dim,
            flags: if r.noise.is_some() { REQUEST_NOISE } else { 0 },
        };
        let header = ChunkRequestHeader {
            obs_stamp_ns: if r.obs_stamp_ns == 0 {
                header.msg.stamp_ns
            } else {
                r.obs_stamp_ns
            },
            ..header
        };
        self.send_raw(header, &[r.obs, r.prefix, noise])
    }

    /// Sends `header` and the concatenation of `parts` as they are, without validation: for
    /// tests that need malformed requests.
    #[doc(hidden)]
    pub fn send_raw(
        &mut self,
        header: ChunkRequestHeader,
        parts: &[&[f32]],
    ) -> Result<u64, IpcError> {
        let len: usize = parts.iter().map(|p| p.len()).sum();
        let mut req = self
            .client
            .loan_slice_uninit(len)
            .map_err(ice(format!("loan request on {}", self.service)))?;
        *req.user_header_mut() = header;
        let mut it = parts.iter().flat_map(|p| p.iter().copied());
        let req = req.write_from_fn(|_| it.next().unwrap_or(0.0));
        let sent_ns = now_ns();
        let pending = req
            .send()
            .map_err(ice(format!("send request on {}", self.service)))?;
        if pending.number_of_server_connections() == 0 {
            return Err(IpcError::NoServer(self.service.clone()));
        }
        self.req_notifier
            .notify()
            .map_err(ice(format!("notify {}", self.service)))?;
        self.in_flight.push_back(InFlight {
            seq: header.msg.seq,
            sent_ns,
            n: header.n,
            horizon: header.horizon,
            action_dim: header.action_dim,
            d: header.d,
            pending,
        });
        Ok(header.msg.seq)
    }

    /// Takes one answered request if any (oldest first); never blocks. `Err` means one request
    /// ended badly (rejected, malformed answer, dropped by the server) and was removed.
    pub fn try_take(&mut self) -> Result<Option<ChunkResponse>, IpcError> {
        let mut i = 0;
        while i < self.in_flight.len() {
            let f = &self.in_flight[i];
            // read the connection state first: a server sends before it disconnects
            let connected = f.pending.is_connected();
            let received = f
                .pending
                .receive()
                .map_err(ice(format!("receive response on {}", self.service)))?;
            if let Some(resp) = received {
                let f = self.in_flight.remove(i).expect("index in range");
                return Self::validate(&f, resp).map(Some);
            }
            if !connected {
                let f = self.in_flight.remove(i).expect("index in range");
                return Err(IpcError::Dropped(f.seq));
            }
            i += 1;
        }
        Ok(None)
    }

    fn validate(
        f: &InFlight,
        sample: Response<Svc, [f32], ChunkResponseHeader>,
    ) -> Result<ChunkResponse, IpcError> {
        let (h, payload) = (sample.user_header(), sample.payload());
        let what = "chunk response";
        let s = h.msg.sender;
        h.msg
            .check(MsgKind::ChunkResponse)
            .map_err(|r| IpcError::invalid(what, s, r))?;
        if h.request_seq != f.seq {
            return Err(IpcError::invalid(
                what,
                s,
                format!("answers request {} but {} was asked", h.request_seq, f.seq),
            ));
        }
        let status = ChunkStatus::from_u32(h.status);
        if status != ChunkStatus::Ok {
            return Err(IpcError::Rejected { seq: f.seq, status });
        }
        if (h.n, h.horizon, h.action_dim, h.d) != (f.n, f.horizon, f.action_dim, f.d) {
            return Err(IpcError::invalid(
                what,
                s,
                format!(
                    "shape (n, H, A, d) = ({}, {}, {}, {}), requested ({}, {}, {}, {})",
                    h.n, h.horizon, h.action_dim, h.d, f.n, f.horizon, f.action_dim, f.d
                ),
            ));
        }
        let one = f.n as usize * f.horizon as usize * f.action_dim as usize;
        if payload.len() != 2 * one {
            return Err(IpcError::invalid(
                what,
                s,
                format!(
                    "payload has {} floats, header says 2 * N * H * A = {}",
                    payload.len(),
                    2 * one
                ),
            ));
        }
        if let Some(i) = first_non_finite(payload) {
            return Err(IpcError::invalid(
                what,
                s,
                format!("payload[{i}] = {} is not finite", payload[i]),
            ));
        }
        Ok(ChunkResponse {
            header: *h,
            rtt_ms: now_ns().saturating_sub(f.sent_ns) as f64 * 1e-6,
            sample,
        })
    }

    /// True if some outstanding request has an answer (or was dropped) — i.e. [`try_take`]
    /// would return something.
    ///
    /// [`try_take`]: ChunkClient::try_take
    pub fn has_response(&self) -> bool {
        self.in_flight
            .iter()
            .any(|f| f.pending.has_response() || !f.pending.is_connected())
    }

    /// Waits (on the response event, no spinning) up to `timeout` for an answer to any
    /// outstanding request. `Ok(None)`: timeout, or nothing outstanding.
    pub fn wait(&mut self, timeout: Duration) -> Result<Option<ChunkResponse>, IpcError> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            if let Some(r) = self.try_take()? {
                return Ok(Some(r));
            }
            if self.in_flight.is_empty() {
                return Ok(None);
            }
            let now = std::time::Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            let listener = &self.resp_listener;
            let in_flight = &self.in_flight;
            wait_until(listener, deadline - now, || {
                in_flight
                    .iter()
                    .any(|f| f.pending.has_response() || !f.pending.is_connected())
            })?;
        }
    }

    /// Sends one request and blocks until its answer: the simple synchronous path (requires
    /// nothing else in flight).
    pub fn call(
        &mut self,
        r: &ChunkRequest<'_>,
        timeout: Duration,
    ) -> Result<ChunkResponse, IpcError> {
        if !self.in_flight.is_empty() {
            return Err(IpcError::TooManyInFlight(self.in_flight.len()));
        }
        self.request(r)?;
        match self.wait(timeout)? {
            Some(resp) => Ok(resp),
            None => {
                self.cancel_all();
                Err(IpcError::Timeout(timeout))
            }
        }
    }

    /// Forgets request `seq` (the server skips it if it has not started it). True if it was
    /// outstanding.
    pub fn cancel(&mut self, seq: u64) -> bool {
        let before = self.in_flight.len();
        self.in_flight.retain(|f| f.seq != seq);
        before != self.in_flight.len()
    }

    /// Forgets every outstanding request.
    pub fn cancel_all(&mut self) {
        self.in_flight.clear();
    }
}

impl Wakeable for ChunkClient {
    fn listener(&self) -> &Listener<Svc> {
        &self.resp_listener
    }
    fn is_ready(&self) -> bool {
        self.has_response()
    }
}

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
        &self.active.payload()[..self.header.obs_dim as usize]
    }
    /// The prefix, `d * A` floats.
    pub fn prefix(&self) -> &[f32] {
        let h = &self.header;
        let at = h.obs_dim as usize;
        &self.active.payload()[at..at + (h.d * h.action_dim) as usize]
    }
    /// The initial noise the client chose (`N * H * A` floats), if it sent one.
    pub fn noise(&self) -> Option<&[f32]> {
        let h = &self.header;
        let at = (h.obs_dim + h.d * h.action_dim) as usize;
        (h.flags & REQUEST_NOISE != 0).then(|| &self.active.payload()[at..])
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
/// Run one per namespace: iceoryx2 delivers every request to every connected server.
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
    pub(crate) fn new(ipc: &Ipc, expected: Option<ChunkShape>) -> Result<Self, IpcError> {
        let (factory, full) = open_chunk_service(ipc)?;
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
        let noise = if h.flags & REQUEST_NOISE != 0 {
            n * hh * a
        } else {
            0
        };
        if payload.len() != obs_dim + d * a + noise {
            return bad(format!(
                "payload has {} floats, header says obs_dim + d * A + noise = {}",
                payload.len(),
                obs_dim + d * a + noise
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
        let one = h.n as usize * h.horizon as usize * h.action_dim as usize;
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
        let resp = match reply {
            Some(r) => {
                let one = r.chunks.len();
                resp.write_from_fn(|i| {
                    if i < one {
                        r.chunks[i]
                    } else {
                        r.noise[i - one]
                    }
                })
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

impl Ipc {
    /// A chunk client (actor side) with this context's sender id.
    pub fn chunk_client(&self) -> Result<ChunkClient, IpcError> {
        ChunkClient::new(self)
    }

    /// A chunk server (inference-server side); with `expected`, requests of another shape are
    /// answered with [`ChunkStatus::ShapeMismatch`].
    pub fn chunk_server(&self, expected: Option<ChunkShape>) -> Result<ChunkServer, IpcError> {
        ChunkServer::new(self, expected)
    }
}
