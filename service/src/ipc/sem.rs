//! The semaphore event trigger: a faster wake-up for the event-driven latency path.
//!
//! iceoryx2's default event (`ipc::Service`) signals through a Unix datagram socket:
//! about eight system calls per notification (O_NONBLOCK toggling, a draining
//! `recvfrom`). iceoryx2-cal also ships a trigger built on a process-shared semaphore
//! (`event::SemaphoreShmCountingBitSet`), one `futex` per wake-up. [`SemService`] is
//! `ipc::Service` with only its `Event` replaced by that trigger. pmtemp uses it for the
//! two wake-ups of the latency path and nothing else; samples, estimates and status stay
//! on `ipc::Service`:
//!
//! * `{namespace}/samples/events` ([`sample_wake_service`]): one service per namespace,
//!   not per drive, that every producer of the namespace notifies after publishing and
//!   the daemon (`wait = { strategy = "semaphore" }`) blocks on. One, because a daemon
//!   can block on one such listener only (see below).
//! * `{namespace}/drive-N/estimates/events` ([`estimate_wake_service`]): notified by that
//!   daemon after the default `estimate_events`, for event-driven subscribers that
//!   chose the semaphore (the load test's `--event semaphore`).
//!
//! What the semaphore costs, and how it is designed around:
//!
//! * **No file descriptor**: a `WaitSet` cannot attach such a listener, and its
//!   `timed_wait` polls (sched_yield, then 100 µs and 10 ms sleeps). Only `blocking_wait`
//!   is usable, so time-driven work (staleness, status, signals) needs another wake
//!   source: [`Alarm`], a thread that notifies the same service at a deadline.
//! * **Its own `global.prefix`** ([`PREFIX`], [`config`]): ports of different service
//!   types on one service name silently never connect, and dead-node cleanup of one type
//!   does not see (and leaks) the other's segments. With its own prefix the semaphore
//!   services have their own files and nodes, so the names can stay pmtemp's names.
//! * **Dead listeners**: a notifier does not notice a dead listener until dead-node
//!   cleanup runs with this service type; [`create_node`] runs it.
//! * `ServiceInternal` is doc-hidden iceoryx2 API; its default methods are all that is
//!   used. Pin iceoryx2 and iceoryx2-cal to the same version.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, OnceLock};

use anyhow::{Context, Result};
use iceoryx2::port::listener::{Listener as IoxListener, ListenerWaitError};
use iceoryx2::port::notifier::{Notifier as IoxNotifier, NotifierNotifyError};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event::PortFactory as EventPortFactory;
use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
use iceoryx2_cal::shm_allocator::bump_allocator::BumpAllocator;
use iceoryx2_cal::shm_allocator::pool_allocator::PoolAllocator;
use iceoryx2_cal::*;
use serde::{Deserialize, Serialize};

use super::{EventNotifier, now_ns};

/// `iceoryx2::service::ipc::Service` with the semaphore event trigger (copied from
/// iceoryx2 0.10's `ipc.rs`; only `Event` differs).
#[derive(Debug, Clone)]
pub struct SemService {}

impl iceoryx2::service::Service for SemService {
    type StaticStorage = static_storage::recommended::Ipc;
    type ConfigSerializer = serialize::recommended::Recommended;
    type PersistentDynamicStorage<T: std::fmt::Debug + Send + Sync + ZeroCopySend + 'static> =
        dynamic_storage::recommended::PersistentIpc<T>;
    type Bag = bag::recommended::Recommended;
    type DynamicStorage<T: std::fmt::Debug + Send + Sync + ZeroCopySend + 'static> =
        dynamic_storage::recommended::Ipc<T>;
    type ServiceNameHasher = hash::recommended::Recommended;
    type SharedMemory = shared_memory::recommended::Ipc<PoolAllocator>;
    type ResizableSharedMemory = resizable_shared_memory::recommended::Ipc<PoolAllocator>;
    type Connection = zero_copy_connection::recommended::Ipc;
    type Event = event::SemaphoreShmCountingBitSet;
    type Monitoring = monitoring::recommended::Ipc;
    type Reactor = reactor::recommended::Ipc;
    type ArcThreadSafetyPolicy<T: Send + std::fmt::Debug + Abandonable> =
        arc_sync_policy::single_threaded::SingleThreaded<T>;
    type BlackboardMgmt<KeyType: Send + Sync + std::fmt::Debug + ZeroCopySend + 'static> =
        dynamic_storage::recommended::Ipc<KeyType>;
    type BlackboardPayload = shared_memory::recommended::Ipc<BumpAllocator>;
    type UniqueId = iceoryx2::unique_id_generator::unique_system_id::UniqueSystemId;
}

impl iceoryx2::service::internal::ServiceInternal<SemService> for SemService {}

