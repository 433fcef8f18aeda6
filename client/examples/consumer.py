#!/usr/bin/env python3
"""Reads pmtemp magnet temperature estimates with iceoryx2's own Python bindings.

A consumer that does not use the pmtemp client library, written from
docs/INTEGRATION.md alone. CI runs it against a live daemon (tests/tests/python_consumer.rs);
by hand:

    pip install iceoryx2==0.10.0
    python3 client/examples/consumer.py --namespace pmtemp --drive 0 --count 20

Prints one line per estimate, the floats as Python's repr (exact: it round-trips the
double), so a program can compare them with what the daemon published:

    ESTIMATE drive=0 seq=1234 sample_seq=24680 kind=fresh t_c=84.2134 sigma_c=0.8 flags=0x0001 age_ms=0.1

and `STATUS ...` lines for the drive status. Exit code 0 after --count estimates (with
--fresh: --count fresh ones; the others are printed, not counted) and at least one drive
status, 1 when that did not happen within --timeout-s, 2 when a service exists but
refuses us (see the message).

The rules it follows are the contract's: it only *opens* the daemon's services (never
`create`/`open_or_create`, which would let a consumer started first block the daemon);
an estimate is usable only when flag VALID is set and its data age (CLOCK_MONOTONIC now
- sample_timestamp_ns) is at most max_age.
"""

import argparse
import ctypes
import sys
import time

import iceoryx2 as iox2

LAYOUT_VERSION = 2
MAX_TABLES = 4
STATUS_TEXT_LEN = 96
FLAG_VALID = 1 << 0


