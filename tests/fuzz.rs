//! Fuzzing as a habit, on the stable toolchain (cargo fuzz needs nightly, which this project's
//! machines cannot fetch): a seeded mutational fuzzer, bounded in time, over every parser of
//! untrusted input — scenario, channel and sensing TOML files, and every wire payload's decoder
//! with its check. Each target mutates a small corpus of valid inputs (byte flips, cuts,
//! duplications, tokens from a dictionary of the formats' keys and awkward numbers) and asserts
//! that nothing panics; an accepted scenario must also be built into a world, observed and
//! stepped once without a panic.
//!
//! `MURMUR_FUZZ_SECS` (default 5) is the budget per target; `MURMUR_FUZZ_SEED` picks the
//! stream (default: fixed, so CI repeats itself). The executions and their rate go to stderr
//! (`cargo test --test fuzz -- --nocapture`). A failing input is printed, escaped, in the
//! panic message: add it to the corpus below once fixed.

use murmur_protocol::wire::{Plain, from_bytes};
use murmur_protocol::{Action, Control, MsgReply, MsgRequest, Observation};
use murmur_world::scenario::from_toml_str;
use murmur_world::{ChannelConfig, Command, SensingConfig, World};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::time::{Duration, Instant};

/// xorshift64*: enough randomness for mutations, no dependency.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

fn budget() -> Duration {
    let secs = std::env::var("MURMUR_FUZZ_SECS")
        .ok()
        .and_then(|s| s.parse::<f64>().ok())
        .filter(|s| s.is_finite() && *s >= 0.0)
        .unwrap_or(5.0);
    Duration::from_secs_f64(secs)
}

