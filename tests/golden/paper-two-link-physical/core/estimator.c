/* estimator.c: the shipped mode's estimator and supervisor after the raw sample.
 *
 * This file mirrors reference/fixed/physical/estimator.py and supervisor.py operation for
 * operation: every q_lincomb below is one backend.lincomb there, with the same terms in the
 * same order, every q_div one backend.divide, so that the firmware and the Python model agree
 * to the bit. Q formats are the F_EST_* macros of estimator.h; each constant's comment gives
 * its fraction bits.
 */
#include "estimator.h"

#include "qmath.h"

/* a single word x with f fraction bits, and the exact product a * b (negated: _NEG) */
#define T1(x, f) ((q_term){ (x), 1, (f), 0 })
#define T1_NEG(x, f) ((q_term){ (x), 1, (f), 1 })
#define T2(a, fa, b, fb) ((q_term){ (a), (b), (fa) + (fb), 0 })
#define T2_NEG(a, fa, b, fb) ((q_term){ (a), (b), (fa) + (fb), 1 })

#define MEASURED_RUN 3          /* measured samples before the filters restart */
#define WARMUP 8                /* filtered samples before the estimate learns */
#define COST_TOP_BIT 30         /* the larger cost word lies in [2^29, 2^30] */
#define COST_FRAC_MAX 62        /* the costs' fraction when both are 0 */
#define ROW_ENTRIES_MAX 3        /* structural entries of one row: payload and 1 or 2 */

/* ---- constants (fraction bits in each comment) ---------------------------------------- */

/* the filter recursion y_k = 2a y_{k-1} - a^2 y_{k-2} + g x_k: 2a, -a^2, frac 30 */
#define TWO_POLE 1848356305
#define MINUS_POLE_SQUARED -795447508
#define F_FILTER_COEFF 30
/* input gains (1 - a)^2 W_ii of the residual channels, frac 31 */
static const int32_t RESIDUAL_GAIN[EST_ROWS] = { 8333211, 8333211, 20833026 };
#define F_RESIDUAL_GAIN 31
/* input gains (1 - a)^2 W_rr S_cc of the regressor entries, and their fraction bits */
static const int32_t ENTRY_GAIN[EST_ENTRIES] = { 24999632, 24999632, 62499079, 10416513, 1302064, 2604128, 2604128 };
static const int8_t ENTRY_GAIN_FRAC[EST_ENTRIES] = { 31, 31, 31, 31, 26, 27, 27 };
/* W_ii and W_rr S_cc (the start's steady state), frac 30 */
static const int32_t RESIDUAL_NORM[EST_ROWS] = { 214748365, 214748365, 536870912 };
static const int32_t ENTRY_NORM[EST_ENTRIES] = { 644245094, 644245094, 1610612736, 268435456, 1073741824, 1073741824, 1073741824 };
#define F_NORM 30
/* the raw inputs' fraction bits per entry (F_EST_RAW_PHI_<group>) */
static const int8_t ENTRY_RAW_FRAC[EST_ENTRIES] = { 23, 23, 23, 24, 30, 29, 29 };
/* each entry's column of Phi (theta's index; its row: ROW_ENTRY below), and its signal */
static const uint8_t ENTRY_COLUMN[EST_ENTRIES] = { 0, 0, 0, 1, 2, 3, 4 };
static const uint8_t ENTRY_SIGNAL[EST_ENTRIES] = { ESTSIG_EST_PHI_PAYLOAD, ESTSIG_EST_PHI_PAYLOAD, ESTSIG_EST_PHI_PAYLOAD, ESTSIG_EST_PHI_STIFFNESS, ESTSIG_EST_PHI_DAMPING, ESTSIG_EST_PHI_BIAS, ESTSIG_EST_PHI_BIAS };
/* the entries of each row, ascending columns */
static const uint8_t ROW_COUNT[EST_ROWS] = { 2, 2, 3 };
static const uint8_t ROW_ENTRY[EST_ROWS][ROW_ENTRIES_MAX] = { { 0, 5, 0 }, { 1, 6, 0 }, { 2, 3, 4 } };
/* the box on u, F_EST_NORMALIZED_THETA */
static const int32_t LOWER[EST_PARAMS] = { 0, -375809638, 0, -1073741824, -1073741824 };
static const int32_t UPPER[EST_PARAMS] = { 536870912, 805306368, 671088640, 1073741824, 1073741824 };
/* 1 and gamma in F_EST_COVARIANCE; 1 / gamma and 1 in F_EST_COVARIANCE_FACTOR; 1 in
 * F_EST_DENOMINATOR */
