/* qmath_record_driver.c: core/qmath.h operations read as binary records through the
 * verification HAL (hal_verify_*), so that the same driver runs natively and under qemu on
 * every bare-metal target (tests/test_cores.py compares with reference/fixed/qformat.py).
 *
 * Input: records of QMATH_RECORD_WORDS little-endian int32: op, then its operands
 *   'L' count fout (a b frac neg)*count   -> q_lincomb
 *   'D' count fp fout (a b)*count         -> q_dot
 *   'S' count fp fout (a b)*count         -> q_acc_dot over interleaved rows (stride 2), in
 *                                            two parts into one accumulator, then q_narrow
 *   'P' x fx a b fab neg fout             -> q_add_product
 *   'Q' a fa b fb fout                    -> q_div
 *   'C' x f_from f_to                     -> q_convert
 *   'M' a b                               -> q_smul64, q_umul64 (value = low word; the high
 *                                            words go to the counter slots)
 *   'K' a k                               -> q_smul64_k (value = low word, the high word in
 *                                            the word counter's slot)
 * Output per record, 5 int32: value, then the word, acc, align and div0 counters.
 */
#include <stddef.h>
#include <stdint.h>

#include "hal_verify.h"
#include "qmath.h"

#define QMATH_RECORD_WORDS 68
#define QMATH_MAX_TERMS 16

static int32_t word_at(const uint8_t *bytes, size_t index)
{
    const uint8_t *b = bytes + 4u * index;
    uint32_t value = (uint32_t)b[0] | ((uint32_t)b[1] << 8) | ((uint32_t)b[2] << 16) |
                     ((uint32_t)b[3] << 24);
    return value >= 0x80000000u ? (int32_t)(value - 0x80000000u) - INT32_MAX - 1
                                : (int32_t)value;
}

static void put_word(uint8_t *bytes, size_t index, uint32_t value)
{
    uint8_t *b = bytes + 4u * index;
    b[0] = (uint8_t)(value & 0xFFu);
    b[1] = (uint8_t)((value >> 8) & 0xFFu);
    b[2] = (uint8_t)((value >> 16) & 0xFFu);
    b[3] = (uint8_t)((value >> 24) & 0xFFu);
}

static int32_t run(const uint8_t *in, q_sat sat)
{
    int32_t op = word_at(in, 0);
    size_t count = (size_t)(word_at(in, 1) & 0xF) + 1u;    /* 1..16 */
    q_term terms[QMATH_MAX_TERMS];
    int32_t a[QMATH_MAX_TERMS];
    int32_t b[QMATH_MAX_TERMS];
    size_t i;
    if (op == 'L') {
        for (i = 0; i < count; ++i) {
            terms[i].a = word_at(in, 3 + 4 * i);
            terms[i].b = word_at(in, 4 + 4 * i);
            terms[i].frac = (int)word_at(in, 5 + 4 * i);
            terms[i].neg = (int)word_at(in, 6 + 4 * i);
        }
        return q_lincomb(terms, count, (int)word_at(in, 2), sat);
    }
    if (op == 'D') {
        for (i = 0; i < count; ++i) {
            a[i] = word_at(in, 4 + 2 * i);
            b[i] = word_at(in, 5 + 2 * i);
        }
        return q_dot(a, b, count, (int)word_at(in, 2), (int)word_at(in, 3), sat);
    }
    if (op == 'S') {
        int32_t ab[2 * QMATH_MAX_TERMS];
        size_t half = count / 2u;
        int64_t acc;
        for (i = 0; i < count; ++i) {
            ab[2 * i] = word_at(in, 4 + 2 * i);
            ab[2 * i + 1] = word_at(in, 5 + 2 * i);
        }
        acc = q_acc_dot(0, ab, 2, ab + 1, 2, half, &sat[SAT_ACC]);
        acc = q_acc_dot(acc, ab + 2 * half, 2, ab + 2 * half + 1, 2, count - half,
                        &sat[SAT_ACC]);
        return q_narrow(acc, (int)word_at(in, 2) - (int)word_at(in, 3), &sat[SAT_WORD]);
    }
    if (op == 'P') {
        return q_add_product(word_at(in, 1), (int)word_at(in, 2), word_at(in, 3),
                             word_at(in, 4), (int)word_at(in, 5), (int)word_at(in, 6),
                             (int)word_at(in, 7), sat);
    }
    if (op == 'Q') {
        return q_div(word_at(in, 1), (int)word_at(in, 2), word_at(in, 3), (int)word_at(in, 4),
                     (int)word_at(in, 5), sat);
    }
    if (op == 'C') {
        return q_convert(word_at(in, 1), (int)word_at(in, 2), (int)word_at(in, 3),
                         &sat[SAT_WORD]);
    }
    if (op == 'K') {
        int64_t p = q_smul64_k(word_at(in, 1), word_at(in, 2));
        uint32_t low = (uint32_t)(uint64_t)p;
        sat[SAT_WORD] = (uint32_t)((uint64_t)p >> 32);
        return low >= 0x80000000u ? (int32_t)(low - 0x80000000u) - INT32_MAX - 1 : (int32_t)low;
    }
    if (op == 'M') {
        int64_t s = q_smul64(word_at(in, 1), word_at(in, 2));
        uint64_t u = q_umul64((uint32_t)word_at(in, 1), (uint32_t)word_at(in, 2));
        sat[SAT_WORD] = (uint32_t)((uint64_t)s >> 32);
        sat[SAT_ACC] = (uint32_t)(u >> 32);
        sat[SAT_ALIGN] = (uint32_t)u;
        uint32_t low = (uint32_t)(uint64_t)s;
        return low >= 0x80000000u ? (int32_t)(low - 0x80000000u) - INT32_MAX - 1 : (int32_t)low;
    }
    return 0;
}

int main(int argc, char **argv)
{
    static uint8_t in[4 * QMATH_RECORD_WORDS];
    uint8_t out[4 * 5];
    if (hal_verify_begin(argc, argv) != 0) {
        hal_verify_end(2);
        return 2;
    }
    while (hal_verify_read(in, sizeof in) == sizeof in) {
        q_sat sat = {0, 0, 0, 0, 0};
        int32_t value = run(in, sat);
        put_word(out, 0, (uint32_t)value);
        put_word(out, 1, sat[SAT_WORD]);
        put_word(out, 2, sat[SAT_ACC]);
        put_word(out, 3, sat[SAT_ALIGN]);
        put_word(out, 4, sat[SAT_DIV0]);
        if (hal_verify_write(out, sizeof out) != 0) {
            hal_verify_end(1);
            return 1;
        }
    }
    hal_verify_end(0);
    return 0;
}