class TemperatureEstimate(ctypes.Structure):
    """pmtemp_shared::TemperatureEstimate, 104 bytes (docs/INTEGRATION.md, Layouts)."""

    _fields_ = [
        ("drive_id", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("sequence", ctypes.c_uint64),
        ("sample_sequence", ctypes.c_uint64),
        ("sample_timestamp_ns", ctypes.c_uint64),
        ("publish_timestamp_ns", ctypes.c_uint64),
        ("t_magnet_filtered_c", ctypes.c_double),
        ("t_magnet_raw_c", ctypes.c_double),
        ("t_magnet_per_table_c", ctypes.c_double * MAX_TABLES),
        ("uncertainty_c", ctypes.c_double),
        ("table_count", ctypes.c_uint8),
        ("table_in_use", ctypes.c_uint8),
        ("selection_mode", ctypes.c_uint8),
        ("parameter_set", ctypes.c_uint8),
        ("_reserved", ctypes.c_uint8 * 4),
    ]

    @staticmethod
    def type_name() -> str:
        # Must equal the daemon's type name, which carries the layout version: a daemon
        # with another layout is refused by iceoryx2 instead of being misread.
        return f"pmtemp::TemperatureEstimate.v{LAYOUT_VERSION}"


class DriveStatus(ctypes.Structure):
    """pmtemp_shared::DriveStatus, 168 bytes."""

    _fields_ = [
        ("drive_id", ctypes.c_uint32),
        ("state", ctypes.c_uint8),
        ("table_in_use", ctypes.c_uint8),
        ("_reserved", ctypes.c_uint8 * 2),
        ("publish_timestamp_ns", ctypes.c_uint64),
        ("uptime_ns", ctypes.c_uint64),
        ("samples_in", ctypes.c_uint64),
        ("samples_lost", ctypes.c_uint64),
        ("samples_invalid", ctypes.c_uint64),
        ("samples_late", ctypes.c_uint64),
        ("estimates_out", ctypes.c_uint64),
        ("last_sample_age_ns", ctypes.c_uint64),
        ("last_error", ctypes.c_uint8 * STATUS_TEXT_LEN),
    ]

    @staticmethod
    def type_name() -> str:
        return f"pmtemp::DriveStatus.v{LAYOUT_VERSION}"


assert ctypes.sizeof(TemperatureEstimate) == 104
assert ctypes.sizeof(DriveStatus) == 168

STATES = {0: "Waiting", 1: "Running", 2: "Stale", 3: "Fault"}


def monotonic_ns() -> int:
    # The estimates' time stamps are CLOCK_MONOTONIC; time.monotonic_ns() is that clock
    # on Linux.
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


def classify(e: TemperatureEstimate, now_ns: int, max_age_ns: int):
    """('fresh' | 'invalid' | 'stale', data age in ns or None): the client's rule."""
    if e.publish_timestamp_ns > now_ns or e.sample_timestamp_ns > e.publish_timestamp_ns:
        return "stale", None  # age cannot be judged: never fresh
    age = now_ns - e.sample_timestamp_ns
    if age > max_age_ns:
        return "stale", age
    if e.flags & FLAG_VALID and e.t_magnet_filtered_c == e.t_magnet_filtered_c:
        return "fresh", age
    return "invalid", age


def open_service(builder, what):
    try:
        return builder.open()
    except Exception as e:  # the bindings raise one exception class per open error
        name = type(e).__name__ + " " + str(e)
        if "DoesNotExist" in name:
            return None
        sys.stderr.write(
            f"{what} exists but refuses this consumer ({name}); see docs/INTEGRATION.md "
            "'Errors' (settings asked larger than the daemon's, another layout version, "
            "or no permission)\n"
        )
        sys.exit(2)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--namespace", default="pmtemp")
    ap.add_argument("--drive", type=int, default=0)
    ap.add_argument("--count", type=int, default=20)
    ap.add_argument("--max-age-ms", type=float, default=100.0)
    ap.add_argument("--timeout-s", type=float, default=10.0)
    ap.add_argument(
        "--fresh",
        action="store_true",
        help="count only fresh estimates (the first second of a stream is not VALID yet)",
    )
    args = ap.parse_args()

    # Quiet: iceoryx2 otherwise warns on stderr that no config file was loaded.
    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    node = (
        iox2.NodeBuilder.new()
        .name(iox2.NodeName.new("pmtemp-py-consumer"))
        .create(iox2.ServiceType.Ipc)
    )
    base = f"{args.namespace}/drive-{args.drive}"
    deadline = time.monotonic() + args.timeout_s
    estimates = status = events = None
    while estimates is None or events is None or status is None:
        # Open only, with settings no larger than the daemon's (INTEGRATION.md, Service
        # settings). Absent services: the daemon is not up yet; wait for it.
        estimates = estimates or open_service(
            node.service_builder(iox2.ServiceName.new(base + "/estimates"))
            # Slices: each holds what one wake-up of the daemon produced, newest last.
            .publish_subscribe(iox2.Slice[TemperatureEstimate])
            .history_size(1)
            .enable_safe_overflow(True),
            base + "/estimates",
        )
        events = events or open_service(
            node.service_builder(iox2.ServiceName.new(base + "/estimates/events")).event(),
            base + "/estimates/events",
        )
        status = status or open_service(
            node.service_builder(iox2.ServiceName.new(base + "/status"))
            .publish_subscribe(DriveStatus)
            .history_size(1)
            .enable_safe_overflow(True),
            base + "/status",
        )
        if time.monotonic() > deadline:
            sys.stderr.write(f"no pmtemp daemon serves {base} (services absent)\n")
            return 1
        if estimates is None or events is None or status is None:
            time.sleep(0.1)

    sub = estimates.subscriber_builder().buffer_size(4).create()
    status_sub = status.subscriber_builder().buffer_size(2).create()
    listener = events.listener_builder().create()
    max_age_ns = int(args.max_age_ms * 1e6)
    seen = 0
    statuses = 0
    while seen < args.count or statuses == 0:
        if time.monotonic() > deadline:
            sys.stderr.write(
                f"only {seen} of {args.count} estimates and {statuses} status within "
                "the timeout\n"
            )
            return 1
        # Event-driven: sleep until the daemon notifies (at most 100 ms).
        listener.timed_wait(iox2.Duration.from_millis(100))
        newest = None
        while True:
            sample = sub.receive()
            if sample is None:
                break
            # The element count is the header's: `payload().number_of_elements` is the
            # byte count in the 0.10 Python bindings (eclipse-iceoryx/iceoryx2#1533).
            n = sample.header.number_of_elements
            # Copy out before the sample is released: the slice points into shared memory.
            e = TemperatureEstimate.from_buffer_copy(sample.payload()[n - 1]) if n else None
            sample.delete()
            if e is not None and e.drive_id == args.drive:
                newest = e
        if newest is not None and seen < args.count:
            kind, age = classify(newest, monotonic_ns(), max_age_ns)
            if kind == "fresh" or not args.fresh:
                seen += 1
            print(
                f"ESTIMATE drive={newest.drive_id} seq={newest.sequence} "
                f"sample_seq={newest.sample_sequence} kind={kind} "
                f"t_c={newest.t_magnet_filtered_c!r} sigma_c={newest.uncertainty_c!r} "
                f"flags={newest.flags:#06x} "
                f"age_ms={'unknown' if age is None else f'{age / 1e6:.1f}'}",
                flush=True,
            )
        s = status_sub.receive()
        if s is not None:
            statuses += 1
            st = DriveStatus.from_buffer_copy(s.payload().contents)
            s.delete()
            text = bytes(st.last_error).split(b"\0", 1)[0].decode("utf-8", "replace")
            print(
                f"STATUS drive={st.drive_id} state={STATES.get(st.state, st.state)} "
                f"samples_in={st.samples_in} estimates_out={st.estimates_out} "
                f"last_error={text!r}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
