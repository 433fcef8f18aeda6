/* The protection helper through pmtemp_client.h, the same cases as the Rust unit tests in
 * client/src/protection.rs (same configuration: warn 100, derate 120, trip 140 degC,
 * hysteresis 5, min factor 0.2), so C users get the same levels, hysteresis, trip latch,
 * fail-safe actions and uncertainty margin. Prints "N passed, M failed"; exit 0 only when
 * every check passed. Run by client/tests/ffi.rs. */
#include "pmtemp_client.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

static int passed, failed;

#define CHECK(cond)                                                                        \
    do {                                                                                   \
        if (cond) {                                                                        \
            passed++;                                                                      \
        } else {                                                                           \
            failed++;                                                                      \
            printf("FAILED %s:%d: %s\n", __FILE__, __LINE__, #cond);                     \
        }                                                                                  \
    } while (0)

#define MS 1000000ull

static pmtemp_protection_config cfg(int32_t fail_safe, double factor, uint64_t hold_ns) {
    pmtemp_protection_config c;
    pmtemp_protection_config_default(&c);
    c.warn_c = 100.0;
    c.derate_c = 120.0;
    c.trip_c = 140.0;
    c.hysteresis_c = 5.0;
    c.min_derate_factor = 0.2;
    c.fail_safe = fail_safe;
    c.fail_safe_derate_factor = factor;
    c.fail_safe_max_hold_ns = hold_ns;
    return c;
}

static pmtemp_protection *make(const pmtemp_protection_config *c) {
    pmtemp_protection *p = NULL;
    char err[256];
    if (pmtemp_protection_new(c, &p, err, sizeof err) != PMTEMP_OK) {
        printf("FAILED pmtemp_protection_new: %s\n", err);
        failed++;
        return NULL;
    }
    return p;
}

static pmtemp_reading fresh_with(double t_c, double sigma_c, uint32_t extra_flags) {
    pmtemp_reading r;
    memset(&r, 0, sizeof r);
    r.kind = PMTEMP_FRESH;
    r.has_estimate = 1;
    r.age_ns = 1 * MS;
    r.estimate.flags = PMTEMP_FLAG_VALID | extra_flags;
    r.estimate.t_magnet_filtered_c = t_c;
    r.estimate.uncertainty_c = sigma_c;
    return r;
}

static pmtemp_reading fresh(double t_c) { return fresh_with(t_c, 0.0, 0); }

static pmtemp_reading stale(void) {
    pmtemp_reading r;
    memset(&r, 0, sizeof r);
    r.kind = PMTEMP_STALE;
    r.age_ns = 250 * MS;
    return r;
}

static pmtemp_reading invalid(void) {
    pmtemp_reading r = fresh(90.0);
    r.kind = PMTEMP_INVALID;
    r.estimate.flags = PMTEMP_FLAG_LOW_SPEED;
    return r;
}

static pmtemp_reading no_estimator(void) {
    pmtemp_reading r;
    memset(&r, 0, sizeof r);
    r.kind = PMTEMP_NO_ESTIMATOR;
    r.age_ns = PMTEMP_AGE_UNKNOWN;
    return r;
}

static pmtemp_decision up(pmtemp_protection *p, pmtemp_reading r, uint64_t now_ns) {
    pmtemp_decision d;
    int32_t rc = pmtemp_protection_update_at(p, &r, now_ns, &d);
    CHECK(rc == d.level);
    return d;
}

static int near(double a, double b) { return fabs(a - b) < 1e-12; }

static void config_errors_name_the_field(void) {
    char err[256];
    pmtemp_protection *p = NULL;
    pmtemp_protection_config c = cfg(PMTEMP_FAIL_SAFE_TRIP, 0, 0);
    c.derate_c = NAN;
    CHECK(pmtemp_protection_new(&c, &p, err, sizeof err) == PMTEMP_ERR_ARGUMENT);
    CHECK(strstr(err, "derate_c") != NULL);
    c = cfg(PMTEMP_FAIL_SAFE_TRIP, 0, 0);
    c.hysteresis_c = -1.0;
    CHECK(pmtemp_protection_new(&c, &p, err, sizeof err) == PMTEMP_ERR_ARGUMENT);
    CHECK(strstr(err, "hysteresis") != NULL);
    c = cfg(PMTEMP_FAIL_SAFE_TRIP, 0, 0);
    c.min_derate_factor = 1.5;
    CHECK(pmtemp_protection_new(&c, &p, err, sizeof err) == PMTEMP_ERR_ARGUMENT);
    CHECK(strstr(err, "min_derate_factor") != NULL);
    c = cfg(PMTEMP_FAIL_SAFE_DERATE, -0.1, 0);
    CHECK(pmtemp_protection_new(&c, &p, err, sizeof err) == PMTEMP_ERR_ARGUMENT);
    CHECK(strstr(err, "fail_safe") != NULL);
    c = cfg(PMTEMP_FAIL_SAFE_TRIP, 0, 0);
    c.max_uncertainty_c = 0.0;
    CHECK(pmtemp_protection_new(&c, &p, err, sizeof err) == PMTEMP_ERR_ARGUMENT);
    CHECK(strstr(err, "max_uncertainty_c") != NULL);
    c = cfg(PMTEMP_FAIL_SAFE_TRIP, 0, 0);
    c.warn_c = c.derate_c; /* allowed */
    p = make(&c);
    CHECK(p != NULL);
    pmtemp_protection_free(p);
}

static void levels_rise_at_thresholds_with_reasons(void) {
    pmtemp_protection_config c = cfg(PMTEMP_FAIL_SAFE_TRIP, 0, 0);
    c.uncertainty_margin_sigmas = 0.0;
    pmtemp_protection *p = make(&c);
    pmtemp_decision d = up(p, fresh(50.0), 0);
    CHECK(d.level == PMTEMP_LEVEL_NORMAL && d.from_level == PMTEMP_LEVEL_FAIL_SAFE);
    CHECK(d.has_transition == 1 && d.reason == PMTEMP_REASON_RECOVERED);
    CHECK(up(p, fresh(99.9), 0).has_transition == 0);
    d = up(p, fresh(100.0), 0);
    CHECK(d.level == PMTEMP_LEVEL_WARN && d.reason == PMTEMP_REASON_RISING);
    CHECK(strcmp(d.reason_text, "Rising threshold_c=100.00") == 0);
    CHECK(d.derate_factor == 1.0);
    d = up(p, fresh(130.0), 0);
    CHECK(d.level == PMTEMP_LEVEL_DERATE && near(d.derate_factor, 0.6));
    d = up(p, fresh(140.0), 0);
    CHECK(d.level == PMTEMP_LEVEL_TRIP && d.derate_factor == 0.0);
    pmtemp_protection_free(p);
}

static void trip_latches_until_below_trip_minus_hysteresis(void) {
    pmtemp_protection_config c = cfg(PMTEMP_FAIL_SAFE_DERATE, 0.5, 0);
    c.uncertainty_margin_sigmas = 0.0;
    pmtemp_protection *p = make(&c);
    CHECK(up(p, fresh(141.0), 0).level == PMTEMP_LEVEL_TRIP);
    const double temps[] = {139.0, 136.0, 135.0};
    for (int i = 0; i < 3; i++) {
        pmtemp_decision d = up(p, fresh(temps[i]), 0);
        CHECK(d.level == PMTEMP_LEVEL_TRIP && d.derate_factor == 0.0);
    }
    /* Not fresh: fail-safe must not relax the trip to its derate factor. */
    pmtemp_decision d = up(p, stale(), 0);
    CHECK(d.level == PMTEMP_LEVEL_FAIL_SAFE && d.derate_factor == 0.0);
    CHECK(d.reason == PMTEMP_REASON_STALE);
    d = up(p, invalid(), 0);
    CHECK(d.derate_factor == 0.0 && d.has_transition == 0);
    d = up(p, no_estimator(), 0);
    CHECK(d.derate_factor == 0.0 && d.has_transition == 0);
    d = up(p, fresh(136.0), 0);
    CHECK(d.level == PMTEMP_LEVEL_TRIP && d.derate_factor == 0.0);
    CHECK(d.reason == PMTEMP_REASON_RECOVERED);
    d = up(p, fresh(134.9), 0);
    CHECK(d.level == PMTEMP_LEVEL_DERATE && d.reason == PMTEMP_REASON_FALLING);
    CHECK(near(d.derate_factor, 1.0 - 0.8 * 14.9 / 20.0));
    pmtemp_protection_free(p);
}

static void not_fresh_goes_fail_safe_with_its_reason(void) {
    pmtemp_protection_config c = cfg(PMTEMP_FAIL_SAFE_TRIP, 0, 0);
    pmtemp_protection *p = make(&c);
    up(p, fresh(50.0), 0);
    pmtemp_decision d = up(p, stale(), 0);
    CHECK(d.level == PMTEMP_LEVEL_FAIL_SAFE && d.derate_factor == 0.0);
    CHECK(d.reason == PMTEMP_REASON_STALE);
    CHECK(isnan(d.t_c) && isnan(d.t_upper_c));
    CHECK(up(p, invalid(), 0).has_transition == 0);
    CHECK(up(p, fresh(50.0), 0).reason == PMTEMP_REASON_RECOVERED);
    CHECK(up(p, invalid(), 0).reason == PMTEMP_REASON_INVALID);
    CHECK(up(p, no_estimator(), 0).has_transition == 0);
    pmtemp_protection_free(p);
    p = make(&c);
    d = up(p, no_estimator(), 0);
    CHECK(d.has_transition == 1 && d.reason == PMTEMP_REASON_NO_ESTIMATOR);
    CHECK(up(p, no_estimator(), 0).has_transition == 0);
    pmtemp_protection_free(p);
}

static void derate_fail_safe_never_raises_the_factor(void) {
    pmtemp_protection_config c = cfg(PMTEMP_FAIL_SAFE_DERATE, 0.5, 0);
    c.uncertainty_margin_sigmas = 0.0;
    pmtemp_protection *p = make(&c);
    CHECK(up(p, no_estimator(), 0).derate_factor == 0.5);
    up(p, fresh(50.0), 0);
    CHECK(up(p, stale(), 0).derate_factor == 0.5);
    up(p, fresh(135.0), 0); /* factor 0.4 */
    CHECK(near(up(p, stale(), 0).derate_factor, 0.4));
    pmtemp_protection_free(p);
}

static void hold_last_holds_then_expires(void) {
    pmtemp_protection_config c = cfg(PMTEMP_FAIL_SAFE_HOLD_LAST, 0, 500 * MS);
    c.uncertainty_margin_sigmas = 0.0;
    pmtemp_protection *p = make(&c);
    up(p, fresh(130.0), 1000 * MS); /* factor 0.6 */
    pmtemp_decision d = up(p, invalid(), 1200 * MS);
    CHECK(d.level == PMTEMP_LEVEL_FAIL_SAFE && near(d.derate_factor, 0.6) && d.has_transition);
    d = up(p, invalid(), 1500 * MS);
    CHECK(near(d.derate_factor, 0.6) && !d.has_transition);
    d = up(p, invalid(), 1501 * MS);
    CHECK(d.derate_factor == 0.0 && d.reason == PMTEMP_REASON_HOLD_EXPIRED);
    CHECK(d.from_level == PMTEMP_LEVEL_FAIL_SAFE && d.level == PMTEMP_LEVEL_FAIL_SAFE);
    CHECK(strncmp(d.reason_text, "HoldExpired", 11) == 0);
    d = up(p, stale(), 1600 * MS);
    CHECK(!d.has_transition && d.derate_factor == 0.0);
    /* Recovery keeps the hysteresis of the level held before the gap. */
    d = up(p, fresh(118.0), 1700 * MS);
    CHECK(d.level == PMTEMP_LEVEL_DERATE && d.reason == PMTEMP_REASON_RECOVERED);
    pmtemp_protection_free(p);

    p = make(&c);
    CHECK(up(p, stale(), 0).derate_factor == 0.0); /* nothing to hold */
    pmtemp_protection_free(p);
}

static void thresholds_see_the_estimate_plus_the_margin(void) {
    pmtemp_protection_config c = cfg(PMTEMP_FAIL_SAFE_TRIP, 0, 0); /* margin 2 sigma */
    CHECK(c.uncertainty_margin_sigmas == PMTEMP_DEFAULT_UNCERTAINTY_MARGIN_SIGMAS);
    pmtemp_protection *p = make(&c);
    pmtemp_decision d = up(p, fresh_with(96.0, 2.0, 0), 0);
    CHECK(d.level == PMTEMP_LEVEL_WARN && d.t_c == 96.0 && d.t_upper_c == 100.0);
    d = up(p, fresh_with(126.0, 2.0, 0), 0); /* bound 130: factor 0.6 */
    CHECK(d.level == PMTEMP_LEVEL_DERATE && near(d.derate_factor, 0.6));
    d = up(p, fresh_with(136.0, 2.0, 0), 0);
    CHECK(d.level == PMTEMP_LEVEL_TRIP);
    pmtemp_protection_free(p);
    c.uncertainty_margin_sigmas = 0.0; /* the estimate alone */
    p = make(&c);
    d = up(p, fresh_with(96.0, 2.0, 0), 0);
    CHECK(d.level == PMTEMP_LEVEL_NORMAL && d.t_upper_c == 96.0);
    pmtemp_protection_free(p);
}

static void hysteresis_works_on_the_bound(void) {
    pmtemp_protection_config c = cfg(PMTEMP_FAIL_SAFE_TRIP, 0, 0);
    pmtemp_protection *p = make(&c);
    up(p, fresh_with(98.0, 1.0, 0), 0); /* bound 100: warn */
    /* The uncertainty shrinks: bound 96.5 > 95, still warn. */
    pmtemp_decision d = up(p, fresh_with(96.0, 0.25, 0), 0);
    CHECK(d.level == PMTEMP_LEVEL_WARN && !d.has_transition);
    d = up(p, fresh_with(94.0, 0.25, 0), 0); /* bound 94.5 < 95 */
    CHECK(d.level == PMTEMP_LEVEL_NORMAL && d.reason == PMTEMP_REASON_FALLING);
    pmtemp_protection_free(p);
}

static void uncertainty_above_the_limit_fails_safe_with_its_reason(void) {
    pmtemp_protection_config c = cfg(PMTEMP_FAIL_SAFE_TRIP, 0, 0);
    pmtemp_protection *p = make(&c);
    CHECK(up(p, fresh_with(50.0, 5.0, 0), 0).level == PMTEMP_LEVEL_NORMAL); /* at the limit */
    pmtemp_decision d = up(p, fresh_with(50.0, 7.31, 0), 0);
    CHECK(d.level == PMTEMP_LEVEL_FAIL_SAFE && d.reason == PMTEMP_REASON_UNCERTAINTY_TOO_LARGE);
    CHECK(strcmp(d.reason_text, "UncertaintyTooLarge uncertainty_c=7.31 limit_c=5.00") == 0);
    CHECK(up(p, fresh_with(50.0, NAN, 0), 0).level == PMTEMP_LEVEL_FAIL_SAFE);
    CHECK(up(p, fresh_with(50.0, INFINITY, 0), 0).level == PMTEMP_LEVEL_FAIL_SAFE);
    CHECK(up(p, fresh_with(50.0, -1.0, 0), 0).level == PMTEMP_LEVEL_FAIL_SAFE);
    pmtemp_protection_free(p);
}

static void valid_transient_low_speed_predicted_readings_do_not_fail_safe(void) {
    pmtemp_protection_config c = cfg(PMTEMP_FAIL_SAFE_TRIP, 0, 0);
    pmtemp_protection *p = make(&c);
    up(p, fresh(50.0), 0);
    const uint32_t extra[] = {PMTEMP_FLAG_TRANSIENT, PMTEMP_FLAG_LOW_SPEED, PMTEMP_FLAG_PREDICTED,
                              PMTEMP_FLAG_OUT_OF_RANGE};
    for (int i = 0; i < 4; i++) {
        pmtemp_decision d = up(p, fresh_with(50.0, 1.0, extra[i]), 0);
        CHECK(d.level == PMTEMP_LEVEL_NORMAL && !d.has_transition);
    }
    /* VALID together with BAD_INPUT / STALE_INPUT (never published) is not usable. */
    CHECK(up(p, fresh_with(50.0, 1.0, PMTEMP_FLAG_BAD_INPUT), 0).level == PMTEMP_LEVEL_FAIL_SAFE);
    CHECK(up(p, fresh(50.0), 0).level == PMTEMP_LEVEL_NORMAL);
    CHECK(up(p, fresh_with(50.0, 1.0, PMTEMP_FLAG_STALE_INPUT), 0).level ==
          PMTEMP_LEVEL_FAIL_SAFE);
    /* A fresh non-finite temperature is invalid. */
    up(p, fresh(50.0), 0);
    CHECK(up(p, fresh(NAN), 0).reason == PMTEMP_REASON_INVALID);
    pmtemp_protection_free(p);
}

int main(void) {
    if (pmtemp_protection_config_size() != sizeof(pmtemp_protection_config) ||
        pmtemp_protection_decision_size() != sizeof(pmtemp_decision)) {
        printf("protection header does not match the library\n");
        return 3;
    }
    config_errors_name_the_field();
    levels_rise_at_thresholds_with_reasons();
    trip_latches_until_below_trip_minus_hysteresis();
    not_fresh_goes_fail_safe_with_its_reason();
    derate_fail_safe_never_raises_the_factor();
    hold_last_holds_then_expires();
    thresholds_see_the_estimate_plus_the_margin();
    hysteresis_works_on_the_bound();
    uncertainty_above_the_limit_fails_safe_with_its_reason();
    valid_transient_low_speed_predicted_readings_do_not_fail_safe();
    printf("protection: %d passed, %d failed\n", passed, failed);
    return failed == 0 && passed > 0 ? 0 : 1;
}
