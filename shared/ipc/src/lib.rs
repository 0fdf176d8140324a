//! `rtexpo-ipc`: the one module that declares every iceoryx2 service of rtexpo — names, payload
//! layouts, headers, size limits — and how to wait on them without spinning. No other crate
//! spells a service name.
//!
//! # Services
//!
//! All names are `rtexpo/<namespace>/<leaf>` ([`Ipc::service_name`], leaves in [`names`]); the
//! namespace is run-scoped so parallel runs and tests never meet.
//!
//! | leaf | pattern | payload | direction |
//! |---|---|---|---|
//! | `chunk` | request-response `[f32]` -> `[f32]`, headers [`ChunkRequestHeader`] / [`ChunkResponseHeader`] | obs ++ prefix -> chunks ++ noise | actor -> server -> actor |
//! | `chunk` | event | wakes the server | actor -> server |
//! | `chunk/response/<client id>` | event | wakes one client | server -> actor |
//! | `record/<stream>` (+ event) | pub-sub `[f32]`, header [`RecordHeader`] | named segments ([`RecordLayout`]) | actor -> learner (`transitions`) |
//! | `weights/<channel>` (+ event) | pub-sub `[u8]`, header [`WeightsHeader`], history 1 | serialized weights | learner -> server (`base`), actors (`actor`) |
//! | `weights/<channel>/join` | event | "deliver me the history" | subscriber -> publisher |
//! | `control` (+ event) | pub-sub [`ControlMsg`] | shutdown, episode end, pause | any -> any |
//! | `bell/<pid>-<n>` | event | wakes a thread fed over a channel ([`Bell`]) | any thread -> its owner |
//!
//! Every header starts with [`MsgHeader`]: schema version ([`SCHEMA_VERSION`]), message kind,
//! sender id ([`SenderId`], `role << 32 | index`), per-port sequence number, `CLOCK_MONOTONIC`
//! timestamp ([`now_ns`], comparable across processes) and the policy version the message was
//! produced with (so policy lag can be measured).
//!
//! # Chunk sampling: why request-response
//!
//! iceoryx2 0.10's request-response routes each response to the `PendingResponse` of the
//! request it answers, so several actors share one server with no routing code of ours; the
//! server holds `ActiveRequest`s while it batches (drain the queue, one forward pass, answer
//! each). A request whose client gave up (dropped its `PendingResponse`) is reported as
//! cancelled and is not served (`enable_fire_and_forget_requests(false)`). Request-response has
//! no wake-up of its own, so two event services do that: clients notify `chunk`, the server
//! notifies each client's own `chunk/response/<UniqueClientId>`, so an actor wakes only for its
//! own answers. A send with no server connected fails at once with [`IpcError::NoServer`]
//! (iceoryx2 would otherwise accept it and never answer).
//!
//! # Waiting
//!
//! Every receiving port has `wait(timeout)` (blocks on its event listener through a
//! one-listener `WaitSet`) and implements
//! [`Wakeable`]; [`wait_any`] multiplexes several ports through one iceoryx2 `WaitSet` (epoll).
//! Senders notify after every send; listeners are drained after every wake-up (an undrained
//! listener makes a `WaitSet` spin). See [`wait`](mod@wait).
//!
//! # Validation
//!
//! Receivers check schema version, message kind, declared lengths against the payload length,
//! limits, and finiteness of every float. A bad message is dropped, logged with `tracing::warn!`
//! and returned as [`IpcError::Invalid`]; the port stays usable. An invalid chunk request is
//! also answered with an error status so the actor does not wait for nothing. Senders run the
//! same checks before sending and return [`IpcError::Limit`].
//!
//! # Isolation, cleanup, crashes
//!
//! [`Ipc::new`]`(namespace, config_prefix)` creates an iceoryx2 node whose
//! `config.global.prefix` is `config_prefix` (default [`DEFAULT_PREFIX`]): every file iceoryx2
//! creates — shared memory in `/dev/shm`, sockets and service/node files under `/tmp/iceoryx2/`
//! — starts with it, so tests with unique prefixes run in parallel and can check that nothing
//! is left ([`leftover_resources`]). Dropping ports and the `Ipc` removes everything the node
//! owned; what stays is one 4 KiB page per domain (iceoryx2's global node counter), which
//! [`remove_domain`] removes once no process uses the domain (the tests do this at the end;
//! a launcher should do it before starting a run's processes and after they exited).
//!
//! A process killed with SIGKILL leaves its files behind (75 in `tests/crash.rs`). iceoryx2
//! notices the dead node (its monitor file lock is gone) and removes its resources when another
//! node of the domain is created (checked in the test: the restarted process's `Ipc::new`
//! removes them), when a service is opened, on [`Ipc::cleanup_dead_nodes`] or in
//! [`remove_domain`]; `open_or_create` of every service works in the restarted process.
//! Signal handling of iceoryx2 is disabled (it would otherwise catch SIGINT/SIGTERM).
//!
//! # Shared memory footprint
//!
//! iceoryx2 reserves every publisher's data segment up front: `samples x max payload`, with
//! `samples = subscribers x (buffer + borrowed) + history + loaned` (34 with the default
//! config). It does not zero them, so tmpfs commits pages only as samples are written. The
//! services here set those numbers explicitly and low; weights publishers reserve
//! `Limits::weights_max_subscribers + 2` samples of the capacity the learner asks for (see
//! [`weights`]). [`Ipc::shm_usage`] reports reserved and resident bytes of a domain; the test
//! `footprint` builds the full topology (1 server, 4 actors, 1 learner, two 10 MiB weights
//! channels): 205 MiB reserved, 20 MiB resident after the first weights, 53 MiB in steady
//! state (numbers in `README.md`).
//!
//! # iceoryx2 0.10 behaviour this crate works around
//!
//! * History reaches a late subscriber only when the *publisher* next updates its connections
//!   (on a send or `update_connections()`): weights subscribers announce themselves on a `join`
//!   event that the learner answers ([`WeightsPublisher::serve`]).
//! * A sample whose publisher is dropped before the subscriber connected to it (the subscriber
//!   connects lazily, on its next receive) is lost. Keep publishers alive for the life of the
//!   process; a launcher that sends [`ControlCommand::Shutdown`] must keep its
//!   [`ControlPublisher`] until the children have exited (a send-and-drop lost the shutdown
//!   message in 4 of 11 runs of the `roundtrip` example here).
//! * `Listener::timed_wait` uses a socket receive timeout that the kernel rounds up to
//!   scheduler ticks (a 1 ms wait took 6-8 ms, 10 ms took 14-18 ms); waiting goes through a
//!   `WaitSet` (epoll) instead, which wakes within ~0.3 ms of the deadline.
//! * A request is delivered to *every* connected server; run one inference server per
//!   namespace (during a restart overlap both answer and the client keeps the first).
//! * A request sent while no server is connected is accepted and never answered; the client
//!   checks the connection count and returns [`IpcError::NoServer`].
//! * Every domain keeps a 4 KiB global segment after its last node is gone ([`remove_domain`]).
//! * Nodes and `WaitSet`s install SIGINT/SIGTERM handlers by default; disabled here.
//! * Service settings are fixed by the creator and checked by every opener, so all processes
//!   must use the same [`Limits`].
//!
//! # Threads
//!
//! Ports use iceoryx2's single-threaded `ipc::Service`: create an [`Ipc`] (cheap) in every
//! thread that talks IPC; ports are not `Send`.

