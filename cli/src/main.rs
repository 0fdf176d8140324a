//! `rtexpo`: the user command line.

mod bench;
mod bench_bridge;
mod bench_learn;
mod bench_scale;
mod bench_system;
mod demos;
mod eval;
mod expert;
mod fault;
mod inspect;
mod oracle;
mod pretrain;
mod render;
mod report;
mod rollout;
mod supervise;
mod train;

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use rtexpo_process::{LogArgs, exit_code, init_tracing};

#[derive(Parser)]
#[command(
    name = "rtexpo",
    version,
    about = "Real-Time EXPO-FT: RL fine-tuning of real-time chunk policies"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    #[command(flatten)]
    output: LogArgs,
}

// parsed once at start: the size of the largest variant's arguments does not matter
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand)]
enum Command {
    /// Record scripted demonstrations into an MCAP file.
    Demos(demos::Args),
    /// Pretrain the flow base policy on demonstrations (prefix-conditioned BC).
    Pretrain(pretrain::Args),
    /// Evaluate a checkpoint under the chunk-delay condition.
    Eval(eval::Args),
    /// Run a per-step policy (zero, random, constant, demo) on a task, optionally on delayed
    /// observations.
    Rollout(rollout::Args),
    /// Train an RL expert on a task by PPO (its mean action is a demonstrator).
    Expert(expert::Args),
    /// Draw a filmstrip PNG of one Kinetix episode (demonstrator or base policy).
    Render(render::Args),
    /// How well critics rank a chunk's base candidates against the outcomes they lead to
    /// (each candidate executed, the episode finished by the base policy).
    Oracle(oracle::Args),
    /// Fine-tune online with Real-Time EXPO-FT: launches the learner, the inference server and
    /// the actors, shows progress, prints the evaluation table.
    Train(train::Args),
    /// The fault-injection latency tests: short supervised training runs, one fault each
    /// (latency, jitter, a stalled server, dropped responses, killed processes, corrupt
    /// weights, a NaN observation), with the recovery, deadline and transition counts.
    Fault(fault::Args),
    /// Remove what is left of a run's iceoryx2 domain once its processes have exited (the
    /// launcher and the tests do this themselves; for runs started by hand).
    RemoveDomain {
        /// The run's `--ipc-domain`.
        domain: String,
    },
    /// What MCAP logs hold: summary, latency, episodes, export, plot, recover.
    #[command(subcommand)]
    Inspect(inspect::Command),
    /// Benchmarks that print tables.
    #[command(subcommand)]
    Bench(bench::Command),
}

fn main() -> ExitCode {
    rtexpo_nets::device::limit_threads();
    let cli = Cli::parse();
    init_tracing(cli.output.log_format);
    let result = match cli.command {
        Command::Demos(args) => demos::run(args),
        Command::Pretrain(args) => pretrain::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Rollout(args) => rollout::run(args),
        Command::Train(args) => train::run(args),
        Command::Fault(args) => fault::run(args),
        Command::Oracle(args) => oracle::run(args),
        Command::Render(args) => render::run(args),
        Command::Expert(args) => expert::run(args),
        Command::Bench(cmd) => bench::run(cmd),
        Command::Inspect(cmd) => inspect::run(cmd),
        Command::RemoveDomain { domain } => rtexpo_ipc::remove_domain(&domain)
            .map(|r| tracing::info!(%domain, removed = ?r, "domain removed"))
            .map_err(Into::into),
    };
    exit_code(None, cli.output.log_format, result)
}
