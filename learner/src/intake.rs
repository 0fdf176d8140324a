//! The learner's intake: a thread of its own that reads the actors' transition stream, stores
//! each transition once (the [`Ledger`]; with a state folder, appended to the replay log and
//! synced) and acknowledges it, whatever the update calls on the main thread are doing. What it
//! stored reaches the main thread over a channel, in order ([`Arrival`]), and enters the replay
//! between update calls.
//!
//! An update call takes seconds; read only between calls, the stream's buffer (latest values,
//! the oldest overwritten when full) would lose transitions and the actors would resend them.
//! Read here, a transition is acknowledged within one wait (at most 100 ms) of arriving.
//!
//! The thread runs at normal priority while the learner's compute threads run at SCHED_IDLE:
//! it is the one part of the learner the actors wait on.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use rtexpo_ipc::{ControlCommand, ControlPublisher, RecordSubscriber, SenderId, names, wait_any};
use rtexpo_process::IpcArgs;
use rtexpo_rollout::{ChunkTransition, TransitionWire};
use tracing::warn;

use crate::ledger::{Admit, Ledger, Source};
use crate::replay_log::ReplayLog;

/// A transition the intake stored (never a duplicate), for the replay.
pub struct Arrival {
    pub seq: u64,
    pub admitted: Admit,
    pub t: ChunkTransition,
}

/// What the intake counted, when it stopped.
#[derive(Debug, Clone, Default)]
pub struct IntakeReport {
    pub ledger: Ledger,
    /// Malformed transitions dropped.
    pub malformed: u64,
    /// Records the stream's buffer overwrote before the intake read them.
    pub overwritten: u64,
}

/// The running intake thread.
pub struct Intake {
    arrivals: Receiver<Arrival>,
    done: Arc<AtomicBool>,
    thread: Option<JoinHandle<Result<IntakeReport>>>,
}

/// What the thread needs to start.
pub struct IntakeSetup {
    pub ipc: IpcArgs,
    pub wire: TransitionWire,
    /// What is held already (restored from the replay log): acknowledged at once.
    pub ledger: Ledger,
    pub log: Option<ReplayLog>,
    /// This learner process's incarnation, sent with every acknowledgement.
    pub incarnation: u32,
}

impl Intake {
    /// Starts the thread; returns once it listens (or with the reason it could not). It runs
    /// until [`Intake::finish`] (or drop): a signal stops the main thread's loop, which then
    /// finishes the intake, so the channel never closes under a main thread still reading.
    pub fn spawn(setup: IntakeSetup) -> Result<Intake> {
        let (tx, arrivals) = mpsc::channel();
        let (ready_tx, ready_rx) = mpsc::sync_channel::<Result<()>>(1);
        let done = Arc::new(AtomicBool::new(false));
        let finish = done.clone();
        let thread = std::thread::Builder::new()
            .name("intake".into())
            .spawn(move || {
                let mut worker = match Worker::new(setup, tx) {
                    Ok(w) => {
                        let _ = ready_tx.send(Ok(()));
                        w
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(anyhow!("{e:#}")));
                        return Err(e);
                    }
                };
                worker.run(&finish)
            })
            .context("starting the intake thread")?;
        ready_rx
            .recv()
            .context("the intake thread stopped before it listened")??;
        Ok(Intake {
            arrivals,
            done,
            thread: Some(thread),
        })
    }

    /// Every arrival waiting now; waits up to `timeout` for the first.
    pub fn arrivals(&mut self, timeout: Duration) -> Result<Vec<Arrival>> {
        let mut out = Vec::new();
        match self.arrivals.recv_timeout(timeout) {
            Ok(a) => out.push(a),
            Err(RecvTimeoutError::Timeout) => return Ok(out),
            Err(RecvTimeoutError::Disconnected) => return Err(self.failure()),
        }
        out.extend(self.arrivals.try_iter());
        Ok(out)
    }

    /// Why the thread stopped on its own.
    fn failure(&mut self) -> anyhow::Error {
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(Err(e))) => e.context("the intake thread stopped"),
            Some(Err(_)) => anyhow!("the intake thread panicked"),
            _ => anyhow!("the intake thread stopped"),
        }
    }

    /// Stops the thread after its last read and sync; returns what it counted and the
    /// arrivals not taken yet.
    pub fn finish(mut self) -> Result<(IntakeReport, Vec<Arrival>)> {
        self.done.store(true, Ordering::SeqCst);
        let report = match self.thread.take().map(|t| t.join()) {
            Some(Ok(r)) => r?,
            Some(Err(_)) => return Err(anyhow!("the intake thread panicked")),
            None => IntakeReport::default(),
        };
        Ok((report, self.arrivals.try_iter().collect()))
    }
}

