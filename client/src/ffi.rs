//! C ABI of the client; declared in `client/include/pmtemp_client.h`.
//!
//! Every function catches panics (none are expected) and turns them into
//! [`PMTEMP_ERR_PANIC`], so no unwinding ever crosses into C. A client handle must be
//! used from one thread at a time, and from the thread that created it (iceoryx2 `ipc`
//! ports are single-threaded).
//!
//! The protection helper ([`crate::protection`]) is here too: `pmtemp_protection_*`,
//! fed with the `pmtemp_reading` the client fills in. A protection handle is plain
//! state (no IPC) and may be used from any thread, one at a time.

use crate::board::{BoardError, BoardReader};
use crate::client::{Client, ClientConfig, ClientError, Incompatibility};
use crate::protection::{
    Decision, FailSafeAction, Protection, ProtectionConfig, ProtectionLevel, Reason,
};
use crate::reading::Reading;
use iceoryx2::prelude::LogLevel;
use pmtemp_shared::{DEFAULT_NAMESPACE, LAYOUT_VERSION, TemperatureEstimate};
use std::ffi::{CStr, c_char};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::time::Duration;

/// `pmtemp_reading.kind`, and the non-negative return values of `_latest`/`_wait_next`.
pub const PMTEMP_FRESH: i32 = 0;
pub const PMTEMP_INVALID: i32 = 1;
pub const PMTEMP_STALE: i32 = 2;
pub const PMTEMP_NO_ESTIMATOR: i32 = 3;

pub const PMTEMP_OK: i32 = 0;
/// A required pointer argument was NULL.
pub const PMTEMP_ERR_NULL: i32 = -1;
/// An argument was malformed (namespace not UTF-8 or not a valid service name, zero
/// max age).
pub const PMTEMP_ERR_ARGUMENT: i32 = -2;
/// The iceoryx2 node or a service could not be set up.
pub const PMTEMP_ERR_CONNECT: i32 = -3;
/// The daemon's services exist but have another message layout or incompatible settings.
pub const PMTEMP_ERR_INCOMPATIBLE: i32 = -4;
/// No permission to open the daemon's services.
pub const PMTEMP_ERR_PERMISSION: i32 = -5;
/// The iceoryx2 registry directories belong to another user (not root) or are writable
/// by group or others: whoever controls them could plant fake estimates. The message
/// names the directory, its owner and mode, and what to do.
pub const PMTEMP_ERR_UNSAFE_REGISTRY: i32 = -6;
/// The daemon's services carry another message layout (another `LAYOUT_VERSION` in the
/// payload type names): daemon and client come from different releases.
pub const PMTEMP_ERR_LAYOUT: i32 = -7;
/// Every subscriber (or listener) slot of the drive's services is taken: this client is
/// refused at once (never after a wait), and the message names the nodes holding the
/// slots. `pmtemp_client_last_error` keeps returning it while a reconnection is refused
/// for the same reason; the client retries cheaply and gets in when a slot frees.
pub const PMTEMP_ERR_PORT_LIMIT: i32 = -8;
/// No consumer-group board for the namespace: the daemon is not running, or runs without
/// `[consumer_group]` (see `pmtemp_board_open`).
pub const PMTEMP_ERR_NO_BOARD: i32 = -9;
/// A Rust panic was caught (a bug); the handle should be freed.
pub const PMTEMP_ERR_PANIC: i32 = -99;

/// `pmtemp_client_config.iceoryx2_log_level`: iceoryx2's own levels, plus "leave it".
pub const PMTEMP_LOG_TRACE: i32 = 0;
pub const PMTEMP_LOG_DEBUG: i32 = 1;
pub const PMTEMP_LOG_INFO: i32 = 2;
pub const PMTEMP_LOG_WARN: i32 = 3;
pub const PMTEMP_LOG_ERROR: i32 = 4;
pub const PMTEMP_LOG_FATAL: i32 = 5;
/// Do not touch iceoryx2's (process-wide) log level.
pub const PMTEMP_LOG_UNCHANGED: i32 = -1;

/// [`ClientConfig`] for C; `pmtemp_client_config_default` fills in the defaults.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct PmtempClientConfig {
    /// NUL-terminated namespace, or NULL for the default (`pmtemp`).
    pub namespace_: *const c_char,
    /// NUL-terminated path of the iceoryx2 config file the daemon uses, or NULL for
    /// iceoryx2's own lookup.
    pub iceoryx2_config_file: *const c_char,
    /// Data older than this is `PMTEMP_STALE`; > 0. Default 100 ms.
    pub max_age_ns: u64,
    /// How often to retry opening absent services; > 0. Default 100 ms.
    pub retry_interval_ns: u64,
    /// `PMTEMP_LOG_*`; default `PMTEMP_LOG_ERROR` (quiet). `IOX2_LOG_LEVEL` wins when set.
    pub iceoryx2_log_level: i32,
    /// Bit set of `PMTEMP_OPT_*`; default 0. Unknown bits are refused.
    pub options: u32,
}

/// `pmtemp_client_config.options`: `latest`/`wait_next`/`status` never do connection work
/// (opening services, building ports: a few milliseconds once per daemon start); call
/// `pmtemp_client_maintain` outside the time-critical path instead (Rust:
/// `ClientConfig::inline_reconnect = false`).
pub const PMTEMP_OPT_EXPLICIT_RECONNECT: u32 = 1;

/// One [`pmtemp_shared::DriveStatus`], as filled in by `pmtemp_client_status`.
pub type PmtempDriveStatus = pmtemp_shared::DriveStatus;

/// `age_ns` when the age is unknown.
pub const PMTEMP_AGE_UNKNOWN: u64 = u64::MAX;

/// Opaque client handle.
pub struct PmtempClient {
    client: Client,
}

/// One reading, as filled in by `pmtemp_client_latest` and `pmtemp_client_wait_next`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default)]
pub struct PmtempReading {
    /// `PMTEMP_FRESH`, `PMTEMP_INVALID`, `PMTEMP_STALE` or `PMTEMP_NO_ESTIMATOR`.
    pub kind: i32,
    /// 1 when `estimate` holds an estimate (fresh or not), else 0 and `estimate` is zero.
    pub has_estimate: u32,
    /// Age of `estimate` in ns, or `PMTEMP_AGE_UNKNOWN`.
    pub age_ns: u64,
    pub estimate: TemperatureEstimate,
}

