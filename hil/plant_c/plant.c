/*
 * flexarm compiled plant: one sampling period of the bulk-model arm, classical RK4 under a
 * zero-order hold, for any chain of up to PLANT_MAX_BODIES rigid bodies.
 *
 * The same IEEE double operations in the same order as the Python plant's list paths
 * (reference/plant.py _rk4_loops, reference/dynamics.py _acceleration_loops and
 * _solve_spd_loops; their written-out three-body forms are the same operations), so the state
 * is the same to the bit.  That holds only when built as hil/plant_c/__init__.py builds it:
 * -O2 -ffp-contract=off (no fused multiply-add), no -ffast-math, and -fno-builtin so that
 * sin and cos are the calls libm's sin and cos (which Python's math module calls), never
 * merged into sincos or folded.
 *
 * Where Python would raise (math.sin/cos of an infinity, math.sqrt of a negative number, a
 * division by zero) plant_advance returns PLANT_DOMAIN and the caller reruns the period in
 * Python, which raises as before.
 */
#include <math.h>

#define PLANT_MAX_BODIES 16
#define PLANT_OK 0
#define PLANT_DOMAIN 1
#define PLANT_TOO_BIG 2

/* The arm in chain order (ArmDynamics' _scalar_* lists); x is in the paper's [q; delta]. */
typedef struct {
    int size;                                   /* n + m bodies */
    int n;                                      /* actual joints */
    int chain_of[PLANT_MAX_BODIES];             /* position in x of chain joint j */
    double lengths[PLANT_MAX_BODIES];           /* L_i, m */
    double masses[PLANT_MAX_BODIES];            /* m_i, kg */
    double com[PLANT_MAX_BODIES];               /* r_i, centre of mass from the joint, m */
    double rotational[PLANT_MAX_BODIES][PLANT_MAX_BODIES]; /* inertias + actuator inertia */
    double damping[PLANT_MAX_BODIES];           /* B on q_dot, N m s/rad (n) */
    double stiffness[PLANT_MAX_BODIES];         /* Ks, N m/rad (m) */
    double fict_damping[PLANT_MAX_BODIES];      /* Kd, N m s/rad (m) */
    double gravity;                             /* m/s^2 along -y */
} plant_arm;

/* The largest body count this build handles (the caller checks its arm against it). */
int plant_max_bodies(void) { return PLANT_MAX_BODIES; }

static int checked_trig(double phi, double *c, double *s)
{
    if (isinf(phi))
        return PLANT_DOMAIN;                    /* math.cos: "math domain error" */
    *c = cos(phi);
    *s = sin(phi);
    return PLANT_OK;
}

/* solve_spd: A x = rhs by Cholesky, A given as its lower triangle (_solve_spd_loops). */
static int solve_spd(int size, double a[][PLANT_MAX_BODIES], const double *rhs, double *x)
{
    double lower[PLANT_MAX_BODIES][PLANT_MAX_BODIES];
    double y[PLANT_MAX_BODIES];
    for (int i = 0; i < size; i++) {
        for (int j = 0; j <= i; j++) {
            double total = a[i][j];
            if (j) {
                double acc = lower[i][0] * lower[j][0];
                for (int k = 1; k < j; k++)
                    acc += lower[i][k] * lower[j][k];
                total -= acc;
            }
            if (j == i) {
                if (total < 0.0)
                    return PLANT_DOMAIN;        /* math.sqrt of a negative number */
                lower[i][j] = sqrt(total);
            } else {
                if (lower[j][j] == 0.0)
                    return PLANT_DOMAIN;        /* ZeroDivisionError */
                lower[i][j] = total / lower[j][j];
            }
        }
    }
    for (int i = 0; i < size; i++) {            /* L y = rhs */
        double total = rhs[i];
        if (i) {
            double acc = lower[i][0] * y[0];
            for (int k = 1; k < i; k++)
                acc += lower[i][k] * y[k];
            total -= acc;
        }
        if (lower[i][i] == 0.0)
            return PLANT_DOMAIN;
        y[i] = total / lower[i][i];
    }
    for (int i = size - 1; i >= 0; i--) {       /* L^T x = y */
        double total = y[i];
        if (i + 1 < size) {
            double acc = lower[i + 1][i] * x[i + 1];
            for (int k = i + 2; k < size; k++)
                acc += lower[k][i] * x[k];
            total -= acc;
        }
        x[i] = total / lower[i][i];
    }
    return PLANT_OK;
}

