//! A minimal agent process for testing the world on its own: it takes murmur-agent's command
//! line (`AgentArgs`; it uses only run id, id, agent count and policy), decides with
//! `murmur_agent::make_policy` and never communicates. It exits on
//! `Control{Shutdown}`, or when the world's node is gone or its parent changed.
//!
//! `murmur-world --agent-bin target/debug/examples/fake-agent ...`

use clap::Parser;
use iceoryx2::prelude::*;
use murmur_protocol::agent_cli::AgentArgs;
use murmur_protocol::{
    Action, Control, ControlKind, Observation, PROTOCOL_VERSION, READY_TICK, RunId, ipc as mipc,
};
use std::time::Duration;

type R<T> = Result<T, Box<dyn std::error::Error>>;

fn main() -> R<()> {
    mipc::quiet_logs();
    let args = AgentArgs::parse();
    let run = RunId::new(&args.run_id)?;
    let (id, n) = (args.id, args.agents);
    let mut policy = murmur_agent::make_policy(args.policy, id, None)?;
    let parent = unsafe { libc::getppid() };

    let cfg = mipc::config(n);
    let node = mipc::node(&format!("fake-agent-{id}"), &cfg)?;
    let sn = |s: String| mipc::service_name(&s);
    let obs_svc = node
        .service_builder(&sn(run.obs(id))?)
        .publish_subscribe::<Observation>()
        .open()
        .map_err(|e| format!("{e:?}"))?;
    let obs = obs_svc
        .subscriber_builder()
        .create()
        .map_err(|e| format!("{e:?}"))?;
    let obs_wake = node
        .service_builder(&sn(run.obs(id))?)
        .event()
        .open()
        .map_err(|e| format!("{e:?}"))?
        .listener_builder()
        .create()
        .map_err(|e| format!("{e:?}"))?;
    let action = node
        .service_builder(&sn(run.action(id))?)
        .publish_subscribe::<Action>()
        .open()
        .map_err(|e| format!("{e:?}"))?
        .publisher_builder()
        .create()
        .map_err(|e| format!("{e:?}"))?;
    let acted = node
        .service_builder(&sn(run.actions_ready())?)
        .event()
        .open()
        .map_err(|e| format!("{e:?}"))?
        .notifier_builder()
        .create()
        .map_err(|e| format!("{e:?}"))?;
    let control = node
        .service_builder(&sn(run.control())?)
        .publish_subscribe::<Control>()
        .open()
        .map_err(|e| format!("{e:?}"))?
        .subscriber_builder()
        .create()
        .map_err(|e| format!("{e:?}"))?;
    let control_wake = node
        .service_builder(&sn(run.control())?)
        .event()
        .open()
        .map_err(|e| format!("{e:?}"))?
        .listener_builder()
        .create()
        .map_err(|e| format!("{e:?}"))?;
    let mut world = None;
    obs_svc.dynamic_config().list_publishers(|p| {
        world = Some(p.node_id);
        CallbackProgression::Stop
    });
    let world = world.ok_or("no world publisher on the obs service")?;

    let mut ready = Action::new(READY_TICK, id, -1, 0.0, 0.0);
    ready.version = PROTOCOL_VERSION;
    action.send_copy(ready).map_err(|e| format!("{e:?}"))?;
    acted.notify().map_err(|e| format!("{e:?}"))?;

    let ws = mipc::waitset()?;
    let _g1 = ws
        .attach_notification(&obs_wake)
        .map_err(|e| format!("{e:?}"))?;
    let _g2 = ws
        .attach_notification(&control_wake)
        .map_err(|e| format!("{e:?}"))?;
    loop {
        let mut woke = false;
        ws.wait_and_process_once_with_timeout(
            |_| {
                woke = true;
                let _ = obs_wake.try_wait(|_| {});
                let _ = control_wake.try_wait(|_| {});
                CallbackProgression::Continue
            },
            Duration::from_millis(250),
        )
        .map_err(|e| format!("{e:?}"))?;
        while let Some(c) = control.receive().map_err(|e| format!("{e:?}"))? {
            if c.kind == ControlKind::Shutdown as u32 {
                return Ok(());
            }
        }
        let mut newest = None;
        while let Some(o) = obs.receive().map_err(|e| format!("{e:?}"))? {
            newest = Some(*o);
        }
        if let Some(o) = newest {
            o.validate()?;
            if o.status().is_some_and(|s| !s.is_final()) {
                let a = policy.decide(&o)?.to_action(&o);
                action.send_copy(a).map_err(|e| format!("{e:?}"))?;
                acted.notify().map_err(|e| format!("{e:?}"))?;
            }
        }
        if !woke && (!mipc::node_alive(&cfg, world) || unsafe { libc::getppid() } != parent) {
            eprintln!("fake-agent {id}: world gone; exiting");
            return Ok(());
        }
    }
}
