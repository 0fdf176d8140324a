//! The common header every message carries, sender ids, message kinds and the process-shared
//! monotonic clock.

use iceoryx2::prelude::ZeroCopySend;

/// Version of every payload layout and header in this crate. Bump it whenever a header field or
/// a payload layout changes; receivers drop messages with any other value.
pub const SCHEMA_VERSION: u32 = 3;

/// What a message is; stored in [`MsgHeader::kind`] and checked by every receiver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum MsgKind {
    /// actor -> inference server: observation + prefix.
    ChunkRequest = 1,
    /// inference server -> actor: candidate chunks + noise.
    ChunkResponse = 2,
    /// a generic `f32` record (transitions, episode summaries), see [`crate::record`].
    Record = 3,
    /// serialized network weights, see [`crate::weights`].
    Weights = 4,
    /// a control message (shutdown, episode end), see [`crate::control`].
    Control = 5,
}

impl MsgKind {
    /// The kind for a raw `u32`, `None` if unknown.
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            1 => Self::ChunkRequest,
            2 => Self::ChunkResponse,
            3 => Self::Record,
            4 => Self::Weights,
            5 => Self::Control,
            _ => return None,
        })
    }
}

/// The role of a process; the high 32 bits of a [`SenderId`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum Role {
    /// Not set / unknown.
    Unknown = 0,
    /// An actor process (one simulated robot).
    Actor = 1,
    /// The inference server.
    InferenceServer = 2,
    /// The learner.
    Learner = 3,
    /// Tests, benchmarks and command-line tools.
    Tool = 4,
    /// A bridge carrying a run's services to other hosts (`rtexpo-bridge`).
    Bridge = 5,
}

/// Who sent a message: `role << 32 | index`, e.g. `SenderId::new(Role::Actor, 3)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Default)]
pub struct SenderId(pub u64);

impl SenderId {
    /// A sender id from a role and an index within the role.
    pub const fn new(role: Role, index: u32) -> Self {
        Self(((role as u64) << 32) | index as u64)
    }
    /// Actor number `index`.
    pub const fn actor(index: u32) -> Self {
        Self::new(Role::Actor, index)
    }
    /// Inference server number `index`.
    pub const fn server(index: u32) -> Self {
        Self::new(Role::InferenceServer, index)
    }
    /// The learner.
    pub const fn learner() -> Self {
        Self::new(Role::Learner, 0)
    }
    /// A tool/test sender.
    pub const fn tool(index: u32) -> Self {
        Self::new(Role::Tool, index)
    }
    /// A bridge (index: its process id).
    pub const fn bridge(index: u32) -> Self {
        Self::new(Role::Bridge, index)
    }
    /// The role part.
    pub fn role(self) -> Role {
        match (self.0 >> 32) as u32 {
            1 => Role::Actor,
            2 => Role::InferenceServer,
            3 => Role::Learner,
            4 => Role::Tool,
            5 => Role::Bridge,
            _ => Role::Unknown,
        }
    }
    /// The index part.
    pub fn index(self) -> u32 {
        self.0 as u32
    }
}

impl std::fmt::Display for SenderId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let role = match self.role() {
            Role::Unknown => "unknown",
            Role::Actor => "actor",
            Role::InferenceServer => "server",
            Role::Learner => "learner",
            Role::Tool => "tool",
            Role::Bridge => "bridge",
        };
        write!(f, "{role}-{}", self.index())
    }
}

/// The header every message starts with (embedded as the first field of each user header).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("rtexpo::MsgHeader")]
#[repr(C)]
pub struct MsgHeader {
    /// [`SCHEMA_VERSION`] of the sender.
    pub schema: u32,
    /// A [`MsgKind`] as `u32`.
    pub kind: u32,
    /// The sender's [`SenderId`].
    pub sender: u64,
    /// Per-port sequence number, starting at 1 (gaps mean lost messages).
    pub seq: u64,
    /// `CLOCK_MONOTONIC` in nanoseconds when the message was written ([`now_ns`]); comparable
    /// across processes on the same host.
    pub stamp_ns: u64,
    /// The policy version the message was produced with (weights version for weights and chunk
    /// responses; the actor's current version for requests and records).
    pub policy_version: u64,
}

impl MsgHeader {
    /// A fresh header stamped now.
    pub fn new(kind: MsgKind, sender: SenderId, seq: u64, policy_version: u64) -> Self {
        Self {
            schema: SCHEMA_VERSION,
            kind: kind as u32,
            sender: sender.0,
            seq,
            stamp_ns: now_ns(),
            policy_version,
        }
    }

    /// The sender as a [`SenderId`].
    pub fn sender_id(&self) -> SenderId {
        SenderId(self.sender)
    }

    /// Checks schema version and kind; the reason as text on failure.
    pub fn check(&self, kind: MsgKind) -> Result<(), String> {
        if self.schema != SCHEMA_VERSION {
            return Err(format!(
                "schema version {} (expected {SCHEMA_VERSION})",
                self.schema
            ));
        }
        if self.kind != kind as u32 {
            return Err(format!(
                "message kind {} (expected {} = {:?})",
                self.kind, kind as u32, kind
            ));
        }
        Ok(())
    }

    /// Milliseconds since [`MsgHeader::stamp_ns`] (0 if the stamp is in the future).
    pub fn age_ms(&self) -> f64 {
        now_ns().saturating_sub(self.stamp_ns) as f64 * 1e-6
    }
}

/// `CLOCK_MONOTONIC` in nanoseconds: the clock every header stamp uses. Unlike
/// [`std::time::Instant`] its value means the same thing in every process of the host.
pub fn now_ns() -> u64 {
    clock_ns(libc::CLOCK_MONOTONIC)
}

/// CPU time consumed by the calling thread, in nanoseconds (`CLOCK_THREAD_CPUTIME_ID`); used to
/// check that waiting does not spin.
pub fn thread_cpu_ns() -> u64 {
    clock_ns(libc::CLOCK_THREAD_CPUTIME_ID)
}

/// CPU time consumed by the calling process (all its threads), in nanoseconds
/// (`CLOCK_PROCESS_CPUTIME_ID`): how many cores a process kept busy over a span.
pub fn process_cpu_ns() -> u64 {
    clock_ns(libc::CLOCK_PROCESS_CPUTIME_ID)
}

fn clock_ns(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; both clock ids exist on Linux.
    let rc = unsafe { libc::clock_gettime(clock, &mut ts) };
    debug_assert_eq!(rc, 0);
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Index of the first non-finite value, if any.
pub(crate) fn first_non_finite(v: &[f32]) -> Option<usize> {
    v.iter().position(|x| !x.is_finite())
}

/// Bytes the copying conveniences ([`crate::RecordSubscriber::try_recv`],
/// [`crate::WeightsSubscriber::try_recv`]) have copied out of shared memory in this process.
/// The hot paths read in place (`try_recv_with`, [`crate::ChunkResponse::chunks`]), so in the
/// three processes this stays 0; a test pins it.
static COPIED_OUT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

pub(crate) fn count_copied_out(bytes: usize) {
    COPIED_OUT.fetch_add(bytes as u64, std::sync::atomic::Ordering::Relaxed);
}

/// See [`COPIED_OUT`].
pub fn copied_out_bytes() -> u64 {
    COPIED_OUT.load(std::sync::atomic::Ordering::Relaxed)
}
