//! Helpers for end-to-end tests: locate the release binaries and run them in a scratch folder.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// A small model and budget so the pipeline runs in seconds.
pub const SMALL: &str = r#"
task = "ball_balance"
[chunk]
horizon = 16
exec_horizon = 8
delay = 5
max_prefix = 5
flow_steps = 4
[model]
channel_dim = 32
channel_hidden_dim = 64
token_hidden_dim = 16
num_blocks = 2
[demos]
episodes = 6
[pretrain]
steps = 40
batch_size = 16
[pretrain.optimizer]
warmup_steps = 10
"#;

/// Online-learning settings small enough for a test run (append to [`SMALL`]).
pub const FAST_RL: &str = r#"
[rl]
env_steps = 1000000
candidates = 4
update_every = 3
utd = 2
batch_size = 16
start_after_episodes = 1
ensemble = 3
hidden = [32, 32]
backup_seeds = 4
eval_every = 0
final_eval_episodes = 0
"#;

/// Path of a workspace binary next to this test executable (`target/<profile>/<name>`).
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>/deps");
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} not built: run `cargo build --release --workspace` (make test does)",
        path.display()
    );
    path
}

/// A fresh scratch directory, removed on drop.
pub struct Scratch(pub PathBuf);

impl Scratch {
    pub fn new(tag: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("rtexpo-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("scratch dir");
        Self(dir)
    }

    pub fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Runs `rtexpo` with `args`.
pub fn rtexpo(args: &[&str]) -> Output {
    Command::new(bin("rtexpo"))
        .args(args)
        .output()
        .expect("run rtexpo")
}

/// Panics with the command's output unless it succeeded.
pub fn ok(out: Output) -> String {
    assert!(
        out.status.success(),
        "exit {:?}\nstdout: {}\nstderr: {}",
        out.status.code(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8 output")
}

/// The error line of a command that must fail: exit code 1, one line on stderr.
pub fn one_line_error(out: Output) -> String {
    assert_eq!(
        out.status.code(),
        Some(1),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stderr = String::from_utf8(out.stderr).expect("utf-8");
    let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "one error line, got: {stderr}");
    assert!(lines[0].starts_with("error: "), "{stderr}");
    lines[0].to_string()
}

/// The repository root (where `scripts/` lives).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ is inside the repository")
        .to_path_buf()
}

/// Reads MCAP files with the official Python reader (`scripts/check-mcap.py` in the venv that
/// `scripts/pyenv.sh` makes once): every message decoded with its embedded protobuf schema,
/// CRCs validated, counts checked against the file's summary statistics. Returns, per file,
/// the message count of every topic; panics with the reader's one-line reason otherwise.
pub fn python_check(files: &[&Path]) -> serde_json::Value {
    let root = repo_root();
    let env = Command::new("bash")
        .arg(root.join("scripts/pyenv.sh"))
        .output()
        .expect("run scripts/pyenv.sh");
    assert!(
        env.status.success(),
        "scripts/pyenv.sh: {}",
        String::from_utf8_lossy(&env.stderr)
    );
    let python = String::from_utf8(env.stdout)
        .expect("utf-8")
        .trim()
        .to_string();
    let out = Command::new(python)
        .arg(root.join("scripts/check-mcap.py"))
        .args(files)
        .output()
        .expect("run scripts/check-mcap.py");
    assert!(
        out.status.success(),
        "the Python reader refused: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("check-mcap.py prints JSON")
}

/// Per file, the topic -> message count map of `rtexpo inspect summary --json`.
pub fn inspect_counts(files: &[&Path]) -> Vec<std::collections::BTreeMap<String, u64>> {
    let mut args = vec!["inspect", "summary", "--json"];
    let names: Vec<String> = files.iter().map(|f| f.display().to_string()).collect();
    args.extend(names.iter().map(|s| s.as_str()));
    let out = ok(rtexpo(&args));
    let v: serde_json::Value = serde_json::from_str(out.trim()).expect("summary JSON");
    v.as_array()
        .expect("one summary per file")
        .iter()
        .map(|s| {
            s["channels"]
                .as_array()
                .unwrap()
                .iter()
                .map(|c| {
                    (
                        c["topic"].as_str().unwrap().to_string(),
                        c["messages"].as_u64().unwrap(),
                    )
                })
                .collect()
        })
        .collect()
}

/// Asserts that the Python reader and `rtexpo inspect summary` count the same messages per
/// topic in every file.
pub fn assert_logs_agree(files: &[&Path]) {
    let python = python_check(files);
    let ours = inspect_counts(files);
    for (file, counts) in files.iter().zip(ours) {
        let theirs: std::collections::BTreeMap<String, u64> =
            python[file.display().to_string()]["topics"]
                .as_object()
                .unwrap_or_else(|| panic!("{} checked: {python}", file.display()))
                .iter()
                .map(|(t, n)| (t.clone(), n.as_u64().unwrap()))
                .collect();
        assert_eq!(
            counts,
            theirs,
            "{}: inspect vs Python reader",
            file.display()
        );
    }
}

/// A tiny config with 2 final-evaluation episodes, its demos and pretrained checkpoint in `dir`:
/// `(config, demos, checkpoint, run folder)` paths for `rtexpo train`.
pub fn launcher_inputs(dir: &Scratch) -> (String, String, String, String) {
    let cfg = dir.path("tiny.toml");
    let rl = FAST_RL.replace("final_eval_episodes = 0", "final_eval_episodes = 2");
    std::fs::write(&cfg, format!("{SMALL}{rl}")).unwrap();
    let (cfg, demos, ckpt, out) = (
        cfg.to_str().unwrap().to_string(),
        dir.path("demos.mcap").to_str().unwrap().to_string(),
        dir.path("p.ckpt").to_str().unwrap().to_string(),
        dir.path("run").to_str().unwrap().to_string(),
    );
    ok(rtexpo(&["demos", "--out", &demos, "--config", &cfg]));
    ok(rtexpo(&[
        "pretrain", "--demos", &demos, "--out", &ckpt, "--config", &cfg,
    ]));
    (cfg, demos, ckpt, out)
}