impl Drop for Intake {
    fn drop(&mut self) {
        self.done.store(true, Ordering::SeqCst);
    }
}

/// The thread's side.
struct Worker {
    transitions: RecordSubscriber,
    wire: TransitionWire,
    ledger: Ledger,
    log: Option<ReplayLog>,
    acks: Acks,
    out: Sender<Arrival>,
    malformed: u64,
}

impl Worker {
    fn new(setup: IntakeSetup, out: Sender<Arrival>) -> Result<Worker> {
        if let Err(e) = rtexpo_process::realtime::normal_priority() {
            warn!(error = %e, "the intake thread runs at the learner's background priority");
        }
        let ipc = setup.ipc.ipc(SenderId::learner())?;
        let mut transitions = ipc.record_subscriber(names::TRANSITIONS)?;
        transitions.expect(setup.wire.layout.clone());
        let acks = Acks {
            publisher: ipc.control_publisher_on(names::ACKS)?,
            incarnation: setup.incarnation,
            repeated: Instant::now(),
        };
        let mut w = Worker {
            transitions,
            wire: setup.wire,
            ledger: setup.ledger,
            log: setup.log,
            acks,
            out,
            malformed: 0,
        };
        // What the log holds is acknowledged at once (the actors forget it).
        let held = w.ledger.take_acks();
        w.acks.send(held)?;
        Ok(w)
    }

    fn run(&mut self, done: &AtomicBool) -> Result<IntakeReport> {
        loop {
            let last = done.load(Ordering::SeqCst);
            if !last {
                wait_any(&[&self.transitions], Duration::from_millis(100))?;
            }
            self.drain()?;
            if let Some(log) = &mut self.log {
                log.sync()?;
            }
            let due = self.ledger.take_acks();
            self.acks.send(due)?;
            self.acks.repeat(&self.ledger)?;
            if last {
                return Ok(IntakeReport {
                    ledger: self.ledger.clone(),
                    malformed: self.malformed,
                    overwritten: self.transitions.lost(),
                });
            }
        }
    }

    /// Stores every waiting transition (a malformed one is counted and dropped, a resend of
    /// one held already too).
    fn drain(&mut self) -> Result<()> {
        let a = self.wire.action_dim;
        loop {
            // Decoded in place, straight from the sample into the transition.
            let wire = &self.wire;
            match self
                .transitions
                .try_recv_with(|r| (r.header.msg.seq, wire.decode(r, a)))
            {
                Ok(Some((seq, Ok(t)))) => {
                    let admitted = self.ledger.admit((t.actor, t.incarnation), seq);
                    if admitted == Admit::Duplicate {
                        continue;
                    }
                    if let Some(log) = &mut self.log {
                        log.append(seq, &t)?;
                    }
                    // The main thread gone (stopping): the log and the ledger still count it.
                    let _ = self.out.send(Arrival { seq, admitted, t });
                }
                Ok(Some((_, Err(e)))) => {
                    self.malformed += 1;
                    warn!(error = %e, "dropped a transition");
                }
                Ok(None) => return Ok(()),
                Err(e) if e.is_invalid_message() => {
                    self.malformed += 1;
                    warn!(error = %e, "dropped a transition");
                }
                Err(e) => return Err(e.into()),
            }
        }
    }
}

/// Acknowledgements of stored transitions (durably stored, with a state folder), to the actors.
struct Acks {
    publisher: ControlPublisher,
    incarnation: u32,
    repeated: Instant,
}

impl Acks {
    fn send(&mut self, due: Vec<(Source, u64)>) -> Result<()> {
        for ((actor, actor_incarnation), upto) in due {
            self.publisher.send_with_arg(
                ControlCommand::Ack,
                upto,
                self.incarnation as f64,
                actor,
                0,
                actor_incarnation as u64,
            )?;
        }
        Ok(())
    }

    /// Every second, every acknowledgement again (an actor that missed one, or a learner
    /// that resumed, tells the actors where they stand).
    fn repeat(&mut self, ledger: &Ledger) -> Result<()> {
        if self.repeated.elapsed() >= Duration::from_secs(1) {
            self.repeated = Instant::now();
            self.send(ledger.acks())?;
        }
        Ok(())
    }
}
