/*
 * pmtemp client: magnet temperature estimates for protection software, in C.
 *
 * Link with libpmtemp_client.so (cargo build -p pmtemp-client --release ->
 * target/release/libpmtemp_client.so). See client/README.md for the freshness rules.
 *
 *   pmtemp_client *c = NULL;
 *   char err[256];
 *   if (pmtemp_client_connect(0, NULL, 100000000, &c, err, sizeof err) != PMTEMP_OK) {
 *       fprintf(stderr, "%s\n", err);
 *       return 1;
 *   }
 *   pmtemp_reading r;
 *   if (pmtemp_client_wait_next(c, 20000000, &r) == PMTEMP_FRESH)
 *       use(r.estimate.t_magnet_filtered_c);
 *   else
 *       fail_safe();
 *   pmtemp_client_free(c);
 *
 * A handle is single-threaded: use it only from the thread that created it.
 * No function ever unwinds into C; a caught Rust panic returns PMTEMP_ERR_PANIC.
 */
#ifndef PMTEMP_CLIENT_H
#define PMTEMP_CLIENT_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Message layout version this header describes (pmtemp_shared::LAYOUT_VERSION). */
#define PMTEMP_LAYOUT_VERSION 1u
#define PMTEMP_MAX_TABLES 4

/* Reading kinds: pmtemp_reading.kind and the non-negative returns of _latest/_wait_next. */
#define PMTEMP_FRESH 0        /* young, valid: use estimate.t_magnet_filtered_c */
#define PMTEMP_INVALID 1      /* young, but flags say it may not be used */
#define PMTEMP_STALE 2        /* data older than max_age (or none yet from a present estimator) */
#define PMTEMP_NO_ESTIMATOR 3 /* no estimator publishes for this drive */

/* Status codes. */
#define PMTEMP_OK 0
#define PMTEMP_ERR_NULL (-1)
#define PMTEMP_ERR_ARGUMENT (-2)
#define PMTEMP_ERR_CONNECT (-3)
#define PMTEMP_ERR_INCOMPATIBLE (-4)
#define PMTEMP_ERR_PERMISSION (-5)
/* The iceoryx2 registry directories (root, services, nodes) belong to another user than
 * this one or root, or are writable by group/others: whoever controls them could plant
 * fake estimates. The message names the directory, its owner uid and mode, and the fix. */
#define PMTEMP_ERR_UNSAFE_REGISTRY (-6)
#define PMTEMP_ERR_PANIC (-99)

#define PMTEMP_AGE_UNKNOWN UINT64_MAX

/* Bits of pmtemp_estimate.flags. */
#define PMTEMP_FLAG_VALID (1u << 0)
#define PMTEMP_FLAG_LOW_SPEED (1u << 1)
#define PMTEMP_FLAG_TRANSIENT (1u << 2)
#define PMTEMP_FLAG_OUT_OF_RANGE (1u << 3)
#define PMTEMP_FLAG_BAD_INPUT (1u << 4)
#define PMTEMP_FLAG_STALE_INPUT (1u << 5)
#define PMTEMP_FLAG_SETTLING (1u << 6)
#define PMTEMP_FLAG_OUT_OF_ORDER (1u << 7)

/* Same layout as pmtemp_shared::TemperatureEstimate (104 bytes). Times: CLOCK_MONOTONIC ns. */
typedef struct pmtemp_estimate {
    uint32_t drive_id;
    uint32_t flags;
    uint64_t sequence;
    uint64_t sample_sequence;
    uint64_t sample_timestamp_ns;
    uint64_t publish_timestamp_ns;
    double t_magnet_filtered_c;
    double t_magnet_raw_c;
    double t_magnet_per_table_c[PMTEMP_MAX_TABLES];
    double uncertainty_c;
    uint8_t table_count;
    uint8_t table_in_use;
    uint8_t selection_mode; /* 0 nearest, 1 blend */
    uint8_t parameter_set;
    uint8_t reserved[4];
} pmtemp_estimate;

typedef struct pmtemp_reading {
    int32_t kind;          /* PMTEMP_FRESH .. PMTEMP_NO_ESTIMATOR */
    uint32_t has_estimate; /* 1 when estimate holds data (fresh or not), else 0 */
    uint64_t age_ns;       /* age of its data (now - sample_timestamp_ns), or PMTEMP_AGE_UNKNOWN */
    pmtemp_estimate estimate;
} pmtemp_reading;

#if defined(__STDC_VERSION__) && __STDC_VERSION__ >= 201112L
_Static_assert(sizeof(pmtemp_estimate) == 104, "pmtemp_estimate layout");
_Static_assert(offsetof(pmtemp_estimate, t_magnet_filtered_c) == 40, "pmtemp_estimate layout");
_Static_assert(offsetof(pmtemp_estimate, table_count) == 96, "pmtemp_estimate layout");
_Static_assert(sizeof(pmtemp_reading) == 120, "pmtemp_reading layout");
#endif

typedef struct pmtemp_client pmtemp_client;

/* Connects to drive `drive_id` in `namespace_` (NULL: "pmtemp"). Succeeds even when no
 * daemon runs yet (readings are then PMTEMP_NO_ESTIMATOR). An estimate older than
 * `max_age_ns` (> 0) is PMTEMP_STALE. On error returns a negative code and writes a
 * message into `error_buf` (may be NULL). */
int32_t pmtemp_client_connect(uint32_t drive_id, const char *namespace_, uint64_t max_age_ns,
                              pmtemp_client **out, char *error_buf, size_t error_len);

/* Newest reading, never blocks. Returns its kind (>= 0) or a negative error code. */
int32_t pmtemp_client_latest(pmtemp_client *client, pmtemp_reading *out);

/* Waits up to `timeout_ns` (event-driven, no busy loop) for an estimate not returned
 * before, then behaves like pmtemp_client_latest. */
int32_t pmtemp_client_wait_next(pmtemp_client *client, uint64_t timeout_ns, pmtemp_reading *out);

/* Releases the handle (NULL is ignored). */
void pmtemp_client_free(pmtemp_client *client);

/* The library's layout version and sizeof(pmtemp_reading): compare with this header. */
uint32_t pmtemp_client_layout_version(void);
size_t pmtemp_client_reading_size(void);

#ifdef __cplusplus
}
#endif

#endif /* PMTEMP_CLIENT_H */
