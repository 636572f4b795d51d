/* estimator.h: the shipped mode's estimator and supervisor after the raw sample.
 *
 * Mirrors reference/fixed/physical/estimator.py (EstimatorProgram) and supervisor.py to the
 * bit. The law's side computes the raw residual r_k and the structural entries of the raw
 * regressor Phi_k at t_{k-1} and passes them in; the theta the law applies comes out.
 * Normalised coordinates: u = S^-1 theta, P_n = S^-1 P S^-1 (prior I), rows weighted by
 * W = 1 / row noise (see estimator.py).
 */
#ifndef EST_ESTIMATOR_H
#define EST_ESTIMATOR_H

#include <stddef.h>
#include <stdint.h>

#include "qmath.h"

#define EST_N 2                  /* actual joints */
#define EST_M 1                  /* fictitious joints */
#define EST_ROWS 3               /* rows of the joint-space model, n + m */
#define EST_PARAMS 5             /* p = 1 + 2m + n: payload, stiffness_j, damping_j, bias_i */
#define EST_ENTRIES 7            /* structural entries of Phi */
#define EST_STATE_WORDS 64

/* Fraction bits of every signal (the scaling plan); a signal in Qi.f holds x * 2^f. */
#define F_EST_RAW_RESIDUAL 19
#define F_EST_RAW_PHI_PAYLOAD 23
#define F_EST_RAW_PHI_STIFFNESS 24
#define F_EST_RAW_PHI_DAMPING 30
#define F_EST_RAW_PHI_BIAS 29
#define F_EST_RESIDUAL 27
#define F_EST_PHI_PAYLOAD 26
#define F_EST_PHI_STIFFNESS 26
#define F_EST_PHI_DAMPING 26
#define F_EST_PHI_BIAS 26
#define F_EST_PREDICTION_ERROR 27
#define F_EST_P_ROW 26
#define F_EST_ROW_P_ROW 22
#define F_EST_DENOMINATOR 22
#define F_EST_INVERSE_DENOMINATOR 30
#define F_EST_GAIN 31
#define F_EST_ERROR 27
#define F_EST_NORMALIZED_THETA 28
#define F_EST_COVARIANCE 29
#define F_EST_COVARIANCE_FACTOR 29
#define F_EST_PROJECTION_EXCESS 27
#define F_EST_PROJECTION_RATIO 26
#define F_EST_THETA_APPLIED 26

/* Signals with saturation counters (their sites in estimator.py). */
enum est_signal {
    ESTSIG_EST_RAW_RESIDUAL,
    ESTSIG_EST_RAW_PHI_PAYLOAD,
    ESTSIG_EST_RAW_PHI_STIFFNESS,
    ESTSIG_EST_RAW_PHI_DAMPING,
    ESTSIG_EST_RAW_PHI_BIAS,
    ESTSIG_EST_RESIDUAL,
    ESTSIG_EST_PHI_PAYLOAD,
    ESTSIG_EST_PHI_STIFFNESS,
    ESTSIG_EST_PHI_DAMPING,
    ESTSIG_EST_PHI_BIAS,
    ESTSIG_EST_PREDICTION_ERROR,
    ESTSIG_EST_P_ROW,
    ESTSIG_EST_ROW_P_ROW,
    ESTSIG_EST_DENOMINATOR,
    ESTSIG_EST_INVERSE_DENOMINATOR,
    ESTSIG_EST_GAIN,
    ESTSIG_EST_ERROR,
    ESTSIG_EST_NORMALIZED_THETA,
    ESTSIG_EST_COVARIANCE,
    ESTSIG_EST_COVARIANCE_FACTOR,
    ESTSIG_EST_PROJECTION_EXCESS,
    ESTSIG_EST_PROJECTION_RATIO,
    ESTSIG_EST_THETA_APPLIED,
    ESTSIG_EST_SUP_ENERGY,
    ESTSIG_EST_SUP_COST,
    EST_SIGNALS
};

/* Regressor entries (est_update's raw_phi), in this order: the payload column (rows
 * 0..n+m-1), stiffness_j and damping_j (row n + j), bias_i (row i, raw value 1); each in the
 * format of its group, F_EST_RAW_PHI_<GROUP>. */
typedef struct {
    int32_t theta_normalized[EST_PARAMS];          /* u, F_EST_NORMALIZED_THETA */
    int32_t covariance[EST_PARAMS][EST_PARAMS];    /* P_n, symmetric, F_EST_COVARIANCE */
    int32_t residual_1[EST_ROWS];                  /* y_{k-1} = W F[r], F_EST_RESIDUAL */
    int32_t residual_2[EST_ROWS];                  /* y_{k-2} */
    int32_t phi_1[EST_ENTRIES];                    /* h_{k-1} = W F[Phi] S, F_EST_PHI_* */
    int32_t phi_2[EST_ENTRIES];                    /* h_{k-2} */
    int32_t theta_applied[EST_PARAMS];             /* what the law applies, F_EST_THETA_APPLIED */
    int32_t cost_nominal;                          /* J_nom, cost_frac fraction bits */
    int32_t cost_estimate;                         /* J_est, cost_frac fraction bits */
    int32_t cost_frac;                             /* the costs' shared fraction, 0..62 */
    int32_t using_estimate;                        /* 0 or 1 */
    int32_t measured_run;                          /* consecutive measured samples, 0..3 */
    int32_t samples;                               /* filtered samples since a restart, 0..warmup */
    int32_t updates;                               /* counters: saturate at INT32_MAX */
    int32_t switches;
    int32_t samples_on_estimate;
    q_sat sat[EST_SIGNALS];                        /* saturations per signal and kind */
} est_state;

/* The state before est_start: u = 0, P_n = I, nothing applied. */
void est_init(est_state *s);

/* At rest for all t < 0: filters in steady state at the raw values, one least-squares update,
 * the supervisor seeded if learn. applied: the theta the law applies. */
void est_start(est_state *s, const int32_t raw_residual[EST_ROWS],
               const int32_t raw_phi[EST_ENTRIES], int learn, int32_t applied[EST_PARAMS]);

/* Samples were lost (gap) or a safe state was left (reseed): wait for three measured samples. */
void est_gap(est_state *s);
void est_reseed(est_state *s);

/* Whether the next est_update reads its inputs (not on the first two samples after a gap). */
int est_wants_sample(const est_state *s);

/* One sample: raw r_k and Phi_k at t_{k-1}; applied: the theta the law applies. */
void est_update(est_state *s, const int32_t raw_residual[EST_ROWS],
                const int32_t raw_phi[EST_ENTRIES], int learn, int32_t applied[EST_PARAMS]);

/* Every state word in the order of estimator.py's state_layout; returns the count. */
size_t est_state_words(const est_state *s, int32_t *out, size_t capacity);

/* All saturations counted so far. */
uint32_t est_saturation_total(const est_state *s);

#endif /* EST_ESTIMATOR_H */
