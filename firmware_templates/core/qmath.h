/* qmath.h: the firmware's integer arithmetic, mirroring reference/fixed/qformat.py.
 *
 * Every value is an int32 word with a per-signal binary point (Qi.f, f fraction bits).
 * Products are exact in 64 bits; every narrowing rounds half up, floor(x / 2^s + 1/2),
 * computed from the halfway value h = x >> (s - 1) as h - (h >> 1) (= ceil(h / 2)), which
 * cannot overflow; every narrowing saturates to the int32 range and counts the event; there
 * is no left shift of a negative value (a bound check, then a shift of the unsigned bits);
 * division truncates toward zero with a
 * defined result for a zero divisor. Counters saturate at UINT32_MAX instead of wrapping.
 */
#ifndef QMATH_H
#define QMATH_H

#include <stddef.h>
#include <stdint.h>

/* Arithmetic right shift of a negative value is implementation-defined in C99; gcc and clang
 * define it as arithmetic (floor), which the rounding rule relies on. */
typedef char qmath_arithmetic_shift_check[(((int64_t)-3 >> 1) == -2) ? 1 : -1];

/* The exact 32 x 32 -> 64-bit products. A core with a long multiply (x86, Cortex-M3/M4/M33
 * SMULL/UMULL, RV32M MUL+MULH) does them in one or two instructions; ARMv6-M (Cortex-M0/M0+)
 * has only MULS (32 x 32 -> low 32), where gcc calls libgcc's general 64 x 64 __aeabi_lmul, so
 * (QMATH_MUL64 0) the product is built here from four 16 x 16 -> 32 MULS. Compiled by gcc or
 * clang for Thumb-1 (QMATH_MUL64_ASM), it is 17 instructions of inline assembly: the four
 * partial products, then each middle one added at bit 16 with ADDS/ADCS into the 64-bit
 * word (gcc's own code for that C is 40 instructions). Elsewhere (the host test that forces
 * QMATH_MUL64 0 under the sanitizers) it is C: the high word from the four MULS (Hacker's
 * Delight 8-2, mulhs/mulhu, every partial sum exact in 32 bits), the low word one MULS. */
#ifndef QMATH_MUL64
#if defined(__ARM_ARCH_ISA_THUMB) && __ARM_ARCH_ISA_THUMB == 1
#define QMATH_MUL64 0
#else
#define QMATH_MUL64 1
#endif
#endif

#ifndef QMATH_MUL64_ASM
#if !QMATH_MUL64 && defined(__GNUC__) && defined(__thumb__) && !defined(__thumb2__)
#define QMATH_MUL64_ASM 1
#else
#define QMATH_MUL64_ASM 0
#endif
#endif

#if QMATH_MUL64_ASM
/* p = a * b in four MULS, written straight into the register pair of the 64-bit result (%Q
 * its low word, %R its high word: gcc keeps a 64-bit value in two consecutive registers, and
 * two separate outputs cost a trip through the stack to get there); SHR is "lsrs"
 * (unsigned) or "asrs" (signed): it splits off the high halves a1, b1 and the high parts of
 * the middle products a0 b1, a1 b0 (each |.| < 2^32 unsigned, < 2^31 signed), which are
 * added at bit 16 with ADDS/ADCS. a and b are overwritten. */
#define QMATH_ARMV6M_MUL64(SHR)                                                       \
    ".syntax unified\n\t"                                                             \
    "uxth %[a0], %[a]\n\t"                                                           \
    SHR " %[a], %[a], #16\n\t"            /* a = a1 */                                \
    "uxth %Q[p], %[b]\n\t"                /* low word = b0 */                         \
    SHR " %R[p], %[b], #16\n\t"           /* high word = b1 */                        \
    "movs %[b], %Q[p]\n\t"                /* b = b0 */                                \
    "muls %Q[p], %[a0]\n\t"               /* a0 b0 */                                 \
    "muls %[b], %[a]\n\t"                 /* a1 b0 */                                 \
    "muls %[a0], %R[p]\n\t"               /* a0 b1 */                                 \
    "muls %R[p], %[a]\n\t"                /* a1 b1: the high word before the carries */ \
    "lsls %[a], %[a0], #16\n\t"                                                      \
    SHR " %[a0], %[a0], #16\n\t"                                                     \
    "adds %Q[p], %Q[p], %[a]\n\t"                                                    \
    "adcs %R[p], %[a0]\n\t"              /* + a0 b1 * 2^16 */                        \
    "lsls %[a], %[b], #16\n\t"                                                       \
    SHR " %[b], %[b], #16\n\t"                                                       \
    "adds %Q[p], %Q[p], %[a]\n\t"                                                    \
    "adcs %R[p], %[b]\n\t"               /* + a1 b0 * 2^16 */                        \
    ".syntax divided"
