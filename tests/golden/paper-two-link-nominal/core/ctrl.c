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
    int32_t gain1[CTRL_N][CTRL_M];                   /* last good K1_hat, F_FAST_GAIN1 */
    int32_t gain2[CTRL_N][CTRL_M];                   /* last good K2_hat, F_FAST_GAIN2 */
    int32_t theta_applied[CTRL_THETA];               /* what the law applies, F_EST_THETA_APPLIED */
    int32_t endpoint_1[CTRL_N];                      /* p_{k-1}, F_ENDPOINT */
    int32_t deflection_1[CTRL_M];                    /* eps_{k-1}, F_DEFLECTION */
    int32_t setpoint_1[CTRL_N];                      /* p^d_{k-1}, F_ENDPOINT */
    int32_t setpoint_2[CTRL_N];                      /* p^d_{k-2}, F_ENDPOINT */
    int32_t path_1[CTRL_M];                          /* eps_path,k-1, F_PHYS_PATH_DEFLECTION */
    int32_t path_2[CTRL_M];                          /* eps_path,k-2 */
    int32_t filter_1[CTRL_M];                        /* eps_f,k-1, F_PHYS_DEFLECTION_FILTER */
    int32_t filter_2[CTRL_M];                        /* eps_f,k-2 */
    int32_t torque_1[CTRL_N];                        /* torque of the last interval, F_TORQUE */
    int32_t torque_2[CTRL_N];                        /* and of the one before, F_TORQUE */
    int32_t primed;                                  /* histories filled from a measurement */
    int32_t seeded;                                  /* the last step seeded them (resume) */
    int32_t last_step;                               /* index of the last step, 0..STEP_MASK */
    int32_t steps;                                   /* event counters: saturate at INT32_MAX */
    int32_t model_faults;                            /* J_q or A singular: torque held */
    int32_t gain_faults;                             /* Gram matrix singular: gains kept */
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

/* ---- the bulk model at a state (reference/fixed/physical/model.py) ------------------------ */

/* the chain at one configuration; chain order inside, x = [q; delta] order for J */
typedef struct {
    uint32_t absolute[CTRL_BODIES];                  /* phi_i, binary angles */
    int32_t sin[CTRL_BODIES];                        /* Q1.30 */
    int32_t cos[CTRL_BODIES];                        /* Q1.30 */
    int32_t com_x[CTRL_BODIES][CTRL_BODIES];         /* Jc_i[x, j], j <= i, F_PHYS_COM_JACOBIAN */
    int32_t com_y[CTRL_BODIES][CTRL_BODIES];
    int32_t weighted_x[CTRL_BODIES][CTRL_BODIES];    /* m_i Jc_i, F_PHYS_WEIGHTED_JACOBIAN */
    int32_t weighted_y[CTRL_BODIES][CTRL_BODIES];
    int32_t jacobian[CTRL_N][CTRL_SIZE];             /* J = [J_q, J_delta] (2.4), F_PHYS_JACOBIAN */
} model_geometry;

/* what the model needs of x_dot along the chain */
typedef struct {
    int32_t centripetal_x[CTRL_BODIES];              /* omega_i^2 cos phi_i, F_PHYS_CENTRIPETAL */
    int32_t centripetal_y[CTRL_BODIES];              /* omega_i^2 sin phi_i */
    int32_t jdot_xdot[CTRL_N];                       /* J_dot x_dot, F_PHYS_JDOT_XDOT */
} model_rates;

/* the corrected cartesian model (2.5)-(2.6) and E (3.4); the matrices sized for the solvers */
typedef struct {
    int32_t a_cart[CTRL_SIZE][CTRL_SIZE];            /* A_c[:, :n]: rows A_pp then A_ep, F_PHYS_CARTESIAN_MASS */
    int32_t b_pp[CTRL_N][CTRL_N];                    /* B_qq J_q^-1, F_PHYS_CARTESIAN_DAMPING */
    int32_t c_cart[CTRL_SIZE];                       /* [c_p; c_eps], F_PHYS_CARTESIAN_BIAS */
    int32_t e_ep[CTRL_M][CTRL_N];                    /* F_PHYS_MASS_SOLVE_RIGHT */
    int32_t e_ee[CTRL_M][CTRL_M];                    /* F_PHYS_MASS_SOLVE_RIGHT */
} model_cartesian;

/* absolute angles phi_i and their sines and cosines along the chain from x (binary angles) */
static void model_chain(const uint32_t angles[CTRL_SIZE], model_geometry *g)
{
    size_t i;
    for (i = 0; i < CTRL_BODIES; ++i) {
        uint32_t angle = angles[CHAIN_ORDER[i]];
        g->absolute[i] = i == 0 ? angle : g->absolute[i - 1] + angle;   /* wraps mod 2^32 */
        trig_sin_cos(g->absolute[i], &g->sin[i], &g->cos[i]);
    }
}

/* the centre-of-mass Jacobians (2.1): d c_i / d phi_j = sum_{j<=l<i} L_l u_perp_l
 * + r_i u_perp_i, u_perp = (-sin, cos), and m_i times them */
static void model_com_jacobians(model_geometry *g)
{
    q_term tx[CTRL_BODIES];
    q_term ty[CTRL_BODIES];
    size_t i;
    size_t j;
    size_t l;
    for (i = 0; i < CTRL_BODIES; ++i) {
        for (j = 0; j <= i; ++j) {
            size_t count = 0;
            for (l = j; l < i; ++l) {
                tx[count] = T2_NEG(LINK_LENGTH[l], F_LINK_LENGTH, g->sin[l], TRIG_FRAC);
                ty[count] = T2(LINK_LENGTH[l], F_LINK_LENGTH, g->cos[l], TRIG_FRAC);
                ++count;
            }
            tx[count] = T2_NEG(COM_DISTANCE[i], F_LINK_LENGTH, g->sin[i], TRIG_FRAC);
            ty[count] = T2(COM_DISTANCE[i], F_LINK_LENGTH, g->cos[i], TRIG_FRAC);
            ++count;
            g->com_x[i][j] = q_lincomb(tx, count, F_PHYS_COM_JACOBIAN,
                                       state.sat[SIG_PHYS_COM_JACOBIAN]);
            g->com_y[i][j] = q_lincomb(ty, count, F_PHYS_COM_JACOBIAN,
                                       state.sat[SIG_PHYS_COM_JACOBIAN]);
        }
        for (j = 0; j <= i; ++j) {
            tx[0] = T2(BODY_MASS[i], F_BODY_MASS, g->com_x[i][j], F_PHYS_COM_JACOBIAN);
            g->weighted_x[i][j] = q_lincomb(tx, 1, F_PHYS_WEIGHTED_JACOBIAN,
                                            state.sat[SIG_PHYS_WEIGHTED_JACOBIAN]);
        }
        for (j = 0; j <= i; ++j) {
            ty[0] = T2(BODY_MASS[i], F_BODY_MASS, g->com_y[i][j], F_PHYS_COM_JACOBIAN);
            g->weighted_y[i][j] = q_lincomb(ty, 1, F_PHYS_WEIGHTED_JACOBIAN,
                                            state.sat[SIG_PHYS_WEIGHTED_JACOBIAN]);
        }
    }
}

/* J (2.4): column j (chain) = sum_{l >= j} L_l u_perp_l, in x order; the orientation row is
 * ones */
static void model_jacobian(model_geometry *g)
{
    int32_t column_x[CTRL_BODIES];
    int32_t column_y[CTRL_BODIES];
    q_term t[CTRL_BODIES];
    size_t j;
    size_t l;
    for (j = 0; j < CTRL_BODIES; ++j) {
        size_t count = 0;
        for (l = j; l < CTRL_BODIES; ++l) {
            t[count++] = T2_NEG(LINK_LENGTH[l], F_LINK_LENGTH, g->sin[l], TRIG_FRAC);
        }
        column_x[j] = q_lincomb(t, count, F_PHYS_JACOBIAN, state.sat[SIG_PHYS_JACOBIAN]);
    }
    for (j = 0; j < CTRL_BODIES; ++j) {
        size_t count = 0;
        for (l = j; l < CTRL_BODIES; ++l) {
            t[count++] = T2(LINK_LENGTH[l], F_LINK_LENGTH, g->cos[l], TRIG_FRAC);
        }
        column_y[j] = q_lincomb(t, count, F_PHYS_JACOBIAN, state.sat[SIG_PHYS_JACOBIAN]);
    }
    for (j = 0; j < CTRL_SIZE; ++j) {
        g->jacobian[0][j] = column_x[BODY_OF_X[j]];
        g->jacobian[1][j] = column_y[BODY_OF_X[j]];
    }
}

