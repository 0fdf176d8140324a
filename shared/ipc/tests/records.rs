//! Records (transitions): layouts, validation, loss accounting.

mod common;

use std::time::Duration;

use rtexpo_ipc::{
    Ipc, MAX_SEGMENTS, MsgHeader, MsgKind, RecordHeader, RecordLayout, RecordMeta, SenderId, names,
};

fn layout() -> RecordLayout {
    RecordLayout::new(1, "transition")
        .exact("obs", 4)
        .up_to("prefix", 6)
        .exact("reward", 1)
}

#[test]
fn records_round_trip_with_layout() {
    let prefix = common::prefix("rec");
    let ns = "records";
    {
        let actor = Ipc::new(ns, Some(&prefix))
            .unwrap()
            .with_sender(SenderId::actor(2));
        let learner = Ipc::new(ns, Some(&prefix))
            .unwrap()
            .with_sender(SenderId::learner());
        let mut sub = learner.record_subscriber(names::TRANSITIONS).unwrap();
        sub.expect(layout());
        let mut publisher = actor.record_publisher(names::TRANSITIONS).unwrap();
        for i in 0..10u64 {
            let obs = [i as f32, 1.0, 2.0, 3.0];
            let pre = vec![0.5f32; (i % 3) as usize * 2];
            let seq = publisher
                .publish(
                    &layout(),
                    &RecordMeta {
                        episode: 3,
                        step: i,
                        policy_version: 9,
                        flags: (i == 9) as u32,
                    },
                    &[&obs, &pre, &[i as f32 * 0.1]],
                )
                .unwrap();
            assert_eq!(seq, i + 1);
        }
        assert!(sub.wait(Duration::from_secs(5)).unwrap());
        for i in 0..10u64 {
            let r = sub.try_recv().unwrap().expect("record");
            assert_eq!(r.sender(), SenderId::actor(2));
            assert_eq!((r.header.episode, r.header.step), (3, i));
            assert_eq!(r.header.msg.policy_version, 9);
            assert_eq!(r.named(&layout(), "obs").unwrap()[0], i as f32);
            assert_eq!(r.segment(1).len(), (i % 3) as usize * 2);
            assert_eq!(r.named(&layout(), "reward").unwrap(), &[i as f32 * 0.1]);
            assert_eq!(r.header.flags, (i == 9) as u32);
        }
        assert!(sub.try_recv().unwrap().is_none());
        assert_eq!(sub.lost(), 0);

        // the publisher checks the layout before sending
        assert!(
            publisher
                .publish(&layout(), &RecordMeta::default(), &[&[0.0; 3], &[], &[0.0]])
                .is_err()
        );
        assert!(
            publisher
                .publish(
                    &layout(),
                    &RecordMeta::default(),
                    &[&[0.0; 4], &[0.0; 7], &[0.0]]
                )
                .is_err()
        );
        assert!(
            publisher
                .publish(
                    &layout(),
                    &RecordMeta::default(),
                    &[&[f32::INFINITY, 0.0, 0.0, 0.0], &[], &[0.0]]
                )
                .is_err()
        );

        // overflow: the oldest records are overwritten, the loss is counted
        let buffer = learner.limits().record_buffer as u64;
        for i in 0..buffer + 20 {
            publisher
                .publish(
                    &layout(),
                    &RecordMeta {
                        step: i,
                        ..Default::default()
                    },
                    &[&[0.0; 4], &[], &[1.0]],
                )
                .unwrap();
        }
        let mut got = 0;
        while sub.try_recv().unwrap().is_some() {
            got += 1;
        }
        assert_eq!(got, buffer);
        assert_eq!(sub.lost(), 20);
    }
    common::assert_clean(&prefix);
}

#[test]
fn malformed_records_are_rejected_not_panicking() {
    let prefix = common::prefix("recbad");
    let ns = "records_bad";
    {
        let ipc = Ipc::new(ns, Some(&prefix)).unwrap();
        let mut sub = ipc.record_subscriber("test").unwrap();
        sub.expect(layout());
        let mut publisher = ipc.record_publisher("test").unwrap();
        let mut lens = [0u32; MAX_SEGMENTS];
        lens[..3].copy_from_slice(&[4, 0, 1]);
        let good = RecordHeader {
            msg: MsgHeader::new(MsgKind::Record, SenderId::actor(0), 1, 0),
            layout: 1,
            n_segments: 3,
            segment_lens: lens,
            ..Default::default()
        };
        let cases: Vec<(RecordHeader, Vec<f32>, &str)> = vec![
            (
                good,
                vec![0.0; 4],
                "payload has 4 floats, header segment lengths sum to 5",
            ),
            (
                RecordHeader {
                    n_segments: 40,
                    ..good
                },
                vec![0.0; 5],
                "40 segments",
            ),
            (
                RecordHeader { layout: 77, ..good },
                vec![0.0; 5],
                "unknown layout id 77",
            ),
            (
                {
                    let mut h = good;
                    h.segment_lens[0] = 3;
                    h.segment_lens[2] = 2;
                    h
                },
                vec![0.0; 5],
                "segment \"obs\"",
            ),
            (
                good,
                vec![0.0, 0.0, f32::NAN, 0.0, 0.0],
                "payload[2] = NaN is not finite",
            ),
            (
                {
                    let mut h = good;
                    h.msg.schema = 0;
                    h
                },
                vec![0.0; 5],
                "schema version 0",
            ),
            (
                {
                    let mut h = good;
                    h.segment_lens[5] = 1;
                    h
                },
                vec![0.0; 6],
                "past n_segments",
            ),
        ];
        for (h, payload, expect) in &cases {
            publisher.send_raw(*h, &[payload]).unwrap();
            assert!(sub.wait(Duration::from_secs(5)).unwrap());
            let err = sub.try_recv().expect_err(expect);
            assert!(err.is_invalid_message(), "{err}");
            assert!(err.to_string().contains(expect), "{err} lacks {expect:?}");
        }
        // a good one after all the bad ones
        publisher
            .send_raw(good, &[&[1.0, 2.0, 3.0, 4.0], &[5.0]])
            .unwrap();
        let r = sub.try_recv().unwrap().unwrap();
        assert_eq!(r.data, vec![1.0, 2.0, 3.0, 4.0, 5.0]);
        assert!(ipc.record_publisher("a/b").is_err());
    }
    common::assert_clean(&prefix);
}