#endif

/* x unchanged, handed on as a plain 32-bit register (gcc and clang, where the product is the
 * compiler's; elsewhere nothing; no instruction is emitted). Where the paths of q_narrow or
 * q_div meet, gcc may keep a word's sign extension as a separate high word (the 64-bit sum
 * that a test has shown to fit, or a high word per path); each later product of the word is
 * then a 64 x 64 multiply (MUL, MLA, UMULL and an ADD on the Cortex-M4 instead of one SMULL).
 * For a word that feeds products. */
#if defined(__GNUC__) && QMATH_MUL64
#define Q_PLAIN_WORD(x) __asm__("" : "+r"(x))
#else
#define Q_PLAIN_WORD(x) ((void)0)
#endif

/* c is expected to hold: gcc and clang lay the path where it does out straight, the other
 * out of the way (the fast paths of the range tests: the saturating ends are rare); no effect
 * on the result */
#if defined(__GNUC__)
#define Q_LIKELY(c) __builtin_expect(!!(c), 1)
#define Q_UNLIKELY(c) __builtin_expect(!!(c), 0)
#else
#define Q_LIKELY(c) (c)
#define Q_UNLIKELY(c) (c)
#endif

/* the 64-bit word of high word hi and low word lo (two's complement, as gcc converts) */
static inline int64_t q_words64(int32_t hi, uint32_t lo)
{
    return (int64_t)(((uint64_t)(uint32_t)hi << 32) | lo);
}

/* a * b exact, unsigned */
static inline uint64_t q_umul64(uint32_t a, uint32_t b)
{
#if QMATH_MUL64
    return (uint64_t)a * b;
#elif QMATH_MUL64_ASM
    uint64_t p;
    uint32_t a0;
    __asm__(QMATH_ARMV6M_MUL64("lsrs")
            : [p] "=&l"(p), [a0] "=&l"(a0), [a] "+l"(a), [b] "+l"(b)
            :
            : "cc");
    return p;
#else
    uint32_t a0 = a & 0xFFFFu;
    uint32_t a1 = a >> 16;
    uint32_t b0 = b & 0xFFFFu;
    uint32_t b1 = b >> 16;
    uint32_t w0 = a0 * b0;
    uint32_t t = a1 * b0 + (w0 >> 16);              /* < 2^32: no carry lost */
    uint32_t w1 = a0 * b1 + (t & 0xFFFFu);          /* < 2^32; only its carry is used */
    uint32_t hi = a1 * b1 + (t >> 16) + (w1 >> 16);
    return ((uint64_t)hi << 32) | (a * b);            /* the low word: one MULS */
#endif
}

/* a * b exact, signed */
static inline int64_t q_smul64(int32_t a, int32_t b)
{
#if QMATH_MUL64
    return (int64_t)a * (int64_t)b;
#elif QMATH_MUL64_ASM
    int64_t p;
    int32_t a0;
    __asm__(QMATH_ARMV6M_MUL64("asrs")
            : [p] "=&l"(p), [a0] "=&l"(a0), [a] "+l"(a), [b] "+l"(b)
            :
            : "cc");
    return p;
#else
    int32_t a0 = (int32_t)((uint32_t)a & 0xFFFFu);  /* [0, 2^16) */
    int32_t a1 = a >> 16;                           /* [-2^15, 2^15) */
    int32_t b0 = (int32_t)((uint32_t)b & 0xFFFFu);
    int32_t b1 = b >> 16;
    uint32_t w0 = (uint32_t)a0 * (uint32_t)b0;
    int32_t t = a1 * b0 + (int32_t)(w0 >> 16);      /* |t| < 2^31 */
    int32_t w1 = a0 * b1 + (t & 0xFFFF);            /* |w1| < 2^31; only its carry is used */
    int32_t hi = a1 * b1 + (t >> 16) + (w1 >> 16);
    return q_words64(hi, (uint32_t)a * (uint32_t)b);    /* the low word: one MULS */
#endif
}

/* x * 2^k for 0 <= k < 64, where the caller has checked that it fits int64: a shift of the
 * bits (a multiplication by a variable power of two would be a 64 x 64 multiply on ARMv6-M,
 * and a left shift of a negative value is undefined) */
static inline int64_t q_shl64(int64_t x, int k)
{
    return (int64_t)((uint64_t)x << k);
}

/* a * (b1 2^16) exact, for -2^15 <= b1 < 2^15, in two 32-bit products of b1 and a's halves
 * a = a1 2^16 + a0: a1 b1 2^32 + a0 b1 2^16 (|a0 b1| < 2^31, |a1 b1| <= 2^30, and the high
 * word a1 b1 + floor(a0 b1 / 2^16) cannot overflow) */
