//! `rtexpo-process`: what every rtexpo binary shares on the command line, on stderr and at
//! shutdown, and how the launcher finds and starts the process binaries.

pub mod realtime;

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result};
use rtexpo_ipc::{Ipc, SenderId};

/// The task a command or process works on, and its configuration (`--task`, `--config`).
#[derive(Debug, Clone, clap::Args)]
pub struct TaskArgs {
    #[arg(long = "task", default_value = "ball_balance", help = task_help())]
    pub name: String,
    /// Task configuration file (default: the embedded `deploy/config/<family>.toml`).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// `--task`'s help: the names there are.
pub fn task_help() -> String {
    format!("Task: {}", rtexpo_tasks::task_names().join(", "))
}

impl TaskArgs {
    /// The configuration: `--config` if given, else the task's embedded default.
    pub fn load_config(&self) -> Result<rtexpo_config::TaskConfig> {
        rtexpo_config::load(&self.name, self.config.as_deref())
    }

    pub fn make_task(&self) -> Result<Box<dyn rtexpo_tasks::Task>> {
        rtexpo_tasks::make_task(&self.name)
    }

    /// Fails unless a checkpoint trained on task `trained_on` (its header's) runs on this task:
    /// the same task, or a variant of it (`object_passing/speed-0.10` runs `object_passing`'s).
    pub fn ensure_checkpoint_fits(&self, path: &std::path::Path, trained_on: &str) -> Result<()> {
        let fits = rtexpo_tasks::base_task(trained_on) == rtexpo_tasks::base_task(&self.name);
        anyhow::ensure!(
            fits,
            "checkpoint {} was trained on task '{trained_on}', not '{}'",
            path.display(),
            self.name
        );
        Ok(())
    }
}

/// Where a run's processes meet: the service namespace and the iceoryx2 domain.
#[derive(Debug, Clone, clap::Args)]
pub struct IpcArgs {
    /// Service namespace of the run: processes of one run use the same one.
    #[arg(long, default_value = "default")]
    pub namespace: String,
    /// iceoryx2 domain of the run: every shared-memory file of the run starts with it
    /// (processes of one run use the same one; tests use one per test).
    #[arg(long, default_value = rtexpo_ipc::DEFAULT_PREFIX)]
    pub ipc_domain: String,
    /// Most actors the run's services are sized for (every process of a run must be given the
    /// same number; `rtexpo train` passes it on). Up to 5 the default limits hold them.
    #[arg(long, default_value_t = 5)]
    pub max_actors: usize,
}

impl IpcArgs {
    pub fn ipc(&self, sender: SenderId) -> Result<Ipc> {
        Ok(Ipc::with_limits(
            &self.namespace,
            Some(&self.ipc_domain),
            rtexpo_ipc::Limits::for_actors(self.max_actors),
        )
        .with_context(|| format!("iceoryx2 node in domain {}", self.ipc_domain))?
        .with_sender(sender))
    }
}

/// What an actor is told to go through on purpose (`rtexpo fault`; the launcher passes them
/// on): latency jitter, lost chunk responses, a NaN sensor reading.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ActorFaults {
    /// Wall-clock mode: the injected latency of each chunk is --inject-latency-ms times a
    /// log-normal factor with median 1 and this sigma (0: constant; 0.5: p99 = 3.2 x median).
    #[arg(long, default_value_t = 0.0)]
    pub inject_jitter: f64,
    /// Fault injection: drop this fraction of chunk responses as if the server had lost them.
    #[arg(long, default_value_t = 0.0)]
    pub fault_drop_responses: f64,
    /// Fault injection: the sensor reads NaN at this env step (counted over the run; only
    /// actor 0 when given to `rtexpo train`).
    #[arg(long, value_name = "STEP")]
    pub fault_nan_obs_at: Option<u64>,
}

impl ActorFaults {
    /// The same as command-line arguments (the NaN reading only if `with_nan`).
    pub fn to_args(&self, with_nan: bool) -> Vec<String> {
        let mut a = vec![
            "--inject-jitter".to_string(),
            self.inject_jitter.to_string(),
            "--fault-drop-responses".into(),
            self.fault_drop_responses.to_string(),
        ];
        if let (Some(step), true) = (self.fault_nan_obs_at, with_nan) {
            a.extend(["--fault-nan-obs-at".into(), step.to_string()]);
        }
        a
    }
}

/// How often every process says it is alive ([`start_heartbeat`]).
pub const HEARTBEAT_PERIOD: std::time::Duration = std::time::Duration::from_secs(1);

