//! A wake-up bell: an event a thread waits on beside its other ports ([`crate::wait_any`]) and
//! that any thread may ring. For a thread that owns iceoryx2 ports (they are not `Send`) and is
//! also handed work over a channel by threads that own none, e.g. the bridge's IPC thread fed by
//! its network side: push the work, then [`BellRinger::ring`].
//!
//! Service `rtexpo/<ns>/bell/<pid>-<n>` (event, one notifier, one listener). A ring marks the
//! bell and, unless it was marked already, asks the bell's own ringing thread (which holds the
//! notifier, on its own node) to notify; rings before the owner looks coalesce into one.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;

use iceoryx2::port::listener::Listener;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;

use crate::error::{IpcError, ice};
use crate::ipc::{Ipc, Svc, names};
use crate::wait::Wakeable;

/// The waiting side of a bell; see the module docs.
pub struct Bell {
    listener: Listener<Svc>,
    _factory: EventFactory<Svc>,
    rung: Arc<AtomicBool>,
    tx: mpsc::Sender<()>,
}

/// Rings a [`Bell`] from any thread (`Send + Clone`).
#[derive(Clone)]
pub struct BellRinger {
    rung: Arc<AtomicBool>,
    tx: mpsc::Sender<()>,
}

impl BellRinger {
    /// Wakes the bell's owner (at once if it waits, else at its next wait).
    pub fn ring(&self) {
        if !self.rung.swap(true, Ordering::AcqRel) {
            let _ = self.tx.send(());
        }
    }
}

impl Bell {
    /// Clears the bell; true if it had been rung. Call it *before* draining the channel the
    /// ringers fill, so that a ring after the drain wakes the next wait.
    pub fn take(&self) -> bool {
        let _ = self.listener.try_wait(|_| {});
        self.rung.swap(false, Ordering::AcqRel)
    }

    /// A ringer for other threads.
    pub fn ringer(&self) -> BellRinger {
        BellRinger {
            rung: self.rung.clone(),
            tx: self.tx.clone(),
        }
    }
}

impl Wakeable for Bell {
    fn listener(&self) -> &Listener<Svc> {
        &self.listener
    }
    fn is_ready(&self) -> bool {
        self.rung.load(Ordering::Acquire)
    }
}

impl Ipc {
    /// A new bell for this thread, with its ringing thread (which ends when the bell and all
    /// its ringers are dropped).
    pub fn bell(&self) -> Result<Bell, IpcError> {
        static NEXT: AtomicU64 = AtomicU64::new(0);
        let n = NEXT.fetch_add(1, Ordering::Relaxed);
        let leaf = format!("{}/{}-{n}", names::BELL, std::process::id());
        let full = self.service_name(&leaf);
        let factory = self.event_service(&full, 1, 1)?;
        let listener = Ipc::listener(&factory, &full)?;
        let (namespace, prefix, limits) = (
            self.namespace().to_string(),
            self.prefix().to_string(),
            self.limits().clone(),
        );
        let (tx, rx) = mpsc::channel::<()>();
        let (ready_tx, ready_rx) = mpsc::channel::<Result<(), IpcError>>();
        std::thread::Builder::new()
            .name("bell".into())
            .spawn(move || {
                let made = Ipc::with_limits(&namespace, Some(&prefix), limits).and_then(|ipc| {
                    let f = ipc.event_service(&full, 1, 1)?;
                    let notifier = Ipc::notifier(&f, &full)?;
                    Ok((ipc, f, notifier))
                });
                let (_ipc, _f, notifier) = match made {
                    Ok(m) => {
                        let _ = ready_tx.send(Ok(()));
                        m
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return;
                    }
                };
                while rx.recv().is_ok() {
                    if let Err(e) = notifier.notify() {
                        tracing::warn!(error = %e, service = %full, "bell not rung");
                    }
                }
            })
            .map_err(|e| IpcError::Limit(format!("bell thread: {e}")))?;
        ready_rx
            .recv()
            .map_err(ice("bell thread ended before it was ready"))??;
        Ok(Bell {
            listener,
            _factory: factory,
            rung: Arc::new(AtomicBool::new(false)),
            tx,
        })
    }
}