fn error_code(e: &ClientError) -> i32 {
    match e {
        ClientError::InvalidConfig { .. } | ClientError::InvalidServiceName { .. } => {
            PMTEMP_ERR_ARGUMENT
        }
        ClientError::Incompatible {
            cause: Incompatibility::LayoutVersion,
            ..
        } => PMTEMP_ERR_LAYOUT,
        ClientError::Incompatible { .. } => PMTEMP_ERR_INCOMPATIBLE,
        ClientError::Permission { .. } => PMTEMP_ERR_PERMISSION,
        ClientError::UnsafeRegistry { .. } => PMTEMP_ERR_UNSAFE_REGISTRY,
        ClientError::Iceoryx2Config { .. }
        | ClientError::Node { .. }
        | ClientError::Open { .. } => PMTEMP_ERR_CONNECT,
        ClientError::PortLimit { .. } => PMTEMP_ERR_PORT_LIMIT,
    }
}

/// The return code of a constructor's guarded body; a failure's message (or that of a
/// caught panic in `function`) goes to `error_buf`.
///
/// # Safety
/// `error_buf` is NULL or valid for writing `error_len` bytes.
unsafe fn return_code(
    result: std::thread::Result<Result<(), (i32, String)>>,
    function: &str,
    error_buf: *mut c_char,
    error_len: usize,
) -> i32 {
    let (code, msg) = match result {
        Ok(Ok(())) => return PMTEMP_OK,
        Ok(Err(e)) => e,
        Err(_) => (PMTEMP_ERR_PANIC, format!("internal panic in {function}")),
    };
    // SAFETY: per this function's contract.
    unsafe { write_message(error_buf, error_len, &msg) };
    code
}

/// Copies `msg` NUL-terminated into `buf` (cut to fit); does nothing for a NULL buffer.
///
/// # Safety
/// `buf` is NULL or valid for `len` bytes.
unsafe fn write_message(buf: *mut c_char, len: usize, msg: &str) {
    if buf.is_null() || len == 0 {
        return;
    }
    let n = msg.len().min(len - 1);
    // SAFETY: the caller guarantees `len` writable bytes at `buf`; n + 1 <= len.
    unsafe {
        std::ptr::copy_nonoverlapping(msg.as_ptr(), buf.cast::<u8>(), n);
        *buf.add(n) = 0;
    }
}

fn fill(reading: &Reading) -> PmtempReading {
    let kind = match reading {
        Reading::Fresh(_) => PMTEMP_FRESH,
        Reading::Invalid(_) => PMTEMP_INVALID,
        Reading::Stale { .. } => PMTEMP_STALE,
        Reading::NoEstimator => PMTEMP_NO_ESTIMATOR,
    };
    let age_ns = match reading {
        Reading::Stale { age: Some(a), .. } => u64::try_from(a.as_nanos()).unwrap_or(u64::MAX - 1),
        Reading::Fresh(e) | Reading::Invalid(e) => {
            crate::reading::data_age_at(e, crate::clock::monotonic_now_ns())
                .map_or(PMTEMP_AGE_UNKNOWN, |a| {
                    u64::try_from(a.as_nanos()).unwrap_or(u64::MAX - 1)
                })
        }
        _ => PMTEMP_AGE_UNKNOWN,
    };
    match reading.estimate() {
        Some(e) => PmtempReading {
            kind,
            has_estimate: 1,
            age_ns,
            estimate: *e,
        },
        None => PmtempReading {
            kind,
            has_estimate: 0,
            age_ns,
            estimate: TemperatureEstimate::default(),
        },
    }
}

/// Connects to drive `drive_id`. `namespace` may be NULL for the default (`pmtemp`);
/// `max_age_ns` must be > 0; everything else as in `pmtemp_client_config_default`. On
/// success stores a handle in `*out` and returns `PMTEMP_OK`; otherwise returns a
/// negative code and, when `error_buf` is not NULL, writes a NUL-terminated message of at
/// most `error_len` bytes there.
///
/// # Safety
/// `namespace` is NULL or a NUL-terminated string; `out` is valid for writing a
/// pointer; `error_buf` is NULL or valid for `error_len` bytes.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pmtemp_client_connect(
    drive_id: u32,
    namespace: *const c_char,
    max_age_ns: u64,
    out: *mut *mut PmtempClient,
    error_buf: *mut c_char,
    error_len: usize,
) -> i32 {
    let mut config = default_client_config();
    config.namespace_ = namespace;
    config.max_age_ns = max_age_ns;
    // SAFETY: forwarded contract; `config` lives on this stack.
    unsafe { pmtemp_client_connect_with(drive_id, &config, out, error_buf, error_len) }
}

fn default_client_config() -> PmtempClientConfig {
    let d = ClientConfig::default();
    PmtempClientConfig {
        namespace_: std::ptr::null(),
        iceoryx2_config_file: std::ptr::null(),
        max_age_ns: u64::try_from(d.max_age.as_nanos()).unwrap_or(u64::MAX),
        retry_interval_ns: u64::try_from(d.retry_interval.as_nanos()).unwrap_or(u64::MAX),
        iceoryx2_log_level: PMTEMP_LOG_ERROR,
        options: 0,
    }
}

/// Fills `*out` with the defaults: namespace and iceoryx2 config file NULL, `max_age_ns`
/// and `retry_interval_ns` 100 ms, `iceoryx2_log_level` `PMTEMP_LOG_ERROR`. Returns
/// `PMTEMP_OK` or `PMTEMP_ERR_NULL`.
///
/// # Safety
/// `out` is NULL or valid for writing a `pmtemp_client_config`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pmtemp_client_config_default(out: *mut PmtempClientConfig) -> i32 {
    if out.is_null() {
        return PMTEMP_ERR_NULL;
    }
    // SAFETY: non-NULL and writable per the contract.
    unsafe { *out = default_client_config() };
    PMTEMP_OK
}

/// A NUL-terminated UTF-8 string argument, `None` for NULL.
///
/// # Safety
/// `p` is NULL or a NUL-terminated string.
unsafe fn c_str_arg(p: *const c_char, field: &str) -> Result<Option<String>, (i32, String)> {
    if p.is_null() {
        return Ok(None);
    }
    // SAFETY: per this function's contract.
    match unsafe { CStr::from_ptr(p) }.to_str() {
        Ok(s) => Ok(Some(s.to_string())),
        Err(_) => Err((PMTEMP_ERR_ARGUMENT, format!("{field} is not UTF-8"))),
    }
}

