//! Consumer limits of the daemon's output services (`[limits]` in `pmtemp.toml`).
//!
//! Protection clients subscribe to `estimates` and `status` and listen on
//! `estimates/events`: `[limits] clients` slots each (default
//! [`qos::ESTIMATE_MAX_SUBSCRIBERS`]). Observers (`pmtemp watch`, bridges, recorders) read
//! the same estimates and status from `observers/estimates` and `observers/status`, with
//! `[limits] observers` slots (default [`qos::OBSERVER_MAX_SUBSCRIBERS`]), so that an
//! observer never takes a protection client's place.
//!
//! The services are built here with the configured limits and otherwise exactly the
//! settings of [`crate::ipc`] (which uses the defaults). A service that exists with too
//! few slots for the configured limit is [`ipc::ServiceBlocked`] (the daemon names its
//! holders and waits); one with more than configured is used, with a warning: iceoryx2
//! keeps a service's limits for as long as anybody holds it.

use anyhow::Result;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use pmtemp_shared::{DriveStatus, TemperatureEstimate, qos};
use serde::{Deserialize, Serialize};

use crate::ipc::{self, Svc};

/// `[limits]`: consumer slots per drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Limits {
    /// Protection clients per drive (1..=64, default 16).
    pub clients: usize,
    /// Observers per drive: `pmtemp watch`, bridges, recorders (1..=16, default 4).
    pub observers: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            clients: qos::ESTIMATE_MAX_SUBSCRIBERS,
            observers: qos::OBSERVER_MAX_SUBSCRIBERS,
        }
    }
}

impl Limits {
    pub fn validate(&self) -> Result<(), String> {
        if !(1..=qos::MAX_CLIENTS_LIMIT).contains(&self.clients) {
            return Err(format!(
                "limits.clients = {}: must be between 1 and {} (protection clients per drive)",
                self.clients,
                qos::MAX_CLIENTS_LIMIT
            ));
        }
        if !(1..=qos::MAX_OBSERVERS_LIMIT).contains(&self.observers) {
            return Err(format!(
                "limits.observers = {}: must be between 1 and {} (pmtemp watch, bridges and \
                 recorders per drive)",
                self.observers,
                qos::MAX_OBSERVERS_LIMIT
            ));
        }
        Ok(())
    }

    /// Nodes a client-facing service admits: every client, the daemon, and room for
    /// tools (a node holds a service even before it has a port).
    fn client_nodes(&self) -> usize {
        qos::MAX_NODES.max(self.clients + 16)
    }

    fn observer_nodes(&self) -> usize {
        qos::MAX_NODES.max(self.observers + 16)
    }
}

fn service_name(name: &str) -> Result<ServiceName> {
    ServiceName::new(name).map_err(|e| anyhow::anyhow!("invalid service name `{name}`: {e:?}"))
}

/// Warns when an existing service has more slots than configured (iceoryx2 keeps the
/// limits of its creator until nobody holds it any more).
fn note_more_slots(name: &str, what: &str, have: usize, configured: usize) {
    if have > configured {
        tracing::warn!(
            "{name} exists with {have} {what} slots, more than the configured {configured} \
             (created by an earlier daemon with other [limits]); the configured value takes \
             effect once every consumer has let go of it and the daemon restarts"
        );
    }
}

type PubSubBuilder<T> = iceoryx2::service::builder::publish_subscribe::Builder<T, (), Svc>;
type PubSubOpenOrCreateError =
    iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError;

/// Opens or creates `name` with the settings every daemon-created service of `limits`
/// shares. `open_or_create` is the builder's own: iceoryx2 has one for sized payloads and
/// another for slices (the estimates). `payload` is this build's payload type name, for
/// the error when the service carries another.
#[allow(clippy::too_many_arguments)] // one per setting; a struct would only rename them
fn pubsub<T: std::fmt::Debug + IceoryxSend + ?Sized>(
    node: &Node<Svc>,
    name: &str,
    payload: &str,
    subscribers: usize,
    nodes: usize,
    buffer: usize,
    history: usize,
    open_or_create: impl FnOnce(
        PubSubBuilder<T>,
    ) -> Result<PubSubFactory<Svc, T, ()>, PubSubOpenOrCreateError>,
) -> Result<PubSubFactory<Svc, T, ()>> {
    let builder = node
        .service_builder(&service_name(name)?)
        .publish_subscribe::<T>()
        .enable_safe_overflow(true)
        .max_publishers(qos::ESTIMATE_MAX_PUBLISHERS)
        .max_subscribers(subscribers)
        .subscriber_max_buffer_size(buffer)
        .history_size(history)
        .max_nodes(nodes);
    let f = open_or_create(builder).map_err(|e| ipc::pubsub_open_error(name, payload, e))?;
    note_more_slots(
        name,
        "subscriber",
        f.static_config().max_subscribers(),
        subscribers,
    );
    Ok(f)
}

