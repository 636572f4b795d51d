/* ctrl.c: the control step of the paper-two-link adaptive controller, equations (4.1)-(4.8).
 *
 * This file mirrors reference/fixed/program.py operation for operation: every q_lincomb below
 * is one backend.lincomb there, with the same terms in the same order, so that the firmware
 * and the Python model agree to the bit. Q formats are the F_* macros of ctrl_config.h.
 */
#include "ctrl.h"

#include "ctrl_constants.h"
#include "qmath.h"
#include "trig.h"

/* a single word x with f fraction bits, and the exact product a * b (negated: _NEG) */
#define T1(x, f) ((q_term){ (x), 1, (f), 0 })
#define T1_NEG(x, f) ((q_term){ (x), 1, (f), 1 })
#define T2(a, fa, b, fb) ((q_term){ (a), (b), (fa) + (fb), 0 })
#define T2_NEG(a, fa, b, fb) ((q_term){ (a), (b), (fa) + (fb), 1 })

typedef struct {
    int32_t theta_e[CTRL_SIZE][CTRL_SIZE];           /* estimate of E, F_THETA_E */
    int32_t theta_c[CTRL_SIZE];                      /* estimate of -T E c, F_THETA_C */
    int32_t covariance[CTRL_SIZE + 1][CTRL_SIZE + 1]; /* P, F_COVARIANCE */
    int32_t last_good_e[CTRL_SIZE][CTRL_SIZE];       /* last E the solve accepted, F_THETA_E */
    int32_t gain1[CTRL_N][CTRL_M];                   /* last good K1_hat, F_FAST_GAIN1 */
    int32_t gain2[CTRL_N][CTRL_M];                   /* last good K2_hat, F_FAST_GAIN2 */
    int32_t endpoint_1[CTRL_N];                      /* p_{k-1}, F_ENDPOINT */
    int32_t endpoint_2[CTRL_N];                      /* p_{k-2}, F_ENDPOINT */
    int32_t deflection_1[CTRL_M];                    /* eps_{k-1}, F_DEFLECTION */
    int32_t deflection_2[CTRL_M];                    /* eps_{k-2}, F_DEFLECTION */
    int32_t setpoint_1[CTRL_N];                      /* previous setpoint, F_ENDPOINT */
    int32_t setpoint_2[CTRL_N];                      /* the one before, F_ENDPOINT */
    int32_t torque_1[CTRL_N];                        /* torque of the last interval, F_TORQUE */
    int32_t torque_2[CTRL_N];                        /* and of the one before, F_TORQUE */
    int32_t excitation_phase[CTRL_N];                /* 0 .. EXCITATION_PERIOD[i] - 1 */
    int32_t primed;                                  /* histories filled from a measurement */
    int32_t last_step;                               /* index of the last step, 0..STEP_MASK */
    int32_t consecutive;                             /* consecutive past samples, 0..2 */
    int32_t steps;                                   /* event counters: saturate at INT32_MAX */
    int32_t rlse_resets;
    int32_t inversion_faults;
    int32_t gain_faults;
    q_sat sat[CTRL_SIGNALS];                         /* saturations per signal and kind */
} ctrl_state;

static ctrl_state state;

/* step indices are the CAN frames' 16-bit step field; the differences need two past samples */
#define STEP_MASK 0xFFFFu
#define HISTORY_DEPTH 2

static int32_t count_event(int32_t counter)
{
    return counter < INT32_MAX ? counter + 1 : counter;
}

/* a + (b - a) num / den for 0 <= num < den, the quotient truncated toward zero (C's /): a
 * sample on the line between a and b, so it lies between them and fits (backend.interpolate).
 * |b - a| num < 2^32 den, so one 64/32 division (q_udiv64_32) gives it. */
static int32_t interpolate(int32_t a, int32_t b, uint32_t num, uint32_t den)
{
    int64_t difference = (int64_t)b - (int64_t)a;
    uint32_t size = (uint32_t)(difference < 0 ? -difference : difference);
    int64_t part = (int64_t)q_udiv64_32(q_umul64(size, num), den);
    return (int32_t)(difference < 0 ? (int64_t)a - part : (int64_t)a + part);
}

/* ---- (2.3) kinematics ------------------------------------------------------------------ */

/* binary angle (half-turns, Q0.31 when read signed) to radians in the format f_out */
static int32_t binary_to_rad(uint32_t angle, int f_out, q_sat sat)
{
    q_term t[1];
    t[0] = T2(trig_signed_angle(angle), 31, PI_Q29, 29);
    return q_lincomb(t, 1, f_out, sat);
}

static void kinematics(const sensor_sample *in, int32_t endpoint[CTRL_N],
                       int32_t deflection[CTRL_M])
{
    uint32_t x[CTRL_SIZE];
    uint32_t absolute[CTRL_BODIES];
    int32_t cosines[CTRL_BODIES];
    int32_t sines[CTRL_BODIES];
    size_t i;
    for (i = 0; i < CTRL_N; ++i) {
        x[i] = (uint32_t)in->q[i];                   /* modulo 2^32: defined */
    }
    for (i = 0; i < CTRL_M; ++i) {
        x[CTRL_N + i] = (uint32_t)in->delta[i];
    }
    for (i = 0; i < CTRL_BODIES; ++i) {
        int32_t s;
        int32_t c;
        uint32_t angle = x[CHAIN_ORDER[i]];
        absolute[i] = i == 0 ? angle : absolute[i - 1] + angle;   /* wraps mod 2^32 */
        trig_sin_cos(absolute[i], &s, &c);
        cosines[i] = c;
        sines[i] = s;
    }
    /* p = sum_i L_i (cos phi_i, sin phi_i) */
    endpoint[0] = q_dot(LINK_LENGTH, cosines, CTRL_BODIES, F_LINK_LENGTH + TRIG_FRAC, F_ENDPOINT,
                        state.sat[SIG_ENDPOINT]);
    endpoint[1] = q_dot(LINK_LENGTH, sines, CTRL_BODIES, F_LINK_LENGTH + TRIG_FRAC, F_ENDPOINT,
                        state.sat[SIG_ENDPOINT]);
    for (i = 0; i < CTRL_M; ++i) {
        deflection[i] = binary_to_rad(x[CTRL_N + i], F_DEFLECTION, state.sat[SIG_DEFLECTION]);
    }
}

/* ---- small matrices -------------------------------------------------------------------- */

/* values[j] -= factor * pivot[j] for j < count, each q_lincomb of the word and the negated
 * product into f_value (the product has f_factor + f_value fraction bits). From 4 x 4 on
 * (negate_once) it is x + (-f) b: the same exact product, no 64-bit negation per element
 * (measured: below that, gcc's code for the two loop versions costs more than the
 * negations); f = INT32_MIN keeps the negation. With skip_zeros (several right-hand columns:
 * an inverse, the identity's zeros) a zero pivot[j] is skipped: x + 0 is exactly x, a zero
 * product neither rounds nor saturates. */
