//! Zenoh set-up shared by the world and the agents of a swarm that spans hosts
//! (architecture §14): the world is a Zenoh *router* listening on its endpoints, every agent a
//! *client* connected to it, so that a swarm needs no multicast and no other route than the
//! links to the world's host. The key expressions are the iceoryx2 service names
//! ([`crate::RunId`]), and the payloads their `#[repr(C)]` bytes ([`crate::to_bytes`]).
//! Liveliness tokens stand for iceoryx2's node liveness: `murmur/R/alive/world` and
//! `murmur/R/alive/agent/i` vanish when their session does.

use crate::RunId;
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

/// How a process joins the swarm's Zenoh network.
#[derive(Debug, Clone, PartialEq)]
pub enum Role {
    /// The world: routes everything, listening on these endpoints (e.g. `tcp/198.18.0.1:7447`).
    Router { listen: Vec<String> },
    /// An agent: connects to the world's endpoints.
    Client { connect: Vec<String> },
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
    match role {
        Role::Router { listen } => {
            set("mode", r#""router""#.into())?;
            set("listen/endpoints", list(listen))?;
            set("connect/endpoints", "[]".into())?;
        }
        Role::Client { connect } => {
            set("mode", r#""client""#.into())?;
            set("connect/endpoints", list(connect))?;
            set("listen/endpoints", "[]".into())?;
        }
    }
    Ok(c)
}

/// Opens a session in `role`; a client retries for up to `wait` (its world may still be
/// starting).
pub fn open(role: &Role, wait: Duration) -> Result<zenoh::Session, ZenohError> {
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
    let Some(addr) = endpoint.strip_prefix("tcp/") else {
        return Ok(endpoint.to_string());
    };
    let Some(host) = addr.strip_suffix(":0") else {
        return Ok(endpoint.to_string());
    };
    let bare = host.trim_start_matches('[').trim_end_matches(']');
    let l = std::net::TcpListener::bind((bare, 0))
        .map_err(|e| format!("{endpoint}: cannot bind a port on {host}: {e}"))?;
    let port = l
        .local_addr()
        .map_err(|e| format!("{endpoint}: {e}"))?
        .port();
    Ok(format!("tcp/{host}:{port}"))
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
    fn a_zero_port_is_replaced_by_a_free_one() {
        let e = resolve_port("tcp/127.0.0.1:0").unwrap();
        assert!(e.starts_with("tcp/127.0.0.1:") && !e.ends_with(":0"), "{e}");
        assert_eq!(
            resolve_port("tcp/127.0.0.1:7447").unwrap(),
            "tcp/127.0.0.1:7447"
        );
    }
}
