//! The command line of `murmur-agent`: part of the contract between the world and its agents,
//! so it lives here, once. The world fills in an [`AgentArgs`] and spawns
//! `murmur-agent` with [`AgentArgs::to_argv`]; the agent parses the same struct with clap.

use crate::argv::Argv;
use crate::{CommMode, PolicyKind, SchedPolicy, TickMode, Transport};
use std::ffi::OsString;
use std::path::PathBuf;

/// The flags of one agent process (the world passes these when it spawns an agent; a user
/// starting agents by hand for `--no-spawn` passes the same).
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "cli", derive(clap::Parser))]
#[cfg_attr(
    feature = "cli",
    command(
        name = "murmur-agent",
        version,
        about = "One murmur robot as its own process"
    )
)]
pub struct AgentArgs {
    /// Run id of the swarm (all service names are scoped by it).
    #[cfg_attr(feature = "cli", arg(long))]
    pub run_id: String,
    /// This agent's id (0-based).
    #[cfg_attr(feature = "cli", arg(long))]
    pub id: u32,
    /// Number of agents in the swarm (sizes the iceoryx2 limits).
    #[cfg_attr(feature = "cli", arg(long))]
    pub agents: usize,
    /// The policy (the names: [`PolicyKind::names`], which the help lists).
    #[cfg_attr(
        feature = "cli",
        arg(long, default_value_t, help = format!("Policy: {}", PolicyKind::names()))
    )]
    pub policy: PolicyKind,
    /// Model directory of `--policy learned` (encoder.onnx + actor.onnx); default: the
    /// shipped model under models/. Other policies ignore it. The agent loads it and, if it
    /// cannot, says why in its ready sample (the world then ends the run as bad input).
    #[cfg_attr(feature = "cli", arg(long))]
    pub model: Option<PathBuf>,
    /// Whom to ask for messages: selective (the policy's choice), broadcast, none.
    #[cfg_attr(feature = "cli", arg(long, default_value_t))]
    pub comm: CommMode,
    /// How long to wait for replies each tick, milliseconds. In lockstep it is simulated: a
    /// reply the channel delays by this much is late; the real wait is at least 2 s, so that
    /// results do not depend on machine load.
    #[cfg_attr(feature = "cli", arg(long, default_value_t = crate::DEFAULT_COMM_DEADLINE_MS))]
    pub comm_deadline_ms: u64,
    /// The world's tick mode: lockstep or realtime. The channel's verdicts come with each
    /// observation; in lockstep a lost or late request is not sent (time is simulated), in
    /// realtime the agent waits out its deadline for it, as on a real radio.
    #[cfg_attr(feature = "cli", arg(long, default_value_t))]
    pub mode: TickMode,
    /// Thread scheduling: realtime (the message server, and the wait for replies, in
    /// SCHED_FIFO where allowed, else the server at nice -10) or default (no change).
    #[cfg_attr(feature = "cli", arg(long, default_value_t))]
    pub sched: SchedPolicy,
    /// Before blocking for replies, poll for them this many microseconds (for machines with
    /// a core per process; 0 = block at once, the default: spinning on shared cores only
    /// steals the time the peers need to answer).
    #[cfg_attr(feature = "cli", arg(long, default_value_t = 0))]
    pub spin_us: u64,
    /// Close the ports to a peer once it has gone unasked for this many ticks (0 = never).
    /// A peer asked again later is reopened before its request, outside the comm deadline.
    #[cfg_attr(feature = "cli", arg(long, default_value_t = crate::DEFAULT_PORT_IDLE_TICKS))]
    pub port_idle_ticks: u32,
    /// What carries the samples: iceoryx2 (shared memory, this host) or zenoh (the network).
    #[cfg_attr(feature = "cli", arg(long, default_value_t))]
    pub transport: Transport,
    /// With `--transport zenoh`: the world's endpoints to connect to (repeatable), e.g.
    /// tcp/198.18.0.1:7447.
    #[cfg_attr(feature = "cli", arg(long = "zenoh-connect", value_name = "ENDPOINT"))]
    pub zenoh_connect: Vec<String>,
    /// With `--transport zenoh`: mutual TLS with DIR/ca.pem and this agent's own
    /// DIR/agent-ID.pem / .key (`murmur certs`); the endpoints are then quic/HOST:PORT.
    #[cfg_attr(feature = "cli", arg(long = "zenoh-tls", value_name = "DIR"))]
    pub zenoh_tls: Option<std::path::PathBuf>,
}

/// Longest reply poll before blocking (`--spin-us`), microseconds: beyond a few ms spinning
/// is a busy loop. Both the world (for `murmur run`'s flag) and the agent check it.
pub const MAX_SPIN_US: u64 = 5_000;

impl AgentArgs {
    /// The flags that make `murmur-agent` parse exactly this (every field, defaults included,
    /// so the child never depends on its own defaults).
    pub fn to_argv(&self) -> Vec<OsString> {
        Argv::new()
            .flag("--run-id", &self.run_id)
            .flag("--id", self.id)
            .flag("--agents", self.agents)
            .flag("--policy", self.policy)
            .opt_path("--model", self.model.as_deref())
            .flag("--comm", self.comm)
            .flag("--comm-deadline-ms", self.comm_deadline_ms)
            .flag("--mode", self.mode)
            .flag("--sched", self.sched)
            .flag("--spin-us", self.spin_us)
            .flag("--port-idle-ticks", self.port_idle_ticks)
            .flag("--transport", self.transport)
            .each("--zenoh-connect", self.zenoh_connect.iter())
            .opt_path("--zenoh-tls", self.zenoh_tls.as_deref())
            .into_vec()
    }
}

#[cfg(all(test, feature = "cli"))]
mod tests {
    use super::*;
    use clap::Parser;

    #[test]
    fn to_argv_parses_back_to_the_same_args() {
        let a = AgentArgs {
            run_id: "r-1".into(),
            id: 3,
            agents: 8,
            policy: PolicyKind::Learned,
            model: Some("/models/a b".into()),
            comm: CommMode::Broadcast,
            comm_deadline_ms: 15,
            mode: TickMode::Realtime,
            sched: SchedPolicy::Default,
            spin_us: 50,
            port_idle_ticks: 7,
            transport: Transport::Zenoh,
            zenoh_connect: vec!["tcp/198.18.0.1:7447".into(), "tcp/[fd00::1]:7447".into()],
            zenoh_tls: Some("/etc/murmur certs".into()),
        };
        let mut argv = vec![OsString::from(crate::AGENT_BINARY)];
        argv.extend(a.to_argv());
        assert_eq!(AgentArgs::try_parse_from(argv).unwrap(), a);
        let b = AgentArgs {
            model: None,
            zenoh_tls: None,
            ..a
        };
        let mut argv = vec![OsString::from(crate::AGENT_BINARY)];
        argv.extend(b.to_argv());
        assert_eq!(AgentArgs::try_parse_from(argv).unwrap(), b);
    }
}
