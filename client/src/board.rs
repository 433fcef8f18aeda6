//! Reading the consumer group's board: protection software that runs under an account of
//! its own (not the daemon's user) gets every drive's newest estimate and status here.
//!
//! iceoryx2 0.10 serves the daemon's own user only (owner-only files, and a subscriber
//! writes into the service's state). The daemon therefore also writes each estimate and
//! status to `/dev/shm/pmtemp_board.<namespace>` (`pmtemp_shared::board`), mode 0640 with
//! the group of `[consumer_group]` in `pmtemp.toml` (default `pmtemp`): members of that
//! group map it read-only, nothing they do can change what the daemon or other consumers
//! see, and everybody else gets [`BoardError::Permission`] naming the group.
//!
//! [`BoardReader::latest`] applies the same freshness rule as [`crate::Client::latest`]
//! ([`Reading`], judged on the age of the sample's data), never blocks, never allocates,
//! and makes no system call but the clock read. What it does not have: wake-ups (poll
//! it at the protection task's rate) and history (only the newest value exists). A
//! daemon restart creates a new board file; [`BoardReader::latest`] looks for it (one
//! `stat`) at most once per `reopen_interval` while its readings are not fresh.

use crate::clock::monotonic_now_ns as now_ns;
use crate::reading::Reading;
use pmtemp_shared::board::{BoardHeader, BoardSlot, board_bytes, board_path, slot_offset};
use pmtemp_shared::{DriveStatus, TemperatureEstimate};
use std::os::unix::fs::MetadataExt;
use std::sync::atomic::Ordering;
use std::time::Duration;

/// Why the board cannot be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BoardError {
    #[error(
        "no board at {path}: the daemon is not running in this namespace, or runs with \
         `[consumer_group] group = \"\"`, or its group does not exist (the daemon's log says \
         which)"
    )]
    Missing { path: String },
    #[error(
        "no permission to read {path} (mode {mode:o}, group `{group}`): this process (uid \
         {uid}) is not a member of group `{group}`; add its user to that group (`usermod \
         -aG {group} <user>`) and start it again"
    )]
    Permission {
        path: String,
        mode: u32,
        group: String,
        uid: u32,
    },
    #[error("cannot read {path}: {detail}")]
    Unusable { path: String, detail: String },
    #[error("{path} has no slot for drive {drive_id} (it holds drives 0..{slots})")]
    NoSlot {
        path: String,
        drive_id: u32,
        slots: u32,
    },
}

/// One drive's view of the board, mapped read-only.
pub struct BoardReader {
    map: memmap2::Mmap,
    path: String,
    inode: u64,
    drive_id: u32,
    max_age: Duration,
    reopen_interval_ns: u64,
    last_reopen_check_ns: u64,
}

/// The group name of `gid`, or its number when it has none.
fn group_name(gid: u32) -> String {
    let mut buf = vec![0 as libc::c_char; 16 * 1024];
    // SAFETY: zeroed `group` is a valid out-parameter; buf outlives the call and its
    // length is passed; `result` is set by getgrgid_r only and points into `grp`.
    let mut grp: libc::group = unsafe { std::mem::zeroed() };
    let mut result: *mut libc::group = std::ptr::null_mut();
    let rc = unsafe { libc::getgrgid_r(gid, &mut grp, buf.as_mut_ptr(), buf.len(), &mut result) };
    if rc != 0 || result.is_null() {
        return gid.to_string();
    }
    // SAFETY: getgrgid_r succeeded, so gr_name is a NUL-terminated string inside `buf`.
    unsafe { std::ffi::CStr::from_ptr(grp.gr_name) }
        .to_string_lossy()
        .into_owned()
}

