/*
 * xstate_shim.c - LD_PRELOAD shim that lets User-Mode Linux 6.1 move FPU
 * state on hosts whose XSAVE area is larger than UML's buffer.
 *
 * UML 6.1 saves and restores each guest task's FPU state with
 * PTRACE_GETREGSET / PTRACE_SETREGSET on NT_X86_XSTATE using a buffer of fixed
 * size (2696 bytes in Debian's 6.1um4+b13: legacy, AVX, AVX-512 and PKRU
 * state).  The host kernel silently truncates a short GET but rejects a SET
 * shorter than its full XSAVE size with EFAULT, so on a CPU whose XSAVE area
 * is larger (11008 bytes with AMX) the first guest process dies with
 * "ptrace set fp regs failed, errno = 14".
 *
 * This shim wraps ptrace():
 *   - GET on NT_X86_XSTATE reads the full state into a shadow buffer kept per
 *     UML buffer address (that is, per guest task) and copies the first bytes
 *     out to UML.
 *   - SET on NT_X86_XSTATE copies UML's bytes over that shadow and writes the
 *     full shadow to the host kernel.  A SET with no shadow yet starts from a
 *     fresh full GET of the tracee.
 *   - A SET that would write exactly what the host process already holds is
 *     skipped: UML writes back what it just read on every guest syscall, and
 *     the skip makes a guest syscall several times cheaper.  What a host
 *     process holds is remembered only while it stays stopped: any request
 *     that may resume it, attach to it or change its FPU state forgets it.
 *   - Every other request goes to the real ptrace() unchanged.
 *
 * UML issues all its ptrace() calls from its single kernel thread, so the
 * tables below are not locked.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <errno.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ptrace.h>
#include <sys/types.h>
#include <sys/uio.h>

#define NT_X86_XSTATE_NOTE 0x202
#define PROBE_BUFFER_SIZE (64 * 1024) /* larger than any XSAVE area */
#define SHADOW_BUCKETS 1024
#define HELD_SLOTS 4096

typedef long (*ptrace_fn)(enum __ptrace_request, pid_t, void *, void *);

/* The full XSAVE image of one guest task, keyed by UML's buffer address. */
struct shadow {
    struct shadow *next;
    const void *uml_buffer;
    uint64_t version; /* bumped whenever image changes */
    unsigned char image[];
};

/* Which shadow (at which version) a stopped host process holds right now.
 * Direct-mapped by pid: a collision only loses the skip, never correctness. */
struct held_state {
    pid_t pid;
    const struct shadow *shadow;
    uint64_t version;
};

static ptrace_fn real_ptrace;
static size_t xstate_size; /* the host kernel's NT_X86_XSTATE size; 0 = not probed yet */
static struct shadow *shadow_buckets[SHADOW_BUCKETS];
static struct held_state held[HELD_SLOTS];

static long call_real(enum __ptrace_request request, pid_t pid, void *addr, void *data)
{
    if (real_ptrace == NULL) {
        real_ptrace = (ptrace_fn)dlsym(RTLD_NEXT, "ptrace");
        if (real_ptrace == NULL) {
            errno = ENOSYS;
            return -1;
        }
    }
    return real_ptrace(request, pid, addr, data);
}

static long get_full_xstate(pid_t pid, void *buffer, size_t size)
{
    struct iovec iov = {.iov_base = buffer, .iov_len = size};
    return call_real(PTRACE_GETREGSET, pid, (void *)(uintptr_t)NT_X86_XSTATE_NOTE, &iov);
}

/* Learns the full XSAVE size from the host kernel: a GET into a large buffer
 * is truncated to the real size, which comes back in iov_len. */
static int probe_xstate_size(pid_t pid)
{
    if (xstate_size != 0)
        return 0;
    void *probe = malloc(PROBE_BUFFER_SIZE);
    if (probe == NULL) {
        errno = ENOMEM;
        return -1;
    }
    struct iovec iov = {.iov_base = probe, .iov_len = PROBE_BUFFER_SIZE};
    long rc = call_real(PTRACE_GETREGSET, pid, (void *)(uintptr_t)NT_X86_XSTATE_NOTE, &iov);
    free(probe);
    if (rc < 0)
        return -1;
    xstate_size = iov.iov_len;
    return 0;
}

static struct shadow **bucket_of(const void *uml_buffer)
{
    return &shadow_buckets[((uintptr_t)uml_buffer >> 4) % SHADOW_BUCKETS];
}

