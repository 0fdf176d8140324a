//! Weights: latest-value semantics, late joiners, malformed blobs.

mod common;

use std::sync::mpsc;
use std::thread;
use std::time::Duration;

use rtexpo_ipc::{Ipc, MsgHeader, MsgKind, SenderId, WeightsHeader, names};

fn blob(version: u64, len: usize) -> Vec<u8> {
    (0..len).map(|i| (i as u64 * 31 + version) as u8).collect()
}

#[test]
fn late_subscriber_gets_only_the_latest_weights() {
    let prefix = common::prefix("wlate");
    let ns = "weights_late";
    {
        let ipc = Ipc::new(ns, Some(&prefix))
            .unwrap()
            .with_sender(SenderId::learner());
        let mut publisher = ipc.weights_publisher(names::BASE_POLICY, 1 << 20).unwrap();
        for v in 1..=3 {
            publisher
                .publish(v, 1, &blob(v, 300_000 + v as usize))
                .unwrap();
        }
        // joins after three versions were published
        let sub_ipc = Ipc::new(ns, Some(&prefix))
            .unwrap()
            .with_sender(SenderId::server(0));
        let mut sub = sub_ipc.weights_subscriber(names::BASE_POLICY).unwrap();
        assert!(publisher.serve().unwrap(), "the join was not seen");
        assert!(sub.wait(Duration::from_secs(5)).unwrap());
        let w = sub.try_recv().unwrap().expect("history sample");
        assert_eq!(w.version(), 3);
        assert_eq!(w.bytes, blob(3, 300_003));
        assert_eq!(w.header.format, 1);
        assert_eq!(w.header.msg.sender_id(), SenderId::learner());
        assert!(
            sub.try_recv().unwrap().is_none(),
            "only the latest is delivered"
        );
        assert!(!publisher.serve().unwrap(), "nobody new joined");

        // several versions while the subscriber is busy: it sees the newest only
        for v in 4..=6 {
            publisher.publish(v, 1, &blob(v, 1000)).unwrap();
        }
        let w = sub.try_recv().unwrap().unwrap();
        assert_eq!(w.version(), 6);
        assert!(sub.try_recv().unwrap().is_none());

        // zero-copy access
        publisher.publish(7, 2, &blob(7, 64)).unwrap();
        let sum = sub
            .try_recv_with(|h, b| {
                (
                    h.msg.policy_version,
                    b.iter().map(|&x| x as u64).sum::<u64>(),
                )
            })
            .unwrap()
            .unwrap();
        assert_eq!(sum, (7, blob(7, 64).iter().map(|&x| x as u64).sum()));
        assert_eq!(sub.last_version(), Some(7));

        // too large for the publisher
        assert!(publisher.publish(8, 1, &vec![0; (1 << 20) + 1]).is_err());
    }
    common::assert_clean(&prefix);
}

/// The realistic path: learner thread publishes then keeps serving joins; subscribers in other
/// threads (other nodes) join late and get the current version without any new publish.
#[test]
fn late_subscribers_in_other_threads_are_served_by_the_publisher_loop() {
    let prefix = common::prefix("wthreads");
    let ns = "weights_threads";
    let (ready_tx, ready_rx) = mpsc::channel();
    let (stop_tx, stop_rx) = mpsc::channel::<()>();
    let p = prefix.clone();
    let learner = thread::spawn(move || {
        let ipc = Ipc::new(ns, Some(&p))
            .unwrap()
            .with_sender(SenderId::learner());
        let mut publisher = ipc.weights_publisher(names::ACTOR_NETS, 4 << 20).unwrap();
        publisher.publish(41, 1, &blob(41, 3 << 20)).unwrap();
        publisher.publish(42, 1, &blob(42, 3 << 20)).unwrap();
        ready_tx.send(()).unwrap();
        let mut served = 0;
        while stop_rx.try_recv().is_err() {
            if publisher.wait_and_serve(Duration::from_millis(50)).unwrap() {
                served += 1;
            }
        }
        served
    });
    ready_rx.recv().unwrap();
    let actors: Vec<_> = (0..3)
        .map(|a| {
            let p = prefix.clone();
            thread::spawn(move || {
                let ipc = Ipc::new(ns, Some(&p))
                    .unwrap()
                    .with_sender(SenderId::actor(a));
                let mut sub = ipc.weights_subscriber(names::ACTOR_NETS).unwrap();
                assert!(
                    sub.wait(Duration::from_secs(10)).unwrap(),
                    "actor {a} got no weights"
                );
                let w = sub.try_recv().unwrap().unwrap();
                assert_eq!(w.version(), 42);
                assert_eq!(w.bytes.len(), 3 << 20);
                assert_eq!(w.bytes, blob(42, 3 << 20));
            })
        })
        .collect();
    for a in actors {
        a.join().unwrap();
    }
    stop_tx.send(()).unwrap();
    let served = learner.join().unwrap();
    assert!(served >= 1);
    common::assert_clean(&prefix);
}

#[test]
fn malformed_weights_are_rejected() {
    let prefix = common::prefix("wbad");
    let ns = "weights_bad";
    {
        let ipc = Ipc::new(ns, Some(&prefix)).unwrap();
        let mut publisher = ipc.weights_publisher("test", 4096).unwrap();
        let mut sub = ipc.weights_subscriber("test").unwrap();
        publisher.serve().unwrap();
        let header = WeightsHeader {
            msg: MsgHeader::new(MsgKind::Weights, SenderId::learner(), 1, 5),
            len_bytes: 2000,
            format: 1,
            reserved: 0,
        };
        publisher.send_raw(header, &[7u8; 1000]).unwrap();
        let err = sub.try_recv().unwrap_err();
        assert!(err.is_invalid_message());
        assert!(
            err.to_string()
                .contains("payload has 1000 bytes, header says 2000"),
            "{err}"
        );
        let mut wrong_kind = header;
        wrong_kind.msg.kind = MsgKind::Record as u32;
        wrong_kind.len_bytes = 10;
        publisher.send_raw(wrong_kind, &[0u8; 10]).unwrap();
        let err = sub.try_recv().unwrap_err();
        assert!(err.to_string().contains("message kind 3"), "{err}");
        // good weights still come through
        publisher.publish(6, 1, &[1, 2, 3]).unwrap();
        let w = sub.try_recv().unwrap().unwrap();
        assert_eq!((w.version(), w.bytes.as_slice()), (6, &[1u8, 2, 3][..]));
        assert!(ipc.weights_publisher("bad/name", 10).is_err());
        assert!(ipc.weights_publisher("x", 0).is_err());
        assert!(ipc.weights_publisher("x", (64 << 20) + 1).is_err());
    }
    common::assert_clean(&prefix);
}
