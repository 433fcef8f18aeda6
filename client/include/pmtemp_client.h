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
#define PMTEMP_LAYOUT_VERSION 2u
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
/* The daemon's services carry another message layout (LAYOUT_VERSION in the iceoryx2 type
 * names): daemon and client are of different releases. PMTEMP_ERR_INCOMPATIBLE is then
 * left for other service settings (e.g. a service another program created). */
#define PMTEMP_ERR_LAYOUT (-7)
/* Every subscriber (or listener) slot of the drive's services is taken (the consumer
 * limit of the daemon's [limits] clients): refused at once, the message names the nodes
 * holding the slots. pmtemp_client_last_error keeps returning it while a reconnection is
 * refused for the same reason; the client retries cheaply and gets in when a slot frees. */
#define PMTEMP_ERR_PORT_LIMIT (-8)
/* No consumer-group board for the namespace (pmtemp_board_open): no daemon, or one without
 * [consumer_group]. */
#define PMTEMP_ERR_NO_BOARD (-9)
#define PMTEMP_ERR_PANIC (-99)

/* pmtemp_client_config.iceoryx2_log_level: iceoryx2's own console log level (process-wide;
 * IOX2_LOG_LEVEL in the environment wins when set). */
#define PMTEMP_LOG_TRACE 0
#define PMTEMP_LOG_DEBUG 1
#define PMTEMP_LOG_INFO 2
#define PMTEMP_LOG_WARN 3
#define PMTEMP_LOG_ERROR 4 /* default: a normal connect prints nothing */
#define PMTEMP_LOG_FATAL 5
#define PMTEMP_LOG_UNCHANGED (-1) /* leave iceoryx2's level as the host program set it */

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
/* The thermal model carried the value (standstill, low speed, a transient, a gap); may
 * be VALID while uncertainty_c stays within the estimator's limit. */
#define PMTEMP_FLAG_PREDICTED (1u << 8)
/* The voltage model's latest measurements disagree with the estimate beyond three sigma
 * (a jump across a gap, a remapped signal, tables that do not fit the motor); never set
 * together with VALID. A lasting disagreement re-seeds the estimator from them. */
#define PMTEMP_FLAG_INCONSISTENT (1u << 9)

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

/* Every setting of the Rust ClientConfig. Fill with pmtemp_client_config_default, then
 * change what you need. Strings are copied by pmtemp_client_connect_with. */
typedef struct pmtemp_client_config {
    const char *namespace_;           /* NULL: "pmtemp" */
    const char *iceoryx2_config_file; /* the daemon's iceoryx2 TOML file; NULL: iceoryx2's lookup */
    uint64_t max_age_ns;              /* > 0; default 100 ms */
    uint64_t retry_interval_ns;       /* > 0; reopen absent services this often; default 100 ms */
    int32_t iceoryx2_log_level;       /* PMTEMP_LOG_*; default PMTEMP_LOG_ERROR */
    uint32_t options;                 /* PMTEMP_OPT_* bits; default 0, unknown bits refused */
} pmtemp_client_config;

/* pmtemp_client_config.options: latest/wait_next/status never do connection work (opening
 * services and building ports, a few milliseconds once per daemon start); call
 * pmtemp_client_maintain outside the time-critical path instead. */
#define PMTEMP_OPT_EXPLICIT_RECONNECT 1u

#if defined(__STDC_VERSION__) && __STDC_VERSION__ >= 201112L
_Static_assert(sizeof(pmtemp_client_config) == 40, "pmtemp_client_config layout");
#endif

/* Defaults into *out. Returns PMTEMP_OK or PMTEMP_ERR_NULL. */
int32_t pmtemp_client_config_default(pmtemp_client_config *out);

/* pmtemp_client_connect with every setting. */
int32_t pmtemp_client_connect_with(uint32_t drive_id, const pmtemp_client_config *config,
                                   pmtemp_client **out, char *error_buf, size_t error_len);

/* Newest reading, never blocks. Returns its kind (>= 0) or a negative error code. */
int32_t pmtemp_client_latest(pmtemp_client *client, pmtemp_reading *out);

/* Waits up to `timeout_ns` (event-driven, no busy loop) for an estimate not returned
 * before, then behaves like pmtemp_client_latest. */
int32_t pmtemp_client_wait_next(pmtemp_client *client, uint64_t timeout_ns, pmtemp_reading *out);

/* DriveStatus.state */
#define PMTEMP_DRIVE_WAITING 0 /* no sample yet */
#define PMTEMP_DRIVE_RUNNING 1
#define PMTEMP_DRIVE_STALE 2 /* no sample within the daemon's staleness timeout */
#define PMTEMP_DRIVE_FAULT 3 /* two producers interleave; last_error names them */
#define PMTEMP_STATUS_TEXT_LEN 96

