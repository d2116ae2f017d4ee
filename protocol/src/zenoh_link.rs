//! Zenoh set-up shared by the world and the agents of a swarm that spans hosts
//! (architecture §14): the world is a Zenoh *router* listening on its endpoints, every agent a
//! *client* connected to it, so that a swarm needs no multicast and no other route than the
//! links to the world's host. The key expressions are the iceoryx2 service names
//! ([`crate::RunId`]), and the payloads their `#[repr(C)]` bytes ([`crate::to_bytes`]).
//! Liveliness tokens stand for iceoryx2's node liveness: `murmur/R/alive/world` and
//! `murmur/R/alive/agent/i` vanish when their session does.

use crate::RunId;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
pub use zenoh;
use zenoh::Wait;

/// A failure of the Zenoh layer: what was being attempted, and Zenoh's error.
#[derive(Debug, thiserror::Error)]
#[error("zenoh: {what}: {source}")]
pub struct ZenohError {
    pub what: String,
    #[source]
    pub source: zenoh::Error,
}

impl ZenohError {
    pub fn new(what: impl Into<String>, source: zenoh::Error) -> Self {
        Self {
            what: what.into(),
            source,
        }
    }
}

/// Where a process finds its TLS files: `DIR` as `murmur certs` writes it, the CA's
/// certificate `ca.pem` and, per process, `NAME.pem` / `NAME.key` (NAME = `world` or
/// `agent-<id>`, the certificate's common name, which the world's access control reads).
#[derive(Debug, Clone, PartialEq)]
pub struct TlsFiles {
    pub ca: PathBuf,
    pub cert: PathBuf,
    pub key: PathBuf,
}

/// The certificate name of agent `id` (its common name, and its files' stem).
pub fn agent_cert_name(id: u32) -> String {
    format!("agent-{id}")
}

/// The world's certificate name.
pub const WORLD_CERT_NAME: &str = "world";

impl TlsFiles {
    /// `dir`'s files for process `name`, each checked readable now so that a missing one is
    /// named before Zenoh reports a failed handshake.
    pub fn in_dir(dir: &Path, name: &str) -> Result<TlsFiles, String> {
        let f = TlsFiles {
            ca: dir.join("ca.pem"),
            cert: dir.join(format!("{name}.pem")),
            key: dir.join(format!("{name}.key")),
        };
        for p in [&f.ca, &f.cert, &f.key] {
            std::fs::File::open(p).map_err(|e| {
                format!(
                    "--zenoh-tls = {}: {}: {e} (make the directory with `murmur certs --out {} \
                     --agents N`; a host needs ca.pem and its own processes' NAME.pem / NAME.key)",
                    dir.display(),
                    p.display(),
                    dir.display()
                )
            })?;
        }
        Ok(f)
    }
}

/// How a process joins the swarm's Zenoh network.
#[derive(Debug, Clone, PartialEq)]
pub enum Role {
    /// The world: routes everything, listening on these endpoints (e.g. `quic/198.18.0.1:7447`),
    /// with mutual TLS and this access control when `tls` is given ([`access_control`]).
    Router {
        listen: Vec<String>,
        tls: Option<TlsFiles>,
        acl: Option<String>,
        /// Zenoh `downsampling` JSON ([`request_rate_limit`]), in realtime.
        downsampling: Option<String>,
    },
    /// An agent: connects to the world's endpoints, presenting its certificate when `tls`.
    Client {
        connect: Vec<String>,
        tls: Option<TlsFiles>,
    },
}

fn json_str(p: &Path) -> String {
    format!("{:?}", p.to_string_lossy())
}

