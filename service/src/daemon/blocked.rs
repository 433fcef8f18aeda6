//! Drives whose services another process holds in a form the daemon cannot use
//! ([`ipc::ServiceBlocked`]: other settings, or another message type).
//!
//! Such a drive must not keep the other drives down: every drive that opens is served,
//! and a blocked one is retried every [`BLOCKED_RETRY`] until the holder is gone. Its
//! status (when its status services opened) says what blocks it, and the log names the
//! service, what iceoryx2 said and the holders, once and then every
//! [`BLOCKED_LOG_PERIOD`] while it stays the same. Resources of holders that died are
//! removed by iceoryx2's dead-node cleanup before each retry, so that a killed holder
//! does not block the drive for ever.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Result;

use super::{DrivePorts, Pipeline, PortOpener, StatusPorts, board};
use crate::ipc;

/// How often the daemon tries again to open the services of a blocked drive: often
/// enough that it serves within one second of the holder's exit; an attempt is a
/// dead-node cleanup and a few service opens.
pub(super) const BLOCKED_RETRY: Duration = Duration::from_millis(200);

/// How often an unchanged still-blocked message is repeated: logging every attempt would
/// flood the journal with five identical errors a second. A new holder is logged at once.
pub(super) const BLOCKED_LOG_PERIOD: Duration = Duration::from_secs(10);

/// One drive that could not be opened.
struct BlockedDrive {
    id: u32,
    /// Its status ports when they opened (the block lies in a later service).
    status: Option<StatusPorts>,
    since: Instant,
    /// The last message logged, and when.
    logged: Option<(Instant, String)>,
    /// What the drive's status says while blocked.
    status_text: String,
}

/// The daemon's drives that are not open yet, and how to open them.
pub(super) struct BlockedDrives<'n> {
    opener: PortOpener<'n>,
    drives: Vec<BlockedDrive>,
    next_retry_ns: u64,
    board: Option<Arc<board::GroupBoard>>,
}

impl<'n> BlockedDrives<'n> {
    pub(super) fn new(opener: PortOpener<'n>) -> Self {
        Self {
            opener,
            drives: Vec::new(),
            next_retry_ns: 0,
            board: None,
        }
    }

    /// The consumer group's board, given to every drive opened from now on.
    pub(super) fn set_board(&mut self, board: Option<Arc<board::GroupBoard>>) {
        self.board = board;
    }

    pub(super) fn is_empty(&self) -> bool {
        self.drives.is_empty()
    }

    pub(super) fn ids(&self) -> Vec<u32> {
        self.drives.iter().map(|d| d.id).collect()
    }

    /// Opens the drives `ids`. A blocked one is kept here (and logged); any other error
    /// ends the daemon, as before the first sample.
    pub(super) fn open_all(
        &mut self,
        ids: &[u32],
        pipelines: &mut BTreeMap<u32, Pipeline>,
    ) -> Result<Vec<DrivePorts>> {
        let mut ports = Vec::with_capacity(ids.len());
        let now = Instant::now();
        for &id in ids {
            let mut drive = BlockedDrive {
                id,
                status: None,
                since: now,
                logged: None,
                status_text: String::new(),
            };
            match DrivePorts::open(&self.opener, id, &mut drive.status) {
                Ok(p) => ports.push(p),
                Err(e) => {
                    drive.note(pipelines.get_mut(&id), blocked_or_fatal(e)?);
                    self.drives.push(drive);
                }
            }
        }
        self.next_retry_ns = ipc::now_ns() + BLOCKED_RETRY.as_nanos() as u64;
        Ok(ports)
    }

    /// When the next retry is due; `None` with nothing blocked.
    pub(super) fn next_retry_ns(&self) -> Option<u64> {
        (!self.drives.is_empty()).then_some(self.next_retry_ns)
    }

    /// At `now_ns`, if a retry is due: tries every blocked drive again and moves the ones
    /// that open into `ports`. Returns whether any did (their sample listeners are not
    /// attached to the running wait yet). An error that is not a block ends the daemon.
    pub(super) fn retry(
        &mut self,
        ports: &mut Vec<DrivePorts>,
        pipelines: &mut BTreeMap<u32, Pipeline>,
        now_ns: u64,
    ) -> Result<bool> {
        if self.drives.is_empty() || now_ns < self.next_retry_ns {
            return Ok(false);
        }
        self.next_retry_ns = now_ns + BLOCKED_RETRY.as_nanos() as u64;
        // A holder killed without cleanup leaves its node registered at the service.
        ipc::cleanup_dead_nodes();
        let mut opened = false;
        let mut still = Vec::with_capacity(self.drives.len());
        for mut drive in std::mem::take(&mut self.drives) {
            match DrivePorts::open(&self.opener, drive.id, &mut drive.status) {
                Ok(mut p) => {
                    p.board = self.board.clone();
                    tracing::info!(
                        "drive {}: the blocking service is gone after {:.1} s; serving",
                        drive.id,
                        drive.since.elapsed().as_secs_f64()
                    );
                    if let Some(pipeline) = pipelines.get_mut(&drive.id)
                        && pipeline.last_error() == drive.status_text
                    {
                        pipeline.set_last_error("");
                    }
                    ports.push(p);
                    opened = true;
                }
                Err(e) => {
                    drive.note(pipelines.get_mut(&drive.id), blocked_or_fatal(e)?);
                    still.push(drive);
                }
            }
        }
        self.drives = still;
        Ok(opened)
    }

    /// Publishes the status of every blocked drive whose status ports are open.
    pub(super) fn publish_status(&self, pipelines: &BTreeMap<u32, Pipeline>, now_ns: u64) {
        for d in &self.drives {
            if let (Some(ports), Some(p)) = (&d.status, pipelines.get(&d.id)) {
                let status = p.status(now_ns);
                if let Some(b) = &self.board {
                    b.publish_status(d.id, &status);
                }
                ports.publish(d.id, status);
            }
        }
    }
}

/// The block of an open error, or the error itself when it is anything else.
fn blocked_or_fatal(e: anyhow::Error) -> Result<ipc::ServiceBlocked> {
    e.downcast::<ipc::ServiceBlocked>()
}

impl BlockedDrive {
    /// Records the drive's present block: in its status (`pipeline`), and in the log when
    /// the message changed or [`BLOCKED_LOG_PERIOD`] passed.
    fn note(&mut self, pipeline: Option<&mut Pipeline>, blocked: ipc::ServiceBlocked) {
        let text = blocked.to_string();
        let status_text = blocked.status_text();
        if let Some(p) = pipeline
            && (p.last_error().is_empty() || p.last_error() == self.status_text)
        {
            p.set_last_error(status_text.as_str());
        }
        self.status_text = status_text;
        if self
            .logged
            .as_ref()
            .is_some_and(|(at, last)| at.elapsed() < BLOCKED_LOG_PERIOD && *last == text)
        {
            return;
        }
        tracing::error!(
            "drive {}: {text}; nothing is estimated for this drive until then (the other \
             drives are served{}), retrying every {} ms, this message every {} s (blocked \
             for {:.0} s)",
            self.id,
            if self.status.is_some() {
                "; its status says why"
            } else {
                ""
            },
            BLOCKED_RETRY.as_millis(),
            BLOCKED_LOG_PERIOD.as_secs(),
            self.since.elapsed().as_secs_f64()
        );
        self.logged = Some((Instant::now(), text));
    }
}
