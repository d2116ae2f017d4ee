//! The command line of a swarm run (`murmur-world` and `murmur run` share it), and its
//! validation. Everything a user can get wrong is checked here, before any service is created
//! or any process spawned (architecture §7); a refusal names the flag or field and the value.

pub use crate::BadInput;
use crate::channel::{ChannelConfig, Model};
use crate::scenario::{Scenario, ScenarioArgs, ScenarioOptions, resolve};
use crate::sensing::SensingConfig;
use murmur_protocol::agent_cli::{AgentArgs, MAX_SPIN_US};
use murmur_protocol::argv::Argv;
use murmur_protocol::{CommMode, MAX_TICKS, PolicyKind, RunId, SchedPolicy, TickMode, Transport};
use std::ffi::OsString;
use std::path::PathBuf;
use std::time::Duration;

/// The flags of a swarm run, as typed. [`RunConfig::parse_and_validate`] turns them into a
/// checked [`RunConfig`].
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// Built-in scenario name (circle, formation, obstacles, free, intersection, narrow,
    /// sparse, crossing, pair-parallel, pair-opposite) or a path to a TOML scenario file.
    #[arg(long)]
    pub scenario: String,
    #[command(flatten)]
    pub scenario_args: ScenarioArgs,
    // Text here, parsed in `RunConfig::parse_and_validate`, so that a bad name is refused as
    // `--policy = NAME: ...` like every other flag; the help lists the names from their table.
    #[arg(
        long,
        default_value_t = PolicyKind::default().to_string(),
        help = format!("Policy every agent runs: {}", PolicyKind::names())
    )]
    pub policy: String,
    /// Model directory of `--policy learned` (default: the shipped model in models/). The
    /// agents load it; one that cannot ends the run before its first tick (exit 2).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Whom every agent asks for messages: selective, broadcast, none.
    #[arg(long, default_value_t)]
    pub comm: CommMode,
    /// Tick pacing: lockstep (deterministic) or realtime (wall clock, deadlines).
    #[arg(long, default_value_t)]
    pub mode: TickMode,
    /// Agents' thread scheduling: realtime (message servers, and each agent's wait for
    /// replies, in SCHED_FIFO where allowed, else the servers at nice -10; summary.json says
    /// what they got) or default (no change, the baseline). Unset: realtime with --mode
    /// realtime, default with --mode lockstep (no deadline to meet there, and the class
    /// changes cost a lockstep run about 15 % of its ticking time).
    #[arg(long)]
    pub sched: Option<SchedPolicy>,
    /// Agents poll for replies this many microseconds before blocking (0 = never; only for
    /// machines with a core per process).
    #[arg(long, default_value_t = 0)]
    pub spin_us: u64,
    /// Agents close the ports to a peer unasked for this many ticks (0 = never); a peer asked
    /// again is reopened before its request, outside the comm deadline (summary.json `ports`).
    #[arg(long, default_value_t = murmur_protocol::DEFAULT_PORT_IDLE_TICKS)]
    pub port_idle_ticks: u32,
    /// Seed of the scenario noise and of every agent.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output directory for summary.json, recording.bin and the agents' logs
    /// (default: runs/<run id>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Run id scoping every service name (default: murmur-<pid>-<unix ms>).
    #[arg(long)]
    pub run_id: Option<String>,
    /// Wall-clock planning cycle in realtime mode, ms (the physics always steps 0.1 s).
    #[arg(long, default_value_t = 100)]
    pub dt_ms: u64,
    /// How long an agent waits for replies before acting on what it has, ms.
    #[arg(long, default_value_t = 20)]
    pub comm_deadline_ms: u64,
    /// Spawn no agents: wait for agents started by hand (start the world first).
    #[arg(long)]
    pub no_spawn: bool,
    /// Agents not to spawn, started elsewhere (another host, with --transport zenoh), e.g.
    /// 4-7 or 2,5: the world spawns the others and waits for these as for --no-spawn.
    #[arg(long, value_name = "IDS")]
    pub remote_agents: Option<String>,
    /// The agent executable (default: murmur-agent next to this executable).
    #[arg(long)]
    pub agent_bin: Option<PathBuf>,
    /// The radio channel between the agents: a preset (ideal, wifi-open, wifi-indoor, lossy),
    /// drop:P, disk:METRES, or a TOML file (architecture §13). Seeded by --seed.
    #[arg(long, default_value = "ideal")]
    pub channel: String,
    /// What robots sense of each other: a preset (full, lidar, lidar-robots, camera) or a TOML
    /// file (architecture §15); noise seeded by --seed.
    #[arg(long, default_value = "full")]
    pub sensing: String,
    /// Fault: lose each exchange with this probability (sets the channel's uniform `loss`).
    #[arg(long)]
    pub drop_replies: Option<f64>,
    /// Fault: delay each reply by this many ms (sets the channel's `delay.base_ms`).
    #[arg(long)]
    pub reply_delay_ms: Option<u64>,
    /// Fault: SIGKILL agent ID at the start of tick TICK (repeatable), e.g. 3@20.
    #[arg(long = "kill-agent", value_name = "ID@TICK")]
    pub kill_agent: Vec<String>,
    /// Seconds to wait for every agent's READY (and, in lockstep, for any one action).
    #[arg(long, default_value_t = 20.0)]
    pub ready_timeout_s: f64,
    /// What carries the samples: iceoryx2 (shared memory, one host) or zenoh (TCP between
    /// hosts; the world is the router, agents connect to it).
    #[arg(long, default_value_t)]
    pub transport: Transport,
    /// With --transport zenoh: where the world listens (repeatable; default
    /// tcp/127.0.0.1:0, port 0 = a free one). Agents on other hosts connect here.
    #[arg(long = "zenoh-listen", value_name = "ENDPOINT")]
    pub zenoh_listen: Vec<String>,
    /// With --transport zenoh: mutual TLS with the certificates in DIR (`murmur certs`
    /// writes it: ca.pem, world.pem/.key, agent-I.pem/.key), and access control from the run
    /// (each robot may speak only as itself). The endpoints are then quic/HOST:PORT (TLS 1.3
    /// over QUIC).
    #[arg(long = "zenoh-tls", value_name = "DIR")]
    pub zenoh_tls: Option<PathBuf>,
    /// With --transport zenoh: allow listening on a non-loopback address without TLS (anyone
    /// who reaches the port can then read and forge every sample; SECURITY.md).
    #[arg(long = "zenoh-insecure")]
    pub zenoh_insecure: bool,
}

