//! The latency conditions an actor runs under (`--latency`, read by `rtexpo train` and the
//! actor).

use std::fmt;
use std::str::FromStr;

use anyhow::{Result, bail};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Latency {
    /// Lock-step on the paper's timeline with a fixed delay d (faster than real time).
    ChunkDelay,
    /// The control loop on the monotonic clock at the task's rate; the delay is the real
    /// latency plus `--inject-latency-ms`.
    WallClock,
}

impl Latency {
    pub const ALL: [Latency; 2] = [Latency::ChunkDelay, Latency::WallClock];

    pub fn name(self) -> &'static str {
        match self {
            Self::ChunkDelay => "chunk-delay",
            Self::WallClock => "wall-clock",
        }
    }
}

impl fmt::Display for Latency {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl serde::Serialize for Latency {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl FromStr for Latency {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        match Self::ALL.iter().find(|l| l.name() == s) {
            Some(l) => Ok(*l),
            None => bail!("unknown latency condition '{s}' (known: chunk-delay, wall-clock)"),
        }
    }
}