/* the chain at x = angles with its Jacobians */
static void model_geometry_at(const uint32_t angles[CTRL_SIZE], model_geometry *g)
{
    model_chain(angles, g);
    model_com_jacobians(g);
    model_jacobian(g);
}

/* omega_i = sum of the rates up to body i, omega_i^2 u_i, and J_dot x_dot = -sum_l L_l
 * omega_l^2 u_l (x_dot in f_rate) */
static void model_rates_at(const model_geometry *g, const int32_t x_dot[CTRL_SIZE], int f_rate,
                           model_rates *r)
{
    q_term t[CTRL_BODIES];
    size_t i;
    size_t l;
    for (i = 0; i < CTRL_BODIES; ++i) {
        int32_t omega;
        int32_t omega_sq;
        for (l = 0; l <= i; ++l) {
            t[l] = T1(x_dot[CHAIN_ORDER[l]], f_rate);
        }
        omega = q_lincomb(t, i + 1, F_PHYS_OMEGA, state.sat[SIG_PHYS_OMEGA]);
        t[0] = T2(omega, F_PHYS_OMEGA, omega, F_PHYS_OMEGA);
        omega_sq = q_lincomb(t, 1, F_PHYS_OMEGA_SQ, state.sat[SIG_PHYS_OMEGA_SQ]);
        t[0] = T2(omega_sq, F_PHYS_OMEGA_SQ, g->cos[i], TRIG_FRAC);
        r->centripetal_x[i] = q_lincomb(t, 1, F_PHYS_CENTRIPETAL,
                                        state.sat[SIG_PHYS_CENTRIPETAL]);
        t[0] = T2(omega_sq, F_PHYS_OMEGA_SQ, g->sin[i], TRIG_FRAC);
        r->centripetal_y[i] = q_lincomb(t, 1, F_PHYS_CENTRIPETAL,
                                        state.sat[SIG_PHYS_CENTRIPETAL]);
    }
    for (i = 0; i < CTRL_BODIES; ++i) {
        t[i] = T2_NEG(LINK_LENGTH[i], F_LINK_LENGTH, r->centripetal_x[i], F_PHYS_CENTRIPETAL);
    }
    r->jdot_xdot[0] = q_lincomb(t, CTRL_BODIES, F_PHYS_JDOT_XDOT, state.sat[SIG_PHYS_JDOT_XDOT]);
    for (i = 0; i < CTRL_BODIES; ++i) {
        t[i] = T2_NEG(LINK_LENGTH[i], F_LINK_LENGTH, r->centripetal_y[i], F_PHYS_CENTRIPETAL);
    }
    r->jdot_xdot[1] = q_lincomb(t, CTRL_BODIES, F_PHYS_JDOT_XDOT, state.sat[SIG_PHYS_JDOT_XDOT]);
}

/* J_t^T J_t, x order, F_PHYS_TIP_GRAM */
static void model_tip_gram(const model_geometry *g, int32_t tip_gram[CTRL_SIZE][CTRL_SIZE])
{
    q_term t[2];
    size_t a;
    size_t c;
    for (a = 0; a < CTRL_SIZE; ++a) {
        for (c = 0; c < CTRL_SIZE; ++c) {
            t[0] = T2(g->jacobian[0][a], F_PHYS_JACOBIAN, g->jacobian[0][c], F_PHYS_JACOBIAN);
            t[1] = T2(g->jacobian[1][a], F_PHYS_JACOBIAN, g->jacobian[1][c], F_PHYS_JACOBIAN);
            tip_gram[a][c] = q_lincomb(t, 2, F_PHYS_TIP_GRAM, state.sat[SIG_PHYS_TIP_GRAM]);
        }
    }
}

/* A (2.1) with a payload m_p at the tip: sum_i m_i Jc_i^T Jc_i + I + m_p J_t^T J_t, x order,
 * F_PHYS_MASS; symmetric (the lower triangle mirrored) */
static void model_mass(const model_geometry *g, int32_t payload, int f_theta,
                       int32_t mass[CTRL_SIZE][CTRL_SIZE])
{
    int32_t tip_gram[CTRL_SIZE][CTRL_SIZE];
    q_term t[2 * CTRL_BODIES + 2];
    size_t a;
    size_t c;
    size_t i;
    model_tip_gram(g, tip_gram);
    for (a = 0; a < CTRL_SIZE; ++a) {
        for (c = 0; c <= a; ++c) {
            size_t j = BODY_OF_X[a];
            size_t l = BODY_OF_X[c];
            size_t count = 0;
            t[count++] = T1(ROTATIONAL[j][l], F_ROTATIONAL);
            for (i = j > l ? j : l; i < CTRL_BODIES; ++i) {
                t[count++] = T2(g->weighted_x[i][j], F_PHYS_WEIGHTED_JACOBIAN, g->com_x[i][l],
                                F_PHYS_COM_JACOBIAN);
                t[count++] = T2(g->weighted_y[i][j], F_PHYS_WEIGHTED_JACOBIAN, g->com_y[i][l],
                                F_PHYS_COM_JACOBIAN);
            }
            t[count++] = T2(payload, f_theta, tip_gram[a][c], F_PHYS_TIP_GRAM);
            mass[a][c] = q_lincomb(t, count, F_PHYS_MASS, state.sat[SIG_PHYS_MASS]);
            mass[c][a] = mass[a][c];
        }
    }
}

/* a_i = -(sum_{l<i} L_l omega_l^2 u_l + r_i omega_i^2 u_i) + g e_y, F_PHYS_COM_ACC: the
 * centripetal products first, then gravity (a single word aligned with them would overflow) */
static void model_com_acc(const model_rates *r, int32_t acc_x[CTRL_BODIES],
                          int32_t acc_y[CTRL_BODIES])
{
    q_term t[CTRL_BODIES];
    size_t i;
    size_t l;
    for (i = 0; i < CTRL_BODIES; ++i) {
        int32_t centripetal_y;
        for (l = 0; l < i; ++l) {
            t[l] = T2_NEG(LINK_LENGTH[l], F_LINK_LENGTH, r->centripetal_x[l], F_PHYS_CENTRIPETAL);
        }
        t[i] = T2_NEG(COM_DISTANCE[i], F_LINK_LENGTH, r->centripetal_x[i], F_PHYS_CENTRIPETAL);
        acc_x[i] = q_lincomb(t, i + 1, F_PHYS_COM_ACC, state.sat[SIG_PHYS_COM_ACC]);
        for (l = 0; l < i; ++l) {
            t[l] = T2_NEG(LINK_LENGTH[l], F_LINK_LENGTH, r->centripetal_y[l], F_PHYS_CENTRIPETAL);
        }
        t[i] = T2_NEG(COM_DISTANCE[i], F_LINK_LENGTH, r->centripetal_y[i], F_PHYS_CENTRIPETAL);
        centripetal_y = q_lincomb(t, i + 1, F_PHYS_COM_ACC, state.sat[SIG_PHYS_COM_ACC]);
        t[0] = T1(centripetal_y, F_PHYS_COM_ACC);
        t[1] = T1(GRAVITY, F_GRAVITY);
        acc_y[i] = q_lincomb(t, 2, F_PHYS_COM_ACC, state.sat[SIG_PHYS_COM_ACC]);
    }
}

/* c (2.1) with the payload and the joint torque bias: sum_i m_i Jc_i^T a_i
 * + m_p J_t^T (J_t_dot x_dot + g e_y) + [b; 0], x order, F_PHYS_BIAS */
