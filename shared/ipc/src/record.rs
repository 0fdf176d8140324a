//! Generic `f32` records over pub-sub: chunk transitions actor -> learner (stream
//! [`names::TRANSITIONS`]) or any other stream of flat float records.
//!
//! A record is a list of named segments (observation, chunk, reward, ...). The layout is defined
//! by its users (the learner) as a [`RecordLayout`]; the header carries the layout id and the
//! length of every segment, so a receiver can check a record against the layout it expects
//! without knowing anything else. Service: `rtexpo/<ns>/record/<stream>`, `[f32]` payload with a
//! [`RecordHeader`], subscriber buffer `Limits::record_buffer` with safe overflow (an actor never
//! blocks; if the learner falls behind, the oldest records are overwritten and the loss shows up
//! as sequence gaps, counted by [`RecordSubscriber::lost`]).

use std::collections::HashMap;
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ZeroCopySend;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PsFactory;

use crate::error::{IpcError, ice};
use crate::header::{MsgHeader, MsgKind, SenderId, first_non_finite};
use crate::ipc::{Ipc, Svc, names, retry_in_flux};
use crate::wait::{Wakeable, wait_until};

/// Most segments a record can have.
pub const MAX_SEGMENTS: usize = 16;

/// User header of a record.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("rtexpo::RecordHeader")]
#[repr(C)]
pub struct RecordHeader {
    /// Common header.
    pub msg: MsgHeader,
    /// [`RecordLayout::id`] of the layout the record follows.
    pub layout: u32,
    /// Number of segments used.
    pub n_segments: u32,
    /// Length of each segment in floats; entries past `n_segments` are 0.
    pub segment_lens: [u32; MAX_SEGMENTS],
    /// Episode index (sender-defined).
    pub episode: u64,
    /// Step or chunk index within the episode.
    pub step: u64,
    /// Sender-defined flags (e.g. terminal, success).
    pub flags: u32,
    /// The sending process's incarnation (chosen at its start): with the sender id it names
    /// one sequence of `msg.seq` numbers, so a restarted actor's records never collide with
    /// its predecessor's.
    pub incarnation: u32,
}

const _: () = assert!(std::mem::size_of::<RecordHeader>() == 136);

/// Length rule of one segment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SegLen {
    /// Exactly this many floats.
    Exact(usize),
    /// Between 0 and this many floats (e.g. a prefix of d actions).
    UpTo(usize),
}

/// A named record layout: ordered segments with length rules.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordLayout {
    id: u32,
    name: String,
    segments: Vec<(String, SegLen)>,
}

impl RecordLayout {
    /// An empty layout with a numeric id (unique per stream) and a name for messages.
    pub fn new(id: u32, name: &str) -> Self {
        Self {
            id,
            name: name.to_string(),
            segments: Vec::new(),
        }
    }
    /// Adds a segment of exactly `len` floats.
    pub fn exact(mut self, name: &str, len: usize) -> Self {
        self.segments.push((name.to_string(), SegLen::Exact(len)));
        self
    }
    /// Adds a segment of at most `max` floats.
    pub fn up_to(mut self, name: &str, max: usize) -> Self {
        self.segments.push((name.to_string(), SegLen::UpTo(max)));
        self
    }
    /// The layout id.
    pub fn id(&self) -> u32 {
        self.id
    }
    /// The layout name.
    pub fn name(&self) -> &str {
        &self.name
    }
    /// Segment names and rules, in order.
    pub fn segments(&self) -> &[(String, SegLen)] {
        &self.segments
    }
    /// Index of the segment called `name`.
    pub fn index(&self, name: &str) -> Option<usize> {
        self.segments.iter().position(|(n, _)| n == name)
    }
    /// Largest total length a record of this layout can have.
    pub fn max_len(&self) -> usize {
        self.segments
            .iter()
            .map(|(_, l)| match l {
                SegLen::Exact(n) | SegLen::UpTo(n) => *n,
            })
            .sum()
    }
    /// Checks segment lengths against the layout.
    pub fn check_lens(&self, lens: &[usize]) -> Result<(), String> {
        if lens.len() != self.segments.len() {
            return Err(format!(
                "layout {:?} has {} segments, record has {}",
                self.name,
                self.segments.len(),
                lens.len()
            ));
        }
        for ((name, rule), &len) in self.segments.iter().zip(lens) {
            let ok = match *rule {
                SegLen::Exact(n) => len == n,
                SegLen::UpTo(n) => len <= n,
            };
            if !ok {
                return Err(format!(
                    "segment {name:?} of layout {:?} has {len} floats, rule {rule:?}",
                    self.name
                ));
            }
        }
        Ok(())
    }
}

/// Per-record metadata set by the publisher.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RecordMeta {
    /// Episode index.
    pub episode: u64,
    /// Step or chunk index.
    pub step: u64,
    /// Policy version the record was produced with.
    pub policy_version: u64,
    /// Sender-defined flags.
    pub flags: u32,
}

