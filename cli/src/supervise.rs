//! The supervisor of `rtexpo train`: it starts every process of a run (tokio::process), restarts
//! one that exits before its work is done (exponential backoff, at most `max_restarts` in a
//! `window`, then the run fails with one line), and kills and restarts one whose heartbeats
//! ([`rtexpo_ipc::names::HEARTBEAT`]) stop for `heartbeat_timeout`. Every start, exit,
//! restart and silence is a structured `tracing` event (so also a `foxglove.Log` line in the
//! launcher's MCAP log) and a [`Happening`] the run's summary lists.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use serde::Serialize;
use tracing::{info, warn};

/// When and how often to restart.
#[derive(Debug, Clone, clap::Args)]
pub struct Policy {
    /// First restart delay after a process fails; it doubles with each recent failure.
    #[arg(long, default_value_t = 0.5)]
    pub restart_backoff_s: f64,
    /// Longest restart delay.
    #[arg(long, default_value_t = 8.0)]
    pub restart_backoff_max_s: f64,
    /// A process that fails more than this many times within --restart-window-s ends the run.
    #[arg(long, default_value_t = 5)]
    pub max_restarts: usize,
    #[arg(long, default_value_t = 300.0)]
    pub restart_window_s: f64,
    /// A process whose heartbeats stop for this long is killed and restarted (0: never).
    #[arg(long, default_value_t = 15.0)]
    pub heartbeat_timeout_s: f64,
}

/// Something the supervisor saw or did, for the summary.
#[derive(Debug, Clone, Serialize)]
pub struct Happening {
    /// Seconds since the run started.
    pub at_s: f64,
    /// The same moment on the clock of the MCAP logs (ns since the Unix epoch).
    pub at_ns: u64,
    pub process: String,
    /// `started`, `exited`, `silent`, `restarting`, `gave_up`, or a fault injected.
    pub what: String,
    pub detail: String,
}

/// One exit of one incarnation of a process.
#[derive(Debug, Clone, Serialize)]
pub struct Exit {
    pub process: String,
    pub incarnation: u32,
    /// The exit code, `None` if a signal ended it.
    pub code: Option<i32>,
    pub signal: Option<i32>,
    /// Whether the supervisor (or a fault scenario) killed it on purpose.
    pub killed: bool,
}

struct Proc {
    name: String,
    bin: String,
    child: Option<tokio::process::Child>,
    pid: Option<u32>,
    /// Incarnations started so far.
    starts: u32,
    started: Instant,
    last_beat: Option<Instant>,
    failures: VecDeque<Instant>,
    restart_at: Option<Instant>,
    /// Its work is done: an exit is not a failure.
    done: bool,
    /// Killed on purpose (silence or a fault): its exit is counted as such.
    killed: bool,
}

/// What a stopping supervisor ticks with (it starts nothing again).
struct NoRestart;

impl Restart for NoRestart {
    fn args(&mut self, _: &str, _: u32) -> Vec<String> {
        Vec::new()
    }
}

/// Every process of a run.
pub struct Supervisor {
    policy: Policy,
    out: PathBuf,
    procs: Vec<Proc>,
    started: Instant,
    pub happenings: Vec<Happening>,
    pub exits: Vec<Exit>,
    stopping: bool,
    /// A resumed run: the stopped run's stderr files are appended to.
    resuming: bool,
}

/// How a process is started again: the arguments for incarnation `n` (0 = the first).
pub trait Restart {
    fn args(&mut self, process: &str, incarnation: u32) -> Vec<String>;
}

impl Supervisor {
    pub fn new(policy: Policy, out: &Path, resuming: bool) -> Self {
        Self {
            policy,
            out: out.to_path_buf(),
            procs: Vec::new(),
            started: Instant::now(),
            happenings: Vec::new(),
            exits: Vec::new(),
            stopping: false,
            resuming,
        }
    }

    fn note(&mut self, process: &str, what: &str, detail: String) {
        self.happenings.push(Happening {
            at_s: self.started.elapsed().as_secs_f64(),
            at_ns: rtexpo_log::now_ns(),
            process: process.to_string(),
            what: what.to_string(),
            detail,
        });
    }

