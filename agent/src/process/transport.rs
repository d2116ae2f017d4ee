//! The seam between an agent's tick logic and the transport it talks over (architecture §14).
//!
//! Everything an agent process does with the outside world goes through these two traits:
//! [`AgentPorts`] (its observations and control in, its actions out, its requests to peers and
//! their replies) and [`RequestServer`] (requests in, replies out, on the server thread). The
//! tick, the exchange, the channel's verdicts, the counters and the validation are written
//! once, in `process/mod.rs`, over any implementation: iceoryx2 shared memory on one host
//! ([`super::iox`], the default) or Zenoh between hosts ([`super::zenoh`]). Both carry the
//! same `#[repr(C)]` payloads under the same service names.

use anyhow::Result;
use murmur_protocol::{Action, Control, MsgReply, MsgRequest, Observation};
use std::time::Duration;

/// An agent's ports to the world and to its peers.
pub trait AgentPorts {
    /// A request in flight, until its reply is read or it is given up.
    type Pending;

    /// Blocks until an observation or a control sample may have come, or `timeout` passed;
    /// false when it timed out with nothing (then the caller checks that the world lives).
    fn wait_world(&mut self, timeout: Duration) -> Result<bool>;
    /// The next control sample, if any.
    fn recv_control(&mut self) -> Result<Option<Control>>;
    /// The next observation sample, if any (unvalidated: the caller checks it).
    fn recv_observation(&mut self) -> Result<Option<Observation>>;
    /// Publishes an action and wakes the world.
    fn publish(&mut self, a: &Action) -> Result<()>;
    /// Whether the world is still there.
    fn world_alive(&mut self) -> bool;

    /// Sends `req` to `peer` and wakes its server; `None` when the peer's service refused it
    /// (gone or full). Opens the peer's ports on first use.
    fn ask(&mut self, peer: u32, req: &MsgRequest) -> Result<Option<Self::Pending>>;
    /// The reply to `p`, if it has come.
    fn try_reply(&mut self, p: &mut Self::Pending) -> Result<Option<MsgReply>>;
    /// Blocks until a reply may have come, or `timeout` passed.
    fn wait_replies(&mut self, timeout: Duration) -> Result<()>;
    /// Opens the ports to those of `peers` not open yet, ahead of the requests to them (at
    /// start-up, and before a tick's requests go out); returns how many it opened. A port
    /// that cannot be opened now is tried again by [`AgentPorts::ask`].
    fn open_peers(&mut self, peers: &[u32]) -> usize;
    /// Closes the ports of every opened peer for which `keep` is false; returns how many.
    fn retain_peers(&mut self, keep: &mut dyn FnMut(u32) -> bool) -> usize;
    /// Takes over the agent's message service: from now on its waits ([`wait_world`],
    /// [`wait_replies`]) answer requests as they come, so no server thread is needed. Only
    /// for lockstep, where nothing has a deadline: a request that comes while the decision
    /// thread computes waits until it next blocks. False where the transport cannot (then
    /// the caller starts the server thread).
    ///
    /// [`wait_world`]: AgentPorts::wait_world
    /// [`wait_replies`]: AgentPorts::wait_replies
    fn serve_from_waits(&mut self, _cfg: super::server::ServerConfig) -> Result<bool> {
        Ok(false)
    }
}

/// An agent's message service, driven by its server thread.
pub trait RequestServer {
    /// Waits up to `timeout` for requests and answers each with `answer` (`None`: refused,
    /// no reply); returns how many were answered.
    fn serve(
        &mut self,
        timeout: Duration,
        answer: &mut dyn FnMut(&MsgRequest) -> Option<MsgReply>,
    ) -> Result<usize>;

    /// Requests dropped unread since the last call because the transport's queue was full (a
    /// flood), counted with the refused ones; 0 where the transport has no such queue.
    fn take_dropped(&mut self) -> u64 {
        0
    }
}
