//! A bridge refuses what does not decode, one warning line per message, and goes on: garbage
//! put on the keys it imports (transitions, control) is counted as refused, a well-formed
//! message after it still comes through, and the bridge exits 0 on SIGINT with its counts.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use rtexpo_bridge::wire;
use rtexpo_ipc::{ControlCommand, ControlMsg, MsgHeader, MsgKind, SenderId};

#[tokio::test(flavor = "multi_thread", worker_threads = 1)]
async fn malformed_payloads_are_refused_with_one_line_each_and_the_bridge_goes_on() {
    let pid = std::process::id();
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let dir = std::env::temp_dir().join(format!("rtexpo-bridge-garbage-{pid}"));
    std::fs::create_dir_all(&dir).unwrap();
    let summary = dir.join("counts.json");
    let (namespace, domain) = (format!("garbage{pid}"), format!("rtxg{pid}_"));
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let bridge = Command::new(env!("CARGO_BIN_EXE_rtexpo-bridge"))
        .args(["--role", "learner-host", "--listen", &endpoint])
        .args(["--namespace", &namespace, "--ipc-domain", &domain])
        .arg("--summary")
        .arg(&summary)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut config = zenoh::Config::default();
    config
        .insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    config
        .insert_json5("connect/endpoints", &format!("[\"{endpoint}\"]"))
        .unwrap();
    let session = zenoh::open(config).await.unwrap();
    let transitions = format!("rtexpo/{namespace}/record/transitions");
    let control = format!("rtexpo/{namespace}/control");
    let good = ControlMsg {
        msg: MsgHeader::new(MsgKind::Control, SenderId::actor(0), 1, 0),
        command: ControlCommand::EpisodeEnd as u32,
        ..Default::default()
    };
    // wait until the bridge hears us: its counts file appears only at exit, so poll the link
    let until = Instant::now() + Duration::from_secs(20);
    while session.info().peers_zid().await.count() == 0 {
        assert!(Instant::now() < until, "no link to the bridge");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    session
        .put(&transitions, b"not a record".to_vec())
        .await
        .unwrap();
    session.put(&control, vec![0u8; 7]).await.unwrap();
    session
        .put(&control, wire::encode_control(&good))
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(500)).await;
    unsafe { libc_kill(bridge.id() as i32, 2) };
    let out = bridge.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let refusals: Vec<&str> = stderr
        .lines()
        .filter(|l| l.contains("refused a malformed"))
        .collect();
    assert_eq!(
        refusals.len(),
        2,
        "one line per malformed message: {stderr}"
    );
    let counts: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    assert_eq!(counts["transitions"]["refused"], 1, "{counts}");
    assert_eq!(counts["control"]["refused"], 1, "{counts}");
    assert_eq!(counts["control"]["imported"], 1, "{counts}");
    let _ = rtexpo_ipc::remove_domain(&domain);
    let _ = std::fs::remove_dir_all(&dir);
}

unsafe extern "C" {
    #[link_name = "kill"]
    fn libc_kill(pid: i32, sig: i32) -> i32;
}
