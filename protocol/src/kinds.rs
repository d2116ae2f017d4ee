//! The names every process of a swarm must agree on: which policy an agent runs, whom it asks
//! for messages, and how the world paces ticks.
//!
//! They live in the protocol, not in the agent or the world, because both sides parse them from
//! the command line and pass them to each other (`murmur-world` spawns `murmur-agent --policy
//! P --comm C --mode M`): one definition means one spelling, one list of valid values and one
//! default each, whichever process reads the flag first. Loading a policy (its model files) is
//! the agent's business; the world only forwards the name.

use std::fmt;
use std::str::FromStr;

/// A name that is not one of a kind's valid values; the message lists those, so a user can fix
/// the flag without reading the source.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown {what} {value:?}; valid: {valid}")]
pub struct UnknownName {
    /// Which kind of name ("policy", "comm mode", "tick mode").
    pub what: &'static str,
    pub value: String,
    /// The valid names, comma separated.
    pub valid: String,
}

/// Implements `name`, `ALL`, `Display` and `FromStr` from one table of (variant, name), so a
/// kind's spelling exists exactly once.
macro_rules! named_kind {
    ($ty:ident, $what:literal, [$($variant:ident => $name:literal),+ $(,)?]) => {
        impl $ty {
            /// Every value, in the order error messages list them.
            pub const ALL: [$ty; [$($name),+].len()] = [$($ty::$variant),+];

            /// The command-line name; [`FromStr`] accepts exactly these.
            pub fn name(self) -> &'static str {
                match self {
                    $($ty::$variant => $name),+
                }
            }
        }

        impl fmt::Display for $ty {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.name())
            }
        }

        impl FromStr for $ty {
            type Err = UnknownName;

            fn from_str(s: &str) -> Result<Self, Self::Err> {
                $ty::ALL.into_iter().find(|k| k.name() == s).ok_or_else(|| UnknownName {
                    what: $what,
                    value: s.to_owned(),
                    valid: $ty::ALL.map($ty::name).join(", "),
                })
            }
        }
    };
}

/// The policies an agent can be started with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum PolicyKind {
    /// Reciprocal velocity obstacles: the paper's non-learned baseline.
    #[default]
    Orca,
    /// ORCA whose preferred velocity leans clockwise (harder when stalled), so that symmetric
    /// crowds form a roundabout instead of a jam: a teacher of short paths.
    OrcaClockwise,
    /// ORCA planning against the intents its chosen peers communicate.
    OrcaIntent,
    /// ORCA whose avoidance of each peer that answers is split by right of way (the robot
    /// nearer its goal goes first), from the goal distances the peers communicate.
    OrcaPriority,
    /// Heads for the goal ignoring everyone: a sanity baseline.
    GoStraight,
    /// GA3C-CADRL from its published checkpoint (ONNX).
    Ga3cCadrl,
    /// murmur's trained selective-communication policy (two ONNX graphs), with the collision
    /// shield its model carries.
    Learned,
    /// The same model on its argmax alone, without the shield: what the shield adds.
    LearnedUnshielded,
    /// The same model on its argmax behind its shield, whatever move choice it ships with.
    LearnedGreedy,
    /// The same model sampling its move from its action distribution, as in training, behind
    /// its shield; the draw is a hash of agent id and tick, so runs repeat exactly.
    LearnedSampled,
    /// The imitation teacher: GA3C-CADRL in open space, ORCA near obstacles, always one of
    /// the 27 actions.
    Teacher,
    /// The teacher with ORCA leading in open space too, GA3C-CADRL only where ORCA makes too
    /// little progress toward the goal (its deadlocks).
    TeacherOrca,
    /// ORCA near obstacles and clockwise-leaning ORCA elsewhere, as the 27 actions: the
    /// teacher of short paths through crowds.
    TeacherCw,
    /// ORCA by right of way (the robot nearer its goal first) everywhere, as the 27 actions,
    /// asking its peers for their goal distances as `orca-priority` does: the teacher whose
    /// labels depend on what only messages carry.
    TeacherPriority,
}

named_kind!(PolicyKind, "policy", [
    Orca => "orca",
    OrcaClockwise => "orca-cw",
    OrcaIntent => "orca-intent",
    OrcaPriority => "orca-priority",
    GoStraight => "go-straight",
    Ga3cCadrl => "ga3c-cadrl",
    Learned => "learned",
    LearnedUnshielded => "learned-unshielded",
    LearnedGreedy => "learned-greedy",
    LearnedSampled => "learned-sampled",
    Teacher => "teacher",
    TeacherOrca => "teacher-orca",
    TeacherCw => "teacher-cw",
    TeacherPriority => "teacher-priority",
]);

impl PolicyKind {
    /// Every policy name, comma separated, for the help of each `--policy` flag: generated
    /// from the table above, so that no hand-written list can fall behind it.
    pub fn names() -> String {
        Self::ALL.map(Self::name).join(", ")
    }

