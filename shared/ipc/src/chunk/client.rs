//! The actor's side of chunk sampling: [`ChunkRequest`] (what it asks for), [`ChunkClient`]
//! (sends requests without blocking, collects and validates the answers) and [`ChunkResponse`]
//! (a validated answer, read in place).

use std::collections::VecDeque;
use std::time::Duration;

use iceoryx2::pending_response::PendingResponse;
use iceoryx2::port::client::Client;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::response::Response;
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

type ReqPort = Client<Svc, [f32], ChunkRequestHeader, [f32], ChunkResponseHeader>;
type Pending = PendingResponse<Svc, [f32], ChunkRequestHeader, [f32], ChunkResponseHeader>;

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
    /// How long the answer may take (microseconds from the send): the time to the chunk
    /// boundary it is for. The server batches it with others no longer than that; 0: at once.
    pub slack_us: u32,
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
    /// `N * H * A` floats, `[candidate][step][action]`, in the response sample.
    pub fn chunks(&self) -> &[f32] {
        &self.sample.payload()[..self.header.chunks_len()]
    }
    /// The noise each candidate was integrated from, same layout, in the response sample.
    pub fn noise(&self) -> &[f32] {
        &self.sample.payload()[self.header.chunks_len()..]
    }
    /// Candidate `i` (`H * A` floats).
    pub fn chunk(&self, i: usize) -> &[f32] {
        let l = self.header.chunk_len();
        &self.chunks()[i * l..(i + 1) * l]
    }
    /// The noise of candidate `i` (`H * A` floats).
    pub fn noise_of(&self, i: usize) -> &[f32] {
        let l = self.header.chunk_len();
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

/// One inference server's service as a client sees it: the request-response port, the event
/// that wakes the server and this port's own response event.
struct Route {
    client: ReqPort,
    req_notifier: Notifier<Svc>,
    resp_listener: Listener<Svc>,
    factories: (Factory, EventFactory<Svc>, EventFactory<Svc>),
    service: String,
}

impl Route {
    fn new(ipc: &Ipc, server: usize) -> Result<Self, IpcError> {
        let (factory, full) = open_chunk_service(ipc, server)?;
        let l = ipc.limits();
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
            factories: (factory, req_event, resp_event),
            service: full,
        })
    }

    /// Servers connected to this service (a killed one counts until its node is cleaned up).
    fn servers(&self) -> usize {
        use iceoryx2::service::port_factory::PortFactory;
        self.factories.0.dynamic_config().number_of_servers()
    }
}

/// The actor's side: sends requests without blocking, collects responses. It holds a port on
/// every inference server's service and asks one at a time: its home server (`actor index mod
/// servers`, chosen by the caller), another one while the home server is gone, and the home
/// server again once it is back and nothing is in flight.
pub struct ChunkClient {
    routes: Vec<Route>,
    home: usize,
    current: usize,
    /// A request was given up or dropped: look for dead servers before the next send.
    suspect: bool,
    failovers: u64,
    ipc: Ipc,
    in_flight: VecDeque<InFlight>,
    sender: SenderId,
    seq: u64,
    limits: Limits,
}

