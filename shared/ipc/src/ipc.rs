//! The [`Ipc`] context: one iceoryx2 node with an isolated configuration, the service names,
//! and shared-memory bookkeeping (footprint, leftovers, dead-node cleanup).

use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::time::Duration;

use iceoryx2::config::Config;
use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::{
    FileName, NodeBuilder, NodeName, SemanticString, ServiceName, SignalHandlingMode,
};
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;

use crate::error::{IpcError, ice};
use crate::header::{Role, SenderId};
use crate::limits::Limits;

/// The iceoryx2 service flavour used everywhere: inter-process, single-threaded ports (each
/// thread that talks IPC creates its own [`Ipc`]; ports are not `Send`).
pub type Svc = iceoryx2::service::ipc::Service;

/// The `config.global.prefix` used when [`Ipc::new`] gets `None`.
pub const DEFAULT_PREFIX: &str = "rtexpo_";

/// Where POSIX shared memory lives on Linux; every data segment is a file here.
pub const SHM_DIR: &str = "/dev/shm";

/// Leaf names of every service, the one place they are spelled. The full iceoryx2 service name
/// is `rtexpo/<namespace>/<leaf>` ([`Ipc::service_name`]); an event service with the same name
/// as a data service is its wake-up channel (iceoryx2 keys services by name *and* pattern).
pub mod names {
    /// Request-response: chunk sampling (actor -> inference server), plus its event service;
    /// one per inference server, `chunk/<server index>` ([`chunk_service`]).
    pub const CHUNK: &str = "chunk";
    /// Event service per chunk client: `chunk/response/<client id hex>`.
    pub const CHUNK_RESPONSE: &str = "chunk/response";
    /// Pub-sub `[f32]` records: `record/<stream>` (e.g. `record/transitions`).
    pub const RECORD: &str = "record";
    /// The record stream that carries chunk transitions actor -> learner.
    pub const TRANSITIONS: &str = "transitions";
    /// Pub-sub `[u8]` weights with history 1: `weights/<channel>`.
    pub const WEIGHTS: &str = "weights";
    /// Event that a new weights subscriber sends so the publisher delivers its history:
    /// `weights/<channel>/join`.
    pub const WEIGHTS_JOIN: &str = "join";
    /// Weights channel of the base (flow) policy: learner -> inference server.
    pub const BASE_POLICY: &str = "base";
    /// Weights channel of critic + edit policy: learner -> actors.
    pub const ACTOR_NETS: &str = "actor";
    /// Pub-sub control messages (shutdown, episode ends).
    pub const CONTROL: &str = "control";
    /// Pub-sub acknowledgements of stored transitions (learner -> actors), control-shaped.
    pub const ACKS: &str = "acks";
    /// Pub-sub heartbeats (every process -> the supervisor), control-shaped.
    pub const HEARTBEAT: &str = "heartbeat";
    /// Event services of [`crate::Bell`]s: `bell/<pid>-<n>`.
    pub const BELL: &str = "bell";

    /// The chunk service of inference server `server` (0-based): `chunk/<server>`. iceoryx2
    /// delivers a request to every server connected to its service, so each server has its own.
    pub fn chunk_service(server: usize) -> String {
        format!("{CHUNK}/{server}")
    }
}

/// The IPC context of one thread: an iceoryx2 node in an isolated domain
/// (`config.global.prefix`), the run's namespace, the sender id stamped into every header and
/// the [`Limits`]. Every port of this crate is created from it. Cloning is cheap (the node is
/// shared); clones stay on the creating thread (`Ipc` is not `Send`).
#[derive(Clone)]
pub struct Ipc {
    pub(crate) node: Rc<Node<Svc>>,
    namespace: String,
    prefix: String,
    limits: Limits,
    sender: SenderId,
}

impl std::fmt::Debug for Ipc {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ipc")
            .field("namespace", &self.namespace)
            .field("prefix", &self.prefix)
            .field("sender", &self.sender)
            .field("node_id", &self.node.id().value())
            .finish()
    }
}

fn check_name(s: &str, what: &'static str, max: usize, extra: &[char]) -> Result<(), IpcError> {
    if s.is_empty() || s.len() > max {
        return Err(IpcError::BadName(s.into(), what));
    }
    if !s
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-' || extra.contains(&c))
    {
        return Err(IpcError::BadName(s.into(), what));
    }
    Ok(())
}

impl Ipc {
    /// A node for `namespace` (run-scoped: e.g. the run id; services of different namespaces
    /// never meet) in the iceoryx2 domain `config_prefix` (`None`: [`DEFAULT_PREFIX`]). Every
    /// file and shared-memory segment iceoryx2 creates starts with the prefix, so a unique
    /// prefix per test isolates parallel tests completely. Uses [`Limits::default`].
    pub fn new(namespace: &str, config_prefix: Option<&str>) -> Result<Self, IpcError> {
        Self::with_limits(namespace, config_prefix, Limits::default())
    }