/// A received, validated record, copied out of shared memory
/// ([`RecordSubscriber::try_recv`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Record {
    /// The header as received.
    pub header: RecordHeader,
    /// All segments, concatenated.
    pub data: Vec<f32>,
}

/// A received, validated record read in place: its data is the sample in shared memory
/// ([`RecordSubscriber::try_recv_with`]).
#[derive(Debug, Clone, Copy)]
pub struct RecordRef<'a> {
    /// The header as received.
    pub header: &'a RecordHeader,
    /// All segments, concatenated.
    pub data: &'a [f32],
}

impl<'a> RecordRef<'a> {
    /// Segment lengths.
    pub fn lens(&self) -> &'a [u32] {
        &self.header.segment_lens[..self.header.n_segments as usize]
    }
    /// Segment `i`.
    pub fn segment(&self, i: usize) -> &'a [f32] {
        let lens = self.lens();
        let start: usize = lens[..i].iter().map(|&l| l as usize).sum();
        &self.data[start..start + lens[i] as usize]
    }
    /// The segment called `name` in `layout` (None if the record is of another layout).
    pub fn named(&self, layout: &RecordLayout, name: &str) -> Option<&'a [f32]> {
        if layout.id != self.header.layout {
            return None;
        }
        layout.index(name).map(|i| self.segment(i))
    }
    /// The sender.
    pub fn sender(&self) -> SenderId {
        self.header.msg.sender_id()
    }
}

impl Record {
    /// The record as [`RecordRef`], whose accessors it shares.
    pub fn as_ref(&self) -> RecordRef<'_> {
        RecordRef {
            header: &self.header,
            data: &self.data,
        }
    }
    /// Segment lengths.
    pub fn lens(&self) -> &[u32] {
        self.as_ref().lens()
    }
    /// Segment `i`.
    pub fn segment(&self, i: usize) -> &[f32] {
        self.as_ref().segment(i)
    }
    /// The segment called `name` in `layout` (None if the record is of another layout).
    pub fn named(&self, layout: &RecordLayout, name: &str) -> Option<&[f32]> {
        self.as_ref().named(layout, name)
    }
    /// The sender.
    pub fn sender(&self) -> SenderId {
        self.header.msg.sender_id()
    }
}

type Factory = PsFactory<Svc, [f32], RecordHeader>;

fn open_stream(ipc: &Ipc, stream: &str) -> Result<(Factory, EventFactory<Svc>, String), IpcError> {
    if stream.is_empty()
        || !stream
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
    {
        return Err(IpcError::BadName(
            stream.into(),
            "record stream: [A-Za-z0-9_-]+",
        ));
    }
    let full = ipc.service_name(&format!("{}/{stream}", names::RECORD));
    let name = ipc.iox_name(&full)?;
    let l = ipc.limits();
    let f = retry_in_flux(|| {
        ipc.node
            .service_builder(&name)
            .publish_subscribe::<[f32]>()
            .user_header::<RecordHeader>()
            .max_publishers(l.record_max_publishers)
            .max_subscribers(l.record_max_subscribers)
            .max_nodes(l.record_max_publishers + l.record_max_subscribers + 4)
            .subscriber_max_buffer_size(l.record_buffer)
            .subscriber_max_borrowed_samples(1)
            .history_size(0)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(ice(format!("open service {full}")))
    })?;
    let ev = ipc.event_service(&full, l.record_max_publishers, l.record_max_subscribers)?;
    Ok((f, ev, full))
}

/// Publishes records on one stream (one per actor).
pub struct RecordPublisher {
    publisher: Publisher<Svc, [f32], RecordHeader>,
    notifier: Notifier<Svc>,
    _factories: (Factory, EventFactory<Svc>),
    sender: SenderId,
    incarnation: u32,
    seq: u64,
    max_floats: usize,
    service: String,
}

impl RecordPublisher {
    /// Stamps every record with `incarnation` ([`RecordHeader::incarnation`]).
    pub fn with_incarnation(mut self, incarnation: u32) -> Self {
        self.incarnation = incarnation;
        self
    }

    /// Records published so far (the last sequence number given; resends not counted).
    pub fn sent(&self) -> u64 {
        self.seq
    }

    /// The incarnation stamped into every record.
    pub fn incarnation(&self) -> u32 {
        self.incarnation
    }

    /// Publishes one record of `layout` made of `segments` (one slice per layout segment);
    /// returns its sequence number (the next of this publisher's). Checks the layout, lengths
    /// and finiteness first.
    pub fn publish(
        &mut self,
        layout: &RecordLayout,
        meta: &RecordMeta,
        segments: &[&[f32]],
    ) -> Result<u64, IpcError> {
        let seq = self.seq + 1;
        self.publish_as(layout, meta, segments, seq)?;
        self.seq = seq;
        Ok(seq)
    }