pub type SemNotifier = IoxNotifier<SemService>;
pub type SemListener = IoxListener<SemService>;
pub type SemEventFactory = EventPortFactory<SemService>;

/// The `global.prefix` of every semaphore resource (files in `/dev/shm` and in the
/// iceoryx2 root), distinct from iceoryx2's default `iox2_`.
pub const PREFIX: &str = "iox2pmsem_";

/// Settings of the namespace's sample wake-up service: every producer's notifier (one
/// per drive, up to the 256 drives a load test runs) and two daemon alarms.
pub const SAMPLE_WAKE_MAX_NOTIFIERS: usize = 260;
pub const SAMPLE_WAKE_MAX_LISTENERS: usize = 2;
pub const SAMPLE_WAKE_MAX_NODES: usize = 264;
/// Settings of a drive's semaphore estimate events: the daemon and each listener's alarm.
pub const ESTIMATE_WAKE_MAX_NOTIFIERS: usize = 18;
pub const ESTIMATE_WAKE_MAX_LISTENERS: usize = 16;
pub const ESTIMATE_WAKE_MAX_NODES: usize = 36;

/// Which event trigger wakes the event-driven path.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Hash, Serialize, Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum EventTrigger {
    /// iceoryx2's default event (a Unix datagram socket); a `WaitSet` can wait on it.
    #[default]
    Socket,
    /// The semaphore trigger of [`SemService`] (one futex per wake-up).
    Semaphore,
}

impl EventTrigger {
    pub fn name(self) -> &'static str {
        match self {
            EventTrigger::Socket => "socket",
            EventTrigger::Semaphore => "semaphore",
        }
    }
}

impl std::fmt::Display for EventTrigger {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The iceoryx2 configuration of the semaphore services: the global one with
/// [`PREFIX`].
pub fn config() -> &'static Config {
    static CONFIG: OnceLock<Config> = OnceLock::new();
    CONFIG.get_or_init(|| {
        let mut c = Config::global_config().clone();
        c.global.prefix = FileName::new(PREFIX.as_bytes()).expect("PREFIX is a valid file name");
        c
    })
}

/// [`super::cleanup_dead_nodes`] for the semaphore service type.
pub fn cleanup_dead_nodes() -> usize {
    let mut dead = Vec::new();
    let listed = Node::<SemService>::list(config(), |state| {
        if let NodeState::Dead(view) = state {
            dead.push(view);
        }
        CallbackProgression::Continue
    });
    if let Err(e) = listed {
        tracing::warn!("cannot list iceoryx2 semaphore nodes to clean up dead ones: {e}");
        return 0;
    }
    let mut cleaned = 0;
    for view in dead {
        match view.try_remove_stale_resources() {
            Ok(()) => cleaned += 1,
            Err(e) => tracing::warn!("cannot remove resources of a dead semaphore node: {e}"),
        }
    }
    cleaned
}

/// Creates a node of the semaphore service type (after removing dead ones of that
/// type, which is also how notifiers learn that a dead listener is gone).
pub fn create_node(name: &str) -> Result<Node<SemService>> {
    super::check_registry_owner(config())?;
    cleanup_dead_nodes();
    let node_name = NodeName::new(name)
        .map_err(|e| anyhow::anyhow!("invalid iceoryx2 node name `{name}`: {e:?}"))?;
    NodeBuilder::new()
        .name(&node_name)
        .config(config())
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<SemService>()
        .with_context(|| format!("cannot create the iceoryx2 semaphore node `{name}`"))
}

/// The name of a namespace's sample wake-up service.
pub fn sample_wake_name(namespace: &str) -> String {
    format!("{namespace}/samples/events")
}

/// The name of a drive's semaphore estimate events (pmtemp's `estimate_events` name,
/// kept apart from the default one by [`PREFIX`]).
pub fn estimate_wake_name(namespace: &str, drive_id: u32) -> String {
    pmtemp_shared::ServiceNames::new(namespace, drive_id).estimate_events
}

fn event_service(
    node: &Node<SemService>,
    name: &str,
    (notifiers, listeners, nodes): (usize, usize, usize),
) -> Result<SemEventFactory> {
    let service_name = ServiceName::new(name)
        .map_err(|e| anyhow::anyhow!("invalid service name `{name}`: {e:?}"))?;
    node.service_builder(&service_name)
        .event()
        .max_notifiers(notifiers)
        .max_listeners(listeners)
        .max_nodes(nodes)
        .open_or_create()
        .with_context(|| {
            format!(
                "cannot open the iceoryx2 semaphore event service `{name}` (prefix {PREFIX}): \
                 another pmtemp release with other settings?"
            )
        })
}