    /// Starts `bin` as `name` with `restart.args(name, 0)`.
    pub fn start(&mut self, name: &str, bin: &str, restart: &mut dyn Restart) -> Result<()> {
        self.procs.push(Proc {
            name: name.to_string(),
            bin: bin.to_string(),
            child: None,
            pid: None,
            starts: 0,
            started: Instant::now(),
            last_beat: None,
            failures: VecDeque::new(),
            restart_at: None,
            done: false,
            killed: false,
        });
        let i = self.procs.len() - 1;
        self.spawn(i, restart)
    }

    fn spawn(&mut self, i: usize, restart: &mut dyn Restart) -> Result<()> {
        let (name, bin, n) = {
            let p = &self.procs[i];
            (p.name.clone(), p.bin.clone(), p.starts)
        };
        let args = restart.args(&name, n);
        // One stderr file per process; a restarted incarnation (or a resumed run's) appends
        // to it.
        let stderr = std::fs::OpenOptions::new()
            .create(true)
            .write(true)
            .append(n > 0 || self.resuming)
            .truncate(n == 0 && !self.resuming)
            .open(self.out.join(format!("{name}.stderr")))
            .with_context(|| format!("opening {name}.stderr"))?;
        let child = tokio::process::Command::new(rtexpo_process::sibling_binary(&bin)?)
            .args(&args)
            .stdout(std::process::Stdio::null())
            .stderr(stderr)
            .kill_on_drop(true)
            .spawn()
            .with_context(|| format!("starting {bin}"))?;
        let p = &mut self.procs[i];
        p.pid = child.id();
        p.child = Some(child);
        p.starts += 1;
        p.started = Instant::now();
        p.last_beat = None;
        p.restart_at = None;
        p.killed = false;
        let (pid, incarnation) = (p.pid.unwrap_or(0), n);
        if n > 0 {
            warn!(process = %name, incarnation, pid, "restarted");
            self.note(
                &name,
                "started",
                format!("incarnation {incarnation}, pid {pid}"),
            );
        } else {
            self.note(&name, "started", format!("pid {pid}"));
        }
        Ok(())
    }

    /// A heartbeat from process id `pid`.
    pub fn heartbeat(&mut self, pid: u64) {
        if let Some(p) = self
            .procs
            .iter_mut()
            .find(|p| p.pid.map(u64::from) == Some(pid))
        {
            p.last_beat = Some(Instant::now());
        }
    }

    /// `name` has finished its work: its exit is not a failure and it is not restarted.
    pub fn mark_done(&mut self, name: &str) {
        if let Some(p) = self.procs.iter_mut().find(|p| p.name == name) {
            p.done = true;
        }
    }

    /// Sends `signal` to `name` (fault injection); `SIGKILL` counts its exit as a kill.
    pub fn signal(&mut self, name: &str, signal: i32, why: &str) -> Result<()> {
        let Some(p) = self.procs.iter_mut().find(|p| p.name == name) else {
            bail!("no process {name}");
        };
        let Some(pid) = p.pid.filter(|_| p.child.is_some()) else {
            bail!("{name} is not running");
        };
        if signal == libc::SIGKILL {
            p.killed = true;
        }
        // SAFETY: kill(2) on a child process id this supervisor started and has not reaped.
        if unsafe { libc::kill(pid as i32, signal) } != 0 {
            bail!(
                "signal {signal} to {name}: {}",
                std::io::Error::last_os_error()
            );
        }
        warn!(process = name, pid, signal, why, "signal sent");
        self.note(name, why, format!("signal {signal} to pid {pid}"));
        Ok(())
    }