static inline int64_t q_smul64_high16(int32_t a, int32_t b1)
{
#if QMATH_MUL64_ASM
    /* in the result's register pair (as QMATH_ARMV6M_MUL64); b1 through a register, as MULS
     * takes it (gcc would expand a constant factor into shifts and adds) */
    int64_t p;
    __asm__(".syntax unified\n\t"
            "uxth %Q[p], %[a]\n\t"                /* a0 */
            "asrs %R[p], %[a], #16\n\t"           /* a1 */
            "muls %Q[p], %[b1]\n\t"               /* a0 b1 */
            "muls %R[p], %[b1]\n\t"               /* a1 b1 */
            "asrs %[a], %Q[p], #16\n\t"
            "lsls %Q[p], %Q[p], #16\n\t"
            "adds %R[p], %R[p], %[a]\n\t"         /* + floor(a0 b1 / 2^16) */
            ".syntax divided"
            : [p] "=&l"(p), [a] "+l"(a)
            : [b1] "l"(b1)
            : "cc");
    return p;
#else
    int32_t low = (int32_t)((uint32_t)a & 0xFFFFu) * b1;
    int32_t high = (a >> 16) * b1 + (low >> 16);
    return q_words64(high, (uint32_t)low << 16);
#endif
}

/* leading zeros of x > 0 (defined below, with the division it serves) */
static inline int q_clz32(uint32_t x);

/* a * k exact, for a factor k that is a constant where it is used (the terms of q_lincomb): on
 * a core without a long multiply, k = 2^z is a shift (k = 1: the word itself) and k = k1 2^16
 * (1 / T, -2 / T, -Ks of a link: their low half is zero) two MULS; for a constant k the tests
 * fold away, and any k gets the same exact product */
static inline int64_t q_smul64_k(int32_t a, int32_t k)
{
#if !QMATH_MUL64
    if (k > 0 && (k & (k - 1)) == 0) {
        return q_shl64(a, 31 - q_clz32((uint32_t)k));
    }
    if ((k & 0xFFFF) == 0) {
        return q_smul64_high16(a, k >> 16);
    }
#endif
    return q_smul64(a, k);
}

/* a * b exact: q_smul64_k where gcc sees b (or a) as a constant, else q_smul64 */
static inline int64_t q_smul64_c(int32_t a, int32_t b)
{
#if !QMATH_MUL64 && defined(__GNUC__)
    if (__builtin_constant_p(b)) {
        return q_smul64_k(a, b);
    }
    if (__builtin_constant_p(a)) {
        return q_smul64_k(b, a);
    }
#endif
    return q_smul64(a, b);
}

/* q_narrow forms the halfway value in 32-bit words (QMATH_NARROW_WORDS 1) on ARMv6-M */
#ifndef QMATH_NARROW_WORDS
#define QMATH_NARROW_WORDS (!QMATH_MUL64)
#endif

/* q_lincomb always inlined (QMATH_INLINE_SUMS 1; gcc and clang) and q_dot's loop unrolled
 * (QMATH_UNROLL_ON_ARMV6M) on ARMv6-M, where a factor gcc sees as a constant makes a product
 * cheap (q_smul64_c); elsewhere the unrolled q_dot was measured to cost the RV32IMC build */
#ifndef QMATH_INLINE_SUMS
#if !QMATH_MUL64 && defined(__GNUC__)
#define QMATH_INLINE_SUMS 1
#else
#define QMATH_INLINE_SUMS 0
#endif
#endif
#if QMATH_INLINE_SUMS
#define QMATH_UNROLL_ON_ARMV6M _Pragma("GCC unroll 16")
#else
#define QMATH_UNROLL_ON_ARMV6M
#endif

/* what a saturation counter counts, per signal: the kinds of intermediate.json */
enum { SAT_WORD, SAT_ACC, SAT_ALIGN, SAT_DIV0, SAT_LIMIT, SAT_KINDS };

typedef uint32_t q_sat[SAT_KINDS];

static inline void q_count(uint32_t *counter)
{
    if (*counter < UINT32_MAX) {
        *counter += 1u;
    }
}

/* One term of a linear combination: the exact product a * b (negated if neg) with frac
 * fraction bits. A single word x in format f is the term {x, 1, f, 0}. */
typedef struct {
    int32_t a;
    int32_t b;
    int frac;
    int neg;
} q_term;

/* x lies in the int32 range: its high word is the sign extension of its low word (one
 * comparison on a 32-bit core) */
static inline int q_fits_int32(int64_t x)
{
    return (int32_t)(x >> 32) == -(int32_t)((uint32_t)(uint64_t)x >> 31);
}

