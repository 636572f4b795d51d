/* hal_verify.h: the verification harness's I/O, implemented once per target. */
#ifndef HAL_VERIFY_H
#define HAL_VERIFY_H

#include <stddef.h>

int hal_verify_begin(int argc, char **argv);          /* 0 = input and output are open */
size_t hal_verify_read(void *buf, size_t len);        /* bytes actually read */
int hal_verify_write(const void *buf, size_t len);    /* 0 = all written */
void hal_verify_end(int status);                      /* flush, close, exit with status */

#endif /* HAL_VERIFY_H */
