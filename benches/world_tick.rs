//! One world tick (move, collide, sense every agent) at 16 and 50 agents among obstacles.

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use murmur_world::scenario::{ScenarioOptions, builtin};
use murmur_world::{Command, World};
use std::hint::black_box;

fn tick(c: &mut Criterion) {
    let mut group = c.benchmark_group("world_tick");
    for n in [16usize, 50] {
        let scenario = builtin(
            "obstacles",
            &ScenarioOptions {
                agents: Some(n),
                seed: 1,
                ..Default::default()
            },
        )
        .expect("obstacles scenario");
        // Every agent starts active on the circle, so each tick moves, collision-checks and
        // senses all of them (the 30x30 crop and the neighbour list per agent).
        let world = World::new(&scenario);
        let forward: Vec<Option<Command>> = vec![
            Some(Command {
                speed: 1.0,
                turn: 0.0
            });
            n
        ];
        let mut observations = Vec::new();
        group.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter_batched_ref(
                || world.clone(),
                |w| {
                    w.step(black_box(&forward));
                    w.observe_all(&mut observations);
                    black_box(observations.len())
                },
                criterion::BatchSize::SmallInput,
            )
        });
    }
    group.finish();
}

criterion_group!(benches, tick);
criterion_main!(benches);
