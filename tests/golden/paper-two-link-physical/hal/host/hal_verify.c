/* hal_verify.c (host, i386): the verification harness's I/O on two files named by argv. */
#include "hal_verify.h"

#include <stdio.h>
#include <stdlib.h>

static FILE *input;
static FILE *output;

int hal_verify_begin(int argc, char **argv)
{
    if (argc != 3) {
        fprintf(stderr, "usage: %s INPUT.bin OUTPUT.bin\n", argc > 0 ? argv[0] : "verify");
        return 1;
    }
    input = fopen(argv[1], "rb");
    if (input == NULL) {
        perror(argv[1]);
        return 1;
    }
    output = fopen(argv[2], "wb");
    if (output == NULL) {
        perror(argv[2]);
        return 1;
    }
    return 0;
}

size_t hal_verify_read(void *buf, size_t len)
{
    return fread(buf, 1, len, input);
}

int hal_verify_write(const void *buf, size_t len)
{
    return fwrite(buf, 1, len, output) == len ? 0 : 1;
}

void hal_verify_end(int status)
{
    if (output != NULL && fclose(output) != 0 && status == 0) {
        status = 3;
    }
    if (input != NULL) {
        fclose(input);
    }
    exit(status);
}
