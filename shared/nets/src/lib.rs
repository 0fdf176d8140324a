//! rtexpo's networks (burn): the flow-matching chunk policy with its sampling modes,
//! normalization and checkpoints, prefix-conditioned BC, and the REDQ critic ensemble.
//! The compute device is chosen in [`device`].

pub mod argmax;
pub mod bc;
pub mod checkpoint;
pub mod critic;
pub mod device;
pub mod edit;
pub mod edit_fused;
pub mod ensemble;
pub mod flow;
pub mod flow_train;
pub mod fused;
mod matmul;
pub mod normalize;
pub mod policy;
pub mod polyak;
pub mod state;

pub use flow::{FlowConfig, FlowModel};
pub use normalize::{Normalizer, Stats};
pub use policy::{BasePolicy, ChunkRequest, Chunks, Forward, GuidedRequest, SampledBatch};