#define ONE_COVARIANCE 536870912
#define FORGETTING 535797170
#define INVERSE_FORGETTING 537946806
#define ONE_FACTOR 536870912
#define ONE_DENOMINATOR 4194304
/* the supervisor: a, 1 - a, engage, release, b, frac 30 */
#define AVERAGING 1063004406
#define ONE_MINUS_AVERAGING 10737418
#define ENGAGE 751619277
#define RELEASE 1127428915
#define BLEND 53687091
#define F_SUPERVISOR 30
/* with J_nom = 0 the ratio counts as 1: whether 1 > release, 1 < engage */
#define ONE_ABOVE_RELEASE 0
#define ONE_BELOW_ENGAGE 0
/* S (theta = S u) and b S, frac 28 */
static const int32_t SCALE[EST_PARAMS] = { 805306368, 134217728, 536870912, 1342177280, 1342177280 };
static const int32_t BLEND_SCALE[EST_PARAMS] = { 40265318, 6710886, 26843546, 67108864, 67108864 };
#define F_SCALE 28

static int32_t count_event(int32_t counter, int32_t by)
{
    return counter <= INT32_MAX - by ? counter + by : INT32_MAX;
}

/* ---- state ----------------------------------------------------------------------------- */

void est_init(est_state *s)
{
    size_t i;
    size_t j;
    for (i = 0; i < EST_PARAMS; ++i) {
        s->theta_normalized[i] = 0;
        s->theta_applied[i] = 0;
        for (j = 0; j < EST_PARAMS; ++j) {
            s->covariance[i][j] = i == j ? ONE_COVARIANCE : 0;
        }
    }
    for (i = 0; i < EST_ROWS; ++i) {
        s->residual_1[i] = 0;
        s->residual_2[i] = 0;
    }
    for (i = 0; i < EST_ENTRIES; ++i) {
        s->phi_1[i] = 0;
        s->phi_2[i] = 0;
    }
    s->cost_nominal = 0;
    s->cost_estimate = 0;
    s->cost_frac = 0;
    s->using_estimate = 0;
    s->measured_run = MEASURED_RUN;
    s->samples = 0;
    s->updates = 0;
    s->switches = 0;
    s->samples_on_estimate = 0;
    for (i = 0; i < EST_SIGNALS; ++i) {
        for (j = 0; j < SAT_KINDS; ++j) {
            s->sat[i][j] = 0;
        }
    }
}

void est_gap(est_state *s)
{
    s->measured_run = 0;
}

void est_reseed(est_state *s)
{
    s->measured_run = 0;
}

int est_wants_sample(const est_state *s)
{
    return s->measured_run >= MEASURED_RUN - 1;
}

/* what the law applies while the supervisor is not updated: the last applied theta, or 0 */
static void held(const est_state *s, int learn, int32_t applied[EST_PARAMS])
{
    size_t i;
    for (i = 0; i < EST_PARAMS; ++i) {
        applied[i] = learn ? s->theta_applied[i] : 0;
    }
}

/* ---- filters (filters.py): y = W F[r], h = W F[Phi] S ---------------------------------- */

/* y_k = 2a y_{k-1} - a^2 y_{k-2} + gain x_k, in f_out (the state's format too); when the
 * three products share a fraction (the plan makes the input gain's so), q_lincomb's sum
 * without its alignment steps */
static int32_t filter_push(int32_t last, int32_t before, int f_out, int32_t value, int f_value,
                           int32_t gain, int f_gain, q_sat sat)
{
    q_term t[3];
    if (f_value + f_gain == f_out + F_FILTER_COEFF) {
        int64_t acc = q_acc_product(0, q_smul64(last, TWO_POLE), &sat[SAT_ACC]); /* f_out + 30 */
        acc = q_acc_product(acc, q_smul64(before, MINUS_POLE_SQUARED), &sat[SAT_ACC]);
        acc = q_acc_product(acc, q_smul64(value, gain), &sat[SAT_ACC]);
        return q_narrow(acc, F_FILTER_COEFF, &sat[SAT_WORD]);
    }
    t[0] = T2(last, f_out, TWO_POLE, F_FILTER_COEFF);
    t[1] = T2(before, f_out, MINUS_POLE_SQUARED, F_FILTER_COEFF);
    t[2] = T2(value, f_value, gain, f_gain);
    return q_lincomb(t, 3, f_out, sat);
}

