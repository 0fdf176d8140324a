//! Per service: messages exported (local -> network), imported (network -> local), refused
//! (malformed, or not deliverable) and ignored (not for this host: another actor host's control
//! messages). Logged at exit, one event per service, and written with `--summary`.

use std::collections::BTreeMap;
use std::sync::Mutex;

use serde::Serialize;

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Count {
    pub exported: u64,
    pub imported: u64,
    pub refused: u64,
    pub ignored: u64,
}

/// The counts of one bridge, shared by its two sides.
#[derive(Debug, Default)]
pub struct Counters(Mutex<BTreeMap<String, Count>>);

impl Counters {
    fn add(&self, service: &str, f: impl FnOnce(&mut Count)) {
        let mut m = self.0.lock().expect("counters lock");
        f(m.entry(service.to_string()).or_default());
    }
    pub fn exported(&self, service: &str) {
        self.add(service, |c| c.exported += 1);
    }
    pub fn imported(&self, service: &str) {
        self.add(service, |c| c.imported += 1);
    }
    pub fn refused(&self, service: &str) {
        self.add(service, |c| c.refused += 1);
    }
    pub fn ignored(&self, service: &str) {
        self.add(service, |c| c.ignored += 1);
    }
    /// A copy of every count.
    pub fn snapshot(&self) -> BTreeMap<String, Count> {
        self.0.lock().expect("counters lock").clone()
    }
    /// One event per service.
    pub fn log(&self) {
        for (service, c) in self.snapshot() {
            tracing::info!(
                service,
                exported = c.exported,
                imported = c.imported,
                refused = c.refused,
                ignored = c.ignored,
                "bridge counts"
            );
        }
    }
}