/* Same layout as pmtemp_shared::DriveStatus (168 bytes), published every status period. */
typedef struct pmtemp_drive_status {
    uint32_t drive_id;
    uint8_t state; /* PMTEMP_DRIVE_* */
    uint8_t table_in_use;
    uint8_t reserved[2];
    uint64_t publish_timestamp_ns; /* CLOCK_MONOTONIC */
    uint64_t uptime_ns;
    uint64_t samples_in;
    uint64_t samples_lost;
    uint64_t samples_invalid;
    uint64_t samples_late;
    uint64_t estimates_out;
    uint64_t last_sample_age_ns; /* UINT64_MAX before the first sample */
    char last_error[PMTEMP_STATUS_TEXT_LEN]; /* UTF-8, NUL padded (not terminated when full) */
} pmtemp_drive_status;

#if defined(__STDC_VERSION__) && __STDC_VERSION__ >= 201112L
_Static_assert(sizeof(pmtemp_drive_status) == 168, "pmtemp_drive_status layout");
_Static_assert(offsetof(pmtemp_drive_status, last_error) == 72, "pmtemp_drive_status layout");
#endif

/* Newest drive status (kept across reconnections), never blocks: returns 1 and fills *out,
 * 0 when none was received yet (*out untouched), or a negative code. */
int32_t pmtemp_client_status(pmtemp_client *client, pmtemp_drive_status *out);

/* The connection work latest/wait_next/status otherwise do once per retry interval, now
 * (reopen, subscribe when a slot freed, clean up after a dead daemon); nothing while
 * estimates arrive. For PMTEMP_OPT_EXPLICIT_RECONNECT clients: call it regularly outside
 * the time-critical path. Returns PMTEMP_OK or a negative code. */
int32_t pmtemp_client_maintain(pmtemp_client *client);

/* Why the last attempt to reopen the services was refused: returns its PMTEMP_ERR_* code
 * and writes the message to buf (may be NULL), or PMTEMP_OK and "". */
int32_t pmtemp_client_last_error(const pmtemp_client *client, char *buf, size_t len);

/* Releases the handle (NULL is ignored). */
void pmtemp_client_free(pmtemp_client *client);

/* The consumer group's board: for protection software of another user than the daemon's,
 * member of the daemon's [consumer_group] (iceoryx2 serves the daemon's user only). The
 * newest estimate and status of each drive, same freshness rule, no wake-ups: poll it. */
typedef struct pmtemp_board pmtemp_board;

/* Opens drive_id's slot of the board of `namespace_` (NULL: "pmtemp"); estimates whose
 * data is older than max_age_ns are stale. Returns PMTEMP_OK and *out, or
 * PMTEMP_ERR_NO_BOARD, PMTEMP_ERR_PERMISSION (not in the group; the message names it),
 * PMTEMP_ERR_ARGUMENT, PMTEMP_ERR_INCOMPATIBLE, with a message in error_buf (may be NULL). */
int32_t pmtemp_board_open(uint32_t drive_id, const char *namespace_, uint64_t max_age_ns,
                          pmtemp_board **out, char *error_buf, size_t error_len);

/* Newest reading from the board, never blocks: its kind (>= 0) or a negative code. */
int32_t pmtemp_board_latest(pmtemp_board *board, pmtemp_reading *out);

/* Newest status on the board: 1 and *out, 0 when none yet, or a negative code. */
int32_t pmtemp_board_status(const pmtemp_board *board, pmtemp_drive_status *out);

/* Releases the handle (NULL is ignored). */
void pmtemp_board_free(pmtemp_board *board);

/* The library's layout version and struct sizes: compare with this header. */
uint32_t pmtemp_client_layout_version(void);
size_t pmtemp_client_reading_size(void);
size_t pmtemp_client_config_size(void);
size_t pmtemp_client_status_size(void);

/* ---- Protection helper (pure logic, no IPC; a handle may be used from any thread, one
 * at a time). Same rules as the Rust `pmtemp_client::protection` (client/README.md):
 * the thresholds are compared with t_magnet_filtered_c + uncertainty_margin_sigmas *
 * uncertainty_c; fail-safe when the reading is not fresh (stale, invalid, no
 * estimator), or uncertainty_c > max_uncertainty_c. A VALID estimate flagged TRANSIENT,
 * LOW_SPEED or PREDICTED is used. */

#define PMTEMP_LEVEL_NORMAL 0
#define PMTEMP_LEVEL_WARN 1
#define PMTEMP_LEVEL_DERATE 2
#define PMTEMP_LEVEL_TRIP 3
#define PMTEMP_LEVEL_FAIL_SAFE 4 /* temperature unknown */

#define PMTEMP_FAIL_SAFE_TRIP 0      /* factor 0 */
#define PMTEMP_FAIL_SAFE_DERATE 1    /* factor min(fail_safe_derate_factor, last fresh factor) */
#define PMTEMP_FAIL_SAFE_HOLD_LAST 2 /* last fresh factor for fail_safe_max_hold_ns, then 0 */