/* x saturated to the int32 range (counted) */
static inline int32_t q_saturate(int64_t x, uint32_t *counter)
{
    /* x fits int32 exactly when x + 2^31 lies in [0, 2^32): one unsigned (wrapping, defined)
     * comparison instead of two signed 64-bit ones */
    if ((uint64_t)x + 0x80000000u < 0x100000000u) {
        return (int32_t)x;
    }
    q_count(counter);
    return x > 0 ? INT32_MAX : INT32_MIN;
}

/* floor(x / 2^s + 1/2) for 0 < s < 64 */
static inline int64_t q_round_shift(int64_t x, int s)
{
    return (x >> s) + (int64_t)(((uint64_t)x >> (s - 1)) & 1u);
}

/* x * 2^k, saturated to int64 (counted): the alignment of a term to a larger fraction */
static inline int64_t q_align(int64_t x, int k, uint32_t *counter)
{
    if (k == 0) {
        return x;
    }
    if (k >= 63 || x > (INT64_MAX >> k) || x < (INT64_MIN >> k)) {   /* 0 never saturates */
        q_count(counter);
        return x > 0 ? INT64_MAX : INT64_MIN;
    }
    return q_shl64(x, k);
}

/* -2^62 <= x < 2^62: the high word lies in [-2^30, 2^30), one 32-bit unsigned comparison
 * (on a 32-bit core; a 64-bit compare pair costs several instructions there) */
static inline int q_below_2_62(int64_t x)
{
    return (uint32_t)(int32_t)(x >> 32) + 0x40000000u < 0x80000000u;
}

/* acc + x, saturated to int64 (counted). The range test first: |acc| < 2^62 and |x| < 2^62
 * cannot overflow int64; it is cheaper than the flags of __builtin_add_overflow. */
static inline int64_t q_acc(int64_t acc, int64_t x, uint32_t *counter)
{
    int64_t sum;
    if (Q_LIKELY(q_below_2_62(acc) && q_below_2_62(x))) {
        return acc + x;
    }
    if (__builtin_add_overflow(acc, x, &sum)) {
        q_count(counter);
        return x > 0 ? INT64_MAX : INT64_MIN;
    }
    return sum;
}

/* q_acc for an x known to satisfy |x| <= 2^62 (a product of two int32, or its negation):
 * only acc is tested on the fast path */
static inline int64_t q_acc_product(int64_t acc, int64_t x, uint32_t *counter)
{
    if (Q_LIKELY(q_below_2_62(acc))) {
        return acc + x;
    }
    return q_acc(acc, x, counter);
}

#if QMATH_NARROW_WORDS
/* *h = the low word of x >> k (0 <= k < 64); true when x >> k fits int32. Formed from x's
 * two 32-bit words: a 64-bit temporary that lives across the test costs a round trip
 * through the stack on ARMv6-M. */
static inline int q_halfway_fits(int64_t x, int k, int32_t *h)
{
    int32_t high = (int32_t)(x >> 32);
    int32_t low = k == 0 ? (int32_t)x
                  : k < 32 ? (int32_t)(((uint32_t)x >> k) | ((uint32_t)high << (32 - k)))
                           : high >> (k - 32);
    *h = low;
    return (k < 32 ? high >> k : high >> 31) == low >> 31;
}

/* q_narrow's saturating end for shift > 0, out of line: it runs only when the result
 * saturates */
#if defined(__GNUC__)
__attribute__((noinline, cold, unused))
#endif
static int32_t q_narrow_saturate(int64_t acc, int shift, uint32_t *counter)
{
    int64_t half = acc >> (shift - 1);
    return q_saturate(half - (half >> 1), counter);
}
#endif

/* acc narrowed by shift bits (rounding rule), or scaled up if shift < 0, saturated to int32 */
static inline int32_t q_narrow(int64_t acc, int shift, uint32_t *counter)
{
    if (shift > 0) {
        /* floor(acc / 2^s + 1/2) = floor((floor(acc / 2^(s-1)) + 1) / 2): when the halfway
         * value h = acc >> (s - 1) fits int32, the result h - (h >> 1) does too, with
         * no 64-bit rounding and no saturation test */
#if QMATH_NARROW_WORDS
        int32_t h;
        if (q_halfway_fits(acc, shift - 1, &h)) {
            return h - (h >> 1);
        }
        return q_narrow_saturate(acc, shift, counter);
#else
        int64_t half = acc >> (shift - 1);
        if (Q_LIKELY(q_fits_int32(half))) {
            int32_t h = (int32_t)half;
            return h - (h >> 1);
        }
        return q_saturate(half - (half >> 1), counter);
#endif
    }
    if (shift < 0) {
        int k = -shift;
        if (acc == 0) {
            return 0;
        }
        if (k >= 32 || acc > ((int64_t)INT32_MAX >> k) || acc < ((int64_t)INT32_MIN >> k)) {
            q_count(counter);
            return acc > 0 ? INT32_MAX : INT32_MIN;
        }
        return (int32_t)q_shl64(acc, k);
    }
    return q_saturate(acc, counter);
}