/// A fault to inject: SIGKILL agent `agent` at the start of tick `tick`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Kill {
    pub agent: u32,
    pub tick: u32,
}

/// A checked swarm run: everything [`crate::swarm::run`] needs.
#[derive(Debug, Clone)]
pub struct RunConfig {
    /// `--scenario` as given (name or file path), and the overrides, kept to forward them.
    pub scenario_arg: String,
    pub scenario_args: ScenarioArgs,
    pub options: ScenarioOptions,
    pub scenario: Scenario,
    pub agents: usize,
    pub policy: PolicyKind,
    /// `--model`, made absolute (agents may be started from elsewhere).
    pub model: Option<PathBuf>,
    pub comm: CommMode,
    pub mode: TickMode,
    pub sched: SchedPolicy,
    pub spin_us: u64,
    pub port_idle_ticks: u32,
    pub seed: u64,
    pub out: PathBuf,
    pub run_id: RunId,
    pub dt: Duration,
    pub comm_deadline_ms: u64,
    /// The agent executable, or `None` with `--no-spawn`.
    pub agent_bin: Option<PathBuf>,
    /// Per agent: started elsewhere (`--remote-agents`, or all with `--no-spawn`), not spawned.
    pub remote: Vec<bool>,
    /// `--channel` as given, and the channel it resolved to with the fault flags applied.
    pub channel_arg: String,
    pub channel: ChannelConfig,
    /// `--sensing` as given, and the model it resolved to.
    pub sensing_arg: String,
    pub sensing: SensingConfig,
    pub drop_replies: Option<f64>,
    pub reply_delay_ms: Option<u64>,
    pub kills: Vec<Kill>,
    pub ready_timeout: Duration,
    pub transport: Transport,
    /// `--zenoh-listen` with free ports chosen for `:0` (empty with iceoryx2).
    pub zenoh_listen: Vec<String>,
    /// `--zenoh-tls` made absolute (its files checked readable).
    pub zenoh_tls: Option<PathBuf>,
    pub zenoh_insecure: bool,
}

/// Longest delay or deadline a flag may ask for, ms: anything longer is a typo, not a setup.
const MAX_MS: u64 = 60_000;

/// The default run id: unique per process and millisecond.
pub fn default_run_id() -> String {
    let ms = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis());
    format!("murmur-{}-{ms}", std::process::id())
}

/// `name` next to the running executable (where cargo puts every binary of the workspace).
pub fn sibling_executable(name: &str) -> Result<PathBuf, String> {
    let exe = std::env::current_exe().map_err(|e| format!("locating this executable: {e}"))?;
    let dir = exe
        .parent()
        .ok_or_else(|| format!("{} has no parent directory", exe.display()))?;
    Ok(dir.join(name))
}

