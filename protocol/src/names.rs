//! Service names of one swarm (architecture §3). Every name starts with `murmur/<run id>/`, so
//! concurrent swarms (and parallel tests) never see each other.
//!
//! | name | pattern | who |
//! |---|---|---|
//! | `murmur/R/agent/i/obs` | publish-subscribe + event | world → agent i |
//! | `murmur/R/agent/i/action` | publish-subscribe, 1 publisher | agent i → world |
//! | `murmur/R/agent/i/msg` | request-response + event | peers → agent i (event wakes i's server) |
//! | `murmur/R/agent/i/replies` | event | servers → agent i (wakes i when a reply is in) |
//! | `murmur/R/world/actions` | event | agents → world (an action was published) |
//! | `murmur/R/control` | publish-subscribe + event | world → all |
//! | `murmur/R/agent/i/msg/j` | Zenoh query | agent j → agent i (Zenoh only: the requester in the key) |
//!
//! iceoryx2's request-response has no wake-up of its own (0.10), hence the event services
//! beside it: nobody busy-polls.

/// A validated run id: 1 to 48 characters of `[A-Za-z0-9_-]` (it becomes part of file names
/// in /dev/shm, so nothing else is allowed).
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct RunId(String);

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("run id `{0}`: must be 1 to 48 characters of A-Z, a-z, 0-9, '_' or '-'")]
pub struct RunIdError(pub String);

impl RunId {
    pub fn new(s: &str) -> Result<Self, RunIdError> {
        let ok = !s.is_empty()
            && s.len() <= 48
            && s.chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
        if ok {
            Ok(Self(s.to_string()))
        } else {
            Err(RunIdError(s.to_string()))
        }
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }

    pub fn obs(&self, agent: u32) -> String {
        format!("murmur/{}/agent/{agent}/obs", self.0)
    }
    pub fn action(&self, agent: u32) -> String {
        format!("murmur/{}/agent/{agent}/action", self.0)
    }
    pub fn msg(&self, agent: u32) -> String {
        format!("murmur/{}/agent/{agent}/msg", self.0)
    }
    /// Over Zenoh, agent `requester`'s requests to agent `peer`: the message key with the
    /// requester as its last chunk, so that the world's access control lets each robot ask
    /// only in its own name ([`crate::zenoh_link::access_control`]) and the server reads from
    /// the key, not from the payload, who asks.
    pub fn msg_query(&self, peer: u32, requester: u32) -> String {
        format!("murmur/{}/agent/{peer}/msg/{requester}", self.0)
    }
    /// Every request to agent `peer` over Zenoh: what its queryable declares.
    pub fn msg_queries_to(&self, peer: u32) -> String {
        format!("murmur/{}/agent/{peer}/msg/*", self.0)
    }
    /// Every request agent `requester` may send over Zenoh.
    pub fn msg_queries_by(&self, requester: u32) -> String {
        format!("murmur/{}/agent/*/msg/{requester}", self.0)
    }
    pub fn replies(&self, agent: u32) -> String {
        format!("murmur/{}/agent/{agent}/replies", self.0)
    }
    pub fn actions_ready(&self) -> String {
        format!("murmur/{}/world/actions", self.0)
    }
    pub fn control(&self) -> String {
        format!("murmur/{}/control", self.0)
    }
}

impl std::fmt::Display for RunId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_scoped_by_run() {
        let r = RunId::new("t-1_a").unwrap();
        assert_eq!(r.obs(3), "murmur/t-1_a/agent/3/obs");
        assert_eq!(r.msg(0), "murmur/t-1_a/agent/0/msg");
        assert_eq!(r.control(), "murmur/t-1_a/control");
    }

    #[test]
    fn bad_run_ids_are_refused() {
        for bad in ["", "a/b", "x y", &"a".repeat(49), "ü"] {
            assert_eq!(RunId::new(bad), Err(RunIdError(bad.to_string())));
        }
    }
}
