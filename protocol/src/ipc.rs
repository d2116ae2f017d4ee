//! iceoryx2 set-up shared by the world and the agents: one configuration sized for the swarm,
//! quiet logs, and nodes that leave signal handling to us.

use iceoryx2::config::Config;
use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::EventCreateError;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeCreateError;

/// iceoryx2's own error, kept as the source so that callers decide on its type and variant
/// and `{:#}` still prints it.
type Source = Box<dyn std::error::Error + Send + Sync + 'static>;

/// A failure of the shared-memory layer: what was being attempted, with iceoryx2's error as
/// the source. The variant is the one distinction callers act on.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// Creating a service that exists already: another process created it first.
    #[error("iceoryx2: {what}")]
    AlreadyExists {
        what: String,
        #[source]
        source: Source,
    },
    /// Anything else, reported as it is.
    #[error("iceoryx2: {what}")]
    Failed {
        what: String,
        #[source]
        source: Source,
    },
}

impl IpcError {
    pub fn new(
        what: impl Into<String>,
        source: impl std::error::Error + Send + Sync + 'static,
    ) -> Self {
        Self::Failed {
            what: what.into(),
            source: Box::new(source),
        }
    }

    /// A failed `create()` of a service: [`IpcError::AlreadyExists`] where iceoryx2 says so.
    pub fn creating(what: impl Into<String>, source: impl CreateError) -> Self {
        let what = what.into();
        if source.already_exists() {
            Self::AlreadyExists {
                what,
                source: Box::new(source),
            }
        } else {
            Self::new(what, source)
        }
    }
}

/// The errors of iceoryx2's service `create()`s, which say by variant whether the service
/// existed already.
pub trait CreateError: std::error::Error + Send + Sync + 'static {
    fn already_exists(&self) -> bool;
}

impl CreateError for PublishSubscribeCreateError {
    fn already_exists(&self) -> bool {
        matches!(self, Self::AlreadyExists)
    }
}

impl CreateError for EventCreateError {
    fn already_exists(&self) -> bool {
        matches!(self, Self::AlreadyExists)
    }
}

/// Nodes one swarm of `agents` may open on any one service: every agent runs two nodes (its
/// decision loop and its message server), plus the world and some slack for tools.
pub fn max_nodes(agents: usize) -> usize {
    2 * agents + 4
}

/// Where murmur's iceoryx2 nodes and services keep their files (node details, service static
/// configs, the monitoring tokens), when `/dev/shm` exists: a tmpfs, as the shared memory
/// itself. iceoryx2's default, `/tmp/iceoryx2/`, is on whatever disk holds `/tmp`, and every
/// port it opens creates, writes, syncs and deletes files there. Measured on this project's
/// 2-core machine (ext4 `/tmp`, 50 nodes): opening an event service 573 → 295 µs, a notifier
/// 253 → 36 µs, an event service with a listener 867 → 192 µs; a 50-agent lockstep swarm's
/// start-up, which opens about 2 500 ports, took 5.0 s before.
///
/// One directory per user (`/dev/shm/murmur-iceoryx2-<euid>/`): iceoryx2 creates its root 0750,
/// so once root had run a swarm in a shared `/dev/shm/iceoryx2/`, another user's `murmur run`
/// failed with "NodeCreationFailure::InternalError" (issue 35). On one host the boundary of a
/// swarm is the Unix user anyway (its segments are 0600): two users' swarms never meet.
pub fn root_path() -> String {
    // SAFETY: geteuid has no failure mode and touches no memory.
    let uid = unsafe { libc::geteuid() };
    format!("/dev/shm/murmur-iceoryx2-{uid}/")
}

/// A configuration whose defaults fit a swarm of `agents` (iceoryx2's defaults, 8 clients and
/// 20 nodes per service, are too few for 64 agents), with its files under [`root_path`].
/// Passing it explicitly also avoids the config-file lookup and its warning. Every murmur
/// process must use it: processes with other root paths do not see each other.
pub fn config(agents: usize) -> Config {
    let n = max_nodes(agents);
    let mut cfg = Config::default();
    if std::path::Path::new("/dev/shm").is_dir()
        && let Ok(root) = iceoryx2::prelude::Path::new(root_path().as_bytes())
    {
        cfg.global.set_root_path(&root);
    }
    // iceoryx2 scans every node attached to a service whenever a process opens it (and every
    // node of the machine whenever one is created or dropped) to clean up after dead ones:
    // each node's state costs a file open and a TOML parse, so with the ~100 nodes of a
    // 50-agent swarm one open cost O(n) and the swarm's start-up O(n³) (measured: 3.4 s at 50
    // agents, 0.9 s at 32). The world cleans up instead: once before the run, once per agent
    // it finds dead, and at the end (`murmur_world::swarm::remove_dead_nodes`).
    cfg.global.service.cleanup_dead_nodes_on_open = false;
    cfg.global.node.cleanup_dead_nodes_on_creation = false;
    cfg.global.node.cleanup_dead_nodes_on_destruction = false;
    cfg.defaults.publish_subscribe.max_nodes = n;
    cfg.defaults.publish_subscribe.max_subscribers = 4;
    cfg.defaults.publish_subscribe.max_publishers = 2;
    cfg.defaults.request_response.max_nodes = n;
    cfg.defaults.request_response.max_clients = n;
    cfg.defaults.request_response.max_servers = 1;
    cfg.defaults.event.max_nodes = n;
    cfg.defaults.event.max_notifiers = n;
    cfg.defaults.event.max_listeners = 2;
    cfg
}