fn is_executable(p: &std::path::Path) -> bool {
    use std::os::unix::fs::PermissionsExt;
    std::fs::metadata(p).is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
}

fn parse_kill(s: &str, agents: usize) -> Result<Kill, BadInput> {
    let bad = |why: &str| BadInput(format!("--kill-agent = {s}: {why}"));
    let (id, tick) = s
        .split_once('@')
        .ok_or_else(|| bad("expected ID@TICK, e.g. 3@20"))?;
    let agent: u32 = id
        .trim()
        .parse()
        .map_err(|_| bad("ID must be a non-negative integer"))?;
    let tick: u32 = tick
        .trim()
        .parse()
        .map_err(|_| bad("TICK must be a non-negative integer"))?;
    if agent as usize >= agents {
        return Err(bad(&format!(
            "agent id {agent} does not exist (the scenario has {agents} agents, ids 0..{})",
            agents - 1
        )));
    }
    if tick >= MAX_TICKS {
        return Err(bad(&format!(
            "tick {tick} is past the episode limit of {MAX_TICKS} ticks"
        )));
    }
    Ok(Kill { agent, tick })
}

impl RunConfig {
    /// Checks every flag and resolves the scenario; creates nothing and spawns nothing, and
    /// loads no model (the agents do, and refuse in their ready sample if it fails).
    pub fn parse_and_validate(a: RunArgs) -> Result<RunConfig, BadInput> {
        let options = a.scenario_args.options(a.seed);
        let scenario = resolve(&a.scenario, &options)
            .map_err(|e| BadInput(format!("--scenario = {}: {e}", a.scenario)))?;
        let agents = scenario.agents.len();
        let policy: PolicyKind = a
            .policy
            .parse()
            .map_err(|e| BadInput(format!("--policy = {}: {e}", a.policy)))?;
        let model = a
            .model
            .as_deref()
            .map(|p| {
                std::path::absolute(p)
                    .map_err(|e| BadInput(format!("--model = {}: {e}", p.display())))
            })
            .transpose()?;
        check_timing(&a)?;
        check_faults(&a)?;
        let channel = channel_with_faults(&a)?;
        let sensing = SensingConfig::resolve(&a.sensing)
            .map_err(|e| BadInput(format!("--sensing = {}: {e}", a.sensing)))?;
        let zenoh_listen = zenoh_endpoints(&a)?;
        let zenoh_tls = zenoh_tls(&a)?;
        let remote = parse_remote(a.remote_agents.as_deref(), agents, a.no_spawn)?;
        let kills = parse_kills(&a.kill_agent, agents, &remote, a.transport)?;
        let run_id = RunId::new(a.run_id.as_deref().unwrap_or(&default_run_id()))
            .map_err(|e| BadInput(format!("--run-id: {e}")))?;
        let agent_bin = agent_bin(a.no_spawn, a.agent_bin)?;
        let out = a
            .out
            .unwrap_or_else(|| PathBuf::from("runs").join(run_id.as_str()));
        if out.exists() && !out.is_dir() {
            return Err(BadInput(format!(
                "--out = {}: exists and is not a directory",
                out.display()
            )));
        }
        Ok(RunConfig {
            scenario_arg: a.scenario,
            scenario_args: a.scenario_args,
            options,
            scenario,
            agents,
            policy,
            model,
            comm: a.comm,
            mode: a.mode,
            sched: a.sched.unwrap_or(match a.mode {
                TickMode::Realtime => SchedPolicy::Realtime,
                TickMode::Lockstep => SchedPolicy::Default,
            }),
            spin_us: a.spin_us,
            port_idle_ticks: a.port_idle_ticks,
            seed: a.seed,
            out,
            run_id,
            dt: Duration::from_millis(a.dt_ms),
            comm_deadline_ms: a.comm_deadline_ms,
            agent_bin,
            remote,
            channel_arg: a.channel,
            sensing_arg: a.sensing,
            sensing,
            channel,
            drop_replies: a.drop_replies,
            reply_delay_ms: a.reply_delay_ms,
            kills,
            ready_timeout: Duration::from_secs_f64(a.ready_timeout_s),
            transport: a.transport,
            zenoh_listen,
            zenoh_tls,
            zenoh_insecure: a.zenoh_insecure,
        })
    }

