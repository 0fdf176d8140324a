//! Chunk request/response: threads, processes, concurrent requesters, routing, rejection.

mod common;

use std::sync::mpsc;
use std::thread;
use std::time::Duration;

use rtexpo_ipc::{
    ChunkRequest, ChunkRequestHeader, ChunkServer, ChunkShape, ChunkStatus, ControlCommand, Ipc,
    IpcError, MsgHeader, MsgKind, SenderId, wait_any,
};

const OBS: usize = 5;
const H: usize = 8;
const A: usize = 3;

/// A request for `n` candidates of `obs`: no prefix, no noise, no slack, version 0.
fn request(obs: &[f32], n: u32) -> ChunkRequest<'_> {
    ChunkRequest {
        obs,
        prefix: &[],
        d: 0,
        n,
        horizon: H as u32,
        action_dim: A as u32,
        policy_version: 0,
        obs_stamp_ns: 0,
        slack_us: 0,
        noise: None,
    }
}

/// The fake policy: candidate i, step t, action a of the chunk for `obs` is
/// `obs[0] * 1000 + i * 100 + t * 10 + a`; the noise is its negative.
fn fake_policy(obs: &[f32], n: usize) -> (Vec<f32>, Vec<f32>) {
    let mut chunks = Vec::with_capacity(n * H * A);
    for i in 0..n {
        for t in 0..H {
            for a in 0..A {
                chunks.push(obs[0] * 1000.0 + (i * 100 + t * 10 + a) as f32);
            }
        }
    }
    let noise = chunks.iter().map(|x| -x).collect();
    (chunks, noise)
}

/// Serves until `stop` returns true; returns (requests served, largest batch).
fn serve(srv: &mut ChunkServer, mut stop: impl FnMut(usize) -> bool) -> (usize, usize) {
    let mut batch = Vec::new();
    let (mut served, mut largest) = (0, 0);
    while !stop(served) {
        srv.wait(Duration::from_millis(100)).unwrap();
        batch.clear();
        srv.drain(64, &mut batch).unwrap();
        largest = largest.max(batch.len());
        let b = batch.len() as u32;
        for req in batch.drain(..) {
            let (chunks, noise) = fake_policy(req.obs(), req.header().n as usize);
            assert_eq!(req.prefix().len(), req.header().d as usize * A);
            let reply = rtexpo_ipc::ChunkReply {
                chunks: &chunks,
                noise: &noise,
                policy_version: 7,
                infer_ms: 0.5,
                batch_size: b,
            };
            if srv.respond(req, &reply).unwrap() {
                served += 1;
            }
        }
    }
    (served, largest)
}

fn run_client(ns: &str, prefix: &str, actor: u32, rounds: usize) {
    let ipc = Ipc::new(ns, Some(prefix))
        .unwrap()
        .with_sender(SenderId::actor(actor));
    let mut client = ipc.chunk_client().unwrap();
    for j in 0..rounds {
        // two requests in flight at once, different observations
        let mut expect = Vec::new();
        for k in 0..2 {
            let key = (actor * 100 + (2 * j + k) as u32) as f32;
            let obs = [key, 1.0, 2.0, 3.0, 4.0];
            let d = (j % 3) as u32;
            let prefix_vals = vec![0.25f32; d as usize * A];
            let n = 2 + (j % 4) as u32;
            let seq = client
                .request(&ChunkRequest {
                    obs: &obs,
                    prefix: &prefix_vals,
                    d,
                    n,
                    horizon: H as u32,
                    action_dim: A as u32,
                    policy_version: j as u64,
                    obs_stamp_ns: 0,
                    slack_us: 0,
                    noise: None,
                })
                .unwrap();
            expect.push((seq, key, n));
        }
        for _ in 0..2 {
            let resp = client
                .wait(Duration::from_secs(10))
                .unwrap()
                .expect("response within 10 s");
            let &(_, key, n) = expect
                .iter()
                .find(|e| e.0 == resp.seq())
                .expect("response answers one of our requests");
            let (chunks, noise) = fake_policy(&[key], n as usize);
            assert_eq!(
                resp.chunks(),
                chunks,
                "actor {actor} got someone else's chunks"
            );
            assert_eq!(resp.noise(), noise);
            assert_eq!(resp.header.n, n);
            assert_eq!(resp.policy_version(), 7);
            assert_eq!(resp.header.msg.sender_id(), SenderId::server(0));
            assert!(resp.header.infer_ms == 0.5 && resp.header.queue_ms >= 0.0);
            assert!(resp.rtt_ms >= 0.0 && resp.rtt_ms < 10_000.0);
            assert_eq!(resp.chunk(n as usize - 1).len(), H * A);
        }
        assert_eq!(client.in_flight(), 0);
    }
    // the blocking convenience path
    let obs = [(actor * 100 + 99) as f32, 0.0, 0.0, 0.0, 0.0];
    let resp = client
        .call(&request(&obs, 1), Duration::from_secs(10))
        .unwrap();
    assert_eq!(resp.chunks(), fake_policy(&obs, 1).0);
}

