//! Versioned weights, learner -> inference server / actors, with latest-value semantics.
//!
//! Service `rtexpo/<ns>/weights/<channel>`: pub-sub `[u8]` with a [`WeightsHeader`],
//! `history_size(1)`, subscriber buffer 1 with safe overflow: a subscriber only ever sees the
//! newest blob, and one that joins late gets the current one.
//!
//! iceoryx2 0.10 delivers history only when the *publisher* updates its connections (on its next
//! send or an explicit `update_connections()`), not when the subscriber connects. So a new
//! [`WeightsSubscriber`] notifies the event `rtexpo/<ns>/weights/<channel>/join`, and the
//! publisher's [`WeightsPublisher::serve`] (call it in the learner loop, or wait on it as a
//! [`Wakeable`]) answers by updating its connections, which delivers the history sample, and
//! notifying the subscribers.
//!
//! Memory: a publisher reserves `samples x capacity` bytes in `/dev/shm` (a sparse file: tmpfs
//! commits a page when it is first written; iceoryx2 0.10 does not zero data segments).
//! iceoryx2's worst case is `subscribers x (buffer + borrowed) + history + loaned` = `2 S + 2`;
//! with buffer 1 + safe overflow every buffered sample is the newest one, so at most `S + 2`
//! distinct samples are ever in use (newest, one being copied out per subscriber, one being
//! written) and the publisher reserves exactly that. In steady state the pool allocator
//! alternates between two samples (measured: 2 x capacity resident). Size `capacity` to the real
//! serialized size plus headroom, not to `Limits::weights_max_bytes`.

use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::ZeroCopySend;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PsFactory;

use crate::error::{IpcError, ice};
use crate::header::{MsgHeader, MsgKind, SenderId};
use crate::ipc::{Ipc, Svc, names, retry_in_flux};
use crate::wait::{Wakeable, wait_event, wait_until};

/// User header of a weights blob.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("rtexpo::WeightsHeader")]
#[repr(C)]
pub struct WeightsHeader {
    /// Common header; `policy_version` is the weights version.
    pub msg: MsgHeader,
    /// Payload length in bytes.
    pub len_bytes: u64,
    /// Serialization format tag (defined by the learner, e.g. 1 = burnpack).
    pub format: u32,
    /// Reserved, 0.
    pub reserved: u32,
}

const _: () = assert!(std::mem::size_of::<WeightsHeader>() == 56);

/// A received weights blob.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Weights {
    /// The header as received.
    pub header: WeightsHeader,
    /// The serialized weights.
    pub bytes: Vec<u8>,
}

impl Weights {
    /// The weights version.
    pub fn version(&self) -> u64 {
        self.header.msg.policy_version
    }
}

type Factory = PsFactory<Svc, [u8], WeightsHeader>;

struct Channel {
    data: Factory,
    event: EventFactory<Svc>,
    join: EventFactory<Svc>,
    full: String,
    join_full: String,
}

fn open_channel(ipc: &Ipc, channel: &str) -> Result<Channel, IpcError> {
    if channel.is_empty()
        || !channel
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
    {
        return Err(IpcError::BadName(
            channel.into(),
            "weights channel: [A-Za-z0-9_-]+",
        ));
    }
    let full = ipc.service_name(&format!("{}/{channel}", names::WEIGHTS));
    let join_full = format!("{full}/{}", names::WEIGHTS_JOIN);
    let name = ipc.iox_name(&full)?;
    let l = ipc.limits();
    let data = retry_in_flux(|| {
        ipc.node
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .user_header::<WeightsHeader>()
            .max_publishers(l.weights_max_publishers)
            .max_subscribers(l.weights_max_subscribers)
            .max_nodes(l.weights_max_publishers + l.weights_max_subscribers + 4)
            .history_size(1)
            .subscriber_max_buffer_size(1)
            .subscriber_max_borrowed_samples(1)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(ice(format!("open service {full}")))
    })?;
    let event = ipc.event_service(&full, l.weights_max_publishers, l.weights_max_subscribers)?;
    let join = ipc.event_service(
        &join_full,
        l.weights_max_subscribers,
        l.weights_max_publishers,
    )?;
    Ok(Channel {
        data,
        event,
        join,
        full,
        join_full,
    })
}