static void filter(est_state *s, const int32_t raw_residual[EST_ROWS],
                   const int32_t raw_phi[EST_ENTRIES], int32_t residual[EST_ROWS],
                   int32_t phi[EST_ENTRIES])
{
    size_t i;
    for (i = 0; i < EST_ROWS; ++i) {
        residual[i] = filter_push(s->residual_1[i], s->residual_2[i], F_EST_RESIDUAL,
                                  raw_residual[i], F_EST_RAW_RESIDUAL, RESIDUAL_GAIN[i],
                                  F_RESIDUAL_GAIN, s->sat[ESTSIG_EST_RESIDUAL]);
        s->residual_2[i] = s->residual_1[i];
        s->residual_1[i] = residual[i];
    }
    /* unrolled: each entry's formats then fold into constants (and its sum's shape with them) */
#pragma GCC unroll 16
    for (i = 0; i < EST_ENTRIES; ++i) {
        phi[i] = filter_push(s->phi_1[i], s->phi_2[i], F_EST_PHI_PAYLOAD, raw_phi[i],
                             ENTRY_RAW_FRAC[i], ENTRY_GAIN[i], ENTRY_GAIN_FRAC[i],
                             s->sat[ENTRY_SIGNAL[i]]);
        s->phi_2[i] = s->phi_1[i];
        s->phi_1[i] = phi[i];
    }
}

/* ---- the rows of the regression -------------------------------------------------------- */

/* sum_c h_row,c values_c over the row's entries (ascending c), into fout: q_lincomb of those
 * products (one fraction, so no alignment), to the bit */
static int32_t row_products(size_t row, const int32_t phi[EST_ENTRIES],
                            const int32_t values[EST_PARAMS], int f_values, int fout, q_sat sat)
{
    int64_t acc = 0;                     /* F_EST_PHI_PAYLOAD + f_values fraction bits */
    size_t j;
    for (j = 0; j < ROW_COUNT[row]; ++j) {
        size_t e = ROW_ENTRY[row][j];
        acc = q_acc_product(acc, q_smul64(phi[e], values[ENTRY_COLUMN[e]]), &sat[SAT_ACC]);
    }
    return q_narrow(acc, F_EST_PHI_PAYLOAD + f_values - fout, &sat[SAT_WORD]);
}

/* the term value (fraction frac) added to acc, aligned to top first: q_lincomb's step */
static int64_t add_term(int64_t acc, int64_t value, int frac, int top, q_sat sat)
{
    if (frac != top) {
        return q_acc(acc, q_align(value, top - frac, &sat[SAT_ALIGN]), &sat[SAT_ACC]);
    }
    return q_acc_product(acc, value, &sat[SAT_ACC]);
}

/* x - sum_c h_row,c values_c (x in fx), into fout: q_lincomb of the word x and the negated
 * products, in that order, to the bit */
static int32_t word_minus_row_products(int32_t x, int fx, size_t row,
                                       const int32_t phi[EST_ENTRIES],
                                       const int32_t values[EST_PARAMS], int f_values, int fout,
                                       q_sat sat)
{
    int f_products = F_EST_PHI_PAYLOAD + f_values;
    int top = fx > f_products ? fx : f_products;
    int64_t acc = add_term(0, x, fx, top, sat);        /* top fraction bits */
    size_t j;
    for (j = 0; j < ROW_COUNT[row]; ++j) {
        size_t e = ROW_ENTRY[row][j];
        acc = add_term(acc, -q_smul64(phi[e], values[ENTRY_COLUMN[e]]), f_products, top, sat);
    }
    return q_narrow(acc, top - fout, &sat[SAT_WORD]);
}

/* e_i = y_i - h_i u per row, F_EST_PREDICTION_ERROR */
static void prediction_errors(est_state *s, const int32_t residual[EST_ROWS],
                              const int32_t phi[EST_ENTRIES], int32_t error[EST_ROWS])
{
    size_t row;
#pragma GCC unroll 8
    for (row = 0; row < EST_ROWS; ++row) {                /* unrolled, as least_squares */
        error[row] = word_minus_row_products(residual[row], F_EST_RESIDUAL, row, phi,
                                             s->theta_normalized, F_EST_NORMALIZED_THETA,
                                             F_EST_PREDICTION_ERROR,
                                             s->sat[ESTSIG_EST_PREDICTION_ERROR]);
    }
}

/* ---- weighted RLS, one row at a time ---------------------------------------------------- */

