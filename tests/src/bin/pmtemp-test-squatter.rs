//! A careless consumer for `tests/tests/consumers.rs`, in a process of its own: creates
//! the estimates service given as its argument with iceoryx2's default settings
//! (`open_or_create()`, as iceoryx2's examples do), holds it with a subscriber, prints
//! `SQUATTING` and keeps it until its stdin closes (then exits cleanly) or it is killed.

use iceoryx2::prelude::*;
use pmtemp_shared::TemperatureEstimate;
use std::io::{Read, Write};

fn main() {
    let service = std::env::args()
        .nth(1)
        .expect("usage: pmtemp-test-squatter SERVICE_NAME");
    let node = NodeBuilder::new()
        .name(&NodeName::new("pmtemp-test-squatter").unwrap())
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .expect("squatter node");
    let squatted = node
        .service_builder(&ServiceName::new(&service).unwrap())
        .publish_subscribe::<[TemperatureEstimate]>()
        .open_or_create()
        .expect("squatter service");
    let sub = squatted
        .subscriber_builder()
        .create()
        .expect("squatter subscriber");
    println!("SQUATTING {}", std::process::id());
    std::io::stdout().flush().unwrap();
    let _ = std::io::stdin().read_to_end(&mut Vec::new());
    drop(sub);
    drop(squatted);
    drop(node);
}