    /// The ids of the agents started elsewhere (`--remote-agents`, or all with `--no-spawn`).
    pub fn remote_ids(&self) -> Vec<String> {
        (0..self.agents)
            .filter(|&i| self.remote[i])
            .map(|i| i.to_string())
            .collect()
    }

    /// The flags that reproduce this configuration exactly (defaults resolved: run id, output
    /// directory, agent executable), e.g. to hand it from `murmur run` to `murmur-world`.
    pub fn to_args(&self) -> Vec<OsString> {
        let argv = Argv::new().flag("--scenario", &self.scenario_arg);
        self.scenario_args
            .to_argv(argv)
            .flag("--policy", self.policy)
            .opt_path("--model", self.model.as_deref())
            .flag("--comm", self.comm)
            .flag("--mode", self.mode)
            .flag("--sched", self.sched)
            .flag("--spin-us", self.spin_us)
            .flag("--port-idle-ticks", self.port_idle_ticks)
            .flag("--seed", self.seed)
            .path("--out", &self.out)
            .flag("--run-id", &self.run_id)
            .flag("--dt-ms", self.dt.as_millis())
            .flag("--comm-deadline-ms", self.comm_deadline_ms)
            .opt_path("--agent-bin", self.agent_bin.as_deref())
            .switch("--no-spawn", self.agent_bin.is_none())
            .opt(
                "--remote-agents",
                (self.agent_bin.is_some() && self.remote.iter().any(|&r| r))
                    .then(|| self.remote_ids().join(",")),
            )
            .flag("--channel", &self.channel_arg)
            .flag("--sensing", &self.sensing_arg)
            .opt("--drop-replies", self.drop_replies)
            .opt("--reply-delay-ms", self.reply_delay_ms)
            .each(
                "--kill-agent",
                self.kills.iter().map(|k| format!("{}@{}", k.agent, k.tick)),
            )
            .flag("--ready-timeout-s", self.ready_timeout.as_secs_f64())
            .flag("--transport", self.transport)
            .each("--zenoh-listen", self.zenoh_listen.iter())
            .opt_path("--zenoh-tls", self.zenoh_tls.as_deref())
            .switch("--zenoh-insecure", self.zenoh_insecure)
            .into_vec()
    }

    /// The flags of agent `i` (the murmur-agent contract).
    pub fn agent_args(&self, i: usize) -> AgentArgs {
        AgentArgs {
            run_id: self.run_id.as_str().to_string(),
            id: i as u32,
            agents: self.agents,
            policy: self.policy,
            model: self.model.clone(),
            comm: self.comm,
            comm_deadline_ms: self.comm_deadline_ms,
            mode: self.mode,
            sched: self.sched,
            spin_us: self.spin_us,
            port_idle_ticks: self.port_idle_ticks,
            transport: self.transport,
            zenoh_connect: self.zenoh_listen.iter().map(|e| connectable(e)).collect(),
            zenoh_tls: self.zenoh_tls.clone(),
        }
    }
}

/// Where a local agent connects to reach a world listening on `endpoint`: the same, with a
/// wildcard address replaced by loopback.
fn connectable(endpoint: &str) -> String {
    let Some((scheme, addr)) = endpoint.split_once('/') else {
        return endpoint.to_string();
    };
    let addr = addr
        .replacen("0.0.0.0:", "127.0.0.1:", 1)
        .replacen("[::]:", "[::1]:", 1);
    format!("{scheme}/{addr}")
}

/// `--zenoh-listen` checked and with free ports chosen (the agents are told the port before
/// the world listens); refused with iceoryx2, where it would mean nothing.
fn zenoh_endpoints(a: &RunArgs) -> Result<Vec<String>, BadInput> {
    match a.transport {
        Transport::Iceoryx2 if !a.zenoh_listen.is_empty() => Err(BadInput(format!(
            "--zenoh-listen = {}: only with --transport zenoh",
            a.zenoh_listen[0]
        ))),
        Transport::Iceoryx2 if a.zenoh_insecure => Err(BadInput(
            "--zenoh-insecure: only with --transport zenoh".to_string(),
        )),
        Transport::Iceoryx2 => Ok(Vec::new()),
        Transport::Zenoh => {
            let scheme = if a.zenoh_tls.is_some() { "quic" } else { "tcp" };
            let given = if a.zenoh_listen.is_empty() {
                vec![format!("{scheme}/127.0.0.1:0")]
            } else {
                a.zenoh_listen.clone()
            };
            given
                .iter()
                .map(|e| {
                    check_endpoint(e, scheme, a.zenoh_insecure)?;
                    murmur_protocol::zenoh_link::resolve_port(e)
                        .map_err(|why| BadInput(format!("--zenoh-listen = {why}")))
                })
                .collect()
        }
    }
}