pub mod bell;
pub mod chunk;
pub mod control;
pub mod error;
pub mod header;
pub mod ipc;
pub mod limits;
pub mod record;
pub mod wait;
pub mod weights;

pub use bell::{Bell, BellRinger};
pub use chunk::{
    ChunkClient, ChunkReply, ChunkRequest, ChunkRequestHeader, ChunkResponse, ChunkResponseHeader,
    ChunkServer, ChunkShape, ChunkStatus, IncomingChunkRequest,
};
pub use control::{ControlCommand, ControlMsg, ControlPublisher, ControlSubscriber};
pub use error::IpcError;
pub use header::{
    MsgHeader, MsgKind, Role, SCHEMA_VERSION, SenderId, copied_out_bytes, now_ns, process_cpu_ns,
    thread_cpu_ns,
};
pub use ipc::{
    DEFAULT_PREFIX, DomainRemoval, Ipc, SHM_DIR, ShmUsage, Svc, iceoryx2_root_dir,
    leftover_resources, names, remove_domain, shm_usage,
};
pub use limits::{BRIDGE_PORTS, Limits};
pub use record::{
    MAX_SEGMENTS, Record, RecordHeader, RecordLayout, RecordMeta, RecordPublisher, RecordRef,
    RecordSubscriber, SegLen,
};
pub use wait::{Wakeable, wait_any};
pub use weights::{Weights, WeightsHeader, WeightsPublisher, WeightsSubscriber};

/// The iceoryx2 version this crate is built on, re-exported so users need no direct dependency.
pub use iceoryx2;