static inline void eliminate(size_t count, int32_t *values, const int32_t *pivot,
                             int32_t factor, int f_factor, int f_value, int negate_once,
                             int skip_zeros, q_sat sat)
{
    size_t j;
    if (negate_once && factor != INT32_MIN) {
        int32_t minus = -factor;
        for (j = 0; j < count; ++j) {
            if (skip_zeros && pivot[j] == 0) {
                continue;
            }
            values[j] = q_add_product(values[j], f_value, minus, pivot[j], f_factor + f_value,
                                      0, f_value, sat);
        }
        return;
    }
    for (j = 0; j < count; ++j) {
        if (skip_zeros && pivot[j] == 0) {
            continue;
        }
        values[j] = q_add_product(values[j], f_value, factor, pivot[j], f_factor + f_value, 1,
                                  f_value, sat);
    }
}

/* The solution of matrix x = rhs (size x size, format f_matrix; rhs size x columns, format
 * f_rhs) by Gauss-Jordan elimination with partial pivoting (reference/fixed/linalg.py): the
 * working copy of the matrix in f_left, the right-hand side becoming the solution in f_right,
 * the pivot row scaled by the pivot's reciprocal (f_recip). back_substitution: Gaussian
 * elimination instead (each column below its pivot, then the right-hand side back from the
 * last column). Returns 0 when a pivot is below pivot_min (the solution is then
 * meaningless). */
static inline int gauss_solve(size_t size, size_t columns, int back_substitution,
                              const int32_t matrix[CTRL_SIZE][CTRL_SIZE], int f_matrix,
                              const int32_t rhs[CTRL_SIZE][CTRL_SIZE], int f_rhs, int f_left,
                              int f_right, int f_recip, int32_t pivot_min, q_sat sat_left,
                              q_sat sat_right, q_sat sat_recip,
                              int32_t solution[CTRL_SIZE][CTRL_SIZE])
{
    int32_t left[CTRL_SIZE][CTRL_SIZE];
    size_t row;
    size_t col;
    size_t j;
    for (row = 0; row < size; ++row) {
        for (j = 0; j < size; ++j) {
            left[row][j] = q_convert(matrix[row][j], f_matrix, f_left, &sat_left[SAT_WORD]);
        }
        for (j = 0; j < columns; ++j) {
            solution[row][j] = q_convert(rhs[row][j], f_rhs, f_right, &sat_right[SAT_WORD]);
        }
    }
    /* unrolled (gcc and clang): each column's inner loops then have constant bounds */
#pragma GCC unroll 16
    for (col = 0; col < size; ++col) {
        size_t pivot_row = col;
        int32_t recip;
        for (row = col + 1; row < size; ++row) {
            if (q_abs64(left[row][col]) > q_abs64(left[pivot_row][col])) {
                pivot_row = row;
            }
        }
        if (q_abs64(left[pivot_row][col]) < (int64_t)pivot_min) {
            return 0;
        }
        if (pivot_row != col) {
            for (j = 0; j < size; ++j) {
                int32_t swap = left[col][j];
                left[col][j] = left[pivot_row][j];
                left[pivot_row][j] = swap;
            }
            for (j = 0; j < columns; ++j) {
                int32_t swap = solution[col][j];
                solution[col][j] = solution[pivot_row][j];
                solution[pivot_row][j] = swap;
            }
        }
        recip = q_div(1, 0, left[col][col], f_left, f_recip, sat_recip);   /* 1 / pivot */
        for (j = col + 1; j < size; ++j) {
            left[col][j] = q_dot(&left[col][j], &recip, 1, f_left + f_recip, f_left, sat_left);
        }
        for (j = 0; j < columns; ++j) {
            if (columns > 1 && solution[col][j] == 0) {
                continue;                                /* 0 times recip: 0 */
            }
            solution[col][j] = q_dot(&solution[col][j], &recip, 1, f_right + f_recip, f_right,
                                     sat_right);
        }
        for (row = back_substitution ? col + 1 : 0; row < size; ++row) {
            if (row == col) {
                continue;
            }
            eliminate(size - col - 1, &left[row][col + 1], &left[col][col + 1], left[row][col],
                      f_left, f_left, size > 3, 0, sat_left);
            eliminate(columns, solution[row], solution[col], left[row][col], f_left, f_right,
                      size > 3, columns > 1, sat_right);
        }
    }
    if (back_substitution) {
        /* x_row = b_row - sum_{c > row} U_row,c x_c, from the last row up: q_lincomb of the
         * word (aligned by f_left <= 31 bits: it cannot saturate) and the negated products */
        for (row = size - 1; row-- > 0;) {
            for (j = 0; j < columns; ++j) {
                int64_t acc = q_align(solution[row][j], f_left, &sat_right[SAT_ALIGN]);
                for (col = row + 1; col < size; ++col) {
                    acc = q_acc_product(acc, -q_smul64(left[row][col], solution[col][j]),
                                        &sat_right[SAT_ACC]);
                }
                solution[row][j] = q_narrow(acc, f_left, &sat_right[SAT_WORD]);
            }
        }
    }
    return 1;
}

/* Gauss-Jordan: every row eliminated at every column (linalg.gauss_jordan_solve) */
static inline int gauss_jordan_solve(size_t size, size_t columns,
                                     const int32_t matrix[CTRL_SIZE][CTRL_SIZE], int f_matrix,
                                     const int32_t rhs[CTRL_SIZE][CTRL_SIZE], int f_rhs,
                                     int f_left, int f_right, int f_recip, int32_t pivot_min,
                                     q_sat sat_left, q_sat sat_right, q_sat sat_recip,
                                     int32_t solution[CTRL_SIZE][CTRL_SIZE])
{
    return gauss_solve(size, columns, 0, matrix, f_matrix, rhs, f_rhs, f_left, f_right,
                       f_recip, pivot_min, sat_left, sat_right, sat_recip, solution);
}

/* Inverse of a size x size matrix: gauss_jordan_solve with the identity (in f_right) */
static inline int gauss_jordan_inverse(size_t size, const int32_t matrix[CTRL_SIZE][CTRL_SIZE],
                                       int f_matrix, int f_left, int f_right, int f_recip,
                                       int32_t pivot_min, q_sat sat_left, q_sat sat_right,
                                       q_sat sat_recip, int32_t inverse[CTRL_SIZE][CTRL_SIZE])
{
    int32_t identity[CTRL_SIZE][CTRL_SIZE];          /* in f_right */
    size_t i;
    size_t j;
    for (i = 0; i < size; ++i) {
        for (j = 0; j < size; ++j) {
            identity[i][j] = i == j ? (int32_t)((int64_t)1 << f_right) : 0;
        }
    }
    return gauss_jordan_solve(size, size, matrix, f_matrix,
                              (const int32_t (*)[CTRL_SIZE])identity, f_right, f_left, f_right,
                              f_recip, pivot_min, sat_left, sat_right, sat_recip, inverse);
}

