//! The IPC thread: every iceoryx2 port of the bridge lives here (ports are not `Send`). It waits
//! on all its receiving ports and its bell at once, forwards what local processes sent
//! (exported services) to the network task, and republishes what came over the network
//! (imported services) with the original headers. It ends `linger` after it saw a Shutdown
//! (local or imported, so the message reaches the other side and the local processes first),
//! or when `stop` is set.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use rtexpo_ipc::{
    BellRinger, ControlCommand, ControlPublisher, ControlSubscriber, Ipc, RecordPublisher,
    RecordSubscriber, Wakeable, WeightsPublisher, WeightsSubscriber, names, wait_any,
};
use tokio::sync::mpsc::UnboundedSender;
use tracing::{info, warn};

use crate::chunk::{Answerer, Asker};
use crate::counters::Counters;
use crate::link::{Inbound, Outbound, Topic};
use crate::plan::{ChunkSide, Plan, Way};
use crate::wire;

/// A weights channel this host imports: republished locally with history (late joiners get
/// it through `serve`), the publisher made at the first blob, sized to it.
struct ImportedWeights {
    channel: &'static str,
    publisher: Option<WeightsPublisher>,
    last_version: Option<u64>,
}

/// Everything the IPC thread needs from its caller.
pub struct LocalArgs {
    pub ipc: Ipc,
    pub plan: Plan,
    pub inbound: Receiver<Inbound>,
    pub outbound: UnboundedSender<Outbound>,
    pub counters: Arc<Counters>,
    pub stop: Arc<AtomicBool>,
    pub linger: Duration,
    /// Inference servers of the run (chunk services `chunk/<k>`).
    pub servers: usize,
}

fn refused(counters: &Counters, service: &str, reason: impl std::fmt::Display) {
    warn!(service, %reason, "refused a malformed message from the network");
    counters.refused(service);
}

