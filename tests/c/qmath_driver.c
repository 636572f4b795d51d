/* qmath_driver.c: reads operations on stdin, prints what core/qmath.h computes, for
 * tests/test_qmath_c.py to compare with reference/fixed/qformat.py.
 *   L count fout  (a b frac neg)*count   -> q_lincomb       -> "value word acc align"
 *   D count fp fout (a b)*count          -> q_dot           -> "value word acc align"
 *   P x fx a b fab neg fout              -> q_add_product   -> "value word acc align"
 *   Q a fa b fb fout                     -> q_div           -> "value word div0"
 *   C x f_from f_to                      -> q_convert       -> "value word"
 *   U n d  (n < d 2^32, as decimal)      -> q_udiv64_32     -> "value 0 0 0 0"
 */
#include <stdio.h>

#include "qmath.h"

int main(void)
{
    char op;
    while (scanf(" %c", &op) == 1) {
        q_sat sat = { 0, 0, 0, 0, 0 };
        long long value = 0;
        if (op == 'L' || op == 'D' || op == 'S') {
            q_term terms[16];
            int32_t a[16];
            int32_t b[16];
            int count;
            int fp = 0;
            int fout;
            int i;
            if (scanf("%d", &count) != 1 || count < 1 || count > 16) {
                return 2;
            }
            if (op != 'L' && scanf("%d", &fp) != 1) {
                return 2;
            }
            if (scanf("%d", &fout) != 1) {
                return 2;
            }
            for (i = 0; i < count; ++i) {
                long long x;
                long long y;
                int frac = 0;
                int neg = 0;
                if (op == 'L') {
                    if (scanf("%lld %lld %d %d", &x, &y, &frac, &neg) != 4) {
                        return 2;
                    }
                    terms[i].a = (int32_t)x;
                    terms[i].b = (int32_t)y;
                    terms[i].frac = frac;
                    terms[i].neg = neg;
                } else {
                    if (scanf("%lld %lld", &x, &y) != 2) {
                        return 2;
                    }
                    a[i] = (int32_t)x;
                    b[i] = (int32_t)y;
                }
            }
            if (op == 'S') {
                /* q_acc_dot over interleaved rows (stride 2), in two parts, one accumulator */
                int32_t ab[32];
                size_t half = (size_t)count / 2u;
                int64_t acc;
                for (i = 0; i < count; ++i) {
                    ab[2 * i] = a[i];
                    ab[2 * i + 1] = b[i];
                }
                acc = q_acc_dot(0, ab, 2, ab + 1, 2, half, &sat[SAT_ACC]);
                acc = q_acc_dot(acc, ab + 2 * half, 2, ab + 2 * half + 1, 2,
                                (size_t)count - half, &sat[SAT_ACC]);
                value = q_narrow(acc, fp - fout, &sat[SAT_WORD]);
            } else {
                value = op == 'L' ? q_lincomb(terms, (size_t)count, fout, sat)
                                  : q_dot(a, b, (size_t)count, fp, fout, sat);
            }
        } else if (op == 'P') {
            long long x, a, b;
            int fx, fab, neg, fout;
            if (scanf("%lld %d %lld %lld %d %d %d", &x, &fx, &a, &b, &fab, &neg, &fout) != 7) {
                return 2;
            }
            value = q_add_product((int32_t)x, fx, (int32_t)a, (int32_t)b, fab, neg, fout, sat);
        } else if (op == 'Q') {
            long long a, b;
            int fa, fb, fout;
            if (scanf("%lld %d %lld %d %d", &a, &fa, &b, &fb, &fout) != 5) {
                return 2;
            }
            value = q_div((int32_t)a, fa, (int32_t)b, fb, fout, sat);
        } else if (op == 'U') {
            unsigned long long n;
            unsigned long d;
            if (scanf("%llu %lu", &n, &d) != 2 || d == 0 || d > 0xFFFFFFFFul ||
                (n >> 32) >= d) {
                return 2;
            }
            value = q_udiv64_32((uint64_t)n, (uint32_t)d);
        } else if (op == 'C') {
            long long x;
            int f_from, f_to;
            if (scanf("%lld %d %d", &x, &f_from, &f_to) != 3) {
                return 2;
            }
            value = q_convert((int32_t)x, f_from, f_to, &sat[SAT_WORD]);
        } else {
            return 2;
        }
        printf("%lld %u %u %u %u\n", value, (unsigned)sat[SAT_WORD], (unsigned)sat[SAT_ACC],
               (unsigned)sat[SAT_ALIGN], (unsigned)sat[SAT_DIV0]);
    }
    return 0;
}