fn log_level_from_c(level: i32) -> Result<Option<LogLevel>, (i32, String)> {
    Ok(Some(match level {
        PMTEMP_LOG_UNCHANGED => return Ok(None),
        PMTEMP_LOG_TRACE => LogLevel::Trace,
        PMTEMP_LOG_DEBUG => LogLevel::Debug,
        PMTEMP_LOG_INFO => LogLevel::Info,
        PMTEMP_LOG_WARN => LogLevel::Warn,
        PMTEMP_LOG_ERROR => LogLevel::Error,
        PMTEMP_LOG_FATAL => LogLevel::Fatal,
        other => {
            return Err((
                PMTEMP_ERR_ARGUMENT,
                format!(
                    "client config: `iceoryx2_log_level` is {other}, expected PMTEMP_LOG_TRACE \
                     (0) .. PMTEMP_LOG_FATAL (5) or PMTEMP_LOG_UNCHANGED (-1)"
                ),
            ));
        }
    }))
}

/// Connects to drive `drive_id` with every setting of the Rust `ClientConfig`. Returns
/// as `pmtemp_client_connect`.
///
/// # Safety
/// `config` is valid for reading and its string pointers are NULL or NUL-terminated;
/// `out` is valid for writing a pointer; `error_buf` is NULL or valid for `error_len`
/// bytes.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pmtemp_client_connect_with(
    drive_id: u32,
    config: *const PmtempClientConfig,
    out: *mut *mut PmtempClient,
    error_buf: *mut c_char,
    error_len: usize,
) -> i32 {
    let result = catch_unwind(AssertUnwindSafe(|| {
        if out.is_null() || config.is_null() {
            return Err((PMTEMP_ERR_NULL, "`config` or `out` is NULL".to_string()));
        }
        // SAFETY: non-NULL and readable per the contract.
        let c = unsafe { *config };
        // SAFETY: the string pointers are NULL or NUL-terminated per the contract.
        let namespace = unsafe { c_str_arg(c.namespace_, "namespace") }?
            .unwrap_or_else(|| DEFAULT_NAMESPACE.to_string());
        // SAFETY: as above.
        let file = unsafe { c_str_arg(c.iceoryx2_config_file, "iceoryx2_config_file") }?;
        if c.options & !PMTEMP_OPT_EXPLICIT_RECONNECT != 0 {
            return Err((
                PMTEMP_ERR_ARGUMENT,
                format!(
                    "client config: `options` is {:#x}, only PMTEMP_OPT_EXPLICIT_RECONNECT (1) \
                     is defined",
                    c.options
                ),
            ));
        }
        let config = ClientConfig {
            namespace,
            max_age: Duration::from_nanos(c.max_age_ns),
            retry_interval: Duration::from_nanos(c.retry_interval_ns),
            iceoryx2_config_file: file.map(std::path::PathBuf::from),
            iceoryx2_log_level: log_level_from_c(c.iceoryx2_log_level)?,
            inline_reconnect: c.options & PMTEMP_OPT_EXPLICIT_RECONNECT == 0,
        };
        let client =
            Client::connect(drive_id, &config).map_err(|e| (error_code(&e), e.to_string()))?;
        let handle = Box::into_raw(Box::new(PmtempClient { client }));
        // SAFETY: `out` is non-NULL and valid for writing per the contract.
        unsafe { *out = handle };
        Ok(())
    }));
    // SAFETY: per the contract on `error_buf`/`error_len`.
    unsafe { return_code(result, "pmtemp_client_connect_with", error_buf, error_len) }
}

/// Fills `*out` with the newest drive status received (kept across reconnections);
/// returns 1 when there is one, 0 before the first (then `*out` is untouched), or a
/// negative code. Never blocks. Its age: `CLOCK_MONOTONIC` now − `publish_timestamp_ns`.
///
/// # Safety
/// `client` is a live handle; `out` is valid for writing a `pmtemp_drive_status`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pmtemp_client_status(
    client: *mut PmtempClient,
    out: *mut PmtempDriveStatus,
) -> i32 {
    if client.is_null() || out.is_null() {
        return PMTEMP_ERR_NULL;
    }
    let result = catch_unwind(AssertUnwindSafe(|| {
        // SAFETY: non-NULL live handle, used by one thread at a time per the contract.
        unsafe { &mut *client }.client.status()
    }));
    match result {
        Ok(Some(s)) => {
            // SAFETY: non-NULL and writable per the contract.
            unsafe { *out = s };
            1
        }
        Ok(None) => 0,
        Err(_) => PMTEMP_ERR_PANIC,
    }
}

/// The connection work `latest`/`wait_next`/`status` otherwise do once per retry interval,
/// now ([`Client::maintain_connection`]). Returns `PMTEMP_OK`, `PMTEMP_ERR_NULL` or
/// `PMTEMP_ERR_PANIC`.
///
/// # Safety
/// `client` is NULL or a live handle, not used concurrently.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pmtemp_client_maintain(client: *mut PmtempClient) -> i32 {
    if client.is_null() {
        return PMTEMP_ERR_NULL;
    }
    let result = catch_unwind(AssertUnwindSafe(|| {
        // SAFETY: non-NULL live handle per the contract.
        let c = unsafe { &mut *client };
        c.client.maintain_connection();
    }));
    match result {
        Ok(()) => PMTEMP_OK,
        Err(_) => PMTEMP_ERR_PANIC,
    }
}

/// Why the last attempt to reopen the services was refused: returns its code
/// (`PMTEMP_ERR_*`) and writes its message to `buf`, or `PMTEMP_OK` (and "") when the
/// last attempt did not fail.
///
/// # Safety
/// `client` is a live handle; `buf` is NULL or valid for `len` bytes.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pmtemp_client_last_error(
    client: *const PmtempClient,
    buf: *mut c_char,
    len: usize,
) -> i32 {
    if client.is_null() {
        return PMTEMP_ERR_NULL;
    }
    let result = catch_unwind(AssertUnwindSafe(|| {
        // SAFETY: non-NULL live handle per the contract.
        let c = unsafe { &*client };
        match c.client.last_error() {
            Some(e) => (error_code(e), e.to_string()),
            None => (PMTEMP_OK, String::new()),
        }
    }));
    match result {
        Ok((code, msg)) => {
            // SAFETY: per the contract on `buf`/`len`.
            unsafe { write_message(buf, len, &msg) };
            code
        }
        Err(_) => PMTEMP_ERR_PANIC,
    }
}

/// `sizeof(pmtemp_client_config)` and `sizeof(pmtemp_drive_status)` as this library
/// sees them.
#[unsafe(no_mangle)]
pub extern "C" fn pmtemp_client_config_size() -> usize {
    std::mem::size_of::<PmtempClientConfig>()
}

#[unsafe(no_mangle)]
pub extern "C" fn pmtemp_client_status_size() -> usize {
    std::mem::size_of::<PmtempDriveStatus>()
}