/* one row's scalar update of u and P_n (the upper triangle, mirrored) */
static inline void row_update(est_state *s, size_t row, int32_t target,
                              const int32_t phi[EST_ENTRIES])
{
    int32_t p_row[EST_PARAMS];                       /* P_n h, F_EST_P_ROW */
    int32_t gain[EST_PARAMS];                        /* F_EST_GAIN */
    q_term t[2];
    int32_t row_p_row;                               /* h P_n h, F_EST_ROW_P_ROW */
    int32_t denominator;                             /* 1 + h P_n h, F_EST_DENOMINATOR */
    int32_t inverse;                                 /* its reciprocal, F_EST_INVERSE_DENOMINATOR */
    int32_t error;                                   /* y_row - h u, F_EST_ERROR */
    size_t i;
    size_t j;
    for (i = 0; i < EST_PARAMS; ++i) {
        p_row[i] = row_products(row, phi, s->covariance[i], F_EST_COVARIANCE, F_EST_P_ROW,
                                s->sat[ESTSIG_EST_P_ROW]);
    }
    row_p_row = row_products(row, phi, p_row, F_EST_P_ROW, F_EST_ROW_P_ROW,
                             s->sat[ESTSIG_EST_ROW_P_ROW]);
    t[0] = T1(ONE_DENOMINATOR, F_EST_DENOMINATOR);
    t[1] = T1(row_p_row, F_EST_ROW_P_ROW);
    denominator = q_lincomb(t, 2, F_EST_DENOMINATOR, s->sat[ESTSIG_EST_DENOMINATOR]);
    inverse = q_div(ONE_DENOMINATOR, F_EST_DENOMINATOR, denominator, F_EST_DENOMINATOR,
                    F_EST_INVERSE_DENOMINATOR, s->sat[ESTSIG_EST_INVERSE_DENOMINATOR]);
    for (i = 0; i < EST_PARAMS; ++i) {
        gain[i] = q_dot(&p_row[i], &inverse, 1, F_EST_P_ROW + F_EST_INVERSE_DENOMINATOR,
                        F_EST_GAIN, s->sat[ESTSIG_EST_GAIN]);
    }
    error = word_minus_row_products(target, F_EST_RESIDUAL, row, phi, s->theta_normalized,
                                    F_EST_NORMALIZED_THETA, F_EST_ERROR,
                                    s->sat[ESTSIG_EST_ERROR]);
    for (i = 0; i < EST_PARAMS; ++i) {
        s->theta_normalized[i] = q_add_product(s->theta_normalized[i], F_EST_NORMALIZED_THETA,
                                               gain[i], error, F_EST_GAIN + F_EST_ERROR, 0,
                                               F_EST_NORMALIZED_THETA,
                                               s->sat[ESTSIG_EST_NORMALIZED_THETA]);
    }
    for (i = 0; i < EST_PARAMS; ++i) {
        for (j = i; j < EST_PARAMS; ++j) {
            s->covariance[i][j] = q_add_product(s->covariance[i][j], F_EST_COVARIANCE, gain[i],
                                                p_row[j], F_EST_GAIN + F_EST_P_ROW, 1,
                                                F_EST_COVARIANCE, s->sat[ESTSIG_EST_COVARIANCE]);
            s->covariance[j][i] = s->covariance[i][j];
        }
    }
}

/* P_n / gamma, or P_n / max diag when that exceeds gamma (P_n stays below its prior I) */
static void scale_covariance(est_state *s)
{
    int32_t largest = s->covariance[0][0];           /* max diag P_n, F_EST_COVARIANCE */
    int32_t factor;                                  /* F_EST_COVARIANCE_FACTOR */
    size_t i;
    size_t j;
    for (i = 1; i < EST_PARAMS; ++i) {
        if (s->covariance[i][i] > largest) {
            largest = s->covariance[i][i];
        }
    }
    if (largest > FORGETTING) {
        factor = q_div(ONE_FACTOR, F_EST_COVARIANCE_FACTOR, largest, F_EST_COVARIANCE,
                       F_EST_COVARIANCE_FACTOR, s->sat[ESTSIG_EST_COVARIANCE_FACTOR]);
    } else {
        factor = INVERSE_FORGETTING;
    }
    for (i = 0; i < EST_PARAMS; ++i) {
        for (j = i; j < EST_PARAMS; ++j) {
            s->covariance[i][j] = q_dot(&s->covariance[i][j], &factor, 1,
                                        F_EST_COVARIANCE + F_EST_COVARIANCE_FACTOR,
                                        F_EST_COVARIANCE, s->sat[ESTSIG_EST_COVARIANCE]);
            s->covariance[j][i] = s->covariance[i][j];
        }
    }
}