static void model_bias(const model_geometry *g, const model_rates *r, int32_t payload,
                       const int32_t bias_torque[CTRL_N], int f_theta, int32_t bias[CTRL_SIZE])
{
    int32_t acc_x[CTRL_BODIES];
    int32_t acc_y[CTRL_BODIES];
    int32_t tip[2];                                  /* J_t_dot x_dot + g e_y, F_PHYS_TIP_ACC */
    q_term t[2 * CTRL_BODIES + 2];
    size_t a;
    size_t i;
    model_com_acc(r, acc_x, acc_y);
    t[0] = T1(r->jdot_xdot[0], F_PHYS_JDOT_XDOT);
    tip[0] = q_lincomb(t, 1, F_PHYS_TIP_ACC, state.sat[SIG_PHYS_TIP_ACC]);
    t[0] = T1(r->jdot_xdot[1], F_PHYS_JDOT_XDOT);
    t[1] = T1(GRAVITY, F_GRAVITY);
    tip[1] = q_lincomb(t, 2, F_PHYS_TIP_ACC, state.sat[SIG_PHYS_TIP_ACC]);
    for (a = 0; a < CTRL_SIZE; ++a) {
        size_t j = BODY_OF_X[a];
        size_t count = 0;
        int32_t tip_force;
        for (i = j; i < CTRL_BODIES; ++i) {
            t[count++] = T2(g->weighted_x[i][j], F_PHYS_WEIGHTED_JACOBIAN, acc_x[i],
                            F_PHYS_COM_ACC);
            t[count++] = T2(g->weighted_y[i][j], F_PHYS_WEIGHTED_JACOBIAN, acc_y[i],
                            F_PHYS_COM_ACC);
        }
        {
            q_term f[2];
            f[0] = T2(g->jacobian[0][a], F_PHYS_JACOBIAN, tip[0], F_PHYS_TIP_ACC);
            f[1] = T2(g->jacobian[1][a], F_PHYS_JACOBIAN, tip[1], F_PHYS_TIP_ACC);
            tip_force = q_lincomb(f, 2, F_PHYS_TIP_FORCE, state.sat[SIG_PHYS_TIP_FORCE]);
        }
        t[count++] = T2(payload, f_theta, tip_force, F_PHYS_TIP_FORCE);
        if (a < CTRL_N) {
            t[count++] = T1(bias_torque[a], f_theta);
        }
        bias[a] = q_lincomb(t, count, F_PHYS_BIAS, state.sat[SIG_PHYS_BIAS]);
    }
}

/* J_q^-1 (F_PHYS_JQ_INVERSE_RIGHT); returns 0 when J_q is singular */
static int model_jq_inverse(const model_geometry *g, int32_t jq_inverse[CTRL_SIZE][CTRL_SIZE])
{
    int32_t jq[CTRL_SIZE][CTRL_SIZE];
    size_t i;
    size_t j;
    for (i = 0; i < CTRL_N; ++i) {
        for (j = 0; j < CTRL_N; ++j) {
            jq[i][j] = g->jacobian[i][j];
        }
    }
    return gauss_jordan_inverse(CTRL_N, (const int32_t (*)[CTRL_SIZE])jq, F_PHYS_JACOBIAN,
                                F_PHYS_JQ_INVERSE_LEFT, F_PHYS_JQ_INVERSE_RIGHT,
                                F_PHYS_JQ_INVERSE_PIVOT_INVERSE, PIVOT_MIN_JQ,
                                state.sat[SIG_PHYS_JQ_INVERSE_LEFT],
                                state.sat[SIG_PHYS_JQ_INVERSE_RIGHT],
                                state.sat[SIG_PHYS_JQ_INVERSE_PIVOT_INVERSE], jq_inverse);
}

/* (2.5)-(2.6) and E (3.4) through J_q^-1 only: A_c[:, :n] = A[:, :n] J_q^-1, B_pp = B_qq
 * J_q^-1, c_c = c - A_c[:, :n] J_dot x_dot, and E_ep, E_ee from A X = [0; I]. Returns 0 when
 * A is singular. */
static int model_cartesian_at(const model_rates *r, const int32_t mass[CTRL_SIZE][CTRL_SIZE],
                              const int32_t bias[CTRL_SIZE],
                              const int32_t jq_inverse[CTRL_SIZE][CTRL_SIZE],
                              model_cartesian *out)
{
    int32_t rhs[CTRL_SIZE][CTRL_SIZE];
    int32_t columns[CTRL_SIZE][CTRL_SIZE];
    q_term t[CTRL_N];
    size_t i;
    size_t j;
    size_t l;
    for (i = 0; i < CTRL_SIZE; ++i) {
        for (j = 0; j < CTRL_N; ++j) {
            for (l = 0; l < CTRL_N; ++l) {
                t[l] = T2(mass[i][l], F_PHYS_MASS, jq_inverse[l][j], F_PHYS_JQ_INVERSE_RIGHT);
            }
            out->a_cart[i][j] = q_lincomb(t, CTRL_N, F_PHYS_CARTESIAN_MASS,
                                          state.sat[SIG_PHYS_CARTESIAN_MASS]);
        }
    }
    for (i = 0; i < CTRL_N; ++i) {
        for (j = 0; j < CTRL_N; ++j) {
            t[0] = T2(ACTUATOR_DAMPING[i], F_ACTUATOR_DAMPING, jq_inverse[i][j],
                      F_PHYS_JQ_INVERSE_RIGHT);
            out->b_pp[i][j] = q_lincomb(t, 1, F_PHYS_CARTESIAN_DAMPING,
                                        state.sat[SIG_PHYS_CARTESIAN_DAMPING]);
        }
    }
    for (i = 0; i < CTRL_SIZE; ++i) {
        int32_t jdot_force;
        t[0] = T2(out->a_cart[i][0], F_PHYS_CARTESIAN_MASS, r->jdot_xdot[0], F_PHYS_JDOT_XDOT);
        t[1] = T2(out->a_cart[i][1], F_PHYS_CARTESIAN_MASS, r->jdot_xdot[1], F_PHYS_JDOT_XDOT);
        jdot_force = q_lincomb(t, 2, F_PHYS_JDOT_FORCE, state.sat[SIG_PHYS_JDOT_FORCE]);
        t[0] = T1(bias[i], F_PHYS_BIAS);
        t[1] = T1_NEG(jdot_force, F_PHYS_JDOT_FORCE);
        out->c_cart[i] = q_lincomb(t, 2, F_PHYS_CARTESIAN_BIAS,
                                   state.sat[SIG_PHYS_CARTESIAN_BIAS]);
    }
    for (i = 0; i < CTRL_SIZE; ++i) {
        for (j = 0; j < CTRL_M; ++j) {
            rhs[i][j] = i == CTRL_N + j ? ONE_MASS_SOLVE : 0;
        }
    }
    if (!gauss_jordan_solve(CTRL_SIZE, CTRL_M, mass, F_PHYS_MASS,
                            (const int32_t (*)[CTRL_SIZE])rhs, F_PHYS_MASS_SOLVE_RIGHT,
                            F_PHYS_MASS_SOLVE_LEFT, F_PHYS_MASS_SOLVE_RIGHT,
                            F_PHYS_MASS_SOLVE_PIVOT_INVERSE, PIVOT_MIN_MASS,
                            state.sat[SIG_PHYS_MASS_SOLVE_LEFT],
                            state.sat[SIG_PHYS_MASS_SOLVE_RIGHT],
                            state.sat[SIG_PHYS_MASS_SOLVE_PIVOT_INVERSE], columns)) {
        return 0;
    }
    for (j = 0; j < CTRL_M; ++j) {          /* A symmetric: the last m rows of A^-1 */
        for (i = 0; i < CTRL_N; ++i) {
            out->e_ep[j][i] = columns[i][j];
        }
        for (l = 0; l < CTRL_M; ++l) {
            out->e_ee[j][l] = columns[CTRL_N + l][j];
        }
    }
    return 1;
}

/* ---- (3.8) fast gains on the model's E, minimum-norm: K = E_ep^T (E_ep E_ep^T)^-1 R / T^2 - */

