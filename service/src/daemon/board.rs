//! The consumer-group board's writer (layout and seqlock: `pmtemp_shared::board`).
//!
//! The daemon creates `/dev/shm/pmtemp_board.<namespace>` itself, mode 0640 with the
//! configured group, and is the only process that can write it; members of the group map
//! it read-only (`pmtemp_client::BoardReader`). A board file already there is replaced
//! only when it belongs to the daemon's own user: one of another user could have been
//! planted to hand fake estimates to the group's consumers.

use anyhow::{Context, Result, bail};
use pmtemp_shared::board::{
    BoardHeader, BoardSlot, MAX_BOARD_DRIVES, board_bytes, board_path, slot_offset,
};
use pmtemp_shared::{DriveStatus, TemperatureEstimate};
use std::ffi::CString;
use std::os::unix::fs::{MetadataExt, OpenOptionsExt, PermissionsExt};
use std::sync::atomic::{Ordering, fence};

/// The board of one namespace, mapped read-write. Dropping it marks the writer stopped
/// and removes the file (the readers keep their mapping and see their data age).
pub struct GroupBoard {
    map: memmap2::MmapRaw,
    path: String,
    drive_slots: u32,
    inode: u64,
}

/// The group id of `name`, or `None` when there is no such group.
fn group_id(name: &str) -> Result<Option<libc::gid_t>> {
    let c_name = CString::new(name).context("group name holds a NUL byte")?;
    let mut buf = vec![0 as libc::c_char; 16 * 1024];
    // SAFETY: zeroed `group` is a valid out-parameter; buf outlives the call and its
    // length is passed; result is written by getgrnam_r only.
    let mut grp: libc::group = unsafe { std::mem::zeroed() };
    let mut result: *mut libc::group = std::ptr::null_mut();
    let rc = unsafe {
        libc::getgrnam_r(
            c_name.as_ptr(),
            &mut grp,
            buf.as_mut_ptr(),
            buf.len(),
            &mut result,
        )
    };
    if rc != 0 {
        bail!(
            "cannot look up group `{name}`: {}",
            std::io::Error::from_raw_os_error(rc)
        );
    }
    Ok((!result.is_null()).then_some(grp.gr_gid))
}

impl GroupBoard {
    /// Creates the board of `namespace` for drive ids below `drive_slots`, readable by
    /// group `group`. `Ok(None)`: there is no such group (the caller warns and serves on).
    pub fn create(namespace: &str, group: &str, drive_slots: u32) -> Result<Option<Self>> {
        let Some(gid) = group_id(group)? else {
            return Ok(None);
        };
        let drive_slots = drive_slots.min(MAX_BOARD_DRIVES);
        let path = board_path(namespace);
        // SAFETY: geteuid has no preconditions.
        let me = unsafe { libc::geteuid() };
        if let Ok(meta) = std::fs::symlink_metadata(&path) {
            if meta.uid() != me || !meta.file_type().is_file() {
                bail!(
                    "{path} exists and is {} of uid {}, not a board of this daemon's user \
                     (uid {me}): someone else may have planted it to hand fake estimates to \
                     the consumer group; remove it and start again",
                    if meta.file_type().is_file() {
                        "a file"
                    } else {
                        "not a plain file"
                    },
                    meta.uid()
                );
            }
            std::fs::remove_file(&path).with_context(|| format!("cannot replace {path}"))?;
        }
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create_new(true)
            .mode(0o600)
            .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
            .open(&path)
            .with_context(|| format!("cannot create {path}"))?;
        let made = (|| -> Result<Self> {
            std::os::unix::fs::fchown(&file, None, Some(gid)).with_context(|| {
                format!(
                    "cannot give {path} to group `{group}` (gid {gid}): the daemon's user must \
                     be a member (`usermod -aG {group} <user>`), or set `[consumer_group] \
                     group` to one it is in, or to \"\" for no group access"
                )
            })?;
            // After the group is set, so that no other group ever could read it.
            file.set_permissions(std::fs::Permissions::from_mode(0o640))?;
            file.set_len(board_bytes(drive_slots) as u64)?;
            let map =
                memmap2::MmapRaw::map_raw(&file).with_context(|| format!("cannot map {path}"))?;
            let inode = file.metadata()?.ino();
            let mut header = BoardHeader::new(drive_slots, std::process::id());
            let magic = header.magic;
            header.magic = [0; 8];
            // SAFETY: the mapping is at least board_bytes() long, page aligned (so aligned
            // for BoardHeader), and nobody else writes it.
            unsafe {
                let h = map.as_mut_ptr().cast::<BoardHeader>();
                h.write(header);
                // Readers judge the header by its magic: written last.
                fence(Ordering::Release);
                (*h).magic = magic;
            }
            Ok(Self {
                map,
                path: path.clone(),
                drive_slots,
                inode,
            })
        })();
        if made.is_err() {
            let _ = std::fs::remove_file(&path);
        }
        made.map(Some)
    }

    pub fn path(&self) -> &str {
        &self.path
    }

    fn slot(&self, drive_id: u32) -> Option<&BoardSlot> {
        (drive_id < self.drive_slots).then(|| {
            // SAFETY: the slot lies inside the mapping (drive_id < drive_slots, the length
            // is board_bytes(drive_slots)), slot offsets are multiples of the slot's
            // alignment from a page-aligned base, and a BoardSlot is atomics only, so a
            // shared reference is sound while `self` lives.
            unsafe {
                &*self
                    .map
                    .as_ptr()
                    .add(slot_offset(drive_id))
                    .cast::<BoardSlot>()
            }
        })
    }

    /// Stores drive `drive_id`'s newest estimate (no-op beyond the board's slots).
    pub fn publish_estimate(&self, drive_id: u32, e: &TemperatureEstimate) {
        if let Some(s) = self.slot(drive_id) {
            s.estimate.store(e);
        }
    }

    /// Stores drive `drive_id`'s newest status (no-op beyond the board's slots).
    pub fn publish_status(&self, drive_id: u32, status: &DriveStatus) {
        if let Some(s) = self.slot(drive_id) {
            s.status.store(status);
        }
    }
}

impl Drop for GroupBoard {
    fn drop(&mut self) {
        // SAFETY: the header lies at the start of the mapping, see `create`.
        unsafe {
            (*self.map.as_ptr().cast::<BoardHeader>())
                .writer_running
                .store(0, Ordering::Release);
        }
        // Only our own file: a newer daemon may already have replaced it.
        if std::fs::metadata(&self.path).is_ok_and(|m| m.ino() == self.inode) {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}