/* square * c (square >= 0, below 2^63) exactly, as a sign and a 96-bit magnitude hi 2^32 + lo */
static int product96(uint64_t square, int32_t c, uint64_t *hi, uint32_t *lo)
{
    uint32_t magnitude = c < 0 ? 0u - (uint32_t)c : (uint32_t)c;
    uint64_t low = q_umul64((uint32_t)square, magnitude);
    *hi = q_umul64((uint32_t)(square >> 32), magnitude) + (low >> 32);
    *lo = (uint32_t)low;
    if (*hi == 0u && *lo == 0u) {
        return 0;
    }
    return c < 0 ? -1 : 1;
}

/* a_square * a_c > b_square * b_c, exactly (the products reach 2^93) */
static int product_greater(uint64_t a_square, int32_t a_c, uint64_t b_square, int32_t b_c)
{
    uint64_t a_hi;
    uint64_t b_hi;
    uint32_t a_lo;
    uint32_t b_lo;
    int a_sign = product96(a_square, a_c, &a_hi, &a_lo);
    int b_sign = product96(b_square, b_c, &b_hi, &b_lo);
    int larger;                                      /* |a| > |b|: 1, equal: 0, less: -1 */
    if (a_sign != b_sign) {
        return a_sign > b_sign;
    }
    if (a_hi != b_hi) {
        larger = a_hi > b_hi ? 1 : -1;
    } else {
        larger = a_lo > b_lo ? 1 : (a_lo < b_lo ? -1 : 0);
    }
    return a_sign > 0 ? larger > 0 : larger < 0;
}

/* u onto the box in the metric of P_n^-1: the coordinate with the largest excess^2 / P_n,ii
 * goes to its bound, every other by P_n,ki / P_n,ii times its excess */
static void project(est_state *s)
{
    int32_t *u = s->theta_normalized;
    size_t pass;
    size_t k;
    for (pass = 0; pass < EST_PARAMS; ++pass) {
        size_t chosen = EST_PARAMS;
        int32_t chosen_excess = 0;                   /* F_EST_PROJECTION_EXCESS */
        for (k = 0; k < EST_PARAMS; ++k) {
            q_term t[2];
            int32_t excess;                      /* bound - u_k, F_EST_PROJECTION_EXCESS */
            uint64_t square;                     /* excess^2, 2 F_EST_PROJECTION_EXCESS */
            if (u[k] >= LOWER[k] && u[k] <= UPPER[k]) {
                continue;
            }
            t[0] = T1(u[k] < LOWER[k] ? LOWER[k] : UPPER[k], F_EST_NORMALIZED_THETA);
            t[1] = T1_NEG(u[k], F_EST_NORMALIZED_THETA);
            excess = q_lincomb(t, 2, F_EST_PROJECTION_EXCESS, s->sat[ESTSIG_EST_PROJECTION_EXCESS]);
            square = (uint64_t)q_smul64(excess, excess);
            if (chosen == EST_PARAMS
                || product_greater(square, s->covariance[chosen][chosen],
                                   (uint64_t)q_smul64(chosen_excess, chosen_excess),
                                   s->covariance[k][k])) {
                chosen = k;
                chosen_excess = excess;
            }
        }
        if (chosen == EST_PARAMS) {
            break;
        }
        {
            int32_t bound = u[chosen] < LOWER[chosen] ? LOWER[chosen] : UPPER[chosen];
            for (k = 0; k < EST_PARAMS; ++k) {
                int32_t ratio;                       /* P_n,kc / P_n,cc, F_EST_PROJECTION_RATIO */
                if (k == chosen) {
                    continue;
                }
                ratio = q_div(s->covariance[k][chosen], F_EST_COVARIANCE,
                              s->covariance[chosen][chosen], F_EST_COVARIANCE,
                              F_EST_PROJECTION_RATIO, s->sat[ESTSIG_EST_PROJECTION_RATIO]);
                u[k] = q_add_product(u[k], F_EST_NORMALIZED_THETA, ratio, chosen_excess,
                                     F_EST_PROJECTION_RATIO + F_EST_PROJECTION_EXCESS, 0,
                                     F_EST_NORMALIZED_THETA, s->sat[ESTSIG_EST_NORMALIZED_THETA]);
            }
            u[chosen] = bound;
        }
    }
    for (k = 0; k < EST_PARAMS; ++k) {
        u[k] = u[k] < LOWER[k] ? LOWER[k] : (u[k] > UPPER[k] ? UPPER[k] : u[k]);
    }
}

