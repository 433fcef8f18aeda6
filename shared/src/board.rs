//! The consumer-group board: the newest estimate and status of every drive of one
//! namespace, in one shared-memory file that only the daemon writes.
//!
//! Why it exists: iceoryx2 0.10 gives every resource owner-only permissions, and a
//! subscriber is not read-only at the operating-system level (it registers itself in the
//! service's state and may create the connection segment), so iceoryx2 cannot give
//! another user read access without giving it write access to the daemon's state. The
//! board is the read-only path for protection software that runs under its own account:
//! the daemon creates it with mode 0640 and the configured group (`[consumer_group]` in
//! `pmtemp.toml`), members of that group map it read-only, nobody else can open it. It
//! carries the same `TemperatureEstimate` and `DriveStatus` as the iceoryx2 services,
//! written after them, so the freshness rule of the contract applies unchanged.
//!
//! Layout (all little-endian, this machine's): a [`BoardHeader`] of 64 bytes, then
//! `drive_slots` [`BoardSlot`]s, one per drive id `0..drive_slots`. Each value sits in a
//! [`SeqWords`]: a sequence counter (odd while the writer is inside) and the value as
//! 64-bit words, so that a reader copies it without a data race and retries when the
//! counter moved (a seqlock: the writer never waits for readers).

use crate::{DriveStatus, LAYOUT_VERSION, TemperatureEstimate};
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering, fence};

/// First bytes of a board file.
pub const BOARD_MAGIC: [u8; 8] = *b"PMTBOARD";
/// Version of the board layout (header, slot, cells). A reader refuses another one.
pub const BOARD_VERSION: u32 = 1;
/// Most drive slots a board has (drive ids 0..64).
pub const MAX_BOARD_DRIVES: u32 = 64;

/// Where the board of `namespace` lives: `/dev/shm/pmtemp_board.<namespace>`, with every
/// character other than letters, digits, `-` and `_` written as `_` (a namespace may hold
/// `/`, a file name may not).
pub fn board_path(namespace: &str) -> String {
    let name: String = namespace
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    format!("/dev/shm/pmtemp_board.{name}")
}

/// Values that may be stored in a board cell.
///
/// # Safety
/// Every bit pattern of `size_of::<Self>()` bytes must be a valid `Self` (plain integers
/// and floats, `#[repr(C)]`, no padding that matters): a reader builds the value from
/// the words it copied.
pub unsafe trait BoardValue: Copy {}
// SAFETY: integers, floats and byte arrays only (see the struct definitions).
unsafe impl BoardValue for TemperatureEstimate {}
// SAFETY: integers and a byte array only; `state` is a plain `u8`.
unsafe impl BoardValue for DriveStatus {}

/// 64-bit words a value of `T` takes.
pub const fn words_of<T>() -> usize {
    std::mem::size_of::<T>().div_ceil(8)
}

const ESTIMATE_WORDS: usize = words_of::<TemperatureEstimate>();
const STATUS_WORDS: usize = words_of::<DriveStatus>();

/// One seqlocked value: `seq` is 0 before the first write, odd while a write is under
/// way, even and larger than 0 after one.
#[repr(C, align(64))]
pub struct SeqWords<const N: usize> {
    seq: AtomicU64,
    words: [AtomicU64; N],
}

/// Tries a reader makes before it reports the value as unreadable (only a writer that
/// keeps writing faster than one copy takes, or one that died inside a write, can make it
/// fail that often).
const READ_TRIES: usize = 64;

impl<const N: usize> SeqWords<N> {
    /// Stores `value`. One writer only (the daemon); never blocks.
    pub fn store<T: BoardValue>(&self, value: &T) {
        const { assert!(std::mem::size_of::<T>() <= 8 * N) };
        let mut buf = [0u64; N];
        // SAFETY: `buf` holds at least size_of::<T>() bytes (the assertion above) and T is
        // plain data; the copy does not overlap.
        unsafe {
            std::ptr::copy_nonoverlapping(
                (value as *const T).cast::<u8>(),
                buf.as_mut_ptr().cast::<u8>(),
                std::mem::size_of::<T>(),
            );
        }
        let seq = self.seq.load(Ordering::Relaxed);
        self.seq.store(seq.wrapping_add(1) | 1, Ordering::Relaxed);
        // The odd counter must be visible before any word changes.
        fence(Ordering::Release);
        for (cell, w) in self.words.iter().zip(buf) {
            cell.store(w, Ordering::Relaxed);
        }
        self.seq
            .store((seq.wrapping_add(1) | 1).wrapping_add(1), Ordering::Release);
    }

