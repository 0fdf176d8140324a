//! Shared-memory footprint of the full topology: 1 inference server, 4 actors, 1 learner with
//! two 10 MiB weights channels. Prints a table; the reservation (worst case) must stay under
//! 300 MiB. iceoryx2 does not zero its data segments, so only touched pages are resident.

mod common;

use std::time::Duration;

use rtexpo_ipc::{Ipc, SenderId, names, shm_usage};

const WEIGHTS_BYTES: usize = 10 << 20;

#[test]
fn full_topology_shm_footprint() {
    let prefix = common::prefix("foot");
    let ns = "footprint";
    let mib = |b: u64| b as f64 / (1 << 20) as f64;
    let mut rows: Vec<(String, f64)> = Vec::new();
    let mut last = 0u64;
    let mut step = |what: &str, rows: &mut Vec<(String, f64)>| {
        let now = shm_usage(&prefix).allocated_bytes;
        rows.push((what.to_string(), mib(now - last)));
        last = now;
    };
    {
        let server = Ipc::new(ns, Some(&prefix))
            .unwrap()
            .with_sender(SenderId::server(0));
        let learner = Ipc::new(ns, Some(&prefix))
            .unwrap()
            .with_sender(SenderId::learner());
        step("two nodes", &mut rows);

        let chunk_server = server.chunk_server(None).unwrap();
        let server_weights = server.weights_subscriber(names::BASE_POLICY).unwrap();
        let server_ctl = (
            server.control_publisher().unwrap(),
            server.control_subscriber().unwrap(),
        );
        step("inference server ports", &mut rows);

        let transitions = learner.record_subscriber(names::TRANSITIONS).unwrap();
        let mut base = learner
            .weights_publisher(names::BASE_POLICY, WEIGHTS_BYTES)
            .unwrap();
        step("learner: base weights publisher", &mut rows);
        let mut actor_nets = learner
            .weights_publisher(names::ACTOR_NETS, WEIGHTS_BYTES)
            .unwrap();
        step("learner: actor weights publisher", &mut rows);
        let learner_ctl = (
            learner.control_publisher().unwrap(),
            learner.control_subscriber().unwrap(),
        );
        step("learner: other ports", &mut rows);

        let mut actors = Vec::new();
        for a in 0..4 {
            let ipc = Ipc::new(ns, Some(&prefix))
                .unwrap()
                .with_sender(SenderId::actor(a));
            let ports = (
                ipc.chunk_client().unwrap(),
                ipc.record_publisher(names::TRANSITIONS).unwrap(),
                ipc.weights_subscriber(names::ACTOR_NETS).unwrap(),
                ipc.control_publisher().unwrap(),
                ipc.control_subscriber().unwrap(),
            );
            actors.push((ipc, ports));
            step(&format!("actor {a}"), &mut rows);
        }
        let blob = vec![1u8; WEIGHTS_BYTES];
        base.publish(1, 1, &blob).unwrap();
        actor_nets.publish(1, 1, &blob).unwrap();
        base.serve().unwrap();
        actor_nets.serve().unwrap();
        for (_, ports) in actors.iter_mut() {
            assert!(ports.2.wait(Duration::from_secs(5)).unwrap());
            assert_eq!(
                ports.2.try_recv().unwrap().unwrap().bytes.len(),
                WEIGHTS_BYTES
            );
        }
        step("after publishing both weights", &mut rows);

        // steady state: many versions, full-size records and chunk round trips, so the pool
        // allocators have cycled through their samples
        let mut transitions = transitions;
        let mut chunk_server = chunk_server;
        let mut server_weights = server_weights;
        for v in 2..=12u64 {
            base.publish(v, 1, &blob).unwrap();
            actor_nets.publish(v, 1, &blob).unwrap();
            assert_eq!(server_weights.try_recv().unwrap().unwrap().version(), v);
            for (_, ports) in actors.iter_mut() {
                assert_eq!(ports.2.try_recv().unwrap().unwrap().version(), v);
            }
        }
        let layout = rtexpo_ipc::RecordLayout::new(1, "t").exact("x", 8000);
        let record = vec![0.5f32; 8000];
        for _round in 0..3 {
            for (_, ports) in actors.iter_mut() {
                for _ in 0..100 {
                    ports
                        .1
                        .publish(&layout, &rtexpo_ipc::RecordMeta::default(), &[&record])
                        .unwrap();
                }
            }
            while transitions.try_recv().unwrap().is_some() {}
        }
        let obs = vec![0.1f32; 679];
        let (n, h, a) = (64u32, 16u32, 8u32);
        let out = vec![0.0f32; (n * h * a) as usize];
        for _ in 0..20 {
            for (_, ports) in actors.iter_mut() {
                ports
                    .0
                    .request(&rtexpo_ipc::ChunkRequest {
                        obs: &obs,
                        prefix: &[],
                        d: 0,
                        n,
                        horizon: h,
                        action_dim: a,
                        policy_version: 0,
                        obs_stamp_ns: 0,
                        slack_us: 0,
                        noise: None,
                    })
                    .unwrap();
            }
            let mut batch = Vec::new();
            while batch.len() < actors.len() {
                chunk_server.wait(Duration::from_secs(5)).unwrap();
                chunk_server.drain(64, &mut batch).unwrap();
            }
            for req in batch {
                chunk_server
                    .respond(
                        req,
                        &rtexpo_ipc::ChunkReply {
                            chunks: &out,
                            noise: &out,
                            policy_version: 1,
                            infer_ms: 0.0,
                            batch_size: 4,
                        },
                    )
                    .unwrap();
            }
            for (_, ports) in actors.iter_mut() {
                ports.0.wait(Duration::from_secs(5)).unwrap().unwrap();
            }
        }
        step(
            "steady state (12 versions, 1200 records, 80 chunks)",
            &mut rows,
        );

        let usage = shm_usage(&prefix);
        println!();
        println!("| component | /dev/shm MiB (allocated) |");
        println!("|---|---:|");
        for (what, m) in &rows {
            println!("| {what} | {m:.2} |");
        }
        println!(
            "| **total** ({} segments, apparent {:.1} MiB) | **{:.1}** |",
            usage.files,
            mib(usage.apparent_bytes),
            usage.allocated_mib()
        );
        println!();
        println!("largest segments:");
        for (name, bytes) in usage.segments.iter().take(8) {
            println!("  {:>8.2} MiB  {name}", mib(*bytes));
        }
        // apparent size = what iceoryx2 reserved = the worst case if every sample is touched
        assert!(
            mib(usage.apparent_bytes) < 300.0,
            "reserved {:.1} MiB exceeds 300 MiB",
            mib(usage.apparent_bytes)
        );
        assert!(usage.allocated_bytes <= usage.apparent_bytes);
        drop((
            chunk_server,
            server_weights,
            server_ctl,
            transitions,
            learner_ctl,
        ));
        drop((base, actor_nets, actors));
    }
    common::assert_clean(&prefix);
}

