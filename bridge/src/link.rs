//! What the bridge's two sides hand each other: the IPC thread (every iceoryx2 port) sends
//! [`Outbound`] to the network task over a tokio channel; the network side sends [`Inbound`] to
//! the IPC thread over a std channel and rings its bell ([`rtexpo_ipc::Bell`]) so it wakes.
//! And the key expressions, declared once: `rtexpo/<namespace>/<leaf>` with the leaf the
//! iceoryx2 service's ([`rtexpo_ipc::names`]).

use rtexpo_ipc::{BellRinger, ChunkStatus, names};

/// A carried pub-sub topic that is not weights.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Topic {
    Transitions,
    Control,
    Acks,
}

impl Topic {
    /// Its name in counters and logs.
    pub fn name(self) -> &'static str {
        match self {
            Topic::Transitions => names::TRANSITIONS,
            Topic::Control => names::CONTROL,
            Topic::Acks => names::ACKS,
        }
    }
}

/// From the IPC thread to the network.
#[derive(Debug)]
pub enum Outbound {
    /// A record or control message to publish.
    Put { topic: Topic, bytes: Vec<u8> },
    /// New weights on `channel` (also kept as the channel's latest value).
    Weights {
        channel: &'static str,
        bytes: Vec<u8>,
    },
    /// A local actor's chunk request for inference server `server`, to ask the server host.
    ChunkAsk {
        server: usize,
        id: u64,
        bytes: Vec<u8>,
    },
    /// The answer to remote query `id`.
    ChunkAnswer { id: u64, bytes: Vec<u8> },
}

/// From the network to the IPC thread.
#[derive(Debug)]
pub enum Inbound {
    Put {
        topic: Topic,
        bytes: Vec<u8>,
    },
    Weights {
        channel: &'static str,
        bytes: Vec<u8>,
    },
    /// A remote actor's chunk request for inference server `server` (query `id`).
    ChunkQuery {
        server: usize,
        id: u64,
        bytes: Vec<u8>,
    },
    /// The reply to local request `id`, or why there is none.
    ChunkReply {
        id: u64,
        reply: Result<Vec<u8>, ChunkStatus>,
    },
}

/// Hands [`Inbound`] messages to the IPC thread and wakes it (`Clone + Send`).
#[derive(Clone)]
pub struct Deliver {
    pub tx: std::sync::mpsc::Sender<Inbound>,
    pub bell: BellRinger,
}

impl Deliver {
    pub fn send(&self, m: Inbound) {
        if self.tx.send(m).is_ok() {
            self.bell.ring();
        }
    }
}

/// The run's key expressions.
#[derive(Debug, Clone)]
pub struct Keys {
    namespace: String,
}

impl Keys {
    pub fn new(namespace: &str) -> Self {
        Self {
            namespace: namespace.to_string(),
        }
    }
    fn key(&self, leaf: &str) -> String {
        format!("rtexpo/{}/{leaf}", self.namespace)
    }
    pub fn topic(&self, t: Topic) -> String {
        match t {
            Topic::Transitions => self.key(&format!("{}/{}", names::RECORD, names::TRANSITIONS)),
            Topic::Control => self.key(names::CONTROL),
            Topic::Acks => self.key(names::ACKS),
        }
    }
    pub fn weights(&self, channel: &str) -> String {
        self.key(&format!("{}/{channel}", names::WEIGHTS))
    }
    /// Inference server `server`'s chunk service.
    pub fn chunk(&self, server: usize) -> String {
        self.key(&names::chunk_service(server))
    }
}