    /// The value last stored, or `None` before the first store (or when a consistent copy
    /// could not be taken in [`READ_TRIES`] attempts). Never blocks, never allocates.
    pub fn load<T: BoardValue>(&self) -> Option<T> {
        const { assert!(std::mem::size_of::<T>() <= 8 * N) };
        for _ in 0..READ_TRIES {
            let before = self.seq.load(Ordering::Acquire);
            if before == 0 {
                return None;
            }
            if before & 1 == 1 {
                std::hint::spin_loop();
                continue;
            }
            let mut buf = [0u64; N];
            for (w, cell) in buf.iter_mut().zip(&self.words) {
                *w = cell.load(Ordering::Relaxed);
            }
            // The words must be read before the counter is read again.
            fence(Ordering::Acquire);
            if self.seq.load(Ordering::Relaxed) == before {
                // SAFETY: `buf` holds size_of::<T>() initialised bytes, every bit pattern
                // is a valid T (BoardValue), and read_unaligned needs no alignment.
                return Some(unsafe { std::ptr::read_unaligned(buf.as_ptr().cast::<T>()) });
            }
        }
        None
    }
}

/// The start of a board file.
#[repr(C, align(64))]
pub struct BoardHeader {
    /// [`BOARD_MAGIC`]; written last when the board is created, so a reader that sees it
    /// sees the rest of the header too.
    pub magic: [u8; 8],
    pub board_version: u32,
    /// [`LAYOUT_VERSION`] of the estimate and status layouts in the slots.
    pub layout_version: u32,
    pub drive_slots: u32,
    /// `size_of::<BoardSlot>()` of the writer.
    pub slot_bytes: u32,
    /// Process id of the daemon that writes it.
    pub writer_pid: u32,
    /// 1 while that daemon runs, 0 after it stopped cleanly.
    pub writer_running: AtomicU32,
}

impl BoardHeader {
    /// The header a daemon writes for `drive_slots` drives.
    pub fn new(drive_slots: u32, writer_pid: u32) -> Self {
        Self {
            magic: BOARD_MAGIC,
            board_version: BOARD_VERSION,
            layout_version: LAYOUT_VERSION,
            drive_slots,
            slot_bytes: std::mem::size_of::<BoardSlot>() as u32,
            writer_pid,
            writer_running: AtomicU32::new(1),
        }
    }

    /// Why a reader built with this crate cannot use a board with this header, if it
    /// cannot.
    pub fn incompatibility(&self) -> Option<String> {
        if self.magic != BOARD_MAGIC {
            return Some("not a pmtemp board (wrong magic)".into());
        }
        if self.board_version != BOARD_VERSION
            || self.layout_version != LAYOUT_VERSION
            || self.slot_bytes as usize != std::mem::size_of::<BoardSlot>()
        {
            return Some(format!(
                "board version {} with message layout {} and {}-byte slots, this client \
                 reads version {BOARD_VERSION}, layout {LAYOUT_VERSION}, {}-byte slots: the \
                 daemon and the client were built from different pmtemp versions",
                self.board_version,
                self.layout_version,
                self.slot_bytes,
                std::mem::size_of::<BoardSlot>()
            ));
        }
        if self.drive_slots > MAX_BOARD_DRIVES {
            return Some(format!(
                "{} drive slots (at most {MAX_BOARD_DRIVES})",
                self.drive_slots
            ));
        }
        None
    }
}

/// One drive's newest estimate and status.
#[repr(C)]
pub struct BoardSlot {
    pub estimate: SeqWords<ESTIMATE_WORDS>,
    pub status: SeqWords<STATUS_WORDS>,
}

