//! What the three processes share on the command line and at shutdown.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result};
use rtexpo_ipc::{Ipc, SenderId};

/// Arguments every process of a run takes (the launcher passes the same values to all).
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// Task name (see `rtexpo rollout --help` for the list).
    #[arg(long, default_value = "ball_balance")]
    pub task: String,
    /// Task configuration (default: the embedded `deploy/config/<task>.toml`).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Service namespace of the run: processes of one run use the same one.
    #[arg(long, default_value = "default")]
    pub namespace: String,
    /// iceoryx2 prefix (domain): every shared-memory file of the run starts with it.
    #[arg(long, default_value = rtexpo_ipc::DEFAULT_PREFIX)]
    pub prefix: String,
    /// MCAP log file of this process (`<file>.part` until it exits).
    #[arg(long)]
    pub log: Option<PathBuf>,
    /// The method the processes run (the EXPO-FT family; `bc`, `bc-rtc-prefix` and `rtc`
    /// train nothing and are evaluated by `rtexpo train --method` in-process).
    #[arg(long, default_value = "rt-expo-ft")]
    pub method: rtexpo_config::Method,
}

impl RunArgs {
    pub fn ipc(&self, sender: SenderId) -> Result<Ipc> {
        Ok(Ipc::new(&self.namespace, Some(&self.prefix))
            .with_context(|| format!("iceoryx2 node in domain {}", self.prefix))?
            .with_sender(sender))
    }
}

/// Set on SIGINT or SIGTERM; processes poll it between waits (every wait is <= 100 ms).
pub fn shutdown_flag() -> Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    let f = flag.clone();
    ctrlc::set_handler(move || f.store(true, Ordering::SeqCst))
        .context("installing the SIGINT/SIGTERM handler")?;
    Ok(flag)
}

/// `git rev-parse --short HEAD` of the working directory, else of the folder the binary is in
/// (a run started outside the checkout), if either is a git checkout (logged in every run's
/// RunInfo).
pub fn git_commit() -> String {
    let exe_dir = std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(std::path::Path::to_path_buf));
    let dirs = [Some(PathBuf::from(".")), exe_dir];
    dirs.iter()
        .flatten()
        .find_map(|dir| {
            std::process::Command::new("git")
                .arg("-C")
                .arg(dir)
                .args(["rev-parse", "--short", "HEAD"])
                .output()
                .ok()
                .filter(|o| o.status.success())
                .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        })
        .unwrap_or_default()
}

/// The body of every process `main`: the compute pool limited ([`rtexpo_nets::device`]),
/// warnings to stderr (`RUST_LOG` overrides), an error printed as one line prefixed by the
/// binary's name, exit code 1.
pub fn process_main(name: &str, run: impl FnOnce() -> Result<()>) -> std::process::ExitCode {
    rtexpo_nets::device::limit_threads();
    let _ = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()),
        )
        .try_init();
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{name}: error: {}", format!("{e:#}").replace('\n', " "));
            std::process::ExitCode::FAILURE
        }
    }
}

impl RunArgs {
    /// The process's MCAP log (`--log`), with the run information written first.
    pub fn open_log(
        &self,
        scope: &str,
        config_json: String,
    ) -> Result<Option<rtexpo_log::ScalarLog>> {
        let Some(path) = &self.log else {
            return Ok(None);
        };
        let mut log = rtexpo_log::ScalarLog::create(path, scope)?;
        log.info(&rtexpo_log::RunInfo {
            task: self.task.clone(),
            command: std::env::args().collect::<Vec<_>>().join(" "),
            config_json,
            git_commit: git_commit(),
        })?;
        Ok(Some(log))
    }
}
