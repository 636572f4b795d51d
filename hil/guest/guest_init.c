/*
 * guest_init.c - PID 1 of the User-Mode Linux guest: prepare a CAN bus, run
 * one command, report how it ended, power off.
 *
 * Usage (on the UML kernel command line): init=<this binary> -- <run dir>
 *
 * The host writes the request into <run dir>/request/, every list as
 * NUL-terminated entries:
 *   modules     kernel modules to load, in dependency order
 *   interfaces  vcan interfaces to create and bring up
 *   argv        the command
 *   env         its environment, as NAME=VALUE entries
 *   cwd         its working directory (one entry)
 * The command's stdout and stderr go to <run dir>/stdout and <run dir>/stderr
 * (files on hostfs, which the host can read while the guest runs).  Its end
 * goes to <run dir>/status as one line: "exit N", "signal N" or
 * "error MESSAGE" when the guest could not run it.
 *
 * PID 1 must never exit (the kernel would panic): every path ends in
 * sync() and reboot(RB_POWER_OFF).
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <linux/if_link.h>
#include <linux/netlink.h>
#include <linux/rtnetlink.h>
#include <net/if.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/mount.h>
#include <sys/reboot.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/syscall.h>
#include <sys/wait.h>
#include <unistd.h>

extern char **environ;

static const char *run_dir;

static void path_in_run_dir(char *out, size_t size, const char *name)
{
    snprintf(out, size, "%s/%s", run_dir, name);
}

static void write_status(const char *line)
{
    char path[4096];
    path_in_run_dir(path, sizeof(path), "status");
    int fd = open(path, O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
    if (fd < 0) {
        fprintf(stderr, "guest init: cannot write %s: %s\n", path, strerror(errno));
        return;
    }
    if (write(fd, line, strlen(line)) < 0)
        fprintf(stderr, "guest init: cannot write %s: %s\n", path, strerror(errno));
    close(fd);
}

static void __attribute__((noreturn)) power_off(void)
{
    sync();
    reboot(RB_POWER_OFF);
    for (;;)
        pause(); /* reboot() failed: wait for the host's timeout */
}

static void __attribute__((noreturn, format(printf, 1, 2))) fail(const char *format, ...)
{
    char message[1024];
    va_list args;
    va_start(args, format);
    vsnprintf(message, sizeof(message), format, args);
    va_end(args);
    fprintf(stderr, "guest init: %s\n", message);
    if (run_dir != NULL) {
        char line[1100];
        snprintf(line, sizeof(line), "error %s\n", message);
        write_status(line);
    }
    power_off();
}

/* Reads a file of NUL-terminated entries into a NULL-terminated array. */
static char **read_entries(const char *name)
{
    char path[4096];
    path_in_run_dir(path, sizeof(path), name);
    int fd = open(path, O_RDONLY | O_CLOEXEC);
    if (fd < 0)
        fail("cannot open %s: %s", path, strerror(errno));
    size_t capacity = 4096, length = 0;
    char *data = malloc(capacity);
    for (;;) {
        if (data == NULL)
            fail("out of memory reading %s", path);
        ssize_t got = read(fd, data + length, capacity - length);
        if (got < 0)
            fail("cannot read %s: %s", path, strerror(errno));
        if (got == 0)
            break;
        length += (size_t)got;
        if (length == capacity)
            data = realloc(data, capacity *= 2);
    }
    close(fd);
    if (length > 0 && data[length - 1] != '\0')
        fail("%s does not end with a NUL byte", path);

    size_t count = 0;
    for (size_t i = 0; i < length; i++)
        count += data[i] == '\0';
    char **entries = calloc(count + 1, sizeof(char *));
    if (entries == NULL)
        fail("out of memory reading %s", path);
    for (size_t i = 0, n = 0; n < count; n++) {
        entries[n] = data + i;
        i += strlen(data + i) + 1;
    }
    return entries;
}

static void mount_fs(const char *type, const char *target, const char *options)
{
    if (mkdir(target, 0755) < 0 && errno != EEXIST)
        fail("cannot create %s: %s", target, strerror(errno));
    if (mount(type, target, type, MS_NOSUID | MS_NODEV, options) < 0)
        fail("cannot mount %s on %s: %s", type, target, strerror(errno));
}

static void load_module(const char *path)
{
    int fd = open(path, O_RDONLY | O_CLOEXEC);
    if (fd < 0)
        fail("cannot open module %s: %s", path, strerror(errno));
    if (syscall(SYS_finit_module, fd, "", 0) < 0 && errno != EEXIST)
        fail("cannot load module %s: %s", path, strerror(errno));
    close(fd);
}

static void set_link_up(const char *name)
{
    int sock = socket(AF_INET, SOCK_DGRAM | SOCK_CLOEXEC, 0);
    if (sock < 0)
        fail("cannot open a socket to bring %s up: %s", name, strerror(errno));
    struct ifreq request;
    memset(&request, 0, sizeof(request));
    snprintf(request.ifr_name, sizeof(request.ifr_name), "%s", name);
    if (ioctl(sock, SIOCGIFFLAGS, &request) < 0)
        fail("cannot read the flags of %s: %s", name, strerror(errno));
    request.ifr_flags |= IFF_UP;
    if (ioctl(sock, SIOCSIFFLAGS, &request) < 0)
        fail("cannot bring %s up: %s", name, strerror(errno));
    close(sock);
}

struct newlink_request {
    struct nlmsghdr header;
    struct ifinfomsg info;
    char attributes[256];
};

