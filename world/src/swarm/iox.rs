//! The world's ports over iceoryx2 shared memory (one host; the default transport), and the
//! cleanup of what earlier runs left in /dev/shm.
//!
//! Services the world creates (it is their creator, so these limits are the ones in force; an
//! agent should `open` them and may only ask for less):
//!
//! | service | pattern | limits |
//! |---|---|---|
//! | `agent/i/obs` | pub-sub `Observation` + event | 1 publisher, 4 subscribers, history 1, buffer ≤ 4 |
//! | `agent/i/action` | pub-sub `Action` | **1 publisher**, 4 subscribers, history 1, buffer ≤ 16 |
//! | `world/actions` | event | notifiers per [`murmur_protocol::ipc::config`] (2N+4), 2 listeners |
//! | `control` | pub-sub `Control` + event | 1 publisher, 2N+4 subscribers / listeners, history 1 |

use super::ports::WorldPorts;
use anyhow::{Context, Result, bail};
use iceoryx2::config::Config;
use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use mipc::IpcError;
use murmur_protocol::{Action, Control, Observation, RunId, ipc as mipc};
use std::time::{Duration, Instant};

type Svc = ipc::Service;

/// How long a run waits for the services of an earlier run with the same id to go away.
const STALE_WAIT: Duration = Duration::from_secs(5);

type ObsPublisher = Publisher<Svc, Observation, ()>;
type ActionService = PubSubFactory<Svc, Action, ()>;
type ActionSubscriber = Subscriber<Svc, Action, ()>;
type ControlPublisher = Publisher<Svc, Control, ()>;

/// The world's ports of one swarm.
pub struct Ports {
    obs: Vec<ObsPublisher>,
    obs_wake: Vec<Notifier<Svc>>,
    action_services: Vec<ActionService>,
    actions: Vec<ActionSubscriber>,
    actions_ready: Listener<Svc>,
    control: ControlPublisher,
    control_wake: Notifier<Svc>,
}

/// A failed `create()` of one of the run's services. One that exists already was made by
/// agents started by hand (`--no-spawn`) before the world: they only open what it creates.
fn creating<E: mipc::CreateError>(what: String) -> impl FnOnce(E) -> anyhow::Error {
    move |e| match IpcError::creating(what, e) {
        e @ IpcError::AlreadyExists { .. } => anyhow::Error::new(e).context(
            "the world must create its services: with --no-spawn, start the agents only once \
             the world is waiting for them",
        ),
        e => e.into(),
    }
}

/// Creates the pub-sub service `sn` (called `name`) of payload `T` the way all of the world's
/// are made: one publisher (the world or the agent, never a stranger), the last sample kept for
/// a subscriber that comes late, and the oldest of a subscriber's `buffer` samples overwritten
/// rather than the publisher blocked.
fn pubsub<T: std::fmt::Debug + IceoryxSend + ZeroCopySend + 'static>(
    node: &Node<Svc>,
    sn: &ServiceName,
    name: &str,
    subscribers: usize,
    buffer: usize,
) -> Result<PubSubFactory<Svc, T, ()>> {
    node.service_builder(sn)
        .publish_subscribe::<T>()
        .max_publishers(1)
        .max_subscribers(subscribers)
        .history_size(1)
        .subscriber_max_buffer_size(buffer)
        .enable_safe_overflow(true)
        .create()
        .map_err(creating(format!("creating {name}")))
}

/// A failed creation of a port on a service the world just created.
fn port<E: std::error::Error + Send + Sync + 'static>(what: String) -> impl FnOnce(E) -> IpcError {
    move |e| IpcError::new(what, e)
}

impl Ports {
    fn create(node: &Node<Svc>, run: &RunId, n: usize) -> Result<Self> {
        let mut obs = Vec::with_capacity(n);
        let mut obs_wake = Vec::with_capacity(n);
        let mut action_services = Vec::with_capacity(n);
        let mut actions = Vec::with_capacity(n);
        for i in 0..n as u32 {
            let (publisher, wake) = Self::observations(node, run, i)?;
            obs.push(publisher);
            obs_wake.push(wake);
            let (service, subscriber) = Self::actions(node, run, i)?;
            actions.push(subscriber);
            action_services.push(service);
        }
        let (actions_ready, control, control_wake) = Self::shared(node, run, mipc::max_nodes(n))?;
        Ok(Self {
            obs,
            obs_wake,
            action_services,
            actions,
            actions_ready,
            control,
            control_wake,
        })
    }