/// Publishes a heartbeat on [`rtexpo_ipc::names::HEARTBEAT`] every [`HEARTBEAT_PERIOD`] from
/// a thread of its own for as long as the process lives; the supervisor (`rtexpo train`)
/// restarts a process whose heartbeats stop (stopped, hung in the kernel, starved). Start it
/// before changing the process's scheduling: the thread keeps the policy it started with, so
/// a learner at SCHED_IDLE still beats on time.
pub fn start_heartbeat(ipc: &IpcArgs, sender: SenderId) {
    let args = ipc.clone();
    let spawned = std::thread::Builder::new()
        .name("heartbeat".into())
        .spawn(move || {
            let publisher = args
                .ipc(sender)
                .and_then(|ipc| Ok(ipc.control_publisher_on(rtexpo_ipc::names::HEARTBEAT)?));
            let mut publisher = match publisher {
                Ok(p) => p,
                Err(e) => {
                    tracing::warn!(
                        error = format!("{e:#}"),
                        "no heartbeat (the supervisor may restart this process)"
                    );
                    return;
                }
            };
            let pid = std::process::id() as u64;
            for beat in 1.. {
                let _ = publisher.send_with_arg(
                    rtexpo_ipc::ControlCommand::Heartbeat,
                    beat,
                    0.0,
                    0,
                    0,
                    pid,
                );
                std::thread::sleep(HEARTBEAT_PERIOD);
            }
        });
    if let Err(e) = spawned {
        tracing::warn!(error = %e, "no heartbeat thread");
    }
}

/// `--method`: every method with its one-line description in `--help`.
pub fn method_help() -> String {
    format!(
        "The method (the non-learning bc, bc-rtc-prefix and rtc are evaluated by `rtexpo train` \
         in-process):\n{}",
        rtexpo_config::Method::help()
    )
}

/// Arguments the actor and the learner take (the launcher passes the same values to both).
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub task: TaskArgs,
    #[command(flatten)]
    pub ipc: IpcArgs,
    /// MCAP log file of this process (`<file>.part` until it exits).
    #[arg(long)]
    pub log: Option<PathBuf>,
    #[arg(long, default_value = "rt-expo-ft", long_help = method_help())]
    pub method: rtexpo_config::Method,
}

impl RunArgs {
    pub fn ipc(&self, sender: SenderId) -> Result<Ipc> {
        self.ipc.ipc(sender)
    }

    /// The process's MCAP log (`--log`), with the run information written first.
    pub fn open_log(
        &self,
        scope: &str,
        config_json: String,
    ) -> Result<Option<rtexpo_log::ScalarLog>> {
        open_log(self.log.as_deref(), scope, &self.task.name, config_json)
    }
}

/// An MCAP log at `path` (if any), with the run information written first.
pub fn open_log(
    path: Option<&std::path::Path>,
    scope: &str,
    task: &str,
    config_json: String,
) -> Result<Option<rtexpo_log::ScalarLog>> {
    let Some(path) = path else {
        return Ok(None);
    };
    let mut log = rtexpo_log::ScalarLog::create(path, scope)?;
    log.info(&rtexpo_log::RunInfo {
        task: task.to_string(),
        command: std::env::args().collect::<Vec<_>>().join(" "),
        config_json,
        git_commit: git_commit(),
    })?;
    Ok(Some(log))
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

/// How events and progress are written to stderr (`--log-format`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum LogFormat {
    /// One readable line per event: time since start, level, source, message, fields.
    #[default]
    Human,
    /// One JSON object per event (`timestamp`, `level`, `target`, `message` and the fields).
    Json,
}

impl LogFormat {
    /// The `--log-format` value (the launcher passes its own to the processes it starts).
    pub fn name(self) -> String {
        use clap::ValueEnum;
        self.to_possible_value()
            .expect("every format has a name")
            .get_name()
            .to_string()
    }
}

static FORMAT: std::sync::OnceLock<LogFormat> = std::sync::OnceLock::new();

/// The format [`init_tracing`] set (human before it is called): progress bars are drawn only
/// in the human format on a terminal.
pub fn log_format() -> LogFormat {
    FORMAT.get().copied().unwrap_or_default()
}

/// `--log-format`, taken by every binary.
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct LogArgs {
    /// Events and progress on stderr: human (a terminal) or json (one object per line).
    #[arg(long, value_enum, default_value_t = LogFormat::Human, global = true)]
    pub log_format: LogFormat,
}