const _: () = {
    assert!(std::mem::size_of::<PmtempClientConfig>() == 40);
    assert!(std::mem::offset_of!(PmtempClientConfig, max_age_ns) == 16);
    assert!(std::mem::offset_of!(PmtempClientConfig, iceoryx2_log_level) == 32);
    assert!(std::mem::size_of::<PmtempDriveStatus>() == 168);
};

/// Shared body of `_latest` and `_wait_next`.
///
/// # Safety
/// `client` is NULL or a live handle; `out` is NULL or valid for writing.
unsafe fn read_with(
    client: *mut PmtempClient,
    out: *mut PmtempReading,
    f: impl FnOnce(&mut Client) -> Reading,
) -> i32 {
    if client.is_null() || out.is_null() {
        return PMTEMP_ERR_NULL;
    }
    let result = catch_unwind(AssertUnwindSafe(|| {
        // SAFETY: non-NULL live handle, used by one thread at a time per the contract.
        let c = unsafe { &mut *client };
        fill(&f(&mut c.client))
    }));
    match result {
        Ok(r) => {
            // SAFETY: `out` is non-NULL and writable per the contract.
            unsafe { *out = r };
            r.kind
        }
        Err(_) => PMTEMP_ERR_PANIC,
    }
}

/// Fills `*out` with the newest reading without blocking; returns its kind (>= 0) or a
/// negative error code.
///
/// # Safety
/// `client` is a handle from `pmtemp_client_connect` not yet freed; `out` is writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pmtemp_client_latest(
    client: *mut PmtempClient,
    out: *mut PmtempReading,
) -> i32 {
    // SAFETY: forwarded contract.
    unsafe { read_with(client, out, |c| c.latest()) }
}

/// Waits up to `timeout_ns` for an estimate not returned before (event-driven), then
/// fills `*out` like `pmtemp_client_latest`.
///
/// # Safety
/// As for `pmtemp_client_latest`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pmtemp_client_wait_next(
    client: *mut PmtempClient,
    timeout_ns: u64,
    out: *mut PmtempReading,
) -> i32 {
    // SAFETY: forwarded contract.
    unsafe {
        read_with(client, out, |c| {
            c.wait_next(Duration::from_nanos(timeout_ns))
        })
    }
}

/// Releases a handle; NULL is ignored.
///
/// # Safety
/// `client` is NULL or a handle from `pmtemp_client_connect` not yet freed; it must not
/// be used afterwards.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pmtemp_client_free(client: *mut PmtempClient) {
    if client.is_null() {
        return;
    }
    let _ = catch_unwind(AssertUnwindSafe(|| {
        // SAFETY: the pointer came from Box::into_raw in pmtemp_client_connect.
        drop(unsafe { Box::from_raw(client) });
    }));
}

/// A reader of the consumer group's board (`pmtemp_client::BoardReader`).
pub struct PmtempBoard {
    reader: BoardReader,
}

fn board_error_code(e: &BoardError) -> i32 {
    match e {
        BoardError::Missing { .. } => PMTEMP_ERR_NO_BOARD,
        BoardError::Permission { .. } => PMTEMP_ERR_PERMISSION,
        BoardError::NoSlot { .. } => PMTEMP_ERR_ARGUMENT,
        BoardError::Unusable { .. } => PMTEMP_ERR_INCOMPATIBLE,
    }
}

/// Opens drive `drive_id`'s slot of the consumer group's board of `namespace` (NULL: the
/// default namespace), for a process of another user than the daemon's that is a member
/// of the daemon's `[consumer_group]`; estimates whose data is older than `max_age_ns`
/// are stale. On success stores a handle in `*out` and returns `PMTEMP_OK`; otherwise
/// `PMTEMP_ERR_NO_BOARD`, `PMTEMP_ERR_PERMISSION` (not in the group: the message names
/// it), `PMTEMP_ERR_ARGUMENT` or `PMTEMP_ERR_INCOMPATIBLE`, with a NUL-terminated
/// message in `error_buf` (may be NULL).
///
/// # Safety
/// `namespace` is NULL or NUL-terminated; `out` is valid for writing a pointer;
/// `error_buf` is NULL or valid for `error_len` bytes.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pmtemp_board_open(
    drive_id: u32,
    namespace: *const c_char,
    max_age_ns: u64,
    out: *mut *mut PmtempBoard,
    error_buf: *mut c_char,
    error_len: usize,
) -> i32 {
    let result = catch_unwind(AssertUnwindSafe(|| {
        if out.is_null() {
            return Err((PMTEMP_ERR_NULL, "`out` is NULL".to_string()));
        }
        if max_age_ns == 0 {
            return Err((PMTEMP_ERR_ARGUMENT, "max_age_ns must be > 0".to_string()));
        }
        // SAFETY: NULL or NUL-terminated per the contract.
        let namespace = unsafe { c_str_arg(namespace, "namespace") }?
            .unwrap_or_else(|| DEFAULT_NAMESPACE.to_string());
        let reader = BoardReader::open(&namespace, drive_id, Duration::from_nanos(max_age_ns))
            .map_err(|e| (board_error_code(&e), e.to_string()))?;
        let handle = Box::into_raw(Box::new(PmtempBoard { reader }));
        // SAFETY: `out` is non-NULL and valid for writing per the contract.
        unsafe { *out = handle };
        Ok(())
    }));
    // SAFETY: per the contract on `error_buf`/`error_len`.
    unsafe { return_code(result, "pmtemp_board_open", error_buf, error_len) }
}

/// Fills `*out` with the board's newest reading, judged like `pmtemp_client_latest`;
/// never blocks. Returns its kind (>= 0) or a negative code.
///
/// # Safety
/// `board` is a live handle from `pmtemp_board_open`, used by one thread at a time;
/// `out` is writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pmtemp_board_latest(
    board: *mut PmtempBoard,
    out: *mut PmtempReading,
) -> i32 {
    if board.is_null() || out.is_null() {
        return PMTEMP_ERR_NULL;
    }
    let result = catch_unwind(AssertUnwindSafe(|| {
        // SAFETY: non-NULL live handle, one thread at a time per the contract.
        fill(&unsafe { &mut *board }.reader.latest())
    }));
    match result {
        Ok(r) => {
            // SAFETY: non-NULL and writable per the contract.
            unsafe { *out = r };
            r.kind
        }
        Err(_) => PMTEMP_ERR_PANIC,
    }
}