static struct shadow *find_shadow(const void *uml_buffer)
{
    for (struct shadow *s = *bucket_of(uml_buffer); s != NULL; s = s->next)
        if (s->uml_buffer == uml_buffer)
            return s;
    return NULL;
}

static struct shadow *new_shadow(const void *uml_buffer)
{
    struct shadow *s = calloc(1, sizeof(*s) + xstate_size);
    if (s == NULL) {
        errno = ENOMEM;
        return NULL;
    }
    struct shadow **bucket = bucket_of(uml_buffer);
    s->uml_buffer = uml_buffer;
    s->next = *bucket;
    *bucket = s;
    return s;
}

static struct held_state *held_slot(pid_t pid)
{
    return &held[(unsigned)pid % HELD_SLOTS];
}

static void remember_held(pid_t pid, const struct shadow *s)
{
    struct held_state *slot = held_slot(pid);
    slot->pid = pid;
    slot->shadow = s;
    slot->version = s->version;
}

static void forget_held(pid_t pid)
{
    struct held_state *slot = held_slot(pid);
    if (slot->pid == pid)
        slot->pid = 0;
}

static int holds(pid_t pid, const struct shadow *s)
{
    const struct held_state *slot = held_slot(pid);
    return slot->pid == pid && slot->shadow == s && slot->version == s->version;
}

static long get_xstate(pid_t pid, struct iovec *iov)
{
    if (probe_xstate_size(pid) < 0)
        return -1;
    struct shadow *s = find_shadow(iov->iov_base);
    if (s == NULL && (s = new_shadow(iov->iov_base)) == NULL)
        return -1;
    if (get_full_xstate(pid, s->image, xstate_size) < 0) {
        forget_held(pid);
        return -1;
    }
    s->version++;
    remember_held(pid, s);
    size_t copied = iov->iov_len < xstate_size ? iov->iov_len : xstate_size;
    memcpy(iov->iov_base, s->image, copied);
    iov->iov_len = copied;
    return 0;
}

static long set_xstate(pid_t pid, struct iovec *iov)
{
    if (probe_xstate_size(pid) < 0)
        return -1;
    struct shadow *s = find_shadow(iov->iov_base);
    if (s == NULL) {
        if ((s = new_shadow(iov->iov_base)) == NULL)
            return -1;
        if (get_full_xstate(pid, s->image, xstate_size) < 0)
            return -1;
    } else if (holds(pid, s) && memcmp(s->image, iov->iov_base, iov->iov_len) == 0) {
        return 0;
    }
    memcpy(s->image, iov->iov_base, iov->iov_len);
    s->version++;
    struct iovec full = {.iov_base = s->image, .iov_len = xstate_size};
    if (call_real(PTRACE_SETREGSET, pid, (void *)(uintptr_t)NT_X86_XSTATE_NOTE, &full) < 0) {
        forget_held(pid);
        return -1;
    }
    remember_held(pid, s);
    return 0;
}

/* Requests that only read or write memory and general registers of a stopped
 * tracee: they leave its FPU state as it was. */
static int keeps_fpu_state(enum __ptrace_request request)
{
    switch (request) {
    case PTRACE_PEEKTEXT:
    case PTRACE_PEEKDATA:
    case PTRACE_PEEKUSER:
    case PTRACE_POKETEXT:
    case PTRACE_POKEDATA:
    case PTRACE_GETREGS:
    case PTRACE_SETREGS:
    case PTRACE_GETFPREGS:
    case PTRACE_GETSIGINFO:
    case PTRACE_GETEVENTMSG:
    case PTRACE_GETREGSET:
        return 1;
    default:
        return 0;
    }
}

long ptrace(enum __ptrace_request request, ...)
{
    va_list args;
    va_start(args, request);
    pid_t pid = va_arg(args, pid_t);
    void *addr = va_arg(args, void *);
    void *data = va_arg(args, void *);
    va_end(args);

    if ((uintptr_t)addr == NT_X86_XSTATE_NOTE && data != NULL) {
        struct iovec *iov = data;
        if (request == PTRACE_GETREGSET)
            return get_xstate(pid, iov);
        if (request == PTRACE_SETREGSET && probe_xstate_size(pid) == 0
            && iov->iov_len <= xstate_size)
            return set_xstate(pid, iov);
    }
    if (!keeps_fpu_state(request))
        forget_held(pid);
    return call_real(request, pid, addr, data);
}