/// One `--zenoh-listen` endpoint against the run's security: QUIC (TLS 1.3) endpoints exactly
/// when `--zenoh-tls` is given (a tcp/ one beside them would be a way in without a
/// certificate), and plain TCP on anything but loopback only when the user said
/// `--zenoh-insecure`.
fn check_endpoint(e: &str, scheme: &str, insecure: bool) -> Result<(), BadInput> {
    let given = e.split_once('/').map(|(s, _)| s);
    if given == Some("tls") {
        return Err(BadInput(format!(
            "--zenoh-listen = {e}: murmur does not use Zenoh's tls/ link (1.10 reads and \
             writes one TLS stream from two tasks at once, eclipse-zenoh/zenoh#2557, which \
             aborted agents); with --zenoh-tls use quic/HOST:PORT, the same certificates over \
             QUIC"
        )));
    }
    let Some(given) = given.filter(|s| matches!(*s, "tcp" | "quic")) else {
        return Err(BadInput(format!(
            "--zenoh-listen = {e}: expected {scheme}/HOST:PORT"
        )));
    };
    if given != scheme {
        return Err(BadInput(if scheme == "quic" {
            format!(
                "--zenoh-listen = {e}: with --zenoh-tls every endpoint is quic/HOST:PORT (a tcp/ \
                 endpoint would let anyone in without a certificate)"
            )
        } else {
            format!("--zenoh-listen = {e}: a quic/ endpoint needs --zenoh-tls DIR (murmur certs)")
        }));
    }
    if scheme == "tcp" && !insecure && !murmur_protocol::zenoh_link::is_loopback(e) {
        return Err(BadInput(format!(
            "--zenoh-listen = {e}: plain TCP on a non-loopback address lets anyone who reaches \
             the port read every robot's observation and forge actions, replies and control \
             samples; give --zenoh-tls DIR (certificates from `murmur certs`) with \
             quic/HOST:PORT, or --zenoh-insecure on a network you trust (SECURITY.md)"
        )));
    }
    Ok(())
}

/// `--zenoh-tls` checked: only with zenoh, and holding the world's files.
fn zenoh_tls(a: &RunArgs) -> Result<Option<PathBuf>, BadInput> {
    let Some(dir) = &a.zenoh_tls else {
        return Ok(None);
    };
    if a.transport != Transport::Zenoh {
        return Err(BadInput(format!(
            "--zenoh-tls = {}: only with --transport zenoh",
            dir.display()
        )));
    }
    if a.zenoh_insecure {
        return Err(BadInput(
            "--zenoh-insecure with --zenoh-tls: choose one".to_string(),
        ));
    }
    let dir = std::path::absolute(dir)
        .map_err(|e| BadInput(format!("--zenoh-tls = {}: {e}", dir.display())))?;
    murmur_protocol::zenoh_link::TlsFiles::in_dir(
        &dir,
        murmur_protocol::zenoh_link::WORLD_CERT_NAME,
    )
    .map_err(BadInput)?;
    Ok(Some(dir))
}

fn check_timing(a: &RunArgs) -> Result<(), BadInput> {
    if a.dt_ms == 0 || a.dt_ms > MAX_MS {
        return Err(BadInput(format!(
            "--dt-ms = {}: must be in 1..={MAX_MS}",
            a.dt_ms
        )));
    }
    if a.comm_deadline_ms > MAX_MS {
        return Err(BadInput(format!(
            "--comm-deadline-ms = {}: must be in 0..={MAX_MS}",
            a.comm_deadline_ms
        )));
    }
    if a.mode == TickMode::Realtime && a.comm_deadline_ms >= a.dt_ms {
        return Err(BadInput(format!(
            "--comm-deadline-ms = {}: must be shorter than the realtime cycle --dt-ms = {}",
            a.comm_deadline_ms, a.dt_ms
        )));
    }
    if a.spin_us > MAX_SPIN_US {
        return Err(BadInput(format!(
            "--spin-us = {}: must be in 0..={MAX_SPIN_US} (beyond that it is a busy loop)",
            a.spin_us
        )));
    }
    if !(a.ready_timeout_s.is_finite() && a.ready_timeout_s > 0.0 && a.ready_timeout_s <= 600.0) {
        return Err(BadInput(format!(
            "--ready-timeout-s = {}: must be in (0, 600]",
            a.ready_timeout_s
        )));
    }
    Ok(())
}