    /// Agent `i`'s observation publisher and the notifier that wakes it.
    fn observations(
        node: &Node<Svc>,
        run: &RunId,
        i: u32,
    ) -> Result<(ObsPublisher, Notifier<Svc>)> {
        let name = run.obs(i);
        let sn = mipc::service_name(&name).context("obs service name")?;
        let publisher = pubsub::<Observation>(node, &sn, &name, 4, 4)?
            .publisher_builder()
            .create()
            .map_err(port(format!("publisher on {name}")))?;
        let wake = node
            .service_builder(&sn)
            .event()
            .max_listeners(4)
            .create()
            .map_err(creating(format!("creating event {name}")))?
            .notifier_builder()
            .create()
            .map_err(port(format!("notifier on {name}")))?;
        Ok((publisher, wake))
    }

    /// Agent `i`'s action service (kept: it tells whose node publishes there) and the world's
    /// subscriber on it.
    fn actions(node: &Node<Svc>, run: &RunId, i: u32) -> Result<(ActionService, ActionSubscriber)> {
        let name = run.action(i);
        let sn = mipc::service_name(&name).context("action service name")?;
        let svc = pubsub::<Action>(node, &sn, &name, 4, 16)?;
        let subscriber = svc
            .subscriber_builder()
            .create()
            .map_err(port(format!("subscriber on {name}")))?;
        Ok((svc, subscriber))
    }

    /// The services of the whole swarm: the actions-ready listener, and the control publisher
    /// with its notifier, open to `max_nodes` nodes.
    fn shared(
        node: &Node<Svc>,
        run: &RunId,
        max_nodes: usize,
    ) -> Result<(Listener<Svc>, ControlPublisher, Notifier<Svc>)> {
        let name = run.actions_ready();
        let sn = mipc::service_name(&name).context("service name")?;
        let actions_ready = node
            .service_builder(&sn)
            .event()
            .max_notifiers(max_nodes)
            .max_listeners(2)
            .create()
            .map_err(creating(format!("creating event {name}")))?
            .listener_builder()
            .create()
            .map_err(port(format!("listener on {name}")))?;
        let name = run.control();
        let sn = mipc::service_name(&name).context("service name")?;
        let control = pubsub::<Control>(node, &sn, &name, max_nodes, 4)?
            .publisher_builder()
            .create()
            .map_err(port(format!("publisher on {name}")))?;
        let control_wake = node
            .service_builder(&sn)
            .event()
            .max_listeners(max_nodes)
            .max_notifiers(max_nodes)
            .create()
            .map_err(creating(format!("creating event {name}")))?
            .notifier_builder()
            .create()
            .map_err(port(format!("notifier on {name}")))?;
        Ok((actions_ready, control, control_wake))
    }

    /// The node of the one publisher on agent `i`'s action service.
    fn action_publisher_node(&self, i: usize) -> Option<UniqueNodeId> {
        let mut id = None;
        self.action_services[i]
            .dynamic_config()
            .list_publishers(|p| {
                id = Some(p.node_id);
                CallbackProgression::Stop
            });
        id
    }
}

/// The world's iceoryx2 node and ports; dropping it removes what dead nodes left behind.
pub struct IoxWorld {
    ports: Option<Ports>,
    node: Option<Node<Svc>>,
    icfg: Config,
    /// With `--no-spawn`: the node of each agent's action publisher, to see it die.
    nodes: Vec<Option<UniqueNodeId>>,
}

impl IoxWorld {
    /// Cleans what an earlier run with this id left, then creates the run's services.
    pub fn create(run: &RunId, agents: usize) -> Result<IoxWorld> {
        let icfg = mipc::config(agents);
        let node = mipc::node("murmur-world", &icfg)?;
        clear_stale(&node, run)?;
        remove_half_made(node.config(), run);
        let ports = Ports::create(&node, run, agents)?;
        Ok(IoxWorld {
            ports: Some(ports),
            node: Some(node),
            icfg,
            nodes: vec![None; agents],
        })
    }

    fn ports(&self) -> Result<&Ports> {
        self.ports.as_ref().context("the world's ports are closed")
    }
}

impl Drop for IoxWorld {
    fn drop(&mut self) {
        self.ports = None;
        self.node = None;
        remove_dead_nodes(&self.icfg);
    }
}

impl WorldPorts for IoxWorld {
    fn publish(&mut self, i: usize, fill: &mut dyn FnMut(&mut Observation)) -> Result<()> {
        let mut sample = self.ports()?.obs[i]
            .loan_uninit()
            .map_err(|e| IpcError::new(format!("loaning agent {i}'s observation"), e))?;
        // SAFETY: every field of Observation is a plain integer or float (the status is a
        // u32 on the wire), so the zeroed slot is a valid value that `fill` completes.
        let obs: &mut Observation = unsafe {
            let p = sample.payload_mut().as_mut_ptr();
            std::ptr::write_bytes(p, 0, 1);
            &mut *p
        };
        fill(obs);
        unsafe { sample.assume_init() }
            .send()
            .map_err(|e| IpcError::new(format!("publishing agent {i}'s observation"), e))?;
        Ok(())
    }

