//! `rtexpo-bridge`: carries one host's iceoryx2 services of a run onto Zenoh and back, so the
//! actors, the learner and the inference server can run on different hosts while the three
//! processes stay as they are (they see the same services with the same layouts).
//!
//! | module | holds |
//! |---|---|
//! | `plan` | what a host's bridge carries and which way, from what runs there |
//! | `wire` | the network form of every message (its header byte for byte, then its payload) |
//! | `link` | the messages between the two sides, the key expressions |
//! | `local` | the IPC thread: every iceoryx2 port of the bridge |
//! | `chunk` | chunk requests and responses across hosts (both halves) |
//! | `net` | the Zenoh side (tokio) |
//! | `counters` | forwarded / refused per service |

pub mod chunk;
pub mod counters;
pub mod link;
pub mod local;
pub mod net;
pub mod plan;
pub mod wire;
