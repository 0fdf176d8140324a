//! The actor's command line.

use std::path::PathBuf;

use clap::Parser;
use rtexpo_config::Latency;
use rtexpo_process::{ActorFaults, LogArgs, RunArgs};

#[derive(Parser, Debug)]
#[command(
    name = "rtexpo-actor",
    version,
    about = "An actor of Real-Time EXPO-FT"
)]
pub struct Args {
    #[command(flatten)]
    pub run: RunArgs,
    #[command(flatten)]
    pub output: LogArgs,
    /// Actor index (sender id, seeds).
    #[arg(long, default_value_t = 0)]
    pub index: u32,
    /// Inference servers of the run: this actor asks server `index mod servers` and moves to
    /// another while that one is gone.
    #[arg(long, default_value_t = 1)]
    pub servers: usize,
    /// Env steps this actor trains for (default: the config's rl.env_steps).
    #[arg(long)]
    pub env_steps: Option<u64>,
    /// Evaluate every this many env steps (default: rl.eval_every; 0: only at the end).
    #[arg(long)]
    pub eval_every: Option<u64>,
    /// Episodes per intermediate evaluation (default: rl.eval_episodes).
    #[arg(long)]
    pub eval_episodes: Option<usize>,
    /// Episodes of the final evaluation (default: rl.final_eval_episodes).
    #[arg(long)]
    pub final_eval_episodes: Option<usize>,
    /// chunk-delay (lock-step on the paper's timeline) or wall-clock (the control loop on the
    /// monotonic clock).
    #[arg(long, default_value = "chunk-delay")]
    pub latency: Latency,
    /// Delay d in control steps (default: the config's chunk.delay). In wall-clock mode the
    /// delay used for a request is max(this, floor(latency x f) + 1) with the measured latency.
    #[arg(long)]
    pub delay: Option<usize>,
    /// Wall-clock mode: extra latency added to every chunk (a response is used no earlier than
    /// this long after its request).
    #[arg(long, default_value_t = 0.0)]
    pub inject_latency_ms: f64,
    /// Wall-clock mode: run for this long instead of an env-step budget (no training episodes
    /// limit, no evaluation).
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// Base candidates per chunk (default: the config's rl.candidates).
    #[arg(long)]
    pub candidates: Option<usize>,
    /// Wall-clock mode: do not ask for real-time (SCHED_FIFO) priority nor for a bound on the
    /// CPUs' wake-up latency (PM QoS, `/dev/cpu_dma_latency`).
    #[arg(long)]
    pub no_realtime: bool,
    /// Do not send transitions (pure evaluation / latency runs).
    #[arg(long)]
    pub no_train: bool,
    /// Write a summary JSON line to this file at the end.
    #[arg(long)]
    pub summary: Option<PathBuf>,
    /// Do not log the robot scene at every control step (`/actor<i>/scene`).
    #[arg(long)]
    pub no_scene: bool,
    /// Most transitions kept unacknowledged by the learner; one more is an error (the actor
    /// stops with a line naming this limit).
    #[arg(long, default_value_t = 50_000)]
    pub max_unacked: usize,
    /// Send unacknowledged transitions again when the learner has acknowledged nothing for
    /// this long (a new learner incarnation gets them at once).
    #[arg(long, default_value_t = 30.0)]
    pub resend_after_s: f64,
    /// Chunk-delay mode: how long an episode end waits for the learner's update calls before
    /// going on with the last weights (counted as a learner timeout).
    #[arg(long, default_value_t = 60.0)]
    pub learner_timeout_s: f64,
    #[command(flatten)]
    pub faults: ActorFaults,
}
