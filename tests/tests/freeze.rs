//! Data age with real processes: a daemon frozen for 0.3 s (SIGSTOP, as this
//! kind of machine does by itself for shorter times) publishes its backlog with new
//! publish times when it resumes. Those estimates describe the magnet as it was before
//! the freeze, so a protection client with `max_age` 50 ms must not take any of them as
//! fresh: freshness is the age of the sample, not of the publication.

mod faults_support;

use std::time::{Duration, Instant};

use faults_support::{serial, serve, steady_scenario, write_daemon_config};
use pmtemp_client::{Client, ClientConfig, Reading};
use pmtemp_service::ipc;
use pmtemp_shared::TemperatureEstimate;
use pmtemp_tests::{Observer, Proc, producer_args, unique_namespace};

const MAX_AGE: Duration = Duration::from_millis(50);
const FREEZE: Duration = Duration::from_millis(300);

/// What polling a client for a while saw.
struct Polled {
    fresh: usize,
    /// Fresh readings whose data was older than `MAX_AGE` when the poll returned.
    too_old: usize,
    oldest: Duration,
    /// Readings of a VALID estimate published more than 2 `MAX_AGE` after its sample.
    backlog_read: usize,
    /// Such estimates among everything published (seen by `observer`, which keeps
    /// every estimate, where the client keeps only the newest).
    backlog_published: usize,
}

fn is_backlog(e: &TemperatureEstimate) -> bool {
    e.is_valid()
        && e.publish_timestamp_ns.saturating_sub(e.sample_timestamp_ns)
            > 2 * MAX_AGE.as_nanos() as u64
}

fn poll(client: &mut Client, observer: &Observer, span: Duration) -> Polled {
    let (mut fresh, mut too_old, mut oldest, mut backlog_read) = (0, 0, Duration::ZERO, 0);
    let mut published = Vec::new();
    let mut backlog_published = 0;
    let end = Instant::now() + span;
    while Instant::now() < end {
        let reading = client.latest();
        // The age is taken after `latest()` returned, so it can only be larger than the
        // one the client judged: a fresh reading older than MAX_AGE here is one it
        // should not have called fresh (or one that aged while we looked, which a
        // microsecond poll loop cannot explain by hundreds of milliseconds).
        let now_ns = ipc::now_ns();
        if reading.estimate().is_some_and(is_backlog) {
            backlog_read += 1;
        }
        observer.drain_estimates(&mut published);
        backlog_published += published.iter().filter(|e| is_backlog(e)).count();
        published.clear();
        if let Reading::Fresh(e) = reading {
            fresh += 1;
            let age = Duration::from_nanos(now_ns.saturating_sub(e.sample_timestamp_ns));
            if age > MAX_AGE + Duration::from_millis(5) {
                too_old += 1;
                oldest = oldest.max(age);
            }
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    Polled {
        fresh,
        too_old,
        oldest,
        backlog_read,
        backlog_published,
    }
}

#[test]
fn a_frozen_daemons_backlog_is_never_fresh() {
    let _turn = serial();
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("freeze");
    // A staleness timeout longer than the freeze: the daemon itself must not call the
    // producer silent because it was stopped (that is tested elsewhere).
    let config = write_daemon_config(
        dir.path(),
        &ns,
        "builtin",
        "staleness_timeout_ms = 2000.0\n",
        "",
    );
    let mut daemon = serve(dir.path(), "daemon", &config, false);
    let mut obs = Observer::new(&ns, 0, false);
    obs.wait_daemon(&mut daemon, Duration::from_secs(20));
    let scenario = steady_scenario(dir.path());
    let mut producer = Proc::pmtemp(
        "producer",
        dir.path(),
        &producer_args(&ns, 0, &scenario.display().to_string(), &[]),
    );
    let mut client = Client::connect(
        0,
        &ClientConfig {
            namespace: ns.clone(),
            max_age: MAX_AGE,
            ..Default::default()
        },
    )
    .expect("client");

    let end = Instant::now() + Duration::from_secs(30);
    while !client.latest().is_fresh() {
        assert!(
            Instant::now() < end,
            "no fresh estimate before the freeze\n{}{}",
            daemon.output(),
            producer.output()
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let Polled {
        fresh: fresh_before,
        too_old: too_old_before,
        ..
    } = poll(&mut client, &obs, Duration::from_millis(500));
    assert!(fresh_before > 0);
    assert_eq!(too_old_before, 0, "data older than max_age called fresh");

    daemon.signal(libc::SIGSTOP);
    let frozen_at = Instant::now();
    let Polled {
        fresh: fresh_frozen,
        too_old: too_old_frozen,
        ..
    } = poll(&mut client, &obs, FREEZE);
    daemon.signal(libc::SIGCONT);
    // While frozen nothing new arrives: after MAX_AGE the last estimate goes stale.
    assert!(frozen_at.elapsed() >= FREEZE);
    assert_eq!(
        too_old_frozen, 0,
        "stale data called fresh during the freeze"
    );
    assert!(
        fresh_frozen < 1000,
        "{fresh_frozen} fresh readings while the daemon was stopped"
    );

    // After the freeze the backlog (samples up to 300 ms old) is published at once.
    let Polled {
        fresh: fresh_after,
        too_old: too_old_after,
        oldest,
        backlog_read,
        backlog_published,
    } = poll(&mut client, &obs, Duration::from_secs(2));
    // The case is real: VALID estimates were published long after their sample, which
    // a rule on the publish time alone would have called fresh. (How many of them the
    // client itself read as its newest depends on the scheduling: the daemon works
    // through the backlog in a few milliseconds.)
    println!(
        "VALID estimates published more than 100 ms after their sample: {backlog_published}, \
         {backlog_read} of them read by the client"
    );
    assert!(backlog_published > 0, "the freeze left no backlog to judge");
    println!(
        "fresh readings: {fresh_before} before, {fresh_frozen} while frozen, {fresh_after} after; \
         too old but fresh: {too_old_after} (oldest {oldest:?})"
    );
    assert_eq!(
        too_old_after, 0,
        "{too_old_after} readings of the backlog called fresh, data up to {oldest:?} old"
    );
    assert!(fresh_after > 0, "never fresh again after the freeze");

    producer.terminate(Duration::from_secs(10));
    daemon.terminate(Duration::from_secs(10));
}