static void least_squares(est_state *s, const int32_t residual[EST_ROWS],
                          const int32_t phi[EST_ENTRIES])
{
    size_t row;
    /* unrolled (gcc and clang): each row's structure tables then fold into constants */
#pragma GCC unroll 8
    for (row = 0; row < EST_ROWS; ++row) {
        row_update(s, row, residual[row], phi);
    }
    scale_covariance(s);
    project(s);
    s->updates = count_event(s->updates, 1);
}

/* ---- the supervisor (supervisor.py): costs with a shared exponent ---------------------- */

/* bits needed by x > 0 (x < 2^k exactly for k = the result) */
static int bit_length64(uint64_t x)
{
    uint32_t high = (uint32_t)(x >> 32);
    if (high != 0u) {
        return 64 - q_clz32(high);
    }
    return (uint32_t)x != 0u ? 32 - q_clz32((uint32_t)x) : 0;
}

/* x 2^shift, x >= 0: exact for shift >= 0, rounded half up below */
static int64_t rescale(int64_t x, int shift)
{
    if (shift >= 0) {
        return q_shl64(x, shift);
    }
    return q_round_shift(x, -shift);
}

/* the pair (a, b) >= 0 read with frac fraction bits, rescaled so that the larger lies in
 * [2^29, 2^30]; into the words and the new fraction (both 0: COST_FRAC_MAX) */
static void normalise(int64_t a, int64_t b, int frac, int32_t *a_word, int32_t *b_word,
                      int32_t *new_frac)
{
    int64_t top = a > b ? a : b;                     /* frac fraction bits */
    int target;                                      /* the new fraction */
    if (top <= 0) {
        *a_word = 0;
        *b_word = 0;
        *new_frac = COST_FRAC_MAX;
        return;
    }
    target = frac + COST_TOP_BIT - bit_length64((uint64_t)top);
    if (target > COST_FRAC_MAX) {
        target = COST_FRAC_MAX;
    }
    *a_word = (int32_t)rescale(a, target - frac);
    *b_word = (int32_t)rescale(b, target - frac);
    *new_frac = target;
}

/* E_nom = sum y_i^2, E_est = sum e_i^2: exact sums, normalised */
static void energies(est_state *s, const int32_t residual[EST_ROWS],
                     const int32_t error[EST_ROWS], int32_t *nominal, int32_t *estimate,
                     int32_t *frac)
{
    int64_t sum_nominal = 0;                         /* 2 F_EST_RESIDUAL fraction bits */
    int64_t sum_estimate = 0;                        /* 2 F_EST_PREDICTION_ERROR (the same) */
    size_t i;
    for (i = 0; i < EST_ROWS; ++i) {
        sum_nominal = q_acc_product(sum_nominal, q_smul64(residual[i], residual[i]),
                                    &s->sat[ESTSIG_EST_SUP_ENERGY][SAT_ACC]);
    }
    for (i = 0; i < EST_ROWS; ++i) {
        sum_estimate = q_acc_product(sum_estimate, q_smul64(error[i], error[i]),
                                     &s->sat[ESTSIG_EST_SUP_ENERGY][SAT_ACC]);
    }
    normalise(sum_nominal, sum_estimate, 2 * F_EST_RESIDUAL, nominal, estimate, frac);
}

/* J_est > threshold J_nom (threshold in F_SUPERVISOR), exactly */
static int ratio_above(const est_state *s, int32_t threshold)
{
    return q_shl64(s->cost_estimate, F_SUPERVISOR) > q_smul64(threshold, s->cost_nominal);
}

/* J_est < threshold J_nom, exactly */
static int ratio_below(const est_state *s, int32_t threshold)
{
    return q_shl64(s->cost_estimate, F_SUPERVISOR) < q_smul64(threshold, s->cost_nominal);
}

static void seed(est_state *s, const int32_t residual[EST_ROWS], const int32_t error[EST_ROWS])
{
    size_t i;
    energies(s, residual, error, &s->cost_nominal, &s->cost_estimate, &s->cost_frac);
    if (s->cost_nominal > 0 && ratio_below(s, ENGAGE)) {
        s->using_estimate = 1;
        for (i = 0; i < EST_PARAMS; ++i) {
            q_term t[1];
            t[0] = T2(s->theta_normalized[i], F_EST_NORMALIZED_THETA, SCALE[i], F_SCALE);
            s->theta_applied[i] = q_lincomb(t, 1, F_EST_THETA_APPLIED,
                                            s->sat[ESTSIG_EST_THETA_APPLIED]);
        }
    }
}