/// Raises this process's soft limit of open files to its hard limit and returns (soft, hard)
/// after the change. Every agent of a swarm costs the world and each of its peers a few
/// descriptors (shared-memory segments, event sockets), so the usual soft limit of 1024 is
/// reached near 128 agents, where it surfaced as "creating event ...: InternalFailure".
pub fn raise_fd_limit() -> std::io::Result<(u64, u64)> {
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit/setrlimit only read and write the struct passed.
    if unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut lim) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    if lim.rlim_cur < lim.rlim_max {
        let raised = libc::rlimit {
            rlim_cur: lim.rlim_max,
            rlim_max: lim.rlim_max,
        };
        if unsafe { libc::setrlimit(libc::RLIMIT_NOFILE, &raised) } != 0 {
            return Err(std::io::Error::last_os_error());
        }
        lim = raised;
    }
    Ok((lim.rlim_cur, lim.rlim_max))
}

/// Open descriptors a world process of `agents` agents needs. Measured with broadcast
/// orca-intent swarms in realtime (debug build): 262 at 16 agents, 982 at 64, i.e. 15 per
/// agent (its observation, action and event services); kept tight, so that a machine with the
/// common limit of 1024 still runs the 64 agents it can.
pub fn fds_needed_by_world(agents: usize) -> u64 {
    32 + 15 * agents as u64
}

/// Open descriptors an agent process in a swarm of `agents` needs, measured the same way
/// (release build, the peak over the whole episode): 1466 at 64 agents, reached once it has
/// talked to every peer: about 400 of its own and 17 per peer (its client to the peer's
/// message service, the peer's client to its own server, and the peer's wake-up event, which
/// the server opens at start so that no first reply waits for it). In realtime an agent opens
/// its clients to every peer at start, so it reaches most of that before its first tick.
pub fn fds_needed_by_agent(agents: usize) -> u64 {
    400 + 17 * agents as u64
}

/// Raises the open-file limit ([`raise_fd_limit`]) and checks that `needed` descriptors fit,
/// with a message that names the limit and the need when they do not.
pub fn ensure_fd_limit(needed: u64, who: &str) -> Result<(), String> {
    let (soft, hard) = raise_fd_limit().map_err(|e| format!("raising the open-file limit: {e}"))?;
    if soft < needed {
        return Err(format!(
            "open-file limit {soft} (hard limit {hard}) is below the {needed} descriptors {who} \
             needs; raise it (ulimit -n) or run fewer agents"
        ));
    }
    Ok(())
}

/// Keeps iceoryx2's console logger to errors unless `IOX2_LOG_LEVEL` says otherwise.
pub fn quiet_logs() {
    set_log_level_from_env_or(LogLevel::Error);
}

/// A node for inter-process services. Signal handling is ours (the world reaps its children
/// on SIGINT/SIGTERM; an agent must die on SIGTERM like any process).
pub fn node(name: &str, cfg: &Config) -> Result<Node<ipc::Service>, IpcError> {
    let node_name =
        NodeName::new(name).map_err(|e| IpcError::new(format!("node name {name}"), e))?;
    NodeBuilder::new()
        .name(&node_name)
        .config(cfg)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| IpcError::new(format!("creating node {name}"), e))
}

/// A service name, checked.
pub fn service_name(name: &str) -> Result<ServiceName, IpcError> {
    ServiceName::new(name).map_err(|e| IpcError::new(format!("service name {name}"), e))
}

/// A WaitSet that leaves signals alone (see [`node`]).
pub fn waitset() -> Result<WaitSet<ipc::Service>, IpcError> {
    WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| IpcError::new("creating waitset", e))
}

/// A timeout for iceoryx2's `Listener::timed_wait`: at least 1 µs. iceoryx2 0.10 sets
/// `SO_RCVTIMEO` from the duration truncated to microseconds, and 0 there means "no timeout":
/// a wait with less than a microsecond left would block until the next notification, which
/// never comes when, say, the agent it waits for is dead.
pub fn listener_timeout(d: std::time::Duration) -> std::time::Duration {
    d.max(std::time::Duration::from_micros(1))
}

