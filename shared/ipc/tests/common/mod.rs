//! Helpers shared by the integration tests: unique domains, leftover checks, child processes.
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::time::{Duration, Instant};

use rtexpo_ipc::leftover_resources;

/// Env var that turns a test binary run into a child process playing `role`.
pub const CHILD_ROLE: &str = "RTEXPO_IPC_TEST_CHILD";
/// Env var carrying the iceoryx2 prefix to the child.
pub const CHILD_PREFIX: &str = "RTEXPO_IPC_TEST_PREFIX";
/// Env var carrying the namespace to the child.
pub const CHILD_NS: &str = "RTEXPO_IPC_TEST_NS";

/// A prefix unique to this process and tag, e.g. `t1234_chunk_`.
pub fn prefix(tag: &str) -> String {
    format!("rtxt{}_{tag}_", std::process::id())
}

/// Removes the domain (global segment, dead nodes) and panics with the list if anything of it
/// is still on disk. Polls briefly: a child that just exited may still be removing its files.
pub fn assert_clean(prefix: &str) {
    let start = Instant::now();
    loop {
        match rtexpo_ipc::remove_domain(prefix) {
            Ok(_) => {}
            Err(e) if start.elapsed() > Duration::from_secs(3) => panic!("remove_domain: {e}"),
            Err(_) => {
                std::thread::sleep(Duration::from_millis(20));
                continue;
            }
        }
        let left = leftover_resources(prefix);
        if left.is_empty() {
            return;
        }
        if start.elapsed() > Duration::from_secs(3) {
            panic!(
                "{} iceoryx2 resources left for prefix {prefix}: {:#?}",
                left.len(),
                left
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// If this process is a child started by [`spawn_child`], returns `(role, prefix, namespace)`.
pub fn child_role() -> Option<(String, String, String)> {
    let role = std::env::var(CHILD_ROLE).ok()?;
    Some((
        role,
        std::env::var(CHILD_PREFIX).expect("child prefix"),
        std::env::var(CHILD_NS).expect("child namespace"),
    ))
}

/// A child process: this test binary re-executed running only `test_name` with `role` set.
pub struct ChildProc {
    pub child: Child,
    stdout: BufReader<ChildStdout>,
}

/// Re-executes the current test binary as a child that runs only `test_name` in `role`.
pub fn spawn_child(test_name: &str, role: &str, prefix: &str, ns: &str) -> ChildProc {
    let mut child = Command::new(std::env::current_exe().expect("test binary path"))
        .args([test_name, "--exact", "--nocapture", "--test-threads=1"])
        .env(CHILD_ROLE, role)
        .env(CHILD_PREFIX, prefix)
        .env(CHILD_NS, ns)
        .stdout(Stdio::piped())
        .spawn()
        .expect("spawn child test process");
    let stdout = BufReader::new(child.stdout.take().expect("child stdout"));
    ChildProc { child, stdout }
}

impl ChildProc {
    /// Reads the child's stdout until a line equal to `marker` (panics on EOF).
    pub fn wait_for_line(&mut self, marker: &str) {
        let mut line = String::new();
        loop {
            line.clear();
            let n = self.stdout.read_line(&mut line).expect("read child stdout");
            assert!(n > 0, "child exited before printing {marker:?}");
            if line.trim_end().ends_with(marker) {
                return;
            }
        }
    }

    /// Waits for the child to exit (panics after `timeout`); returns whether it succeeded.
    pub fn wait_exit(&mut self, timeout: Duration) -> bool {
        let start = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait().expect("try_wait child") {
                return status.success();
            }
            if start.elapsed() > timeout {
                let _ = self.child.kill();
                panic!("child did not exit within {timeout:?}");
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for ChildProc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}
