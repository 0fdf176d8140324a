//! A run split over two hosts by the bridge: two network namespaces joined by a veth pair, each
//! with its own iceoryx2 domain, so the only way between them is the bridge over TCP. In the
//! first: `rtexpo train --remote-actors` (learner, inference server, the learner host's bridge);
//! in the second: the actor host's bridge and two actors on the chunk-delay timeline
//! (`rtexpo bench bridge --netns`, which makes and removes the namespaces). The learner stores
//! every transition the actors sent exactly once (the [F7] names and acknowledgements work
//! end to end), new weights reach the actors, every process on both hosts exits 0. Prints the
//! chunk round trip and transitions/s over the bridge beside a local run.
//!
//! Skipped, with one line saying why, where network namespaces cannot be made (not root, no
//! `ip`).

use std::process::Command;

use rtexpo_tests::{Scratch, launcher_inputs, ok, rtexpo};
use serde_json::Value;

/// Why network namespaces cannot be made here, if they cannot.
fn no_netns() -> Option<String> {
    let uid = Command::new("id").arg("-u").output().ok()?;
    if String::from_utf8_lossy(&uid.stdout).trim() != "0" {
        return Some("not root".into());
    }
    let probe = format!("rtexpo-probe-{}", std::process::id());
    match Command::new("ip").args(["netns", "add", &probe]).output() {
        Err(e) => Some(format!("no `ip` command ({e})")),
        Ok(o) if !o.status.success() => Some(format!(
            "ip netns add: {}",
            String::from_utf8_lossy(&o.stderr).trim()
        )),
        Ok(_) => {
            let _ = Command::new("ip").args(["netns", "del", &probe]).output();
            None
        }
    }
}

fn u(v: &Value, k: &str) -> u64 {
    v[k].as_u64().unwrap_or_else(|| panic!("{k} in {v}"))
}

#[test]
fn a_run_split_over_two_network_namespaces_stores_every_transition_once() {
    if let Some(why) = no_netns() {
        println!("skipped: network namespaces cannot be made here ({why})");
        return;
    }
    let dir = Scratch::new("bridge");
    let (cfg, demos, ckpt, _) = launcher_inputs(&dir);
    let out = dir.path("bench");
    let args = [
        "bench",
        "bridge",
        "--config",
        &cfg,
        "--checkpoint",
        &ckpt,
        "--demos",
        &demos,
        "--actors",
        "2",
        "--env-steps",
        "1500",
        "--final-eval-episodes",
        "2",
        "--netns",
        "--timeout-s",
        "300",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ];
    let stdout = ok(rtexpo(&args));
    let v: Value = serde_json::from_str(stdout.trim()).expect("one JSON line");
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2, "{v}");
    println!(
        "| setup | stored / sent | transitions/s | chunk rtt p50 ms | p99 ms | rtt - model p50 us | p99 us |"
    );
    for r in rows {
        println!(
            "| {} | {} / {} | {:.1} | {:.2} | {:.2} | {:.0} | {:.0} |",
            r["setup"].as_str().unwrap(),
            u(r, "transitions_stored"),
            u(r, "transitions_sent"),
            r["transitions_per_s"].as_f64().unwrap(),
            r["chunk_rtt_ms_p50"].as_f64().unwrap(),
            r["chunk_rtt_ms_p99"].as_f64().unwrap(),
            r["chunk_rtt_minus_model_us_p50"].as_f64().unwrap(),
            r["chunk_rtt_minus_model_us_p99"].as_f64().unwrap(),
        );
        assert!(u(r, "transitions_sent") > 0, "{r}");
        assert_eq!(u(r, "transitions_stored"), u(r, "transitions_sent"), "{r}");
        assert_eq!(u(r, "transitions_lost"), 0, "{r}");
        assert_eq!(u(r, "transitions_duplicated"), 0, "{r}");
        assert_eq!(u(r, "actors_done"), 2, "both actors finished: {r}");
        assert!(
            u(r, "weights_version_min") > 1,
            "new weights reached every actor: {r}"
        );
        assert!(r["failed_exits"].as_array().unwrap().is_empty(), "{r}");
    }
    let bridged = &rows[1];
    assert_eq!(bridged["setup"], "bridged");
    let (learner, actors) = (
        &bridged["bridges"]["learner_host"],
        &bridged["bridges"]["actor_host"],
    );
    assert!(
        u(&actors["transitions"], "exported") >= u(bridged, "transitions_sent"),
        "{bridged}"
    );
    assert!(
        u(&learner["transitions"], "imported") >= u(bridged, "transitions_sent"),
        "{bridged}"
    );
    assert!(
        u(&actors["chunk"], "imported") > 0 && u(&learner["chunk"], "exported") > 0,
        "{bridged}"
    );
    assert!(u(&actors["acks"], "imported") > 0, "{bridged}");
    assert!(u(&actors["weights/actor"], "imported") > 0, "{bridged}");
    for side in [learner, actors] {
        for (service, c) in side.as_object().unwrap() {
            assert_eq!(u(c, "refused"), 0, "{service}: {bridged}");
        }
    }
    let left = Command::new("ip").args(["netns", "list"]).output().unwrap();
    let left = String::from_utf8_lossy(&left.stdout);
    assert!(
        !left
            .lines()
            .any(|l| l.starts_with("rtexpo-a-") || l.starts_with("rtexpo-b-")),
        "namespaces removed: {left}"
    );
}