/* the word x from f_from to f_to fraction bits: q_lincomb of the one term x, to the bit; a
 * narrowing is done in 32-bit arithmetic (it can neither overflow nor saturate) */
static inline int32_t q_convert(int32_t x, int f_from, int f_to, uint32_t *counter)
{
    if (f_from > f_to) {
        int32_t h = x >> (f_from - f_to - 1);
        return h - (h >> 1);
    }
    return q_narrow(x, f_from - f_to, counter);
}

/* The one multiply-accumulate (qformat.lincomb): every term aligned to the largest fraction,
 * summed in order in a saturating int64 accumulator, rounded once into fout. Always inlined
 * on ARMv6-M (QMATH_INLINE_SUMS): a call keeps the terms, formats and constant factors out of
 * reach of the constant folding that makes its products cheap there. */
#if QMATH_INLINE_SUMS
__attribute__((always_inline))
#endif
static inline int32_t q_lincomb(const q_term *terms, size_t count, int fout, q_sat sat)
{
    int top = terms[0].frac;
    int64_t acc = 0;
    size_t i;
#pragma GCC unroll 16
    for (i = 1; i < count; ++i) {
        if (terms[i].frac > top) {
            top = terms[i].frac;
        }
    }
#pragma GCC unroll 16
    for (i = 0; i < count; ++i) {
        int64_t value = q_smul64_k(terms[i].a, terms[i].b);    /* b: a constant, or 1 */
        if (terms[i].neg) {
            value = -value;
        }
        if (terms[i].frac != top) {
            value = q_align(value, top - terms[i].frac, &sat[SAT_ALIGN]);
            acc = q_acc(acc, value, &sat[SAT_ACC]);
        } else {
            acc = q_acc_product(acc, value, &sat[SAT_ACC]);
        }
    }
    return q_narrow(acc, top - fout, &sat[SAT_WORD]);
}

/* The two shapes that dominate a control step, written out so that the compiler sees the
 * formats as constants. Each equals q_lincomb of the same terms in the same order, to the bit. */

/* sum_i a[i] * b[i], every product with fp fraction bits (no alignment), into fout */
static inline int32_t q_dot(const int32_t *a, const int32_t *b, size_t count, int fp, int fout,
                            q_sat sat)
{
    int64_t acc = 0;
    size_t i;
    QMATH_UNROLL_ON_ARMV6M
    for (i = 0; i < count; ++i) {
        acc = q_acc_product(acc, q_smul64_c(a[i], b[i]), &sat[SAT_ACC]);
    }
    return q_narrow(acc, fp - fout, &sat[SAT_WORD]);
}

/* acc + sum_i a[i * sa] * b[i * sb], each product added as q_lincomb adds it (a saturating
 * int64 accumulator, counted at *counter): the accumulation of q_dot over strided rows and
 * columns, or over two vectors in one accumulator */
static inline int64_t q_acc_dot(int64_t acc, const int32_t *a, size_t sa, const int32_t *b,
                                size_t sb, size_t count, uint32_t *counter)
{
    size_t i;
    for (i = 0; i < count; ++i) {
        acc = q_acc_product(acc, q_smul64(a[i * sa], b[i * sb]), counter);
    }
    return acc;
}

/* round(x (2^t + j) / 2^t) saturated to int32 (counted), for 0 <= j < 2^t and 1 <= t <= 15:
 * q_dot of x and a constant k whose product is narrowed by s where k = (2^t + j) 2^(s - t),
 * to the bit, in 32-bit words: x + round(x j / 2^t) = x + (x >> t) j + (xl j + 2^(t-1)) >> t
 * with xl = x mod 2^t (|(x >> t) j| < 2^31, xl j < 2^30); the sum saturates toward x's sign.
 * On a core without a long multiply it replaces a 64-bit product by one or two MULS. */
static inline int32_t q_mul_one_plus(int32_t x, int32_t j, int t, uint32_t *counter)
{
    int32_t low = (int32_t)((uint32_t)x & ((1u << t) - 1u));
    int32_t part = (x >> t) * j + ((low * j + (1 << (t - 1))) >> t);
    int32_t sum;
    if (__builtin_add_overflow(x, part, &sum)) {
        q_count(counter);
        return x > 0 ? INT32_MAX : INT32_MIN;
    }
    return sum;
}

