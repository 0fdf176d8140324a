//! The learner of Real-Time EXPO-FT: replay ([`replay`]) and the update call ([`update`], Polyak
//! targets with `rtexpo_nets::polyak`); the SAC baselines' update call, DSRL and RLPD ([`sac`]).
//! Both share the chunk-level TD target ([`td`]) and the temperature step ([`temperature`]).
//! The process (`src/main.rs`) feeds it transitions from
//! the actors and publishes versioned weights.

pub mod intake;
pub mod ledger;
pub mod pace;
pub mod replay;
pub mod replay_log;
pub mod sac;
pub mod store;
pub mod td;
pub mod temperature;
pub mod update;
