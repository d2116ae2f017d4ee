//! iceoryx2 0.10: request-response (poll / wait / spin-then-block) and publish-subscribe.
//!
//! Request-response has no wake-up of its own in 0.10, so the blocking modes pair it with
//! event services (cookbook §3): the client notifies the server's listener (event service with
//! the RR service's name) after `send`, the server notifies the client's `.../done` listener
//! after replying. Waiting is done in a WaitSet (epoll), never `Listener::timed_wait`.

use crate::util::{check_alive, now_ns, stopped};
use crate::{BenchReply, Mode, ObsBody, RttBody};
use anyhow::{Result, anyhow, bail};
use core::time::Duration;
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;

type Rr = iceoryx2::service::port_factory::request_response::PortFactory<
    ipc::Service,
    u64,
    (),
    BenchReply,
    (),
>;
type Ev = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

/// Node with an explicit default config (no config-file lookup) and no signal handlers.
pub fn node(name: &str) -> Result<Node<ipc::Service>> {
    let cfg = Config::default();
    NodeBuilder::new()
        .name(&NodeName::new(name)?)
        .config(&cfg)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| anyhow!("node create: {e:?}"))
}

fn waitset() -> Result<WaitSet<ipc::Service>> {
    WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| anyhow!("waitset: {e:?}"))
}

fn sname(s: &str) -> Result<ServiceName> {
    ServiceName::new(s).map_err(|e| anyhow!("service name {s:?}: {e:?}"))
}

fn ev(node: &Node<ipc::Service>, name: &str) -> Result<Ev> {
    node.service_builder(&sname(name)?)
        .event()
        .max_notifiers(2)
        .max_listeners(2)
        .max_nodes(2)
        .open_or_create()
        .map_err(|e| anyhow!("event service {name}: {e:?}"))
}

fn rr_services(node: &Node<ipc::Service>, run: &str) -> Result<(Rr, Ev, Ev)> {
    let name = format!("murmur-bench/{run}/rr");
    let rr = node
        .service_builder(&sname(&name)?)
        .request_response::<u64, BenchReply>()
        .max_servers(1)
        .max_clients(1)
        .max_nodes(2)
        .max_active_requests_per_client(2)
        .max_response_buffer_size(1)
        .open_or_create()
        .map_err(|e| anyhow!("rr service: {e:?}"))?;
    let req_ev = ev(node, &name)?; // same name as the RR service: the server's wake-up
    let done_ev = ev(node, &format!("murmur-bench/{run}/rr_done"))?; // the client's wake-up
    Ok((rr, req_ev, done_ev))
}

fn drain(l: &Listener<ipc::Service>) {
    let _ = l.try_wait(|_| {});
}

/// Blocks (epoll in the WaitSet) until `l` is notified or 200 ms pass; drains `l` and returns
/// whether a notification was consumed.
fn block_on(ws: &WaitSet<ipc::Service>, l: &Listener<ipc::Service>) -> Result<bool> {
    let mut got = false;
    ws.wait_and_process_once_with_timeout(
        |_| {
            let _ = l.try_wait(|_| got = true);
            CallbackProgression::Continue
        },
        Duration::from_millis(200),
    )
    .map_err(|e| anyhow!("waitset wait: {e:?}"))?;
    Ok(got)
}

/// Like `block_on`, but blocking in the listener itself (recvfrom with SO_RCVTIMEO) instead of
/// a WaitSet. Wake-ups by notification are immediate; only the 200 ms timeout is coarse.
fn block_listener(l: &Listener<ipc::Service>) -> Result<bool> {
    let mut got = false;
    l.timed_wait(|_| got = true, Duration::from_millis(200))
        .map_err(|e| anyhow!("listener wait: {e:?}"))?;
    Ok(got)
}

// ------------------------------------------------------------------ request-response server