/// Bytes of a board with `drive_slots` slots.
pub const fn board_bytes(drive_slots: u32) -> usize {
    std::mem::size_of::<BoardHeader>() + drive_slots as usize * std::mem::size_of::<BoardSlot>()
}

/// Byte offset of drive `drive_id`'s slot.
pub const fn slot_offset(drive_id: u32) -> usize {
    std::mem::size_of::<BoardHeader>() + drive_id as usize * std::mem::size_of::<BoardSlot>()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_value_round_trips_and_an_unwritten_cell_reads_none() {
        let slot = BoardSlot {
            estimate: SeqWords {
                seq: AtomicU64::new(0),
                words: std::array::from_fn(|_| AtomicU64::new(0)),
            },
            status: SeqWords {
                seq: AtomicU64::new(0),
                words: std::array::from_fn(|_| AtomicU64::new(0)),
            },
        };
        assert_eq!(slot.estimate.load::<TemperatureEstimate>(), None);
        let e = TemperatureEstimate {
            drive_id: 3,
            sequence: 42,
            t_magnet_filtered_c: 81.25,
            uncertainty_c: 0.75,
            ..Default::default()
        };
        slot.estimate.store(&e);
        assert_eq!(slot.estimate.load::<TemperatureEstimate>(), Some(e));
        let s = DriveStatus {
            samples_in: 7,
            ..Default::default()
        };
        slot.status.store(&s);
        slot.status.store(&s);
        assert_eq!(slot.status.load::<DriveStatus>(), Some(s));
        assert_eq!(slot.status.seq.load(Ordering::Relaxed), 4);
    }

    #[test]
    fn a_reader_never_sees_a_torn_value() {
        // One writer stores estimates whose every field says the same number; readers on
        // other threads must only ever see such consistent values.
        let cell: &'static SeqWords<ESTIMATE_WORDS> = Box::leak(Box::new(SeqWords {
            seq: AtomicU64::new(0),
            words: std::array::from_fn(|_| AtomicU64::new(0)),
        }));
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let writer = {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let mut k = 1u64;
                while !stop.load(Ordering::Relaxed) {
                    cell.store(&TemperatureEstimate {
                        sequence: k,
                        sample_sequence: k,
                        sample_timestamp_ns: k,
                        publish_timestamp_ns: k,
                        t_magnet_filtered_c: k as f64,
                        uncertainty_c: k as f64,
                        ..Default::default()
                    });
                    k += 1;
                }
            })
        };
        // Reads until 20 000 values were seen while the writer kept writing (a loaded
        // machine may start the writer late: bounded by time, not by a loop count).
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
        let mut seen = 0;
        while seen < 20_000 && std::time::Instant::now() < deadline {
            if let Some(e) = cell.load::<TemperatureEstimate>() {
                let k = e.sequence;
                assert_eq!(
                    (e.sample_sequence, e.publish_timestamp_ns),
                    (k, k),
                    "torn: {e:?}"
                );
                assert_eq!(e.uncertainty_c, k as f64, "torn: {e:?}");
                seen += 1;
            }
        }
        stop.store(true, Ordering::Relaxed);
        writer.join().unwrap();
        assert!(seen > 0, "the writer never wrote in 20 s");
    }

    #[test]
    fn the_path_is_one_file_name_whatever_the_namespace() {
        assert_eq!(board_path("pmtemp"), "/dev/shm/pmtemp_board.pmtemp");
        assert_eq!(board_path("site/a b"), "/dev/shm/pmtemp_board.site_a_b");
    }

    #[test]
    fn a_header_of_another_version_is_refused_with_the_reason() {
        let mut h = BoardHeader::new(4, 1);
        assert_eq!(h.incompatibility(), None);
        h.layout_version += 1;
        assert!(
            h.incompatibility()
                .unwrap()
                .contains("different pmtemp versions")
        );
        h.magic = *b"XXXXXXXX";
        assert!(h.incompatibility().unwrap().contains("magic"));
    }
}