/* J <- a J + (1 - a) E for both costs, at the smaller fraction, renormalised */
static void average(est_state *s, int32_t nominal, int32_t estimate, int32_t f_energy)
{
    int32_t frac = s->cost_frac < f_energy ? s->cost_frac : f_energy;
    int32_t costs[2];                                /* J_nom, J_est at frac */
    int32_t energy[2];                               /* E_nom, E_est at frac */
    int64_t averaged[2];                             /* a J + (1 - a) E at frac */
    size_t i;
    costs[0] = (int32_t)rescale(s->cost_nominal, frac - s->cost_frac);
    costs[1] = (int32_t)rescale(s->cost_estimate, frac - s->cost_frac);
    energy[0] = (int32_t)rescale(nominal, frac - f_energy);
    energy[1] = (int32_t)rescale(estimate, frac - f_energy);
    for (i = 0; i < 2; ++i) {
        q_term t[2];
        t[0] = T2(costs[i], frac, AVERAGING, F_SUPERVISOR);
        t[1] = T2(energy[i], frac, ONE_MINUS_AVERAGING, F_SUPERVISOR);
        averaged[i] = q_lincomb(t, 2, frac, s->sat[ESTSIG_EST_SUP_COST]);
    }
    normalise(averaged[0], averaged[1], frac, &s->cost_nominal, &s->cost_estimate,
              &s->cost_frac);
}

static void supervise(est_state *s, const int32_t residual[EST_ROWS],
                      const int32_t error[EST_ROWS], int32_t applied[EST_PARAMS])
{
    int32_t nominal;                                 /* E_nom, f_energy fraction bits */
    int32_t estimate;                                /* E_est, f_energy fraction bits */
    int32_t f_energy;
    int positive;
    size_t i;
    energies(s, residual, error, &nominal, &estimate, &f_energy);
    average(s, nominal, estimate, f_energy);
    positive = s->cost_nominal > 0;                  /* else the ratio counts as 1 */
    if (s->using_estimate && (positive ? ratio_above(s, RELEASE) : ONE_ABOVE_RELEASE)) {
        s->using_estimate = 0;
        s->switches = count_event(s->switches, 1);
    } else if (!s->using_estimate && (positive ? ratio_below(s, ENGAGE) : ONE_BELOW_ENGAGE)) {
        s->using_estimate = 1;
        s->switches = count_event(s->switches, 1);
    }
    for (i = 0; i < EST_PARAMS; ++i) {              /* theta_applied + b S u - b theta_applied */
        q_term t[3];
        size_t count = 0;
        t[count++] = T1(s->theta_applied[i], F_EST_THETA_APPLIED);
        if (s->using_estimate) {
            t[count++] = T2(s->theta_normalized[i], F_EST_NORMALIZED_THETA, BLEND_SCALE[i],
                            F_SCALE);
        }
        t[count++] = T2_NEG(s->theta_applied[i], F_EST_THETA_APPLIED, BLEND, F_SUPERVISOR);
        s->theta_applied[i] = q_lincomb(t, count, F_EST_THETA_APPLIED,
                                        s->sat[ESTSIG_EST_THETA_APPLIED]);
        applied[i] = s->theta_applied[i];
    }
    s->samples_on_estimate = count_event(s->samples_on_estimate, s->using_estimate);
}

/* ---- the calls -------------------------------------------------------------------------- */

