//! The learner of Real-Time EXPO-FT: replay ([`replay`]), the update call ([`update`]) and the
//! Polyak target update ([`polyak`]); the SAC baselines' update call, DSRL and RLPD ([`sac`]). The process (`src/main.rs`) feeds it transitions from
//! the actors and publishes versioned weights.

pub mod polyak;
pub mod replay;
pub mod sac;
pub mod update;
