//! Control messages: shutdown and episode notifications, any process -> any process.
//!
//! Service `rtexpo/<ns>/control`: pub-sub of the fixed-size [`ControlMsg`], every process may
//! publish and subscribe, subscribers buffer `Limits::control_buffer` messages. No history: a
//! process that starts later does not see an old shutdown.
//!
//! The same message travels on two more topics, so that their traffic never pushes a shutdown
//! out of a control buffer: [`names::ACKS`] (the learner's acknowledgements of stored
//! transitions, read by actors) and [`names::HEARTBEAT`] (every process's heartbeat, read by the
//! supervisor).

use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ZeroCopySend;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PsFactory;

use crate::error::{IpcError, ice};
use crate::header::{MsgHeader, MsgKind, SenderId};
use crate::ipc::{Ipc, Svc, names, retry_in_flux};
use crate::wait::{Wakeable, wait_until};

/// What a control message asks or announces.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum ControlCommand {
    /// Every process should finish and exit (the `count`/`value` fields are unused).
    Shutdown = 1,
    /// An actor finished an episode: `count` = its env steps so far, `value` = the episode's
    /// return, `flags` bit 0 = success.
    EpisodeEnd = 2,
    // Codes 3 and 4 are retired (they were an unused pause and resume).
    /// The learner's progress: `count` = online transitions whose update calls are done,
    /// `value` = update calls so far (actors in chunk-delay mode wait on it at episode ends).
    Progress = 5,
    /// An actor finished an evaluation: `count` = env steps trained on, `value` = successes,
    /// `flags` = episodes evaluated.
    Eval = 6,
    /// An actor has used its env-step budget and finished its final evaluation: `count` = its
    /// env steps.
    ActorDone = 7,
    /// The learner has stored transitions durably (on disk, synced): `flags` = the actor
    /// index, `arg` = the actor's incarnation, `count` = the highest sequence number up to
    /// which every transition of that incarnation is stored; `value` = the learner's own
    /// incarnation (an actor resends what is unacknowledged when it changes). Topic
    /// [`names::ACKS`].
    Ack = 8,
    /// A process is alive: `count` = beats so far, `arg` = its process id. Topic
    /// [`names::HEARTBEAT`].
    Heartbeat = 9,
}

impl ControlCommand {
    /// The command for a raw code.
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            1 => Self::Shutdown,
            2 => Self::EpisodeEnd,
            5 => Self::Progress,
            6 => Self::Eval,
            7 => Self::ActorDone,
            8 => Self::Ack,
            9 => Self::Heartbeat,
            _ => return None,
        })
    }
}

/// One control message (72 bytes).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("rtexpo::ControlMsg")]
#[repr(C)]
pub struct ControlMsg {
    /// Common header.
    pub msg: MsgHeader,
    /// A [`ControlCommand`] as `u32`.
    pub command: u32,
    /// Command-specific flags (EpisodeEnd: bit 0 = success).
    pub flags: u32,
    /// Command-specific count: env steps (EpisodeEnd, Eval, ActorDone) or transitions
    /// (Progress); see [`ControlCommand`].
    pub count: u64,
    /// Command-specific value (EpisodeEnd: return).
    pub value: f64,
    /// Command-specific second count (Ack: the actor's incarnation; Heartbeat: the pid).
    pub arg: u64,
}

const _: () = assert!(std::mem::size_of::<ControlMsg>() == 72);

impl ControlMsg {
    /// The command, `None` if unknown.
    pub fn command(&self) -> Option<ControlCommand> {
        ControlCommand::from_u32(self.command)
    }
    /// The sender.
    pub fn sender(&self) -> SenderId {
        self.msg.sender_id()
    }
}

type Factory = PsFactory<Svc, ControlMsg, ()>;

fn open_control(ipc: &Ipc, topic: &str) -> Result<(Factory, EventFactory<Svc>, String), IpcError> {
    let full = ipc.service_name(topic);
    let name = ipc.iox_name(&full)?;
    let l = ipc.limits();
    let f = retry_in_flux(|| {
        ipc.node
            .service_builder(&name)
            .publish_subscribe::<ControlMsg>()
            .max_publishers(l.control_max_ports)
            .max_subscribers(l.control_max_ports)
            .max_nodes(2 * l.control_max_ports + 4)
            .subscriber_max_buffer_size(l.control_buffer)
            .subscriber_max_borrowed_samples(1)
            .history_size(0)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(ice(format!("open service {full}")))
    })?;
    let ev = ipc.event_service(&full, l.control_max_ports, l.control_max_ports)?;
    Ok((f, ev, full))
}

/// Sends control messages. Keep it alive until the receivers have acted: a message whose
/// publisher is dropped before a subscriber connected to it is lost (see the crate docs).
pub struct ControlPublisher {
    publisher: Publisher<Svc, ControlMsg, ()>,
    notifier: Notifier<Svc>,
    _factories: (Factory, EventFactory<Svc>),
    sender: SenderId,
    seq: u64,
    service: String,
}

