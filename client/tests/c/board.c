/* A C protection task under an account of its own, reading the consumer group's board:
 * usage `board NAMESPACE COUNT`. Prints one line per new fresh estimate of drive 0, values
 * as %.17g (exact), so that tests/tests/consumer_group.rs can compare them with what the
 * daemon published:
 *   EST seq=S sample_seq=Q kind=K flags=F t_c=T sigma_c=U
 * then `STATUS state=… samples_in=…` of a status that has seen samples; exit 0. `ERROR <code> <message>` and exit 2 when the
 * board cannot be opened; exit 3 when COUNT fresh estimates do not arrive in 20 s. */
#define _POSIX_C_SOURCE 199309L /* nanosleep under -std=c11 */
#include "pmtemp_client.h"

#include <stdio.h>
#include <stdlib.h>
#include <time.h>

int main(int argc, char **argv) {
    if (argc != 3) {
        fprintf(stderr, "usage: board NAMESPACE COUNT\n");
        return 2;
    }
    long count = strtol(argv[2], NULL, 10);
    pmtemp_board *b = NULL;
    char err[512];
    /* A loaded 2-core test machine: judge values, not latency. */
    int32_t rc = pmtemp_board_open(0, argv[1], 500000000u, &b, err, sizeof err);
    if (rc != PMTEMP_OK) {
        printf("ERROR %d %s\n", rc, err);
        return 2;
    }
    uint64_t last_seq = UINT64_MAX;
    long seen = 0;
    struct timespec pause = {0, 1000000};
    for (int i = 0; i < 20000 && seen < count; i++) {
        pmtemp_reading r;
        rc = pmtemp_board_latest(b, &r);
        if (rc < 0) {
            printf("ERROR %d latest\n", rc);
            return 4;
        }
        if (rc == PMTEMP_FRESH && r.estimate.sequence != last_seq) {
            last_seq = r.estimate.sequence;
            seen++;
            printf("EST seq=%llu sample_seq=%llu kind=%d flags=%u t_c=%.17g sigma_c=%.17g\n",
                   (unsigned long long)r.estimate.sequence,
                   (unsigned long long)r.estimate.sample_sequence, r.kind, r.estimate.flags,
                   r.estimate.t_magnet_filtered_c, r.estimate.uncertainty_c);
        }
        nanosleep(&pause, NULL);
    }
    if (seen < count) {
        printf("TIMEOUT after %ld fresh estimates\n", seen);
        return 3;
    }
    /* The first status can be the one from before the first sample: wait for one that has
     * seen samples. */
    pmtemp_drive_status st;
    for (int i = 0; i < 20000; i++) {
        if (pmtemp_board_status(b, &st) == 1 && st.samples_in > 0) {
            printf("STATUS state=%u samples_in=%llu\n", st.state,
                   (unsigned long long)st.samples_in);
            pmtemp_board_free(b);
            return 0;
        }
        nanosleep(&pause, NULL);
    }
    printf("TIMEOUT waiting for a status with samples\n");
    return 3;
}