#[test]
fn chunk_round_trip_concurrent_threads() {
    let prefix = common::prefix("chunkthr");
    let ns = "chunk_threads";
    const CLIENTS: u32 = 4;
    const ROUNDS: usize = 25;
    let (tx, rx) = mpsc::channel();
    let p = prefix.clone();
    let server = thread::spawn(move || {
        let ipc = Ipc::new(ns, Some(&p))
            .unwrap()
            .with_sender(SenderId::server(0));
        let mut srv = ipc
            .chunk_server(Some(ChunkShape {
                obs_dim: OBS,
                horizon: H,
                action_dim: A,
            }))
            .unwrap();
        tx.send(()).unwrap();
        serve(&mut srv, |s| s >= CLIENTS as usize * (ROUNDS * 2 + 1))
    });
    rx.recv().unwrap();
    let clients: Vec<_> = (0..CLIENTS)
        .map(|a| {
            let p = prefix.clone();
            thread::spawn(move || run_client(ns, &p, a, ROUNDS))
        })
        .collect();
    for c in clients {
        c.join().unwrap();
    }
    let (served, largest) = server.join().unwrap();
    assert_eq!(served, CLIENTS as usize * (ROUNDS * 2 + 1));
    println!("served {served} requests, largest batch {largest}");
    common::assert_clean(&prefix);
}

/// Two processes: the child is the inference server, the parent runs three actor threads.
#[test]
fn chunk_round_trip_two_processes() {
    if let Some((role, prefix, ns)) = common::child_role() {
        assert_eq!(role, "server");
        let ipc = Ipc::new(&ns, Some(&prefix))
            .unwrap()
            .with_sender(SenderId::server(0));
        let mut srv = ipc.chunk_server(None).unwrap();
        let mut control = ipc.control_subscriber().unwrap();
        println!("READY");
        let mut shutdown = false;
        let mut batch = Vec::new();
        while !shutdown {
            let ready = wait_any(&[&srv, &control], Duration::from_secs(30)).unwrap();
            assert!(ready.iter().any(|&r| r), "child server idle for 30 s");
            while let Some(m) = control.try_recv().unwrap() {
                shutdown |= m.command() == Some(ControlCommand::Shutdown);
            }
            batch.clear();
            srv.drain(64, &mut batch).unwrap();
            let b = batch.len() as u32;
            for req in batch.drain(..) {
                let (chunks, noise) = fake_policy(req.obs(), req.header().n as usize);
                let reply = rtexpo_ipc::ChunkReply {
                    chunks: &chunks,
                    noise: &noise,
                    policy_version: 7,
                    infer_ms: 0.5,
                    batch_size: b,
                };
                srv.respond(req, &reply).unwrap();
            }
        }
        return;
    }

    let prefix = common::prefix("chunkproc");
    let ns = "chunk_procs";
    let mut child = common::spawn_child("chunk_round_trip_two_processes", "server", &prefix, ns);
    child.wait_for_line("READY");
    let clients: Vec<_> = (0..3)
        .map(|a| {
            let p = prefix.clone();
            thread::spawn(move || run_client(ns, &p, a, 20))
        })
        .collect();
    for c in clients {
        c.join().unwrap();
    }
    {
        let ipc = Ipc::new(ns, Some(&prefix)).unwrap();
        let mut control = ipc.control_publisher().unwrap();
        control.shutdown().unwrap();
        // the publisher must outlive the delivery: dropping it before the child connected to
        // it would lose the message (see the crate docs)
        assert!(
            child.wait_exit(Duration::from_secs(20)),
            "child server failed"
        );
    }
    common::assert_clean(&prefix);
}