fn check_faults(a: &RunArgs) -> Result<(), BadInput> {
    if let Some(p) = a.drop_replies
        && !(p.is_finite() && (0.0..=1.0).contains(&p))
    {
        return Err(BadInput(format!(
            "--drop-replies = {p}: must be a probability in [0, 1]"
        )));
    }
    if let Some(d) = a.reply_delay_ms
        && d > MAX_MS
    {
        return Err(BadInput(format!(
            "--reply-delay-ms = {d}: must be in 0..={MAX_MS}"
        )));
    }
    Ok(())
}

/// `--channel`, with `--drop-replies` and `--reply-delay-ms` written over its loss and base
/// delay (an ideal channel given a loss becomes `drop`).
fn channel_with_faults(a: &RunArgs) -> Result<ChannelConfig, BadInput> {
    let mut c = ChannelConfig::resolve(&a.channel)
        .map_err(|e| BadInput(format!("--channel = {}: {e}", a.channel)))?;
    if let Some(p) = a.drop_replies {
        c.loss = p;
        if c.model == Model::Ideal {
            c.model = Model::Drop;
        }
    }
    if let Some(d) = a.reply_delay_ms {
        c.delay.base_ms = d as f64;
    }
    c.validate()
        .map_err(|e| BadInput(format!("--channel = {}: {e}", a.channel)))?;
    Ok(c)
}

/// `--remote-agents` as one flag per agent: `A-B` ranges and single ids, comma separated.
fn parse_remote(spec: Option<&str>, agents: usize, no_spawn: bool) -> Result<Vec<bool>, BadInput> {
    let mut remote = vec![no_spawn; agents];
    let Some(spec) = spec else { return Ok(remote) };
    let bad = |why: String| BadInput(format!("--remote-agents = {spec}: {why}"));
    for part in spec.split(',').map(str::trim) {
        let (lo, hi) = match part.split_once('-') {
            Some((a, b)) => (a.trim(), b.trim()),
            None => (part, part),
        };
        let (Ok(lo), Ok(hi)) = (lo.parse::<usize>(), hi.parse::<usize>()) else {
            return Err(bad(format!("`{part}` is not an id or a range A-B")));
        };
        if lo > hi || hi >= agents {
            return Err(bad(format!(
                "`{part}` is outside the swarm's ids 0..{}",
                agents - 1
            )));
        }
        remote[lo..=hi].iter_mut().for_each(|r| *r = true);
    }
    Ok(remote)
}

/// `--kill-agent` specs, checked. An agent the world does not spawn can only be killed where a
/// control sample reaches it (`transport`): agents started by hand on this host over iceoryx2
/// are the user's to kill.
fn parse_kills(
    specs: &[String],
    agents: usize,
    remote: &[bool],
    transport: Transport,
) -> Result<Vec<Kill>, BadInput> {
    let mut kills = Vec::new();
    for s in specs {
        let k = parse_kill(s, agents)?;
        if kills.iter().any(|o: &Kill| o.agent == k.agent) {
            return Err(BadInput(format!(
                "--kill-agent = {s}: agent {} is already killed by an earlier --kill-agent",
                k.agent
            )));
        }
        kills.push(k);
    }
    if transport == Transport::Iceoryx2
        && let Some(k) = kills.iter().find(|k| remote[k.agent as usize])
    {
        return Err(BadInput(format!(
            "--kill-agent = {}@{}: agent {} is not spawned by this world (--no-spawn or \
             --remote-agents); over iceoryx2 the world kills only agents it spawned \
             (with --transport zenoh it tells them to die)",
            k.agent, k.tick, k.agent
        )));
    }
    Ok(kills)
}

