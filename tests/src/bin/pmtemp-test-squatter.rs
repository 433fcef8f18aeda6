//! A careless consumer for the squatter tests (`tests/tests/consumers.rs`,
//! `tests/tests/squatter_type.rs`), in a process of its own: creates the estimates service
//! given as its argument with iceoryx2's default settings (`open_or_create()`, as
//! iceoryx2's examples do), holds it with a subscriber, prints `SQUATTING` and keeps it
//! until its stdin closes (then exits cleanly) or it is killed.
//!
//! With `--other-type` it creates the service with a payload type of its own
//! (`acme::Reading`), as a program that happens to use the same name would.

use iceoryx2::prelude::*;
use pmtemp_shared::TemperatureEstimate;
use std::io::{Read, Write};

/// Another program's message.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("acme::Reading")]
struct Reading {
    value: f64,
}

fn main() {
    let mut args = std::env::args().skip(1);
    let service = args
        .next()
        .expect("usage: pmtemp-test-squatter SERVICE_NAME [--other-type]");
    let other_type = args.next().as_deref() == Some("--other-type");
    let node = NodeBuilder::new()
        .name(&NodeName::new("pmtemp-test-squatter").unwrap())
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .expect("squatter node");
    let name = ServiceName::new(&service).unwrap();
    let held: (Box<dyn std::any::Any>, Box<dyn std::any::Any>) = if other_type {
        let squatted = node
            .service_builder(&name)
            .publish_subscribe::<Reading>()
            .open_or_create()
            .expect("squatter service");
        let sub = squatted
            .subscriber_builder()
            .create()
            .expect("squatter subscriber");
        (Box::new(sub), Box::new(squatted))
    } else {
        let squatted = node
            .service_builder(&name)
            .publish_subscribe::<[TemperatureEstimate]>()
            .open_or_create()
            .expect("squatter service");
        let sub = squatted
            .subscriber_builder()
            .create()
            .expect("squatter subscriber");
        (Box::new(sub), Box::new(squatted))
    };
    println!("SQUATTING {}", std::process::id());
    std::io::stdout().flush().unwrap();
    let _ = std::io::stdin().read_to_end(&mut Vec::new());
    // The subscriber before its service, both before the node.
    let (sub, squatted) = held;
    drop(sub);
    drop(squatted);
    drop(node);
}
