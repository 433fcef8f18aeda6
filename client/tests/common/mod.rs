//! A stand-in for the estimator daemon: publishes estimates, notifies `estimate_events`
//! and publishes status, on services created with the settings of `pmtemp_shared::qos`,
//! exactly as the daemon creates them.

#![allow(dead_code)]

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};
use pmtemp_client::clock::monotonic_now_ns;
use pmtemp_shared::{DriveStatus, ServiceNames, TemperatureEstimate, flags, qos};
use std::sync::atomic::{AtomicU32, Ordering};

/// A namespace no other test (in this or a parallel test process) uses.
pub fn unique_namespace(tag: &str) -> String {
    static COUNTER: AtomicU32 = AtomicU32::new(0);
    format!(
        "pmtemp-test-{}-{}-{}",
        tag,
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    )
}

pub struct FakeDaemon {
    pub drive_id: u32,
    sequence: u64,
    estimate_pub: Publisher<ipc::Service, [TemperatureEstimate], ()>,
    notifier: Notifier<ipc::Service>,
    status_pub: Publisher<ipc::Service, DriveStatus, ()>,
    _estimates: publish_subscribe::PortFactory<ipc::Service, [TemperatureEstimate], ()>,
    _events: event::PortFactory<ipc::Service>,
    _status: publish_subscribe::PortFactory<ipc::Service, DriveStatus, ()>,
    _observer_estimates: publish_subscribe::PortFactory<ipc::Service, [TemperatureEstimate], ()>,
    _observer_status: publish_subscribe::PortFactory<ipc::Service, DriveStatus, ()>,
    _node: Node<ipc::Service>,
}

impl FakeDaemon {
    pub fn start(namespace: &str, drive_id: u32) -> FakeDaemon {
        Self::start_in(namespace, drive_id, None)
    }

    /// As [`FakeDaemon::start`], in the registry of an iceoryx2 config of its own.
    pub fn start_in(namespace: &str, drive_id: u32, config: Option<&Config>) -> FakeDaemon {
        let names = ServiceNames::new(namespace, drive_id);
        let builder = NodeBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled);
        let builder = match config {
            Some(c) => builder.config(c),
            None => builder,
        };
        let node = builder.create::<ipc::Service>().expect("create node");
        let estimates = node
            .service_builder(&ServiceName::new(&names.estimates).unwrap())
            .publish_subscribe::<[TemperatureEstimate]>()
            .enable_safe_overflow(true)
            .max_publishers(qos::ESTIMATE_MAX_PUBLISHERS)
            .max_subscribers(qos::ESTIMATE_MAX_SUBSCRIBERS)
            .subscriber_max_buffer_size(qos::ESTIMATE_BUFFER)
            .history_size(qos::ESTIMATE_HISTORY)
            .max_nodes(qos::MAX_NODES)
            .open_or_create()
            .expect("estimates service");
        let events = node
            .service_builder(&ServiceName::new(&names.estimate_events).unwrap())
            .event()
            .max_notifiers(qos::EVENT_MAX_NOTIFIERS)
            .max_listeners(qos::EVENT_MAX_LISTENERS)
            .max_nodes(qos::EVENT_MAX_NODES)
            .open_or_create()
            .expect("events service");
        let status = node
            .service_builder(&ServiceName::new(&names.status).unwrap())
            .publish_subscribe::<DriveStatus>()
            .enable_safe_overflow(true)
            .max_publishers(qos::ESTIMATE_MAX_PUBLISHERS)
            .max_subscribers(qos::ESTIMATE_MAX_SUBSCRIBERS)
            .subscriber_max_buffer_size(qos::STATUS_BUFFER)
            .history_size(qos::STATUS_HISTORY)
            .max_nodes(qos::MAX_NODES)
            .open_or_create()
            .expect("status service");
        // The observers' services (`pmtemp watch`, bridges): the same settings with a
        // subscriber limit of their own.
        let observer_estimates = node
            .service_builder(&ServiceName::new(&names.observer_estimates).unwrap())
            .publish_subscribe::<[TemperatureEstimate]>()
            .enable_safe_overflow(true)
            .max_publishers(qos::ESTIMATE_MAX_PUBLISHERS)
            .max_subscribers(qos::OBSERVER_MAX_SUBSCRIBERS)
            .subscriber_max_buffer_size(qos::ESTIMATE_BUFFER)
            .history_size(qos::ESTIMATE_HISTORY)
            .max_nodes(qos::MAX_NODES)
            .open_or_create()
            .expect("observer estimates service");
        let observer_status = node
            .service_builder(&ServiceName::new(&names.observer_status).unwrap())
            .publish_subscribe::<DriveStatus>()
            .enable_safe_overflow(true)
            .max_publishers(qos::ESTIMATE_MAX_PUBLISHERS)
            .max_subscribers(qos::OBSERVER_MAX_SUBSCRIBERS)
            .subscriber_max_buffer_size(qos::STATUS_BUFFER)
            .history_size(qos::STATUS_HISTORY)
            .max_nodes(qos::MAX_NODES)
            .open_or_create()
            .expect("observer status service");
        FakeDaemon {
            drive_id,
            sequence: 0,
            estimate_pub: estimates
                .publisher_builder()
                .initial_max_slice_len(qos::ESTIMATE_SLICE_MAX)
                .create()
                .expect("publisher"),
            notifier: events.notifier_builder().create().expect("notifier"),
            status_pub: status
                .publisher_builder()
                .create()
                .expect("status publisher"),
            _estimates: estimates,
            _events: events,
            _status: status,
            _observer_estimates: observer_estimates,
            _observer_status: observer_status,
            _node: node,
        }
    }

    /// Publishes an estimate stamped now, then notifies, like the daemon.
    pub fn publish(&mut self, t_c: f64, est_flags: u32) -> TemperatureEstimate {
        let now_ns = monotonic_now_ns();
        let est = TemperatureEstimate {
            drive_id: self.drive_id,
            flags: est_flags,
            sequence: self.sequence,
            t_magnet_filtered_c: t_c,
            t_magnet_raw_c: t_c + 0.5,
            // The daemon estimates a sample the moment it arrives; the client judges the
            // sample's age.
            sample_timestamp_ns: now_ns,
            publish_timestamp_ns: now_ns,
            ..Default::default()
        };
        self.sequence += 1;
        self.publish_raw(est);
        est
    }

    pub fn publish_valid(&mut self, t_c: f64) -> TemperatureEstimate {
        self.publish(t_c, flags::VALID)
    }

    pub fn publish_raw(&mut self, est: TemperatureEstimate) {
        self.publish_slice(&[est]);
    }

    /// Publishes `ests` as one slice (as the daemon does with one wake-up's estimates),
    /// then notifies.
    pub fn publish_slice(&mut self, ests: &[TemperatureEstimate]) {
        self.estimate_pub
            .loan_slice_uninit(ests.len())
            .expect("loan estimates")
            .write_from_slice(ests)
            .send()
            .expect("send estimates");
        self.notifier.notify().expect("notify");
    }

    pub fn publish_status(&mut self, status: DriveStatus) {
        self.status_pub.send_copy(status).expect("send status");
    }

    /// Delivers history to subscribers that connected since the last send.
    pub fn update_connections(&self) {
        use iceoryx2::port::update_connections::UpdateConnections;
        self.estimate_pub
            .update_connections()
            .expect("update connections");
        self.status_pub
            .update_connections()
            .expect("update connections");
    }
}

