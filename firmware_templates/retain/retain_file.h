/* retain_file.h: the host build's retained storage, a file mapped with mmap (MAP_SHARED), so
 * that what the firmware writes survives the process (a crash, SIGKILL, a restart) as .noinit
 * RAM survives a reset. Put it on a tmpfs (/dev/shm) for "survives a restart, not a reboot". */
#ifndef RETAIN_FILE_H
#define RETAIN_FILE_H

#include "retain.h"

/* The area mapped from path (created, or resized to one area; what it holds is checked as
 * any record by retain_open);
 * NULL with a one-line error on stderr naming the file. */
retain_area *retain_map_file(const char *path);

#endif /* RETAIN_FILE_H */
