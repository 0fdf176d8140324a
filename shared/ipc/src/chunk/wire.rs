//! The wire format of chunk sampling: the user headers of requests and responses, the request
//! flag, the response status codes, and where each part of a payload (layouts in the
//! [module doc](super)) sits: client and server read the offsets and lengths from the headers'
//! methods here.

use std::ops::Range;

use iceoryx2::prelude::ZeroCopySend;

use crate::header::MsgHeader;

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
    /// How long after `msg.stamp_ns` the requester can wait for the answer, in microseconds
    /// (its deadline: the chunk boundary the answer is for). The server gathers a batch until
    /// the earliest deadline would be missed; 0: answer as soon as possible.
    pub slack_us: u32,
    /// Zero (keeps the header a multiple of 8 bytes).
    pub reserved: u32,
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

impl ChunkRequestHeader {
    /// `N * H * A`: the floats of every candidate's chunk (or of its initial noise).
    pub(crate) fn candidates_len(&self) -> usize {
        self.n as usize * self.horizon as usize * self.action_dim as usize
    }
    /// Floats of the initial noise at the end of the payload: `N * H * A` with
    /// [`REQUEST_NOISE`], else 0.
    pub(crate) fn noise_len(&self) -> usize {
        if self.flags & REQUEST_NOISE != 0 {
            self.candidates_len()
        } else {
            0
        }
    }
    /// Where the observation sits in the payload.
    pub(crate) fn obs_range(&self) -> Range<usize> {
        0..self.obs_dim as usize
    }
    /// Where the prefix (`d * A` floats) sits in the payload.
    pub(crate) fn prefix_range(&self) -> Range<usize> {
        let at = self.obs_dim as usize;
        at..at + self.d as usize * self.action_dim as usize
    }
    /// Where the initial noise sits in the payload, if the request carries it.
    pub(crate) fn noise_range(&self) -> Option<Range<usize>> {
        let at = self.prefix_range().end;
        (self.flags & REQUEST_NOISE != 0).then(|| at..at + self.noise_len())
    }
    /// The payload length this header declares: `obs_dim + d * A + noise`.
    pub(crate) fn payload_len(&self) -> usize {
        self.prefix_range().end + self.noise_len()
    }
}

impl ChunkResponseHeader {
    /// `H * A`: the floats of one candidate.
    pub(crate) fn chunk_len(&self) -> usize {
        self.horizon as usize * self.action_dim as usize
    }
    /// `N * H * A`: the floats of the chunks, and again of the noise that follows them.
    pub(crate) fn chunks_len(&self) -> usize {
        self.n as usize * self.chunk_len()
    }
    /// The payload length of an `Ok` response: `2 * N * H * A`.
    pub(crate) fn payload_len(&self) -> usize {
        2 * self.chunks_len()
    }
}

const _: () = assert!(std::mem::size_of::<MsgHeader>() == 40);
const _: () = assert!(std::mem::size_of::<ChunkRequestHeader>() == 80);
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