pub fn rr_server(run: &str, mode: Mode, spin_ns: u64) -> Result<()> {
    if mode == Mode::SpinPinned {
        crate::util::pin_to_cpu(1);
    }
    let node = node("mtb-server")?;
    let (rr, req_ev, done_ev) = rr_services(&node, run)?;
    let server = rr
        .server_builder()
        .create()
        .map_err(|e| anyhow!("server: {e:?}"))?;
    let listener = req_ev
        .listener_builder()
        .create()
        .map_err(|e| anyhow!("listener: {e:?}"))?;
    let notifier = done_ev
        .notifier_builder()
        .create()
        .map_err(|e| anyhow!("notifier: {e:?}"))?;
    let ws = waitset()?;
    let _guard = ws
        .attach_notification(&listener)
        .map_err(|e| anyhow!("attach: {e:?}"))?;
    println!("READY");
    let reply = BenchReply {
        seq: 0,
        message: [0.5; 32],
    };
    // serve everything that is there; true if something was served
    let serve = || -> Result<bool> {
        let mut any = false;
        while let Some(req) = server.receive().map_err(|e| anyhow!("receive: {e:?}"))? {
            let seq = *req;
            req.loan_uninit()
                .map_err(|e| anyhow!("loan: {e:?}"))?
                .write_payload(BenchReply { seq, ..reply })
                .send()
                .map_err(|e| anyhow!("send: {e:?}"))?;
            drop(req);
            if mode != Mode::Poll {
                notifier.notify().map_err(|e| anyhow!("notify: {e:?}"))?;
            }
            any = true;
        }
        Ok(any)
    };
    let mut last_active = now_ns();
    while !stopped() {
        match mode {
            Mode::Poll => {
                if !serve()? {
                    core::hint::spin_loop();
                }
            }
            Mode::Wait => {
                serve()?;
                block_on(&ws, &listener)?;
            }
            Mode::Listener => {
                serve()?;
                block_listener(&listener)?;
            }
            Mode::Spin | Mode::SpinPinned => {
                if serve()? {
                    last_active = now_ns();
                } else if now_ns() - last_active < spin_ns {
                    core::hint::spin_loop();
                } else {
                    // drain, look once more, then sleep until notified
                    drain(&listener);
                    if !serve()? {
                        block_on(&ws, &listener)?;
                    }
                    last_active = now_ns();
                }
            }
        }
    }
    Ok(())
}

// ------------------------------------------------------------------ request-response client

/// Client side of one block: sets up, then hands a `call(seq) -> reply seq` to `body`.
pub fn rr_client(run: &str, mode: Mode, spin_ns: u64, body: &mut RttBody<'_>) -> Result<()> {
    // spin-then-block, pinned variant: client on CPU 0 (restored afterwards), server on CPU 1
    let _pin = (mode == Mode::SpinPinned).then(|| crate::util::PinGuard::pin(0));
    let node = node("mtb-client")?;
    let (rr, req_ev, done_ev) = rr_services(&node, run)?;
    let client = rr
        .client_builder()
        .create()
        .map_err(|e| anyhow!("client: {e:?}"))?;
    let notifier = req_ev
        .notifier_builder()
        .create()
        .map_err(|e| anyhow!("notifier: {e:?}"))?;
    let done = done_ev
        .listener_builder()
        .create()
        .map_err(|e| anyhow!("listener: {e:?}"))?;
    let ws = waitset()?;
    let _guard = ws
        .attach_notification(&done)
        .map_err(|e| anyhow!("attach: {e:?}"))?;
    let mut call = |seq: u64| -> Result<u64> {
        let pending = client.send_copy(seq).map_err(|e| anyhow!("send: {e:?}"))?;
        if mode != Mode::Poll {
            notifier.notify().map_err(|e| anyhow!("notify: {e:?}"))?;
        }
        let t0 = now_ns();
        let mut n: u32 = 0;
        loop {
            if let Some(r) = pending.receive().map_err(|e| anyhow!("receive: {e:?}"))? {
                return Ok(r.seq);
            }
            n = n.wrapping_add(1);
            let spin = match mode {
                Mode::Poll => true,
                Mode::Wait | Mode::Listener => false,
                Mode::Spin | Mode::SpinPinned => now_ns() - t0 < spin_ns,
            };
            if spin {
                core::hint::spin_loop();
                if n.is_multiple_of(4096) {
                    check_alive(t0, "reply")?;
                }
                continue;
            }
            if matches!(mode, Mode::Spin | Mode::SpinPinned) {
                // the spin phase may have left a stale notification: drain, look again, sleep
                drain(&done);
                if let Some(r) = pending.receive().map_err(|e| anyhow!("receive: {e:?}"))? {
                    return Ok(r.seq);
                }
            }
            if mode == Mode::Listener {
                block_listener(&done)?;
            } else {
                block_on(&ws, &done)?;
            }
            check_alive(t0, "reply")?;
        }
    };
    body(&mut call)
}

// ------------------------------------------------------------------ observation delivery (pub-sub)

type Ps = iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [u8], ()>;

