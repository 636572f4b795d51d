/* trig_driver.c: reads little-endian uint32 binary angles on stdin, writes the int32 sine and
 * cosine that core/trig.c computes for each, for tests/test_trig_c.py to compare with
 * reference/fixed/trig.py. */
#include <stdio.h>

#include "trig.h"

int main(void)
{
    unsigned char in[4];
    while (fread(in, 1, 4, stdin) == 4) {
        uint32_t a = (uint32_t)in[0] | (uint32_t)in[1] << 8 | (uint32_t)in[2] << 16
                     | (uint32_t)in[3] << 24;
        int32_t out[2];
        trig_sin_cos(a, &out[0], &out[1]);
        if (fwrite(out, sizeof out, 1, stdout) != 1) {
            return 1;
        }
    }
    return 0;
}
