//! The Zenoh side (tokio): one session, every key expression declared once at start.
//!
//! * Exported topics: a publisher each (reliable; transitions, control and acks block rather
//!   than drop under congestion; control, acks and chunks are sent express, unbatched).
//! * Exported weights: a publisher and a queryable on the same key that answers with the latest
//!   blob, so a host that joins late gets the current version.
//! * Imported topics and weights: subscribers that take only remote publications (a bridge never
//!   hears itself); an imported weights channel also asks the queryable for the latest value,
//!   once a second until it has one.
//! * Chunks: a querier (actor host) or a queryable (server host), see [`crate::chunk`].

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{Result, anyhow};
use rtexpo_ipc::ChunkStatus;
use tokio::sync::mpsc::UnboundedReceiver;
use tracing::{info, warn};
use zenoh::Session;
use zenoh::Wait;
use zenoh::qos::CongestionControl;
use zenoh::query::{ConsolidationMode, Query};
use zenoh::sample::Locality;

use crate::link::{Deliver, Inbound, Keys, Outbound, Topic};
use crate::plan::{ChunkSide, Plan, Way};

/// How long an actor host waits for a chunk reply before answering `Unavailable`.
pub const CHUNK_TIMEOUT: Duration = Duration::from_secs(5);

fn zerr(what: String) -> impl FnOnce(zenoh::Error) -> anyhow::Error {
    move |e| anyhow!("{what}: {e}")
}

/// The Zenoh configuration: the file if given (json5), else the defaults with multicast
/// scouting off; `listen` and `connect` endpoints added.
pub fn config(
    file: Option<&std::path::Path>,
    listen: &[String],
    connect: &[String],
) -> Result<zenoh::Config> {
    let mut c = match file {
        Some(f) => zenoh::Config::from_file(f)
            .map_err(|e| anyhow!("zenoh configuration {}: {e}", f.display()))?,
        None => {
            let mut c = zenoh::Config::default();
            c.insert_json5("scouting/multicast/enabled", "false")
                .map_err(|e| anyhow!("zenoh configuration: {e}"))?;
            c
        }
    };
    for (key, eps) in [("listen/endpoints", listen), ("connect/endpoints", connect)] {
        if !eps.is_empty() {
            let json = serde_json::to_string(eps)?;
            c.insert_json5(key, &json)
                .map_err(|e| anyhow!("zenoh configuration {key} = {json}: {e}"))?;
        }
    }
    Ok(c)
}

