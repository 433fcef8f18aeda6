//! Which transport carries samples (producer → daemon) and estimates (daemon →
//! subscribers).
//!
//! [`Transport::Iceoryx2`] is the product: zero-copy shared memory, the services named by
//! [`pmtemp_shared::ServiceNames`]. [`Transport::Uds`] exists as the baseline of
//! `pmtemp loadtest`: the same producer, daemon loop and estimator, with the two hot
//! streams sent as bincode-serialised messages over Unix domain sockets ([`uds`]), so
//! that a load test shows what shared memory buys. The daemon's status (a few messages
//! per second) and the `estimate_events` notifications of event-driven iceoryx2 clients
//! stay on iceoryx2 in both cases; they are not on the measured path.

pub mod uds;

use serde::{Deserialize, Serialize};

/// Transport of the sample and estimate streams.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum, Hash,
)]
#[serde(rename_all = "lowercase")]
pub enum Transport {
    /// iceoryx2 zero-copy shared memory (the product).
    #[default]
    Iceoryx2,
    /// Unix domain sockets (SOCK_SEQPACKET) with bincode messages: the load test baseline.
    Uds,
}

impl Transport {
    pub fn name(self) -> &'static str {
        match self {
            Transport::Iceoryx2 => "iceoryx2",
            Transport::Uds => "uds",
        }
    }
}

impl std::fmt::Display for Transport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}