/// Runs the IPC thread; sends the bell's ringer on `ringer` once its ports are open.
pub fn run(a: LocalArgs, ringer: SyncSender<BellRinger>) -> Result<()> {
    let LocalArgs {
        ipc,
        plan,
        inbound,
        outbound: out,
        counters,
        stop,
        linger,
        servers,
    } = a;
    let c = &*counters;
    let bell = ipc.bell().context("the bridge's bell")?;
    let mut transitions_in: Option<RecordSubscriber> = None;
    let mut transitions_out: Option<RecordPublisher> = None;
    match plan.transitions {
        Way::Export => transitions_in = Some(ipc.record_subscriber(names::TRANSITIONS)?),
        Way::Import => transitions_out = Some(ipc.record_publisher(names::TRANSITIONS)?),
        Way::Off => {}
    }
    let mut weights_in: Vec<(&'static str, WeightsSubscriber)> = Vec::new();
    let mut weights_out: Vec<ImportedWeights> = Vec::new();
    for w in &plan.weights {
        match w.way {
            Way::Export => weights_in.push((w.channel, ipc.weights_subscriber(w.channel)?)),
            Way::Import => weights_out.push(ImportedWeights {
                channel: w.channel,
                publisher: None,
                last_version: None,
            }),
            Way::Off => {}
        }
    }
    let mut control_in: ControlSubscriber = ipc.control_subscriber()?;
    let mut control_out: ControlPublisher = ipc.control_publisher()?;
    let mut acks_in: Option<ControlSubscriber> = None;
    let mut acks_out: Option<ControlPublisher> = None;
    match plan.acks {
        Way::Export => acks_in = Some(ipc.control_subscriber_on(names::ACKS)?),
        Way::Import => acks_out = Some(ipc.control_publisher_on(names::ACKS)?),
        Way::Off => {}
    }
    let mut asker = match plan.chunk {
        ChunkSide::Ask => Some(Asker::new(&ipc, servers)?),
        _ => None,
    };
    let mut answerer = match plan.chunk {
        ChunkSide::Answer => Some(Answerer::new(&ipc, servers)),
        _ => None,
    };
    let limits = ipc.limits().clone();
    let _ = ringer.send(bell.ringer());
    info!(?plan, "bridge ports open");

    let mut shutdown_at: Option<Instant> = None;
    loop {
        if stop.load(Ordering::SeqCst) || shutdown_at.is_some_and(|t| t.elapsed() >= linger) {
            break;
        }
        {
            let mut ports: Vec<&dyn Wakeable> = vec![&bell, &control_in];
            if let Some(s) = &transitions_in {
                ports.push(s);
            }
            for (_, s) in &weights_in {
                ports.push(s);
            }
            if let Some(s) = &acks_in {
                ports.push(s);
            }
            if let Some(a) = &asker {
                ports.extend(a.ports());
            }
            if let Some(a) = &answerer {
                ports.extend(a.ports());
            }
            wait_any(&ports, Duration::from_millis(100))?;
        }
        bell.take();

        // network -> local
        while let Ok(m) = inbound.try_recv() {
            match m {
                Inbound::Put {
                    topic: Topic::Transitions,
                    bytes,
                } => match wire::decode_record(&bytes, limits.record_max_floats) {
                    Ok((h, data)) => {
                        match transitions_out.as_mut().map(|p| p.send_raw(h, &[&data])) {
                            Some(Ok(())) => c.imported(names::TRANSITIONS),
                            Some(Err(e)) => refused(c, names::TRANSITIONS, e),
                            None => c.ignored(names::TRANSITIONS),
                        }
                    }
                    Err(r) => refused(c, names::TRANSITIONS, r),
                },
                Inbound::Put { topic, bytes } => {
                    let name = topic.name();
                    let m = match wire::decode_control(&bytes) {
                        Ok(m) => m,
                        Err(r) => {
                            refused(c, name, r);
                            continue;
                        }
                    };
                    let publisher = match topic {
                        Topic::Control if plan.imports_control(m.sender().role()) => {
                            Some(&mut control_out)
                        }
                        Topic::Control => None,
                        _ => acks_out.as_mut(),
                    };
                    let Some(p) = publisher else {
                        c.ignored(name);
                        continue;
                    };
                    match p.send_raw(m) {
                        Ok(()) => c.imported(name),
                        Err(e) => refused(c, name, e),
                    }
                    if m.command() == Some(ControlCommand::Shutdown) && shutdown_at.is_none() {
                        info!("shutdown from the network; passed on");
                        shutdown_at = Some(Instant::now());
                    }
                }
                Inbound::Weights { channel, bytes } => {
                    let Some(w) = weights_out.iter_mut().find(|w| w.channel == channel) else {
                        continue;
                    };
                    let service = format!("{}/{channel}", names::WEIGHTS);
                    let (h, at) = match wire::decode_weights(&bytes, limits.weights_max_bytes) {
                        Ok(r) => r,
                        Err(r) => {
                            refused(c, &service, r);
                            continue;
                        }
                    };
                    let version = h.msg.policy_version;
                    if w.last_version.is_some_and(|v| version <= v) {
                        c.ignored(&service); // the latest value fetched and also published
                        continue;
                    }
                    let blob = &bytes[at..];
                    if w.publisher
                        .as_ref()
                        .is_none_or(|p| p.capacity() < blob.len())
                    {
                        let capacity = (blob.len() * 5 / 4 + 4096).min(limits.weights_max_bytes);
                        w.publisher = None;
                        w.publisher = Some(ipc.weights_publisher(channel, capacity)?);
                    }
                    let p = w.publisher.as_mut().expect("made above");
                    match p.send_raw(h, blob) {
                        Ok(()) => {
                            w.last_version = Some(version);
                            c.imported(&service);
                            info!(
                                channel,
                                version,
                                bytes = blob.len(),
                                "weights from the network"
                            );
                        }
                        Err(e) => refused(c, &service, e),
                    }
                }
                Inbound::ChunkQuery { server, id, bytes } => {
                    if let Some(a) = &mut answerer {
                        a.query(server, id, &bytes, &out, c);
                    }
                }
                Inbound::ChunkReply { id, reply } => {
                    if let Some(a) = &mut asker {
                        a.reply(id, reply, c);
                    }
                }
            }
        }

        // local -> network
        if let Some(s) = &mut transitions_in {
            loop {
                match s.try_recv_with(|r| wire::encode_record(r.header, r.data)) {
                    Ok(Some(bytes)) => {
                        c.exported(names::TRANSITIONS);
                        let _ = out.send(Outbound::Put {
                            topic: Topic::Transitions,
                            bytes,
                        });
                    }
                    Ok(None) => break,
                    Err(e) if e.is_invalid_message() => c.refused(names::TRANSITIONS),
                    Err(e) => return Err(e.into()),
                }
            }
        }
        for (channel, s) in &mut weights_in {
            match s.try_recv_with(|h, b| (h.msg.policy_version, wire::encode_weights(h, b))) {
                Ok(Some((version, bytes))) => {
                    c.exported(&format!("{}/{channel}", names::WEIGHTS));
                    info!(channel = *channel, version, "weights to the network");
                    let _ = out.send(Outbound::Weights { channel, bytes });
                }
                Ok(None) => {}
                Err(e) if e.is_invalid_message() => {
                    c.refused(&format!("{}/{channel}", names::WEIGHTS))
                }
                Err(e) => return Err(e.into()),
            }
        }
        loop {
            match control_in.try_recv() {
                Ok(Some(m)) => {
                    if m.command() == Some(ControlCommand::Shutdown) && shutdown_at.is_none() {
                        info!("shutdown; the bridge stops after passing it on");
                        shutdown_at = Some(Instant::now());
                    }
                    if plan.exports_control(m.sender().role()) {
                        c.exported(names::CONTROL);
                        let _ = out.send(Outbound::Put {
                            topic: Topic::Control,
                            bytes: wire::encode_control(&m),
                        });
                    }
                }
                Ok(None) => break,
                Err(e) if e.is_invalid_message() => c.refused(names::CONTROL),
                Err(e) => return Err(e.into()),
            }
        }
        if let Some(s) = &mut acks_in {
            loop {
                match s.try_recv() {
                    Ok(Some(m)) => {
                        c.exported(names::ACKS);
                        let _ = out.send(Outbound::Put {
                            topic: Topic::Acks,
                            bytes: wire::encode_control(&m),
                        });
                    }
                    Ok(None) => break,
                    Err(e) if e.is_invalid_message() => c.refused(names::ACKS),
                    Err(e) => return Err(e.into()),
                }
            }
        }
        if let Some(a) = &mut asker {
            a.poll(&out, c);
        }
        if let Some(a) = &mut answerer {
            a.poll(&out, c);
        }
        for w in &weights_out {
            if let Some(p) = &w.publisher {
                p.serve()?;
            }
        }
    }
    if let Some(s) = &transitions_in
        && s.lost() > 0
    {
        warn!(
            lost = s.lost(),
            "transitions overwritten before the bridge read them (the actors resend them)"
        );
    }
    Ok(())
}
