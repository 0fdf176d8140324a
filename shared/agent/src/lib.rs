//! `rtexpo-agent`: what the actor and the learner share.
//!
//! - [`nets`]: the execution-time networks the learner publishes to the actors (the target
//!   critic ensemble and the edit policy, with the input normalization), their sizes and their
//!   serialized form on the `actor` weights channel.
//! - [`select`]: the one edit-and-select step of Real-Time EXPO-FT: edit every base window with
//!   the edit policy, score base and edited windows with the minimum of two sampled critics,
//!   take the argmax per group ([`rtexpo_nets::select::best_in_groups`]). The actor calls it with one
//!   group of 2N candidates on the latest observation; the learner's backup with one group of
//!   {a, a + edit} per transition.
//! - [`realtime`]: real-time scheduling and the CPU wake-up latency request that the wall-clock
//!   actor (and `rtexpo bench system`) hold.
//! - [`wire`]: the transition record layout on the `transitions` stream (declared once here)
//!   and the conversion from and to [`rtexpo_rollout::ChunkTransition`].

pub mod nets;
pub mod process;
pub mod realtime;
pub mod select;
pub mod selector;
pub mod wire;

pub use nets::{ActorNets, AgentDims, InputNorm};
pub use select::{Scorer, Selection, edit_and_select, sample_pair};
pub use wire::TransitionWire;

#[cfg(test)]
pub(crate) fn tests_device() -> burn::prelude::Device {
    rtexpo_nets::device::inference()
}