impl ControlPublisher {
    /// Sends `command` with its fields; returns the sequence number.
    pub fn send(
        &mut self,
        command: ControlCommand,
        count: u64,
        value: f64,
        flags: u32,
        policy_version: u64,
    ) -> Result<u64, IpcError> {
        self.send_with_arg(command, count, value, flags, policy_version, 0)
    }

    /// [`Self::send`] with the second count [`ControlMsg::arg`].
    pub fn send_with_arg(
        &mut self,
        command: ControlCommand,
        count: u64,
        value: f64,
        flags: u32,
        policy_version: u64,
        arg: u64,
    ) -> Result<u64, IpcError> {
        self.seq += 1;
        let m = ControlMsg {
            msg: MsgHeader::new(MsgKind::Control, self.sender, self.seq, policy_version),
            command: command as u32,
            flags,
            count,
            value,
            arg,
        };
        self.send_raw(m)?;
        Ok(self.seq)
    }

    /// Sends [`ControlCommand::Shutdown`].
    pub fn shutdown(&mut self) -> Result<u64, IpcError> {
        self.send(ControlCommand::Shutdown, 0, 0.0, 0, 0)
    }

    /// Sends `m` unchecked (tests).
    #[doc(hidden)]
    pub fn send_raw(&mut self, m: ControlMsg) -> Result<(), IpcError> {
        self.publisher
            .send_copy(m)
            .map_err(ice(format!("send on {}", self.service)))?;
        self.notifier
            .notify()
            .map_err(ice(format!("notify {}", self.service)))?;
        Ok(())
    }
}

/// Receives control messages.
pub struct ControlSubscriber {
    subscriber: Subscriber<Svc, ControlMsg, ()>,
    listener: Listener<Svc>,
    _factories: (Factory, EventFactory<Svc>),
    service: String,
}

impl ControlSubscriber {
    /// True if a message is waiting.
    pub fn has_messages(&self) -> bool {
        self.subscriber.has_samples().unwrap_or(true)
    }

    /// Waits (on the control event, no spinning) until a message is waiting or the timeout.
    pub fn wait(&self, timeout: Duration) -> Result<bool, IpcError> {
        wait_until(&self.listener, timeout, || self.has_messages())
    }

    /// Takes one message; `Err(IpcError::Invalid)` for a malformed one (dropped).
    pub fn try_recv(&mut self) -> Result<Option<ControlMsg>, IpcError> {
        let Some(s) = self
            .subscriber
            .receive()
            .map_err(ice(format!("receive on {}", self.service)))?
        else {
            return Ok(None);
        };
        let m = *s.payload();
        drop(s);
        m.msg
            .check(MsgKind::Control)
            .map_err(|r| IpcError::invalid("control message", m.msg.sender, r))?;
        if m.command().is_none() {
            return Err(IpcError::invalid(
                "control message",
                m.msg.sender,
                format!("unknown command {}", m.command),
            ));
        }
        Ok(Some(m))
    }
}

impl Wakeable for ControlSubscriber {
    fn listener(&self) -> &Listener<Svc> {
        &self.listener
    }
    fn is_ready(&self) -> bool {
        self.has_messages()
    }
}

impl Ipc {
    /// A control publisher.
    pub fn control_publisher(&self) -> Result<ControlPublisher, IpcError> {
        self.control_publisher_on(names::CONTROL)
    }

    /// A publisher of control messages on `topic` ([`names::CONTROL`], [`names::ACKS`] or
    /// [`names::HEARTBEAT`]).
    pub fn control_publisher_on(&self, topic: &str) -> Result<ControlPublisher, IpcError> {
        let (f, ev, full) = open_control(self, topic)?;
        let publisher = f
            .publisher_builder()
            .max_loaned_samples(1)
            .create()
            .map_err(ice(format!("create publisher on {full}")))?;
        let notifier = Ipc::notifier(&ev, &full)?;
        Ok(ControlPublisher {
            publisher,
            notifier,
            _factories: (f, ev),
            sender: self.sender(),
            seq: 0,
            service: full,
        })
    }

    /// A control subscriber.
    pub fn control_subscriber(&self) -> Result<ControlSubscriber, IpcError> {
        self.control_subscriber_on(names::CONTROL)
    }

    /// A subscriber of control messages on `topic` (see [`Self::control_publisher_on`]).
    pub fn control_subscriber_on(&self, topic: &str) -> Result<ControlSubscriber, IpcError> {
        let (f, ev, full) = open_control(self, topic)?;
        let subscriber = f
            .subscriber_builder()
            .buffer_size(self.limits().control_buffer)
            .create()
            .map_err(ice(format!("create subscriber on {full}")))?;
        let listener = Ipc::listener(&ev, &full)?;
        Ok(ControlSubscriber {
            subscriber,
            listener,
            _factories: (f, ev),
            service: full,
        })
    }
}