#[cfg(test)]
mod wait_tests {
    use super::wait_result;
    use iceoryx2::port::listener::ListenerWaitError;

    #[test]
    fn each_user_has_its_own_root() {
        // SAFETY: as in root_path.
        let uid = unsafe { libc::geteuid() };
        assert_eq!(
            super::root_path(),
            format!("/dev/shm/murmur-iceoryx2-{uid}/")
        );
    }

    #[test]
    fn an_interrupted_wait_is_a_timeout_and_other_errors_stay_errors() {
        assert_eq!(wait_result(Err(ListenerWaitError::InterruptSignal)), Ok(0));
        assert_eq!(wait_result(Ok(3)), Ok(3));
        assert_eq!(
            wait_result(Err(ListenerWaitError::InternalFailure)),
            Err(ListenerWaitError::InternalFailure)
        );
    }
}

/// The result of a listener wait with an interrupting signal counted as a timeout (no
/// notification, 0 events). iceoryx2 returns `InterruptSignal` when the wait's `recv` fails with
/// EINTR, which is what a SIGSTOP/SIGCONT pause (Ctrl-Z then `fg`, `docker pause`, a cgroup
/// freeze, a debugger) or a signal caught by the stop flag does to a blocked wait: neither is
/// a failure of the channel. Every caller loops on its own deadline and checks its stop flag, so
/// a spurious early return costs one more turn of its loop (issue 35: a 0.1 s pause of one agent
/// killed it, and Ctrl-C made the world exit 1 instead of taking its interrupted path).
pub fn wait_result(
    r: Result<u64, iceoryx2::port::listener::ListenerWaitError>,
) -> Result<u64, iceoryx2::port::listener::ListenerWaitError> {
    match r {
        Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => Ok(0),
        other => other,
    }
}

/// Whether the node `id` is still alive (false when dead or gone).
pub fn node_alive(cfg: &Config, id: UniqueNodeId) -> bool {
    matches!(
        Node::<ipc::Service>::state_of(cfg, id),
        Ok(Some(NodeState::Alive(_)))
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::error::Error as _;

    #[test]
    fn a_wait_with_no_time_left_returns_instead_of_blocking() {
        use std::time::{Duration, Instant};
        assert_eq!(listener_timeout(Duration::ZERO), Duration::from_micros(1));
        assert_eq!(
            listener_timeout(Duration::from_nanos(999)),
            Duration::from_micros(1)
        );
        assert_eq!(
            listener_timeout(Duration::from_millis(5)),
            Duration::from_millis(5)
        );
        // The real thing: a listener nobody notifies, waited on with 0 and 0.5 µs left. In a
        // thread, so that a wait that blocks fails the test instead of hanging it.
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            quiet_logs();
            let node = node("listener-timeout-test", &config(1)).expect("node");
            let name =
                service_name(&format!("murmur-test/{}/timeout", std::process::id())).unwrap();
            let listener = node
                .service_builder(&name)
                .event()
                .open_or_create()
                .expect("event")
                .listener_builder()
                .create()
                .expect("listener");
            let t = Instant::now();
            for left in [Duration::ZERO, Duration::from_nanos(500)] {
                listener
                    .timed_wait(|_| {}, listener_timeout(left))
                    .expect("timed_wait");
            }
            let _ = tx.send(t.elapsed());
        });
        let took = rx
            .recv_timeout(Duration::from_secs(5))
            .expect("timed_wait with no time left blocked");
        assert!(took < Duration::from_secs(1), "{took:?}");
    }

    #[test]
    fn a_service_created_twice_is_already_exists_with_iceoryx2s_error_as_source() {
        quiet_logs();
        let cfg = config(1);
        let node = node("ipc-error-test", &cfg).expect("node");
        let name = service_name(&format!("murmur-test/{}/exists", std::process::id())).unwrap();
        let create = || node.service_builder(&name).event().create();
        let _first = create().expect("first create");
        let e = IpcError::creating("creating event", create().expect_err("second create"));
        assert!(matches!(e, IpcError::AlreadyExists { .. }), "{e:?}");
        assert_eq!(e.to_string(), "iceoryx2: creating event");
        let source = e.source().expect("iceoryx2's error is the source");
        assert_eq!(
            source.downcast_ref::<EventCreateError>(),
            Some(&EventCreateError::AlreadyExists)
        );
        let other = IpcError::creating("x", EventCreateError::InsufficientPermissions);
        assert!(matches!(other, IpcError::Failed { .. }), "{other:?}");
    }
}