fn map_board(path: &str, drive_id: u32) -> Result<(memmap2::Mmap, u64), BoardError> {
    let file = match std::fs::File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(BoardError::Missing { path: path.into() });
        }
        Err(e) if e.kind() == std::io::ErrorKind::PermissionDenied => {
            let meta = std::fs::metadata(path).ok();
            return Err(BoardError::Permission {
                path: path.into(),
                mode: meta.as_ref().map_or(0, |m| m.mode() & 0o7777),
                group: meta.map_or_else(|| "?".into(), |m| group_name(m.gid())),
                // SAFETY: getuid has no preconditions.
                uid: unsafe { libc::getuid() },
            });
        }
        Err(e) => {
            return Err(BoardError::Unusable {
                path: path.into(),
                detail: e.to_string(),
            });
        }
    };
    let unusable = |detail: String| BoardError::Unusable {
        path: path.into(),
        detail,
    };
    let meta = file.metadata().map_err(|e| unusable(e.to_string()))?;
    if (meta.len() as usize) < board_bytes(0) {
        return Err(unusable(format!(
            "{} bytes, shorter than a board header: the daemon is still creating it, or it \
             is not a board",
            meta.len()
        )));
    }
    // SAFETY: a read-only shared mapping of a file only the daemon writes; the daemon
    // never shrinks a board it created (a restart makes a new file).
    let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| unusable(e.to_string()))?;
    // SAFETY: the mapping is page aligned and at least one header long (checked above).
    let header = unsafe { &*map.as_ptr().cast::<BoardHeader>() };
    if let Some(why) = header.incompatibility() {
        return Err(unusable(why));
    }
    if drive_id >= header.drive_slots {
        return Err(BoardError::NoSlot {
            path: path.into(),
            drive_id,
            slots: header.drive_slots,
        });
    }
    if map.len() < board_bytes(header.drive_slots) {
        return Err(unusable(format!(
            "{} bytes for {} drive slots (needs {})",
            map.len(),
            header.drive_slots,
            board_bytes(header.drive_slots)
        )));
    }
    Ok((map, meta.ino()))
}

impl BoardReader {
    /// Opens drive `drive_id`'s slot of `namespace`'s board; estimates older than
    /// `max_age` (by their sample's time) are [`Reading::Stale`].
    pub fn open(namespace: &str, drive_id: u32, max_age: Duration) -> Result<Self, BoardError> {
        let path = board_path(namespace);
        let (map, inode) = map_board(&path, drive_id)?;
        Ok(Self {
            map,
            path,
            inode,
            drive_id,
            max_age,
            reopen_interval_ns: 1_000_000_000,
            last_reopen_check_ns: now_ns(),
        })
    }

    /// How often a reader whose readings are not fresh looks for a board a restarted
    /// daemon made (default 1 s).
    pub fn set_reopen_interval(&mut self, interval: Duration) {
        self.reopen_interval_ns = interval.as_nanos().min(u64::MAX as u128) as u64;
    }

    pub fn path(&self) -> &str {
        &self.path
    }

    fn header(&self) -> &BoardHeader {
        // SAFETY: checked at open: the mapping holds a compatible header.
        unsafe { &*self.map.as_ptr().cast::<BoardHeader>() }
    }

    fn slot(&self) -> &BoardSlot {
        // SAFETY: drive_id < drive_slots and the mapping holds every slot (checked at
        // open); slots are atomics only, so a shared reference is sound.
        unsafe {
            &*self
                .map
                .as_ptr()
                .add(slot_offset(self.drive_id))
                .cast::<BoardSlot>()
        }
    }

    /// The daemon that writes this board is running (it clears this when it stops
    /// cleanly; after a crash only the data's age tells).
    pub fn writer_running(&self) -> bool {
        self.header().writer_running.load(Ordering::Acquire) == 1
    }

    /// The newest estimate, judged as [`crate::Client::latest`] judges it.
    pub fn latest(&mut self) -> Reading {
        let now = now_ns();
        let newest = self.slot().estimate.load::<TemperatureEstimate>();
        let reading = Reading::classify(newest.as_ref(), now, self.max_age, self.writer_running());
        if !reading.is_fresh()
            && now.saturating_sub(self.last_reopen_check_ns) >= self.reopen_interval_ns
        {
            self.last_reopen_check_ns = now;
            self.reopen_if_replaced();
        }
        reading
    }

    /// The newest status of the drive, if the daemon wrote one.
    pub fn status(&self) -> Option<DriveStatus> {
        self.slot().status.load::<DriveStatus>()
    }

    /// Maps the board anew when a (restarted) daemon replaced the file; true if it did.
    pub fn reopen_if_replaced(&mut self) -> bool {
        let replaced = std::fs::metadata(&self.path).is_ok_and(|m| m.ino() != self.inode);
        if replaced && let Ok((map, inode)) = map_board(&self.path, self.drive_id) {
            self.map = map;
            self.inode = inode;
            return true;
        }
        false
    }
}