    /// Largest |value| a message float of this policy can have: the learned model's messages
    /// are tanh outputs, so anything beyond 1 in a reply is not its peer's (refused and
    /// counted); the ORCA messages carry velocities and distances.
    pub fn message_bound(self) -> f32 {
        match self {
            PolicyKind::Learned
            | PolicyKind::LearnedUnshielded
            | PolicyKind::LearnedGreedy
            | PolicyKind::LearnedSampled => 1.0,
            _ => crate::MAX_MESSAGE_ABS,
        }
    }

    /// Whether the policy makes messages and chooses links (the others never ask anyone, so
    /// their communication statistics are empty by construction).
    pub fn communicates(self) -> bool {
        matches!(
            self,
            PolicyKind::OrcaIntent
                | PolicyKind::OrcaPriority
                | PolicyKind::TeacherPriority
                | PolicyKind::Learned
                | PolicyKind::LearnedUnshielded
                | PolicyKind::LearnedGreedy
                | PolicyKind::LearnedSampled
        )
    }
}

/// What carries a swarm's samples (architecture §14): iceoryx2 shared memory on one host, or
/// Zenoh over the network between hosts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Transport {
    #[default]
    Iceoryx2,
    Zenoh,
}

named_kind!(Transport, "transport", [
    Iceoryx2 => "iceoryx2",
    Zenoh => "zenoh",
]);

/// Whom an agent asks for messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum CommMode {
    /// The policy's link head chooses (the paper's method).
    #[default]
    Selective,
    /// Every observed neighbour.
    Broadcast,
    /// Nobody.
    None,
}

named_kind!(CommMode, "comm mode", [
    Selective => "selective",
    Broadcast => "broadcast",
    None => "none",
]);

/// How the world paces ticks; agents follow it (it decides what a dropped reply looks like
/// and how long a request may take).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum TickMode {
    /// The world waits for every active agent's action: deterministic, independent of machine
    /// speed (and equal to the in-process runner).
    #[default]
    Lockstep,
    /// One tick per planning cycle of wall clock; an action not in by then is a deadline miss.
    Realtime,
}

named_kind!(TickMode, "tick mode", [
    Lockstep => "lockstep",
    Realtime => "realtime",
]);

/// How an agent schedules its threads (`--sched`): its message server and its wait for
/// replies in a real-time class where the system allows it, or every thread in the default
/// class (the baseline).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum SchedPolicy {
    #[default]
    Realtime,
    Default,
}

named_kind!(SchedPolicy, "scheduling policy", [
    Realtime => "realtime",
    Default => "default",
]);

/// The scheduling class a thread actually got (carried as a code in the ready sample, so the
/// world can say in summary.json what the run ran under).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SchedClass {
    /// The default class (asked for, or nothing better was allowed).
    Normal = 0,
    /// The default class at a lower nice value.
    Nice = 1,
    /// SCHED_FIFO.
    Fifo = 2,
}

named_kind!(SchedClass, "scheduling class", [
    Normal => "normal",
    Nice => "nice",
    Fifo => "fifo",
]);

impl SchedClass {
    /// The class of a wire code; `None` for a code no agent sends.
    pub fn from_code(c: u16) -> Option<SchedClass> {
        SchedClass::ALL.into_iter().find(|k| *k as u16 == c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_name_parses_back_to_its_value() {
        for k in PolicyKind::ALL {
            assert_eq!(k.name().parse::<PolicyKind>(), Ok(k));
        }
        for m in CommMode::ALL {
            assert_eq!(m.to_string().parse::<CommMode>(), Ok(m));
        }
        for m in TickMode::ALL {
            assert_eq!(m.to_string().parse::<TickMode>(), Ok(m));
        }
        for c in SchedClass::ALL {
            assert_eq!(SchedClass::from_code(c as u16), Some(c));
        }
        assert_eq!(SchedClass::from_code(3), None);
    }

    #[test]
    fn unknown_names_list_the_valid_ones() {
        let e = "orcaa".parse::<PolicyKind>().unwrap_err();
        assert_eq!(
            e.to_string(),
            "unknown policy \"orcaa\"; valid: orca, orca-cw, orca-intent, orca-priority, go-straight, \
             ga3c-cadrl, learned, learned-unshielded, learned-greedy, learned-sampled, teacher, \
             teacher-orca, teacher-cw, teacher-priority"
        );
        let e = "sometimes".parse::<CommMode>().unwrap_err();
        assert_eq!(
            e.to_string(),
            "unknown comm mode \"sometimes\"; valid: selective, broadcast, none"
        );
        let e = "fast".parse::<TickMode>().unwrap_err();
        assert_eq!(
            e.to_string(),
            "unknown tick mode \"fast\"; valid: lockstep, realtime"
        );
    }

    #[test]
    fn one_default_each() {
        assert_eq!(PolicyKind::default(), PolicyKind::Orca);
        assert_eq!(CommMode::default(), CommMode::Selective);
        assert_eq!(TickMode::default(), TickMode::Lockstep);
    }
}