/// Publishes weights on one channel (the learner).
pub struct WeightsPublisher {
    publisher: Publisher<Svc, [u8], WeightsHeader>,
    notifier: Notifier<Svc>,
    join_listener: Listener<Svc>,
    _channel: Channel,
    sender: SenderId,
    seq: u64,
    capacity: usize,
    service: String,
}

impl WeightsPublisher {
    /// Largest blob this publisher can send.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Publishes `bytes` as weights `version` in serialization `format`; subscribers see it as
    /// the newest value and late joiners get it from the history. Never blocks.
    pub fn publish(&mut self, version: u64, format: u32, bytes: &[u8]) -> Result<u64, IpcError> {
        if bytes.len() > self.capacity {
            return Err(IpcError::Limit(format!(
                "weights of {} bytes exceed the publisher capacity {}",
                bytes.len(),
                self.capacity
            )));
        }
        self.seq += 1;
        let header = WeightsHeader {
            msg: MsgHeader::new(MsgKind::Weights, self.sender, self.seq, version),
            len_bytes: bytes.len() as u64,
            format,
            reserved: 0,
        };
        self.send_raw(header, bytes)?;
        Ok(self.seq)
    }

    /// Sends `header` + `bytes` unchecked: for tests of malformed blobs.
    #[doc(hidden)]
    pub fn send_raw(&mut self, header: WeightsHeader, bytes: &[u8]) -> Result<(), IpcError> {
        let mut sample = self
            .publisher
            .loan_slice_uninit(bytes.len())
            .map_err(ice(format!("loan weights on {}", self.service)))?;
        *sample.user_header_mut() = header;
        let sample = sample.write_from_slice(bytes);
        sample
            .send()
            .map_err(ice(format!("send weights on {}", self.service)))?;
        // drain join requests: this send already connected everyone
        let _ = self.join_listener.try_wait(|_| {});
        self.notifier
            .notify()
            .map_err(ice(format!("notify {}", self.service)))?;
        Ok(())
    }

    /// Serves subscribers that joined since the last call: delivers the current weights
    /// (history) to them and wakes them. Cheap when nobody joined; call it in the learner's loop.
    /// Returns whether someone joined.
    pub fn serve(&self) -> Result<bool, IpcError> {
        let joined = self
            .join_listener
            .try_wait(|_| {})
            .map_err(ice("weights join listener"))?;
        if joined == 0 {
            return Ok(false);
        }
        self.reach_new_subscribers()?;
        Ok(true)
    }

    /// Waits up to `timeout` for a subscriber to join, then serves it (see [`serve`]).
    ///
    /// [`serve`]: WeightsPublisher::serve
    pub fn wait_and_serve(&self, timeout: Duration) -> Result<bool, IpcError> {
        if !wait_event(&self.join_listener, timeout)? {
            return Ok(false);
        }
        self.reach_new_subscribers()?;
        Ok(true)
    }

    /// Connects subscribers that joined since the last call (iceoryx2 0.10 delivers the kept
    /// history only then) and wakes them.
    fn reach_new_subscribers(&self) -> Result<(), IpcError> {
        self.publisher
            .update_connections()
            .map_err(ice(format!("update connections on {}", self.service)))?;
        self.notifier
            .notify()
            .map_err(ice(format!("notify {}", self.service)))?;
        Ok(())
    }
}

/// Receives the newest weights of one channel (inference server, actors).
pub struct WeightsSubscriber {
    subscriber: Subscriber<Svc, [u8], WeightsHeader>,
    listener: Listener<Svc>,
    _join_notifier: Notifier<Svc>,
    _channel: Channel,
    max_bytes: usize,
    last_version: Option<u64>,
    service: String,
}

impl WeightsSubscriber {
    /// True if weights are waiting.
    pub fn has_weights(&self) -> bool {
        self.subscriber.has_samples().unwrap_or(true)
    }

    /// Waits (on the weights event, no spinning) until weights are waiting or the timeout.
    pub fn wait(&self, timeout: Duration) -> Result<bool, IpcError> {
        wait_until(&self.listener, timeout, || self.has_weights())
    }

    /// The version of the last weights returned.
    pub fn last_version(&self) -> Option<u64> {
        self.last_version
    }

