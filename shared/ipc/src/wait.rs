//! Waiting without spinning: every receiving port owns an iceoryx2 event [`Listener`] that its
//! senders notify after each send. A port's own `wait(timeout)` blocks on that listener;
//! [`wait_any`] multiplexes several ports through one iceoryx2 [`WaitSet`] (epoll). Each thread
//! makes its `WaitSet` once and attaches the listeners of a wait for that wait only.
//!
//! The pattern (iceoryx2 has no "data arrived" wake-up for pub-sub or request-response):
//! 1. check whether data is already there (`has_samples` / `has_requests` / `has_response`);
//! 2. if not, block on the listener until the deadline;
//! 3. *drain* the listener's pending events (otherwise a `WaitSet` wakes up again at once and
//!    the loop spins) and go back to 1.
//!
//! A notification is never lost: the sender notifies *after* the data is in the receiver's
//! queue, and a notification that arrives between steps 1 and 2 stays pending in the listener,
//! so step 2 returns immediately.

use std::cell::OnceCell;
use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::{CallbackProgression, SignalHandlingMode, WaitSet, WaitSetBuilder};

use crate::error::{IpcError, ice};
use crate::ipc::Svc;

/// A receiving port that can be waited on.
pub trait Wakeable {
    /// The event listener its senders notify.
    fn listener(&self) -> &Listener<Svc>;
    /// True if a receive call would return something now (data, or an error to report).
    fn is_ready(&self) -> bool;
}

/// Blocks until `ready()` or the timeout; returns whether `ready()` became true.
///
/// Waits through a `WaitSet` (epoll; one per thread, reused) rather than
/// `Listener::timed_wait`: the latter uses a socket receive timeout, which the kernel rounds up
/// to scheduler ticks (measured here: a 1 ms wait took 6-8 ms, 10 ms took 14-18 ms), while
/// epoll returns within ~0.3 ms of the deadline.
pub(crate) fn wait_until(
    listener: &Listener<Svc>,
    timeout: Duration,
    mut ready: impl FnMut() -> bool,
) -> Result<bool, IpcError> {
    if ready() {
        return Ok(true);
    }
    if timeout.is_zero() {
        return Ok(false);
    }
    Ok(wait_loop(&[listener], timeout, || ready().then_some(()))?.is_some())
}

/// Blocks (epoll) until `listener` has an event or the timeout passes, then drains it; returns
/// whether there was any event.
pub(crate) fn wait_event(listener: &Listener<Svc>, timeout: Duration) -> Result<bool, IpcError> {
    let pending = listener
        .try_wait(|_| {})
        .map_err(ice("event listener try_wait"))?;
    if pending > 0 || timeout.is_zero() {
        return Ok(pending > 0);
    }
    with_waitset(|waitset| {
        let _guard = waitset
            .attach_notification(listener)
            .map_err(ice("attach listener to WaitSet"))?;
        waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Stop, timeout)
            .map_err(ice("WaitSet wait"))
    })?;
    let got = listener
        .try_wait(|_| {})
        .map_err(ice("event listener try_wait"))?;
    Ok(got > 0)
}

/// Blocks until at least one of `ports` is ready or the timeout passes; returns one flag per
/// port (all `false` on timeout). Attaches them all to this thread's `WaitSet` (epoll) for the call.
pub fn wait_any(ports: &[&dyn Wakeable], timeout: Duration) -> Result<Vec<bool>, IpcError> {
    let ready = |ports: &[&dyn Wakeable]| ports.iter().map(|p| p.is_ready()).collect::<Vec<_>>();
    let flags = ready(ports);
    if flags.iter().any(|&f| f) || ports.is_empty() {
        return Ok(flags);
    }
    let listeners: Vec<&Listener<Svc>> = ports.iter().map(|p| p.listener()).collect();
    let woke = wait_loop(&listeners, timeout, || {
        let flags = ready(ports);
        flags.iter().any(|&f| f).then_some(flags)
    })?;
    Ok(woke.unwrap_or_else(|| vec![false; ports.len()]))
}

/// The wait itself: attaches `listeners` to this thread's `WaitSet`, and until the timeout
/// passes (`None`) waits for an event, drains the listeners that had one and returns what
/// `ready()` gives once it gives something.
fn wait_loop<R>(
    listeners: &[&Listener<Svc>],
    timeout: Duration,
    mut ready: impl FnMut() -> Option<R>,
) -> Result<Option<R>, IpcError> {
    let deadline = Instant::now().checked_add(timeout);
    with_waitset(|waitset| {
        let guards = listeners
            .iter()
            .map(|l| {
                waitset
                    .attach_notification(*l)
                    .map_err(ice("attach listener to WaitSet"))
            })
            .collect::<Result<Vec<_>, _>>()?;
        loop {
            let remaining = match deadline {
                Some(d) => {
                    let now = Instant::now();
                    if now >= d {
                        return Ok(None);
                    }
                    d - now
                }
                None => Duration::from_secs(3600),
            };
            let mut drain_err = None;
            waitset
                .wait_and_process_once_with_timeout(
                    |id| {
                        for (l, guard) in listeners.iter().zip(&guards) {
                            if id.has_event_from(guard)
                                && let Err(e) = l.try_wait(|_| {})
                            {
                                drain_err = Some(e);
                            }
                        }
                        CallbackProgression::Continue
                    },
                    remaining,
                )
                .map_err(ice("WaitSet wait"))?;
            if let Some(e) = drain_err {
                return Err(ice("event listener try_wait")(e));
            }
            if let Some(r) = ready() {
                return Ok(Some(r));
            }
        }
    })
}

thread_local! {
    /// This thread's `WaitSet`, made on first use and reused by every wait: making one costs
    /// about ten system calls (epoll_create1, reading /proc/sys/fs/epoll/max_user_watches,
    /// fcntl, close), attaching a listener one epoll_ctl and detaching it another.
    static WAITSET: OnceCell<WaitSet<Svc>> = const { OnceCell::new() };
}

/// Runs `f` with this thread's `WaitSet` (attach listeners inside `f`; their guards detach
/// them when `f` returns).
fn with_waitset<R>(f: impl FnOnce(&WaitSet<Svc>) -> Result<R, IpcError>) -> Result<R, IpcError> {
    WAITSET.with(|cell| {
        let waitset = match cell.get() {
            Some(w) => w,
            None => {
                let w = WaitSetBuilder::new()
                    .signal_handling_mode(SignalHandlingMode::Disabled)
                    .create::<Svc>()
                    .map_err(ice("create WaitSet"))?;
                cell.get_or_init(|| w)
            }
        };
        f(waitset)
    })
}
