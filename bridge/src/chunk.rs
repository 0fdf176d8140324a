//! The chunk service across hosts, both halves in this one module.
//!
//! Every inference server `k` of the run has its own service `chunk/<k>` and key expression
//! `rtexpo/<ns>/chunk/<k>`; `--servers K` says how many there are (as the actors are told).
//!
//! * [`Asker`] (a host with actors and no inference server): the local chunk server of the
//!   actors on every `chunk/<k>`. Each request gets an id, is sent as a Zenoh query on
//!   `rtexpo/<ns>/chunk/<k>`, and is
//!   held (its iceoryx2 `ActiveRequest`) until the reply with that id comes back; then it is
//!   answered in place, so iceoryx2 routes the chunks to the actor that asked. A query that
//!   gets no reply (no server host, timeout) is answered `Unavailable`; the actor asks again.
//! * [`Answerer`] (the inference servers' host): answers the queries for server `k` as chunk
//!   clients of it (homed on `k`, failing over to another local server as an actor does), one
//!   client per remote actor and server (each may have `Limits::max_in_flight` requests out, as
//!   an actor), sending each request's header unchanged (sender, sequence number, shape, flags,
//!   `slack_us`; stamps on this host's clock) so the server batches and answers it as if the
//!   actor were local.

use std::collections::HashMap;

use rtexpo_ipc::{
    ChunkClient, ChunkReply, ChunkRequestHeader, ChunkResponseHeader, ChunkServer, ChunkStatus,
    IncomingChunkRequest, Ipc, IpcError, MsgHeader, MsgKind, Wakeable,
};
use tokio::sync::mpsc::UnboundedSender;
use tracing::warn;

use crate::counters::Counters;
use crate::link::Outbound;
use crate::wire;

const SERVICE: &str = "chunk";

/// The actors' side: see the module docs.
pub struct Asker {
    /// One chunk server per inference server of the run, `chunk/<k>`.
    servers: Vec<ChunkServer>,
    /// Query id -> (server index, the request).
    pending: HashMap<u64, (usize, IncomingChunkRequest)>,
    next: u64,
}

impl Asker {
    pub fn new(ipc: &Ipc, servers: usize) -> Result<Self, IpcError> {
        Ok(Self {
            servers: (0..servers)
                .map(|k| ipc.chunk_server_on(k, None))
                .collect::<Result<_, _>>()?,
            pending: HashMap::new(),
            next: 0,
        })
    }

    pub fn ports(&self) -> Vec<&dyn Wakeable> {
        self.servers.iter().map(|s| s as &dyn Wakeable).collect()
    }

    /// Sends every waiting local request over the network.
    pub fn poll(&mut self, out: &UnboundedSender<Outbound>, counters: &Counters) {
        for server in 0..self.servers.len() {
            self.poll_server(server, out, counters);
        }
    }

    fn poll_server(&mut self, server: usize, out: &UnboundedSender<Outbound>, counters: &Counters) {
        loop {
            match self.servers[server].try_recv() {
                Ok(Some(req)) => {
                    let payload: Vec<&[f32]> = [Some(req.obs()), Some(req.prefix()), req.noise()]
                        .into_iter()
                        .flatten()
                        .collect();
                    let bytes = wire::encode_chunk_request(req.header(), &payload);
                    self.next += 1;
                    self.pending.insert(self.next, (server, req));
                    let _ = out.send(Outbound::ChunkAsk {
                        server,
                        id: self.next,
                        bytes,
                    });
                    counters.exported(SERVICE);
                }
                Ok(None) => return,
                // answered with an error status by the server port already
                Err(e) if e.is_invalid_message() => counters.refused(SERVICE),
                Err(e) => {
                    warn!(error = %e, "chunk requests not read");
                    return;
                }
            }
        }
    }

    /// Answers request `id` with what came back (or the status it failed with).
    pub fn reply(&mut self, id: u64, reply: Result<Vec<u8>, ChunkStatus>, counters: &Counters) {
        let Some((k, req)) = self.pending.remove(&id) else {
            return; // answered already (a late duplicate)
        };
        let server = &mut self.servers[k];
        let sent = match reply.map(|b| wire::decode_chunk_response(&b)) {
            Err(status) => server.respond_status(req, status),
            Ok(Err(refused)) => {
                warn!(service = SERVICE, reason = %refused, "refused a malformed reply from the network");
                counters.refused(SERVICE);
                server.respond_status(req, ChunkStatus::ServerError)
            }
            Ok(Ok((h, _))) if h.status != ChunkStatus::Ok as u32 => {
                counters.imported(SERVICE);
                server.respond_status(req, ChunkStatus::from_u32(h.status))
            }
            Ok(Ok((h, data))) => {
                counters.imported(SERVICE);
                let half = data.len() / 2;
                server.respond(
                    req,
                    &ChunkReply {
                        chunks: &data[..half],
                        noise: &data[half..],
                        policy_version: h.msg.policy_version,
                        infer_ms: h.infer_ms,
                        batch_size: h.batch_size,
                    },
                )
            }
        };
        if let Err(e) = sent {
            warn!(error = %e, "chunk reply not delivered to the actor");
        }
    }
}