    fn wake(&mut self, i: usize) -> Result<()> {
        self.ports()?.obs_wake[i]
            .notify()
            .map_err(|e| IpcError::new(format!("waking agent {i}"), e))?;
        Ok(())
    }

    fn control(&mut self, c: &Control) -> Result<()> {
        let p = self.ports()?;
        p.control
            .send_copy(*c)
            .map_err(|e| IpcError::new("publishing a control sample", e))?;
        let _ = p.control_wake.notify();
        // An agent blocks on its observation event, so that is where it is woken to read it.
        for w in &p.obs_wake {
            let _ = w.notify();
        }
        Ok(())
    }

    fn recv_action(&mut self, i: usize) -> Result<Option<Action>> {
        Ok(self.ports()?.actions[i]
            .receive()
            .map_err(|e| IpcError::new(format!("receiving agent {i}'s action"), e))?
            .map(|s| *s))
    }

    fn wait(&mut self, timeout: Duration) -> Result<()> {
        let ready = &self.ports()?.actions_ready;
        mipc::wait_result(ready.timed_wait(|_| {}, mipc::listener_timeout(timeout)))
            .map_err(|e| IpcError::new("waiting for actions", e))?;
        Ok(())
    }

    fn note_ready(&mut self, i: usize) {
        self.nodes[i] = self.ports.as_ref().and_then(|p| p.action_publisher_node(i));
    }

    fn agent_gone(&mut self, i: usize) -> bool {
        self.nodes[i].is_some_and(|id| !mipc::node_alive(&self.icfg, id))
    }

    fn agents_died(&mut self) {
        remove_dead_nodes(&self.icfg);
    }
}

/// Removes what dead iceoryx2 nodes (of any run: a crashed world, SIGKILLed agents) left
/// behind. Returns how many were removed.
pub fn remove_dead_nodes(cfg: &Config) -> usize {
    let mut removed = 0;
    let _ = Node::<Svc>::list(cfg, |state| {
        if let NodeState::Dead(view) = state
            && view.try_remove_stale_resources().is_ok()
        {
            removed += 1;
        }
        CallbackProgression::Continue
    });
    removed
}

/// A service of one run and how many of the nodes attached to it are alive.
#[derive(Debug, Clone)]
pub struct RunService {
    pub name: String,
    pub pattern: MessagingPattern,
    pub alive_nodes: usize,
    pub other_nodes: usize,
}

/// The services that exist for run `run`.
pub fn services_of_run(cfg: &Config, run: &RunId) -> Vec<RunService> {
    let prefix = format!("murmur/{}/", run.as_str());
    let mut found = Vec::new();
    let _ = <Svc as iceoryx2::service::Service>::list(cfg, |details| {
        let name = details.static_details.name().as_str();
        if name.starts_with(&prefix) {
            let nodes = details
                .dynamic_details
                .as_ref()
                .map_or(&[][..], |d| &d.nodes[..]);
            let alive_nodes = nodes
                .iter()
                .filter(|n| matches!(n, NodeState::Alive(_)))
                .count();
            found.push(RunService {
                name: name.to_string(),
                pattern: match details
                    .static_details
                    .messaging_pattern()
                    .to_string()
                    .as_str()
                {
                    "Event" => MessagingPattern::Event,
                    "RequestResponse" => MessagingPattern::RequestResponse,
                    "Blackboard" => MessagingPattern::Blackboard,
                    _ => MessagingPattern::PublishSubscribe,
                },
                alive_nodes,
                other_nodes: nodes.len() - alive_nodes,
            });
        }
        CallbackProgression::Continue
    });
    found.sort_by(|a, b| a.name.cmp(&b.name));
    found
}

