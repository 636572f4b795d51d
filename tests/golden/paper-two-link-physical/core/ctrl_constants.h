/* ctrl_constants.h: the integer constants and initial state of the paper-two-link controller.
 * Included by ctrl.c only. Each comment gives the Q format (fraction bits) of the value.
 */
#ifndef CTRL_CONSTANTS_H
#define CTRL_CONSTANTS_H

#include "ctrl_config.h"
/* the shipped law (physical): the bulk model computed on line, reference/fixed/physical */
/* chain order: chain body i carries the angle x[CHAIN_ORDER[i]], x = [q; delta]; BODY_OF_X[a]
 * is the chain body of x[a] */
static const uint8_t CHAIN_ORDER[CTRL_BODIES] = { 0, 2, 1 };
static const uint8_t BODY_OF_X[CTRL_SIZE] = { 0, 2, 1 };
/* L_i and r_i (proximal joint to centre of mass) of each body (m), frac 31 */
static const int32_t LINK_LENGTH[CTRL_BODIES] = { 536870912, 536870912, 1073741824 };
static const int32_t COM_DISTANCE[CTRL_BODIES] = { 268435456, 268435456, 536870912 };
#define F_LINK_LENGTH 31
/* m_i (kg), frac 27 */
static const int32_t BODY_MASS[CTRL_BODIES] = { 268435456, 1073741824, 1342177280 };
#define F_BODY_MASS 27
/* body and actuator inertias of the mass matrix, chain order (kg m^2), frac 28 */
static const int32_t ROTATIONAL[CTRL_BODIES][CTRL_BODIES] = {
    { 1774470212, 67108864, 55924053 },
    { 67108864, 67108864, 55924053 },
    { 55924053, 55924053, 404890146 },
};
#define F_ROTATIONAL 28
/* B_qq, actuator damping (N m s/rad), frac 29 */
static const int32_t ACTUATOR_DAMPING[CTRL_N] = { 1138166333, 230854492 };
#define F_ACTUATOR_DAMPING 29
/* g (m/s^2), frac 27 */
#define GRAVITY 1316675912
#define F_GRAVITY 27
/* Ks0_j (N m/rad), frac 22, and T^2 Ks0_j, frac 31 */
static const int32_t STIFFNESS0[CTRL_M] = { 1677721600 };
#define F_STIFFNESS0 22
static const int32_t SPRING_T2[CTRL_M] = { 21474836 };
#define F_SPRING_T2 31
/* u (3.12) / T^2 on p^d_k, p^d_{k-1}, p^d_{k-2}, p_k, p_{k-1}; D2 p^d / T^2 on the first three,
 * frac 14 */
static const int32_t BRACKET[5] = { 655360000, -1191563636, 541619835, -119156364, 113740165 };
static const int32_t PATH_ACC[3] = { 655360000, -1310720000, 655360000 };
#define F_BRACKET_COEFF 14
/* v / T on p^d_k, p^d_{k-1}, p^d_{k-2}, p_k, p_{k-1}; w / T on the last four; 1/T, -1/T (1/s),
 * frac 22 */
static const int32_t SLOW_RATE[5] = { 838860800, -1525201455, 693273388, 686340655, -693273388 };
static const int32_t FEEDBACK_RATE[4] = { -1525201455, 693273388, 1525201455, -693273388 };
#define INV_PERIOD 838860800
#define MINUS_INV_PERIOD -838860800
#define F_RATE_COEFF 22
/* u_fb / T^2 on p^d_{k-1}, p^d_{k-2}, p_k, p_{k-1}, frac 18 */
static const int32_t FEEDBACK[4] = { 1906501818, -1819842645, -1906501818, 1819842645 };
#define F_FEEDBACK_COEFF 18
/* the deflection filter F(z): 2a, -a^2, (1 - a)^2, frac 30 */
static const int32_t FILTER[3] = { 1848356305, -795447508, 20833026 };
#define F_FILTER_COEFF 30
/* (3.8) right-hand sides / T^2: gain on S and offset on the diagonal, frac 14 */
#define FAST_RHS1_GAIN 1008246154
#define FAST_RHS1_OFFSET -1310720000
#define FAST_RHS2_GAIN -387786982
#define FAST_RHS2_OFFSET 655360000
#define F_FAST_RHS 14
/* pi, frac 29: half-turns (Q0.31) to radians; 1/pi, frac 31: radians to half-turns */
#define PI_Q29 1686629713
#define INV_PI_Q31 683565276

/* values held in a signal's own format */
#define ONE_FAST_SPRING 536870912
#define ONE_PHYS_JACOBIAN 1073741824       /* the orientation row of J */
#define ONE_MASS_SOLVE 268435456        /* [0; I] of A X = [0; I] */
#define PIVOT_MIN_JQ 1074
#define PIVOT_MIN_MASS 67
#define PIVOT_MIN_SLOW_SOLVE 34
#define PIVOT_MIN_GRAM 2147
/* actuator limits (N m), F_TORQUE */
static const int32_t TORQUE_LIMIT[CTRL_N] = { 838860800, 419430400 };
static const int32_t SETPOINT0[CTRL_N] = { 751619277, 0 };      /* p^d(0) */
static const int32_t HOLDING_TORQUE0[CTRL_N] = { 153718118, 36054635 };  /* at rest */

/* the estimator's raw sample (the shipped mode) */
/* Kd0_j (N m s/rad), frac 31 */
static const int32_t FICT_DAMPING[CTRL_M] = { 0 };
#define F_FICT_DAMPING 31
/* pi / (2T) and pi / T^2: half-turn differences (Q0.31) to rad/s and rad/s^2 */
#define RAW_RATE 5147185
#define F_RAW_RATE_COEFF 14
#define RAW_ACC 2058874161
#define F_RAW_ACC_COEFF 14
/* 1/2, the mean of two torques */
#define HALF 1073741824
#define F_HALF 31
#define ONE_EST_RAW_PHI_BIAS 536870912   /* the bias entries of Phi */
#endif /* CTRL_CONSTANTS_H */
