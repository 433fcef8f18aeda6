//! Cost of the client's hot path, against an in-process fake daemon:
//! `cargo bench -p pmtemp-client --bench latest`.

#[path = "../tests/common/mod.rs"]
mod common;

use common::{FakeDaemon, unique_namespace};
use criterion::{Criterion, criterion_group, criterion_main};
use pmtemp_client::{Client, ClientConfig};
use std::hint::black_box;
use std::time::Duration;

fn bench(c: &mut Criterion) {
    let ns = unique_namespace("bench");
    let mut daemon = FakeDaemon::start(&ns, 0);
    let config = ClientConfig {
        namespace: ns.clone(),
        max_age: Duration::from_secs(3600),
        ..ClientConfig::default()
    };
    let mut client = Client::connect(0, &config).expect("connect");
    daemon.publish_valid(80.0);
    assert!(client.latest().is_fresh());

    c.bench_function("latest, nothing new", |b| {
        b.iter(|| black_box(client.latest()))
    });
    c.bench_function("publish + notify + latest", |b| {
        b.iter(|| {
            daemon.publish_valid(81.0);
            black_box(client.latest())
        })
    });
    c.bench_function("publish + notify + wait_next", |b| {
        b.iter(|| {
            daemon.publish_valid(82.0);
            black_box(client.wait_next(Duration::from_millis(100)))
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