/// Cleans what an earlier run with this id left behind (architecture §7: a crashed run never blocks
/// the next one). Dead nodes are removed (another process may be removing them at the same
/// time, hence the waits); agents of an earlier world that are still shutting down get
/// [`STALE_WAIT`]; remnants without any live node are then removed by force. A live swarm
/// with the same id is an error.
pub(super) fn clear_stale(node: &Node<Svc>, run: &RunId) -> Result<()> {
    let until = Instant::now() + STALE_WAIT;
    let mut orphans_since: Option<Instant> = None;
    loop {
        node.blocking_cleanup_dead_nodes(Duration::from_millis(500));
        let left = services_of_run(node.config(), run);
        if left.is_empty() {
            return Ok(());
        }
        let alive: Vec<&RunService> = left.iter().filter(|s| s.alive_nodes > 0).collect();
        if alive.is_empty() {
            // Nothing alive uses them: wait a moment (a cleanup may be finishing), then force.
            let since = *orphans_since.get_or_insert_with(Instant::now);
            if since.elapsed() >= Duration::from_secs(1) {
                for s in &left {
                    let name = mipc::service_name(&s.name)?;
                    // SAFETY: no live process is attached to the service (checked above).
                    let removed = unsafe { node.force_remove_service(&name, s.pattern) };
                    if let Err(e) = removed {
                        eprintln!("murmur-world: removing stale service {}: {e:?}", s.name);
                    }
                }
                orphans_since = None;
            }
        } else {
            orphans_since = None;
            if Instant::now() >= until {
                bail!(
                    "run id `{run}` is in use: {} service(s) of it have live processes attached \
                     (another swarm with this run id?), e.g. {} with {} live node(s)",
                    alive.len(),
                    alive[0].name,
                    alive[0].alive_nodes
                );
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Removes the services of this run that a process died while creating. iceoryx2 marks a
/// service's static config file finished by making it read-only; one a process died while
/// writing stays writable, iceoryx2 neither lists nor removes it (`force_remove_service` reads
/// it as absent), and every later `open_or_create` of that service fails with
/// `HangsInCreation`. Measured: a world SIGKILLed 0.3 s into spawning 32 agents left three
/// agents' message services so, and every later run with that id failed at start. Called after
/// [`clear_stale`] found nothing of this run alive and before anything of this run exists, so a
/// writable config of this run's names is a remnant. Returns how many were removed.
pub(super) fn remove_half_made(cfg: &Config, run: &RunId) -> usize {
    use std::os::unix::fs::PermissionsExt;
    let dir = std::path::PathBuf::from(cfg.global.root_path().to_string())
        .join(cfg.global.service.directory.to_string());
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return 0;
    };
    let needle = format!("service_name = \"murmur/{}/", run.as_str());
    let suffix = format!("{}", cfg.global.service.static_config_storage_suffix);
    let mut removed = 0;
    for e in entries.flatten() {
        let path = e.path();
        let name = e.file_name().to_string_lossy().into_owned();
        let unfinished = e
            .metadata()
            .is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o200 != 0);
        if !unfinished || !name.ends_with(suffix.trim_start_matches('.')) {
            continue;
        }
        let ours = std::fs::read_to_string(&path).is_ok_and(|t| t.contains(&needle));
        if ours && std::fs::remove_file(&path).is_ok() {
            eprintln!(
                "murmur-world: removed the half-made service config {name} of an earlier run"
            );
            removed += 1;
        }
    }
    removed
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn a_service_that_exists_already_says_how_to_start_agents_by_hand() {
        use iceoryx2::service::builder::event::EventCreateError;
        let e = creating("creating event x".into())(EventCreateError::AlreadyExists);
        assert_eq!(
            format!("{e:#}"),
            "the world must create its services: with --no-spawn, start the agents only once \
             the world is waiting for them: iceoryx2: creating event x: \
             EventCreateError::AlreadyExists"
        );
        assert!(matches!(
            e.downcast_ref::<IpcError>(),
            Some(IpcError::AlreadyExists { .. })
        ));
        let e = creating("creating event x".into())(EventCreateError::InternalFailure);
        assert_eq!(
            format!("{e:#}"),
            "iceoryx2: creating event x: EventCreateError::InternalFailure"
        );
    }

    #[test]
    fn only_unfinished_configs_of_this_run_are_removed() {
        let cfg = mipc::config(2);
        let dir = std::path::PathBuf::from(cfg.global.root_path().to_string())
            .join(cfg.global.service.directory.to_string());
        std::fs::create_dir_all(&dir).unwrap();
        let tag = format!("halfmade-{}", std::process::id());
        let run = RunId::new(&tag).unwrap();
        let other = format!("{tag}x");
        let write = |file: &str, service: &str, mode: u32| {
            let p = dir.join(file);
            std::fs::write(&p, format!("service_name = \"{service}\"\n")).unwrap();
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).unwrap();
            p
        };
        let half = write(
            &format!("iox2_{tag}-a.service"),
            &format!("murmur/{tag}/agent/0/msg"),
            0o600,
        );
        let done = write(
            &format!("iox2_{tag}-b.service"),
            &format!("murmur/{tag}/agent/1/msg"),
            0o400,
        );
        let theirs = write(
            &format!("iox2_{tag}-c.service"),
            &format!("murmur/{other}/agent/0/msg"),
            0o600,
        );
        assert_eq!(remove_half_made(&cfg, &run), 1);
        assert!(
            !half.exists(),
            "the unfinished config of this run is removed"
        );
        assert!(
            done.exists(),
            "a finished one is left to iceoryx2's own cleanup"
        );
        assert!(theirs.exists(), "another run's is not touched");
        for p in [done, theirs] {
            let _ = std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600));
            let _ = std::fs::remove_file(p);
        }
    }
}