#[test]
fn chunk_malformed_and_mismatched_requests_are_rejected() {
    let prefix = common::prefix("chunkbad");
    let ns = "chunk_bad";
    {
        let ipc = Ipc::new(ns, Some(&prefix))
            .unwrap()
            .with_sender(SenderId::actor(1));
        let mut srv = ipc
            .chunk_server(Some(ChunkShape {
                obs_dim: OBS,
                horizon: H,
                action_dim: A,
            }))
            .unwrap();
        let mut client = ipc.chunk_client().unwrap();

        // header says obs_dim 5 + d 2 * A 3 = 11 floats, payload carries 5
        let mut h = ChunkRequestHeader {
            msg: MsgHeader::new(MsgKind::ChunkRequest, SenderId::actor(1), 1, 0),
            obs_stamp_ns: 0,
            slack_us: 0,
            obs_dim: OBS as u32,
            d: 2,
            n: 4,
            horizon: H as u32,
            action_dim: A as u32,
            flags: 0,
            reserved: 0,
        };
        let obs = [1.0f32; OBS];
        let seq = client.send_raw(h, &[&obs]).unwrap();
        assert!(srv.wait(Duration::from_secs(5)).unwrap());
        let err = srv.try_recv().err().expect("server rejects the request");
        let msg = err.to_string();
        assert!(err.is_invalid_message(), "{msg}");
        assert!(
            msg.contains("payload has 5 floats") && msg.contains("11"),
            "unclear error: {msg}"
        );
        match client.wait(Duration::from_secs(5)) {
            Err(IpcError::Rejected { seq: s, status }) => {
                assert_eq!(s, seq);
                assert_eq!(status, ChunkStatus::BadRequest);
            }
            other => panic!("expected a BadRequest rejection, got {other:?}"),
        }

        // non-finite observation sent raw
        h.msg.seq = 2;
        h.d = 0;
        let bad_obs = [1.0, f32::NAN, 0.0, 0.0, 0.0];
        client.send_raw(h, &[&bad_obs]).unwrap();
        assert!(srv.wait(Duration::from_secs(5)).unwrap());
        let err = srv.try_recv().err().expect("non-finite rejected");
        assert!(err.to_string().contains("not finite"), "{err}");
        assert!(matches!(
            client.wait(Duration::from_secs(5)),
            Err(IpcError::Rejected {
                status: ChunkStatus::BadRequest,
                ..
            })
        ));

        // wrong schema version
        h.msg.seq = 3;
        h.msg.schema = 999;
        client.send_raw(h, &[&obs]).unwrap();
        assert!(srv.wait(Duration::from_secs(5)).unwrap());
        let err = srv.try_recv().err().expect("schema rejected");
        assert!(err.to_string().contains("schema version 999"), "{err}");
        assert!(client.wait(Duration::from_secs(5)).is_err());

        // a well-formed request of the wrong shape
        let obs7 = [0.0f32; 7];
        client.request(&request(&obs7, 2)).unwrap();
        assert!(srv.wait(Duration::from_secs(5)).unwrap());
        let err = srv.try_recv().err().expect("shape mismatch");
        assert!(err.to_string().contains("model has (5, 8, 3)"), "{err}");
        assert!(matches!(
            client.wait(Duration::from_secs(5)),
            Err(IpcError::Rejected {
                status: ChunkStatus::ShapeMismatch,
                ..
            })
        ));
        assert_eq!(srv.rejected(), 4);

        // the client checks before sending
        let err = client
            .request(&ChunkRequest {
                prefix: &[0.0; 2],
                d: 1,
                ..request(&obs, 2)
            })
            .unwrap_err();
        assert!(matches!(err, IpcError::Limit(_)), "{err}");
        let err = client.request(&request(&obs, 1000)).unwrap_err();
        assert!(err.to_string().contains("n 1000"), "{err}");

        // after all that, a good request still works
        let resp_seq = client.request(&request(&obs, 3)).unwrap();
        let (served, _) = serve(&mut srv, |s| s >= 1);
        assert_eq!(served, 1);
        let resp = client.wait(Duration::from_secs(5)).unwrap().unwrap();
        assert_eq!(resp.seq(), resp_seq);
        assert_eq!(resp.chunks(), fake_policy(&obs, 3).0);

        // a reply with NaN is not sent; the client learns of a server error
        client.request(&request(&obs, 1)).unwrap();
        assert!(srv.wait(Duration::from_secs(5)).unwrap());
        let req = srv.try_recv().unwrap().unwrap();
        let nan = vec![f32::NAN; H * A];
        let err = srv
            .respond(
                req,
                &rtexpo_ipc::ChunkReply {
                    chunks: &nan,
                    noise: &nan,
                    policy_version: 1,
                    infer_ms: 0.0,
                    batch_size: 1,
                },
            )
            .unwrap_err();
        assert!(err.to_string().contains("not finite"), "{err}");
        assert!(matches!(
            client.wait(Duration::from_secs(5)),
            Err(IpcError::Rejected {
                status: ChunkStatus::ServerError,
                ..
            })
        ));
    }
    common::assert_clean(&prefix);
}