static struct rtattr *add_attribute(struct nlmsghdr *header, unsigned short type,
                                    const void *data, size_t length)
{
    struct rtattr *attribute = (struct rtattr *)((char *)header + NLMSG_ALIGN(header->nlmsg_len));
    attribute->rta_type = type;
    attribute->rta_len = (unsigned short)RTA_LENGTH(length);
    if (length > 0)
        memcpy(RTA_DATA(attribute), data, length);
    header->nlmsg_len = NLMSG_ALIGN(header->nlmsg_len) + RTA_ALIGN(attribute->rta_len);
    return attribute;
}

/* What `ip link add dev NAME type vcan` does: RTM_NEWLINK with IFLA_INFO_KIND. */
static void create_vcan(const char *name)
{
    struct newlink_request request;
    memset(&request, 0, sizeof(request));
    request.header.nlmsg_len = NLMSG_LENGTH(sizeof(struct ifinfomsg));
    request.header.nlmsg_type = RTM_NEWLINK;
    request.header.nlmsg_flags = NLM_F_REQUEST | NLM_F_CREATE | NLM_F_EXCL | NLM_F_ACK;
    request.header.nlmsg_seq = 1;
    request.info.ifi_family = AF_UNSPEC;
    add_attribute(&request.header, IFLA_IFNAME, name, strlen(name) + 1);
    struct rtattr *link_info = add_attribute(&request.header, IFLA_LINKINFO, NULL, 0);
    add_attribute(&request.header, IFLA_INFO_KIND, "vcan", strlen("vcan"));
    link_info->rta_len = (unsigned short)((char *)&request + request.header.nlmsg_len
                                          - (char *)link_info);

    int sock = socket(AF_NETLINK, SOCK_RAW | SOCK_CLOEXEC, NETLINK_ROUTE);
    if (sock < 0)
        fail("cannot open rtnetlink: %s", strerror(errno));
    struct sockaddr_nl kernel = {.nl_family = AF_NETLINK};
    if (sendto(sock, &request, request.header.nlmsg_len, 0, (struct sockaddr *)&kernel,
               sizeof(kernel)) < 0)
        fail("cannot send RTM_NEWLINK for %s: %s", name, strerror(errno));
    char reply[4096];
    ssize_t got = recv(sock, reply, sizeof(reply), 0);
    if (got < 0)
        fail("no answer to RTM_NEWLINK for %s: %s", name, strerror(errno));
    struct nlmsghdr *answer = (struct nlmsghdr *)reply;
    if (!NLMSG_OK(answer, (unsigned)got) || answer->nlmsg_type != NLMSG_ERROR)
        fail("unexpected answer to RTM_NEWLINK for %s", name);
    int error = ((struct nlmsgerr *)NLMSG_DATA(answer))->error;
    if (error != 0)
        fail("cannot create %s: %s", name, strerror(-error));
    close(sock);
    set_link_up(name);
}

static void __attribute__((noreturn)) exec_command(char **argv, char **env)
{
    char path[4096];
    int in = open("/dev/null", O_RDONLY | O_CLOEXEC);
    path_in_run_dir(path, sizeof(path), "stdout");
    int out = open(path, O_WRONLY | O_APPEND | O_CLOEXEC);
    path_in_run_dir(path, sizeof(path), "stderr");
    int err = open(path, O_WRONLY | O_APPEND | O_CLOEXEC);
    if (in < 0 || out < 0 || err < 0 || dup2(in, 0) < 0 || dup2(out, 1) < 0 || dup2(err, 2) < 0) {
        fprintf(stderr, "guest init: cannot set up the command's stdio: %s\n", strerror(errno));
        _exit(127);
    }
    environ = env; /* execvp() searches the PATH of the command's environment */
    execvp(argv[0], argv);
    int exec_errno = errno;
    fprintf(stderr, "guest init: cannot run %s: %s\n", argv[0], strerror(exec_errno));
    _exit(exec_errno == ENOENT ? 127 : 126);
}

int main(int argc, char **argv)
{
    /* Without a console the kernel leaves fds 0-2 closed: fill them so that no
     * file opened below lands there. */
    int filler;
    while ((filler = open("/dev/null", O_RDWR)) >= 0 && filler < 3)
        ;
    if (filler >= 3)
        close(filler);

    if (argc < 2)
        fail("usage: init=%s -- RUN_DIR", argv[0]);
    run_dir = argv[1];

    mount_fs("proc", "/proc", NULL);
    mount_fs("sysfs", "/sys", NULL);
    mount_fs("tmpfs", "/dev/shm", "mode=1777");
    mount_fs("devpts", "/dev/pts", "gid=5,mode=620,ptmxmode=666");
    mount_fs("tmpfs", "/run", "mode=0755");
    set_link_up("lo");

    for (char **module = read_entries("request/modules"); *module != NULL; module++)
        load_module(*module);
    for (char **name = read_entries("request/interfaces"); *name != NULL; name++)
        create_vcan(*name);

    char **command = read_entries("request/argv");
    char **env = read_entries("request/env");
    char **cwd = read_entries("request/cwd");
    if (command[0] == NULL)
        fail("empty command");
    if (cwd[0] == NULL || chdir(cwd[0]) < 0)
        fail("cannot change to directory %s: %s", cwd[0] ? cwd[0] : "(none)", strerror(errno));

    pid_t child = fork();
    if (child < 0)
        fail("cannot fork: %s", strerror(errno));
    if (child == 0)
        exec_command(command, env);

    /* As PID 1 this also reaps every orphan until the command itself ends. */
    int wait_status = 0;
    pid_t ended;
    while ((ended = wait(&wait_status)) != child)
        if (ended < 0 && errno != EINTR)
            fail("lost the command: %s", strerror(errno));

    char line[64];
    if (WIFEXITED(wait_status))
        snprintf(line, sizeof(line), "exit %d\n", WEXITSTATUS(wait_status));
    else
        snprintf(line, sizeof(line), "signal %d\n", WTERMSIG(wait_status));
    write_status(line);
    power_off();
}