#define PMTEMP_REASON_NONE 0 /* no transition */
#define PMTEMP_REASON_RISING 1
#define PMTEMP_REASON_FALLING 2
#define PMTEMP_REASON_STALE 3
#define PMTEMP_REASON_INVALID 4
#define PMTEMP_REASON_NO_ESTIMATOR 5
#define PMTEMP_REASON_RECOVERED 6
#define PMTEMP_REASON_HOLD_EXPIRED 7
#define PMTEMP_REASON_UNCERTAINTY_TOO_LARGE 8

#define PMTEMP_DEFAULT_UNCERTAINTY_MARGIN_SIGMAS 2.0
#define PMTEMP_DEFAULT_MAX_UNCERTAINTY_C 5.0
#define PMTEMP_REASON_TEXT_LEN 96

/* Fill with pmtemp_protection_config_default, then set the thresholds (NaN by default,
 * which pmtemp_protection_new refuses). */
typedef struct pmtemp_protection_config {
    double warn_c;
    double derate_c;   /* warn_c <= derate_c < trip_c */
    double trip_c;
    double hysteresis_c;      /* >= 0; default 0 */
    double min_derate_factor; /* factor at trip_c, 0..1; default 0 */
    int32_t fail_safe;        /* PMTEMP_FAIL_SAFE_*; default PMTEMP_FAIL_SAFE_TRIP */
    uint32_t reserved;
    double fail_safe_derate_factor; /* PMTEMP_FAIL_SAFE_DERATE: 0..1 */
    uint64_t fail_safe_max_hold_ns; /* PMTEMP_FAIL_SAFE_HOLD_LAST */
    double uncertainty_margin_sigmas; /* >= 0; default 2 (0: the estimate alone) */
    double max_uncertainty_c;         /* > 0, one sigma; default 5 degC */
} pmtemp_protection_config;

typedef struct pmtemp_decision {
    int32_t level;           /* PMTEMP_LEVEL_* */
    int32_t from_level;      /* level before this update (== level without a transition) */
    uint32_t has_transition; /* 1 when the level changed, on the first update, or a hold expired */
    int32_t reason;          /* PMTEMP_REASON_* of the transition */
    double derate_factor;    /* multiply the torque limit by this; 0 means stop */
    double t_c;              /* estimate used; NaN when fail-safe */
    double uncertainty_c;    /* its one sigma; NaN when fail-safe */
    double t_upper_c;        /* t_c + margin * uncertainty_c: what the thresholds see */
    char reason_text[PMTEMP_REASON_TEXT_LEN]; /* e.g. "UncertaintyTooLarge uncertainty_c=7.31
                                                 limit_c=5.00"; "" without a transition */
} pmtemp_decision;

#if defined(__STDC_VERSION__) && __STDC_VERSION__ >= 201112L
_Static_assert(sizeof(pmtemp_protection_config) == 80, "pmtemp_protection_config layout");
_Static_assert(offsetof(pmtemp_protection_config, max_uncertainty_c) == 72,
               "pmtemp_protection_config layout");
_Static_assert(sizeof(pmtemp_decision) == 144, "pmtemp_decision layout");
_Static_assert(offsetof(pmtemp_decision, reason_text) == 48, "pmtemp_decision layout");
#endif

typedef struct pmtemp_protection pmtemp_protection;

/* Defaults into *out (thresholds NaN). Returns PMTEMP_OK or PMTEMP_ERR_NULL. */
int32_t pmtemp_protection_config_default(pmtemp_protection_config *out);

/* Creates a protection state machine (starts fail-safe). A bad configuration returns
 * PMTEMP_ERR_ARGUMENT and a message naming the field in error_buf (may be NULL). */
int32_t pmtemp_protection_new(const pmtemp_protection_config *config, pmtemp_protection **out,
                              char *error_buf, size_t error_len);

/* Feeds a reading from pmtemp_client_latest/_wait_next; fills *out and returns the level
 * (>= 0) or a negative code. Never allocates. _update_at takes the CLOCK_MONOTONIC time
 * in ns (only PMTEMP_FAIL_SAFE_HOLD_LAST uses it). */
int32_t pmtemp_protection_update(pmtemp_protection *protection, const pmtemp_reading *reading,
                                 pmtemp_decision *out);
int32_t pmtemp_protection_update_at(pmtemp_protection *protection, const pmtemp_reading *reading,
                                    uint64_t now_ns, pmtemp_decision *out);

/* Releases the handle (NULL is ignored). */
void pmtemp_protection_free(pmtemp_protection *protection);

/* sizeof as the library sees them: compare with this header. */
size_t pmtemp_protection_config_size(void);
size_t pmtemp_protection_decision_size(void);

#ifdef __cplusplus
}
#endif

#endif /* PMTEMP_CLIENT_H */