/// Fills `*out` with the drive's newest status on the board: returns 1, or 0 when the
/// daemon wrote none yet (`*out` untouched), or a negative code.
///
/// # Safety
/// `board` is a live handle; `out` is valid for writing a `pmtemp_drive_status`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pmtemp_board_status(
    board: *const PmtempBoard,
    out: *mut PmtempDriveStatus,
) -> i32 {
    if board.is_null() || out.is_null() {
        return PMTEMP_ERR_NULL;
    }
    // SAFETY: non-NULL live handle per the contract.
    match unsafe { &*board }.reader.status() {
        Some(s) => {
            // SAFETY: non-NULL and writable per the contract.
            unsafe { *out = s };
            1
        }
        None => 0,
    }
}

/// Releases a board handle; NULL is ignored.
///
/// # Safety
/// `board` is NULL or a handle from `pmtemp_board_open` not yet freed.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pmtemp_board_free(board: *mut PmtempBoard) {
    if board.is_null() {
        return;
    }
    let _ = catch_unwind(AssertUnwindSafe(|| {
        // SAFETY: the pointer came from Box::into_raw in pmtemp_board_open.
        drop(unsafe { Box::from_raw(board) });
    }));
}

/// `LAYOUT_VERSION` this library was built with; compare with `PMTEMP_LAYOUT_VERSION`
/// from the header to detect a header/library mismatch.
#[unsafe(no_mangle)]
pub extern "C" fn pmtemp_client_layout_version() -> u32 {
    LAYOUT_VERSION
}

/// `sizeof(pmtemp_reading)` as this library sees it.
#[unsafe(no_mangle)]
pub extern "C" fn pmtemp_client_reading_size() -> usize {
    std::mem::size_of::<PmtempReading>()
}

// ---------------------------------------------------------------------------------------
// Protection helper.

/// `pmtemp_decision.level` / `.from_level`, and the non-negative return values of
/// `pmtemp_protection_update`.
pub const PMTEMP_LEVEL_NORMAL: i32 = 0;
pub const PMTEMP_LEVEL_WARN: i32 = 1;
pub const PMTEMP_LEVEL_DERATE: i32 = 2;
pub const PMTEMP_LEVEL_TRIP: i32 = 3;
pub const PMTEMP_LEVEL_FAIL_SAFE: i32 = 4;

/// `pmtemp_protection_config.fail_safe`.
pub const PMTEMP_FAIL_SAFE_TRIP: i32 = 0;
/// Limit the factor to `fail_safe_derate_factor`.
pub const PMTEMP_FAIL_SAFE_DERATE: i32 = 1;
/// Hold the last fresh factor for `fail_safe_max_hold_ns`, then 0.
pub const PMTEMP_FAIL_SAFE_HOLD_LAST: i32 = 2;

/// `pmtemp_decision.reason` ([`Reason`]); `PMTEMP_REASON_NONE` without a transition.
pub const PMTEMP_REASON_NONE: i32 = 0;
pub const PMTEMP_REASON_RISING: i32 = 1;
pub const PMTEMP_REASON_FALLING: i32 = 2;
pub const PMTEMP_REASON_STALE: i32 = 3;
pub const PMTEMP_REASON_INVALID: i32 = 4;
pub const PMTEMP_REASON_NO_ESTIMATOR: i32 = 5;
pub const PMTEMP_REASON_RECOVERED: i32 = 6;
pub const PMTEMP_REASON_HOLD_EXPIRED: i32 = 7;
pub const PMTEMP_REASON_UNCERTAINTY_TOO_LARGE: i32 = 8;

/// Length of `pmtemp_decision.reason_text`, NUL included.
pub const PMTEMP_REASON_TEXT_LEN: usize = 96;

/// [`ProtectionConfig`] for C; `pmtemp_protection_config_default` fills in the defaults.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PmtempProtectionConfig {
    pub warn_c: f64,
    pub derate_c: f64,
    pub trip_c: f64,
    pub hysteresis_c: f64,
    pub min_derate_factor: f64,
    /// `PMTEMP_FAIL_SAFE_TRIP`, `_DERATE` or `_HOLD_LAST`.
    pub fail_safe: i32,
    pub _reserved: u32,
    /// For `PMTEMP_FAIL_SAFE_DERATE`.
    pub fail_safe_derate_factor: f64,
    /// For `PMTEMP_FAIL_SAFE_HOLD_LAST`.
    pub fail_safe_max_hold_ns: u64,
    pub uncertainty_margin_sigmas: f64,
    pub max_uncertainty_c: f64,
}

/// Opaque protection handle.
pub struct PmtempProtection {
    protection: Protection,
}

/// One [`Decision`], as filled in by `pmtemp_protection_update`.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct PmtempDecision {
    /// `PMTEMP_LEVEL_*`.
    pub level: i32,
    /// The level before this update (equal to `level` without a transition).
    pub from_level: i32,
    /// 1 when this update is a transition (see [`Decision::transition`]), else 0.
    pub has_transition: u32,
    /// `PMTEMP_REASON_*` of the transition, `PMTEMP_REASON_NONE` without one.
    pub reason: i32,
    pub derate_factor: f64,
    /// The estimate used, its one-sigma uncertainty, and the temperature compared with
    /// the thresholds (`t_c + uncertainty_margin_sigmas * uncertainty_c`); NaN when the
    /// reading was not used (fail-safe).
    pub t_c: f64,
    pub uncertainty_c: f64,
    pub t_upper_c: f64,
    /// The transition's reason as text (`Rising threshold_c=130.00`, `UncertaintyTooLarge
    /// uncertainty_c=7.31 limit_c=5.00`, ...), NUL-terminated; empty without one.
    pub reason_text: [c_char; PMTEMP_REASON_TEXT_LEN],
}

impl Default for PmtempDecision {
    fn default() -> Self {
        Self {
            level: PMTEMP_LEVEL_FAIL_SAFE,
            from_level: PMTEMP_LEVEL_FAIL_SAFE,
            has_transition: 0,
            reason: PMTEMP_REASON_NONE,
            derate_factor: 0.0,
            t_c: f64::NAN,
            uncertainty_c: f64::NAN,
            t_upper_c: f64::NAN,
            reason_text: [0; PMTEMP_REASON_TEXT_LEN],
        }
    }
}

impl From<&ProtectionConfig> for PmtempProtectionConfig {
    fn from(c: &ProtectionConfig) -> Self {
        let (fail_safe, factor, hold) = match c.fail_safe {
            FailSafeAction::Trip => (PMTEMP_FAIL_SAFE_TRIP, 0.0, 0),
            FailSafeAction::Derate(f) => (PMTEMP_FAIL_SAFE_DERATE, f, 0),
            FailSafeAction::HoldLast { max_hold } => (
                PMTEMP_FAIL_SAFE_HOLD_LAST,
                0.0,
                u64::try_from(max_hold.as_nanos()).unwrap_or(u64::MAX),
            ),
        };
        Self {
            warn_c: c.warn_c,
            derate_c: c.derate_c,
            trip_c: c.trip_c,
            hysteresis_c: c.hysteresis_c,
            min_derate_factor: c.min_derate_factor,
            fail_safe,
            _reserved: 0,
            fail_safe_derate_factor: factor,
            fail_safe_max_hold_ns: hold,
            uncertainty_margin_sigmas: c.uncertainty_margin_sigmas,
            max_uncertainty_c: c.max_uncertainty_c,
        }
    }
}

