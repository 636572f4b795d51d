/* retain_noinit.h: the bare-metal build's retained storage, .noinit RAM (retain_noinit.c). */
#ifndef RETAIN_NOINIT_H
#define RETAIN_NOINIT_H

#include "retain.h"

/* The area in .noinit RAM: what the last run wrote, or undefined after a power-up. */
retain_area *retain_noinit_area(void);

#endif /* RETAIN_NOINIT_H */
