//! The learner of Real-Time EXPO-FT: replay ([`replay`]), the update call ([`update`]) and the
//! Polyak target update ([`polyak`]); DSRL's update call ([`dsrl`]). The process (`src/main.rs`) feeds it transitions from
//! the actors and publishes versioned weights.

pub mod dsrl;
pub mod polyak;
pub mod replay;
pub mod update;