impl PmtempProtectionConfig {
    fn to_rust(self) -> Result<ProtectionConfig, String> {
        let fail_safe = match self.fail_safe {
            PMTEMP_FAIL_SAFE_TRIP => FailSafeAction::Trip,
            PMTEMP_FAIL_SAFE_DERATE => FailSafeAction::Derate(self.fail_safe_derate_factor),
            PMTEMP_FAIL_SAFE_HOLD_LAST => FailSafeAction::HoldLast {
                max_hold: Duration::from_nanos(self.fail_safe_max_hold_ns),
            },
            other => {
                return Err(format!(
                    "protection config: `fail_safe` is {other}, expected PMTEMP_FAIL_SAFE_TRIP \
                     (0), _DERATE (1) or _HOLD_LAST (2)"
                ));
            }
        };
        Ok(ProtectionConfig {
            warn_c: self.warn_c,
            derate_c: self.derate_c,
            trip_c: self.trip_c,
            hysteresis_c: self.hysteresis_c,
            min_derate_factor: self.min_derate_factor,
            fail_safe,
            uncertainty_margin_sigmas: self.uncertainty_margin_sigmas,
            max_uncertainty_c: self.max_uncertainty_c,
        })
    }
}

fn level_code(l: ProtectionLevel) -> i32 {
    match l {
        ProtectionLevel::Normal => PMTEMP_LEVEL_NORMAL,
        ProtectionLevel::Warn => PMTEMP_LEVEL_WARN,
        ProtectionLevel::Derate => PMTEMP_LEVEL_DERATE,
        ProtectionLevel::Trip => PMTEMP_LEVEL_TRIP,
        ProtectionLevel::FailSafe => PMTEMP_LEVEL_FAIL_SAFE,
    }
}

fn reason_code(r: &Reason) -> i32 {
    match r {
        Reason::Rising { .. } => PMTEMP_REASON_RISING,
        Reason::Falling { .. } => PMTEMP_REASON_FALLING,
        Reason::Stale { .. } => PMTEMP_REASON_STALE,
        Reason::Invalid { .. } => PMTEMP_REASON_INVALID,
        Reason::NoEstimator => PMTEMP_REASON_NO_ESTIMATOR,
        Reason::Recovered { .. } => PMTEMP_REASON_RECOVERED,
        Reason::HoldExpired { .. } => PMTEMP_REASON_HOLD_EXPIRED,
        Reason::UncertaintyTooLarge { .. } => PMTEMP_REASON_UNCERTAINTY_TOO_LARGE,
    }
}

/// `fmt::Write` into a fixed C buffer, cut to fit, always NUL-terminated; no allocation.
struct CText<'a> {
    buf: &'a mut [c_char; PMTEMP_REASON_TEXT_LEN],
    len: usize,
}

impl std::fmt::Write for CText<'_> {
    fn write_str(&mut self, s: &str) -> std::fmt::Result {
        for &b in s.as_bytes() {
            if self.len + 1 >= self.buf.len() {
                break;
            }
            self.buf[self.len] = b as c_char;
            self.len += 1;
        }
        self.buf[self.len] = 0;
        Ok(())
    }
}

fn decision_to_c(d: &Decision) -> PmtempDecision {
    let mut out = PmtempDecision {
        level: level_code(d.level),
        from_level: level_code(d.level),
        derate_factor: d.derate_factor,
        t_c: d.t_c.unwrap_or(f64::NAN),
        uncertainty_c: d.uncertainty_c.unwrap_or(f64::NAN),
        t_upper_c: d.t_upper_c.unwrap_or(f64::NAN),
        ..PmtempDecision::default()
    };
    if let Some(t) = d.transition {
        out.from_level = level_code(t.from);
        out.has_transition = 1;
        out.reason = reason_code(&t.reason);
        let mut w = CText {
            buf: &mut out.reason_text,
            len: 0,
        };
        let _ = std::fmt::Write::write_fmt(&mut w, format_args!("{}", t.reason));
    }
    out
}

/// The [`Reading`] a `pmtemp_reading` describes; `None` for an unknown kind.
fn reading_from_c(r: &PmtempReading) -> Option<Reading> {
    let estimate = (r.has_estimate != 0).then_some(r.estimate);
    Some(match r.kind {
        PMTEMP_FRESH => Reading::Fresh(estimate?),
        PMTEMP_INVALID => Reading::Invalid(estimate?),
        PMTEMP_STALE => Reading::Stale {
            last: estimate,
            age: (r.age_ns != PMTEMP_AGE_UNKNOWN).then(|| Duration::from_nanos(r.age_ns)),
        },
        PMTEMP_NO_ESTIMATOR => Reading::NoEstimator,
        _ => return None,
    })
}

/// Fills `*out` with the defaults: thresholds NaN (they must be set; `_new` refuses NaN),
/// `hysteresis_c` 0, `min_derate_factor` 0, fail-safe `PMTEMP_FAIL_SAFE_TRIP`,
/// `uncertainty_margin_sigmas` 2, `max_uncertainty_c` 5 °C. Returns `PMTEMP_OK` or
/// `PMTEMP_ERR_NULL`.
///
/// # Safety
/// `out` is NULL or valid for writing a `pmtemp_protection_config`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pmtemp_protection_config_default(out: *mut PmtempProtectionConfig) -> i32 {
    if out.is_null() {
        return PMTEMP_ERR_NULL;
    }
    let c = PmtempProtectionConfig::from(&ProtectionConfig::default());
    // SAFETY: non-NULL and writable per the contract.
    unsafe { *out = c };
    PMTEMP_OK
}

