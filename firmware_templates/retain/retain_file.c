/* retain_file.c: the host build's retained storage (retain_file.h). */
#define _POSIX_C_SOURCE 200809L

#include "retain_file.h"

#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

retain_area *retain_map_file(const char *path)
{
    struct stat info;
    void *mapped;
    int fd = open(path, O_RDWR | O_CREAT, 0600);
    if (fd < 0) {
        fprintf(stderr, "firmware: --retain %s: %s\n", path, strerror(errno));
        return NULL;
    }
    if (fstat(fd, &info) != 0 ||
        (info.st_size != (off_t)sizeof(retain_area) &&
         ftruncate(fd, (off_t)sizeof(retain_area)) != 0)) {
        fprintf(stderr, "firmware: --retain %s: %s\n", path, strerror(errno));
        close(fd);
        return NULL;
    }
    mapped = mmap(NULL, sizeof(retain_area), PROT_READ | PROT_WRITE, MAP_SHARED, fd, 0);
    close(fd);   /* the mapping keeps the file */
    if (mapped == MAP_FAILED) {
        fprintf(stderr, "firmware: --retain %s: mmap: %s\n", path, strerror(errno));
        return NULL;
    }
    return (retain_area *)mapped;
}