/// The `DT_SONAME` of a 64-bit little-endian ELF shared library (x86_64, aarch64), read
/// from its dynamic section: no dependency on binutils' `readelf`. `Err` says what is
/// wrong with the file; `Ok(None)` is a library without SONAME.
pub fn elf_soname(path: &std::path::Path) -> Result<Option<String>, String> {
    let data = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let u16_at = |o: usize| data.get(o..o + 2).map(|b| u16::from_le_bytes([b[0], b[1]]));
    let u32_at = |o: usize| {
        data.get(o..o + 4)
            .map(|b| u32::from_le_bytes(b.try_into().unwrap()))
    };
    let u64_at = |o: usize| {
        data.get(o..o + 8)
            .map(|b| u64::from_le_bytes(b.try_into().unwrap()) as usize)
    };
    if data.get(0..6) != Some(&[0x7f, b'E', b'L', b'F', 2, 1]) {
        return Err(format!(
            "{} is not a 64-bit little-endian ELF file",
            path.display()
        ));
    }
    let bad = || format!("{}: truncated ELF headers", path.display());
    let shoff = u64_at(0x28).ok_or_else(bad)?;
    let shentsize = usize::from(u16_at(0x3a).ok_or_else(bad)?);
    let shnum = usize::from(u16_at(0x3c).ok_or_else(bad)?);
    let section = |i: usize| shoff + i * shentsize;
    for i in 0..shnum {
        const SHT_DYNAMIC: u32 = 6;
        if u32_at(section(i) + 4).ok_or_else(bad)? != SHT_DYNAMIC {
            continue;
        }
        let (offset, size) = (
            u64_at(section(i) + 24).ok_or_else(bad)?,
            u64_at(section(i) + 32).ok_or_else(bad)?,
        );
        let strtab = u32_at(section(i) + 40).ok_or_else(bad)? as usize;
        let str_offset = u64_at(section(strtab) + 24).ok_or_else(bad)?;
        for entry in (offset..offset + size).step_by(16) {
            const DT_NULL: usize = 0;
            const DT_SONAME: usize = 14;
            match u64_at(entry).ok_or_else(bad)? {
                DT_NULL => break,
                DT_SONAME => {
                    let start = str_offset + u64_at(entry + 8).ok_or_else(bad)?;
                    let name = data.get(start..).ok_or_else(bad)?;
                    let end = name.iter().position(|&b| b == 0).ok_or_else(bad)?;
                    return Ok(Some(String::from_utf8_lossy(&name[..end]).into_owned()));
                }
                _ => {}
            }
        }
        return Ok(None);
    }
    Err(format!("{} has no dynamic section", path.display()))
}