#[test]
fn chunk_without_server_fails_fast_and_cancel_skips_work() {
    let prefix = common::prefix("chunknosrv");
    let ns = "chunk_nosrv";
    {
        let ipc = Ipc::new(ns, Some(&prefix)).unwrap();
        let mut client = ipc.chunk_client().unwrap();
        let obs = [0.5f32; OBS];
        let req = request(&obs, 2);
        assert!(matches!(client.request(&req), Err(IpcError::NoServer(_))));
        assert_eq!(client.in_flight(), 0);

        let mut srv = ipc.chunk_server(None).unwrap();
        let seq = client.request(&req).unwrap();
        let _second = client.request(&req).unwrap();
        assert!(matches!(
            client.request(&req),
            Err(IpcError::TooManyInFlight(2))
        ));
        assert!(client.cancel(seq));
        assert!(srv.wait(Duration::from_secs(5)).unwrap());
        let mut got = Vec::new();
        srv.drain(8, &mut got).unwrap();
        // the cancelled request is either not delivered or marked cancelled
        let live: Vec<_> = got.into_iter().filter(|r| !r.is_cancelled()).collect();
        assert_eq!(live.len(), 1);
        assert_ne!(live[0].header().msg.seq, seq);
        let (chunks, noise) = fake_policy(&obs, 2);
        for r in live {
            srv.respond(
                r,
                &rtexpo_ipc::ChunkReply {
                    chunks: &chunks,
                    noise: &noise,
                    policy_version: 3,
                    infer_ms: 0.1,
                    batch_size: 1,
                },
            )
            .unwrap();
        }
        let resp = client.wait(Duration::from_secs(5)).unwrap().unwrap();
        assert_eq!(resp.policy_version(), 3);
        assert_eq!(client.in_flight(), 0);
        // a request after a cancellation is routed normally
        let seq = client.request(&req).unwrap();
        assert!(srv.wait(Duration::from_secs(5)).unwrap());
        let r = srv.try_recv().unwrap().unwrap();
        assert_eq!(r.header().msg.seq, seq);
        srv.respond(
            r,
            &rtexpo_ipc::ChunkReply {
                chunks: &chunks,
                noise: &noise,
                policy_version: 4,
                infer_ms: 0.1,
                batch_size: 1,
            },
        )
        .unwrap();
        assert_eq!(
            client.wait(Duration::from_secs(5)).unwrap().unwrap().seq(),
            seq
        );
    }
    common::assert_clean(&prefix);
}

