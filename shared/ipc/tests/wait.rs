//! Waiting blocks in the kernel: timeouts return on time and burn (almost) no CPU.

mod common;

use std::thread;
use std::time::{Duration, Instant};

use rtexpo_ipc::{
    ChunkRequest, Ipc, RecordLayout, RecordMeta, SenderId, names, thread_cpu_ns, wait_any,
};

/// Runs `f`, returns (wall, CPU time of this thread).
fn measure<T>(f: impl FnOnce() -> T) -> (T, Duration, Duration) {
    let (t0, c0) = (Instant::now(), thread_cpu_ns());
    let r = f();
    (r, t0.elapsed(), Duration::from_nanos(thread_cpu_ns() - c0))
}

fn assert_idle(what: &str, wall: Duration, cpu: Duration, timeout: Duration) {
    println!("{what:<28} wall {wall:>10.2?}  cpu {cpu:>10.2?}");
    assert!(wall >= timeout, "{what}: returned early after {wall:?}");
    assert!(
        wall < timeout + Duration::from_millis(500),
        "{what}: returned late after {wall:?}"
    );
    // a spinning wait would burn ~`timeout` of CPU
    assert!(
        cpu < timeout / 10,
        "{what}: {cpu:?} CPU while waiting {timeout:?}"
    );
}

#[test]
fn waits_time_out_without_spinning() {
    let prefix = common::prefix("wait");
    let ns = "wait";
    let timeout = Duration::from_millis(300);
    {
        let ipc = Ipc::new(ns, Some(&prefix)).unwrap();
        let srv = ipc.chunk_server(None).unwrap();
        let (ready, wall, cpu) = measure(|| srv.wait(timeout).unwrap());
        assert!(!ready);
        assert_idle("ChunkServer::wait", wall, cpu, timeout);

        let sub = ipc.record_subscriber(names::TRANSITIONS).unwrap();
        let wsub = ipc.weights_subscriber(names::BASE_POLICY).unwrap();
        let ctl = ipc.control_subscriber().unwrap();
        let (flags, wall, cpu) = measure(|| wait_any(&[&srv, &sub, &wsub, &ctl], timeout).unwrap());
        assert_eq!(flags, vec![false; 4]);
        assert_idle("wait_any (WaitSet)", wall, cpu, timeout);

        // a request the server never answers
        let mut client = ipc.chunk_client().unwrap();
        client
            .request(&ChunkRequest {
                obs: &[0.0; 4],
                prefix: &[],
                d: 0,
                n: 1,
                horizon: 4,
                action_dim: 2,
                policy_version: 0,
                obs_stamp_ns: 0,
                slack_us: 0,
                noise: None,
            })
            .unwrap();
        let (resp, wall, cpu) = measure(|| client.wait(timeout).unwrap());
        assert!(resp.is_none());
        assert_idle("ChunkClient::wait", wall, cpu, timeout);

        let (ready, wall, cpu) = measure(|| sub.wait(timeout).unwrap());
        assert!(!ready);
        assert_idle("RecordSubscriber::wait", wall, cpu, timeout);

        let (ready, wall, cpu) = measure(|| wsub.wait(timeout).unwrap());
        assert!(!ready);
        assert_idle("WeightsSubscriber::wait", wall, cpu, timeout);

        let (ready, wall, cpu) = measure(|| ctl.wait(timeout).unwrap());
        assert!(!ready);
        assert_idle("ControlSubscriber::wait", wall, cpu, timeout);
    }
    common::assert_clean(&prefix);
}

#[test]
fn wait_any_wakes_for_the_port_that_got_data() {
    let prefix = common::prefix("waitany");
    let ns = "waitany";
    {
        let ipc = Ipc::new(ns, Some(&prefix)).unwrap();
        let mut records = ipc.record_subscriber(names::TRANSITIONS).unwrap();
        let mut control = ipc.control_subscriber().unwrap();
        let p = prefix.clone();
        let sender = thread::spawn(move || {
            let ipc = Ipc::new(ns, Some(&p))
                .unwrap()
                .with_sender(SenderId::actor(0));
            let mut publisher = ipc.record_publisher(names::TRANSITIONS).unwrap();
            let mut ctl = ipc.control_publisher().unwrap();
            thread::sleep(Duration::from_millis(150));
            let layout = RecordLayout::new(1, "x").exact("v", 2);
            publisher
                .publish(&layout, &RecordMeta::default(), &[&[1.0, 2.0]])
                .unwrap();
            thread::sleep(Duration::from_millis(150));
            ctl.shutdown().unwrap();
        });
        let t0 = Instant::now();
        let c0 = thread_cpu_ns();
        let flags = wait_any(&[&records, &control], Duration::from_secs(5)).unwrap();
        assert_eq!(flags, vec![true, false]);
        let r = records.try_recv().unwrap().unwrap();
        assert_eq!(r.data, vec![1.0, 2.0]);
        let flags = wait_any(&[&records, &control], Duration::from_secs(5)).unwrap();
        assert_eq!(flags, vec![false, true]);
        let m = control.try_recv().unwrap().unwrap();
        assert_eq!(m.command(), Some(rtexpo_ipc::ControlCommand::Shutdown));
        assert_eq!(m.sender(), SenderId::actor(0));
        let (wall, cpu) = (t0.elapsed(), Duration::from_nanos(thread_cpu_ns() - c0));
        println!("two wake-ups after {wall:?}, {cpu:?} CPU");
        assert!(wall >= Duration::from_millis(250) && wall < Duration::from_secs(3));
        assert!(cpu < Duration::from_millis(30), "{cpu:?} CPU");
        sender.join().unwrap();
    }
    common::assert_clean(&prefix);
}
