//! C ABI of the client; declared in `client/include/pmtemp_client.h`.
//!
//! Every function catches panics (none are expected) and turns them into
//! [`PMTEMP_ERR_PANIC`], so no unwinding ever crosses into C. A client handle must be
//! used from one thread at a time, and from the thread that created it (iceoryx2 `ipc`
//! ports are single-threaded).

use crate::client::{Client, ClientConfig, ClientError};
use crate::reading::Reading;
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
/// A Rust panic was caught (a bug); the handle should be freed.
pub const PMTEMP_ERR_PANIC: i32 = -99;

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
        ClientError::Incompatible { .. } => PMTEMP_ERR_INCOMPATIBLE,
        ClientError::Permission { .. } => PMTEMP_ERR_PERMISSION,
        ClientError::UnsafeRegistry { .. } => PMTEMP_ERR_UNSAFE_REGISTRY,
        ClientError::Iceoryx2Config { .. }
        | ClientError::Node { .. }
        | ClientError::Open { .. }
        | ClientError::PortLimit { .. } => PMTEMP_ERR_CONNECT,
    }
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
/// `max_age_ns` must be > 0. On success stores a handle in `*out` and returns
/// `PMTEMP_OK`; otherwise returns a negative code and, when `error_buf` is not NULL,
/// writes a NUL-terminated message of at most `error_len` bytes there.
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
    let result = catch_unwind(AssertUnwindSafe(|| {
        if out.is_null() {
            return Err((PMTEMP_ERR_NULL, "`out` is NULL".to_string()));
        }
        let namespace = if namespace.is_null() {
            DEFAULT_NAMESPACE.to_string()
        } else {
            // SAFETY: the caller guarantees a NUL-terminated string.
            match unsafe { CStr::from_ptr(namespace) }.to_str() {
                Ok(s) => s.to_string(),
                Err(_) => {
                    return Err((PMTEMP_ERR_ARGUMENT, "namespace is not UTF-8".to_string()));
                }
            }
        };
        let config = ClientConfig {
            namespace,
            max_age: Duration::from_nanos(max_age_ns),
            ..ClientConfig::default()
        };
        let client =
            Client::connect(drive_id, &config).map_err(|e| (error_code(&e), e.to_string()))?;
        let handle = Box::into_raw(Box::new(PmtempClient { client }));
        // SAFETY: `out` is non-NULL and valid for writing per the contract.
        unsafe { *out = handle };
        Ok(())
    }));
    let (code, msg) = match result {
        Ok(Ok(())) => return PMTEMP_OK,
        Ok(Err(e)) => e,
        Err(_) => (
            PMTEMP_ERR_PANIC,
            "internal panic in pmtemp_client_connect".to_string(),
        ),
    };
    // SAFETY: per the contract on `error_buf`/`error_len`.
    unsafe { write_message(error_buf, error_len, &msg) };
    code
}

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
            PMTEMP_ERR_PANIC,
        ];
        for (i, a) in codes.iter().enumerate() {
            assert!(*a < 0);
            assert!(codes[i + 1..].iter().all(|b| b != a), "code {a} used twice");
        }
    }
}
