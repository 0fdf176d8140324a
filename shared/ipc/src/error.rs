//! The crate's one error type.

use std::fmt::Debug;
use std::time::Duration;

use crate::chunk::ChunkStatus;

/// Everything that can go wrong in `rtexpo-ipc`.
///
/// [`IpcError::Invalid`] is special: it means *one received message was malformed and has been
/// dropped* (it is also logged with `tracing::warn!`). The port stays usable; keep receiving.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// An iceoryx2 call failed (creating a node, service or port, loaning, sending, waiting).
    #[error("iceoryx2: {op} failed: {detail}")]
    Iceoryx {
        /// What was attempted, e.g. `open service rtexpo/x/chunk`.
        op: String,
        /// The iceoryx2 error, formatted.
        detail: String,
    },
    /// A received message failed validation and was dropped.
    #[error("dropped invalid {what} from {sender:#x}: {reason}")]
    Invalid {
        /// Which message type.
        what: &'static str,
        /// The sender id from the (possibly bogus) header.
        sender: u64,
        /// Why it was rejected.
        reason: String,
    },
    /// The caller asked for something outside the configured [`crate::Limits`] or passed
    /// inconsistent lengths; nothing was sent.
    #[error("rejected before sending: {0}")]
    Limit(String),
    /// A chunk request was sent but no inference server is connected.
    #[error("no inference server is connected to {0}")]
    NoServer(String),
    /// The client already has `Limits::max_in_flight` requests outstanding.
    #[error("{0} chunk requests already in flight (Limits::max_in_flight)")]
    TooManyInFlight(usize),
    /// The server answered with an error status.
    #[error("inference server rejected chunk request {seq}: {status:?}")]
    Rejected {
        /// The request's sequence number.
        seq: u64,
        /// The status the server sent.
        status: ChunkStatus,
    },
    /// The server dropped the request without answering (server gone or request discarded).
    #[error("inference server dropped chunk request {0} without answering")]
    Dropped(u64),
    /// A blocking call ran out of time.
    #[error("timed out after {0:?}")]
    Timeout(Duration),
    /// [`crate::remove_domain`] found live nodes in the domain.
    #[error("iceoryx2 domain {prefix:?} still has {alive} live node(s)")]
    DomainInUse {
        /// The domain prefix.
        prefix: String,
        /// Live (or not yet inspectable) nodes.
        alive: usize,
    },
    /// A namespace, prefix or channel name is not usable.
    #[error("bad name {0:?}: {1}")]
    BadName(String, &'static str),
}

impl IpcError {
    /// True for [`IpcError::Invalid`]: one bad message was dropped, the port is fine.
    pub fn is_invalid_message(&self) -> bool {
        matches!(self, IpcError::Invalid { .. })
    }

    pub(crate) fn invalid(what: &'static str, sender: u64, reason: impl Into<String>) -> Self {
        let reason = reason.into();
        tracing::warn!(what, sender = format_args!("{sender:#x}"), %reason, "dropping invalid message");
        IpcError::Invalid {
            what,
            sender,
            reason,
        }
    }
}

/// Maps any iceoryx2 error into [`IpcError::Iceoryx`] with a description of the operation.
pub(crate) fn ice<E: Debug>(op: impl Into<String>) -> impl FnOnce(E) -> IpcError {
    move |e| IpcError::Iceoryx {
        op: op.into(),
        detail: format!("{e:?}"),
    }
}