/// Routes `tracing` events to stderr in `format`: rtexpo's own at info and above, other
/// crates' at warn (`RUST_LOG` overrides, e.g. `RUST_LOG=debug`).
pub fn init_tracing(format: LogFormat) {
    use tracing_subscriber::prelude::*;
    let _ = FORMAT.set(format);
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn,rtexpo=info"));
    use std::io::IsTerminal;
    // Colours only on a terminal: a launcher's per-process stderr files stay plain text.
    let fmt = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal());
    let fmt = match format {
        LogFormat::Human => fmt
            .with_timer(tracing_subscriber::fmt::time::uptime())
            .compact()
            .boxed(),
        LogFormat::Json => fmt.json().flatten_event(true).boxed(),
    };
    let _ = tracing_subscriber::registry()
        .with(filter)
        .with(fmt)
        .with(McapEvents)
        .try_init();
}

/// Puts every warning and error into [`rtexpo_log::events`]: the process's MCAP log carries
/// them as `foxglove.Log` (restarts, misses, drops, resends, refused inputs).
struct McapEvents;

impl<S: tracing::Subscriber> tracing_subscriber::Layer<S> for McapEvents {
    fn on_event(&self, event: &tracing::Event<'_>, _: tracing_subscriber::layer::Context<'_, S>) {
        use rtexpo_log::foxglove::log::Level;
        let meta = event.metadata();
        let level = match *meta.level() {
            tracing::Level::ERROR => Level::Error,
            tracing::Level::WARN => Level::Warning,
            _ => return,
        };
        let mut text = Text::default();
        event.record(&mut text);
        rtexpo_log::events::push(rtexpo_log::events::Event {
            time_ns: rtexpo_log::now_ns(),
            level,
            message: text.0,
            file: meta.file().unwrap_or_default().to_string(),
            line: meta.line().unwrap_or(0),
        });
    }
}

/// An event's message, then its fields as `name=value`.
#[derive(Default)]
struct Text(String);

impl tracing::field::Visit for Text {
    fn record_debug(&mut self, field: &tracing::field::Field, value: &dyn std::fmt::Debug) {
        use std::fmt::Write;
        if field.name() == "message" {
            let rest = std::mem::take(&mut self.0);
            let _ = write!(self.0, "{value:?}{rest}");
        } else {
            let _ = write!(self.0, " {}={value:?}", field.name());
        }
    }
    fn record_str(&mut self, field: &tracing::field::Field, value: &str) {
        use std::fmt::Write;
        if field.name() == "message" {
            let rest = std::mem::take(&mut self.0);
            let _ = write!(self.0, "{value}{rest}");
        } else {
            let _ = write!(self.0, " {}={value}", field.name());
        }
    }
}

/// How a binary ends: success, or its error as one line on stderr (`error: ...`, or
/// `<process>: error: ...` for a process; in JSON, one error event) and exit code 1.
pub fn exit_code(
    process: Option<&str>,
    format: LogFormat,
    result: Result<()>,
) -> std::process::ExitCode {
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            let message = format!("{e:#}").replace('\n', " ");
            match format {
                LogFormat::Human => match process {
                    Some(name) => eprintln!("{name}: error: {message}"),
                    None => eprintln!("error: {message}"),
                },
                LogFormat::Json => tracing::error!(error = %message, "exiting"),
            }
            std::process::ExitCode::FAILURE
        }
    }
}

/// The body of every process `main`: the compute pool limited ([`rtexpo_nets::device`]),
/// events through [`init_tracing`], an error as one line ([`exit_code`]).
pub fn process_main(
    name: &str,
    log: LogArgs,
    run: impl FnOnce() -> Result<()>,
) -> std::process::ExitCode {
    rtexpo_nets::device::limit_threads();
    init_tracing(log.log_format);
    exit_code(Some(name), log.log_format, run())
}

/// The path of the binary `name` (`rtexpo`, `rtexpo-actor`, `rtexpo-learner`,
/// `rtexpo-inference-server`), which the workspace builds next to the running one.
pub fn sibling_binary(name: &str) -> Result<PathBuf> {
    let exe = std::env::current_exe().context("locating the running binary")?;
    let path = exe.with_file_name(name);
    anyhow::ensure!(
        path.exists(),
        "{} not found next to {}: build the workspace (make build)",
        path.display(),
        exe.display()
    );
    Ok(path)
}

/// Starts the sibling binary `bin` with `args`; its stdout is discarded, its stderr goes to
/// `stderr`.
pub fn spawn_binary(
    bin: &str,
    args: &[String],
    stderr: std::process::Stdio,
) -> Result<std::process::Child> {
    std::process::Command::new(sibling_binary(bin)?)
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(stderr)
        .spawn()
        .with_context(|| format!("starting {bin}"))
}
