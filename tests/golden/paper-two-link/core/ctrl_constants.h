/* ctrl_constants.h: the integer constants and initial state of the paper-two-link controller.
 * Included by ctrl.c only. Each comment gives the Q format (fraction bits) of the value.
 */
#ifndef CTRL_CONSTANTS_H
#define CTRL_CONSTANTS_H

#include "ctrl_config.h"

/* chain order: chain body i carries the sensor angle x[CHAIN_ORDER[i]], x = [q; delta] */
static const uint8_t CHAIN_ORDER[CTRL_BODIES] = { 0, 2, 1 };
/* link lengths L_i (m), frac 31 */
static const int32_t LINK_LENGTH[CTRL_BODIES] = { 536870912, 536870912, 1073741824 };
#define F_LINK_LENGTH 31
/* T / 2 (zoh regressor) or T (s), frac 31 */
#define TORQUE_PERIOD 5368709
#define F_TORQUE_PERIOD 31
/* -(T Ks_j + Kd_j) and Kd_j of the regressor (4.3), frac 29 / 31 */
static const int32_t SPRING_REGRESSOR[CTRL_M] = { -1073741824 };
#define F_SPRING_REGRESSOR 29
static const int32_t DAMPING_REGRESSOR[CTRL_M] = { 0 };
#define F_DAMPING_REGRESSOR 31
/* 1/T, -2/T, -1/T (1/s), frac 22 */
#define INV_PERIOD 838860800
#define MINUS_TWO_INV_PERIOD -1677721600
#define MINUS_INV_PERIOD -838860800
#define F_INV_PERIOD 22
/* 1/gamma, the RLSE forgetting (4.6), frac 30 */
#define INV_FORGETTING 1342177280
#define F_INV_FORGETTING 30
/* (4.7) bracket / T^2 coefficients on p^d_k, p^d_{k-1}, p^d_{k-2}, p_k, p_{k-1} (those of
 * e_{k-1} = p^d_{k-1} - p_k and e_{k-2} = p^d_{k-2} - p_{k-1} folded in), frac 14 */
static const int32_t BRACKET[5] = { 655360000, -1191563636, 541619835, -119156364, 113740165 };
#define F_BRACKET_COEFF 14
/* Ks^-1 (rad/(N m)) and T^2 Ks (N m s^2/rad), frac 31 / 31 */
static const int32_t INV_STIFFNESS[CTRL_M] = { 5368709 };
#define F_INV_STIFFNESS 31
static const int32_t SPRING_T2[CTRL_M] = { 21474836 };
#define F_SPRING_T2 31
/* (3.8) right-hand sides / T^2: gain on S and offset on the diagonal, frac 14 */
#define FAST_RHS1_GAIN 1008246154
#define FAST_RHS1_OFFSET -1310720000
#define FAST_RHS2_GAIN -387786982
#define FAST_RHS2_OFFSET 655360000
#define F_FAST_RHS 14
/* pi, frac 29: half-turns (Q0.31) to radians */
#define PI_Q29 1686629713

/* values held in a signal's own format */
#define P0_COVARIANCE 335544320              /* P0 = 20 I, F_COVARIANCE */
#define P_RESET_COVARIANCE 838860800    /* reset when a diagonal exceeds 50 */
#define ONE_REGRESS_PHI 1073741824       /* the regressor's constant 1 */
#define ONE_FAST_SPRING 536870912
#define ONE_RLSE_DENOMINATOR 33554432
#define PIVOT_MIN_SLOW 134
#define PIVOT_MIN_GRAM 2147
/* actuator limits (N m), F_TORQUE */
static const int32_t TORQUE_LIMIT[CTRL_N] = { 1677721600, 838860800 };
/* sampled triangle excitation (N m), F_TORQUE, one period per joint */
static const uint8_t EXCITATION_PERIOD[CTRL_N] = { 3, 5 };
static const int32_t EXCITATION[CTRL_N][CTRL_EXCITATION_MAX_PERIOD] = {
    { 0, 139810133, -139810133 },
    { 0, 167772160, 83886080, -83886080, -167772160 },
};

/* initial state: Theta_0 from the model at the start's static equilibrium */
static const int32_t THETA_E0[CTRL_SIZE][CTRL_SIZE] = {
    { -16040000, 78056795, 44343369 },
    { -6014072, 22555263, 169529314 },
    { -125856715, -197030684, 610940879 },
};
static const int32_t THETA_C0[CTRL_SIZE] = { -41011719, -143018585, -266976368 };
static const int32_t SETPOINT0[CTRL_N] = { 751619277, 0 };      /* p^d(0) */
static const int32_t HOLDING_TORQUE0[CTRL_N] = { 307436236, 72109270 };  /* at rest */

#endif /* CTRL_CONSTANTS_H */
