//! Per-agent decision latency of every policy, side by side in one run: the wall time of one
//! agent's plan + act (features, model calls, link choice; no transport), batch 1, one thread,
//! over every agent-tick of real episodes. For the learned policy the encoder and actor calls
//! are also timed on their own. Percentiles, not means: the tail is what misses a deadline.
//!
//!     cargo bench --bench decision_latency [-- --agents N --seeds S --out DIR]
//!
//! Policies run interleaved episode by episode, so machine load hits them alike; the table's
//! ratio column is against ORCA measured in the same run.

use anyhow::{Context, Result, bail};
use murmur_agent::learned::{LearnedModel, model_dir};
use murmur_agent::{CommMode, Features, MessageBoard, PolicyKind, exchange, make_policies};
use murmur_world::run_episode;
use murmur_world::scenario::{ScenarioOptions, resolve};
use std::time::Instant;

fn main() -> Result<()> {
    let mut agents = 16usize;
    let mut seeds = 3u64;
    let mut out: Option<std::path::PathBuf> = None;
    // Under `cargo test --all-targets` (no --bench flag) a short run checks that it works.
    if !std::env::args().any(|a| a == "--bench") {
        agents = 4;
        seeds = 1;
    }
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--agents" => agents = args.next().context("--agents N")?.parse()?,
            "--seeds" => seeds = args.next().context("--seeds S")?.parse()?,
            "--out" => out = Some(args.next().context("--out DIR")?.into()),
            "--bench" => {}
            other => bail!("unknown argument {other:?} (expected --agents, --seeds, --out)"),
        }
    }
    let kinds = [
        (PolicyKind::Orca, CommMode::None),
        (PolicyKind::OrcaIntent, CommMode::Selective),
        (PolicyKind::Ga3cCadrl, CommMode::None),
        (PolicyKind::Learned, CommMode::Selective),
        // The same model without its collision shield: the shield's cost is the difference.
        (PolicyKind::LearnedUnshielded, CommMode::Selective),
        (PolicyKind::Learned, CommMode::Broadcast),
    ];
    // One row per policy, then the encoder and actor graphs alone.
    let mut samples: Vec<Vec<u32>> = vec![Vec::new(); kinds.len() + 2];
    let mut model = LearnedModel::load(&model_dir(None))?;
    for seed in 0..seeds {
        let scenario = resolve(
            "circle",
            &ScenarioOptions {
                agents: Some(agents),
                seed,
                ..Default::default()
            },
        )?;
        for (k, &(kind, comm)) in kinds.iter().enumerate() {
            let ids: Vec<u32> = (0..agents as u32).collect();
            let mut policies = make_policies(kind, &ids, None)?;
            let mut board = MessageBoard::new(agents);
            run_episode(
                &scenario,
                &murmur_world::Channel::default(),
                &murmur_world::Sensing::default(),
                |obs, _| {
                    let t = Instant::now();
                    let done =
                        exchange(policies[obs.agent_id as usize].as_mut(), obs, comm, |l| {
                            l.iter()
                                .filter_map(|a| board.serve(a.peer, obs.tick))
                                .collect()
                        })?;
                    samples[k].push(t.elapsed().as_micros() as u32);
                    if let Some(m) = done.message {
                        board.post(obs.agent_id, obs.tick, m);
                    }
                    Ok::<_, anyhow::Error>(done.decision.to_action(obs))
                },
            )?;
        }
        // In the same seed loop as the policies, so that VM drift between loops cannot make
        // a graph alone look slower than the whole decision that contains it.
        let (enc, act) = samples.split_at_mut(kinds.len() + 1);
        graph_latencies(&mut model, &scenario, &mut enc[kinds.len()], &mut act[0])?;
    }
    let names: Vec<String> = kinds
        .iter()
        .map(|(k, c)| format!("{k} ({c})"))
        .chain([
            "learned encoder.onnx".into(),
            "learned actor.onnx (K=1)".into(),
        ])
        .collect();
    let base = percentile(&mut samples[0].clone(), 0.5).max(1) as f64;
    let mut md = String::from(
        "| policy | decisions | p50 µs | p90 µs | p99 µs | max µs | p50 / ORCA |\n|---|---:|---:|---:|---:|---:|---:|\n",
    );
    let mut csv = String::from("policy,decisions,p50_us,p90_us,p99_us,max_us\n");
    for (name, s) in names.iter().zip(samples.iter_mut()) {
        let (p50, p90, p99) = (percentile(s, 0.5), percentile(s, 0.9), percentile(s, 0.99));
        let max = s.iter().copied().max().unwrap_or(0);
        md += &format!(
            "| {name} | {} | {p50} | {p90} | {p99} | {max} | {:.1} |\n",
            s.len(),
            p50 as f64 / base
        );
        csv += &format!("{name},{},{p50},{p90},{p99},{max}\n", s.len());
    }
    println!("circle, {agents} agents, {seeds} seeds, one thread, batch 1\n\n{md}");
    if let Some(dir) = out {
        std::fs::create_dir_all(&dir)?;
        std::fs::write(dir.join("decision_latency.csv"), csv)?;
        std::fs::write(dir.join("decision_latency.md"), md)?;
        eprintln!("wrote {}/decision_latency.{{csv,md}}", dir.display());
    }
    Ok(())
}

/// Encoder and actor call times of the shipped learned model on `scenario`'s observations,
/// appended to `enc` and `act`.
fn graph_latencies(
    model: &mut LearnedModel,
    scenario: &murmur_world::scenario::Scenario,
    enc: &mut Vec<u32>,
    act: &mut Vec<u32>,
) -> Result<()> {
    let agents = scenario.agents.len();
    let mut world = murmur_world::World::new(scenario);
    let mut obs = Vec::new();
    let mut f = Features::default();
    for _ in 0..100 {
        world.observe_all(&mut obs);
        for o in &obs {
            f.write_into(o)?;
            let flat = f.to_flat();
            let t = Instant::now();
            let e = model.encode(&flat)?;
            enc.push(t.elapsed().as_micros() as u32);
            let row = (f.neighbors[0], e.message);
            let t = Instant::now();
            model.logits(&e.encoding, &[row])?;
            act.push(t.elapsed().as_micros() as u32);
        }
        // Everyone stands still: the observations stay realistic (neighbours, maps) and cheap.
        world.step(&vec![None; agents]);
    }
    Ok(())
}

/// The `q` quantile (nearest rank) of `s`; sorts `s`.
fn percentile(s: &mut [u32], q: f64) -> u32 {
    if s.is_empty() {
        return 0;
    }
    s.sort_unstable();
    let k = ((q * s.len() as f64).ceil() as usize).clamp(1, s.len()) - 1;
    s[k]
}
