//! A process killed with SIGKILL leaves stale resources; the restarted process opens the same
//! services and everything is cleaned up.

mod common;

use std::time::Duration;

use rtexpo_ipc::{ChunkReply, ChunkRequest, Ipc, SenderId, leftover_resources, names};

fn open_everything(ipc: &Ipc) -> impl Sized {
    let mut w = ipc.weights_publisher(names::BASE_POLICY, 1 << 20).unwrap();
    w.publish(1, 1, &vec![3u8; 1 << 20]).unwrap();
    let server = ipc.chunk_server(None).unwrap();
    let records = ipc.record_publisher(names::TRANSITIONS).unwrap();
    let control = ipc.control_subscriber().unwrap();
    let wsub = ipc.weights_subscriber(names::ACTOR_NETS).unwrap();
    (w, server, records, control, wsub)
}

#[test]
fn sigkilled_process_is_cleaned_up_and_services_reopen() {
    if let Some((role, prefix, ns)) = common::child_role() {
        assert_eq!(role, "victim");
        let ipc = Ipc::new(&ns, Some(&prefix))
            .unwrap()
            .with_sender(SenderId::learner());
        let _ports = open_everything(&ipc);
        let client = ipc.chunk_client().unwrap();
        println!("READY");
        std::thread::sleep(Duration::from_secs(60));
        drop(client);
        return;
    }

    let prefix = common::prefix("crash");
    let ns = "crash";
    let mut child = common::spawn_child(
        "sigkilled_process_is_cleaned_up_and_services_reopen",
        "victim",
        &prefix,
        ns,
    );
    child.wait_for_line("READY");
    child.child.kill().unwrap(); // SIGKILL
    child.child.wait().unwrap();
    let stale = leftover_resources(&prefix);
    println!("{} stale resources after SIGKILL", stale.len());
    assert!(
        !stale.is_empty(),
        "expected stale files of the killed process"
    );
    {
        // the restarted process: node creation cleans the dead node, open_or_create works
        let ipc = Ipc::new(ns, Some(&prefix))
            .unwrap()
            .with_sender(SenderId::learner());
        let after_restart = leftover_resources(&prefix);
        println!(
            "{} resources right after the new node was created",
            after_restart.len()
        );
        assert!(
            after_restart.len() < 10,
            "node creation did not remove the dead node's resources: {after_restart:#?}"
        );
        let _ports = open_everything(&ipc);
        let mut server = ipc.chunk_server(None).unwrap();
        let mut client = ipc.chunk_client().unwrap();
        let seq = client
            .request(&ChunkRequest {
                obs: &[1.0; 3],
                prefix: &[],
                d: 0,
                n: 1,
                horizon: 2,
                action_dim: 1,
                policy_version: 0,
                obs_stamp_ns: 0,
                slack_us: 0,
                noise: None,
            })
            .unwrap();
        let mut batch = Vec::new();
        let t0 = std::time::Instant::now();
        while batch.is_empty() {
            assert!(t0.elapsed() < Duration::from_secs(5), "no request arrived");
            for_each_server(&mut server, &mut batch);
        }
        for req in batch {
            server
                .respond(
                    req,
                    &ChunkReply {
                        chunks: &[1.0, 2.0],
                        noise: &[0.0, 0.0],
                        policy_version: 2,
                        infer_ms: 0.0,
                        batch_size: 1,
                    },
                )
                .unwrap();
        }
        let resp = client.wait(Duration::from_secs(5)).unwrap().unwrap();
        assert_eq!(resp.seq(), seq);
        assert_eq!(resp.chunks(), [1.0, 2.0]);
        // node creation already removed the dead node
        assert_eq!(ipc.cleanup_dead_nodes(), (0, 0));
    }
    common::assert_clean(&prefix);
}

/// Both servers (the one in `open_everything` and this one) may get the request; drain this
/// one only — iceoryx2 delivers a request to every connected server.
fn for_each_server(
    server: &mut rtexpo_ipc::ChunkServer,
    batch: &mut Vec<rtexpo_ipc::IncomingChunkRequest>,
) {
    server.wait(Duration::from_millis(100)).unwrap();
    server.drain(8, batch).unwrap();
}