    /// Gives the newest waiting weights to `f` straight from shared memory (no copy); older
    /// waiting ones are skipped. `Ok(None)`: nothing new. `Err(IpcError::Invalid)`: the newest
    /// was malformed and dropped.
    pub fn try_recv_with<R>(
        &mut self,
        f: impl FnOnce(&WeightsHeader, &[u8]) -> R,
    ) -> Result<Option<R>, IpcError> {
        let mut newest = None;
        loop {
            let s = self
                .subscriber
                .receive()
                .map_err(ice(format!("receive weights on {}", self.service)))?;
            match s {
                Some(s) => {
                    let more = self.subscriber.has_samples().unwrap_or(false);
                    if more {
                        drop(s);
                        continue;
                    }
                    newest = Some(s);
                    break;
                }
                None => break,
            }
        }
        let Some(s) = newest else {
            return Ok(None);
        };
        let h = *s.user_header();
        let what = "weights";
        let sender = h.msg.sender;
        h.msg
            .check(MsgKind::Weights)
            .map_err(|r| IpcError::invalid(what, sender, r))?;
        let payload = s.payload();
        if h.len_bytes != payload.len() as u64 {
            return Err(IpcError::invalid(
                what,
                sender,
                format!(
                    "payload has {} bytes, header says {}",
                    payload.len(),
                    h.len_bytes
                ),
            ));
        }
        if payload.len() > self.max_bytes {
            return Err(IpcError::invalid(
                what,
                sender,
                format!("{} bytes exceed Limits::weights_max_bytes", payload.len()),
            ));
        }
        self.last_version = Some(h.msg.policy_version);
        Ok(Some(f(&h, payload)))
    }

    /// The newest waiting weights, copied out. `Ok(None)`: nothing new.
    pub fn try_recv(&mut self) -> Result<Option<Weights>, IpcError> {
        self.try_recv_with(|h, b| {
            crate::header::count_copied_out(b.len());
            Weights {
                header: *h,
                bytes: b.to_vec(),
            }
        })
    }
}

impl Wakeable for WeightsSubscriber {
    fn listener(&self) -> &Listener<Svc> {
        &self.listener
    }
    fn is_ready(&self) -> bool {
        self.has_weights()
    }
}

impl Ipc {
    /// A weights publisher on `channel` ([`names::BASE_POLICY`], [`names::ACTOR_NETS`], ...) that
    /// can send blobs of up to `capacity` bytes (at most `Limits::weights_max_bytes`).
    pub fn weights_publisher(
        &self,
        channel: &str,
        capacity: usize,
    ) -> Result<WeightsPublisher, IpcError> {
        let l = self.limits();
        if capacity == 0 || capacity > l.weights_max_bytes {
            return Err(IpcError::Limit(format!(
                "weights capacity {capacity} not in 1..={}",
                l.weights_max_bytes
            )));
        }
        let ch = open_channel(self, channel)?;
        let distinct = l.weights_max_subscribers + 2;
        let publisher = ch
            .data
            .publisher_builder()
            .initial_max_slice_len(capacity)
            .max_loaned_samples(1)
            .override_sample_preallocation(move |worst| worst.min(distinct))
            .create()
            .map_err(ice(format!("create publisher on {}", ch.full)))?;
        let notifier = Ipc::notifier(&ch.event, &ch.full)?;
        let join_listener = Ipc::listener(&ch.join, &ch.join_full)?;
        let service = ch.full.clone();
        Ok(WeightsPublisher {
            publisher,
            notifier,
            join_listener,
            _channel: ch,
            sender: self.sender(),
            seq: 0,
            capacity,
            service,
        })
    }

    /// A weights subscriber on `channel`; announces itself so the publisher delivers the
    /// current weights (see the module docs).
    pub fn weights_subscriber(&self, channel: &str) -> Result<WeightsSubscriber, IpcError> {
        let ch = open_channel(self, channel)?;
        let subscriber = ch
            .data
            .subscriber_builder()
            .buffer_size(1)
            .history_request(1)
            .create()
            .map_err(ice(format!("create subscriber on {}", ch.full)))?;
        let listener = Ipc::listener(&ch.event, &ch.full)?;
        let join_notifier = Ipc::notifier(&ch.join, &ch.join_full)?;
        join_notifier
            .notify()
            .map_err(ice(format!("notify {}", ch.join_full)))?;
        let service = ch.full.clone();
        Ok(WeightsSubscriber {
            subscriber,
            listener,
            _join_notifier: join_notifier,
            _channel: ch,
            max_bytes: self.limits().weights_max_bytes,
            last_version: None,
            service,
        })
    }
}