/// Opens (or creates) the namespace's sample wake-up service.
pub fn sample_wake_service(node: &Node<SemService>, namespace: &str) -> Result<SemEventFactory> {
    event_service(
        node,
        &sample_wake_name(namespace),
        (
            SAMPLE_WAKE_MAX_NOTIFIERS,
            SAMPLE_WAKE_MAX_LISTENERS,
            SAMPLE_WAKE_MAX_NODES,
        ),
    )
}

/// Opens (or creates) a drive's semaphore estimate events.
pub fn estimate_wake_service(
    node: &Node<SemService>,
    namespace: &str,
    drive_id: u32,
) -> Result<SemEventFactory> {
    event_service(
        node,
        &estimate_wake_name(namespace, drive_id),
        (
            ESTIMATE_WAKE_MAX_NOTIFIERS,
            ESTIMATE_WAKE_MAX_LISTENERS,
            ESTIMATE_WAKE_MAX_NODES,
        ),
    )
}

/// Which service an [`Alarm`] notifies.
#[derive(Debug, Clone)]
pub enum AlarmTarget {
    SampleWake { namespace: String },
    EstimateWake { namespace: String, drive_id: u32 },
}

pub fn notifier(factory: &SemEventFactory) -> Result<SemNotifier> {
    factory
        .notifier_builder()
        .create()
        .context("cannot create a semaphore event notifier (too many notifiers?)")
}

pub fn listener(factory: &SemEventFactory) -> Result<SemListener> {
    factory
        .listener_builder()
        .create()
        .context("cannot create a semaphore event listener (is another daemon listening?)")
}

/// Blocks until the listener is notified (by a producer, the daemon or an [`Alarm`]),
/// consuming every pending notification. A signal interrupting the wait is a wake-up:
/// the caller checks its flags.
pub fn blocking_wait(listener: &SemListener) -> Result<()> {
    match listener.blocking_wait(|_| {}) {
        Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(()),
        Err(e) => Err(anyhow::anyhow!(
            "waiting on the semaphore event failed: {e:?}"
        )),
    }
}

/// A notifier on either trigger; what a producer or the daemon holds.
// One per drive, built once.
#[allow(clippy::large_enum_variant)]
pub enum AnyNotifier {
    Socket(EventNotifier),
    Semaphore(SemNotifier),
}

impl AnyNotifier {
    pub fn notify(&self) -> Result<usize, NotifierNotifyError> {
        match self {
            AnyNotifier::Socket(n) => n.notify(),
            AnyNotifier::Semaphore(n) => n.notify(),
        }
    }
}

/// The longest an [`Alarm`] leaves a listener blocked without a notification, ns: a
/// bound on how long a missed poke or a signal can go unnoticed.
pub const ALARM_MAX_IDLE_NS: u64 = 100_000_000;

struct AlarmShared {
    /// When the owner wants to be woken (absolute `CLOCK_MONOTONIC` ns; `u64::MAX`: not
    /// before the idle bound).
    deadline: AtomicU64,
    /// When the alarm thread will next look at `deadline`; the owner pokes it when it
    /// wants to be woken earlier than that.
    wakes_at: AtomicU64,
    stop: AtomicBool,
    lock: Mutex<()>,
    cv: Condvar,
}

/// The second wake source of a semaphore listener: a thread with its own node and a
/// notifier on the listener's service, which notifies when the deadline set with
/// [`Alarm::set`] passes, and at least every [`ALARM_MAX_IDLE_NS`]. Setting a deadline
/// later than the pending one (what the daemon does per sample: the staleness deadline
/// moves with each sample) is two atomic operations; only an earlier one takes a lock
/// and wakes the thread.
pub struct Alarm {
    shared: Arc<AlarmShared>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Alarm {
    /// Starts the alarm thread on `target`; returns once its notifier exists.
    pub fn start(node_name: &str, target: AlarmTarget) -> Result<Alarm> {
        let shared = Arc::new(AlarmShared {
            deadline: AtomicU64::new(u64::MAX),
            wakes_at: AtomicU64::new(0),
            stop: AtomicBool::new(false),
            lock: Mutex::new(()),
            cv: Condvar::new(),
        });
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<()>>();
        let name = node_name.to_string();
        let thread_shared = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("pmtemp-alarm".into())
            .spawn(move || {
                // The node and the notifier are single-threaded iceoryx2 objects: made
                // and used on this thread only.
                let opened = (|| -> Result<_> {
                    let node = create_node(&name)?;
                    let service = match &target {
                        AlarmTarget::SampleWake { namespace } => {
                            sample_wake_service(&node, namespace)?
                        }
                        AlarmTarget::EstimateWake {
                            namespace,
                            drive_id,
                        } => estimate_wake_service(&node, namespace, *drive_id)?,
                    };
                    let notifier = notifier(&service)?;
                    Ok((notifier, service, node))
                })();
                match opened {
                    Ok(ports) => {
                        let _ = ready_tx.send(Ok(()));
                        super::minimise_timer_slack();
                        alarm_loop(&thread_shared, &ports.0);
                        drop(ports);
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                    }
                }
            })
            .context("cannot start the alarm thread")?;
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(Alarm {
                shared,
                thread: Some(thread),
            }),
            Ok(Err(e)) => {
                let _ = thread.join();
                Err(e.context("the semaphore alarm could not open its notifier"))
            }
            Err(_) => {
                let _ = thread.join();
                anyhow::bail!("the semaphore alarm thread ended at start")
            }
        }
    }

