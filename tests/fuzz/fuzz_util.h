/* Shared helpers of the libFuzzer targets (tests/fuzz/NAME_fuzz.c).
 *
 * The core readers take a path, so an input is handed to them as an
 * anonymous memory file (memfd) reached through /proc/self/fd/N: no file
 * on disk, nothing left behind when a target crashes, and the readers'
 * gzopen()/fopen()/stat() see an ordinary regular file.  Every target is
 * also compiled into the cmocka replay test (tests/server/fuzz_replay_test.c)
 * with FUZZ_NO_ENTRY defined, which then calls the fuzz_* function of each
 * target on the committed corpora and regressions; a broken property
 * aborts in both builds (FUZZ_CHECK), so the fuzzer reports it as a crash
 * and the replay test fails.
 */
#ifndef VT_FUZZ_UTIL_H
#define VT_FUZZ_UTIL_H

#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <sys/syscall.h>
#include <unistd.h>

/* A property of the code under test that must hold for every input. */
#define FUZZ_CHECK(cond)                                                                 \
    do {                                                                                 \
        if (!(cond)) {                                                                   \
            fprintf(stderr, "%s:%d: property violated: %s\n", __FILE__, __LINE__,        \
                    #cond);                                                              \
            abort();                                                                     \
        }                                                                                \
    } while (0)

/* Writes data into a new memfd; path receives /proc/self/fd/N.  Returns
 * the descriptor (the caller closes it) or -1. */
static inline int fuzz_memfile(const uint8_t *data, size_t n, char path[64])
{
    int fd = (int)syscall(SYS_memfd_create, "fuzz", 0u);
    if (fd < 0)
        return -1;
    size_t off = 0;
    while (off < n) {
        ssize_t k = write(fd, data + off, n - off);
        if (k <= 0) {
            close(fd);
            return -1;
        }
        off += (size_t)k;
    }
    snprintf(path, 64, "/proc/self/fd/%d", fd);
    return fd;
}

#endif
