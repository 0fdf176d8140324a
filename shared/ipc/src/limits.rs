//! Size limits of every service. They become iceoryx2 service settings and shared-memory
//! sizes, so **every process of a run must use the same `Limits`** (an opener asking for more
//! than the creator configured fails with an iceoryx2 "does not support requested ..." error).

/// Size limits of every service (defaults in parentheses).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Limits {
    /// Longest policy observation in a chunk request (1024; Kinetix "large" is 679).
    pub max_obs_dim: usize,
    /// Most candidates per chunk request (64; the paper uses N = 32).
    pub max_candidates: usize,
    /// Longest chunk horizon H (16).
    pub max_horizon: usize,
    /// Largest action dimension A (8).
    pub max_action_dim: usize,
    /// Most chunk clients (actors, tests) at once (16).
    pub max_chunk_clients: usize,
    /// Most inference servers at once (2: one plus a restarting one).
    pub max_chunk_servers: usize,
    /// Requests one client may have outstanding (2).
    pub max_in_flight: usize,
    /// Longest record (transition) in floats (8192 = 32 KiB).
    pub record_max_floats: usize,
    /// Records a subscriber buffers before the oldest is overwritten (384: a 256-step Kinetix
    /// episode of RLPD's one-step transitions and a half; a chunk-delay actor runs at most
    /// one episode ahead of the learner).
    pub record_buffer: usize,
    /// Record publishers per stream: the actors and a bridge (8).
    pub record_max_publishers: usize,
    /// Record subscribers per stream (2: the learner plus a monitor).
    pub record_max_subscribers: usize,
    /// Largest serialized weights blob in bytes (64 MiB; the Kinetix actor networks, with their
    /// 776-value critic input, are 19 MB).
    pub weights_max_bytes: usize,
    /// Weights subscribers per channel (7: server + 5 actors + a bridge).
    pub weights_max_subscribers: usize,
    /// Weights publishers per channel (2: the learner plus a restarting one).
    pub weights_max_publishers: usize,
    /// Control publishers and subscribers each (17).
    pub control_max_ports: usize,
    /// Control messages a subscriber buffers (16).
    pub control_buffer: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_obs_dim: 1024,
            max_candidates: 64,
            max_horizon: 16,
            max_action_dim: 8,
            max_chunk_clients: 16,
            max_chunk_servers: 2,
            max_in_flight: 2,
            record_max_floats: 8192,
            record_buffer: 384,
            record_max_publishers: 8,
            record_max_subscribers: 2,
            weights_max_bytes: 64 << 20,
            weights_max_subscribers: 7,
            weights_max_publishers: 2,
            // the 5 actors the defaults hold and the 12 other ports `for_actors` counts beside them
            control_max_ports: 17,
            control_buffer: 16,
        }
    }
}

/// Ports one bridge (`rtexpo-bridge`, carrying a run's services to other hosts) takes on a host
/// beside the run's own processes: a record publisher or subscriber on the transitions stream,
/// a weights subscriber per carried channel, a publisher and subscribers on each control topic.
/// Its chunk clients stand for remote actors, so they are counted among the actors. Every
/// host's services leave room for one, so a run with a bridge opens every service it opens
/// without one.
pub const BRIDGE_PORTS: usize = 1;

impl Limits {
    /// Most actors one run can have under these limits (on all its hosts together): each actor
    /// is a record publisher, a weights subscriber (beside the server's), a chunk client and a
    /// port on every control topic (beside the learner's, the server's, the launcher's and a
    /// spare), and every host keeps room for a bridge ([`BRIDGE_PORTS`]).
    pub fn max_actors(&self) -> usize {
        self.record_max_publishers
            .saturating_sub(BRIDGE_PORTS)
            .min(
                self.weights_max_subscribers
                    .saturating_sub(1 + BRIDGE_PORTS),
            )
            .min(self.max_chunk_clients)
            .min(self.control_max_ports.saturating_sub(4 + BRIDGE_PORTS))
    }

    /// The default limits, raised where `actors` actors (and a bridge) need more (every process
    /// of a run must use the same).
    pub fn for_actors(actors: usize) -> Self {
        let d = Self::default();
        Self {
            record_max_publishers: d.record_max_publishers.max(actors + BRIDGE_PORTS),
            weights_max_subscribers: d.weights_max_subscribers.max(actors + 1 + BRIDGE_PORTS),
            max_chunk_clients: d.max_chunk_clients.max(actors),
            // beside the actors: the learner, the launcher, up to 8 inference servers, a bridge
            // and a monitor
            control_max_ports: d.control_max_ports.max(actors + 12),
            ..d
        }
    }

    /// Refuses `actors` actors if these limits cannot hold them (and a bridge), naming the limit.
    pub fn check_actors(&self, actors: usize) -> Result<(), String> {
        let b = BRIDGE_PORTS;
        let limits = [
            (
                "record_max_publishers",
                self.record_max_publishers,
                actors + b,
            ),
            (
                "weights_max_subscribers",
                self.weights_max_subscribers,
                actors + 1 + b,
            ),
            ("max_chunk_clients", self.max_chunk_clients, actors),
            ("control_max_ports", self.control_max_ports, actors + 4 + b),
        ];
        match limits.iter().find(|(_, limit, need)| need > limit) {
            Some((name, limit, need)) => Err(format!(
                "{actors} actors need {need} of Limits::{name}, which is {limit} (at most {} actors)",
                self.max_actors()
            )),
            None => Ok(()),
        }
    }

    /// Longest chunk-request payload in floats: observation + a full-horizon prefix + the
    /// initial noise of every candidate.
    pub fn request_max_floats(&self) -> usize {
        self.max_obs_dim + (1 + self.max_candidates) * self.max_horizon * self.max_action_dim
    }

    /// Longest chunk-response payload in floats: chunks + noise.
    pub fn response_max_floats(&self) -> usize {
        2 * self.max_candidates * self.max_horizon * self.max_action_dim
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn too_many_actors_are_refused_naming_the_limit() {
        let l = Limits::default();
        assert_eq!(l.max_actors(), 5);
        assert!(l.check_actors(5).is_ok());
        let err = l.check_actors(6).unwrap_err();
        assert!(err.contains("weights_max_subscribers"), "{err}");
        let big = Limits::for_actors(64);
        assert_eq!(big.max_actors(), 64);
        // processes sized for the default 5 actors (`--max-actors`) and a node on the defaults
        // (`Ipc::new`) open the same services
        for actors in 1..=5 {
            assert_eq!(Limits::for_actors(actors), l, "the defaults hold up to 5");
        }
    }
}
