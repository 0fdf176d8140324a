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
    /// Record publishers per stream, i.e. actors (8).
    pub record_max_publishers: usize,
    /// Record subscribers per stream (2: the learner plus a monitor).
    pub record_max_subscribers: usize,
    /// Largest serialized weights blob in bytes (64 MiB; the Kinetix actor networks, with their
    /// 776-value critic input, are 19 MB).
    pub weights_max_bytes: usize,
    /// Weights subscribers per channel (6: server + 4 actors + 1 spare).
    pub weights_max_subscribers: usize,
    /// Weights publishers per channel (2: the learner plus a restarting one).
    pub weights_max_publishers: usize,
    /// Control publishers and subscribers each (16).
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
            weights_max_subscribers: 6,
            weights_max_publishers: 2,
            control_max_ports: 16,
            control_buffer: 16,
        }
    }
}

impl Limits {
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