/// Creates a protection state machine (starts in `PMTEMP_LEVEL_FAIL_SAFE`). On success
/// stores a handle in `*out` and returns `PMTEMP_OK`; a configuration that does not
/// hold together returns `PMTEMP_ERR_ARGUMENT` and a message naming the field in
/// `error_buf` (may be NULL).
///
/// # Safety
/// `config` is valid for reading; `out` is valid for writing a pointer; `error_buf` is
/// NULL or valid for `error_len` bytes.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pmtemp_protection_new(
    config: *const PmtempProtectionConfig,
    out: *mut *mut PmtempProtection,
    error_buf: *mut c_char,
    error_len: usize,
) -> i32 {
    let result = catch_unwind(AssertUnwindSafe(|| {
        if config.is_null() || out.is_null() {
            return Err((PMTEMP_ERR_NULL, "`config` or `out` is NULL".to_string()));
        }
        // SAFETY: non-NULL and readable per the contract.
        let cfg = unsafe { *config }
            .to_rust()
            .map_err(|m| (PMTEMP_ERR_ARGUMENT, m))?;
        let protection = Protection::new(cfg).map_err(|e| (PMTEMP_ERR_ARGUMENT, e.to_string()))?;
        let handle = Box::into_raw(Box::new(PmtempProtection { protection }));
        // SAFETY: non-NULL and writable per the contract.
        unsafe { *out = handle };
        Ok(())
    }));
    // SAFETY: per the contract on `error_buf`/`error_len`.
    unsafe { return_code(result, "pmtemp_protection_new", error_buf, error_len) }
}

/// Feeds one reading (as filled in by `pmtemp_client_latest`/`_wait_next`) observed at
/// `now_ns` (`CLOCK_MONOTONIC`); fills `*out` and returns the level (>= 0), or a
/// negative code (`PMTEMP_ERR_NULL`, `PMTEMP_ERR_ARGUMENT` for an unknown
/// `reading->kind`, or a `FRESH`/`INVALID` one without an estimate). Never allocates.
///
/// # Safety
/// `protection` is a live handle from `pmtemp_protection_new`; `reading` is readable and
/// `out` writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pmtemp_protection_update_at(
    protection: *mut PmtempProtection,
    reading: *const PmtempReading,
    now_ns: u64,
    out: *mut PmtempDecision,
) -> i32 {
    if protection.is_null() || reading.is_null() || out.is_null() {
        return PMTEMP_ERR_NULL;
    }
    let result = catch_unwind(AssertUnwindSafe(|| {
        // SAFETY: non-NULL, readable, live handle used by one thread per the contract.
        let (p, r) = unsafe { (&mut *protection, &*reading) };
        let reading = reading_from_c(r)?;
        Some(decision_to_c(&p.protection.update_at(&reading, now_ns)))
    }));
    match result {
        Ok(Some(d)) => {
            // SAFETY: non-NULL and writable per the contract.
            unsafe { *out = d };
            d.level
        }
        Ok(None) => PMTEMP_ERR_ARGUMENT,
        Err(_) => PMTEMP_ERR_PANIC,
    }
}

/// `pmtemp_protection_update_at` at `CLOCK_MONOTONIC` now.
///
/// # Safety
/// As for `pmtemp_protection_update_at`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pmtemp_protection_update(
    protection: *mut PmtempProtection,
    reading: *const PmtempReading,
    out: *mut PmtempDecision,
) -> i32 {
    // SAFETY: forwarded contract.
    unsafe {
        pmtemp_protection_update_at(protection, reading, crate::clock::monotonic_now_ns(), out)
    }
}

/// Releases a protection handle; NULL is ignored.
///
/// # Safety
/// `protection` is NULL or a handle from `pmtemp_protection_new` not yet freed.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pmtemp_protection_free(protection: *mut PmtempProtection) {
    if protection.is_null() {
        return;
    }
    let _ = catch_unwind(AssertUnwindSafe(|| {
        // SAFETY: the pointer came from Box::into_raw in pmtemp_protection_new.
        drop(unsafe { Box::from_raw(protection) });
    }));
}

/// `sizeof(pmtemp_protection_config)` and `sizeof(pmtemp_decision)` as this library
/// sees them.
#[unsafe(no_mangle)]
pub extern "C" fn pmtemp_protection_config_size() -> usize {
    std::mem::size_of::<PmtempProtectionConfig>()
}

#[unsafe(no_mangle)]
pub extern "C" fn pmtemp_protection_decision_size() -> usize {
    std::mem::size_of::<PmtempDecision>()
}

const _: () = {
    assert!(std::mem::size_of::<PmtempProtectionConfig>() == 80);
    assert!(std::mem::offset_of!(PmtempProtectionConfig, fail_safe) == 40);
    assert!(std::mem::offset_of!(PmtempProtectionConfig, uncertainty_margin_sigmas) == 64);
    assert!(std::mem::offset_of!(PmtempProtectionConfig, max_uncertainty_c) == 72);
    assert!(std::mem::size_of::<PmtempDecision>() == 144);
    assert!(std::mem::offset_of!(PmtempDecision, derate_factor) == 16);
    assert!(std::mem::offset_of!(PmtempDecision, t_upper_c) == 40);
    assert!(std::mem::offset_of!(PmtempDecision, reason_text) == 48);
};

const _: () = {
    assert!(std::mem::size_of::<PmtempReading>() == 120);
    assert!(std::mem::offset_of!(PmtempReading, estimate) == 16);
};

#[cfg(test)]
mod tests {
    use super::*;
    use crate::registry::RegistryProblem;

    #[test]
    fn unsafe_registry_has_its_own_code() {
        let e = ClientError::UnsafeRegistry {
            dir: "/tmp/iceoryx2/".into(),
            uid: Some(1000),
            mode: Some(0o777),
            problem: RegistryProblem::WritableByOthers,
            detail: String::new(),
        };
        assert_eq!(error_code(&e), PMTEMP_ERR_UNSAFE_REGISTRY);
        let codes = [
            PMTEMP_ERR_NULL,
            PMTEMP_ERR_ARGUMENT,
            PMTEMP_ERR_CONNECT,
            PMTEMP_ERR_INCOMPATIBLE,
            PMTEMP_ERR_PERMISSION,
            PMTEMP_ERR_UNSAFE_REGISTRY,
            PMTEMP_ERR_LAYOUT,
            PMTEMP_ERR_PORT_LIMIT,
            PMTEMP_ERR_PANIC,
        ];
        for (i, a) in codes.iter().enumerate() {
            assert!(*a < 0);
            assert!(codes[i + 1..].iter().all(|b| b != a), "code {a} used twice");
        }
    }

    fn c_config() -> PmtempProtectionConfig {
        let mut c = PmtempProtectionConfig::from(&ProtectionConfig::default());
        // SAFETY: valid out pointer.
        assert_eq!(
            unsafe { pmtemp_protection_config_default(&mut c) },
            PMTEMP_OK
        );
        assert_eq!(c.uncertainty_margin_sigmas, 2.0);
        assert_eq!(c.max_uncertainty_c, 5.0);
        assert_eq!(c.fail_safe, PMTEMP_FAIL_SAFE_TRIP);
        assert!(c.warn_c.is_nan());
        c.warn_c = 100.0;
        c.derate_c = 120.0;
        c.trip_c = 140.0;
        c.hysteresis_c = 5.0;
        c
    }