/* K1_hat, K2_hat into the state from E_ep, E_ee (F_PHYS_MASS_SOLVE_RIGHT) and T^2 Ks
 * (F_PHYS_SPRING_T2); a singular Gram matrix keeps the last good gains (gain_faults). */
static void physical_fast_gains(const int32_t e_ep[CTRL_M][CTRL_N],
                                const int32_t e_ee[CTRL_M][CTRL_M],
                                const int32_t spring_t2[CTRL_M])
{
    int32_t spring[CTRL_M][CTRL_M];                  /* I + E_ee T^2 Ks, F_FAST_SPRING */
    int32_t rhs1[CTRL_M][CTRL_M];                    /* F_FAST_RHS1 */
    int32_t rhs2[CTRL_M][CTRL_M];                    /* F_FAST_RHS2 */
    int32_t gram[CTRL_SIZE][CTRL_SIZE];              /* E_ep E_ep^T, F_FAST_GRAM */
    int32_t gram_inverse[CTRL_SIZE][CTRL_SIZE];      /* F_FAST_GRAM_INVERSE_RIGHT */
    int32_t solve[CTRL_N][CTRL_M];                   /* E_ep^T G^-1, F_FAST_SOLVE */
    q_term t[CTRL_N + 1];
    size_t i;
    size_t j;
    size_t l;
    for (i = 0; i < CTRL_M; ++i) {
        for (j = 0; j < CTRL_M; ++j) {
            size_t count = 0;
            if (i == j) {
                t[count++] = T1(ONE_FAST_SPRING, F_FAST_SPRING);
            }
            t[count++] = T2(e_ee[i][j], F_PHYS_MASS_SOLVE_RIGHT, spring_t2[j], F_PHYS_SPRING_T2);
            spring[i][j] = q_lincomb(t, count, F_FAST_SPRING, state.sat[SIG_FAST_SPRING]);
        }
    }
    for (i = 0; i < CTRL_M; ++i) {
        for (j = 0; j < CTRL_M; ++j) {
            size_t count = 1;
            t[0] = T2(spring[i][j], F_FAST_SPRING, FAST_RHS1_GAIN, F_FAST_RHS);
            if (i == j) {
                t[count++] = T1(FAST_RHS1_OFFSET, F_FAST_RHS);
            }
            rhs1[i][j] = q_lincomb(t, count, F_FAST_RHS1, state.sat[SIG_FAST_RHS1]);
            count = 1;
            t[0] = T2(spring[i][j], F_FAST_SPRING, FAST_RHS2_GAIN, F_FAST_RHS);
            if (i == j) {
                t[count++] = T1(FAST_RHS2_OFFSET, F_FAST_RHS);
            }
            rhs2[i][j] = q_lincomb(t, count, F_FAST_RHS2, state.sat[SIG_FAST_RHS2]);
        }
    }
    for (i = 0; i < CTRL_M; ++i) {
        for (j = 0; j < CTRL_M; ++j) {
            gram[i][j] = q_dot(e_ep[i], e_ep[j], CTRL_N,
                               F_PHYS_MASS_SOLVE_RIGHT + F_PHYS_MASS_SOLVE_RIGHT, F_FAST_GRAM,
                               state.sat[SIG_FAST_GRAM]);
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
    for (i = 0; i < CTRL_N; ++i) {
        for (j = 0; j < CTRL_M; ++j) {
            for (l = 0; l < CTRL_M; ++l) {
                t[l] = T2(e_ep[l][i], F_PHYS_MASS_SOLVE_RIGHT, gram_inverse[l][j],
                          F_FAST_GRAM_INVERSE_RIGHT);
            }
            solve[i][j] = q_lincomb(t, CTRL_M, F_FAST_SOLVE, state.sat[SIG_FAST_SOLVE]);
        }
    }
    for (i = 0; i < CTRL_N; ++i) {
        for (j = 0; j < CTRL_M; ++j) {
            for (l = 0; l < CTRL_M; ++l) {
                t[l] = T2(solve[i][l], F_FAST_SOLVE, rhs1[l][j], F_FAST_RHS1);
            }
            state.gain1[i][j] = q_lincomb(t, CTRL_M, F_FAST_GAIN1, state.sat[SIG_FAST_GAIN1]);
        }
    }
    for (i = 0; i < CTRL_N; ++i) {
        for (j = 0; j < CTRL_M; ++j) {
            for (l = 0; l < CTRL_M; ++l) {
                t[l] = T2(solve[i][l], F_FAST_SOLVE, rhs2[l][j], F_FAST_RHS2);
            }
            state.gain2[i][j] = q_lincomb(t, CTRL_M, F_FAST_GAIN2, state.sat[SIG_FAST_GAIN2]);
        }
    }
}

/* ---- the state --------------------------------------------------------------------------- */

void ctrl_init(void)
{
    size_t i;
    size_t j;
    size_t k;
    for (i = 0; i < CTRL_N; ++i) {
        for (j = 0; j < CTRL_M; ++j) {
            state.gain1[i][j] = 0;
            state.gain2[i][j] = 0;
        }
        state.endpoint_1[i] = 0;
        state.setpoint_1[i] = SETPOINT0[i];
        state.setpoint_2[i] = SETPOINT0[i];
        state.torque_1[i] = HOLDING_TORQUE0[i];
        state.torque_2[i] = HOLDING_TORQUE0[i];
    }
    for (i = 0; i < CTRL_THETA; ++i) {
        state.theta_applied[i] = 0;                  /* no estimator: the nominal model */
    }
    for (i = 0; i < CTRL_M; ++i) {
        state.deflection_1[i] = 0;
        state.path_1[i] = 0;
        state.path_2[i] = 0;
        state.filter_1[i] = 0;
        state.filter_2[i] = 0;
    }
    state.primed = 0;
    state.seeded = 0;
    state.last_step = (int32_t)STEP_MASK;             /* "step -1": step 0 is the next */
    state.steps = 0;
    state.model_faults = 0;
    state.gain_faults = 0;
    for (i = 0; i < CTRL_SIGNALS; ++i) {
        for (k = 0; k < SAT_KINDS; ++k) {
            state.sat[i][k] = 0;
        }
    }
}

void ctrl_resume(void)
{
    state.primed = 0;
}

/* ---- histories: the path start, a seed, a gap ------------------------------------------- */

/* the path start: the arm at rest at this measurement before t = 0 */
static void prime(const int32_t endpoint[CTRL_N], const int32_t deflection[CTRL_M])
{
    size_t i;
    for (i = 0; i < CTRL_N; ++i) {
        state.endpoint_1[i] = endpoint[i];
    }
    for (i = 0; i < CTRL_M; ++i) {
        state.deflection_1[i] = deflection[i];
        state.path_1[i] = deflection[i];
        state.path_2[i] = deflection[i];
        state.filter_1[i] = deflection[i];
        state.filter_2[i] = deflection[i];
    }
    state.primed = 1;
}

/* leaving a safe state (or a restart in mid-path): every history at the present measurement
 * and setpoint */
static void seed(const int32_t endpoint[CTRL_N], const int32_t deflection[CTRL_M],
                 const setpoint *sp)
{
    size_t i;
    prime(endpoint, deflection);
    for (i = 0; i < CTRL_N; ++i) {
        state.setpoint_1[i] = sp->p[i];
        state.setpoint_2[i] = sp->p[i];
        state.torque_2[i] = state.torque_1[i];
    }
}

/* F(z) = (1 - a)^2 / (1 - a z^-1)^2 on the deflections (F_PHYS_DEFLECTION_FILTER) and the
 * filtered rate (eps_f,k - eps_f,k-1) / T (F_PHYS_RATE) */
static void filter_deflection(const int32_t deflection[CTRL_M], int32_t filtered[CTRL_M],
                              int32_t rate[CTRL_M])
{
    q_term t[3];
    size_t j;
    for (j = 0; j < CTRL_M; ++j) {
        t[0] = T2(state.filter_1[j], F_PHYS_DEFLECTION_FILTER, FILTER[0], F_FILTER_COEFF);
        t[1] = T2(state.filter_2[j], F_PHYS_DEFLECTION_FILTER, FILTER[1], F_FILTER_COEFF);
        t[2] = T2(deflection[j], F_DEFLECTION, FILTER[2], F_FILTER_COEFF);
        filtered[j] = q_lincomb(t, 3, F_PHYS_DEFLECTION_FILTER,
                                state.sat[SIG_PHYS_DEFLECTION_FILTER]);
    }
    for (j = 0; j < CTRL_M; ++j) {
        t[0] = T2(filtered[j], F_PHYS_DEFLECTION_FILTER, INV_PERIOD, F_RATE_COEFF);
        t[1] = T2(state.filter_1[j], F_PHYS_DEFLECTION_FILTER, MINUS_INV_PERIOD, F_RATE_COEFF);
        rate[j] = q_lincomb(t, 2, F_PHYS_RATE, state.sat[SIG_PHYS_RATE]);
    }
    for (j = 0; j < CTRL_M; ++j) {
        state.filter_2[j] = state.filter_1[j];
        state.filter_1[j] = filtered[j];
    }
}

/* the lost setpoint p^d_{a+j} (Q of F_ENDPOINT) on the parabola through p^d_{a-1} (prev),
 * p^d_a (last) and p^d_{a+span} (now): the line from last to now less
 * (j / span) ((span - j) / (span + 1)) times the curvature now - (span + 1) last + span prev,
 * so D2 p^d keeps the path's acceleration at the bridge step (a straight line made it zero and
 * the stored eps_path jump: issue 12); j = 0 is last itself */
static int32_t lost_setpoint(int32_t prev, int32_t last, int32_t now, uint32_t j, uint32_t span)
{
    q_term t[3];
    int32_t curvature;
    int32_t bend;
    if (j == 0u) {
        return last;
    }
    t[0] = T1(now, F_ENDPOINT);
    t[1] = T2(last, F_ENDPOINT, -(int32_t)(span + 1u), 0);
    t[2] = T2(prev, F_ENDPOINT, (int32_t)span, 0);
    curvature = q_lincomb(t, 3, F_ENDPOINT, state.sat[SIG_ENDPOINT]);
    bend = interpolate(0, interpolate(0, curvature, j, span), span - j, span + 1u);
    t[0] = T1(interpolate(last, now, j, span), F_ENDPOINT);
    t[1] = T1_NEG(bend, F_ENDPOINT);
    return q_lincomb(t, 2, F_ENDPOINT, state.sat[SIG_ENDPOINT]);
}

/* gap periods lost: p and eps on the straight line from the last sample to this one, p^d on
 * the parabola (lost_setpoint); the filter is fed the lost samples; eps_path and the torque
 * are held */
static void bridge(const int32_t endpoint[CTRL_N], const int32_t deflection[CTRL_M],
                   const setpoint *sp, uint32_t gap)
{
    int32_t last_eps[CTRL_M];
    int32_t lost[CTRL_M];
    int32_t filtered[CTRL_M];
    int32_t rate[CTRL_M];
    uint32_t span = gap + 1u;
    uint32_t k;
    size_t i;
    for (i = 0; i < CTRL_N; ++i) {
        int32_t prev_pd = state.setpoint_2[i];
        int32_t last_pd = state.setpoint_1[i];
        state.setpoint_1[i] = lost_setpoint(prev_pd, last_pd, sp->p[i], gap, span);
        state.setpoint_2[i] = lost_setpoint(prev_pd, last_pd, sp->p[i], gap - 1u, span);
        state.endpoint_1[i] = interpolate(state.endpoint_1[i], endpoint[i], gap, span);
        state.torque_2[i] = state.torque_1[i];
    }
    for (i = 0; i < CTRL_M; ++i) {
        last_eps[i] = state.deflection_1[i];
        state.deflection_1[i] = interpolate(last_eps[i], deflection[i], gap, span);
        state.path_2[i] = state.path_1[i];
    }
    for (k = 1u; k <= gap; ++k) {
        for (i = 0; i < CTRL_M; ++i) {
            lost[i] = interpolate(last_eps[i], deflection[i], k, span);
        }
        filter_deflection(lost, filtered, rate);
    }
}

/* ---- the law ----------------------------------------------------------------------------- */

/* a singular J_q or A: counted, eps_path held, the last torque held */
static void model_fault(int32_t torque[CTRL_N])
{
    size_t i;
    state.model_faults = count_event(state.model_faults);
    for (i = 0; i < CTRL_M; ++i) {
        state.path_2[i] = state.path_1[i];
    }
    for (i = 0; i < CTRL_N; ++i) {
        torque[i] = state.torque_1[i];
    }
}

/* (3.5), (3.8), (3.14) "path" variant: tau_hat (F_TAU_FAST); stores eps_path. Returns 0 when
 * A_pp is singular. positions: p^d_k, p^d_{k-1}, p^d_{k-2}, p_k, p_{k-1} (F_ENDPOINT). */
static int fast_part(const model_cartesian *cart, const int32_t *const positions[5],
                     const int32_t deflection[CTRL_M], int32_t tau_fast[CTRL_N])
{
    int32_t ks[CTRL_M];                              /* Ks0 (1 + sigma), F_PHYS_STIFFNESS */
    int32_t spring_t2[CTRL_M];                       /* T^2 Ks, F_PHYS_SPRING_T2 */
    int32_t feedback[CTRL_N];                        /* u_fb, F_PHYS_FEEDBACK_ACC */
    int32_t feedback_rate[CTRL_N];                   /* w, F_PHYS_FEEDBACK_RATE */
    int32_t damping_force[CTRL_SIZE][CTRL_SIZE];     /* B_pp w, column 0, F_PHYS_DAMPING_FORCE */
    int32_t solution[CTRL_SIZE][CTRL_SIZE];          /* A_pp^-1 B_pp w, F_PHYS_SLOW_SOLVE_RIGHT */
    int32_t path_acc[CTRL_N];                        /* D2 p^d / T^2, F_PHYS_PATH_ACC */
    int32_t acceleration[CTRL_N];                    /* u_fb + A_pp^-1 B_pp w, F_PHYS_FEEDBACK_TOTAL */
    int32_t offset[CTRL_M];                          /* eps_bar - eps_path, F_PHYS_QS_OFFSET */
    int32_t path[CTRL_M];                            /* eps_path, F_PHYS_PATH_DEFLECTION */
    int32_t offset_1[CTRL_M];                        /* F_FAST_OFFSET */
    int32_t offset_2[CTRL_M];
    q_term t[2 * CTRL_M + CTRL_N + 1];
    size_t i;
    size_t j;
    size_t c;
    for (j = 0; j < CTRL_M; ++j) {
        t[0] = T1(STIFFNESS0[j], F_STIFFNESS0);
        t[1] = T2(STIFFNESS0[j], F_STIFFNESS0, state.theta_applied[1 + j], F_EST_THETA_APPLIED);
        ks[j] = q_lincomb(t, 2, F_PHYS_STIFFNESS, state.sat[SIG_PHYS_STIFFNESS]);
    }
    for (j = 0; j < CTRL_M; ++j) {
        t[0] = T1(SPRING_T2[j], F_SPRING_T2);
        t[1] = T2(SPRING_T2[j], F_SPRING_T2, state.theta_applied[1 + j], F_EST_THETA_APPLIED);
        spring_t2[j] = q_lincomb(t, 2, F_PHYS_SPRING_T2, state.sat[SIG_PHYS_SPRING_T2]);
    }
    physical_fast_gains(cart->e_ep, cart->e_ee, spring_t2);
    for (i = 0; i < CTRL_N; ++i) {
        for (c = 0; c < 4; ++c) {
            t[c] = T2(positions[c + 1][i], F_ENDPOINT, FEEDBACK[c], F_FEEDBACK_COEFF);
        }
        feedback[i] = q_lincomb(t, 4, F_PHYS_FEEDBACK_ACC, state.sat[SIG_PHYS_FEEDBACK_ACC]);
    }
    for (i = 0; i < CTRL_N; ++i) {
        for (c = 0; c < 4; ++c) {
            t[c] = T2(positions[c + 1][i], F_ENDPOINT, FEEDBACK_RATE[c], F_RATE_COEFF);
        }
        feedback_rate[i] = q_lincomb(t, 4, F_PHYS_FEEDBACK_RATE,
                                     state.sat[SIG_PHYS_FEEDBACK_RATE]);
    }
    for (i = 0; i < CTRL_N; ++i) {
        for (j = 0; j < CTRL_N; ++j) {
            t[j] = T2(cart->b_pp[i][j], F_PHYS_CARTESIAN_DAMPING, feedback_rate[j],
                      F_PHYS_FEEDBACK_RATE);
        }
        damping_force[i][0] = q_lincomb(t, CTRL_N, F_PHYS_DAMPING_FORCE,
                                        state.sat[SIG_PHYS_DAMPING_FORCE]);
    }
    if (!gauss_jordan_solve(CTRL_N, 1, (const int32_t (*)[CTRL_SIZE])cart->a_cart,
                            F_PHYS_CARTESIAN_MASS, (const int32_t (*)[CTRL_SIZE])damping_force,
                            F_PHYS_DAMPING_FORCE, F_PHYS_SLOW_SOLVE_LEFT,
                            F_PHYS_SLOW_SOLVE_RIGHT, F_PHYS_SLOW_SOLVE_PIVOT_INVERSE,
                            PIVOT_MIN_SLOW_SOLVE, state.sat[SIG_PHYS_SLOW_SOLVE_LEFT],
                            state.sat[SIG_PHYS_SLOW_SOLVE_RIGHT],
                            state.sat[SIG_PHYS_SLOW_SOLVE_PIVOT_INVERSE], solution)) {
        return 0;
    }
    for (i = 0; i < CTRL_N; ++i) {
        for (c = 0; c < 3; ++c) {
            t[c] = T2(positions[c][i], F_ENDPOINT, PATH_ACC[c], F_BRACKET_COEFF);
        }
        path_acc[i] = q_lincomb(t, 3, F_PHYS_PATH_ACC, state.sat[SIG_PHYS_PATH_ACC]);
    }
    for (i = 0; i < CTRL_N; ++i) {
        t[0] = T1(feedback[i], F_PHYS_FEEDBACK_ACC);
        t[1] = T1(solution[i][0], F_PHYS_SLOW_SOLVE_RIGHT);
        acceleration[i] = q_lincomb(t, 2, F_PHYS_FEEDBACK_TOTAL,
                                    state.sat[SIG_PHYS_FEEDBACK_TOTAL]);
    }
    for (j = 0; j < CTRL_M; ++j) {
        int32_t force;
        int32_t path_force;
        for (i = 0; i < CTRL_N; ++i) {
            t[i] = T2(cart->a_cart[CTRL_N + j][i], F_PHYS_CARTESIAN_MASS, acceleration[i],
                      F_PHYS_FEEDBACK_TOTAL);
        }
        force = q_lincomb(t, CTRL_N, F_PHYS_OFFSET_FORCE, state.sat[SIG_PHYS_OFFSET_FORCE]);
        /* -force / Ks as force / (-Ks): Ks > 0, so its negation is a word */
        offset[j] = q_div(force, F_PHYS_OFFSET_FORCE, -ks[j], F_PHYS_STIFFNESS,
                          F_PHYS_QS_OFFSET, state.sat[SIG_PHYS_QS_OFFSET]);
        for (i = 0; i < CTRL_N; ++i) {
            t[i] = T2(cart->a_cart[CTRL_N + j][i], F_PHYS_CARTESIAN_MASS, path_acc[i],
                      F_PHYS_PATH_ACC);
        }
        t[CTRL_N] = T1(cart->c_cart[CTRL_N + j], F_PHYS_CARTESIAN_BIAS);
        path_force = q_lincomb(t, CTRL_N + 1, F_PHYS_PATH_FORCE,
                               state.sat[SIG_PHYS_PATH_FORCE]);
        path[j] = q_div(path_force, F_PHYS_PATH_FORCE, -ks[j], F_PHYS_STIFFNESS,
                        F_PHYS_PATH_DEFLECTION, state.sat[SIG_PHYS_PATH_DEFLECTION]);
    }
    for (j = 0; j < CTRL_M; ++j) {
        t[0] = T1(deflection[j], F_DEFLECTION);
        t[1] = T1_NEG(state.path_1[j], F_PHYS_PATH_DEFLECTION);
        t[2] = T1_NEG(offset[j], F_PHYS_QS_OFFSET);
        offset_1[j] = q_lincomb(t, 3, F_FAST_OFFSET, state.sat[SIG_FAST_OFFSET]);
    }
    for (j = 0; j < CTRL_M; ++j) {
        t[0] = T1(state.deflection_1[j], F_DEFLECTION);
        t[1] = T1_NEG(state.path_2[j], F_PHYS_PATH_DEFLECTION);
        t[2] = T1_NEG(offset[j], F_PHYS_QS_OFFSET);
        offset_2[j] = q_lincomb(t, 3, F_FAST_OFFSET, state.sat[SIG_FAST_OFFSET]);
    }
    for (i = 0; i < CTRL_N; ++i) {           /* the large cancelling products in one accumulator */
        for (j = 0; j < CTRL_M; ++j) {
            t[j] = T2(state.gain1[i][j], F_FAST_GAIN1, offset_1[j], F_FAST_OFFSET);
            t[CTRL_M + j] = T2(state.gain2[i][j], F_FAST_GAIN2, offset_2[j], F_FAST_OFFSET);
        }
        tau_fast[i] = q_lincomb(t, 2 * CTRL_M, F_TAU_FAST, state.sat[SIG_TAU_FAST]);
    }
    for (j = 0; j < CTRL_M; ++j) {
        state.path_2[j] = state.path_1[j];
        state.path_1[j] = path[j];
    }
    return 1;
}

/* the model at [q_k; eps_f,k] and x_dot from the desired end-point rate, the slow part
 * (3.10)/(3.12), the fast part, the torque within the actuator limits */
static void control(const sensor_sample *in, const int32_t endpoint[CTRL_N],
                    const int32_t deflection[CTRL_M], const setpoint *sp,
                    const int32_t setpoint_2[CTRL_N], const int32_t filtered[CTRL_M],
                    const int32_t rate[CTRL_M], int32_t torque[CTRL_N])
{
    model_geometry g;
    model_rates r;
    model_cartesian cart;
    uint32_t angles[CTRL_SIZE];
    int32_t jq_inverse[CTRL_SIZE][CTRL_SIZE];        /* F_PHYS_JQ_INVERSE_RIGHT */
    int32_t path_rate[CTRL_N];                       /* D p^d / T, F_PHYS_PATH_RATE */
    int32_t tip_rate[CTRL_N];                        /* F_PHYS_TIP_RATE */
    int32_t x_dot[CTRL_SIZE];                        /* F_PHYS_RATE */
    int32_t mass[CTRL_SIZE][CTRL_SIZE];              /* F_PHYS_MASS */
    int32_t bias[CTRL_SIZE];                         /* F_PHYS_BIAS */
    int32_t bracket[CTRL_N];                         /* u, F_BRACKET */
    int32_t slow_rate[CTRL_N];                       /* v, F_PHYS_SLOW_RATE */
    int32_t tau_bar[CTRL_N];                         /* F_PHYS_TAU_BAR */
    int32_t tau_fast[CTRL_N];                        /* F_TAU_FAST */
    const int32_t *positions[5];
    q_term t[2 * CTRL_N + CTRL_M + 1];
    size_t i;
    size_t j;
    size_t c;
    for (i = 0; i < CTRL_N; ++i) {
        angles[i] = (uint32_t)in->q[i];              /* modulo 2^32: defined */
    }
    for (j = 0; j < CTRL_M; ++j) {                   /* eps_f as a binary angle (Q0.31 half-turns) */
        t[0] = T2(filtered[j], F_PHYS_DEFLECTION_FILTER, INV_PI_Q31, 31);
        angles[CTRL_N + j] = (uint32_t)q_lincomb(t, 1, F_PHYS_MODEL_ANGLE,
                                                 state.sat[SIG_PHYS_MODEL_ANGLE]);
    }
    model_geometry_at(angles, &g);
    /* D p^d / T alone first: products of one format per accumulator */
    for (i = 0; i < CTRL_N; ++i) {
        t[0] = T2(sp->p[i], F_ENDPOINT, INV_PERIOD, F_RATE_COEFF);
        t[1] = T2(state.setpoint_1[i], F_ENDPOINT, MINUS_INV_PERIOD, F_RATE_COEFF);
        path_rate[i] = q_lincomb(t, 2, F_PHYS_PATH_RATE, state.sat[SIG_PHYS_PATH_RATE]);
    }
    for (i = 0; i < CTRL_N; ++i) {
        t[0] = T1(path_rate[i], F_PHYS_PATH_RATE);
        for (j = 0; j < CTRL_M; ++j) {
            t[1 + j] = T2_NEG(g.jacobian[i][CTRL_N + j], F_PHYS_JACOBIAN, rate[j], F_PHYS_RATE);
        }
        tip_rate[i] = q_lincomb(t, 1 + CTRL_M, F_PHYS_TIP_RATE, state.sat[SIG_PHYS_TIP_RATE]);
    }
    if (!model_jq_inverse(&g, jq_inverse)) {
        model_fault(torque);
        return;
    }
    for (i = 0; i < CTRL_N; ++i) {
        for (j = 0; j < CTRL_N; ++j) {
            t[j] = T2(jq_inverse[i][j], F_PHYS_JQ_INVERSE_RIGHT, tip_rate[j], F_PHYS_TIP_RATE);
        }
        x_dot[i] = q_lincomb(t, CTRL_N, F_PHYS_RATE, state.sat[SIG_PHYS_RATE]);
    }
    for (j = 0; j < CTRL_M; ++j) {
        x_dot[CTRL_N + j] = rate[j];
    }
    model_rates_at(&g, x_dot, F_PHYS_RATE, &r);
    model_mass(&g, state.theta_applied[0], F_EST_THETA_APPLIED, mass);
    model_bias(&g, &r, state.theta_applied[0], &state.theta_applied[1 + 2 * CTRL_M],
               F_EST_THETA_APPLIED, bias);
    if (!model_cartesian_at(&r, (const int32_t (*)[CTRL_SIZE])mass, bias,
                            (const int32_t (*)[CTRL_SIZE])jq_inverse, &cart)) {
        model_fault(torque);
        return;
    }
    positions[0] = sp->p;
    positions[1] = state.setpoint_1;
    positions[2] = setpoint_2;
    positions[3] = endpoint;
    positions[4] = state.endpoint_1;
    for (i = 0; i < CTRL_N; ++i) {
        for (c = 0; c < 5; ++c) {
            t[c] = T2(positions[c][i], F_ENDPOINT, BRACKET[c], F_BRACKET_COEFF);
        }
        bracket[i] = q_lincomb(t, 5, F_BRACKET, state.sat[SIG_BRACKET]);
    }
    for (i = 0; i < CTRL_N; ++i) {
        for (c = 0; c < 5; ++c) {
            t[c] = T2(positions[c][i], F_ENDPOINT, SLOW_RATE[c], F_RATE_COEFF);
        }
        slow_rate[i] = q_lincomb(t, 5, F_PHYS_SLOW_RATE, state.sat[SIG_PHYS_SLOW_RATE]);
    }
    for (i = 0; i < CTRL_N; ++i) {           /* (3.10)/(3.12): A_pp u + B_pp v + c_p */
        int32_t inertial;
        int32_t damping;
        for (j = 0; j < CTRL_N; ++j) {
            t[j] = T2(cart.a_cart[i][j], F_PHYS_CARTESIAN_MASS, bracket[j], F_BRACKET);
        }
        inertial = q_lincomb(t, CTRL_N, F_PHYS_INERTIAL_TORQUE,
                             state.sat[SIG_PHYS_INERTIAL_TORQUE]);
        for (j = 0; j < CTRL_N; ++j) {
            t[j] = T2(cart.b_pp[i][j], F_PHYS_CARTESIAN_DAMPING, slow_rate[j], F_PHYS_SLOW_RATE);
        }
        damping = q_lincomb(t, CTRL_N, F_PHYS_DAMPING_TORQUE, state.sat[SIG_PHYS_DAMPING_TORQUE]);
        t[0] = T1(inertial, F_PHYS_INERTIAL_TORQUE);
        t[1] = T1(damping, F_PHYS_DAMPING_TORQUE);
        t[2] = T1(cart.c_cart[i], F_PHYS_CARTESIAN_BIAS);
        tau_bar[i] = q_lincomb(t, 3, F_PHYS_TAU_BAR, state.sat[SIG_PHYS_TAU_BAR]);
    }
    if (!fast_part(&cart, positions, deflection, tau_fast)) {
        model_fault(torque);
        return;
    }
    for (i = 0; i < CTRL_N; ++i) {
        int32_t total;
        t[0] = T1(tau_bar[i], F_PHYS_TAU_BAR);
        t[1] = T1(tau_fast[i], F_TAU_FAST);
        total = q_lincomb(t, 2, F_TORQUE, state.sat[SIG_TORQUE]);
        torque[i] = q_clamp(total, TORQUE_LIMIT[i], state.sat[SIG_TORQUE]);
    }
}

/* ---- the step ---------------------------------------------------------------------------- */

void ctrl_step(const sensor_sample *in, const setpoint *sp, uint16_t step, torque_cmd *out)
{
    int32_t endpoint[CTRL_N];
    int32_t deflection[CTRL_M];
    int32_t setpoint_2[CTRL_N];                      /* p^d_{k-2}, F_ENDPOINT */
    int32_t filtered[CTRL_M];                        /* eps_f,k, F_PHYS_DEFLECTION_FILTER */
    int32_t rate[CTRL_M];                            /* eps_f_dot, F_PHYS_RATE */
    int32_t torque[CTRL_N];
    q_term t[3];
    /* periods lost before this step: 0 when step is the last + 1 */
    uint32_t gap = ((uint32_t)step - (uint32_t)state.last_step - 1u) & STEP_MASK;
    int32_t extrapolate = state.seeded;
    size_t i;

    kinematics(in, endpoint, deflection);
    state.seeded = 0;
    if (!state.primed) {
        if (gap == 0u && state.steps == 0) {         /* the path start: at rest before t = 0 */
            prime(endpoint, deflection);
        } else {                                     /* a resume or a restart in mid-path */
            seed(endpoint, deflection, sp);
            state.seeded = 1;
        }
    } else if (gap != 0u) {
        bridge(endpoint, deflection, sp, gap);
    }
    state.last_step = (int32_t)step;
    for (i = 0; i < CTRL_N; ++i) {
        if (extrapolate) {                           /* second step after a seed: D2 p^d = 0 */
            t[0] = T1(state.setpoint_1[i], F_ENDPOINT);
            t[1] = T1(state.setpoint_1[i], F_ENDPOINT);
            t[2] = T1_NEG(sp->p[i], F_ENDPOINT);
            setpoint_2[i] = q_lincomb(t, 3, F_ENDPOINT, state.sat[SIG_ENDPOINT]);
        } else {
            setpoint_2[i] = state.setpoint_2[i];
        }
    }
    filter_deflection(deflection, filtered, rate);
    control(in, endpoint, deflection, sp, setpoint_2, filtered, rate, torque);
    for (i = 0; i < CTRL_N; ++i) {
        state.endpoint_1[i] = endpoint[i];
        state.setpoint_2[i] = state.setpoint_1[i];
        state.setpoint_1[i] = sp->p[i];
        state.torque_2[i] = state.torque_1[i];
        state.torque_1[i] = torque[i];
        out->tau[i] = torque[i];
    }
    for (i = 0; i < CTRL_M; ++i) {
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
    at = put_words(out, at, capacity, &state.gain1[0][0], CTRL_N * CTRL_M);
    at = put_words(out, at, capacity, &state.gain2[0][0], CTRL_N * CTRL_M);
    at = put_words(out, at, capacity, state.theta_applied, CTRL_THETA);
    at = put_words(out, at, capacity, state.endpoint_1, CTRL_N);
    at = put_words(out, at, capacity, state.deflection_1, CTRL_M);
    at = put_words(out, at, capacity, state.setpoint_1, CTRL_N);
    at = put_words(out, at, capacity, state.setpoint_2, CTRL_N);
    at = put_words(out, at, capacity, state.path_1, CTRL_M);
    at = put_words(out, at, capacity, state.path_2, CTRL_M);
    at = put_words(out, at, capacity, state.filter_1, CTRL_M);
    at = put_words(out, at, capacity, state.filter_2, CTRL_M);
    at = put_words(out, at, capacity, state.torque_1, CTRL_N);
    at = put_words(out, at, capacity, state.torque_2, CTRL_N);
    at = put_words(out, at, capacity, &state.primed, 1);
    at = put_words(out, at, capacity, &state.seeded, 1);
    at = put_words(out, at, capacity, &state.last_step, 1);
    at = put_words(out, at, capacity, &state.steps, 1);
    at = put_words(out, at, capacity, &state.model_faults, 1);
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

/* the status frame's RLSE reset count: this law has no RLSE; it reports the model faults */
int32_t ctrl_rlse_resets(void)
{
    return state.model_faults;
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
    at = put_value(out, at, capacity, (int32_t)(CTRL_ENDPOINT_ANGLES));
    at = put_value(out, at, capacity, (int32_t)(CTRL_THETA));
    at = put_value(out, at, capacity, (int32_t)(CTRL_STATE_WORDS));
    at = put_value(out, at, capacity, (int32_t)(F_BRACKET));
    at = put_value(out, at, capacity, (int32_t)(F_CONST_BRACKET));
    at = put_value(out, at, capacity, (int32_t)(F_CONST_FAST_RHS));
    at = put_value(out, at, capacity, (int32_t)(F_CONST_PHYS_DAMPING));
    at = put_value(out, at, capacity, (int32_t)(F_CONST_PHYS_FEEDBACK));
    at = put_value(out, at, capacity, (int32_t)(F_CONST_PHYS_FICT_DAMPING));
    at = put_value(out, at, capacity, (int32_t)(F_CONST_PHYS_FILTER));
    at = put_value(out, at, capacity, (int32_t)(F_CONST_PHYS_GRAVITY));
    at = put_value(out, at, capacity, (int32_t)(F_CONST_PHYS_LENGTH));
    at = put_value(out, at, capacity, (int32_t)(F_CONST_PHYS_MASS));
    at = put_value(out, at, capacity, (int32_t)(F_CONST_PHYS_RATE));
    at = put_value(out, at, capacity, (int32_t)(F_CONST_PHYS_ROTATIONAL));
    at = put_value(out, at, capacity, (int32_t)(F_CONST_PHYS_STIFFNESS));
    at = put_value(out, at, capacity, (int32_t)(F_CONST_SPRING_T2));
    at = put_value(out, at, capacity, (int32_t)(F_DEFLECTION));
    at = put_value(out, at, capacity, (int32_t)(F_ENDPOINT));
    at = put_value(out, at, capacity, (int32_t)(F_EST_RAW_PHI_BIAS));
    at = put_value(out, at, capacity, (int32_t)(F_EST_THETA_APPLIED));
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
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_BIAS));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_CARTESIAN_BIAS));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_CARTESIAN_DAMPING));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_CARTESIAN_MASS));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_CENTRIPETAL));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_COM_ACC));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_COM_JACOBIAN));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_DAMPING_FORCE));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_DAMPING_TORQUE));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_DEFLECTION_FILTER));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_FEEDBACK_ACC));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_FEEDBACK_RATE));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_FEEDBACK_TOTAL));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_INERTIAL_TORQUE));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_JACOBIAN));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_JDOT_FORCE));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_JDOT_XDOT));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_JQ_INVERSE_LEFT));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_JQ_INVERSE_PIVOT_INVERSE));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_JQ_INVERSE_RIGHT));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_MASS));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_MASS_SOLVE_LEFT));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_MASS_SOLVE_PIVOT_INVERSE));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_MASS_SOLVE_RIGHT));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_MODEL_ANGLE));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_OFFSET_FORCE));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_OMEGA));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_OMEGA_SQ));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_PATH_ACC));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_PATH_DEFLECTION));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_PATH_FORCE));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_PATH_RATE));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_QS_OFFSET));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_RATE));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_SLOW_RATE));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_SLOW_SOLVE_LEFT));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_SLOW_SOLVE_PIVOT_INVERSE));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_SLOW_SOLVE_RIGHT));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_SPRING_T2));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_STIFFNESS));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_TAU_BAR));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_TIP_ACC));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_TIP_FORCE));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_TIP_GRAM));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_TIP_RATE));
    at = put_value(out, at, capacity, (int32_t)(F_PHYS_WEIGHTED_JACOBIAN));
    at = put_value(out, at, capacity, (int32_t)(F_TAU_FAST));
    at = put_value(out, at, capacity, (int32_t)(F_TORQUE));
    at = put_bytes(out, at, capacity, CHAIN_ORDER, 3u);
    at = put_bytes(out, at, capacity, BODY_OF_X, 3u);
    at = put_constant_words(out, at, capacity, LINK_LENGTH, 3u);
    at = put_constant_words(out, at, capacity, COM_DISTANCE, 3u);
    at = put_constant_words(out, at, capacity, BODY_MASS, 3u);
    at = put_constant_words(out, at, capacity, &ROTATIONAL[0][0], 9u);
    at = put_constant_words(out, at, capacity, ACTUATOR_DAMPING, 2u);
    at = put_constant_words(out, at, capacity, STIFFNESS0, 1u);
    at = put_constant_words(out, at, capacity, SPRING_T2, 1u);
    at = put_constant_words(out, at, capacity, BRACKET, 5u);
    at = put_constant_words(out, at, capacity, PATH_ACC, 3u);
    at = put_constant_words(out, at, capacity, SLOW_RATE, 5u);
    at = put_constant_words(out, at, capacity, FEEDBACK_RATE, 4u);
    at = put_constant_words(out, at, capacity, FEEDBACK, 4u);
    at = put_constant_words(out, at, capacity, FILTER, 3u);
    at = put_value(out, at, capacity, (int32_t)(GRAVITY));
    at = put_value(out, at, capacity, (int32_t)(INV_PERIOD));
    at = put_value(out, at, capacity, (int32_t)(MINUS_INV_PERIOD));
    at = put_value(out, at, capacity, (int32_t)(FAST_RHS1_GAIN));
    at = put_value(out, at, capacity, (int32_t)(FAST_RHS1_OFFSET));
    at = put_value(out, at, capacity, (int32_t)(FAST_RHS2_GAIN));
    at = put_value(out, at, capacity, (int32_t)(FAST_RHS2_OFFSET));
    at = put_value(out, at, capacity, (int32_t)(PI_Q29));
    at = put_value(out, at, capacity, (int32_t)(INV_PI_Q31));
    at = put_value(out, at, capacity, (int32_t)(ONE_FAST_SPRING));
    at = put_value(out, at, capacity, (int32_t)(ONE_PHYS_JACOBIAN));
    at = put_value(out, at, capacity, (int32_t)(ONE_MASS_SOLVE));
    at = put_value(out, at, capacity, (int32_t)(PIVOT_MIN_JQ));
    at = put_value(out, at, capacity, (int32_t)(PIVOT_MIN_MASS));
    at = put_value(out, at, capacity, (int32_t)(PIVOT_MIN_SLOW_SOLVE));
    at = put_value(out, at, capacity, (int32_t)(PIVOT_MIN_GRAM));
    at = put_constant_words(out, at, capacity, TORQUE_LIMIT, 2u);
    at = put_constant_words(out, at, capacity, SETPOINT0, 2u);
    at = put_constant_words(out, at, capacity, HOLDING_TORQUE0, 2u);
    return at;
}