fn config(role: &Role) -> Result<zenoh::Config, ZenohError> {
    let mut c = zenoh::Config::default();
    let mut set = |k: &str, v: String| {
        c.insert_json5(k, &v)
            .map_err(|e| ZenohError::new(format!("config {k} = {v}"), e.to_string().into()))
    };
    let list = |eps: &[String]| {
        let quoted: Vec<String> = eps.iter().map(|e| format!("{e:?}")).collect();
        format!("[{}]", quoted.join(","))
    };
    set("scouting/multicast/enabled", "false".into())?;
    set("scouting/gossip/enabled", "false".into())?;
    let tls = match role {
        Role::Router { tls, .. } | Role::Client { tls, .. } => tls,
    };
    if let Some(t) = tls {
        // Mutual on both ends: the client presents its certificate only when it enables mTLS
        // itself, and the world's access control knows a robot by that certificate alone.
        set("transport/link/tls/root_ca_certificate", json_str(&t.ca))?;
        set("transport/link/tls/enable_mtls", "true".into())?;
        set("transport/link/tls/verify_name_on_connect", "true".into())?;
        let (cert, key) = match role {
            Role::Router { .. } => ("listen_certificate", "listen_private_key"),
            Role::Client { .. } => ("connect_certificate", "connect_private_key"),
        };
        set(&format!("transport/link/tls/{cert}"), json_str(&t.cert))?;
        set(&format!("transport/link/tls/{key}"), json_str(&t.key))?;
    }
    match role {
        Role::Router {
            listen,
            acl,
            downsampling,
            ..
        } => {
            set("mode", r#""router""#.into())?;
            set("listen/endpoints", list(listen))?;
            set("connect/endpoints", "[]".into())?;
            if let Some(acl) = acl {
                set("access_control", acl.clone())?;
            }
            if let Some(d) = downsampling {
                set("downsampling", d.clone())?;
            }
        }
        Role::Client { connect, .. } => {
            set("mode", r#""client""#.into())?;
            set("connect/endpoints", list(connect))?;
            set("listen/endpoints", "[]".into())?;
        }
    }
    Ok(c)
}

/// The world's access control for run `run` of `agents` robots, as Zenoh's
/// `access_control` JSON: default deny; robot `i` (certificate common name `agent-i`) may
/// publish only its own action, declare only its own liveliness and its own message
/// queryable, subscribe only to its own observation, the control key and the world's
/// liveliness, and query its peers only under its own requester key
/// ([`crate::RunId::msg_query`]), so that a request says truthfully who asks. Only the
/// world (the router's own session, which Zenoh does not filter) publishes observations and
/// control. Egress rules are what the router may hand robot `i`: its observation, control,
/// the world's liveliness, the queries addressed to it, the replies to its own queries, and
/// the declarations that tell a client someone listens (the world's subscription to the
/// actions, the peers' queryables), without which it publishes and asks nothing.
pub fn access_control(run: &RunId, agents: usize) -> String {
    use serde_json::json;
    let mut rules = Vec::new();
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    for i in 0..agents as u32 {
        let name = agent_cert_name(i);
        let to_me = run.msg_queries_to(i);
        let mine = run.msg_queries_by(i);
        let allowed: [(&str, &str, &[&str], Vec<String>); 12] = [
            ("put", "ingress", &["put"], vec![run.action(i)]),
            (
                "sub",
                "ingress",
                &["declare_subscriber"],
                vec![run.obs(i), run.control()],
            ),
            (
                "serve",
                "ingress",
                &["declare_queryable", "reply"],
                vec![to_me.clone()],
            ),
            ("ask", "ingress", &["query"], vec![mine.clone()]),
            (
                "alive",
                "ingress",
                &["liveliness_token"],
                vec![agent_token(run, i)],
            ),
            (
                "watch",
                "ingress",
                &["declare_liveliness_subscriber", "liveliness_query"],
                vec![world_token(run)],
            ),
            ("obs", "egress", &["put"], vec![run.obs(i), run.control()]),
            ("queries", "egress", &["query"], vec![to_me]),
            ("replies", "egress", &["reply"], vec![mine]),
            (
                "world",
                "egress",
                &["liveliness_token"],
                vec![world_token(run)],
            ),
            // A client publishes and queries only where the router tells it someone listens:
            // the world's subscription to every action, and the peers' queryables.
            (
                "listeners",
                "egress",
                &["declare_subscriber"],
                vec![format!("murmur/{}/agent/*/action", run.as_str())],
            ),
            (
                "servers",
                "egress",
                &["declare_queryable"],
                vec![format!("murmur/{}/agent/*/msg/*", run.as_str())],
            ),
        ];
        let ids: Vec<String> = allowed
            .iter()
            .map(|(what, ..)| format!("{name}-{what}"))
            .collect();
        for ((_, flow, messages, keys), id) in allowed.iter().zip(&ids) {
            rules.push(json!({
                "id": id, "permission": "allow", "flows": [flow],
                "messages": messages, "key_exprs": keys,
            }));
        }
        subjects.push(json!({ "id": name, "cert_common_names": [name] }));
        policies.push(json!({ "id": format!("{name}-policy"), "rules": ids, "subjects": [name] }));
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
    .to_string()
}

/// The router's limit on requests in realtime, as Zenoh `downsampling` JSON: from each
/// connected process, at most `per_second` queries a second to each robot, dropped at the
/// router beyond that (the querier then gets no reply). An honest robot asks each peer once a
/// tick, so `per_second` is set well above the tick rate; a flood then costs the router its
/// decoding, not every robot's server. Lockstep has no rate to hold to (ticks go as fast as
/// the swarm computes) and gets no such limit.
pub fn request_rate_limit(run: &RunId, agents: usize, per_second: f64) -> String {
    use serde_json::json;
    let rules: Vec<_> = (0..agents as u32)
        .map(|j| json!({ "key_expr": run.msg_queries_to(j), "freq": per_second }))
        .collect();
    json!([{
        "id": "murmur-requests",
        "flows": ["ingress"],
        "messages": ["query"],
        "rules": rules,
    }])
    .to_string()
}

/// Whether an endpoint's host is this machine's loopback (`127.0.0.0/8`, `::1`,
/// `localhost`): the one place a world may listen without TLS by default, since only this
/// host's processes can reach it.
pub fn is_loopback(endpoint: &str) -> bool {
    let Some((_, addr)) = endpoint.split_once('/') else {
        return false;
    };
    let host = addr.rsplit_once(':').map_or(addr, |(h, _)| h);
    let bare = host.trim_start_matches('[').trim_end_matches(']');
    bare == "localhost"
        || bare
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

/// Opens a session in `role`; a client retries for up to `wait` (its world may still be
/// starting).
pub fn open(role: &Role, wait: Duration) -> Result<zenoh::Session, ZenohError> {
    // Zenoh's own log (handshakes refused, access denied) only when RUST_LOG asks for it.
    zenoh::try_init_log_from_env();
    let until = Instant::now() + wait;
    loop {
        match zenoh::open(config(role)?).wait() {
            Ok(s) => return Ok(s),
            Err(e) if Instant::now() >= until || matches!(role, Role::Router { .. }) => {
                return Err(ZenohError::new(format!("opening a session as {role:?}"), e));
            }
            Err(_) => std::thread::sleep(Duration::from_millis(100)),
        }
    }
}

/// `tcp/HOST:0` with a free port of HOST chosen now, so that the endpoint can be handed to
/// the agents before the world listens on it; other endpoints are returned as they are.
pub fn resolve_port(endpoint: &str) -> Result<String, String> {
    let Some((scheme, addr)) = endpoint
        .split_once('/')
        .filter(|(s, _)| matches!(*s, "tcp" | "quic"))
    else {
        return Ok(endpoint.to_string());
    };
    let Some(host) = addr.strip_suffix(":0") else {
        return Ok(endpoint.to_string());
    };
    let bare = host.trim_start_matches('[').trim_end_matches(']');
    let cannot = |e: std::io::Error| format!("{endpoint}: cannot bind a port on {host}: {e}");
    // QUIC listens on UDP, TCP on TCP: a port free in one may be taken in the other.
    let bound = if scheme == "quic" {
        std::net::UdpSocket::bind((bare, 0))
            .map_err(cannot)?
            .local_addr()
    } else {
        std::net::TcpListener::bind((bare, 0))
            .map_err(cannot)?
            .local_addr()
    };
    let port = bound.map_err(|e| format!("{endpoint}: {e}"))?.port();
    Ok(format!("{scheme}/{host}:{port}"))
}

pub fn world_token(run: &RunId) -> String {
    format!("murmur/{}/alive/world", run.as_str())
}

pub fn agent_token(run: &RunId, agent: u32) -> String {
    format!("murmur/{}/alive/agent/{agent}", run.as_str())
}

/// The agent id in a key `murmur/R/<middle>/<i>[/...]` of run `run`, e.g. the `i` of
/// `murmur/R/agent/i/action` (`middle` = "agent") or of `murmur/R/alive/agent/i`
/// (`middle` = "alive/agent").
pub fn agent_in_key(key: &str, run: &RunId, middle: &str) -> Option<u32> {
    let rest = key.strip_prefix(&format!("murmur/{}/{middle}/", run.as_str()))?;
    rest.split('/').next()?.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn agent_ids_are_read_from_keys_of_this_run_only() {
        let r = RunId::new("r-1").unwrap();
        assert_eq!(agent_in_key(&r.action(7), &r, "agent"), Some(7));
        assert_eq!(
            agent_in_key(&agent_token(&r, 12), &r, "alive/agent"),
            Some(12)
        );
        let other = RunId::new("r-2").unwrap();
        assert_eq!(agent_in_key(&other.action(7), &r, "agent"), None);
        assert_eq!(agent_in_key("murmur/r-1/agent/x/action", &r, "agent"), None);
    }

    #[test]
    fn the_access_control_is_a_config_zenoh_accepts_with_one_policy_per_robot() {
        let r = RunId::new("r-1").unwrap();
        let acl = access_control(&r, 3);
        let mut c = zenoh::Config::default();
        c.insert_json5("access_control", &acl).unwrap();
        let v: serde_json::Value = serde_json::from_str(&acl).unwrap();
        assert_eq!(v["default_permission"], "deny");
        assert_eq!(v["subjects"][2]["cert_common_names"][0], "agent-2");
        assert_eq!(v["policies"].as_array().unwrap().len(), 3);
        // Robot 1 publishes its own action only, and asks only in its own name.
        let rules = v["rules"].as_array().unwrap();
        let of = |id: &str| rules.iter().find(|x| x["id"] == id).unwrap();
        assert_eq!(
            of("agent-1-put")["key_exprs"][0],
            "murmur/r-1/agent/1/action"
        );
        assert_eq!(
            of("agent-1-ask")["key_exprs"][0],
            "murmur/r-1/agent/*/msg/1"
        );
        assert_eq!(of("agent-1-put")["flows"][0], "ingress");
        assert!(rules.iter().all(|x| x["permission"] == "allow"));
        // Nobody but the world may publish an observation or a control sample.
        assert!(!rules.iter().any(|x| x["flows"][0] == "ingress"
            && x["messages"].as_array().unwrap().contains(&"put".into())
            && x["key_exprs"].as_array().unwrap().iter().any(|k| {
                let k = k.as_str().unwrap();
                k.ends_with("/obs") || k.ends_with("/control")
            })));
    }

    #[test]
    fn the_request_limit_is_a_downsampling_config_zenoh_accepts() {
        let r = RunId::new("r-1").unwrap();
        let d = request_rate_limit(&r, 3, 200.0);
        let mut c = zenoh::Config::default();
        c.insert_json5("downsampling", &d).unwrap();
        let v: serde_json::Value = serde_json::from_str(&d).unwrap();
        assert_eq!(v[0]["rules"][2]["key_expr"], "murmur/r-1/agent/2/msg/*");
        assert_eq!(v[0]["rules"][2]["freq"], 200.0);
        assert_eq!(v[0]["messages"][0], "query");
    }

    #[test]
    fn only_loopback_endpoints_count_as_this_host() {
        for e in [
            "tcp/127.0.0.1:7447",
            "tcp/127.9.0.1:1",
            "tcp/[::1]:7447",
            "quic/localhost:1",
        ] {
            assert!(is_loopback(e), "{e}");
        }
        for e in [
            "tcp/0.0.0.0:7447",
            "tcp/198.18.0.1:7447",
            "tcp/[::]:1",
            "quic/example.org:1",
            "x",
        ] {
            assert!(!is_loopback(e), "{e}");
        }
    }

    #[test]
    fn missing_tls_files_are_named() {
        let d = std::env::temp_dir().join(format!("murmur-tls-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("ca.pem"), "x").unwrap();
        std::fs::write(d.join("agent-3.pem"), "x").unwrap();
        let e = TlsFiles::in_dir(&d, "agent-3").unwrap_err();
        assert!(
            e.contains("agent-3.key") && e.contains("murmur certs"),
            "{e}"
        );
        std::fs::write(d.join("agent-3.key"), "x").unwrap();
        assert_eq!(
            TlsFiles::in_dir(&d, "agent-3").unwrap().key,
            d.join("agent-3.key")
        );
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_zero_port_is_replaced_by_a_free_one() {
        let e = resolve_port("tcp/127.0.0.1:0").unwrap();
        assert!(e.starts_with("tcp/127.0.0.1:") && !e.ends_with(":0"), "{e}");
        assert_eq!(
            resolve_port("tcp/127.0.0.1:7447").unwrap(),
            "tcp/127.0.0.1:7447"
        );
        let q = resolve_port("quic/127.0.0.1:0").unwrap();
        assert!(
            q.starts_with("quic/127.0.0.1:") && !q.ends_with(":0"),
            "{q}"
        );
    }
}