/// The inference server's side: see the module docs.
pub struct Answerer {
    ipc: Ipc,
    servers: usize,
    /// One chunk client per (remote sender, inference server asked).
    clients: HashMap<(u64, usize), ChunkClient>,
    /// (remote sender, its request's sequence number) -> query id.
    pending: HashMap<(u64, u64), u64>,
    max_floats: usize,
}

impl Answerer {
    pub fn new(ipc: &Ipc, servers: usize) -> Self {
        Self {
            ipc: ipc.clone(),
            servers,
            clients: HashMap::new(),
            pending: HashMap::new(),
            max_floats: ipc.limits().request_max_floats(),
        }
    }

    pub fn ports(&self) -> Vec<&dyn Wakeable> {
        self.clients.values().map(|c| c as &dyn Wakeable).collect()
    }

    /// Passes query `id` on to local inference server `server`.
    pub fn query(
        &mut self,
        server: usize,
        id: u64,
        bytes: &[u8],
        out: &UnboundedSender<Outbound>,
        counters: &Counters,
    ) {
        let (h, data) = match wire::decode_chunk_request(bytes, self.max_floats) {
            Ok(r) => r,
            Err(refused) => {
                warn!(service = SERVICE, reason = %refused, "refused a malformed request from the network");
                counters.refused(SERVICE);
                let h = ChunkRequestHeader::default();
                return answer_status(out, id, &h, ChunkStatus::BadRequest);
            }
        };
        counters.imported(SERVICE);
        let sender = h.msg.sender;
        if server >= self.servers {
            warn!(
                server,
                servers = self.servers,
                "a request for an inference server this run does not have"
            );
            return answer_status(out, id, &h, ChunkStatus::Unavailable);
        }
        let client = match self.clients.entry((sender, server)) {
            std::collections::hash_map::Entry::Occupied(o) => o.into_mut(),
            std::collections::hash_map::Entry::Vacant(v) => {
                match self.ipc.chunk_client_of(self.servers, server) {
                    Ok(c) => v.insert(c),
                    Err(e) => {
                        warn!(error = %e, "no chunk client for a remote actor");
                        return answer_status(out, id, &h, ChunkStatus::Unavailable);
                    }
                }
            }
        };
        match client.send_raw(h, &[&data]) {
            Ok(seq) => {
                self.pending.insert((sender, seq), id);
            }
            Err(e) => {
                // no server yet, or this actor has too many requests out: it asks again
                if !matches!(e, IpcError::NoServer(_)) {
                    warn!(error = %e, "remote chunk request not passed on");
                }
                answer_status(out, id, &h, ChunkStatus::Unavailable);
            }
        }
    }

    /// Sends every answer the server has given back over the network.
    pub fn poll(&mut self, out: &UnboundedSender<Outbound>, counters: &Counters) {
        for (&(sender, _), client) in self.clients.iter_mut() {
            loop {
                let before = client.in_flight_seqs();
                match client.try_take() {
                    Ok(Some(resp)) => {
                        let key = (sender, resp.header.request_seq);
                        if let Some(id) = self.pending.remove(&key) {
                            let bytes = wire::encode_chunk_response(
                                &resp.header,
                                resp.chunks(),
                                resp.noise(),
                            );
                            let _ = out.send(Outbound::ChunkAnswer { id, bytes });
                            counters.exported(SERVICE);
                        }
                    }
                    Ok(None) => break,
                    Err(e) => {
                        let after = client.in_flight_seqs();
                        let status = match e {
                            IpcError::Rejected { status, .. } => status,
                            IpcError::Dropped(_) => ChunkStatus::Unavailable,
                            _ => ChunkStatus::ServerError,
                        };
                        for seq in before.iter().filter(|s| !after.contains(s)) {
                            if let Some(id) = self.pending.remove(&(sender, *seq)) {
                                let h = ChunkRequestHeader {
                                    msg: MsgHeader {
                                        sender,
                                        seq: *seq,
                                        ..MsgHeader::default()
                                    },
                                    ..ChunkRequestHeader::default()
                                };
                                answer_status(out, id, &h, status);
                            }
                        }
                    }
                }
            }
        }
    }
}

/// Answers query `id` with `status` and no chunks.
fn answer_status(
    out: &UnboundedSender<Outbound>,
    id: u64,
    req: &ChunkRequestHeader,
    status: ChunkStatus,
) {
    let h = ChunkResponseHeader {
        msg: MsgHeader::new(
            MsgKind::ChunkResponse,
            rtexpo_ipc::SenderId::bridge(std::process::id()),
            0,
            0,
        ),
        request_seq: req.msg.seq,
        request_stamp_ns: req.msg.stamp_ns,
        status: status as u32,
        n: req.n,
        horizon: req.horizon,
        action_dim: req.action_dim,
        d: req.d,
        ..ChunkResponseHeader::default()
    };
    let bytes = wire::encode_chunk_response(&h, &[], &[]);
    let _ = out.send(Outbound::ChunkAnswer { id, bytes });
}
