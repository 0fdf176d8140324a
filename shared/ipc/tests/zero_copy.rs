//! The hot paths read in place: a chunk response's chunks, a transition record and a weights
//! blob are read from the shared-memory sample, and nothing is copied out of shared memory on
//! the way (`copied_out_bytes`, which the copying conveniences count, stays 0). Its own test
//! binary: the counter is per process.

mod common;

use std::time::Duration;

use rtexpo_ipc::{
    ChunkReply, ChunkRequest, ChunkShape, Ipc, RecordLayout, RecordMeta, SenderId,
    copied_out_bytes, names,
};

#[test]
fn hot_paths_read_in_place_and_copy_nothing_out() {
    let prefix = common::prefix("zerocopy");
    let ns = "zero_copy";
    {
        let ipc = |s| Ipc::new(ns, Some(&prefix)).unwrap().with_sender(s);
        let (actor, server, learner) = (
            ipc(SenderId::actor(0)),
            ipc(SenderId::server(0)),
            ipc(SenderId::learner()),
        );
        let shape = ChunkShape {
            obs_dim: 2,
            horizon: 4,
            action_dim: 1,
        };
        let mut srv = server.chunk_server(Some(shape)).unwrap();
        let mut client = actor.chunk_client().unwrap();
        let obs = [1.0f32, 2.0];
        let request = ChunkRequest {
            obs: &obs,
            prefix: &[],
            d: 0,
            n: 2,
            horizon: 4,
            action_dim: 1,
            policy_version: 0,
            obs_stamp_ns: 0,
            slack_us: 0,
            noise: None,
        };
        client.request(&request).unwrap();
        let mut batch = Vec::new();
        while batch.is_empty() {
            srv.wait(Duration::from_millis(100)).unwrap();
            srv.drain(8, &mut batch).unwrap();
        }
        let chunks: Vec<f32> = (0..8).map(|i| i as f32).collect();
        let noise: Vec<f32> = (0..8).map(|i| -(i as f32)).collect();
        let reply = ChunkReply {
            chunks: &chunks,
            noise: &noise,
            policy_version: 3,
            infer_ms: 1.0,
            batch_size: 1,
        };
        assert!(srv.respond(batch.pop().unwrap(), &reply).unwrap());
        let resp = client
            .wait(Duration::from_secs(5))
            .unwrap()
            .expect("a response");
        assert_eq!((resp.chunks(), resp.noise()), (&chunks[..], &noise[..]));
        // The chunks and the noise are two views of one buffer (the response sample), not two
        // vectors of their own.
        assert_eq!(
            resp.chunks().as_ptr_range().end,
            resp.noise().as_ptr(),
            "chunks and noise are adjacent in the response sample"
        );

        let layout = RecordLayout::new(1, "transition").exact("obs", 3);
        let mut sub = learner.record_subscriber(names::TRANSITIONS).unwrap();
        sub.expect(layout.clone());
        let mut publisher = actor.record_publisher(names::TRANSITIONS).unwrap();
        publisher
            .publish(&layout, &RecordMeta::default(), &[&[4.0, 5.0, 6.0]])
            .unwrap();
        assert!(sub.wait(Duration::from_secs(5)).unwrap());
        let sum = sub
            .try_recv_with(|r| r.named(&layout, "obs").unwrap().iter().sum::<f32>())
            .unwrap();
        assert_eq!(sum, Some(15.0));

        let mut weights = learner
            .weights_publisher(names::BASE_POLICY, 1 << 16)
            .unwrap();
        let mut wsub = server.weights_subscriber(names::BASE_POLICY).unwrap();
        weights.publish(1, 7, &[9u8; 1000]).unwrap();
        assert!(wsub.wait(Duration::from_secs(5)).unwrap());
        let len = wsub.try_recv_with(|_, bytes| bytes.len()).unwrap();
        assert_eq!(len, Some(1000));

        assert_eq!(copied_out_bytes(), 0, "nothing copied out on the hot paths");
        // The counter counts: the copying convenience adds the record's bytes.
        publisher
            .publish(&layout, &RecordMeta::default(), &[&[1.0, 2.0, 3.0]])
            .unwrap();
        assert!(sub.wait(Duration::from_secs(5)).unwrap());
        assert!(sub.try_recv().unwrap().is_some());
        assert_eq!(copied_out_bytes(), 12);
    }
    common::assert_clean(&prefix);
}
