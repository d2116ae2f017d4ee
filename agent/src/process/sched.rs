//! Scheduling of an agent's threads: what lets a reply leave at wake-up speed while 50 agents
//! share two cores.
//!
//! A request's round trip is short work (the reply's content is ready before the request
//! arrives) wedged between long work (other agents' inference). Under the default scheduler
//! both ends of the trip wait behind that long work: measured on this 2-core machine, a
//! realtime 50-agent learned swarm had an RTT p50 of 1.6 ms and p99 of 14–18 ms even with the
//! server thread at nice −10, because the *requester*, woken by the reply, still queued
//! behind runnable inference threads. So two things are raised to a real-time class here:
//! the message server thread for good (it runs microseconds per request), and the decision
//! thread only while it sends requests and waits for their replies ([`Boost`]), dropping back
//! to the normal class before it computes. Real-time work stays tiny, so the kernel's
//! real-time throttling (95 % of each second by default) is never near.

pub use murmur_protocol::{SchedClass, SchedPolicy};

/// SCHED_FIFO priority of the message server thread: above the requester's, so that a
/// request sent by a boosted requester still preempts it.
pub const SERVER_PRIORITY: i32 = 2;
/// SCHED_FIFO priority of a decision thread while it waits for replies.
pub const REQUESTER_PRIORITY: i32 = 1;
/// The nice value a server thread falls back to where no real-time class is allowed.
pub const SERVER_NICE: i32 = -10;

/// Puts the calling thread in SCHED_FIFO at `priority`; false where not allowed (no
/// CAP_SYS_NICE and no RLIMIT_RTPRIO, or a container that forbids it).
fn set_fifo(priority: i32) -> bool {
    let p = libc::sched_param {
        sched_priority: priority,
    };
    // pid 0 = the calling thread (Linux schedules threads, not processes).
    unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) == 0 }
}

/// Puts the calling thread back in the default class.
fn set_normal() -> bool {
    let p = libc::sched_param { sched_priority: 0 };
    unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &p) == 0 }
}

/// Sets the nice value of the calling thread only (Linux: a tid is a valid `PRIO_PROCESS`
/// target and affects that thread alone).
fn set_thread_nice(nice: i32) -> bool {
    let tid = unsafe { libc::gettid() };
    unsafe { libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, nice) == 0 }
}

/// Raises the calling (server) thread as far as `policy` and the system allow.
pub fn raise_server_thread(policy: SchedPolicy) -> SchedClass {
    match policy {
        SchedPolicy::Default => SchedClass::Normal,
        SchedPolicy::Realtime if set_fifo(SERVER_PRIORITY) => SchedClass::Fifo,
        SchedPolicy::Realtime if set_thread_nice(SERVER_NICE) => SchedClass::Nice,
        SchedPolicy::Realtime => SchedClass::Normal,
    }
}

/// The decision thread in SCHED_FIFO for as long as this lives (while it sends requests and
/// waits for replies); back in the default class when dropped. A no-op where not allowed.
pub struct Boost {
    raised: bool,
}

impl Boost {
    pub fn new(policy: SchedPolicy) -> Boost {
        Boost {
            raised: policy == SchedPolicy::Realtime && set_fifo(REQUESTER_PRIORITY),
        }
    }

    /// Whether the thread is boosted.
    pub fn raised(&self) -> bool {
        self.raised
    }
}

impl Drop for Boost {
    fn drop(&mut self) {
        if self.raised {
            set_normal();
        }
    }
}

/// The calling thread's current policy, for tests.
#[cfg(test)]
fn current_policy() -> i32 {
    unsafe { libc::sched_getscheduler(0) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_boost_ends_in_the_default_class_whether_or_not_it_was_allowed() {
        std::thread::spawn(|| {
            {
                let b = Boost::new(SchedPolicy::Realtime);
                let want = if b.raised() {
                    libc::SCHED_FIFO
                } else {
                    libc::SCHED_OTHER
                };
                assert_eq!(current_policy(), want);
            }
            assert_eq!(current_policy(), libc::SCHED_OTHER);
            let b = Boost::new(SchedPolicy::Default);
            assert!(!b.raised());
            assert_eq!(current_policy(), libc::SCHED_OTHER);
        })
        .join()
        .unwrap();
    }

    #[test]
    fn the_server_class_is_what_the_thread_got() {
        std::thread::spawn(|| {
            assert_eq!(
                raise_server_thread(SchedPolicy::Default),
                SchedClass::Normal
            );
            let got = raise_server_thread(SchedPolicy::Realtime);
            let policy = current_policy();
            match got {
                SchedClass::Fifo => assert_eq!(policy, libc::SCHED_FIFO),
                SchedClass::Nice | SchedClass::Normal => assert_eq!(policy, libc::SCHED_OTHER),
            }
        })
        .join()
        .unwrap();
    }
}