#[test]
fn chunk_requests_carry_the_clients_noise() {
    let prefix = common::prefix("chunknoise");
    let ns = "chunk_noise";
    {
        let ipc = Ipc::new(ns, Some(&prefix))
            .unwrap()
            .with_sender(SenderId::actor(2));
        let mut srv = ipc.chunk_server(None).unwrap();
        let mut client = ipc.chunk_client().unwrap();
        let obs = [0.5f32; OBS];
        let pre = [0.25f32; A];
        let noise: Vec<f32> = (0..2 * H * A).map(|i| i as f32 * 0.01).collect();
        let mut req = ChunkRequest {
            prefix: &pre,
            d: 1,
            noise: Some(&noise),
            ..request(&obs, 2)
        };
        client.request(&req).unwrap();
        assert!(srv.wait(Duration::from_secs(5)).unwrap());
        let got = srv.try_recv().unwrap().expect("a request");
        assert_eq!((got.obs(), got.prefix()), (&obs[..], &pre[..]));
        assert_eq!(got.noise(), Some(&noise[..]));
        // Noise of the wrong size is refused before sending.
        req.noise = Some(&noise[1..]);
        let err = client.request(&req).unwrap_err().to_string();
        assert!(
            err.contains("noise has") && err.contains("N * H * A"),
            "{err}"
        );
        drop(got);
    }
    common::assert_clean(&prefix);
}

#[test]
fn requests_move_to_another_server_while_the_home_one_is_gone_and_come_back() {
    let prefix = common::prefix("chunkfail");
    let ns = "chunk_failover";
    {
        let ipc = Ipc::new(ns, Some(&prefix))
            .unwrap()
            .with_sender(SenderId::actor(3));
        let mut client = ipc.chunk_client_of(2, 1).unwrap();
        let obs = [0.5f32; OBS];
        let req = ChunkRequest {
            slack_us: 5000,
            ..request(&obs, 2)
        };
        // one round trip; returns the server that answered
        let ask = |client: &mut rtexpo_ipc::ChunkClient, servers: &mut [Option<ChunkServer>]| {
            client.request(&req).unwrap();
            for (k, srv) in servers.iter_mut().enumerate() {
                let Some(srv) = srv else { continue };
                if srv.wait(Duration::from_millis(200)).unwrap() {
                    let r = srv.try_recv().unwrap().unwrap();
                    assert_eq!(r.header().slack_us, 5000);
                    let (chunks, noise) = fake_policy(r.obs(), 2);
                    let reply = rtexpo_ipc::ChunkReply {
                        chunks: &chunks,
                        noise: &noise,
                        policy_version: k as u64,
                        infer_ms: 0.1,
                        batch_size: 1,
                    };
                    srv.respond(r, &reply).unwrap();
                    let resp = client.wait(Duration::from_secs(5)).unwrap().unwrap();
                    return resp.policy_version() as usize;
                }
            }
            panic!("no server got the request");
        };
        let mut servers = [
            Some(ipc.chunk_server_on(0, None).unwrap()),
            Some(ipc.chunk_server_on(1, None).unwrap()),
        ];
        assert_eq!(ask(&mut client, &mut servers), 1, "home server first");
        servers[1] = None;
        assert_eq!(
            ask(&mut client, &mut servers),
            0,
            "the other while home is gone"
        );
        assert_eq!((client.server(), client.failovers()), (0, 1));
        servers[1] = Some(ipc.chunk_server_on(1, None).unwrap());
        assert_eq!(
            ask(&mut client, &mut servers),
            1,
            "home again once it is back"
        );
        assert_eq!(client.failovers(), 2);
        servers = [None, None];
        assert!(matches!(client.request(&req), Err(IpcError::NoServer(_))));
        drop(servers);
    }
    common::assert_clean(&prefix);
}