fn rng(target: u64) -> Rng {
    let seed = std::env::var("MURMUR_FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse::<u64>().ok())
        .unwrap_or(0x6d75_726d_7572);
    Rng((seed ^ target.wrapping_mul(0x9E37_79B9_7F4A_7C15)) | 1)
}

const TOKENS: &[&str] = &[
    "=",
    "[",
    "]",
    "[[",
    "]]",
    "\"",
    ",",
    "\n",
    "#",
    "{",
    "}",
    ".",
    "-",
    "+",
    "0",
    "1",
    "-1",
    "0.0",
    "1e308",
    "-1e308",
    "3.5e38",
    "nan",
    "inf",
    "-inf",
    "1e-320",
    "18446744073709551616",
    "true",
    "\"x\"",
    "[[agents]]",
    "[[obstacles]]",
    "[defaults]",
    "start = [0.0, 0.0]",
    "goal = [4.0, 0.0]",
    "radius = ",
    "v_pref = ",
    "heading = ",
    "max_ticks = ",
    "kind = \"rect\"",
    "kind = \"circle\"",
    "kind = \"polygon\"",
    "center = [1.0, 1.0]",
    "size = [0.5, 0.5]",
    "vertices = [[0,0],[1,0],[0,1]]",
    "model = \"log-distance\"",
    "model = \"disk\"",
    "[path_loss]",
    "[delay]",
    "jitter = \"exponential\"",
    "range_m = ",
    "loss = ",
    "bandwidth_kbit_s = ",
    "occlusion = \"walls-and-robots\"",
    "fov_deg = ",
    "[noise]",
    "position_m = ",
    "velocity_m_s = ",
];

/// One mutation of `input`: a flip, a cut, a duplicated range or an inserted token.
fn mutate(input: &[u8], r: &mut Rng) -> Vec<u8> {
    let mut v = input.to_vec();
    for _ in 0..1 + r.below(4) {
        let at = r.below(v.len() + 1);
        match r.below(4) {
            0 if !v.is_empty() => {
                let i = at.min(v.len() - 1);
                v[i] ^= 1 << r.below(8);
            }
            1 if !v.is_empty() => {
                let end = (at + 1 + r.below(16)).min(v.len());
                v.drain(at.min(end)..end);
            }
            2 if !v.is_empty() => {
                let start = at.min(v.len() - 1);
                let end = (start + 1 + r.below(64)).min(v.len());
                let piece = v[start..end].to_vec();
                let to = r.below(v.len() + 1);
                v.splice(to..to, piece);
            }
            _ => {
                let t = TOKENS[r.below(TOKENS.len())].as_bytes();
                v.splice(at..at, t.iter().copied());
            }
        }
    }
    v.truncate(64 * 1024);
    v
}

/// Runs `one` on mutations of `corpus` for the budget; `one` says whether the input was
/// accepted, and accepted mutants join the pool (so mutations stack on inputs that get past
/// the parser, a poor man's coverage guidance). Returns (executions, accepted).
fn fuzz(
    name: &str,
    target: u64,
    corpus: &[&[u8]],
    mut one: impl FnMut(&[u8]) -> bool,
) -> (u64, u64) {
    let mut r = rng(target);
    let started = Instant::now();
    let limit = budget();
    let mut pool: Vec<Vec<u8>> = corpus.iter().map(|c| c.to_vec()).collect();
    let (mut execs, mut accepted) = (0u64, 0u64);
    loop {
        let base = &pool[r.below(pool.len())];
        let input = mutate(base, &mut r);
        let Ok(ok) = catch_unwind(AssertUnwindSafe(|| one(&input))) else {
            panic!(
                "{name}: panicked on input {:?}",
                String::from_utf8_lossy(&input)
            );
        };
        execs += 1;
        accepted += u64::from(ok);
        // Keep accepted mutants (a bounded pool), so mutations stack.
        if ok {
            if pool.len() < 256 {
                pool.push(input);
            } else {
                let k = r.below(pool.len());
                pool[k] = input;
            }
        }
        if execs.is_multiple_of(64) && started.elapsed() >= limit {
            break;
        }
    }
    let s = started.elapsed().as_secs_f64();
    eprintln!(
        "fuzz {name}: {execs} executions in {s:.1} s ({:.0}/s), {accepted} accepted",
        execs as f64 / s
    );
    (execs, accepted)
}

const SCENARIOS: &[&[u8]] = &[
    include_bytes!("../scenarios/partial/doorway.toml"),
    b"max_ticks = 20\n[[agents]]\nstart = [0.0, 0.0]\ngoal = [4.0, 0.0]\nheading = 1.0\n[[agents]]\nstart = [4.0, 0.3]\ngoal = [0.0, 0.3]\nradius = 0.4\n[[obstacles]]\nkind = \"polygon\"\nvertices = [[2.0, 2.0], [3.0, 2.0], [2.5, 3.0]]\n[[obstacles]]\nkind = \"circle\"\ncenter = [2.0, -2.0]\nradius = 0.5\n",
];

#[test]
fn scenario_files_never_panic_and_what_they_accept_runs_a_tick() {
    let (execs, accepted) = fuzz("scenario TOML", 1, SCENARIOS, |input| {
        let Ok(text) = std::str::from_utf8(input) else {
            return false;
        };
        let Ok(s) = from_toml_str(text, "fuzz", "fuzz") else {
            return false;
        };
        {
            let mut w = World::new(&s);
            let mut obs = Vec::new();
            w.observe_all(&mut obs);
            let go = Some(Command {
                speed: 1.0,
                turn: 0.1,
            });
            w.step(&vec![go; w.agents.len()]);
            w.observe_all(&mut obs);
        }
        true
    });
    assert!(execs > 0 && accepted > 0, "no mutant got past the parser");
}

#[test]
fn channel_and_sensing_files_never_panic() {
    let dir = std::env::temp_dir().join(format!("murmur-fuzz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("scratch dir");
    let file = dir.join("input.toml");
    let channels: &[&[u8]] = &[
        b"model = \"log-distance\"\nrange_m = 30.0\nloss = 0.05\nbandwidth_kbit_s = 250.0\n[path_loss]\ntx_power_dbm = 0.0\nexponent = 3.0\nshadowing_db = 8.0\nwall_db = 10.0\nnoise_floor_dbm = -85.0\n[delay]\nbase_ms = 3.0\njitter = \"exponential\"\njitter_ms = 5.0\n",
        b"model = \"disk\"\nrange_m = 4\n",
    ];
    let (execs, _) = fuzz("channel TOML", 2, channels, |input| {
        if std::fs::write(&file, input).is_ok()
            && let Ok(c) = ChannelConfig::resolve(file.to_str().unwrap_or_default())
        {
            let ch = murmur_world::Channel::new(c, 1);
            let (a, b) = (
                murmur_world::Vec2::new(0.0, 0.0),
                murmur_world::Vec2::new(3.0, 1.0),
            );
            let _ = ch.link(1, 0, 1, a, b, &[]);
            return true;
        }
        false
    });
    let sensings: &[&[u8]] = &[
        b"range_m = 6.0\nocclusion = \"walls-and-robots\"\nfov_deg = 270\n[noise]\nposition_m = 0.05\nvelocity_m_s = 0.1\n",
    ];
    let (execs2, _) = fuzz("sensing TOML", 3, sensings, |input| {
        std::fs::write(&file, input).is_ok()
            && SensingConfig::resolve(file.to_str().unwrap_or_default()).is_ok()
    });
    let _ = std::fs::remove_dir_all(&dir);
    assert!(execs > 0 && execs2 > 0);
}

/// Bytes of a valid `T` as the wire carries it.
fn bytes_of<T: Plain>(v: &T) -> Vec<u8> {
    murmur_protocol::wire::to_bytes(v).to_vec()
}

#[test]
fn wire_decoders_and_their_checks_never_panic() {
    let obs = Observation {
        agent_id: 3,
        neighbor_count: 2,
        ..Observation::default()
    };
    let action = Action::new(5, 3, 22, 1.0, 0.0);
    let corpus: Vec<Vec<u8>> = vec![
        bytes_of(&obs),
        bytes_of(&action),
        bytes_of(&MsgRequest::default()),
        bytes_of(&MsgReply::default()),
        bytes_of(&Control::default()),
        vec![],
    ];
    let refs: Vec<&[u8]> = corpus.iter().map(Vec::as_slice).collect();
    let (execs, _) = fuzz("wire payloads", 4, &refs, |input| {
        let mut ok = false;
        if let Some(o) = from_bytes::<Observation>(input) {
            ok |= o.validate().is_ok();
            let _ = o.validate();
            let _ = o.validate_for(3);
            let _ = o.neighbors().len();
        }
        if let Some(a) = from_bytes::<Action>(input) {
            let _ = a.check(3);
        }
        if let Some(r) = from_bytes::<MsgReply>(input) {
            let _ = r.check(3, 5, 1.0);
        }
        if let Some(c) = from_bytes::<Control>(input) {
            let _ = (0..200).filter(|&i| c.is_gone(i)).count();
            let _ = c.check(8);
        }
        let _ = from_bytes::<MsgRequest>(input);
        ok
    });
    assert!(execs > 0);
}