/// The estimates service of protection clients.
pub fn estimate_service(
    node: &Node<Svc>,
    name: &str,
    limits: &Limits,
) -> Result<ipc::EstimateFactory> {
    pubsub::<[TemperatureEstimate]>(
        node,
        name,
        ipc::type_name_of::<TemperatureEstimate>(),
        limits.clients,
        limits.client_nodes(),
        qos::ESTIMATE_BUFFER,
        qos::ESTIMATE_HISTORY,
        |b| b.open_or_create(),
    )
}

/// The status service of protection clients.
pub fn status_service(
    node: &Node<Svc>,
    name: &str,
    limits: &Limits,
) -> Result<PubSubFactory<Svc, DriveStatus, ()>> {
    pubsub::<DriveStatus>(
        node,
        name,
        ipc::type_name_of::<DriveStatus>(),
        limits.clients,
        limits.client_nodes(),
        qos::STATUS_BUFFER,
        qos::STATUS_HISTORY,
        |b| b.open_or_create(),
    )
}

/// The observers' estimates service (every estimate, as on `estimates`).
pub fn observer_estimate_service(
    node: &Node<Svc>,
    name: &str,
    limits: &Limits,
) -> Result<ipc::EstimateFactory> {
    pubsub::<[TemperatureEstimate]>(
        node,
        name,
        ipc::type_name_of::<TemperatureEstimate>(),
        limits.observers,
        limits.observer_nodes(),
        qos::ESTIMATE_BUFFER,
        qos::ESTIMATE_HISTORY,
        |b| b.open_or_create(),
    )
}

/// The observers' status service.
pub fn observer_status_service(
    node: &Node<Svc>,
    name: &str,
    limits: &Limits,
) -> Result<PubSubFactory<Svc, DriveStatus, ()>> {
    pubsub::<DriveStatus>(
        node,
        name,
        ipc::type_name_of::<DriveStatus>(),
        limits.observers,
        limits.observer_nodes(),
        qos::STATUS_BUFFER,
        qos::STATUS_HISTORY,
        |b| b.open_or_create(),
    )
}

/// The `estimates/events` service, with a listener slot per protection client (at least
/// [`qos::EVENT_MAX_LISTENERS`], which the tools ask for).
pub fn estimate_event_service(
    node: &Node<Svc>,
    name: &str,
    limits: &Limits,
) -> Result<EventFactory<Svc>> {
    let listeners = limits.clients.max(qos::EVENT_MAX_LISTENERS);
    let f = node
        .service_builder(&service_name(name)?)
        .event()
        .max_notifiers(qos::EVENT_MAX_NOTIFIERS)
        .max_listeners(listeners)
        .max_nodes(qos::EVENT_MAX_NODES.max(limits.client_nodes()))
        .open_or_create()
        .map_err(|e| ipc::event_open_error(name, e))?;
    note_more_slots(
        name,
        "listener",
        f.static_config().max_listeners(),
        listeners,
    );
    Ok(f)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_have_ranges_naming_the_key() {
        assert!(Limits::default().validate().is_ok());
        for (limits, key) in [
            (
                Limits {
                    clients: 0,
                    ..Default::default()
                },
                "limits.clients = 0",
            ),
            (
                Limits {
                    clients: 65,
                    ..Default::default()
                },
                "limits.clients = 65",
            ),
            (
                Limits {
                    observers: 0,
                    ..Default::default()
                },
                "limits.observers = 0",
            ),
            (
                Limits {
                    observers: 17,
                    ..Default::default()
                },
                "limits.observers = 17",
            ),
        ] {
            let e = limits.validate().unwrap_err();
            assert!(e.starts_with(key) && e.contains("between 1 and"), "{e}");
        }
    }
}
