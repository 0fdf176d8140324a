//! The intake thread stores and acknowledges transitions while the learner's main thread is
//! busy (an update call): an actor publishing three stream buffers' worth meanwhile gets every
//! one acknowledged, nothing is overwritten in the stream, and the main thread then takes them
//! all, in order. Real iceoryx2 services in a domain of the test's own.

use std::time::{Duration, Instant};

use rtexpo_ipc::{ControlCommand, Limits, SenderId, names};
use rtexpo_learner::intake::{Intake, IntakeSetup};
use rtexpo_learner::ledger::{Admit, Ledger};
use rtexpo_learner::replay_log::ReplayLog;
use rtexpo_process::IpcArgs;
use rtexpo_rollout::{AgentDims, ChunkTransition, TransitionWire};

fn transition(dims: &AgentDims, episode: u64, i: usize) -> ChunkTransition {
    let (a, c) = (dims.action_dim, dims.exec_horizon);
    ChunkTransition {
        policy_obs: vec![i as f32; dims.policy_obs_dim],
        prefix: vec![0.5; dims.delay * a],
        critic_obs: vec![1.0; dims.critic_obs_dim],
        action: vec![0.1; c * a],
        base_action: vec![0.2; c * a],
        reward: i as f32,
        next_critic_obs: vec![2.0; dims.critic_obs_dim],
        next_policy_obs: vec![3.0; dims.policy_obs_dim],
        next_prefix: vec![0.4; dims.delay * a],
        latent: vec![],
        terminated: false,
        truncated: false,
        success: false,
        episode,
        actor: 0,
        incarnation: 0,
        policy_version: 1,
        critic_only: false,
    }
}

#[test]
fn transitions_are_stored_and_acknowledged_while_the_main_thread_is_busy() {
    let prefix = format!("rtxl{}_intake_", std::process::id());
    let ipc_args = IpcArgs {
        namespace: "intake".into(),
        ipc_domain: prefix.clone(),
        max_actors: 5,
    };
    let dims = AgentDims {
        critic_obs_dim: 3,
        policy_obs_dim: 2,
        action_dim: 2,
        horizon: 4,
        exec_horizon: 2,
        delay: 1,
    };
    let dir = std::env::temp_dir().join(format!("rtexpo-intake-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let log_path = dir.join("replay.log");
    let n = 3 * Limits::default().record_buffer;
    {
        let wire = TransitionWire::new(&dims);
        let mut intake = Intake::spawn(IntakeSetup {
            ipc: ipc_args.clone(),
            wire: wire.clone(),
            ledger: Ledger::default(),
            log: Some(ReplayLog::create(&log_path, "intake test").unwrap()),
            incarnation: 7,
        })
        .unwrap();

        // The actor: publishes in bursts, listens for acknowledgements.
        let actor = ipc_args.ipc(SenderId::actor(0)).unwrap();
        let mut publisher = actor.record_publisher(names::TRANSITIONS).unwrap();
        let mut acks = actor.control_subscriber_on(names::ACKS).unwrap();
        let mut last_seq = 0;
        for i in 0..n {
            last_seq = wire
                .publish(
                    &mut publisher,
                    &transition(&dims, (i / 10) as u64, i),
                    i as u64,
                )
                .unwrap();
            if i % 64 == 63 {
                std::thread::sleep(Duration::from_millis(20));
            }
        }
        assert_eq!(last_seq, n as u64);
        // Meanwhile the main thread took nothing: every acknowledgement came from the intake.
        let start = Instant::now();
        let mut acked = 0;
        while acked < n as u64 && start.elapsed() < Duration::from_secs(10) {
            while let Some(m) = acks.try_recv().unwrap() {
                if m.command() == Some(ControlCommand::Ack) {
                    assert_eq!(m.value, 7.0, "the learner's incarnation");
                    assert_eq!(m.arg, publisher.incarnation() as u64);
                    acked = acked.max(m.count);
                }
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        assert_eq!(acked, n as u64, "every transition acknowledged");

        let arrivals = intake.arrivals(Duration::from_secs(1)).unwrap();
        assert_eq!(
            arrivals.len(),
            n,
            "every transition reaches the main thread"
        );
        for (i, a) in arrivals.iter().enumerate() {
            assert_eq!(a.seq, i as u64 + 1, "in order");
            assert_eq!(a.t.reward, i as f32);
            let first = if i == 0 {
                Admit::NewIncarnation
            } else {
                Admit::New
            };
            assert_eq!(a.admitted, first);
        }
        // A resend of one held already is dropped by the intake, not passed on.
        wire.republish(&mut publisher, &transition(&dims, 0, 0), 0, 1)
            .unwrap();
        std::thread::sleep(Duration::from_millis(300));
        let (report, rest) = intake.finish().unwrap();
        assert!(rest.is_empty(), "the resend is not a new arrival");
        assert_eq!(report.ledger.stored(), n as u64);
        assert_eq!(report.ledger.duplicates(), 1);
        assert_eq!(report.overwritten, 0, "nothing overwritten in the stream");
        assert_eq!(report.malformed, 0);
        let (_, entries) = ReplayLog::read(&log_path).unwrap();
        assert_eq!(entries.len(), n, "every stored transition is in the log");
    }
    std::fs::remove_dir_all(&dir).unwrap();
    rtexpo_ipc::remove_domain(&prefix).unwrap();
    assert!(rtexpo_ipc::leftover_resources(&prefix).is_empty());
}
