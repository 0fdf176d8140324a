//! What an actor reports: evaluation results (to its log and the control service) and its
//! summary line (`--summary FILE`).

use anyhow::{Result, anyhow};
use rtexpo_ipc::ControlCommand;
use rtexpo_log::stats::percentile;
use tracing::info;

use crate::actor::Actor;
use crate::args::Args;

/// An evaluation's result, to the log and to the control service (`Eval`).
pub(crate) fn report_eval(actor: &mut Actor, ok: usize, episodes: usize) -> Result<()> {
    let v = actor.version();
    info!(
        env_steps = actor.env_steps,
        weights = v,
        successes = ok,
        episodes,
        "evaluation"
    );
    if let Some(log) = &mut actor.log {
        log.scalar(
            "eval_success_rate",
            ok as f64 / episodes as f64,
            actor.env_steps,
        )?;
        log.flush()?;
    }
    actor.announce.send(
        ControlCommand::Eval,
        actor.env_steps,
        ok as f64,
        episodes as u32,
        v,
    )?;
    Ok(())
}

/// The actor's numbers as one JSON line (`--summary FILE`).
pub(crate) fn write_summary(
    actor: &Actor,
    args: &Args,
    extra: Option<serde_json::Value>,
) -> Result<()> {
    let Some(path) = &args.summary else {
        return Ok(());
    };
    let mut v = serde_json::json!({
        "actor": args.index,
        "env_steps": actor.env_steps,
        "chunks": actor.chunks,
        "transitions_sent": actor.sent,
        "incarnation": actor.transitions.incarnation(),
        "transitions_published": actor.transitions.sent(),
        "transitions_acked": actor.outbox.acked(),
        "transitions_unacked": actor.outbox.len(),
        "transitions_resent": actor.outbox.resent,
        "degraded": actor.degraded(),
        "edited_wins": actor.edited_wins,
        "weights_version": actor.version(),
        "selection_ms_p50": percentile(&actor.selection_ms, 0.5),
        "selection_ms_p99": percentile(&actor.selection_ms, 0.99),
        "rtt_ms_p50": percentile(&actor.rtt_ms, 0.5),
        "rtt_ms_p99": percentile(&actor.rtt_ms, 0.99),
        "rtt_minus_model_us_p50": percentile(&actor.rtt_minus_model_us, 0.5),
        "rtt_minus_model_us_p99": percentile(&actor.rtt_minus_model_us, 0.99),
    });
    if let (Some(extra), Some(map)) = (extra, v.as_object_mut())
        && let Some(e) = extra.as_object()
    {
        for (k, x) in e {
            map.insert(k.clone(), x.clone());
        }
    }
    std::fs::write(path, format!("{v}\n")).map_err(|e| anyhow!("{}: {e}", path.display()))?;
    Ok(())
}