    fn new_protection(c: &PmtempProtectionConfig) -> Result<*mut PmtempProtection, String> {
        let mut p = std::ptr::null_mut();
        let mut err = [0 as c_char; 256];
        // SAFETY: valid pointers and buffer.
        let rc = unsafe { pmtemp_protection_new(c, &mut p, err.as_mut_ptr(), err.len()) };
        if rc == PMTEMP_OK {
            Ok(p)
        } else {
            // SAFETY: write_message NUL-terminates.
            Err(unsafe { CStr::from_ptr(err.as_ptr()) }
                .to_string_lossy()
                .into_owned())
        }
    }

    fn reading(kind: i32, flags: u32, t_c: f64, sigma_c: f64) -> PmtempReading {
        PmtempReading {
            kind,
            has_estimate: 1,
            age_ns: 1_000_000,
            estimate: TemperatureEstimate {
                flags,
                t_magnet_filtered_c: t_c,
                uncertainty_c: sigma_c,
                ..Default::default()
            },
        }
    }

    fn update(p: *mut PmtempProtection, r: &PmtempReading) -> (i32, PmtempDecision) {
        let mut d = PmtempDecision::default();
        // SAFETY: live handle, valid pointers.
        let rc = unsafe { pmtemp_protection_update_at(p, r, 0, &mut d) };
        (rc, d)
    }

    fn text(d: &PmtempDecision) -> String {
        // SAFETY: NUL-terminated by CText.
        unsafe { CStr::from_ptr(d.reason_text.as_ptr()) }
            .to_string_lossy()
            .into_owned()
    }

    #[test]
    fn protection_over_the_c_abi_judges_estimate_plus_margin() {
        use pmtemp_shared::flags;
        let p = new_protection(&c_config()).unwrap();
        let (rc, d) = update(p, &reading(PMTEMP_FRESH, flags::VALID, 96.0, 2.0));
        assert_eq!(rc, PMTEMP_LEVEL_WARN);
        assert_eq!(
            (d.level, d.from_level),
            (PMTEMP_LEVEL_WARN, PMTEMP_LEVEL_FAIL_SAFE)
        );
        assert_eq!(d.has_transition, 1);
        assert_eq!(d.reason, PMTEMP_REASON_RECOVERED);
        assert_eq!(text(&d), "Recovered");
        assert_eq!((d.t_c, d.uncertainty_c, d.t_upper_c), (96.0, 2.0, 100.0));
        // VALID|TRANSIENT|PREDICTED: used, no transition.
        let r = reading(
            PMTEMP_FRESH,
            flags::VALID | flags::TRANSIENT | flags::PREDICTED,
            97.0,
            1.0,
        );
        let (rc, d) = update(p, &r);
        assert_eq!(rc, PMTEMP_LEVEL_WARN);
        assert_eq!((d.has_transition, d.reason), (0, PMTEMP_REASON_NONE));
        assert_eq!(text(&d), "");
        // Too uncertain: fail-safe, with the reason and NaN temperatures.
        let (rc, d) = update(p, &reading(PMTEMP_FRESH, flags::VALID, 97.0, 6.5));
        assert_eq!(rc, PMTEMP_LEVEL_FAIL_SAFE);
        assert_eq!(d.reason, PMTEMP_REASON_UNCERTAINTY_TOO_LARGE);
        assert_eq!(
            text(&d),
            "UncertaintyTooLarge uncertainty_c=6.50 limit_c=5.00"
        );
        assert!(d.t_c.is_nan() && d.t_upper_c.is_nan());
        assert_eq!(d.derate_factor, 0.0);
        // Stale with unknown age, and bad arguments.
        let mut r = reading(PMTEMP_STALE, flags::VALID, 97.0, 1.0);
        r.age_ns = PMTEMP_AGE_UNKNOWN;
        let (rc, _) = update(p, &r);
        assert_eq!(rc, PMTEMP_LEVEL_FAIL_SAFE);
        let (rc, _) = update(p, &reading(42, flags::VALID, 97.0, 1.0));
        assert_eq!(rc, PMTEMP_ERR_ARGUMENT);
        let mut r = reading(PMTEMP_FRESH, flags::VALID, 97.0, 1.0);
        r.has_estimate = 0;
        assert_eq!(update(p, &r).0, PMTEMP_ERR_ARGUMENT);
        let mut d = PmtempDecision::default();
        // SAFETY: NULL arguments are checked.
        assert_eq!(
            unsafe { pmtemp_protection_update_at(p, std::ptr::null(), 0, &mut d) },
            PMTEMP_ERR_NULL
        );
        // SAFETY: handle from pmtemp_protection_new, freed once; NULL is ignored.
        unsafe {
            pmtemp_protection_free(p);
            pmtemp_protection_free(std::ptr::null_mut());
        }
    }

    #[test]
    fn c_protection_config_errors_name_the_field() {
        let mut c = c_config();
        c.max_uncertainty_c = 0.0;
        assert!(
            new_protection(&c)
                .unwrap_err()
                .contains("max_uncertainty_c")
        );
        let mut c = c_config();
        c.uncertainty_margin_sigmas = -1.0;
        assert!(
            new_protection(&c)
                .unwrap_err()
                .contains("uncertainty_margin_sigmas")
        );
        let mut c = c_config();
        c.fail_safe = 7;
        assert!(new_protection(&c).unwrap_err().contains("fail_safe"));
        let mut c = c_config();
        c.trip_c = f64::NAN;
        assert!(new_protection(&c).unwrap_err().contains("trip_c"));
        let mut c = c_config();
        c.fail_safe = PMTEMP_FAIL_SAFE_HOLD_LAST;
        c.fail_safe_max_hold_ns = 500_000_000;
        let p = new_protection(&c).unwrap();
        // SAFETY: handle from pmtemp_protection_new.
        unsafe { pmtemp_protection_free(p) };
    }

    #[test]
    fn reason_text_is_cut_to_fit() {
        let mut buf = [1 as c_char; PMTEMP_REASON_TEXT_LEN];
        let mut w = CText {
            buf: &mut buf,
            len: 0,
        };
        let long = "x".repeat(500);
        std::fmt::Write::write_str(&mut w, &long).unwrap();
        assert_eq!(w.len, PMTEMP_REASON_TEXT_LEN - 1);
        assert_eq!(buf[PMTEMP_REASON_TEXT_LEN - 1], 0);
    }
}