/// Runs the network side until the IPC thread drops its end of `outbound`.
pub async fn run(
    session: Session,
    keys: Keys,
    plan: Plan,
    mut outbound: UnboundedReceiver<Outbound>,
    deliver: Deliver,
    servers: usize,
) -> Result<()> {
    let (query_tx, mut query_rx) = tokio::sync::mpsc::unbounded_channel::<(usize, Query)>();
    // Exported topics.
    let mut publishers = HashMap::new();
    for (topic, way) in [
        (Topic::Transitions, plan.transitions),
        (Topic::Control, Way::Export),
        (Topic::Acks, plan.acks),
    ] {
        if way == Way::Export {
            let key = keys.topic(topic);
            let p = session
                .declare_publisher(key.clone())
                .congestion_control(CongestionControl::Block)
                .express(topic != Topic::Transitions)
                .await
                .map_err(zerr(format!("publisher on {key}")))?;
            publishers.insert(topic, p);
        }
    }
    // Exported weights: the latest blob of each channel, for late joiners.
    let mut weights_pub = HashMap::new();
    let mut latest: HashMap<&'static str, Arc<Mutex<Option<Vec<u8>>>>> = HashMap::new();
    let mut queryables = Vec::new();
    for w in plan.weights.iter().filter(|w| w.way == Way::Export) {
        let key = keys.weights(w.channel);
        let p = session
            .declare_publisher(key.clone())
            .congestion_control(CongestionControl::Block)
            .await
            .map_err(zerr(format!("publisher on {key}")))?;
        weights_pub.insert(w.channel, p);
        let slot = Arc::new(Mutex::new(None::<Vec<u8>>));
        latest.insert(w.channel, slot.clone());
        let q = session
            .declare_queryable(key.clone())
            .callback(move |query: Query| {
                let blob = slot.lock().expect("latest weights").clone();
                if let Some(b) = blob
                    && let Err(e) = query.reply(query.key_expr().clone(), b).wait()
                {
                    warn!(error = %e, "latest weights not sent to a joining host");
                }
            })
            .await
            .map_err(zerr(format!("queryable on {key}")))?;
        queryables.push(q);
    }
    // Imported topics and weights.
    let mut subscribers = Vec::new();
    for (topic, way) in [
        (Topic::Transitions, plan.transitions),
        (Topic::Control, Way::Import),
        (Topic::Acks, plan.acks),
    ] {
        if way == Way::Import {
            let key = keys.topic(topic);
            let d = deliver.clone();
            let s = session
                .declare_subscriber(key.clone())
                .allowed_origin(Locality::Remote)
                .callback(move |s| {
                    d.send(Inbound::Put {
                        topic,
                        bytes: s.payload().to_bytes().into_owned(),
                    })
                })
                .await
                .map_err(zerr(format!("subscriber on {key}")))?;
            subscribers.push(s);
        }
    }
    for w in plan.weights.iter().filter(|w| w.way == Way::Import) {
        let (key, channel) = (keys.weights(w.channel), w.channel);
        let d = deliver.clone();
        let s = session
            .declare_subscriber(key.clone())
            .allowed_origin(Locality::Remote)
            .callback(move |s| {
                d.send(Inbound::Weights {
                    channel,
                    bytes: s.payload().to_bytes().into_owned(),
                })
            })
            .await
            .map_err(zerr(format!("subscriber on {key}")))?;
        subscribers.push(s);
        let (session, d) = (session.clone(), deliver.clone());
        tokio::spawn(async move {
            // the latest value, once: a host that joins late does not wait for the next version
            loop {
                let mut got = false;
                if let Ok(replies) = session.get(key.clone()).await {
                    while let Ok(r) = replies.recv_async().await {
                        if let Ok(s) = r.result() {
                            got = true;
                            d.send(Inbound::Weights {
                                channel,
                                bytes: s.payload().to_bytes().into_owned(),
                            });
                        }
                    }
                }
                if got {
                    info!(channel, "latest weights fetched");
                    return;
                }
                tokio::time::sleep(Duration::from_secs(1)).await;
            }
        });
    }
    // Chunks: a querier or a queryable per inference server.
    let mut queriers = Vec::new();
    let mut chunk_queries = Vec::new();
    for k in 0..servers {
        let key = keys.chunk(k);
        match plan.chunk {
            ChunkSide::Ask => queriers.push(Arc::new(
                session
                    .declare_querier(key.clone())
                    .consolidation(ConsolidationMode::None)
                    .timeout(CHUNK_TIMEOUT)
                    .express(true)
                    .await
                    .map_err(zerr(format!("querier on {key}")))?,
            )),
            ChunkSide::Answer => {
                let tx = query_tx.clone();
                chunk_queries.push(
                    session
                        .declare_queryable(key.clone())
                        .callback(move |q| {
                            let _ = tx.send((k, q));
                        })
                        .await
                        .map_err(zerr(format!("queryable on {key}")))?,
                );
            }
            ChunkSide::Off => {}
        }
    }
    drop(query_tx);
    info!(namespace = %keys.topic(Topic::Control), "zenoh side ready");

    let mut asked: HashMap<u64, Query> = HashMap::new();
    let mut next_query = 0u64;
    loop {
        tokio::select! {
            m = outbound.recv() => {
                let Some(m) = m else { break };
                match m {
                    Outbound::Put { topic, bytes } => {
                        if let Some(p) = publishers.get(&topic)
                            && let Err(e) = p.put(bytes).await
                        {
                            warn!(topic = topic.name(), error = %e, "not sent");
                        }
                    }
                    Outbound::Weights { channel, bytes } => {
                        if let Some(slot) = latest.get(channel) {
                            *slot.lock().expect("latest weights") = Some(bytes.clone());
                        }
                        if let Some(p) = weights_pub.get(channel)
                            && let Err(e) = p.put(bytes).await
                        {
                            warn!(channel, error = %e, "weights not sent");
                        }
                    }
                    Outbound::ChunkAsk { server, id, bytes } => {
                        if let Some(q) = queriers.get(server) {
                            tokio::spawn(ask(q.clone(), id, bytes, deliver.clone()));
                        }
                    }
                    Outbound::ChunkAnswer { id, bytes } => {
                        if let Some(q) = asked.remove(&id)
                            && let Err(e) = q.reply(q.key_expr().clone(), bytes).express(true).await
                        {
                            warn!(error = %e, "chunk reply not sent");
                        }
                    }
                }
            }
            Some((server, q)) = query_rx.recv() => {
                next_query += 1;
                let bytes = q.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
                asked.insert(next_query, q);
                deliver.send(Inbound::ChunkQuery { server, id: next_query, bytes });
            }
        }
    }
    drop((
        subscribers,
        queryables,
        chunk_queries,
        publishers,
        weights_pub,
    ));
    session
        .close()
        .await
        .map_err(zerr("closing the zenoh session".into()))?;
    Ok(())
}

/// One chunk request over the network; its reply (or why there is none) goes to the IPC thread.
async fn ask(querier: Arc<zenoh::query::Querier<'static>>, id: u64, bytes: Vec<u8>, d: Deliver) {
    let reply = match querier.get().payload(bytes).await {
        Ok(replies) => match replies.recv_async().await {
            Ok(r) => match r.result() {
                Ok(s) => Ok(s.payload().to_bytes().into_owned()),
                Err(_) => Err(ChunkStatus::ServerError),
            },
            // no server host answered in time
            Err(_) => Err(ChunkStatus::Unavailable),
        },
        Err(_) => Err(ChunkStatus::Unavailable),
    };
    d.send(Inbound::ChunkReply { id, reply });
}