    /// Like [`Ipc::new`] with explicit limits (all processes of a run must agree on them).
    pub fn with_limits(
        namespace: &str,
        config_prefix: Option<&str>,
        limits: Limits,
    ) -> Result<Self, IpcError> {
        check_name(
            namespace,
            "namespace: 1-64 chars of [A-Za-z0-9_.-]",
            64,
            &['.'],
        )?;
        let prefix = config_prefix.unwrap_or(DEFAULT_PREFIX);
        check_name(prefix, "prefix: 1-40 chars of [A-Za-z0-9_-]", 40, &[])?;
        let config = Self::config_for(prefix)?;
        let pid = std::process::id();
        let node_name =
            NodeName::new(&format!("rtexpo-{namespace}-{pid}")).map_err(ice("node name"))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&config)
            // iceoryx2 would otherwise install SIGINT/SIGTERM handlers and swallow Ctrl-C.
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(ice("create iceoryx2 node"))?;
        Ok(Self {
            node: Rc::new(node),
            namespace: namespace.to_string(),
            prefix: prefix.to_string(),
            limits,
            sender: SenderId::new(Role::Tool, pid),
        })
    }

    /// The iceoryx2 configuration used for `prefix`: defaults (no config file is read) with the
    /// prefix set and dead-node cleanup on node creation, node drop and service open.
    pub fn config_for(prefix: &str) -> Result<Config, IpcError> {
        let mut config = Config::default();
        config.global.prefix = FileName::new(prefix.as_bytes()).map_err(ice("config prefix"))?;
        config.global.node.cleanup_dead_nodes_on_creation = true;
        config.global.node.cleanup_dead_nodes_on_destruction = true;
        config.global.service.cleanup_dead_nodes_on_open = true;
        Ok(config)
    }

    /// Sets the sender id stamped into every header of ports created afterwards.
    pub fn with_sender(mut self, sender: SenderId) -> Self {
        self.sender = sender;
        self
    }

    /// The sender id of this context.
    pub fn sender(&self) -> SenderId {
        self.sender
    }

    /// The run namespace.
    pub fn namespace(&self) -> &str {
        &self.namespace
    }

    /// The iceoryx2 domain prefix.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The limits all services are created with.
    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// The underlying iceoryx2 node (for raw access, e.g. tests that forge messages).
    pub fn node(&self) -> &Node<Svc> {
        &self.node
    }

    /// The full iceoryx2 service name for a leaf of [`names`]: `rtexpo/<namespace>/<leaf>`.
    pub fn service_name(&self, leaf: &str) -> String {
        format!("rtexpo/{}/{leaf}", self.namespace)
    }

    pub(crate) fn iox_name(&self, full: &str) -> Result<ServiceName, IpcError> {
        ServiceName::new(full).map_err(ice(format!("service name {full:?}")))
    }

    /// Opens or creates the event service `full` with the given port limits (the same limits
    /// everywhere the service is opened, see the module docs of [`crate::limits`]).
    pub(crate) fn event_service(
        &self,
        full: &str,
        max_notifiers: usize,
        max_listeners: usize,
    ) -> Result<EventFactory<Svc>, IpcError> {
        let name = self.iox_name(full)?;
        retry_in_flux(|| {
            self.node
                .service_builder(&name)
                .event()
                .max_notifiers(max_notifiers)
                .max_listeners(max_listeners)
                .max_nodes(max_notifiers + max_listeners + 4)
                .open_or_create()
                .map_err(ice(format!("open event service {full}")))
        })
    }

    pub(crate) fn notifier(
        factory: &EventFactory<Svc>,
        full: &str,
    ) -> Result<Notifier<Svc>, IpcError> {
        factory
            .notifier_builder()
            .create()
            .map_err(ice(format!("create notifier on {full}")))
    }

    pub(crate) fn listener(
        factory: &EventFactory<Svc>,
        full: &str,
    ) -> Result<Listener<Svc>, IpcError> {
        factory
            .listener_builder()
            .create()
            .map_err(ice(format!("create listener on {full}")))
    }

    /// Removes the resources of dead nodes (processes killed with SIGKILL) in this domain;
    /// returns `(cleaned, failed)`. Node creation and service opening already do this, so calling
    /// it is only needed to reclaim memory early.
    pub fn cleanup_dead_nodes(&self) -> (u64, u64) {
        let s = self.node.try_cleanup_dead_nodes();
        (s.cleanups, s.failed_cleanups)
    }

    /// Shared-memory footprint of this context's domain (all processes using the prefix).
    pub fn shm_usage(&self) -> ShmUsage {
        shm_usage(&self.prefix)
    }
}

/// Retries an open-or-create that failed because another process created or removed the same
/// service concurrently (iceoryx2 reports `SystemInFlux` / `HangsInCreation` after its own
/// one-second retry loop).
pub(crate) fn retry_in_flux<T>(mut f: impl FnMut() -> Result<T, IpcError>) -> Result<T, IpcError> {
    let mut attempt = 0;
    loop {
        match f() {
            Err(IpcError::Iceoryx { detail, .. })
                if attempt < 5
                    && (detail.contains("InFlux") || detail.contains("HangsInCreation")) =>
            {
                attempt += 1;
                std::thread::sleep(Duration::from_millis(2 << attempt));
            }
            r => return r,
        }
    }
}

