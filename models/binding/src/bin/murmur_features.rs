//! Reference features, straight from `murmur_world` and `murmur_agent` with no batching and no
//! Python, for the binding's tests (`models/train/tests/test_binding.py`).
//!
//! ```text
//! murmur-features scenario NAME AGENTS SEED TICKS ACTIONS LINKS OUT [MAX_TICKS]
//!     Runs one episode of built-in scenario NAME (AGENTS robots, scenario seed SEED) for up to
//!     TICKS ticks, or until every agent is final. ACTIONS and LINKS are raw little-endian i64
//!     files of TICKS × AGENTS values (action index, links requested). Writes OUT.features
//!     (f32, [ticks+1, AGENTS, 1167]: the observation before each tick and after the last),
//!     OUT.nbr (i64, [ticks+1, AGENTS, 32]: neighbour ids, −1 padded) and OUT.reward
//!     (f32, [ticks, AGENTS]: eq. 6, 0 for agents that were not active). Prints the tick count.
//! murmur-features observation JSON OUT
//!     Features of one hand-made observation (JSON: ego {position, velocity, goal, heading,
//!     radius, v_pref, initial_goal_distance}, neighbors [{id, position, velocity, radius}],
//!     optional occupancy [900 × 0/1], status, tick, agent_id) into OUT (f32 [1167]).
//! ```

use murmur_agent::{Decision, FLAT_LEN, Features};
use murmur_protocol::{AgentStatus, EgoState, MAP_LEN, MAX_NEIGHBORS, Neighbor, Observation};
use murmur_world::reward::{RewardInput, reward};
use murmur_world::scenario::{ScenarioOptions, builtin};
use murmur_world::{Command, World};
use serde::Deserialize;
use std::io::Write;
use std::process::ExitCode;

fn read_i64(path: &str) -> Result<Vec<i64>, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{path}: {e}"))?;
    Ok(bytes
        .chunks_exact(8)
        .map(|c| i64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
        .collect())
}

fn write_all(path: &str, bytes: &[u8]) -> Result<(), String> {
    std::fs::File::create(path)
        .and_then(|mut f| f.write_all(bytes))
        .map_err(|e| format!("{path}: {e}"))
}

fn parse<T: std::str::FromStr>(what: &str, s: &str) -> Result<T, String> {
    s.parse()
        .map_err(|_| format!("{what} = {s:?}: not a number"))
}

fn scenario(args: &[String]) -> Result<(), String> {
    if args.len() < 7 {
        return Err(
            "usage: murmur-features scenario NAME AGENTS SEED TICKS ACTIONS LINKS OUT [MAX_TICKS]"
                .into(),
        );
    }
    let name = &args[0];
    let agents: usize = parse("AGENTS", &args[1])?;
    let seed: u64 = parse("SEED", &args[2])?;
    let ticks: usize = parse("TICKS", &args[3])?;
    let actions = read_i64(&args[4])?;
    let links = read_i64(&args[5])?;
    let out = &args[6];
    if actions.len() < ticks * agents || links.len() < ticks * agents {
        return Err(format!("ACTIONS/LINKS need {} values", ticks * agents));
    }
    let opts = ScenarioOptions {
        agents: Some(agents),
        seed,
        ..ScenarioOptions::default()
    };
    let mut s = builtin(name, &opts).map_err(|e| e.to_string())?;
    if let Some(m) = args.get(7) {
        s.max_ticks = parse("MAX_TICKS", m)?;
    }
    s.validate().map_err(|e| e.to_string())?;
    let mut world = World::new(&s);
    let (mut feats, mut nbrs, mut rewards) = (Vec::new(), Vec::new(), Vec::new());
    let mut obs = Vec::new();
    let mut done_ticks = 0;
    loop {
        world.observe_all(&mut obs);
        for o in &obs {
            let f = Features::from_observation(o).map_err(|e| e.to_string())?;
            feats.extend(f.to_flat().iter().flat_map(|v| v.to_le_bytes()));
            for k in 0..MAX_NEIGHBORS {
                let id = if k < f.neighbor_count {
                    i64::from(f.neighbor_ids[k])
                } else {
                    -1
                };
                nbrs.extend(id.to_le_bytes());
            }
        }
        if done_ticks == ticks || world.is_done() {
            break;
        }
        let t = done_ticks;
        let active: Vec<bool> = world
            .agents
            .iter()
            .map(|a| a.status == AgentStatus::Active)
            .collect();
        let commands: Vec<Option<Command>> = obs
            .iter()
            .enumerate()
            .map(|(i, o)| {
                active[i].then(|| {
                    let d = Decision::discrete(o, actions[t * agents + i] as u8)
                        .unwrap_or_else(|| Decision::stop(o));
                    let a = d.to_action(o);
                    Command {
                        speed: f64::from(a.speed),
                        turn: f64::from(a.turn),
                    }
                })
            })
            .collect();
        let events = world.step(&commands);
        for (i, ev) in events.iter().enumerate() {
            let r = if active[i] {
                let a = &world.agents[i];
                reward(&RewardInput {
                    arrived: ev.arrived,
                    collided: ev.collided,
                    goal_distance_before: ev.goal_distance_before,
                    goal_distance_after: ev.goal_distance_after,
                    initial_goal_distance: (a.goal - a.start).norm(),
                    turn: ev.turn,
                    requests: links[t * agents + i] as u32,
                    obstacle_clearance: world.obstacle_clearance(i),
                    moved: ev.moved,
                })
                .total as f32
            } else {
                0.0
            };
            rewards.extend(r.to_le_bytes());
        }
        done_ticks += 1;
    }
    write_all(&format!("{out}.features"), &feats)?;
    write_all(&format!("{out}.nbr"), &nbrs)?;
    write_all(&format!("{out}.reward"), &rewards)?;
    println!("{done_ticks}");
    Ok(())
}

