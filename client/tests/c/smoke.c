/* Exercises pmtemp_client.h against libpmtemp_client.so: usage `smoke NAMESPACE
 * [ICEORYX2_CONFIG_FILE]`. Prints one line per phase; exit 0 only if a fresh estimate of
 * 77 degC and a drive status arrived. Uses pmtemp_client_connect_with (every setting of
 * the Rust ClientConfig) and must print nothing on stderr (quiet by default). */
#include "pmtemp_client.h"

#include <stdio.h>

/* The protection helper on the fresh reading: warn at 75 degC is reached by 77 plus the
 * margin; prints one PROTECTION line. */
static int protect(const pmtemp_reading *r) {
    if (pmtemp_protection_config_size() != sizeof(pmtemp_protection_config) ||
        pmtemp_protection_decision_size() != sizeof(pmtemp_decision)) {
        fprintf(stderr, "protection header does not match the library\n");
        return 8;
    }
    pmtemp_protection_config cfg;
    pmtemp_protection_config_default(&cfg);
    if (cfg.uncertainty_margin_sigmas != PMTEMP_DEFAULT_UNCERTAINTY_MARGIN_SIGMAS ||
        cfg.max_uncertainty_c != PMTEMP_DEFAULT_MAX_UNCERTAINTY_C) {
        fprintf(stderr, "unexpected protection defaults\n");
        return 9;
    }
    char err[256];
    pmtemp_protection *p = NULL;
    if (pmtemp_protection_new(&cfg, &p, err, sizeof err) != PMTEMP_ERR_ARGUMENT) {
        fprintf(stderr, "thresholds left NaN were accepted\n");
        return 10;
    }
    cfg.warn_c = 75.0;
    cfg.derate_c = 90.0;
    cfg.trip_c = 100.0;
    if (pmtemp_protection_new(&cfg, &p, err, sizeof err) != PMTEMP_OK) {
        fprintf(stderr, "protection_new: %s\n", err);
        return 11;
    }
    pmtemp_decision d;
    int32_t level = pmtemp_protection_update(p, r, &d);
    printf("PROTECTION level=%d from=%d transition=%u factor=%.3f t_upper_c=%.2f reason=%s\n",
           level, d.from_level, d.has_transition, d.derate_factor, d.t_upper_c, d.reason_text);
    pmtemp_protection_free(p);
    return level == PMTEMP_LEVEL_WARN && d.reason == PMTEMP_REASON_RECOVERED ? 0 : 12;
}

int main(int argc, char **argv) {
    if (argc != 2 && argc != 3) {
        fprintf(stderr, "usage: smoke NAMESPACE [ICEORYX2_CONFIG_FILE]\n");
        return 2;
    }
    if (pmtemp_client_layout_version() != PMTEMP_LAYOUT_VERSION ||
        pmtemp_client_reading_size() != sizeof(pmtemp_reading)) {
        fprintf(stderr, "header does not match the library\n");
        return 3;
    }
    char err[256];
    pmtemp_client *c = NULL;
    if (pmtemp_client_connect(0, argv[1], 0, &c, err, sizeof err) != PMTEMP_ERR_ARGUMENT) {
        fprintf(stderr, "max_age 0 was accepted\n");
        return 4;
    }
    printf("REFUSED %s\n", err);
    if (pmtemp_client_config_size() != sizeof(pmtemp_client_config) ||
        pmtemp_client_status_size() != sizeof(pmtemp_drive_status)) {
        fprintf(stderr, "client header does not match the library\n");
        return 3;
    }
    pmtemp_client_config cfg;
    pmtemp_client_config_default(&cfg);
    if (cfg.max_age_ns != 100000000u || cfg.retry_interval_ns != 100000000u ||
        cfg.iceoryx2_log_level != PMTEMP_LOG_ERROR || cfg.namespace_ != NULL) {
        fprintf(stderr, "unexpected client defaults\n");
        return 13;
    }
    cfg.namespace_ = argv[1];
    cfg.max_age_ns = 200000000u;
    cfg.retry_interval_ns = 0;
    if (pmtemp_client_connect_with(0, &cfg, &c, err, sizeof err) != PMTEMP_ERR_ARGUMENT) {
        fprintf(stderr, "retry interval 0 was accepted\n");
        return 4;
    }
    printf("REFUSED %s\n", err);
    cfg.retry_interval_ns = 20000000u; /* the daemon may start after us: look every 20 ms */
    cfg.iceoryx2_config_file = argc > 2 ? argv[2] : NULL;
    int32_t rc = pmtemp_client_connect_with(0, &cfg, &c, err, sizeof err);
    if (rc != PMTEMP_OK) {
        fprintf(stderr, "connect: %d %s\n", rc, err);
        return 5;
    }
    if (pmtemp_client_last_error(c, err, sizeof err) != PMTEMP_OK || err[0] != 0) {
        fprintf(stderr, "unexpected last error %s\n", err);
        return 14;
    }
    pmtemp_reading r, fresh_reading;
    int fresh = 0;
    pmtemp_drive_status st;
    int have_status = 0;
    for (int i = 0; i < 500 && !(fresh && have_status); i++) {
        rc = pmtemp_client_wait_next(c, 10000000u, &r);
        if (rc < 0) {
            fprintf(stderr, "wait_next: %d\n", rc);
            return 6;
        }
        if (!fresh && rc == PMTEMP_FRESH && r.estimate.t_magnet_filtered_c == 77.0) {
            printf("FRESH t_c=%.2f flags=%u age_ns_known=%d\n", r.estimate.t_magnet_filtered_c,
                   r.estimate.flags, r.age_ns != PMTEMP_AGE_UNKNOWN);
            fresh = 1;
            fresh_reading = r;
        }
        int32_t s = pmtemp_client_status(c, &st);
        if (s < 0) {
            fprintf(stderr, "status: %d\n", s);
            return 15;
        }
        if (s == 1 && !have_status) {
            have_status = 1;
            printf("STATUS drive=%u state=%u samples_in=%llu last_error=%.*s\n", st.drive_id,
                   st.state, (unsigned long long)st.samples_in, PMTEMP_STATUS_TEXT_LEN,
                   st.last_error);
        }
    }
    pmtemp_client_free(c);
    if (!fresh || !have_status) {
        fprintf(stderr, "fresh=%d status=%d, last kind %d\n", fresh, have_status, rc);
        return 7;
    }
    return protect(&fresh_reading);
}
