//! iceoryx2 costs on murmur's own payloads: one MsgRequest → MsgReply round trip between two
//! processes (the peer busy-polls, or blocks on its request event), and publishing one
//! Observation to a subscriber.
//!
//! The bench binary re-runs itself as the peer (`MURMUR_BENCH_PEER=busy|blocking RUN`), so
//! both sides are real processes; the peer is killed when the bench ends.

use criterion::{Criterion, criterion_group};
use iceoryx2::prelude::*;
use murmur_protocol::ipc::{config, node, quiet_logs, service_name, waitset};
use murmur_protocol::{MsgReply, MsgRequest, Observation, PROTOCOL_VERSION};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

const AGENTS: usize = 2;

fn names(run: &str) -> (String, String) {
    (
        format!("murmur/{run}/bench/msg"),
        format!("murmur/{run}/bench/replies"),
    )
}

/// The peer: answers every request at once, polling or blocking on its event.
fn peer(mode: &str, run: &str) {
    quiet_logs();
    let cfg = config(AGENTS);
    let n = node("bench-peer", &cfg).expect("node");
    let (msg, replies) = names(run);
    let msg = service_name(&msg).expect("name");
    let server = n
        .service_builder(&msg)
        .request_response::<MsgRequest, MsgReply>()
        .open_or_create()
        .expect("rr service")
        .server_builder()
        .create()
        .expect("server");
    let listener = n
        .service_builder(&msg)
        .event()
        .open_or_create()
        .expect("event")
        .listener_builder()
        .create()
        .expect("listener");
    let wake = n
        .service_builder(&service_name(&replies).expect("name"))
        .event()
        .open_or_create()
        .expect("event")
        .notifier_builder()
        .create()
        .expect("notifier");
    let ws = waitset().expect("waitset");
    let _g = ws.attach_notification(&listener).expect("attach");
    let reply = MsgReply {
        version: PROTOCOL_VERSION,
        valid: 1,
        ..MsgReply::default()
    };
    loop {
        if mode == "blocking" {
            let _ = ws.wait_and_process_once_with_timeout(
                |_| CallbackProgression::Continue,
                Duration::from_millis(500),
            );
            let _ = listener.try_wait(|_| {});
        }
        while let Ok(Some(req)) = server.receive() {
            let _ = req.send_copy(reply);
            drop(req);
            let _ = wake.notify();
        }
        if mode != "blocking" {
            std::hint::spin_loop();
        }
    }
}

struct Peer(Child);
impl Drop for Peer {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn round_trip(c: &mut Criterion) {
    quiet_logs();
    let exe = std::env::current_exe().expect("current exe");
    for mode in ["busy", "blocking"] {
        let run = format!("bench-{}-{mode}", std::process::id());
        let cfg = config(AGENTS);
        let n = node("bench-client", &cfg).expect("node");
        let (msg, replies) = names(&run);
        let msg = service_name(&msg).expect("name");
        let rr = n
            .service_builder(&msg)
            .request_response::<MsgRequest, MsgReply>()
            .open_or_create()
            .expect("rr");
        let client = rr.client_builder().create().expect("client");
        let server_wake = n
            .service_builder(&msg)
            .event()
            .open_or_create()
            .expect("event")
            .notifier_builder()
            .create()
            .expect("notifier");
        let done = n
            .service_builder(&service_name(&replies).expect("name"))
            .event()
            .open_or_create()
            .expect("event")
            .listener_builder()
            .create()
            .expect("listener");
        let ws = waitset().expect("waitset");
        let _g = ws.attach_notification(&done).expect("attach");
        let _peer = Peer(
            Command::new(&exe)
                .env("MURMUR_BENCH_PEER", mode)
                .env("MURMUR_BENCH_RUN", &run)
                .spawn()
                .expect("spawn peer"),
        );
        let started = Instant::now();
        while rr.dynamic_config().number_of_servers() == 0 {
            assert!(
                started.elapsed() < Duration::from_secs(10),
                "peer did not start"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
        let req = MsgRequest {
            version: PROTOCOL_VERSION,
            requester: 0,
            tick: 1,
        };
        c.bench_function(&format!("msg_round_trip/{mode}"), |b| {
            b.iter(|| {
                let pending = client.send_copy(req).expect("send");
                if mode == "blocking" {
                    let _ = server_wake.notify();
                }
                loop {
                    if let Ok(Some(r)) = pending.receive() {
                        break r.valid;
                    }
                    if mode == "blocking" {
                        let _ = ws.wait_and_process_once_with_timeout(
                            |_| CallbackProgression::Continue,
                            Duration::from_millis(100),
                        );
                        let _ = done.try_wait(|_| {});
                    } else {
                        std::hint::spin_loop();
                    }
                }
            })
        });
    }
}

fn publish(c: &mut Criterion) {
    let run = format!("bench-{}-pub", std::process::id());
    let cfg = config(AGENTS);
    let n = node("bench-pub", &cfg).expect("node");
    let svc = n
        .service_builder(&service_name(&format!("murmur/{run}/bench/obs")).expect("name"))
        .publish_subscribe::<Observation>()
        .open_or_create()
        .expect("pubsub");
    let publisher = svc.publisher_builder().create().expect("publisher");
    let subscriber = svc.subscriber_builder().create().expect("subscriber");
    let obs = Observation::default();
    c.bench_function("publish_receive_observation", |b| {
        b.iter(|| {
            let sample = publisher.loan_uninit().expect("loan");
            sample.write_payload(obs).send().expect("send");
            subscriber.receive().expect("receive").map(|s| s.tick)
        })
    });
}

criterion_group!(benches, round_trip, publish);

fn main() {
    if let (Ok(mode), Ok(run)) = (
        std::env::var("MURMUR_BENCH_PEER"),
        std::env::var("MURMUR_BENCH_RUN"),
    ) {
        peer(&mode, &run);
        return;
    }
    benches();
    Criterion::default().configure_from_args().final_summary();
}