/* ---- (4.6) RLSE -------------------------------------------------------------------------- */

/* (P_ij - gain_i (P phi)_j) / gamma, F_COVARIANCE (4.6) */
static inline int32_t covariance_update(size_t i, size_t j, const int32_t gain[CTRL_SIZE + 1],
                                        const int32_t p_phi[CTRL_SIZE + 1])
{
    static const int32_t inv_forgetting = INV_FORGETTING;
    int32_t reduced = q_add_product(state.covariance[i][j], F_COVARIANCE, gain[i], p_phi[j],
                                    F_RLSE_GAIN + F_RLSE_P_PHI, 1, F_COVARIANCE_UPDATE,
                                    state.sat[SIG_COVARIANCE_UPDATE]);
    return q_dot(&reduced, &inv_forgetting, 1, F_COVARIANCE_UPDATE + F_INV_FORGETTING,
                 F_COVARIANCE, state.sat[SIG_COVARIANCE]);
}

static void rlse_update(const int32_t phi[CTRL_SIZE + 1], const int32_t y[CTRL_SIZE])
{
    int32_t p_phi[CTRL_SIZE + 1];
    int32_t gain[CTRL_SIZE + 1];
    int32_t error[CTRL_SIZE];
    int32_t diagonal[CTRL_SIZE + 1];                 /* P's new diagonal, F_COVARIANCE */
    q_term t[CTRL_SIZE + 2];
    int32_t phi_p_phi;
    int32_t denominator;
    int32_t alpha;
    size_t i;
    size_t j;
    int reset = 0;
    for (i = 0; i <= CTRL_SIZE; ++i) {                                     /* P phi */
        p_phi[i] = q_dot(state.covariance[i], phi, CTRL_SIZE + 1,
                         F_COVARIANCE + F_REGRESS_PHI, F_RLSE_P_PHI, state.sat[SIG_RLSE_P_PHI]);
    }
    phi_p_phi = q_dot(phi, p_phi, CTRL_SIZE + 1, F_REGRESS_PHI + F_RLSE_P_PHI,  /* phi' P phi */
                      F_RLSE_PHI_P_PHI, state.sat[SIG_RLSE_PHI_P_PHI]);
    t[0] = T1(ONE_RLSE_DENOMINATOR, F_RLSE_DENOMINATOR);
    t[1] = T1(phi_p_phi, F_RLSE_PHI_P_PHI);
    denominator = q_lincomb(t, 2, F_RLSE_DENOMINATOR, state.sat[SIG_RLSE_DENOMINATOR]);
    alpha = q_div(ONE_RLSE_DENOMINATOR, F_RLSE_DENOMINATOR, denominator, F_RLSE_DENOMINATOR,
                  F_RLSE_ALPHA, state.sat[SIG_RLSE_ALPHA]);               /* 1 / (1 + s) */
    for (j = 0; j <= CTRL_SIZE; ++j) {
        gain[j] = q_dot(&alpha, &p_phi[j], 1, F_RLSE_ALPHA + F_RLSE_P_PHI, F_RLSE_GAIN,
                        state.sat[SIG_RLSE_GAIN]);
    }
    for (i = 0; i < CTRL_SIZE; ++i) {             /* y - Theta phi, phi's last entry being 1 */
#if F_REGRESS_Y == F_THETA_C && F_THETA_E + F_REGRESS_PHI > F_REGRESS_Y \
    && F_THETA_E + F_REGRESS_PHI - F_REGRESS_Y <= 30
        /* q_lincomb's sum, written out: the two words aligned by k <= 30 bits stay below
         * 2^62 (nothing saturates), then the negated products in order */
        int64_t acc = q_shl64((int64_t)y[i] - state.theta_c[i],
                              F_THETA_E + F_REGRESS_PHI - F_REGRESS_Y);
        for (j = 0; j < CTRL_SIZE; ++j) {
            acc = q_acc_product(acc, -q_smul64(state.theta_e[i][j], phi[j]),
                                &state.sat[SIG_RLSE_ERROR][SAT_ACC]);
        }
        error[i] = q_narrow(acc, F_THETA_E + F_REGRESS_PHI - F_RLSE_ERROR,
                            &state.sat[SIG_RLSE_ERROR][SAT_WORD]);
#else
        t[0] = T1(y[i], F_REGRESS_Y);
        t[1] = T1_NEG(state.theta_c[i], F_THETA_C);
        for (j = 0; j < CTRL_SIZE; ++j) {
            t[2 + j] = T2_NEG(state.theta_e[i][j], F_THETA_E, phi[j], F_REGRESS_PHI);
        }
        error[i] = q_lincomb(t, CTRL_SIZE + 2, F_RLSE_ERROR, state.sat[SIG_RLSE_ERROR]);
#endif
    }
    for (i = 0; i < CTRL_SIZE; ++i) {                  /* Theta += alpha (y - Theta phi) (P phi)' */
        for (j = 0; j < CTRL_SIZE; ++j) {
            state.theta_e[i][j] = q_add_product(state.theta_e[i][j], F_THETA_E, error[i],
                                                gain[j], F_RLSE_ERROR + F_RLSE_GAIN, 0,
                                                F_THETA_E, state.sat[SIG_THETA_E]);
        }
        state.theta_c[i] = q_add_product(state.theta_c[i], F_THETA_C, error[i], gain[CTRL_SIZE],
                                         F_RLSE_ERROR + F_RLSE_GAIN, 0, F_THETA_C,
                                         state.sat[SIG_THETA_C]);
    }
    for (i = 0; i <= CTRL_SIZE; ++i) {           /* the diagonal first: it decides a reset */
        diagonal[i] = covariance_update(i, i, gain, p_phi);
        if (diagonal[i] > P_RESET_COVARIANCE) {
            reset = 1;
        }
    }
    if (reset) {
        for (i = 0; i <= CTRL_SIZE; ++i) {
            for (j = 0; j <= CTRL_SIZE; ++j) {
                state.covariance[i][j] = i == j ? P0_COVARIANCE : 0;
            }
        }
        state.rlse_resets = count_event(state.rlse_resets);
        return;
    }
    for (i = 0; i <= CTRL_SIZE; ++i) {           /* P on its upper triangle, mirrored */
        for (j = i + 1; j <= CTRL_SIZE; ++j) {
            state.covariance[i][j] = covariance_update(i, j, gain, p_phi);
            state.covariance[j][i] = state.covariance[i][j];
        }
        state.covariance[i][i] = diagonal[i];
    }
}

/* ---- (4.7)-(4.8) A^e [bracket; 0] + c^e as one solve: E x = w --------------------------- */

/* x = E^-1 w with w = [bracket; 0] - theta_c / T, in F_SLOW_RIGHT: x = [tau_slow; Ks eps_qs].
 * A singular E is counted and solved with the last E that was not. */
