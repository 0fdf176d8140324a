//! The chunk-delay latency condition: training episodes on the paper's lock-step timeline, the
//! sync with the learner at episode ends, and evaluation episodes.

use anyhow::Result;
use rtexpo_ipc::ControlCommand;
use rtexpo_log::EpisodeEnd;
use rtexpo_rollout::{ChunkDelay, ChunkSource, NextChunk, run_episode};
use rtexpo_tasks::{Observation, Step, Task};
use tracing::info;

use crate::actor::{Actor, Stopped};
use crate::args::Args;
use crate::summary::{report_eval, write_summary};

/// Runs one chunk-delay episode through the shared timeline.
pub(crate) fn episode(
    actor: &mut Actor,
    task: &mut dyn Task,
    timing: ChunkDelay,
    seed: u64,
    id: u64,
) -> Result<rtexpo_rollout::EpisodeOutcome> {
    struct Start<'a> {
        actor: &'a mut Actor,
        id: u64,
        first: bool,
    }
    // reset the builder with the episode's first observation through a thin wrapper
    impl ChunkSource for Start<'_> {
        fn request(&mut self, next: &NextChunk) -> Result<()> {
            if self.first {
                // A request of the previous episode may still be in flight: drop it.
                self.actor.client.cancel_all();
                self.actor.builder.reset(self.id, next.obs);
                self.first = false;
            }
            self.actor.request(next)
        }
        fn take(&mut self, latest: &Observation) -> Result<Vec<f32>> {
            self.actor.take(latest)
        }
        fn observe(&mut self, action: &[f32], step: &Step) {
            self.actor.observe(action, step)
        }
        fn wants_scene(&self) -> bool {
            self.actor.log_scene && self.actor.log.is_some()
        }
        fn scene(&mut self, primitives: Vec<rtexpo_tasks::scene::Primitive>) {
            self.actor.log_scene(&primitives);
        }
    }
    let h = actor.dims.horizon;
    let mut src = Start {
        actor,
        id,
        first: true,
    };
    run_episode(task, &mut src, timing, h, seed)
}

pub(crate) fn train_chunk_delay(
    actor: &mut Actor,
    task: &mut dyn Task,
    timing: ChunkDelay,
    args: &Args,
    config: &rtexpo_config::TaskConfig,
) -> Result<()> {
    let rl = &config.rl;
    let budget = args.env_steps.unwrap_or(rl.env_steps);
    let eval_every = args.eval_every.unwrap_or(rl.eval_every);
    let eval_episodes = args.eval_episodes.unwrap_or(rl.eval_episodes);
    let final_eval = args.final_eval_episodes.unwrap_or(rl.final_eval_episodes);
    let seed0 = rl.train_seed + 1_000_000 * args.index as u64;
    let mut next_eval = if eval_every > 0 { eval_every } else { u64::MAX };
    let mut id = 0u64;
    let mut sent_at_last_end = 0u64;
    let mut successes = 0u64;
    let train_start_ns = rtexpo_ipc::now_ns();
    let train_start_cpu_ns = rtexpo_ipc::process_cpu_ns();
    while actor.env_steps < budget {
        if actor.stopping() {
            return Err(Stopped.into());
        }
        let outcome = episode(actor, task, timing, seed0 + id, id)?;
        successes += outcome.success as u64;
        let end = EpisodeEnd {
            episode: id,
            seed: outcome.seed,
            length: outcome.length as u32,
            episode_return: outcome.episode_return,
            success: outcome.success,
            actor_id: args.index,
        };
        if let Some(log) = &mut actor.log {
            log.episode(&end)?;
            log.flush()?;
        }
        let v = actor.version();
        actor.announce.send(
            ControlCommand::EpisodeEnd,
            actor.env_steps,
            outcome.episode_return as f64,
            outcome.success as u32,
            v,
        )?;
        id += 1;
        // The learner runs the update calls this episode made due before we go on (it is at
        // most one episode behind).
        if actor.train_enabled {
            actor.wait_for_learner(sent_at_last_end.saturating_sub(rl.sync_slack))?;
            sent_at_last_end = actor.sent;
        }
        actor.refresh_weights()?;
        if actor.env_steps >= next_eval && actor.env_steps < budget {
            evaluate(actor, task, timing, config, eval_episodes)?;
            next_eval += eval_every;
        }
    }
    let train_end_ns = rtexpo_ipc::now_ns();
    let train_cpu_s = (rtexpo_ipc::process_cpu_ns() - train_start_cpu_ns) as f64 * 1e-9;
    info!(
        actor = args.index,
        episodes = id,
        successes,
        env_steps = actor.env_steps,
        transitions_sent = actor.sent,
        "training done"
    );
    evaluate(actor, task, timing, config, final_eval)?;
    // Done only once the learner has stored every transition (nothing left only here).
    actor.flush_outbox(actor.learner_timeout);
    let v = actor.version();
    actor
        .announce
        .send(ControlCommand::ActorDone, actor.env_steps, 0.0, 0, v)?;
    // The training phase on the host's monotonic clock: the actors' phases together give the
    // run's collection rate (`rtexpo bench scale`).
    let phase = serde_json::json!({
        "train_start_ns": train_start_ns,
        "train_end_ns": train_end_ns,
        "train_cpu_s": train_cpu_s,
    });
    write_summary(actor, args, Some(phase))?;
    Ok(())
}

/// Evaluation episodes (seeds `eval.seed ..`): the full execution-time system, no transitions.
fn evaluate(
    actor: &mut Actor,
    task: &mut dyn Task,
    timing: ChunkDelay,
    config: &rtexpo_config::TaskConfig,
    episodes: usize,
) -> Result<()> {
    if episodes == 0 {
        return Ok(());
    }
    actor.training = false;
    let mut ok = 0;
    for i in 0..episodes {
        let out = episode(
            actor,
            task,
            timing,
            config.eval.seed + i as u64,
            u64::MAX - i as u64,
        );
        match out {
            Ok(o) => ok += o.success as usize,
            Err(e) => {
                actor.training = true;
                return Err(e);
            }
        }
    }
    actor.training = true;
    report_eval(actor, ok, episodes)
}
