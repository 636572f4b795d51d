/* constant_words.h: the helpers of the *_constant_words functions (ctrl.c, trig.c and the
 * shipped mode's estimator.c), which copy every constant of their file into the words of the
 * constants digest (STATUS page CONSTANTS; the table: codegen/constant_words.py).
 *
 * Each helper writes its words at out[at..] while they fit in capacity and returns the index
 * after them (at + count, also past capacity: the caller compares it with its count). Arrays
 * are read through volatile pointers: from the very bytes of the image, never from copies the
 * compiler folded into the function. A window (ctrl_constant_words_from) starts at at = 0 -
 * first, modulo SIZE_MAX + 1 (size_t wraps, defined): word i lands at out[i - first] exactly
 * when first <= i < first + capacity, and an array's words outside the window are skipped
 * unread (put_constant_skip).
 */
#ifndef CONSTANT_WORDS_H
#define CONSTANT_WORDS_H

#include <stddef.h>
#include <stdint.h>

/* one value (a macro or a scalar) */
static inline size_t put_constant_value(int32_t *out, size_t at, size_t capacity, int32_t value)
{
    if (at < capacity) {
        out[at] = value;
    }
    return at + 1u;
}

/* the first of count words at out[at..] that can land below capacity: 0 inside the window,
 * the distance to it before the window (at wrapped past 0), count after it; the loops below
 * stop where the window ends */
static inline size_t put_constant_skip(size_t at, size_t capacity, size_t count)
{
    size_t before = 0u - at;
    return at < capacity ? 0u : before < count ? before : count;
}

/* an int32 array (a matrix from &A[0][0], row by row) */
static inline size_t put_constant_words(int32_t *out, size_t at, size_t capacity,
                               const volatile int32_t *words, size_t count)
{
    size_t i;
    for (i = put_constant_skip(at, capacity, count); i < count && at + i < capacity; ++i) {
        out[at + i] = words[i];
    }
    return at + count;
}

/* a uint8 array, each element widened */
static inline size_t put_constant_bytes(int32_t *out, size_t at, size_t capacity,
                               const volatile uint8_t *values, size_t count)
{
    size_t i;
    for (i = put_constant_skip(at, capacity, count); i < count && at + i < capacity; ++i) {
        out[at + i] = (int32_t)values[i];
    }
    return at + count;
}

/* an int8 array, each element widened */
static inline size_t put_constant_int8s(int32_t *out, size_t at, size_t capacity,
                               const volatile int8_t *values, size_t count)
{
    size_t i;
    for (i = put_constant_skip(at, capacity, count); i < count && at + i < capacity; ++i) {
        out[at + i] = (int32_t)values[i];
    }
    return at + count;
}

/* an int array (the Horner shifts of trig.c) */
static inline size_t put_constant_ints(int32_t *out, size_t at, size_t capacity,
                              const volatile int *values, size_t count)
{
    size_t i;
    for (i = put_constant_skip(at, capacity, count); i < count && at + i < capacity; ++i) {
        out[at + i] = (int32_t)values[i];
    }
    return at + count;
}

#endif /* CONSTANT_WORDS_H */