/* acceleration_list: [q_dd; delta_dd] from (2.1)-(2.2) by Kane's method (_acceleration_loops). */
static int acceleration(const plant_arm *arm, const double *x, const double *x_dot,
                        const double *tau, double *out)
{
    const int size = arm->size, n = arm->n;
    double c[PLANT_MAX_BODIES], s[PLANT_MAX_BODIES], w2[PLANT_MAX_BODIES];
    double px[PLANT_MAX_BODIES + 1], py[PLANT_MAX_BODIES + 1];
    double qx[PLANT_MAX_BODIES + 1], qy[PLANT_MAX_BODIES + 1];
    double mass[PLANT_MAX_BODIES][PLANT_MAX_BODIES];
    double rhs_x[PLANT_MAX_BODIES], rhs[PLANT_MAX_BODIES], solution[PLANT_MAX_BODIES];
    double jx[PLANT_MAX_BODIES], jy[PLANT_MAX_BODIES];
    double phi = 0.0, omega = 0.0;
    px[0] = py[0] = qx[0] = qy[0] = 0.0;
    /* absolute angles and rates; prefix sums of L u_perp and of L omega^2 u (sum_{l<i}) */
    for (int k = 0; k < size; k++) {
        const int joint = arm->chain_of[k];
        const double length = arm->lengths[k];
        phi += x[joint];
        omega += x_dot[joint];
        if (checked_trig(phi, &c[k], &s[k]) != PLANT_OK)
            return PLANT_DOMAIN;
        w2[k] = omega * omega;
        px[k + 1] = px[k] - length * s[k];
        py[k + 1] = py[k] + length * c[k];
        qx[k + 1] = qx[k] + length * w2[k] * c[k];
        qy[k + 1] = qy[k] + length * w2[k] * s[k];
    }
    for (int j = 0; j < size; j++)
        for (int k = 0; k <= j; k++)
            mass[j][k] = arm->rotational[j][k];
    /* (2.1)-(2.2)'s right-hand side before the bias, in the order of x */
    for (int k = 0; k < n; k++)
        rhs_x[k] = tau[k] - arm->damping[k] * x_dot[k];
    for (int k = n; k < size; k++)
        rhs_x[k] = -arm->stiffness[k - n] * x[k] - arm->fict_damping[k - n] * x_dot[k];
    for (int j = 0; j < size; j++)
        rhs[j] = rhs_x[arm->chain_of[j]];
    for (int i = 0; i < size; i++) {
        const double m_i = arm->masses[i], r_i = arm->com[i];
        const double bx = px[i] - r_i * s[i], by = py[i] + r_i * c[i];
        for (int k = 0; k <= i; k++) {
            jx[k] = bx - px[k];
            jy[k] = by - py[k];
        }
        const double ax = -(qx[i] + r_i * w2[i] * c[i]);
        const double ay = -(qy[i] + r_i * w2[i] * s[i]) + arm->gravity;
        for (int j = 0; j <= i; j++) {
            const double mjx = m_i * jx[j], mjy = m_i * jy[j];
            rhs[j] -= mjx * ax + mjy * ay;
            for (int k = 0; k <= j; k++)
                mass[j][k] = mass[j][k] + (mjx * jx[k] + mjy * jy[k]);
        }
    }
    if (solve_spd(size, mass, rhs, solution) != PLANT_OK)
        return PLANT_DOMAIN;
    for (int j = 0; j < size; j++)
        out[arm->chain_of[j]] = solution[j];
    return PLANT_OK;
}

/*
 * Plant.advance: `substeps` classical RK4 steps of `h` with tau held (_rk4_loops); x and
 * x_dot (size entries each) are updated in place only when the whole period succeeded.
 */
int plant_advance(const plant_arm *arm, double *x, double *x_dot, const double *tau,
                  double h, int substeps)
{
    const int size = arm->size;
    const double half = 0.5 * h;
    double xs[PLANT_MAX_BODIES], vs[PLANT_MAX_BODIES];
    double x2[PLANT_MAX_BODIES], v2[PLANT_MAX_BODIES], x3[PLANT_MAX_BODIES];
    double v3[PLANT_MAX_BODIES], x4[PLANT_MAX_BODIES], v4[PLANT_MAX_BODIES];
    double a1[PLANT_MAX_BODIES], a2[PLANT_MAX_BODIES], a3[PLANT_MAX_BODIES];
    double a4[PLANT_MAX_BODIES];
    if (size < 1 || size > PLANT_MAX_BODIES || arm->n < 0 || arm->n > size)
        return PLANT_TOO_BIG;
    for (int i = 0; i < size; i++) {
        xs[i] = x[i];
        vs[i] = x_dot[i];
    }
    for (int step = 0; step < substeps; step++) {
        if (acceleration(arm, xs, vs, tau, a1) != PLANT_OK)
            return PLANT_DOMAIN;
        for (int i = 0; i < size; i++) {
            x2[i] = xs[i] + half * vs[i];
            v2[i] = vs[i] + half * a1[i];
        }
        if (acceleration(arm, x2, v2, tau, a2) != PLANT_OK)
            return PLANT_DOMAIN;
        for (int i = 0; i < size; i++) {
            x3[i] = xs[i] + half * v2[i];
            v3[i] = vs[i] + half * a2[i];
        }
        if (acceleration(arm, x3, v3, tau, a3) != PLANT_OK)
            return PLANT_DOMAIN;
        for (int i = 0; i < size; i++) {
            x4[i] = xs[i] + h * v3[i];
            v4[i] = vs[i] + h * a3[i];
        }
        if (acceleration(arm, x4, v4, tau, a4) != PLANT_OK)
            return PLANT_DOMAIN;
        for (int i = 0; i < size; i++) {
            xs[i] = xs[i] + h / 6.0 * (vs[i] + 2.0 * v2[i] + 2.0 * v3[i] + v4[i]);
            vs[i] = vs[i] + h / 6.0 * (a1[i] + 2.0 * a2[i] + 2.0 * a3[i] + a4[i]);
        }
    }
    for (int i = 0; i < size; i++) {
        x[i] = xs[i];
        x_dot[i] = vs[i];
    }
    return PLANT_OK;
}