static void slow_solve(const int32_t bracket[CTRL_N], int32_t x[CTRL_SIZE])
{
    int32_t rhs[CTRL_SIZE][CTRL_SIZE];               /* column 0 only, F_SLOW_RHS */
    int32_t solution[CTRL_SIZE][CTRL_SIZE];          /* column 0 only, F_SLOW_RIGHT */
    static const int32_t minus_inv_period = MINUS_INV_PERIOD;
    size_t i;
    for (i = 0; i < CTRL_SIZE; ++i) {
        if (i < CTRL_N) {
            rhs[i][0] = q_add_product(bracket[i], F_BRACKET, state.theta_c[i], MINUS_INV_PERIOD,
                                      F_THETA_C + F_INV_PERIOD, 0, F_SLOW_RHS,
                                      state.sat[SIG_SLOW_RHS]);
        } else {
            rhs[i][0] = q_dot(&state.theta_c[i], &minus_inv_period, 1, F_THETA_C + F_INV_PERIOD,
                              F_SLOW_RHS, state.sat[SIG_SLOW_RHS]);
        }
    }
    /* Gaussian elimination with back substitution (linalg: back_substitution=True) */
    if (gauss_solve(CTRL_SIZE, 1, 1, (const int32_t (*)[CTRL_SIZE])state.theta_e, F_THETA_E,
                    (const int32_t (*)[CTRL_SIZE])rhs, F_SLOW_RHS, F_SLOW_LEFT, F_SLOW_RIGHT,
                    F_SLOW_PIVOT_INVERSE, PIVOT_MIN_SLOW, state.sat[SIG_SLOW_LEFT],
                    state.sat[SIG_SLOW_RIGHT], state.sat[SIG_SLOW_PIVOT_INVERSE], solution)) {
        size_t j;
        for (i = 0; i < CTRL_SIZE; ++i) {
            for (j = 0; j < CTRL_SIZE; ++j) {
                state.last_good_e[i][j] = state.theta_e[i][j];
            }
        }
    } else {
        state.inversion_faults = count_event(state.inversion_faults);
        if (!gauss_solve(CTRL_SIZE, 1, 1, (const int32_t (*)[CTRL_SIZE])state.last_good_e,
                         F_THETA_E, (const int32_t (*)[CTRL_SIZE])rhs, F_SLOW_RHS, F_SLOW_LEFT,
                         F_SLOW_RIGHT, F_SLOW_PIVOT_INVERSE, PIVOT_MIN_SLOW,
                         state.sat[SIG_SLOW_LEFT], state.sat[SIG_SLOW_RIGHT],
                         state.sat[SIG_SLOW_PIVOT_INVERSE], solution)) {
            for (i = 0; i < CTRL_SIZE; ++i) {     /* only if the initial estimate was singular */
                solution[i][0] = 0;
            }
        }
    }
    for (i = 0; i < CTRL_SIZE; ++i) {
        x[i] = solution[i][0];
    }
}

/* ---- (3.8) fast gains, minimum-norm: K = E_ep^T (E_ep E_ep^T)^-1 R / T^2 ----------------- */

static void fast_gains(void)
{
    int32_t spring[CTRL_M][CTRL_M];
    int32_t rhs1[CTRL_M][CTRL_M];
    int32_t rhs2[CTRL_M][CTRL_M];
    int32_t gram[CTRL_SIZE][CTRL_SIZE];
    int32_t gram_inverse[CTRL_SIZE][CTRL_SIZE];
    int32_t solve[CTRL_N][CTRL_M];
    size_t i;
    size_t j;
    /* S = I + E_ee T^2 Ks, R1 = S g1 + o1 I, R2 = S g2 + o2 I: each entry q_lincomb of one
     * product and, on the diagonal, one word (q_add_product; a sum of two terms is the same
     * in either order, saturation included) */
    for (i = 0; i < CTRL_M; ++i) {
        for (j = 0; j < CTRL_M; ++j) {
            const int32_t *e = &state.theta_e[CTRL_N + i][CTRL_N + j];
            spring[i][j] = i == j
                ? q_add_product(ONE_FAST_SPRING, F_FAST_SPRING, *e, SPRING_T2[j],
                                F_THETA_E + F_SPRING_T2, 0, F_FAST_SPRING,
                                state.sat[SIG_FAST_SPRING])
                : q_dot(e, &SPRING_T2[j], 1, F_THETA_E + F_SPRING_T2, F_FAST_SPRING,
                        state.sat[SIG_FAST_SPRING]);
        }
    }
    for (i = 0; i < CTRL_M; ++i) {
        for (j = 0; j < CTRL_M; ++j) {
            static const int32_t gain1 = FAST_RHS1_GAIN;
            static const int32_t gain2 = FAST_RHS2_GAIN;
            if (i == j) {
                rhs1[i][j] = q_add_product(FAST_RHS1_OFFSET, F_FAST_RHS, spring[i][j], gain1,
                                           F_FAST_SPRING + F_FAST_RHS, 0, F_FAST_RHS1,
                                           state.sat[SIG_FAST_RHS1]);
                rhs2[i][j] = q_add_product(FAST_RHS2_OFFSET, F_FAST_RHS, spring[i][j], gain2,
                                           F_FAST_SPRING + F_FAST_RHS, 0, F_FAST_RHS2,
                                           state.sat[SIG_FAST_RHS2]);
            } else {
                rhs1[i][j] = q_dot(&spring[i][j], &gain1, 1, F_FAST_SPRING + F_FAST_RHS,
                                   F_FAST_RHS1, state.sat[SIG_FAST_RHS1]);
                rhs2[i][j] = q_dot(&spring[i][j], &gain2, 1, F_FAST_SPRING + F_FAST_RHS,
                                   F_FAST_RHS2, state.sat[SIG_FAST_RHS2]);
            }
        }
    }
    for (i = 0; i < CTRL_M; ++i) {                                     /* E_ep E_ep^T */
        for (j = 0; j < CTRL_M; ++j) {
            gram[i][j] = q_dot(state.theta_e[CTRL_N + i], state.theta_e[CTRL_N + j], CTRL_N,
                               F_THETA_E + F_THETA_E, F_FAST_GRAM, state.sat[SIG_FAST_GRAM]);
        }
    }
    if (!gauss_jordan_inverse(CTRL_M, (const int32_t (*)[CTRL_SIZE])gram, F_FAST_GRAM,
                              F_FAST_GRAM_INVERSE_LEFT, F_FAST_GRAM_INVERSE_RIGHT,
                              F_FAST_GRAM_INVERSE_PIVOT_INVERSE, PIVOT_MIN_GRAM,
                              state.sat[SIG_FAST_GRAM_INVERSE_LEFT],
                              state.sat[SIG_FAST_GRAM_INVERSE_RIGHT],
                              state.sat[SIG_FAST_GRAM_INVERSE_PIVOT_INVERSE], gram_inverse)) {
        state.gain_faults = count_event(state.gain_faults);
        return;
    }
    /* the three products below are sums of products of one format: q_dot over a column */
    for (i = 0; i < CTRL_N; ++i) {                                     /* E_ep^T G^-1 */
        for (j = 0; j < CTRL_M; ++j) {
            solve[i][j] = q_narrow(q_acc_dot(0, &state.theta_e[CTRL_N][i], CTRL_SIZE,
                                             &gram_inverse[0][j], CTRL_SIZE, CTRL_M,
                                             &state.sat[SIG_FAST_SOLVE][SAT_ACC]),
                                   F_THETA_E + F_FAST_GRAM_INVERSE_RIGHT - F_FAST_SOLVE,
                                   &state.sat[SIG_FAST_SOLVE][SAT_WORD]);
        }
    }
    for (i = 0; i < CTRL_N; ++i) {
        for (j = 0; j < CTRL_M; ++j) {
            state.gain1[i][j] = q_narrow(q_acc_dot(0, solve[i], 1, &rhs1[0][j], CTRL_M, CTRL_M,
                                                   &state.sat[SIG_FAST_GAIN1][SAT_ACC]),
                                         F_FAST_SOLVE + F_FAST_RHS1 - F_FAST_GAIN1,
                                         &state.sat[SIG_FAST_GAIN1][SAT_WORD]);
            state.gain2[i][j] = q_narrow(q_acc_dot(0, solve[i], 1, &rhs2[0][j], CTRL_M, CTRL_M,
                                                   &state.sat[SIG_FAST_GAIN2][SAT_ACC]),
                                         F_FAST_SOLVE + F_FAST_RHS2 - F_FAST_GAIN2,
                                         &state.sat[SIG_FAST_GAIN2][SAT_WORD]);
        }
    }
}