/// 64 actors (each: chunk client of two servers, transitions publisher, actor-weights
/// subscriber, control, acks and heartbeat ports), two inference servers and a learner open
/// every service under `Limits::for_actors(64)`, exchange one chunk each and a record each, and
/// report the shared memory per actor; a 65th is refused in one line.
#[test]
fn sixty_four_actors_fit_and_a_sixty_fifth_is_refused() {
    use rtexpo_ipc::Limits;
    const ACTORS: u32 = 64;
    const BLOB: usize = 1 << 20;
    let prefix = common::prefix("foot64");
    let ns = "footprint64";
    let limits = Limits::for_actors(ACTORS as usize);
    let err = limits.check_actors(ACTORS as usize + 1).unwrap_err();
    assert!(
        !err.contains('\n') && err.contains("at most 64 actors"),
        "{err}"
    );
    let node = |sender| {
        Ipc::with_limits(ns, Some(&prefix), limits.clone())
            .unwrap()
            .with_sender(sender)
    };
    {
        let learner = node(SenderId::learner());
        let mut actor_w = learner.weights_publisher(names::ACTOR_NETS, BLOB).unwrap();
        let mut transitions = learner.record_subscriber(names::TRANSITIONS).unwrap();
        let learner_ports = (
            learner.control_publisher().unwrap(),
            learner.control_subscriber().unwrap(),
            learner.control_publisher_on(names::ACKS).unwrap(),
        );
        let servers: Vec<_> = (0..2)
            .map(|k| {
                let ipc = node(SenderId::server(k));
                let srv = ipc.chunk_server_on(k as usize, None).unwrap();
                (ipc, srv)
            })
            .collect();
        let before = shm_usage(&prefix).allocated_bytes;
        let mut actors = Vec::new();
        for a in 0..ACTORS {
            let ipc = node(SenderId::actor(a));
            let ports = (
                ipc.chunk_client_of(2, a as usize % 2).unwrap(),
                ipc.record_publisher(names::TRANSITIONS).unwrap(),
                ipc.weights_subscriber(names::ACTOR_NETS).unwrap(),
                ipc.control_publisher().unwrap(),
                ipc.control_subscriber().unwrap(),
                ipc.control_subscriber_on(names::ACKS).unwrap(),
                ipc.control_publisher_on(names::HEARTBEAT).unwrap(),
            );
            actors.push((ipc, ports));
        }
        actor_w.publish(1, 1, &vec![1u8; BLOB]).unwrap();
        actor_w.serve().unwrap();
        let layout = rtexpo_ipc::RecordLayout::new(1, "t").exact("x", 100);
        let obs = [0.1f32; 18];
        for (_, p) in actors.iter_mut() {
            p.1.publish(&layout, &rtexpo_ipc::RecordMeta::default(), &[&[0.5; 100]])
                .unwrap();
            p.0.request(&rtexpo_ipc::ChunkRequest {
                obs: &obs,
                prefix: &[],
                d: 0,
                n: 32,
                horizon: 16,
                action_dim: 7,
                policy_version: 0,
                obs_stamp_ns: 0,
                slack_us: 0,
                noise: None,
            })
            .unwrap();
        }
        let out = vec![0.0f32; 32 * 16 * 7];
        let mut served = [0usize; 2];
        for (k, (_, srv)) in servers.into_iter().enumerate() {
            let mut srv = srv;
            let mut batch = Vec::new();
            while batch.len() < ACTORS as usize / 2 {
                srv.wait(Duration::from_secs(5)).unwrap();
                srv.drain(64, &mut batch).unwrap();
            }
            for req in batch {
                assert_eq!(req.sender().index() as usize % 2, k, "its home server");
                let reply = rtexpo_ipc::ChunkReply {
                    chunks: &out,
                    noise: &out,
                    policy_version: 1,
                    infer_ms: 0.0,
                    batch_size: 32,
                };
                srv.respond(req, &reply).unwrap();
                served[k] += 1;
            }
        }
        assert_eq!(served, [32, 32]);
        let mut records = 0;
        while transitions.try_recv().unwrap().is_some() {
            records += 1;
        }
        assert_eq!(records, ACTORS);
        for (_, p) in actors.iter_mut() {
            p.0.wait(Duration::from_secs(5)).unwrap().unwrap();
            assert!(p.2.wait(Duration::from_secs(5)).unwrap());
            assert_eq!(p.2.try_recv().unwrap().unwrap().bytes.len(), BLOB);
        }
        let usage = shm_usage(&prefix);
        let per_actor = (usage.allocated_bytes - before) as f64 / ACTORS as f64 / (1 << 20) as f64;
        println!(
            "64 actors, 2 servers, a learner: {:.1} MiB allocated ({:.2} MiB per actor incl. \
             its share of the 1 MiB weights samples), {:.0} MiB reserved, {} segments",
            usage.allocated_mib(),
            per_actor,
            usage.apparent_bytes as f64 / (1 << 20) as f64,
            usage.files
        );
        drop((actors, learner_ports, actor_w, transitions));
    }
    common::assert_clean(&prefix);
}
