//! The seam between the world's tick loop and the transport it talks over (architecture §14).
//!
//! The episode (`swarm::run`): publish every observation, wake the agents, collect the actions
//! until all came or the cycle ended, step, is written once over [`WorldPorts`]; iceoryx2
//! shared memory ([`super::iox`], one host, the default) and Zenoh ([`super::zenoh`], across
//! hosts) implement it with the same service names and the same `#[repr(C)]` payload bytes.

use anyhow::Result;
use murmur_protocol::{Action, Control, Observation};
use std::time::Duration;

/// The world's ports to every agent of one swarm.
pub trait WorldPorts {
    /// Publishes agent `i`'s observation, written in place by `fill` (into shared memory where
    /// the transport has it); does not wake the agent yet.
    fn publish(&mut self, i: usize, fill: &mut dyn FnMut(&mut Observation)) -> Result<()>;
    /// Wakes agent `i` (once every observation of the tick is out).
    fn wake(&mut self, i: usize) -> Result<()>;
    /// Publishes a control sample to every agent and wakes them all.
    fn control(&mut self, c: &Control) -> Result<()>;
    /// The next action on agent `i`'s action service, if any (unchecked: the caller checks).
    fn recv_action(&mut self, i: usize) -> Result<Option<Action>>;
    /// Blocks until an action may have come, at most `timeout`.
    fn wait(&mut self, timeout: Duration) -> Result<()>;
    /// Agent `i` sent its ready sample: remember whose it is, to tell later whether it lives.
    fn note_ready(&mut self, i: usize);
    /// Whether agent `i`, started by hand (`--no-spawn`), is known to be gone (its node dead,
    /// its session closed). Spawned agents are watched as processes instead.
    fn agent_gone(&mut self, i: usize) -> bool;
    /// Agents died: free what they left in the transport, so that their stale ports do not
    /// take the slots of live ones. The world does this once per death instead of every
    /// process scanning for dead peers whenever it opens a port (iceoryx2's default, which
    /// murmur turns off: `murmur_protocol::ipc::config`).
    fn agents_died(&mut self);
    /// Actions dropped because the transport's bounded queue was full (a flood); 0 where the
    /// transport has no such queue (iceoryx2's are bounded by their service).
    fn overflowed(&self) -> u64 {
        0
    }
}