/* ---- the step ---------------------------------------------------------------------------- */

void ctrl_init(void)
{
    size_t i;
    size_t j;
    size_t k;
    for (i = 0; i < CTRL_SIZE; ++i) {
        for (j = 0; j < CTRL_SIZE; ++j) {
            state.theta_e[i][j] = THETA_E0[i][j];
            state.last_good_e[i][j] = THETA_E0[i][j];
        }
        state.theta_c[i] = THETA_C0[i];
    }
    for (i = 0; i <= CTRL_SIZE; ++i) {
        for (j = 0; j <= CTRL_SIZE; ++j) {
            state.covariance[i][j] = i == j ? P0_COVARIANCE : 0;
        }
    }
    for (i = 0; i < CTRL_N; ++i) {
        for (j = 0; j < CTRL_M; ++j) {
            state.gain1[i][j] = 0;
            state.gain2[i][j] = 0;
        }
        state.endpoint_1[i] = 0;
        state.endpoint_2[i] = 0;
        state.setpoint_1[i] = SETPOINT0[i];
        state.setpoint_2[i] = SETPOINT0[i];
        state.torque_1[i] = HOLDING_TORQUE0[i];
        state.torque_2[i] = HOLDING_TORQUE0[i];
        state.excitation_phase[i] = 0;
    }
    for (i = 0; i < CTRL_M; ++i) {
        state.deflection_1[i] = 0;
        state.deflection_2[i] = 0;
    }
    state.primed = 0;
    state.last_step = (int32_t)STEP_MASK;             /* "step -1": step 0 is the next */
    state.consecutive = HISTORY_DEPTH;                /* the rest before t = 0 */
    state.steps = 0;
    state.rlse_resets = 0;
    state.inversion_faults = 0;
    state.gain_faults = 0;
    for (i = 0; i < CTRL_SIGNALS; ++i) {
        for (k = 0; k < SAT_KINDS; ++k) {
            state.sat[i][k] = 0;
        }
    }
}

/* ---- histories: the path start, a resume, a gap ---------------------------------------- */

/* Fill the histories from the current measurement. sp NULL: the path start (at rest before
 * t = 0: the initial setpoints and holding torque stay; consecutive samples); otherwise a
 * resume: the setpoint history is the setpoint as received, nothing before counts. */
static void prime(const int32_t endpoint[CTRL_N], const int32_t deflection[CTRL_M],
                  const setpoint *sp)
{
    size_t i;
    for (i = 0; i < CTRL_N; ++i) {
        state.endpoint_1[i] = endpoint[i];
        state.endpoint_2[i] = endpoint[i];
        if (sp != NULL) {
            state.setpoint_1[i] = sp->p[i];
            state.setpoint_2[i] = sp->p[i];
        }
    }
    for (i = 0; i < CTRL_M; ++i) {
        state.deflection_1[i] = deflection[i];
        state.deflection_2[i] = deflection[i];
    }
    state.consecutive = sp == NULL ? HISTORY_DEPTH : 0;
    state.primed = 1;
}

/* gap periods lost since the last step (gap guard): the samples at k-1 and k-2 on the line from
 * the last sample (k - gap - 1) to this one, the setpoints p^d_k, p^d_{k-1} on the line from
 * the last received (p^d_{k-gap}) to this one (p^d_{k+1}); the plant held the last torque over
 * the gap, so it is the torque history; the RLSE waits for three consecutive samples. */
static void bridge(const int32_t endpoint[CTRL_N], const int32_t deflection[CTRL_M],
                   const setpoint *sp, uint32_t gap)
{
    uint32_t span = gap + 1u;
    size_t i;
    for (i = 0; i < CTRL_N; ++i) {
        int32_t last = state.endpoint_1[i];
        int32_t last_pd = state.setpoint_1[i];
        state.endpoint_1[i] = interpolate(last, endpoint[i], gap, span);
        state.endpoint_2[i] = interpolate(last, endpoint[i], gap - 1u, span);
        state.setpoint_1[i] = interpolate(last_pd, sp->p[i], gap, span);
        state.setpoint_2[i] = interpolate(last_pd, sp->p[i], gap - 1u, span);
        state.torque_2[i] = state.torque_1[i];
    }
    for (i = 0; i < CTRL_M; ++i) {
        int32_t last = state.deflection_1[i];
        state.deflection_1[i] = interpolate(last, deflection[i], gap, span);
        state.deflection_2[i] = interpolate(last, deflection[i], gap - 1u, span);
    }
    state.consecutive = 0;
}

void ctrl_resume(void)
{
    state.primed = 0;
}

/* ---- (4.1)-(4.4) regression from three consecutive samples, then (4.6) ------------------ */