    /// Publishes a record again under the sequence number it was first sent with (a resend
    /// of a record the receiver has not acknowledged).
    pub fn republish(
        &mut self,
        layout: &RecordLayout,
        meta: &RecordMeta,
        segments: &[&[f32]],
        seq: u64,
    ) -> Result<(), IpcError> {
        if seq == 0 || seq > self.seq {
            return Err(IpcError::Limit(format!(
                "resend of sequence number {seq}: only 1..={} were sent",
                self.seq
            )));
        }
        self.publish_as(layout, meta, segments, seq)
    }

    fn publish_as(
        &mut self,
        layout: &RecordLayout,
        meta: &RecordMeta,
        segments: &[&[f32]],
        seq: u64,
    ) -> Result<(), IpcError> {
        let lens: Vec<usize> = segments.iter().map(|s| s.len()).collect();
        layout.check_lens(&lens).map_err(IpcError::Limit)?;
        if segments.len() > MAX_SEGMENTS {
            return Err(IpcError::Limit(format!(
                "{} segments, at most {MAX_SEGMENTS}",
                segments.len()
            )));
        }
        let total: usize = lens.iter().sum();
        if total > self.max_floats {
            return Err(IpcError::Limit(format!(
                "record of {total} floats exceeds Limits::record_max_floats = {}",
                self.max_floats
            )));
        }
        for (i, s) in segments.iter().enumerate() {
            if let Some(j) = first_non_finite(s) {
                return Err(IpcError::Limit(format!(
                    "segment {:?} [{j}] = {} is not finite",
                    layout.segments[i].0, s[j]
                )));
            }
        }
        let mut segment_lens = [0u32; MAX_SEGMENTS];
        for (d, &l) in segment_lens.iter_mut().zip(&lens) {
            *d = l as u32;
        }
        let header = RecordHeader {
            msg: MsgHeader::new(MsgKind::Record, self.sender, seq, meta.policy_version),
            layout: layout.id,
            n_segments: segments.len() as u32,
            segment_lens,
            episode: meta.episode,
            step: meta.step,
            flags: meta.flags,
            incarnation: self.incarnation,
        };
        self.send_raw(header, segments)
    }

    /// Sends `header` and the concatenated `parts` unchecked: for tests of malformed records.
    #[doc(hidden)]
    pub fn send_raw(&mut self, header: RecordHeader, parts: &[&[f32]]) -> Result<(), IpcError> {
        let len: usize = parts.iter().map(|p| p.len()).sum();
        let mut sample = self
            .publisher
            .loan_slice_uninit(len)
            .map_err(ice(format!("loan record on {}", self.service)))?;
        *sample.user_header_mut() = header;
        let mut it = parts.iter().flat_map(|p| p.iter().copied());
        let sample = sample.write_from_fn(|_| it.next().unwrap_or(0.0));
        sample
            .send()
            .map_err(ice(format!("send record on {}", self.service)))?;
        self.notifier
            .notify()
            .map_err(ice(format!("notify {}", self.service)))?;
        Ok(())
    }
}

/// Receives records of one stream (the learner).
pub struct RecordSubscriber {
    subscriber: Subscriber<Svc, [f32], RecordHeader>,
    listener: Listener<Svc>,
    _factories: (Factory, EventFactory<Svc>),
    layouts: HashMap<u32, RecordLayout>,
    /// Highest sequence number seen per (sender, incarnation).
    last_seq: HashMap<(u64, u32), u64>,
    lost: u64,
    max_floats: usize,
    service: String,
}

impl RecordSubscriber {
    /// Registers a layout: records claiming its id must match it; once any layout is
    /// registered, records of unregistered layout ids are rejected.
    pub fn expect(&mut self, layout: RecordLayout) {
        self.layouts.insert(layout.id, layout);
    }

    /// Records missing so far: forward sequence gaps per (sender, incarnation), e.g. records
    /// overwritten because the buffer was full. A resend that fills a gap does not reduce it:
    /// the receiver's own ledger knows what it finally holds.
    pub fn lost(&self) -> u64 {
        self.lost
    }

    /// True if a record is waiting.
    pub fn has_records(&self) -> bool {
        self.subscriber.has_samples().unwrap_or(true)
    }

    /// Waits (on the record event, no spinning) until a record is waiting or the timeout.
    pub fn wait(&self, timeout: Duration) -> Result<bool, IpcError> {
        wait_until(&self.listener, timeout, || self.has_records())
    }

