/* trig.h: sine and cosine of 32-bit binary angles in Q1.30 (mirror of reference/fixed/trig.py). */
#ifndef TRIG_H
#define TRIG_H

#include <stddef.h>
#include <stdint.h>

#define TRIG_FRAC 30   /* sin and cos are Q1.30: +1.0 is 2^30 */

/* sin and cos of the binary angle a (2^32 counts one turn), both in Q1.30, error < 2^-30.4 */
void trig_sin_cos(uint32_t a, int32_t *sin_out, int32_t *cos_out);

/* the binary angle a read as a signed number of half-turns, Q0.31, in [-2^31, 2^31) */
int32_t trig_signed_angle(uint32_t a);

/* the constants of trig.c (its tables, TRIG_FRAC, TRIG_HALF_SQRT2) as int32 words at out[at..]
 * (those that fit in capacity), for ctrl_constant_words; returns the index after them */
size_t trig_constant_words(int32_t *out, size_t at, size_t capacity);

#endif /* TRIG_H */
