//! Chunk sampling, actor -> inference server -> actor, over iceoryx2 request-response.
//!
//! * Service `rtexpo/<ns>/chunk/<server>` (one per inference server): `request_response::<[f32], [f32]>()` with user headers
//!   [`ChunkRequestHeader`] / [`ChunkResponseHeader`]. Request payload: `obs (obs_dim) ++ prefix
//!   (d * A)`, with [`REQUEST_NOISE`] in its flags followed by `noise (N * H * A)`. Response
//!   payload: `chunks (N * H * A) ++ noise (N * H * A)`, row-major `[candidate][step][action]`.
//! * Routing is done by iceoryx2: a response goes to the
//!   [`PendingResponse`](iceoryx2::pending_response::PendingResponse) of the request it
//!   answers, so concurrent actors never see each other's chunks.
//! * Waking: the client notifies the event service `rtexpo/<ns>/chunk` after each send (the
//!   server listens); the server notifies the client's own event service
//!   `rtexpo/<ns>/chunk/response/<client id>` after each response. The client id is iceoryx2's
//!   `UniqueClientId` (`ActiveRequest::origin()`), unique per client port, so an actor only wakes
//!   for its own responses.
//!
//! | module | holds |
//! |---|---|
//! | `wire` | the request and response headers, flags, status codes and payload layouts |
//! | `service` | opening the request-response service and the two event services |
//! | `client` | the actor's side: [`ChunkRequest`], [`ChunkClient`], [`ChunkResponse`] |
//! | `server` | the inference server's side: [`ChunkServer`], [`IncomingChunkRequest`], [`ChunkReply`], [`ChunkShape`] |

mod client;
mod server;
mod service;
mod wire;

pub use client::{ChunkClient, ChunkRequest, ChunkResponse};
pub use server::{ChunkReply, ChunkServer, ChunkShape, IncomingChunkRequest};
pub use wire::{ChunkRequestHeader, ChunkResponseHeader, ChunkStatus, REQUEST_NOISE};

use crate::error::IpcError;
use crate::ipc::Ipc;

impl Ipc {
    /// A chunk client (actor side) of the one inference server 0, with this context's sender
    /// id.
    pub fn chunk_client(&self) -> Result<ChunkClient, IpcError> {
        ChunkClient::new(self, 1, 0)
    }

    /// A chunk client of `servers` inference servers that asks server `home` while it is
    /// there and another one while it is not.
    pub fn chunk_client_of(&self, servers: usize, home: usize) -> Result<ChunkClient, IpcError> {
        ChunkClient::new(self, servers, home)
    }

    /// Inference server 0's side; with `expected`, requests of another shape are answered
    /// with [`ChunkStatus::ShapeMismatch`].
    pub fn chunk_server(&self, expected: Option<ChunkShape>) -> Result<ChunkServer, IpcError> {
        ChunkServer::new(self, 0, expected)
    }

    /// Inference server `index`'s side (its own service, `chunk/<index>`).
    pub fn chunk_server_on(
        &self,
        index: usize,
        expected: Option<ChunkShape>,
    ) -> Result<ChunkServer, IpcError> {
        ChunkServer::new(self, index, expected)
    }
}
