//! What a bridge carries, and which way, from what runs on its host.
//!
//! Every service has one kind of producer (transitions: actors; weights: the learner; acks: the
//! learner; chunk answers: the inference server). A bridge *exports* a service (local
//! subscriber -> Zenoh) when its producer runs on this host, and *imports* it (Zenoh -> local
//! publisher) when the producer runs elsewhere and a consumer runs here; never both, so nothing
//! it republished comes back to it. Control messages go both ways, split by the sender's role:
//! the learner's host exports what non-actors send (the learner's Progress, the launcher's
//! Shutdown) and imports what actors send (EpisodeEnd, Eval, ActorDone); every other host does
//! the opposite. A bridge republishes with the original sender, so its own subscriber sees the
//! republished messages with the role it does not export. Heartbeats are not carried: each
//! host's supervisor watches its own processes.

use rtexpo_ipc::{Role, names};

/// What runs on this host.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum HostRole {
    /// The learner and the inference server (with `--server-elsewhere`: the learner only).
    LearnerHost,
    /// An inference server without the learner.
    ServerHost,
    /// Actors only.
    ActorHost,
}

/// Which way a service goes through this bridge.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Way {
    /// Not carried.
    Off,
    /// Local subscriber -> Zenoh.
    Export,
    /// Zenoh -> local publisher.
    Import,
}

/// This host's side of the chunk service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChunkSide {
    /// Not carried.
    Off,
    /// The inference server runs here: answer remote requests as a chunk client of it.
    Answer,
    /// Actors run here without a server: be their chunk server, ask over Zenoh.
    Ask,
}

/// A weights channel and which way it goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WeightsWay {
    pub channel: &'static str,
    pub way: Way,
}

/// Everything one bridge carries.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Plan {
    pub transitions: Way,
    pub acks: Way,
    pub weights: Vec<WeightsWay>,
    pub chunk: ChunkSide,
    /// True on the learner's host (exports non-actor control messages, imports actors').
    pub upstream: bool,
}

impl Plan {
    /// The plan for `role`.
    pub fn new(role: HostRole, server_elsewhere: bool) -> Self {
        let (learner, server, actors) = match role {
            HostRole::LearnerHost => (true, !server_elsewhere, false),
            HostRole::ServerHost => (false, true, false),
            HostRole::ActorHost => (false, false, true),
        };
        let way = |produced_here: bool, consumed_here: bool| match (produced_here, consumed_here) {
            (true, _) => Way::Export,
            (false, true) => Way::Import,
            (false, false) => Way::Off,
        };
        Self {
            transitions: way(actors, learner),
            acks: way(learner, actors),
            weights: vec![
                WeightsWay {
                    channel: names::ACTOR_NETS,
                    way: way(learner, actors),
                },
                WeightsWay {
                    channel: names::BASE_POLICY,
                    // carried only when the server is on another host than the learner
                    way: if learner && server {
                        Way::Off
                    } else {
                        way(learner, server)
                    },
                },
            ],
            chunk: if server {
                ChunkSide::Answer
            } else if actors {
                ChunkSide::Ask
            } else {
                ChunkSide::Off
            },
            upstream: learner,
        }
    }

    /// Whether a control message from `sender_role` seen on this host goes out.
    pub fn exports_control(&self, sender_role: Role) -> bool {
        (sender_role == Role::Actor) != self.upstream && sender_role != Role::Bridge
    }

    /// Whether a control message from `sender_role` that came over Zenoh is republished here.
    pub fn imports_control(&self, sender_role: Role) -> bool {
        (sender_role == Role::Actor) == self.upstream
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_service_goes_one_way_and_control_never_loops() {
        let learner = Plan::new(HostRole::LearnerHost, false);
        let actors = Plan::new(HostRole::ActorHost, false);
        assert_eq!(
            (learner.transitions, actors.transitions),
            (Way::Import, Way::Export)
        );
        assert_eq!((learner.acks, actors.acks), (Way::Export, Way::Import));
        assert_eq!(learner.weights[0].way, Way::Export);
        assert_eq!(actors.weights[0].way, Way::Import);
        assert_eq!(
            (learner.weights[1].way, actors.weights[1].way),
            (Way::Off, Way::Off)
        );
        assert_eq!(
            (learner.chunk, actors.chunk),
            (ChunkSide::Answer, ChunkSide::Ask)
        );
        let split = Plan::new(HostRole::LearnerHost, true);
        let server = Plan::new(HostRole::ServerHost, false);
        assert_eq!(
            (split.weights[1].way, server.weights[1].way),
            (Way::Export, Way::Import)
        );
        assert_eq!(
            (split.chunk, server.chunk),
            (ChunkSide::Off, ChunkSide::Answer)
        );
        // what one side imports (and so republishes locally) the same side never exports
        for p in [&learner, &actors, &server] {
            for role in [
                Role::Actor,
                Role::Learner,
                Role::Tool,
                Role::InferenceServer,
            ] {
                assert!(
                    !(p.imports_control(role) && p.exports_control(role)),
                    "{p:?} {role:?}"
                );
            }
        }
        assert!(learner.exports_control(Role::Tool) && actors.imports_control(Role::Tool));
        assert!(actors.exports_control(Role::Actor) && learner.imports_control(Role::Actor));
    }
}