    /// Wake the listener at `deadline_ns` (absolute `CLOCK_MONOTONIC`) at the latest.
    pub fn set(&self, deadline_ns: u64) {
        let s = &self.shared;
        s.deadline.store(deadline_ns, Ordering::SeqCst);
        if deadline_ns < s.wakes_at.load(Ordering::SeqCst) {
            let _guard = s.lock.lock().unwrap_or_else(|p| p.into_inner());
            s.cv.notify_one();
        }
    }
}

impl Drop for Alarm {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        {
            let _guard = self.shared.lock.lock().unwrap_or_else(|p| p.into_inner());
            self.shared.cv.notify_one();
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn alarm_loop(s: &AlarmShared, notifier: &SemNotifier) {
    // (deadline, when) of the last notification; the start counts as one, so that the
    // idle bound runs from there.
    let mut fired: (u64, u64) = (u64::MAX, now_ns());
    let mut guard = s.lock.lock().unwrap_or_else(|p| p.into_inner());
    loop {
        if s.stop.load(Ordering::SeqCst) {
            return;
        }
        let deadline = s.deadline.load(Ordering::SeqCst);
        let now = now_ns();
        let (fired_for, last) = fired;
        // Once per deadline; and whenever nothing was sent for the idle bound, whatever
        // the deadline (a deadline that keeps moving ahead never passes).
        if (now >= deadline && fired_for != deadline) || now >= last + ALARM_MAX_IDLE_NS {
            drop(guard);
            let _ = notifier.notify();
            fired = (deadline, now);
            guard = s.lock.lock().unwrap_or_else(|p| p.into_inner());
            continue;
        }
        // Both in the future here.
        let next = if now < deadline {
            deadline.min(last + ALARM_MAX_IDLE_NS)
        } else {
            last + ALARM_MAX_IDLE_NS
        };
        s.wakes_at.store(next, Ordering::SeqCst);
        // The owner stores its deadline before it reads `wakes_at`; reading the deadline
        // again after publishing `wakes_at` means one of the two sees the other's write,
        // so an earlier deadline is never slept through.
        if s.deadline.load(Ordering::SeqCst) != deadline {
            continue;
        }
        guard =
            s.cv.wait_timeout(guard, std::time::Duration::from_nanos(next - now))
                .unwrap_or_else(|p| p.into_inner())
                .0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_semaphore_wakes_the_listener_and_the_alarm_bounds_the_wait() {
        let ns = format!("pmtemp-sem-unit-{}", std::process::id());
        let node = create_node("pmtemp-sem-unit-test").unwrap();
        let wake = sample_wake_service(&node, &ns).unwrap();
        let listener = listener(&wake).unwrap();
        let notifier = notifier(&wake).unwrap();
        notifier.notify().unwrap();
        let t = now_ns();
        blocking_wait(&listener).unwrap();
        assert!(now_ns() - t < 1_000_000_000);

        let alarm = Alarm::start(
            "pmtemp-sem-unit-alarm",
            AlarmTarget::SampleWake {
                namespace: ns.clone(),
            },
        )
        .unwrap();
        // Nothing pending (drained above), so only the alarm can end these waits.
        for ahead_ms in [30u64, 5] {
            let t = now_ns();
            alarm.set(t + ahead_ms * 1_000_000);
            blocking_wait(&listener).unwrap();
            // Woken at all is the point (a lost alarm would block here forever); the
            // idle bound may wake it earlier.
            let waited = now_ns() - t;
            assert!(
                waited < 60_000_000_000,
                "{waited} ns for a {ahead_ms} ms alarm"
            );
        }
        // With no deadline the idle bound still wakes it.
        alarm.set(u64::MAX);
        blocking_wait(&listener).unwrap();
        drop(alarm);
    }

    #[test]
    fn the_prefix_keeps_the_types_apart() {
        assert_ne!(
            config().global.prefix,
            Config::global_config().global.prefix
        );
        assert_eq!(
            sample_wake_name("pmtemp"),
            "pmtemp/samples/events".to_string()
        );
    }
}