#[derive(Deserialize)]
struct JsonEgo {
    position: [f32; 2],
    velocity: [f32; 2],
    goal: [f32; 2],
    heading: f32,
    radius: f32,
    v_pref: f32,
    initial_goal_distance: f32,
}

#[derive(Deserialize)]
struct JsonNeighbor {
    id: u32,
    position: [f32; 2],
    velocity: [f32; 2],
    radius: f32,
}

#[derive(Deserialize)]
struct JsonObservation {
    ego: JsonEgo,
    neighbors: Vec<JsonNeighbor>,
    #[serde(default)]
    occupancy: Option<Vec<u8>>,
    #[serde(default)]
    status: u32,
    #[serde(default)]
    tick: u32,
    #[serde(default)]
    agent_id: u32,
}

fn observation(args: &[String]) -> Result<(), String> {
    if args.len() < 2 {
        return Err("usage: murmur-features observation JSON OUT".into());
    }
    let text = std::fs::read_to_string(&args[0]).map_err(|e| format!("{}: {e}", args[0]))?;
    let j: JsonObservation =
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", args[0]))?;
    if j.neighbors.len() > MAX_NEIGHBORS {
        return Err(format!("neighbors: at most {MAX_NEIGHBORS}"));
    }
    let mut obs = Observation {
        tick: j.tick,
        agent_id: j.agent_id,
        status: j.status,
        ego: EgoState {
            position: j.ego.position,
            velocity: j.ego.velocity,
            goal: j.ego.goal,
            heading: j.ego.heading,
            radius: j.ego.radius,
            v_pref: j.ego.v_pref,
            initial_goal_distance: j.ego.initial_goal_distance,
        },
        neighbor_count: j.neighbors.len() as u32,
        ..Observation::default()
    };
    for (slot, n) in obs.neighbors.iter_mut().zip(&j.neighbors) {
        *slot = Neighbor {
            id: n.id,
            position: n.position,
            velocity: n.velocity,
            radius: n.radius,
        };
    }
    if let Some(occ) = j.occupancy {
        if occ.len() != MAP_LEN {
            return Err(format!(
                "occupancy: length {}, expected {MAP_LEN}",
                occ.len()
            ));
        }
        obs.occupancy.copy_from_slice(&occ);
    }
    let f = Features::from_observation(&obs).map_err(|e| e.to_string())?;
    let flat = f.to_flat();
    debug_assert_eq!(flat.len(), FLAT_LEN);
    let bytes: Vec<u8> = flat.iter().flat_map(|v| v.to_le_bytes()).collect();
    write_all(&args[1], &bytes)
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let result = match args.first().map(String::as_str) {
        Some("scenario") => scenario(&args[1..]),
        Some("observation") => observation(&args[1..]),
        _ => Err(
            "usage: murmur-features scenario ... | observation ... (see the source header)".into(),
        ),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("murmur-features: {e}");
            ExitCode::from(2)
        }
    }
}