static void regression_update(const int32_t endpoint[CTRL_N], const int32_t deflection[CTRL_M])
{
    int32_t z[3][CTRL_SIZE];          /* [p; eps] at k, k-1, k-2 */
    int32_t y[CTRL_SIZE];
    int32_t phi[CTRL_SIZE + 1];
    q_term t[3];
    size_t i;
    size_t j;

    /* y = D2 z / T, phi = [T tau; -(T Ks + Kd) eps + Kd eps'; 1] */
    for (i = 0; i < CTRL_N; ++i) {
        z[0][i] = endpoint[i];
        z[1][i] = state.endpoint_1[i];
        z[2][i] = state.endpoint_2[i];
    }
    for (i = 0; i < CTRL_M; ++i) {
        z[0][CTRL_N + i] = deflection[i];
        z[1][CTRL_N + i] = state.deflection_1[i];
        z[2][CTRL_N + i] = state.deflection_2[i];
    }
    for (i = 0; i < CTRL_SIZE; ++i) {
        int f_z = i < CTRL_N ? F_ENDPOINT : F_DEFLECTION;
        t[0] = T2(z[0][i], f_z, INV_PERIOD, F_INV_PERIOD);
        t[1] = T2(z[1][i], f_z, MINUS_TWO_INV_PERIOD, F_INV_PERIOD);
        t[2] = T2(z[2][i], f_z, INV_PERIOD, F_INV_PERIOD);
        y[i] = q_lincomb(t, 3, F_REGRESS_Y, state.sat[SIG_REGRESS_Y]);
    }
    for (i = 0; i < CTRL_N; ++i) {
        t[0] = T2(state.torque_1[i], F_TORQUE, TORQUE_PERIOD, F_TORQUE_PERIOD);
        t[1] = T2(state.torque_2[i], F_TORQUE, TORQUE_PERIOD, F_TORQUE_PERIOD);
        phi[i] = q_lincomb(t, CTRL_REGRESSOR_ZOH ? 2 : 1, F_REGRESS_PHI,
                           state.sat[SIG_REGRESS_PHI]);
    }
    for (j = 0; j < CTRL_M; ++j) {
        t[0] = T2(deflection[j], F_DEFLECTION, SPRING_REGRESSOR[j], F_SPRING_REGRESSOR);
        t[1] = T2(state.deflection_1[j], F_DEFLECTION, DAMPING_REGRESSOR[j],
                  F_DAMPING_REGRESSOR);
        phi[CTRL_N + j] = q_lincomb(t, 2, F_REGRESS_PHI, state.sat[SIG_REGRESS_PHI]);
    }
    phi[CTRL_SIZE] = ONE_REGRESS_PHI;
    rlse_update(phi, y);
}

/* ---- the step ---------------------------------------------------------------------------- */