impl ChunkClient {
    /// Creates a client of `servers` inference servers that asks `home` first (see
    /// [`Ipc::chunk_client_of`]).
    pub(crate) fn new(ipc: &Ipc, servers: usize, home: usize) -> Result<Self, IpcError> {
        if servers == 0 || home >= servers {
            return Err(IpcError::Limit(format!(
                "home server {home} of {servers} servers"
            )));
        }
        let routes = (0..servers)
            .map(|k| Route::new(ipc, k))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            routes,
            home,
            current: home,
            suspect: false,
            failovers: 0,
            ipc: ipc.clone(),
            in_flight: VecDeque::new(),
            sender: ipc.sender(),
            seq: 0,
            limits: ipc.limits().clone(),
        })
    }

    /// The server requests go to now.
    pub fn server(&self) -> usize {
        self.current
    }

    /// How many times requests moved to another server (away from a gone one, or back home).
    pub fn failovers(&self) -> u64 {
        self.failovers
    }

    /// Removes what killed processes of the domain left behind (a killed server's port stays
    /// connected until then, and its requests are never answered); true if the current server
    /// is gone. In-flight requests to a gone server then read as dropped.
    pub fn reap_dead_servers(&mut self) -> bool {
        let _ = self.ipc.cleanup_dead_nodes();
        self.routes[self.current].servers() == 0
    }

    /// Before a send with nothing in flight: after a given-up request, clean up dead servers;
    /// go back to the home server if it is there.
    fn pick_route(&mut self) {
        if !self.in_flight.is_empty() {
            return;
        }
        if std::mem::take(&mut self.suspect) {
            self.reap_dead_servers();
        }
        if self.current != self.home && self.routes[self.home].servers() > 0 {
            tracing::info!(
                from = self.current,
                to = self.home,
                "chunk requests go back to the home server"
            );
            self.current = self.home;
            self.failovers += 1;
        }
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
            slack_us: r.slack_us,
            reserved: 0,
        };
        let header = ChunkRequestHeader {
            obs_stamp_ns: if r.obs_stamp_ns == 0 {
                header.msg.stamp_ns
            } else {
                r.obs_stamp_ns
            },
            ..header
        };
        // the request payload layout (see `wire`): obs ++ prefix ++ noise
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
        self.pick_route();
        let first = self.current;
        let tried = if self.in_flight.is_empty() {
            self.routes.len()
        } else {
            1
        };
        let mut gone = None;
        for step in 0..tried {
            let k = (first + step) % self.routes.len();
            match self.send_on(k, header, parts) {
                Ok((pending, sent_ns)) => {
                    if k != first {
                        tracing::warn!(
                            from = first,
                            to = k,
                            "inference server gone; chunk requests go to another"
                        );
                        self.current = k;
                        self.failovers += 1;
                    }
                    self.in_flight.push_back(InFlight {
                        seq: header.msg.seq,
                        sent_ns,
                        n: header.n,
                        horizon: header.horizon,
                        action_dim: header.action_dim,
                        d: header.d,
                        pending,
                    });
                    return Ok(header.msg.seq);
                }
                Err(e @ IpcError::NoServer(_)) => gone = Some(e),
                Err(e) => return Err(e),
            }
        }
        Err(gone.unwrap_or_else(|| IpcError::NoServer(self.routes[first].service.clone())))
    }

    fn send_on(
        &mut self,
        k: usize,
        header: ChunkRequestHeader,
        parts: &[&[f32]],
    ) -> Result<(Pending, u64), IpcError> {
        let route = &self.routes[k];
        if route.servers() == 0 {
            return Err(IpcError::NoServer(route.service.clone()));
        }
        let len: usize = parts.iter().map(|p| p.len()).sum();
        let mut req = route
            .client
            .loan_slice_uninit(len)
            .map_err(ice(format!("loan request on {}", route.service)))?;
        *req.user_header_mut() = header;
        let mut it = parts.iter().flat_map(|p| p.iter().copied());
        let req = req.write_from_fn(|_| it.next().unwrap_or(0.0));
        let sent_ns = now_ns();
        let pending = req
            .send()
            .map_err(ice(format!("send request on {}", route.service)))?;
        if pending.number_of_server_connections() == 0 {
            return Err(IpcError::NoServer(route.service.clone()));
        }
        route
            .req_notifier
            .notify()
            .map_err(ice(format!("notify {}", route.service)))?;
        Ok((pending, sent_ns))
    }

    /// Takes one answered request if any (oldest first); never blocks. `Err` means one request
    /// ended badly (rejected, malformed answer, dropped by the server) and was removed.
    pub fn try_take(&mut self) -> Result<Option<ChunkResponse>, IpcError> {
        let mut i = 0;
        while i < self.in_flight.len() {
            let f = &self.in_flight[i];
            // read the connection state first: a server sends before it disconnects
            let connected = f.pending.is_connected();
            let received = f.pending.receive().map_err(ice(format!(
                "receive response on {}",
                self.routes[self.current].service
            )))?;
            if let Some(resp) = received {
                let f = self.in_flight.remove(i).expect("index in range");
                return Self::validate(&f, resp).map(Some);
            }
            if !connected {
                let f = self.in_flight.remove(i).expect("index in range");
                self.suspect = true;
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
        // the shape is the requested one (checked above)
        if payload.len() != h.payload_len() {
            return Err(IpcError::invalid(
                what,
                s,
                format!(
                    "payload has {} floats, header says 2 * N * H * A = {}",
                    payload.len(),
                    h.payload_len()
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
            let listener = &self.routes[self.current].resp_listener;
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
        self.suspect |= before != self.in_flight.len();
        before != self.in_flight.len()
    }

    /// Forgets every outstanding request.
    pub fn cancel_all(&mut self) {
        self.suspect |= !self.in_flight.is_empty();
        self.in_flight.clear();
    }
}

impl Wakeable for ChunkClient {
    fn listener(&self) -> &Listener<Svc> {
        &self.routes[self.current].resp_listener
    }
    fn is_ready(&self) -> bool {
        self.has_response()
    }
}