/// The agent executable to spawn, or `None` with `--no-spawn`.
fn agent_bin(no_spawn: bool, given: Option<PathBuf>) -> Result<Option<PathBuf>, BadInput> {
    if no_spawn {
        if given.is_some() {
            return Err(BadInput(
                "--agent-bin: not used with --no-spawn (nothing is spawned)".into(),
            ));
        }
        return Ok(None);
    }
    let p = match given {
        Some(p) => p,
        None => sibling_executable(murmur_protocol::AGENT_BINARY).map_err(BadInput)?,
    };
    if !is_executable(&p) {
        return Err(BadInput(format!(
            "--agent-bin = {}: no such executable (build it: cargo build -p murmur-agent)",
            p.display()
        )));
    }
    Ok(Some(p))
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: RunArgs,
    }

    fn check(extra: &[&str]) -> Result<RunConfig, BadInput> {
        let mut argv = vec![
            "t",
            "--scenario",
            "circle",
            "--agents",
            "4",
            "--no-spawn",
            "--out",
            "/tmp/murmur-config-test",
        ];
        argv.extend_from_slice(extra);
        RunConfig::parse_and_validate(Cli::try_parse_from(argv).unwrap().args)
    }

    fn err(extra: &[&str]) -> String {
        check(extra).unwrap_err().0
    }

    #[test]
    fn defaults_validate() {
        let c = check(&[]).unwrap();
        assert_eq!(c.agents, 4);
        assert_eq!(c.mode, TickMode::Lockstep);
        assert_eq!(c.sched, SchedPolicy::Default);
        assert!(c.run_id.as_str().starts_with("murmur-"));
        assert!(c.agent_bin.is_none());
    }

    #[test]
    fn flags_are_named_with_their_values() {
        assert!(err(&["--drop-replies", "1.5"]).starts_with("--drop-replies = 1.5"));
        assert!(err(&["--dt-ms", "0"]).starts_with("--dt-ms = 0"));
        assert!(err(&["--run-id", "a/b"]).contains("a/b"));
        assert!(err(&["--ready-timeout-s", "0"]).starts_with("--ready-timeout-s = 0"));
        assert!(
            err(&["--mode", "realtime", "--comm-deadline-ms", "100"])
                .starts_with("--comm-deadline-ms = 100")
        );
    }

    #[test]
    fn zenoh_listens_beyond_loopback_only_with_tls_or_said_insecure() {
        let z = |extra: &[&str]| {
            let mut a = vec!["--transport", "zenoh"];
            a.extend_from_slice(extra);
            check(&a)
        };
        let e = z(&["--zenoh-listen", "tcp/0.0.0.0:7447"]).unwrap_err().0;
        assert!(
            e.starts_with("--zenoh-listen = tcp/0.0.0.0:7447: plain TCP on a non-loopback")
                && e.contains("--zenoh-insecure")
                && e.contains("--zenoh-tls"),
            "{e}"
        );
        let c = z(&["--zenoh-listen", "tcp/0.0.0.0:7447", "--zenoh-insecure"]).unwrap();
        assert!(c.zenoh_insecure);
        assert!(c.to_args().contains(&OsString::from("--zenoh-insecure")));
        // Loopback needs neither; the default listens there.
        assert_eq!(
            z(&[]).unwrap().zenoh_listen[0].split(':').next(),
            Some("tcp/127.0.0.1")
        );
        assert!(z(&["--zenoh-listen", "tcp/[::1]:7447"]).is_ok());
        // Zenoh's tls/ link is refused by name, and quic/ needs certificates.
        let e = z(&["--zenoh-listen", "tls/0.0.0.0:7447"]).unwrap_err().0;
        assert!(
            e.contains("eclipse-zenoh/zenoh#2557") && e.contains("quic/"),
            "{e}"
        );
        let e = z(&["--zenoh-listen", "quic/0.0.0.0:7447"]).unwrap_err().0;
        assert!(e.contains("needs --zenoh-tls"), "{e}");
        // --zenoh-tls names its missing file, and refuses tcp/ beside it.
        let e = z(&["--zenoh-tls", "/nonexistent-murmur-certs"])
            .unwrap_err()
            .0;
        assert!(e.contains("ca.pem") && e.contains("murmur certs"), "{e}");
        let e = check(&["--zenoh-insecure"]).unwrap_err().0;
        assert!(
            e.starts_with("--zenoh-insecure: only with --transport zenoh"),
            "{e}"
        );
    }

    #[test]
    fn a_bad_name_is_refused_by_the_parser_with_the_valid_ones() {
        assert!(err(&["--policy", "nope"]).starts_with("--policy = nope: unknown policy"));
        for (flag, what) in [("--comm", "comm mode"), ("--mode", "tick mode")] {
            let argv = ["t", "--scenario", "circle", flag, "nope"];
            let e = Cli::try_parse_from(argv).err().unwrap().to_string();
            assert!(
                e.contains(&format!("unknown {what} \"nope\"; valid: ")),
                "{e}"
            );
        }
    }

    #[test]
    fn agent_args_carry_the_run() {
        let c = check(&["--policy", "learned", "--mode", "realtime"]).unwrap();
        let a = c.agent_args(2);
        assert_eq!((a.id, a.agents, a.policy), (2, 4, PolicyKind::Learned));
        assert_eq!(a.mode, TickMode::Realtime);
        assert_eq!(a.sched, SchedPolicy::Realtime);
        assert_eq!(a.run_id, c.run_id.as_str());
        let explicit = check(&["--sched", "realtime"]).unwrap();
        assert_eq!(explicit.agent_args(0).sched, SchedPolicy::Realtime);
    }

    #[test]
    fn the_fault_flags_are_written_over_the_channel() {
        let c = check(&["--drop-replies", "0.25", "--reply-delay-ms", "4"]).unwrap();
        assert_eq!((c.channel.model, c.channel.loss), (Model::Drop, 0.25));
        assert_eq!(c.channel.delay.base_ms, 4.0);
        let c = check(&["--channel", "disk:5", "--drop-replies", "0.1"]).unwrap();
        assert_eq!((c.channel.model, c.channel.loss), (Model::Disk, 0.1));
        assert_eq!(check(&[]).unwrap().channel, ChannelConfig::ideal());
        assert_eq!(
            err(&["--channel", "drop:2"]),
            "--channel = drop:2: loss = 2: must be a probability in [0, 1]"
        );
        assert!(err(&["--channel", "wifi"]).starts_with("--channel = wifi: unknown channel"));
    }

    #[test]
    fn kill_specs_are_checked() {
        let mut argv = vec!["t", "--scenario", "circle", "--agents", "4"];
        argv.extend(["--agent-bin", "/bin/true", "--kill-agent", "4@3"]);
        let e = RunConfig::parse_and_validate(Cli::try_parse_from(&argv).unwrap().args)
            .unwrap_err()
            .0;
        assert!(
            e.starts_with("--kill-agent = 4@3: agent id 4 does not exist"),
            "{e}"
        );
        let last = argv.len() - 1;
        argv[last] = "3-20";
        let e = RunConfig::parse_and_validate(Cli::try_parse_from(&argv).unwrap().args)
            .unwrap_err()
            .0;
        assert!(
            e.starts_with("--kill-agent = 3-20: expected ID@TICK"),
            "{e}"
        );
        argv[last] = "3@20";
        let c = RunConfig::parse_and_validate(Cli::try_parse_from(&argv).unwrap().args).unwrap();
        assert_eq!(c.kills, vec![Kill { agent: 3, tick: 20 }]);
        assert!(err(&["--kill-agent", "1@2"]).contains("--no-spawn"));
        let mut argv = vec!["t", "--scenario", "circle", "--agents", "4"];
        argv.extend(["--agent-bin", "/bin/true", "--remote-agents", "2-3"]);
        let c = RunConfig::parse_and_validate(Cli::try_parse_from(&argv).unwrap().args).unwrap();
        assert_eq!(c.remote, vec![false, false, true, true]);
        let flags: Vec<String> = c
            .to_args()
            .iter()
            .map(|a| a.to_string_lossy().into())
            .collect();
        assert!(
            flags.windows(2).any(|w| w == ["--remote-agents", "2,3"]),
            "{flags:?}"
        );
        argv.extend(["--kill-agent", "3@5"]);
        let e = RunConfig::parse_and_validate(Cli::try_parse_from(&argv).unwrap().args)
            .unwrap_err()
            .0;
        assert!(e.contains("agent 3 is not spawned by this world"), "{e}");
        for bad in ["4", "1-x", "3-2"] {
            let mut argv = vec!["t", "--scenario", "circle", "--agents", "4", "--no-spawn"];
            argv.extend(["--remote-agents", bad]);
            let e = RunConfig::parse_and_validate(Cli::try_parse_from(&argv).unwrap().args)
                .unwrap_err()
                .0;
            assert!(e.starts_with(&format!("--remote-agents = {bad}: ")), "{e}");
        }
    }

    #[test]
    fn scenario_errors_name_the_flag() {
        let argv = ["t", "--scenario", "circel", "--no-spawn"];
        let e = RunConfig::parse_and_validate(Cli::try_parse_from(argv).unwrap().args)
            .unwrap_err()
            .0;
        assert!(
            e.starts_with("--scenario = circel: unknown scenario"),
            "{e}"
        );
    }

    #[test]
    fn to_args_round_trips() {
        let c = check(&[
            "--drop-replies",
            "0.25",
            "--reply-delay-ms",
            "3",
            "--subgoals",
        ])
        .unwrap();
        assert!(c.scenario_args.subgoals);
        let mut argv: Vec<OsString> = vec!["t".into()];
        argv.extend(c.to_args());
        let again = RunConfig::parse_and_validate(Cli::try_parse_from(argv).unwrap().args).unwrap();
        assert_eq!(again.to_args(), c.to_args());
        assert_eq!(again.run_id, c.run_id);
    }
}