void ctrl_step(const sensor_sample *in, const setpoint *sp, uint16_t step, torque_cmd *out)
{
    int32_t endpoint[CTRL_N];
    int32_t deflection[CTRL_M];
    int32_t bracket[CTRL_N];
    int32_t slow[CTRL_SIZE];          /* [tau_slow; Ks eps_qs], F_SLOW_RIGHT */
    int32_t tau_fast[CTRL_N];
    int32_t qs[CTRL_M];
    int32_t offset1[CTRL_M];          /* eps_k + eps_qs, F_FAST_OFFSET */
    int32_t offset2[CTRL_M];          /* eps_{k-1} + eps_qs */
    int32_t torque[CTRL_N];
    q_term t[2 * CTRL_M + 5];
    /* periods lost before this step: 0 when step is the last + 1 */
    uint32_t gap = ((uint32_t)step - (uint32_t)state.last_step - 1u) & STEP_MASK;
    int update;
    size_t i;
    size_t j;

    kinematics(in, endpoint, deflection);
    if (!state.primed) {
        /* the path start (at rest before t = 0), or a resume / a restart in mid-path */
        prime(endpoint, deflection, gap == 0u && state.steps == 0 ? NULL : sp);
    } else if (gap != 0u) {
        bridge(endpoint, deflection, sp, gap);
    }
    state.last_step = (int32_t)step;
    update = state.consecutive >= HISTORY_DEPTH;
    if (state.consecutive < HISTORY_DEPTH) {
        state.consecutive += 1;
    }
    if (update) {
        regression_update(endpoint, deflection);
    }

    fast_gains();

    /* (4.7) slow control: the bracket on p^d_k, p^d_{k-1}, p^d_{k-2}, p_k, p_{k-1} */
    for (i = 0; i < CTRL_N; ++i) {
        t[0] = T2(sp->p[i], F_ENDPOINT, BRACKET[0], F_BRACKET_COEFF);
        t[1] = T2(state.setpoint_1[i], F_ENDPOINT, BRACKET[1], F_BRACKET_COEFF);
        t[2] = T2(state.setpoint_2[i], F_ENDPOINT, BRACKET[2], F_BRACKET_COEFF);
        t[3] = T2(endpoint[i], F_ENDPOINT, BRACKET[3], F_BRACKET_COEFF);
        t[4] = T2(state.endpoint_1[i], F_ENDPOINT, BRACKET[4], F_BRACKET_COEFF);
        bracket[i] = q_lincomb(t, 5, F_BRACKET, state.sat[SIG_BRACKET]);
    }
    slow_solve(bracket, slow);

    /* (4.8) fast control: K1 eps_k + K2 eps_{k-1} + (K1 + K2) eps_qs as K1 (eps_k + eps_qs)
     * + K2 (eps_{k-1} + eps_qs); the large cancelling products share one accumulator */
    for (j = 0; j < CTRL_M; ++j) {
        t[0] = T2(slow[CTRL_N + j], F_SLOW_RIGHT, INV_STIFFNESS[j], F_INV_STIFFNESS);
        qs[j] = q_lincomb(t, 1, F_QUASI_STATIC_DEFLECTION,
                          state.sat[SIG_QUASI_STATIC_DEFLECTION]);
        t[0] = T1(deflection[j], F_DEFLECTION);
        t[1] = T1(qs[j], F_QUASI_STATIC_DEFLECTION);
        offset1[j] = q_lincomb(t, 2, F_FAST_OFFSET, state.sat[SIG_FAST_OFFSET]);
        t[0] = T1(state.deflection_1[j], F_DEFLECTION);
        offset2[j] = q_lincomb(t, 2, F_FAST_OFFSET, state.sat[SIG_FAST_OFFSET]);
    }
    for (i = 0; i < CTRL_N; ++i) {
#if F_FAST_GAIN1 == F_FAST_GAIN2
        /* one format: the 2m products summed in one accumulator, as q_lincomb sums them */
        int64_t acc = q_acc_dot(0, state.gain1[i], 1, offset1, 1, CTRL_M,
                                &state.sat[SIG_TAU_FAST][SAT_ACC]);
        acc = q_acc_dot(acc, state.gain2[i], 1, offset2, 1, CTRL_M,
                        &state.sat[SIG_TAU_FAST][SAT_ACC]);
        tau_fast[i] = q_narrow(acc, F_FAST_GAIN1 + F_FAST_OFFSET - F_TAU_FAST,
                               &state.sat[SIG_TAU_FAST][SAT_WORD]);
#else
        for (j = 0; j < CTRL_M; ++j) {
            t[j] = T2(state.gain1[i][j], F_FAST_GAIN1, offset1[j], F_FAST_OFFSET);
            t[CTRL_M + j] = T2(state.gain2[i][j], F_FAST_GAIN2, offset2[j], F_FAST_OFFSET);
        }
        tau_fast[i] = q_lincomb(t, 2 * CTRL_M, F_TAU_FAST, state.sat[SIG_TAU_FAST]);
#endif
    }

    /* tau = tau_bar + tau_hat + excitation, within the actuator limits */
    for (i = 0; i < CTRL_N; ++i) {
        int32_t phase = state.excitation_phase[i];
        int32_t total;
        t[0] = T1(slow[i], F_SLOW_RIGHT);
        t[1] = T1(tau_fast[i], F_TAU_FAST);
        t[2] = T1(EXCITATION[i][phase], F_TORQUE);
        total = q_lincomb(t, 3, F_TORQUE, state.sat[SIG_TORQUE]);
        torque[i] = q_clamp(total, TORQUE_LIMIT[i], state.sat[SIG_TORQUE]);
        state.excitation_phase[i] = (phase + 1) % (int32_t)EXCITATION_PERIOD[i];
    }

    for (i = 0; i < CTRL_N; ++i) {
        state.endpoint_2[i] = state.endpoint_1[i];
        state.endpoint_1[i] = endpoint[i];
        state.setpoint_2[i] = state.setpoint_1[i];
        state.setpoint_1[i] = sp->p[i];
        state.torque_2[i] = state.torque_1[i];
        state.torque_1[i] = torque[i];
        out->tau[i] = torque[i];
    }
    for (i = 0; i < CTRL_M; ++i) {
        state.deflection_2[i] = state.deflection_1[i];
        state.deflection_1[i] = deflection[i];
    }
    state.steps = count_event(state.steps);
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

size_t ctrl_state_words(int32_t *out, size_t capacity)
{
    size_t at = 0;
    at = put_words(out, at, capacity, &state.theta_e[0][0], CTRL_SIZE * CTRL_SIZE);
    at = put_words(out, at, capacity, state.theta_c, CTRL_SIZE);
    at = put_words(out, at, capacity, &state.covariance[0][0],
                   (CTRL_SIZE + 1) * (CTRL_SIZE + 1));
    at = put_words(out, at, capacity, &state.last_good_e[0][0], CTRL_SIZE * CTRL_SIZE);
    at = put_words(out, at, capacity, &state.gain1[0][0], CTRL_N * CTRL_M);
    at = put_words(out, at, capacity, &state.gain2[0][0], CTRL_N * CTRL_M);
    at = put_words(out, at, capacity, state.endpoint_1, CTRL_N);
    at = put_words(out, at, capacity, state.endpoint_2, CTRL_N);
    at = put_words(out, at, capacity, state.deflection_1, CTRL_M);
    at = put_words(out, at, capacity, state.deflection_2, CTRL_M);
    at = put_words(out, at, capacity, state.setpoint_1, CTRL_N);
    at = put_words(out, at, capacity, state.setpoint_2, CTRL_N);
    at = put_words(out, at, capacity, state.torque_1, CTRL_N);
    at = put_words(out, at, capacity, state.torque_2, CTRL_N);
    at = put_words(out, at, capacity, state.excitation_phase, CTRL_N);
    at = put_words(out, at, capacity, &state.primed, 1);
    at = put_words(out, at, capacity, &state.last_step, 1);
    at = put_words(out, at, capacity, &state.consecutive, 1);
    at = put_words(out, at, capacity, &state.steps, 1);
    at = put_words(out, at, capacity, &state.rlse_resets, 1);
    at = put_words(out, at, capacity, &state.inversion_faults, 1);
    at = put_words(out, at, capacity, &state.gain_faults, 1);
    return at;
}

size_t ctrl_saturation_counts(uint32_t *out, size_t capacity)
{
    size_t i;
    size_t k;
    size_t at = 0;
    for (i = 0; i < CTRL_SIGNALS; ++i) {
        for (k = 0; k < SAT_KINDS; ++k) {
            if (at < capacity) {
                out[at] = state.sat[i][k];
            }
            ++at;
        }
    }
    return at;
}

uint32_t ctrl_saturation_total(void)
{
    uint32_t total = 0;
    size_t i;
    size_t k;
    for (i = 0; i < CTRL_SIGNALS; ++i) {
        for (k = 0; k < SAT_KINDS; ++k) {
            total = UINT32_MAX - total < state.sat[i][k] ? UINT32_MAX : total + state.sat[i][k];
        }
    }
    return total;
}

int32_t ctrl_rlse_resets(void)
{
    return state.rlse_resets;
}

/* ---- constants ----------------------------------------------------------------------------
 * Every constant of ctrl_config.h and ctrl_constants.h as int32 words (uint8 arrays widened),
 * read from the very arrays and macros this file computes with, in the order of
 * codegen/constant_words.py (the table both this function and the plant's expected digest are
 * made from). The protocol digests them (STATUS page CONSTANTS), so a constant that never
 * enters the state still shows when it differs from its description by one LSB. The arrays
 * are read through volatile pointers: from the very bytes of the image, never from copies the
 * compiler folded into this function. */

static size_t put_constant_words(int32_t *out, size_t at, size_t capacity,
                                 const volatile int32_t *words, size_t count)
{
    size_t i;
    for (i = 0; i < count && at + i < capacity; ++i) {
        out[at + i] = words[i];
    }
    return at + count;
}

static size_t put_bytes(int32_t *out, size_t at, size_t capacity,
                        const volatile uint8_t *values, size_t count)
{
    size_t i;
    for (i = 0; i < count && at + i < capacity; ++i) {
        out[at + i] = (int32_t)values[i];
    }
    return at + count;
}

static size_t put_value(int32_t *out, size_t at, size_t capacity, int32_t value)
{
    if (at < capacity) {
        out[at] = value;
    }
    return at + 1u;
}

size_t ctrl_constant_words(int32_t *out, size_t capacity)
{
    size_t at = 0;
    at = put_value(out, at, capacity, (int32_t)(CTRL_N));
    at = put_value(out, at, capacity, (int32_t)(CTRL_M));
    at = put_value(out, at, capacity, (int32_t)(CTRL_SIZE));
    at = put_value(out, at, capacity, (int32_t)(CTRL_BODIES));
    at = put_value(out, at, capacity, (int32_t)(CTRL_REGRESSOR_ZOH));
    at = put_value(out, at, capacity, (int32_t)(CTRL_ENDPOINT_ANGLES));
    at = put_value(out, at, capacity, (int32_t)(CTRL_STATE_WORDS));
    at = put_value(out, at, capacity, (int32_t)(CTRL_EXCITATION_MAX_PERIOD));
    at = put_value(out, at, capacity, (int32_t)(F_BRACKET));
    at = put_value(out, at, capacity, (int32_t)(F_CONST_BRACKET));
    at = put_value(out, at, capacity, (int32_t)(F_CONST_DAMPING_REGRESSOR));
    at = put_value(out, at, capacity, (int32_t)(F_CONST_FAST_RHS));
    at = put_value(out, at, capacity, (int32_t)(F_CONST_INV_FORGETTING));
    at = put_value(out, at, capacity, (int32_t)(F_CONST_INV_PERIOD));
    at = put_value(out, at, capacity, (int32_t)(F_CONST_INV_STIFFNESS));
    at = put_value(out, at, capacity, (int32_t)(F_CONST_LINK_LENGTH));
    at = put_value(out, at, capacity, (int32_t)(F_CONST_SPRING_REGRESSOR));
    at = put_value(out, at, capacity, (int32_t)(F_CONST_SPRING_T2));
    at = put_value(out, at, capacity, (int32_t)(F_CONST_TORQUE_PERIOD));
    at = put_value(out, at, capacity, (int32_t)(F_COVARIANCE));
    at = put_value(out, at, capacity, (int32_t)(F_COVARIANCE_UPDATE));
    at = put_value(out, at, capacity, (int32_t)(F_DEFLECTION));
    at = put_value(out, at, capacity, (int32_t)(F_ENDPOINT));
    at = put_value(out, at, capacity, (int32_t)(F_FAST_GAIN1));
    at = put_value(out, at, capacity, (int32_t)(F_FAST_GAIN2));
    at = put_value(out, at, capacity, (int32_t)(F_FAST_GRAM));
    at = put_value(out, at, capacity, (int32_t)(F_FAST_GRAM_INVERSE_LEFT));
    at = put_value(out, at, capacity, (int32_t)(F_FAST_GRAM_INVERSE_PIVOT_INVERSE));
    at = put_value(out, at, capacity, (int32_t)(F_FAST_GRAM_INVERSE_RIGHT));
    at = put_value(out, at, capacity, (int32_t)(F_FAST_OFFSET));
    at = put_value(out, at, capacity, (int32_t)(F_FAST_RHS1));
    at = put_value(out, at, capacity, (int32_t)(F_FAST_RHS2));
    at = put_value(out, at, capacity, (int32_t)(F_FAST_SOLVE));
    at = put_value(out, at, capacity, (int32_t)(F_FAST_SPRING));
    at = put_value(out, at, capacity, (int32_t)(F_QUASI_STATIC_DEFLECTION));
    at = put_value(out, at, capacity, (int32_t)(F_REGRESS_PHI));
    at = put_value(out, at, capacity, (int32_t)(F_REGRESS_Y));
    at = put_value(out, at, capacity, (int32_t)(F_RLSE_ALPHA));
    at = put_value(out, at, capacity, (int32_t)(F_RLSE_DENOMINATOR));
    at = put_value(out, at, capacity, (int32_t)(F_RLSE_ERROR));
    at = put_value(out, at, capacity, (int32_t)(F_RLSE_GAIN));
    at = put_value(out, at, capacity, (int32_t)(F_RLSE_P_PHI));
    at = put_value(out, at, capacity, (int32_t)(F_RLSE_PHI_P_PHI));
    at = put_value(out, at, capacity, (int32_t)(F_SLOW_LEFT));
    at = put_value(out, at, capacity, (int32_t)(F_SLOW_PIVOT_INVERSE));
    at = put_value(out, at, capacity, (int32_t)(F_SLOW_RIGHT));
    at = put_value(out, at, capacity, (int32_t)(F_SLOW_RHS));
    at = put_value(out, at, capacity, (int32_t)(F_TAU_FAST));
    at = put_value(out, at, capacity, (int32_t)(F_THETA_C));
    at = put_value(out, at, capacity, (int32_t)(F_THETA_E));
    at = put_value(out, at, capacity, (int32_t)(F_TORQUE));
    at = put_bytes(out, at, capacity, CHAIN_ORDER, 3u);
    at = put_constant_words(out, at, capacity, LINK_LENGTH, 3u);
    at = put_value(out, at, capacity, (int32_t)(F_LINK_LENGTH));
    at = put_value(out, at, capacity, (int32_t)(TORQUE_PERIOD));
    at = put_value(out, at, capacity, (int32_t)(F_TORQUE_PERIOD));
    at = put_constant_words(out, at, capacity, SPRING_REGRESSOR, 1u);
    at = put_value(out, at, capacity, (int32_t)(F_SPRING_REGRESSOR));
    at = put_constant_words(out, at, capacity, DAMPING_REGRESSOR, 1u);
    at = put_value(out, at, capacity, (int32_t)(F_DAMPING_REGRESSOR));
    at = put_value(out, at, capacity, (int32_t)(INV_PERIOD));
    at = put_value(out, at, capacity, (int32_t)(MINUS_TWO_INV_PERIOD));
    at = put_value(out, at, capacity, (int32_t)(MINUS_INV_PERIOD));
    at = put_value(out, at, capacity, (int32_t)(F_INV_PERIOD));
    at = put_value(out, at, capacity, (int32_t)(INV_FORGETTING));
    at = put_value(out, at, capacity, (int32_t)(F_INV_FORGETTING));
    at = put_constant_words(out, at, capacity, BRACKET, 5u);
    at = put_value(out, at, capacity, (int32_t)(F_BRACKET_COEFF));
    at = put_constant_words(out, at, capacity, INV_STIFFNESS, 1u);
    at = put_value(out, at, capacity, (int32_t)(F_INV_STIFFNESS));
    at = put_constant_words(out, at, capacity, SPRING_T2, 1u);
    at = put_value(out, at, capacity, (int32_t)(F_SPRING_T2));
    at = put_value(out, at, capacity, (int32_t)(FAST_RHS1_GAIN));
    at = put_value(out, at, capacity, (int32_t)(FAST_RHS1_OFFSET));
    at = put_value(out, at, capacity, (int32_t)(FAST_RHS2_GAIN));
    at = put_value(out, at, capacity, (int32_t)(FAST_RHS2_OFFSET));
    at = put_value(out, at, capacity, (int32_t)(F_FAST_RHS));
    at = put_value(out, at, capacity, (int32_t)(PI_Q29));
    at = put_value(out, at, capacity, (int32_t)(P0_COVARIANCE));
    at = put_value(out, at, capacity, (int32_t)(P_RESET_COVARIANCE));
    at = put_value(out, at, capacity, (int32_t)(ONE_REGRESS_PHI));
    at = put_value(out, at, capacity, (int32_t)(ONE_FAST_SPRING));
    at = put_value(out, at, capacity, (int32_t)(ONE_RLSE_DENOMINATOR));
    at = put_value(out, at, capacity, (int32_t)(PIVOT_MIN_SLOW));
    at = put_value(out, at, capacity, (int32_t)(PIVOT_MIN_GRAM));
    at = put_constant_words(out, at, capacity, TORQUE_LIMIT, 2u);
    at = put_bytes(out, at, capacity, EXCITATION_PERIOD, 2u);
    at = put_constant_words(out, at, capacity, &EXCITATION[0][0], 10u);
    at = put_constant_words(out, at, capacity, &THETA_E0[0][0], 9u);
    at = put_constant_words(out, at, capacity, THETA_C0, 3u);
    at = put_constant_words(out, at, capacity, SETPOINT0, 2u);
    at = put_constant_words(out, at, capacity, HOLDING_TORQUE0, 2u);
    return at;
}