    /// Takes one record, copied out of shared memory; never blocks. `Err(IpcError::Invalid)`:
    /// one malformed record was dropped; keep calling. The hot path uses
    /// [`Self::try_recv_with`].
    pub fn try_recv(&mut self) -> Result<Option<Record>, IpcError> {
        let rec = self.try_recv_with(|r| Record {
            header: *r.header,
            data: r.data.to_vec(),
        })?;
        if let Some(r) = &rec {
            crate::header::count_copied_out(r.data.len() * size_of::<f32>());
        }
        Ok(rec)
    }

    /// Takes one record and gives it to `read` in place (the sample in shared memory, released
    /// when `read` returns); never blocks. Errors as [`Self::try_recv`].
    pub fn try_recv_with<R>(
        &mut self,
        read: impl FnOnce(RecordRef<'_>) -> R,
    ) -> Result<Option<R>, IpcError> {
        let Some(sample) = self
            .subscriber
            .receive()
            .map_err(ice(format!("receive record on {}", self.service)))?
        else {
            return Ok(None);
        };
        let h = *sample.user_header();
        self.validate(&h, sample.payload())?;
        let last = self
            .last_seq
            .entry((h.msg.sender, h.incarnation))
            .or_insert(0);
        if h.msg.seq > *last {
            self.lost += h.msg.seq - *last - 1;
            *last = h.msg.seq;
        }
        Ok(Some(read(RecordRef {
            header: &h,
            data: sample.payload(),
        })))
    }

    fn validate(&self, h: &RecordHeader, payload: &[f32]) -> Result<(), IpcError> {
        let what = "record";
        let s = h.msg.sender;
        h.msg
            .check(MsgKind::Record)
            .map_err(|r| IpcError::invalid(what, s, r))?;
        let n = h.n_segments as usize;
        if n > MAX_SEGMENTS {
            return Err(IpcError::invalid(
                what,
                s,
                format!("{n} segments, at most {MAX_SEGMENTS}"),
            ));
        }
        if h.segment_lens[n..].iter().any(|&l| l != 0) {
            return Err(IpcError::invalid(
                what,
                s,
                "segment lengths past n_segments are not 0",
            ));
        }
        let total: usize = h.segment_lens[..n].iter().map(|&l| l as usize).sum();
        if total != payload.len() {
            return Err(IpcError::invalid(
                what,
                s,
                format!(
                    "payload has {} floats, header segment lengths sum to {total}",
                    payload.len()
                ),
            ));
        }
        if total > self.max_floats {
            return Err(IpcError::invalid(
                what,
                s,
                format!("{total} floats exceed Limits::record_max_floats"),
            ));
        }
        if !self.layouts.is_empty() {
            let Some(layout) = self.layouts.get(&h.layout) else {
                return Err(IpcError::invalid(
                    what,
                    s,
                    format!("unknown layout id {}", h.layout),
                ));
            };
            let lens: Vec<usize> = h.segment_lens[..n].iter().map(|&l| l as usize).collect();
            layout
                .check_lens(&lens)
                .map_err(|r| IpcError::invalid(what, s, r))?;
        }
        if let Some(i) = first_non_finite(payload) {
            return Err(IpcError::invalid(
                what,
                s,
                format!("payload[{i}] = {} is not finite", payload[i]),
            ));
        }
        Ok(())
    }
}

impl Wakeable for RecordSubscriber {
    fn listener(&self) -> &Listener<Svc> {
        &self.listener
    }
    fn is_ready(&self) -> bool {
        self.has_records()
    }
}

impl Ipc {
    /// A publisher on record stream `stream` (e.g. [`names::TRANSITIONS`]).
    pub fn record_publisher(&self, stream: &str) -> Result<RecordPublisher, IpcError> {
        let (f, ev, full) = open_stream(self, stream)?;
        let l = self.limits();
        let publisher = f
            .publisher_builder()
            .initial_max_slice_len(l.record_max_floats)
            .max_loaned_samples(1)
            .create()
            .map_err(ice(format!("create publisher on {full}")))?;
        let notifier = Ipc::notifier(&ev, &full)?;
        Ok(RecordPublisher {
            publisher,
            notifier,
            _factories: (f, ev),
            sender: self.sender(),
            incarnation: 0,
            seq: 0,
            max_floats: l.record_max_floats,
            service: full,
        })
    }

    /// A subscriber on record stream `stream`.
    pub fn record_subscriber(&self, stream: &str) -> Result<RecordSubscriber, IpcError> {
        let (f, ev, full) = open_stream(self, stream)?;
        let l = self.limits();
        let subscriber = f
            .subscriber_builder()
            .buffer_size(l.record_buffer)
            .create()
            .map_err(ice(format!("create subscriber on {full}")))?;
        let listener = Ipc::listener(&ev, &full)?;
        Ok(RecordSubscriber {
            subscriber,
            listener,
            _factories: (f, ev),
            layouts: HashMap::new(),
            last_seq: HashMap::new(),
            lost: 0,
            max_floats: l.record_max_floats,
            service: full,
        })
    }
}