    /// Reaps exits, kills the silent, starts what is due again; fails the run when a process
    /// fails too often. Call it often (every 100 ms).
    pub fn tick(&mut self, restart: &mut dyn Restart) -> Result<()> {
        use std::os::unix::process::ExitStatusExt;
        enum Act {
            Nothing,
            Exited(std::process::ExitStatus),
            Silent(f64),
            Start,
        }
        let now = Instant::now();
        let timeout = Duration::from_secs_f64(self.policy.heartbeat_timeout_s);
        let stopping = self.stopping;
        for i in 0..self.procs.len() {
            let act = {
                let p = &mut self.procs[i];
                match &mut p.child {
                    Some(child) => match child.try_wait()? {
                        Some(status) => Act::Exited(status),
                        None => {
                            // No heartbeat for the timeout (counted from the start at first).
                            let since = p.last_beat.unwrap_or(p.started);
                            if timeout > Duration::ZERO && now - since > timeout && !stopping {
                                Act::Silent((now - since).as_secs_f64())
                            } else {
                                Act::Nothing
                            }
                        }
                    },
                    None if p.restart_at.is_some_and(|t| now >= t) && !stopping => Act::Start,
                    None => Act::Nothing,
                }
            };
            let name = self.procs[i].name.clone();
            match act {
                Act::Nothing => {}
                Act::Start => self.spawn(i, restart)?,
                Act::Silent(silent) => {
                    warn!(process = %name, silent_s = silent, "no heartbeat; killing it to restart it");
                    self.note(
                        &name,
                        "silent",
                        format!("{silent:.1} s without a heartbeat"),
                    );
                    self.signal(&name, libc::SIGKILL, "killed_silent")?;
                }
                Act::Exited(status) => {
                    let p = &mut self.procs[i];
                    p.child = None;
                    let exit = Exit {
                        process: name.clone(),
                        incarnation: p.starts - 1,
                        code: status.code(),
                        signal: status.signal(),
                        killed: p.killed,
                    };
                    let failed = !(stopping || p.done && status.success());
                    if failed {
                        warn!(process = %name, %status, killed = exit.killed, "exited before its work was done");
                    } else {
                        info!(process = %name, %status, "exited");
                    }
                    self.note(&name, "exited", status.to_string());
                    self.exits.push(exit);
                    if failed {
                        self.schedule_restart(i, now)?;
                    }
                }
            }
        }
        Ok(())
    }

    fn schedule_restart(&mut self, i: usize, now: Instant) -> Result<()> {
        let window = Duration::from_secs_f64(self.policy.restart_window_s);
        let p = &mut self.procs[i];
        p.failures.push_back(now);
        while p.failures.front().is_some_and(|t| now - *t > window) {
            p.failures.pop_front();
        }
        let n = p.failures.len();
        let name = p.name.clone();
        if n > self.policy.max_restarts {
            self.note(&name, "gave_up", format!("{n} failures in {window:?}"));
            bail!(
                "{name} failed {n} times within {:.0} s (--max-restarts {}); see {}",
                window.as_secs_f64(),
                self.policy.max_restarts,
                self.out.join(format!("{name}.stderr")).display()
            );
        }
        let delay = (self.policy.restart_backoff_s * 2f64.powi(n as i32 - 1))
            .min(self.policy.restart_backoff_max_s);
        p.restart_at = Some(now + Duration::from_secs_f64(delay));
        warn!(process = %name, failures = n, delay_s = delay, "restarting after a backoff");
        self.note(
            &name,
            "restarting",
            format!("in {delay:.1} s (failure {n})"),
        );
        Ok(())
    }

    /// Stops restarting and waits for every process to exit (SIGKILL after `grace`).
    pub async fn stop(&mut self, grace: Duration) -> Result<()> {
        self.stopping = true;
        for p in &mut self.procs {
            p.restart_at = None;
        }
        let deadline = Instant::now() + grace;
        while self.procs.iter().any(|p| p.child.is_some()) {
            if Instant::now() > deadline {
                for p in &mut self.procs {
                    if let Some(c) = &mut p.child {
                        warn!(process = %p.name, "did not exit in time; killing it");
                        let _ = c.start_kill();
                        p.killed = true;
                    }
                }
            }
            self.tick(&mut NoRestart)?;
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        Ok(())
    }
}