/* x (fx fraction bits) + a * b (fab fraction bits; subtracted if neg), into fout */
static inline int32_t q_add_product(int32_t x, int fx, int32_t a, int32_t b, int fab, int neg,
                                    int fout, q_sat sat)
{
    int64_t product = q_smul64(a, b);
    int64_t acc = x;
    int top = fab > fx ? fab : fx;
    if (neg) {
        product = -product;
    }
    if (fx == fout && fab > fx && fab - fx <= 31) {
        /* x 2^k + p with k = fab - fx <= 31 cannot overflow int64, and rounding it by k bits
         * gives exactly x + round(p / 2^k): when the halfway value h = p >> (k - 1) fits int32,
         * that is one 32-bit addition with an overflow test */
#if QMATH_NARROW_WORDS
        int32_t h;
        if (q_halfway_fits(product, fab - fx - 1, &h)) {
#else
        int64_t half = product >> (fab - fx - 1);
        if (Q_LIKELY(q_fits_int32(half))) {
            int32_t h = (int32_t)half;
#endif
            int32_t sum;
            if (__builtin_add_overflow(x, h - (h >> 1), &sum)) {
                q_count(&sat[SAT_WORD]);
                return x > 0 ? INT32_MAX : INT32_MIN;
            }
            return sum;
        }
    }
    if (fx != top) {
        acc = q_align(acc, top - fx, &sat[SAT_ALIGN]);
    }
    if (fab != top) {
        product = q_align(product, top - fab, &sat[SAT_ALIGN]);
    }
    return q_narrow(q_acc(acc, product, &sat[SAT_ACC]), top - fout, &sat[SAT_WORD]);
}

/* n / d truncated, for (n >> 32) < d (so the quotient fits 32 bits). A 64-bit core divides
 * natively; on a 32-bit core (QMATH_DIV64 0) two 32-bit divisions by 16-bit digits of the
 * normalised divisor (Knuth's algorithm D as in Hacker's Delight, divlu) replace the library's
 * 64-bit division: the Cortex-M4 has a 32-bit hardware divide. */
#ifndef QMATH_DIV64
#define QMATH_DIV64 (UINTPTR_MAX > 0xFFFFFFFFu)
#endif

/* leading zeros of x > 0: one instruction where the core has one (x86 BSR, ARMv7-M/v8-M CLZ,
 * RISC-V Zbb); elsewhere (ARMv6-M, RV32IMC) a five-step binary search instead of libgcc's
 * __clzsi2 call */
#ifndef QMATH_CLZ
#if (defined(__arm__) && !defined(__ARM_FEATURE_CLZ)) || (defined(__riscv) && !defined(__riscv_zbb))
#define QMATH_CLZ 0
#else
#define QMATH_CLZ 1
#endif
#endif

static inline int q_clz32(uint32_t x)
{
#if QMATH_CLZ
    return __builtin_clz(x);
#else
    int n = 0;
    if (x < 0x10000u) {
        n += 16;
        x <<= 16;
    }
    if (x < 0x1000000u) {
        n += 8;
        x <<= 8;
    }
    if (x < 0x10000000u) {
        n += 4;
        x <<= 4;
    }
    if (x < 0x40000000u) {
        n += 2;
        x <<= 2;
    }
    return x < 0x80000000u ? n + 1 : n;
#endif
}

/* A 32-bit hardware divide (QMATH_DIV32 1): ARMv7-M/v8-M mainline UDIV, RV32M DIVU, x86 DIV.
 * ARMv6-M (Cortex-M0/M0+) has none: there q_udiv64_32's two digits are formed from a
 * reciprocal of the divisor's high half (q_udiv_digit) instead of two __aeabi_uidiv calls. */
#ifndef QMATH_DIV32
#if defined(__arm__) && !defined(__ARM_FEATURE_IDIV)
#define QMATH_DIV32 0
#else
#define QMATH_DIV32 1
#endif
#endif

#if !QMATH_DIV32
/* round(2^32 / ((i + 256.5) 2^7)) - 2^16 for i = 0..255: the reciprocal of a 16-bit divisor
 * d1 in [2^15, 2^16) whose top 9 bits are i + 256, at the middle of that interval (relative
 * error below 2^-9) */
static const uint16_t Q_RECIP16[256] = {
    65280, 64772, 64268, 63768, 63272, 62779, 62290, 61805, 61324, 60846, 60372, 59901,
    59434, 58970, 58510, 58053, 57600, 57149, 56702, 56259, 55818, 55381, 54947, 54516,
    54088, 53663, 53241, 52822, 52406, 51993, 51582, 51175, 50771, 50369, 49970, 49574,
    49180, 48789, 48401, 48015, 47632, 47252, 46874, 46499, 46126, 45756, 45388, 45022,
    44659, 44298, 43940, 43584, 43230, 42879, 42530, 42183, 41838, 41496, 41155, 40817,
    40481, 40147, 39815, 39486, 39158, 38832, 38509, 38187, 37867, 37550, 37234, 36920,
    36608, 36298, 35990, 35684, 35380, 35077, 34776, 34477, 34180, 33885, 33591, 33299,
    33009, 32720, 32433, 32148, 31864, 31582, 31302, 31024, 30746, 30471, 30197, 29925,
    29654, 29385, 29117, 28851, 28586, 28323, 28061, 27800, 27541, 27284, 27028, 26773,
    26520, 26268, 26018, 25769, 25521, 25274, 25029, 24785, 24543, 24302, 24062, 23823,
    23586, 23350, 23115, 22881, 22649, 22418, 22188, 21959, 21732, 21505, 21280, 21056,
    20833, 20611, 20391, 20171, 19953, 19736, 19520, 19305, 19091, 18878, 18666, 18455,
    18245, 18037, 17829, 17622, 17417, 17212, 17009, 16806, 16605, 16404, 16204, 16006,
    15808, 15611, 15416, 15221, 15027, 14834, 14642, 14451, 14261, 14071, 13883, 13695,
    13509, 13323, 13138, 12954, 12771, 12588, 12407, 12226, 12047, 11868, 11689, 11512,
    11336, 11160, 10985, 10811, 10638, 10465, 10293, 10122, 9952, 9783, 9614, 9446,
    9279, 9112, 8947, 8782, 8617, 8454, 8291, 8129, 7968, 7807, 7647, 7488,
    7329, 7171, 7014, 6858, 6702, 6547, 6392, 6238, 6085, 5932, 5781, 5629,
    5479, 5329, 5179, 5031, 4883, 4735, 4588, 4442, 4296, 4151, 4007, 3863,
    3720, 3577, 3435, 3294, 3153, 3012, 2873, 2733, 2595, 2457, 2319, 2182,
    2046, 1910, 1775, 1640, 1506, 1372, 1239, 1106, 974, 843, 712, 581,
    451, 322, 193, 64,
};

/* r = 2^32 / d1 within about 1 for 2^15 <= d1 < 2^16, returned as r - 2^16 in [0, 2^16]:
 * the table's estimate r0 and one Newton step r0 - r0 (d1 r0 - 2^32) / 2^32, in 32-bit
 * products (d1 r0 - 2^32 is below 2^24 in magnitude, so its low word read signed is it) */
static inline uint32_t q_recip16(uint32_t d1)
{
    int32_t r0 = (int32_t)Q_RECIP16[(d1 >> 7) - 256u] + 65536;
    int32_t excess = (int32_t)(d1 * (uint32_t)r0);     /* d1 r0 - 2^32: |.| < 2^24 */
    int32_t r1 = r0 - ((r0 * (excess >> 10)) >> 22);  /* |r0 (excess >> 10)| < 2^31 */
    return (uint32_t)r1 - 65536u;
}

/* floor(u / d1) for 2^15 <= d1 < 2^16 and u < 2^32, with the remainder at *rem, from
 * m = q_recip16(d1): the estimate uh + (uh m + ul) / 2^16 (u = uh 2^16 + ul; one MULS,
 * uh m + ul < 2^32) is at most 2 below and 1 above the quotient, so that u - q d1 modulo
 * 2^32 read signed is the exact remainder of the estimate; then corrected to [0, d1). */
static inline uint32_t q_udiv_digit(uint32_t u, uint32_t d1, uint32_t m, uint32_t *rem)
{
    uint32_t uh = u >> 16;
    uint32_t q = uh + ((uh * m + (u & 0xFFFFu)) >> 16);
    int32_t r = (int32_t)(u - q * d1);
    while (r < 0) {
        q -= 1u;
        r += (int32_t)d1;
    }
    while ((uint32_t)r >= d1) {
        q += 1u;
        r -= (int32_t)d1;
    }
    *rem = (uint32_t)r;
    return q;
}
#endif

static inline uint32_t q_udiv64_32(uint64_t n, uint32_t d)
{
#if QMATH_DIV64
    return (uint32_t)(n / d);
#else
    int s = q_clz32(d);                         /* d > n >> 32 >= 0 */
    uint32_t dn = d << s;                       /* top bit set */
    uint32_t d1 = dn >> 16;
    uint32_t d0 = dn & 0xFFFFu;
    uint32_t hi = (uint32_t)(n >> 32);
    uint32_t lo = (uint32_t)n;
    uint32_t u32 = s ? (hi << s) | (lo >> (32 - s)) : hi;   /* < dn */
    uint32_t u10 = lo << s;
    uint32_t u1 = u10 >> 16;
    uint32_t u0 = u10 & 0xFFFFu;
#if QMATH_DIV32
    uint32_t q1 = u32 / d1;                     /* first digit, at most 2 too large */
    uint32_t r = u32 - q1 * d1;
#else
    uint32_t m = q_recip16(d1);
    uint32_t r;
    uint32_t q1 = q_udiv_digit(u32, d1, m, &r);
#endif
    uint32_t u21;
    uint32_t q0;
    while (q1 > 0xFFFFu || q1 * d0 > ((r << 16) | u1)) {
        q1 -= 1u;
        r += d1;
        if (r > 0xFFFFu) {
            break;
        }
    }
    u21 = ((u32 << 16) | u1) - q1 * dn;         /* the remainder, < dn: exact modulo 2^32 */
#if QMATH_DIV32
    q0 = u21 / d1;                              /* second digit */
    r = u21 - q0 * d1;
#else
    q0 = q_udiv_digit(u21, d1, m, &r);
#endif
    while (q0 > 0xFFFFu || q0 * d0 > ((r << 16) | u0)) {
        q0 -= 1u;
        r += d1;
        if (r > 0xFFFFu) {
            break;
        }
    }
    return (q1 << 16) | q0;
#endif
}

/* Fixed-point a / b (qformat.qdiv): trunc(a * 2^(fout + fb - fa) / b), saturated; b == 0 gives
 * INT32_MAX for a >= 0 and INT32_MIN otherwise, counted as SAT_DIV0. */
static inline int32_t q_div(int32_t a, int fa, int32_t b, int fb, int fout, q_sat sat)
{
    int k = fout + fb - fa;
    uint32_t ua;
    uint32_t ub;
    uint32_t q;
    if (Q_UNLIKELY(b == 0)) {
        q_count(&sat[SAT_DIV0]);
        return a >= 0 ? INT32_MAX : INT32_MIN;
    }
    if (a == 0) {
        return 0;
    }
    ua = a < 0 ? 0u - (uint32_t)a : (uint32_t)a;
    ub = b < 0 ? 0u - (uint32_t)b : (uint32_t)b;
    if (k >= 0) {
        /* |a| 2^k / |b| in unsigned arithmetic: it does not fit 32 bits (and saturates) exactly
         * when the high word of |a| 2^k reaches |b| */
        if (Q_UNLIKELY(k >= 63 || (k >= 32 ? (uint64_t)ua << (k - 32) >= ub
                                           : k > 0 && (ua >> (32 - k)) >= ub))) {
            q_count(&sat[SAT_WORD]);
            return ((a > 0) == (b > 0)) ? INT32_MAX : INT32_MIN;
        }
        q = q_udiv64_32((uint64_t)ua << k, ub);
        /* the result formed in 32-bit arithmetic, not as a saturated 64-bit value */
        if ((a > 0) == (b > 0)) {
            if (q > (uint32_t)INT32_MAX) {
                q_count(&sat[SAT_WORD]);
                return INT32_MAX;
            }
            return (int32_t)q;
        }
        if (q > (uint32_t)INT32_MAX) {                          /* -2^31 still fits */
            if (q > 0x80000000u) {
                q_count(&sat[SAT_WORD]);
            }
            return INT32_MIN;
        }
        return -(int32_t)q;
    }
    /* k < 0: |a| / (|b| 2^-k), truncated. A divisor of 2^32 or more exceeds |a| <= 2^31 and
     * the quotient is 0; a smaller one takes one 32-bit division (no 64-bit division, which
     * a 32-bit core does in a library call), and the quotient is at most 2^30: it never
     * saturates */
    if (-k >= 32 || (ub >> (32 + k)) != 0u) {
        return 0;
    }
    q = ua / (ub << -k);
    return (a > 0) == (b > 0) ? (int32_t)q : -(int32_t)q;
}

/* |x| without overflow */
static inline int64_t q_abs64(int32_t x)
{
    return x < 0 ? -(int64_t)x : (int64_t)x;
}

/* x clamped to [-limit, limit] (counted as SAT_LIMIT) */
static inline int32_t q_clamp(int32_t x, int32_t limit, q_sat sat)
{
    if (Q_UNLIKELY(x > limit)) {
        q_count(&sat[SAT_LIMIT]);
        return limit;
    }
    if (Q_UNLIKELY(x < -limit)) {
        q_count(&sat[SAT_LIMIT]);
        return -limit;
    }
    return x;
}

#endif /* QMATH_H */
