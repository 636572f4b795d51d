/* trig.c: sine and cosine of binary angles, the integer algorithm of reference/fixed/trig.py.
 *
 * The top three bits of the angle select the octant; the offset t in [0, 2^29] (Q29 of the
 * reduced argument x = t pi / 2^31 in [0, pi/4]) feeds Taylor polynomials in u = t / 2^29
 * evaluated by Horner, every product int32 x int32 in int64, every narrowing the rounding rule
 * of qmath.h. The octant symmetries are exact.
 */
#include "trig.h"

#include "constant_words.h"
#include "qmath.h"

#define TRIG_OCTANT 0x20000000u                      /* one eighth of a turn */
#define TRIG_ONE ((int32_t)1 << TRIG_FRAC)
#define TRIG_HALF_SQRT2 759250125        /* sqrt(1/2), Q1.30 */

/* sine coefficients (pi/4)^(2k+1) / (2k+1)!, alternating signs; scale 2^SIN_FRAC[k] */
static const int32_t SIN_COEFFS[6] = { 1686629713, -1387197337, 1369108894, -1286910778, 1411255586, -2025968632 };
/* cosine coefficients b1..b6 (b0 = 1 is added exactly); scale 2^COS_FRAC[k] */
static const int32_t COS_COEFFS[6] = { -1324675879, 1089502240, -1433727481, 2021474722, -1773436073, 1060794695 };
/* Horner shifts: z (Q31) times a partial sum at scale F[k+1] gives scale F[k] */
static const int SIN_SHIFTS[5] = { 34, 36, 37, 38, 39 };
static const int COS_SHIFTS[5] = { 35, 37, 38, 38, 38 };

/* floor(x / 2^s + 1/2) for 33 <= s <= 63, from the high word alone: the result is below 2^30
 * in magnitude, so it fits int32 with the rounding bit added */
static inline int32_t round_shift_high(int64_t x, int s)
{
    int32_t half = (int32_t)(x >> 32) >> (s - 33);      /* floor(x / 2^(s-1)) */
    return half - (half >> 1);                          /* ceil(half / 2) */
}

int32_t trig_signed_angle(uint32_t a)
{
    /* uint32 -> int32 without the implementation-defined conversion of values >= 2^31 */
    return a >= 0x80000000u ? (int32_t)(a - 0x80000000u) - INT32_MAX - 1 : (int32_t)a;
}

void trig_sin_cos(uint32_t a, int32_t *sin_out, int32_t *cos_out)
{
    uint32_t octant = a >> 29;
    uint32_t t = a & (TRIG_OCTANT - 1u);
    int32_t s;
    int32_t c;
    if (octant & 1u) {
        t = TRIG_OCTANT - t;
    }
    if (t == TRIG_OCTANT) {
        s = TRIG_HALF_SQRT2;
        c = TRIG_HALF_SQRT2;
    } else {
        /* t < 2^29 here: t^2 < 2^58, z < 2^31, and every Horner product is below 2^62 */
        uint32_t z2 = (uint32_t)(q_umul64(t, t) >> 26);   /* Q32: z and its rounding bit */
        int32_t z = (int32_t)(z2 >> 1) + (int32_t)(z2 & 1u);               /* Q31, rounded */
        int32_t p = SIN_COEFFS[5];
        int32_t q = COS_COEFFS[5];
        int32_t s2;
        int k;
        for (k = 4; k >= 0; --k) {
            p = SIN_COEFFS[k] + round_shift_high(q_smul64(z, p), SIN_SHIFTS[k]);
            q = COS_COEFFS[k] + round_shift_high(q_smul64(z, q), COS_SHIFTS[k]);
        }
        s2 = (int32_t)(q_smul64((int32_t)t, p) >> 29);   /* |t p| < 2^60: fits */
        s = s2 - (s2 >> 1);
        c = TRIG_ONE + round_shift_high(q_smul64(z, q), 33);
    }
    if ((octant + 1u) & 2u) {
        int32_t swap = s;
        s = c;
        c = swap;
    }
    if (octant & 4u) {
        s = -s;
    }
    if ((octant + 2u) & 4u) {
        c = -c;
    }
    *sin_out = s;
    *cos_out = c;
}

size_t trig_constant_words(int32_t *out, size_t at, size_t capacity)
{
    at = put_constant_value(out, at, capacity, (int32_t)(TRIG_FRAC));
    at = put_constant_value(out, at, capacity, (int32_t)(TRIG_HALF_SQRT2));
    at = put_constant_words(out, at, capacity, SIN_COEFFS, 6u);
    at = put_constant_words(out, at, capacity, COS_COEFFS, 6u);
    at = put_constant_ints(out, at, capacity, SIN_SHIFTS, 5u);
    at = put_constant_ints(out, at, capacity, COS_SHIFTS, 5u);
    return at;
}
