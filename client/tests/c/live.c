/* A C consumer against a live `pmtemp serve`: usage `live NAMESPACE COUNT`. Prints one
 * line per new VALID estimate it reads through the header (the first second or so of a
 * stream is SETTLING), with the values as %.17g (exact),
 * so that tests/tests/c_consumer.rs can compare them with what the daemon published:
 *   EST seq=S sample_seq=Q kind=K flags=F t_c=T sigma_c=U
 * Exit 0 after COUNT estimates and one drive status that has seen samples (on a loaded
 * machine the first status can be the one from before the first sample). */
#include "pmtemp_client.h"

#include <stdio.h>
#include <stdlib.h>

int main(int argc, char **argv) {
    if (argc != 3) {
        fprintf(stderr, "usage: live NAMESPACE COUNT\n");
        return 2;
    }
    long count = strtol(argv[2], NULL, 10);
    pmtemp_client_config cfg;
    pmtemp_client_config_default(&cfg);
    cfg.namespace_ = argv[1];
    cfg.max_age_ns = 500000000u; /* a loaded 2-core test machine: judge values, not latency */
    cfg.retry_interval_ns = 20000000u;
    pmtemp_client *c = NULL;
    char err[512];
    int32_t rc = pmtemp_client_connect_with(0, &cfg, &c, err, sizeof err);
    if (rc != PMTEMP_OK) {
        fprintf(stderr, "connect: %d %s\n", rc, err);
        return 3;
    }
    uint64_t last_seq = UINT64_MAX;
    long seen = 0;
    int have_status = 0;
    for (int i = 0; i < 3000 && (seen < count || !have_status); i++) {
        pmtemp_reading r;
        rc = pmtemp_client_wait_next(c, 10000000u, &r);
        if (rc < 0) {
            fprintf(stderr, "wait_next: %d\n", rc);
            return 4;
        }
        if (r.has_estimate && (r.estimate.flags & PMTEMP_FLAG_VALID) &&
            r.estimate.sequence != last_seq && seen < count) {
            last_seq = r.estimate.sequence;
            seen++;
            printf("EST seq=%llu sample_seq=%llu kind=%d flags=%u t_c=%.17g sigma_c=%.17g\n",
                   (unsigned long long)r.estimate.sequence,
                   (unsigned long long)r.estimate.sample_sequence, r.kind, r.estimate.flags,
                   r.estimate.t_magnet_filtered_c, r.estimate.uncertainty_c);
        }
        pmtemp_drive_status st;
        if (!have_status && pmtemp_client_status(c, &st) == 1 && st.samples_in > 0) {
            have_status = 1;
            printf("STATUS state=%u samples_in=%llu\n", st.state,
                   (unsigned long long)st.samples_in);
        }
    }
    pmtemp_client_free(c);
    fflush(stdout);
    if (seen < count || !have_status) {
        fprintf(stderr, "only %ld estimates, status %d\n", seen, have_status);
        return 5;
    }
    return 0;
}