fn obs_service(node: &Node<ipc::Service>, run: &str) -> Result<(Ps, Ev, Ev)> {
    let name = format!("murmur-bench/{run}/obs");
    let ps = node
        .service_builder(&sname(&name)?)
        .publish_subscribe::<[u8]>()
        .max_publishers(1)
        .max_subscribers(1)
        .max_nodes(2)
        .history_size(0)
        .subscriber_max_buffer_size(1)
        .open_or_create()
        .map_err(|e| anyhow!("pubsub service: {e:?}"))?;
    let data_ev = ev(node, &name)?; // sender -> receiver: "a sample is there"
    let ack_ev = ev(node, &format!("murmur-bench/{run}/obs_ack"))?; // receiver -> sender: "send the next"
    Ok((ps, data_ev, ack_ev))
}

/// Sender (peer). Lock-step: wait for go/ack, sleep `gap`, loan, write the whole payload in
/// place, stamp CLOCK_MONOTONIC + seq into the first 16 bytes, send, notify.
pub fn obs_sender(run: &str, size: usize, gap: Duration) -> Result<()> {
    let node = node("mtb-obs-sender")?;
    let (ps, data_ev, ack_ev) = obs_service(&node, run)?;
    let publisher = ps
        .publisher_builder()
        .initial_max_slice_len(size)
        .allocation_strategy(AllocationStrategy::Static)
        .create()
        .map_err(|e| anyhow!("publisher: {e:?}"))?;
    let notifier = data_ev
        .notifier_builder()
        .create()
        .map_err(|e| anyhow!("notifier: {e:?}"))?;
    let ack = ack_ev
        .listener_builder()
        .create()
        .map_err(|e| anyhow!("listener: {e:?}"))?;
    let ws = waitset()?;
    let _g = ws
        .attach_notification(&ack)
        .map_err(|e| anyhow!("attach: {e:?}"))?;
    println!("READY");
    let mut seq: u64 = 0;
    while !stopped() {
        // wait for go / ack
        loop {
            let mut got = false;
            ack.try_wait(|_| got = true)
                .map_err(|e| anyhow!("try_wait: {e:?}"))?;
            if got || block_on(&ws, &ack)? || stopped() {
                break;
            }
        }
        if stopped() {
            break;
        }
        std::thread::sleep(gap);
        let mut s = publisher
            .loan_slice_uninit(size)
            .map_err(|e| anyhow!("loan: {e:?}"))?;
        let buf: &mut [u8] = unsafe {
            let p = s.payload_mut();
            let ptr = p.as_mut_ptr() as *mut u8;
            core::ptr::write_bytes(ptr, (seq & 0xff) as u8, size); // "produce" the observation in place
            core::slice::from_raw_parts_mut(ptr, size)
        };
        buf[8..16].copy_from_slice(&seq.to_ne_bytes());
        buf[0..8].copy_from_slice(&now_ns().to_ne_bytes());
        unsafe { s.assume_init() }
            .send()
            .map_err(|e| anyhow!("send: {e:?}"))?;
        notifier.notify().map_err(|e| anyhow!("notify: {e:?}"))?;
        seq += 1;
    }
    Ok(())
}

/// Receiver side of one block: `body` gets `ack()` (go / next) and `recv() -> (latency ns, seq)`.
pub fn obs_receiver(run: &str, size: usize, body: &mut ObsBody<'_>) -> Result<()> {
    let node = node("mtb-obs-receiver")?;
    let (ps, data_ev, ack_ev) = obs_service(&node, run)?;
    let sub = ps
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow!("subscriber: {e:?}"))?;
    let data = data_ev
        .listener_builder()
        .create()
        .map_err(|e| anyhow!("listener: {e:?}"))?;
    let ack = ack_ev
        .notifier_builder()
        .create()
        .map_err(|e| anyhow!("notifier: {e:?}"))?;
    let ws = waitset()?;
    let _g = ws
        .attach_notification(&data)
        .map_err(|e| anyhow!("attach: {e:?}"))?;
    let mut ack_fn = || -> Result<()> {
        ack.notify().map_err(|e| anyhow!("ack notify: {e:?}"))?;
        Ok(())
    };
    let mut recv = || -> Result<(u64, u64)> {
        let t0 = now_ns();
        loop {
            if let Some(s) = sub.receive().map_err(|e| anyhow!("receive: {e:?}"))? {
                let t1 = now_ns();
                let p: &[u8] = s.payload();
                if p.len() != size {
                    bail!("sample of {} bytes, expected {size}", p.len());
                }
                let ts = u64::from_ne_bytes(p[0..8].try_into().unwrap());
                let seq = u64::from_ne_bytes(p[8..16].try_into().unwrap());
                return Ok((t1.saturating_sub(ts), seq));
            }
            block_on(&ws, &data)?;
            check_alive(t0, "observation")?;
        }
    };
    body(&mut ack_fn, &mut recv)
}
