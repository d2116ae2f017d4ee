//! The in-process episode loop: observe, let every active agent decide, step, repeat.
//! The multi-process world runs the same [`World`] with actions that arrive over shared memory.

use crate::channel::Channel;
use crate::metrics::{AgentOutcome, EpisodeOutcome, LinkCounts};
use crate::recording::{Frame, TickLog, trajectory_of};
use crate::scenario::Scenario;
use crate::sensing::Sensing;
use crate::sim::{Command, World};
use murmur_protocol::{Action, AgentStatus, Observation};

/// Positions of every agent at every tick (tick 0 = the starts), for plots and replays.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Trajectory {
    /// `positions[t][i]` = agent `i` at tick `t`.
    pub positions: Vec<Vec<[f64; 2]>>,
    pub final_status: Vec<AgentStatus>,
}

/// Episode results: the outcomes the metrics need and every tick as a recording holds it.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeResult {
    pub outcome: EpisodeOutcome,
    pub frames: Vec<Frame>,
}

impl EpisodeResult {
    pub fn trajectory(&self) -> Trajectory {
        trajectory_of(&self.frames)
    }
}

/// Outcomes of the world as it stands (call at the end of an episode).
pub fn outcome(world: &World) -> EpisodeOutcome {
    EpisodeOutcome {
        agents: world
            .agents
            .iter()
            .map(|a| AgentOutcome {
                status: a.status,
                final_tick: a.final_tick,
                path_length: a.path_length,
                straight_line: (a.goal - a.start).norm(),
            })
            .collect(),
        ticks: world.tick,
        requests_sent: 0,
        broadcast_requests: 0,
        links: LinkCounts::default(),
        decisions: 0,
        shield_overrides: 0,
    }
}

/// Runs one episode in this process, its links decided by `channel` and its observations made
/// through `sensing`. `decide(obs, all)` is called for every active agent at every tick, in agent
/// order, with every agent's observation of the tick beside its own (an evaluator's record of
/// what each neighbour knew, never for a policy: a policy sees only `obs`), and returns that
/// agent's action; an error stops the episode.
pub fn run_episode<E>(
    scenario: &Scenario,
    channel: &Channel,
    sensing: &Sensing,
    mut decide: impl FnMut(&Observation, &[Observation]) -> Result<Action, E>,
) -> Result<EpisodeResult, E> {
    let mut world = World::new(scenario)
        .with_channel(channel.clone())
        .with_sensing(sensing.clone());
    let mut links = LinkCounts::default();
    let mut frames = vec![Frame::of(&world)];
    let mut log = TickLog::default();
    let mut observations = Vec::new();
    let mut commands = vec![None; world.agents.len()];
    let (mut sent, mut possible) = (0u64, 0u64);
    let (mut decisions, mut overrides) = (0u64, 0u64);
    while !world.is_done() {
        world.observe_all(&mut observations);
        for (i, obs) in observations.iter().enumerate() {
            commands[i] = None;
            if world.agents[i].status != AgentStatus::Active {
                continue;
            }
            let action = decide(obs, &observations)?;
            sent += u64::from(action.requests_sent);
            possible += u64::from(action.neighbors_observed);
            decisions += 1;
            overrides += u64::from(action.shield_overrides.min(1));
            links.add(&action);
            log.add(&action);
            commands[i] = Some(Command::from(&action));
        }
        world.step(&commands);
        frames.push(Frame::of(&world).with(&mut log));
    }
    let mut outcome = outcome(&world);
    outcome.requests_sent = sent;
    outcome.broadcast_requests = possible;
    outcome.links = links;
    outcome.decisions = decisions;
    outcome.shield_overrides = overrides;
    Ok(EpisodeResult { outcome, frames })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::{AgentSpec, Scenario};
    use std::convert::Infallible;

    /// One agent of radius 0.5 at the origin, 1 m/s, heading for `goal`.
    fn one_agent_to(goal: [f64; 2]) -> Scenario {
        Scenario::custom(
            "t",
            vec![AgentSpec {
                start: [0.0, 0.0],
                goal,
                radius: 0.5,
                v_pref: 1.0,
                heading: None,
            }],
            vec![],
        )
    }

    #[test]
    fn straight_runner_arrives_on_the_expected_tick() {
        // 1 m/s, 0.1 s ticks, goal 4.95 m away, tolerance 0.2 m: within 0.2 m from 4.75 m on,
        // i.e. at tick 48 (0.15 m short); the margin keeps float rounding out of the answer.
        let s = one_agent_to([4.95, 0.0]);
        let r = run_episode(&s, &Channel::default(), &Sensing::default(), |o, _| {
            Ok::<_, Infallible>(Action::new(o.tick, o.agent_id, 22, 1.0, 0.0))
        })
        .unwrap();
        assert_eq!(r.outcome.agents[0].status, AgentStatus::Arrived);
        assert_eq!(r.outcome.agents[0].final_tick, Some(48));
        assert_eq!(r.trajectory().positions.len(), 49);
        assert_eq!(r.outcome.ticks, 48);
        assert_eq!((r.outcome.decisions, r.outcome.shield_overrides), (48, 0));
    }

    #[test]
    fn shield_overrides_are_counted_per_decision() {
        let s = one_agent_to([4.95, 0.0]);
        // Say the shield stepped in on every even tick: 24 of the 48 decisions.
        let r = run_episode(&s, &Channel::default(), &Sensing::default(), |o, _| {
            let mut a = Action::new(o.tick, o.agent_id, 22, 1.0, 0.0);
            a.shield_overrides = u8::from(o.tick % 2 == 0);
            Ok::<_, Infallible>(a)
        })
        .unwrap();
        assert_eq!((r.outcome.decisions, r.outcome.shield_overrides), (48, 24));
    }

    #[test]
    fn standing_still_times_out() {
        let s = one_agent_to([5.0, 0.0]);
        let r = run_episode(&s, &Channel::default(), &Sensing::default(), |o, _| {
            Ok::<_, Infallible>(Action::new(o.tick, o.agent_id, 4, 0.0, 0.0))
        })
        .unwrap();
        assert_eq!(r.outcome.agents[0].status, AgentStatus::TimedOut);
        assert_eq!(r.outcome.ticks, 500);
    }
}