void est_start(est_state *s, const int32_t raw_residual[EST_ROWS],
               const int32_t raw_phi[EST_ENTRIES], int learn, int32_t applied[EST_PARAMS])
{
    int32_t residual[EST_ROWS];                      /* y, F_EST_RESIDUAL */
    int32_t phi[EST_ENTRIES];                        /* h, F_EST_PHI_* */
    int32_t error[EST_ROWS];                         /* y - h u, F_EST_PREDICTION_ERROR */
    size_t i;
    for (i = 0; i < EST_ROWS; ++i) {
        q_term t[1];
        t[0] = T2(raw_residual[i], F_EST_RAW_RESIDUAL, RESIDUAL_NORM[i], F_NORM);
        residual[i] = q_lincomb(t, 1, F_EST_RESIDUAL, s->sat[ESTSIG_EST_RESIDUAL]);
        s->residual_1[i] = residual[i];
        s->residual_2[i] = residual[i];
    }
    for (i = 0; i < EST_ENTRIES; ++i) {
        q_term t[1];
        t[0] = T2(raw_phi[i], ENTRY_RAW_FRAC[i], ENTRY_NORM[i], F_NORM);
        phi[i] = q_lincomb(t, 1, F_EST_PHI_PAYLOAD, s->sat[ENTRY_SIGNAL[i]]);
        s->phi_1[i] = phi[i];
        s->phi_2[i] = phi[i];
    }
    s->samples = WARMUP;
    s->measured_run = MEASURED_RUN;
    least_squares(s, residual, phi);
    if (learn) {
        prediction_errors(s, residual, phi, error);                      /* a posteriori */
        seed(s, residual, error);
    }
    held(s, learn, applied);
}

void est_update(est_state *s, const int32_t raw_residual[EST_ROWS],
                const int32_t raw_phi[EST_ENTRIES], int learn, int32_t applied[EST_PARAMS])
{
    int32_t residual[EST_ROWS];                      /* y, F_EST_RESIDUAL */
    int32_t phi[EST_ENTRIES];                        /* h, F_EST_PHI_* */
    int32_t error[EST_ROWS];                         /* y - h u, F_EST_PREDICTION_ERROR */
    size_t i;
    if (s->measured_run < MEASURED_RUN) {          /* after a gap: three measured samples */
        s->measured_run += 1;
        if (s->measured_run < MEASURED_RUN) {
            held(s, learn, applied);
            return;
        }
        for (i = 0; i < EST_ROWS; ++i) {          /* the filters restart from zero */
            s->residual_1[i] = 0;
            s->residual_2[i] = 0;
        }
        for (i = 0; i < EST_ENTRIES; ++i) {
            s->phi_1[i] = 0;
            s->phi_2[i] = 0;
        }
        s->samples = 0;
    }
    filter(s, raw_residual, raw_phi, residual, phi);
    if (s->samples < WARMUP) {
        s->samples += 1;
    }
    if (s->samples < WARMUP) {
        held(s, learn, applied);
        return;
    }
    prediction_errors(s, residual, phi, error);                          /* a priori */
    if (!learn) {
        held(s, learn, applied);
        return;
    }
    least_squares(s, residual, phi);
    supervise(s, residual, error, applied);
}

/* ---- inspection -------------------------------------------------------------------------- */

static size_t put_words(int32_t *out, size_t at, size_t capacity, const int32_t *words,
                        size_t count)
{
    size_t i;
    for (i = 0; i < count && at + i < capacity; ++i) {
        out[at + i] = words[i];
    }
    return at + count;
}

size_t est_state_words(const est_state *s, int32_t *out, size_t capacity)
{
    size_t at = 0;
    at = put_words(out, at, capacity, s->theta_normalized, EST_PARAMS);
    at = put_words(out, at, capacity, &s->covariance[0][0], EST_PARAMS * EST_PARAMS);
    at = put_words(out, at, capacity, s->residual_1, EST_ROWS);
    at = put_words(out, at, capacity, s->residual_2, EST_ROWS);
    at = put_words(out, at, capacity, s->phi_1, EST_ENTRIES);
    at = put_words(out, at, capacity, s->phi_2, EST_ENTRIES);
    at = put_words(out, at, capacity, s->theta_applied, EST_PARAMS);
    at = put_words(out, at, capacity, &s->cost_nominal, 1);
    at = put_words(out, at, capacity, &s->cost_estimate, 1);
    at = put_words(out, at, capacity, &s->cost_frac, 1);
    at = put_words(out, at, capacity, &s->using_estimate, 1);
    at = put_words(out, at, capacity, &s->measured_run, 1);
    at = put_words(out, at, capacity, &s->samples, 1);
    at = put_words(out, at, capacity, &s->updates, 1);
    at = put_words(out, at, capacity, &s->switches, 1);
    at = put_words(out, at, capacity, &s->samples_on_estimate, 1);
    return at;
}

uint32_t est_saturation_total(const est_state *s)
{
    uint32_t total = 0;
    size_t i;
    size_t k;
    for (i = 0; i < EST_SIGNALS; ++i) {
        for (k = 0; k < SAT_KINDS; ++k) {
            total = UINT32_MAX - total < s->sat[i][k] ? UINT32_MAX : total + s->sat[i][k];
        }
    }
    return total;
}