/// Shared-memory usage of one iceoryx2 domain (files in [`SHM_DIR`] starting with the prefix).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ShmUsage {
    /// Number of segments.
    pub files: usize,
    /// Sum of the segments' sizes (what `ls -l` shows): what iceoryx2 reserved, the worst case.
    pub apparent_bytes: u64,
    /// Memory actually backing them (what `du` shows). iceoryx2 0.10 does not zero its data
    /// segments, so tmpfs commits a page only when a sample in it is first written.
    pub allocated_bytes: u64,
    /// `(file name, allocated bytes)`, largest first.
    pub segments: Vec<(String, u64)>,
}

impl ShmUsage {
    /// Allocated MiB.
    pub fn allocated_mib(&self) -> f64 {
        self.allocated_bytes as f64 / (1 << 20) as f64
    }
}

/// Shared-memory usage of the domain `prefix`.
pub fn shm_usage(prefix: &str) -> ShmUsage {
    use std::os::unix::fs::MetadataExt;
    let mut u = ShmUsage::default();
    if let Ok(rd) = std::fs::read_dir(SHM_DIR) {
        for e in rd.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if !name.starts_with(prefix) {
                continue;
            }
            if let Ok(m) = e.metadata() {
                u.files += 1;
                u.apparent_bytes += m.len();
                u.allocated_bytes += m.blocks() * 512;
                u.segments.push((name, m.blocks() * 512));
            }
        }
    }
    u.segments.sort_by_key(|s| std::cmp::Reverse(s.1));
    u
}

/// iceoryx2's root directory for non-shared-memory files (sockets, static service configs,
/// node details): `/tmp/iceoryx2/` on Linux.
pub fn iceoryx2_root_dir() -> PathBuf {
    let c = Config::default();
    PathBuf::from(String::from_utf8_lossy(c.global.root_path().as_bytes()).into_owned())
}

/// What [`remove_domain`] did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DomainRemoval {
    /// Dead nodes whose stale resources were removed.
    pub dead_nodes_cleaned: u64,
    /// Dead nodes whose cleanup failed.
    pub dead_nodes_failed: u64,
    /// Whether the domain's global management segment existed and was removed.
    pub removed_global_segment: bool,
}

/// Removes what an iceoryx2 domain keeps after its last node is gone: stale resources of dead
/// nodes, and the domain's *global management segment* (`/dev/shm/<prefix>…global_mgmt`, one
/// page holding a node counter, which iceoryx2 0.10 creates with the first node and never
/// removes). Call it when a run (or test) is over; it refuses with [`IpcError::DomainInUse`]
/// while any node of the domain is alive. A node created concurrently with this call would
/// lose the counter (iceoryx2 requires that no process uses the domain), so only the run's
/// launcher should call it, after its processes have exited.
pub fn remove_domain(prefix: &str) -> Result<DomainRemoval, IpcError> {
    use iceoryx2::prelude::{CallbackProgression, NodeState};
    let config = Ipc::config_for(prefix)?;
    let mut r = DomainRemoval::default();
    let mut alive = 0usize;
    Node::<Svc>::list(&config, |state| {
        match state {
            NodeState::Alive(_) => alive += 1,
            NodeState::Dead(view) => match view.try_remove_stale_resources() {
                Ok(()) => r.dead_nodes_cleaned += 1,
                Err(e) => {
                    tracing::warn!(error = ?e, "could not remove stale resources of a dead node");
                    r.dead_nodes_failed += 1
                }
            },
            // a node still being created or of another user: treat as alive
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => alive += 1,
        }
        CallbackProgression::Continue
    })
    .map_err(ice(format!("list nodes of domain {prefix}")))?;
    if alive > 0 {
        return Err(IpcError::DomainInUse {
            prefix: prefix.to_string(),
            alive,
        });
    }
    // SAFETY: no node of the domain is alive (checked above); see the doc comment for the
    // remaining race with a node being created right now.
    r.removed_global_segment =
        unsafe { iceoryx2::testing::remove_global_mgmt_segment::<Svc>(&config) }
            .map_err(ice(format!("remove global segment of domain {prefix}")))?;
    Ok(r)
}

/// Every file or directory of the domain `prefix` still on disk: shared memory in [`SHM_DIR`]
/// and files under [`iceoryx2_root_dir`] whose name starts with the prefix. Empty after every
/// [`Ipc`] (and port) of the domain is dropped and [`remove_domain`] has run.
pub fn leftover_resources(prefix: &str) -> Vec<PathBuf> {
    fn walk(dir: &Path, prefix: &str, out: &mut Vec<PathBuf>) {
        let Ok(rd) = std::fs::read_dir(dir) else {
            return;
        };
        for e in rd.flatten() {
            let p = e.path();
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with(prefix) {
                out.push(p.clone());
            }
            if e.file_type().map(|t| t.is_dir()).unwrap_or(false) {
                walk(&p, prefix, out);
            }
        }
    }
    let mut out = Vec::new();
    walk(Path::new(SHM_DIR), prefix, &mut out);
    walk(&iceoryx2_root_dir(), prefix, &mut out);
    out.sort();
    out
}
