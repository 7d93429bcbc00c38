/* Data directory; see files.h. */
#include "files.h"

#include <dirent.h>
#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

struct srv_files {
    char root[1024];
    int lock_fd;
};

/* Joins root, a, b, c into buf; -1 when it does not fit. */
static int fmt(char *buf, size_t cap, const char *root, const char *a, const char *b,
               const char *c)
{
    int n = snprintf(buf, cap, "%s%s%s%s", root, a, b, c);
    return n < 0 || (size_t)n >= cap ? -1 : 0;
}

static enum srv_status mkdir_p(const char *path, struct srv_error *err)
{
    if (mkdir(path, 0700) == 0 || errno == EEXIST)
        return SRV_OK;
    return srv_error_set(err, SRV_EIO, "mkdir %s: %s", path, strerror(errno));
}

enum srv_status srv_files_open(struct srv_files **out, const char *dir, bool lock,
                               struct srv_error *err)
{
    enum srv_status st;
    char p[1200];
    struct srv_files *f = calloc(1, sizeof *f);
    if (!f)
        return srv_error_set(err, SRV_ENOMEM, "out of memory");
    f->lock_fd = -1;
    if (strlen(dir) >= sizeof f->root - 64) {
        st = srv_error_set(err, SRV_EINVAL, "data directory path too long");
        goto fail;
    }
    strcpy(f->root, dir);
    static const char *const subdirs[] = {"", "/tmp", "/volumes", "/jobs"};
    for (int i = 0; i < 4; i++) {
        snprintf(p, sizeof p, "%s%s", f->root, subdirs[i]);
        if ((st = mkdir_p(p, err)) != SRV_OK)
            goto fail;
    }
    if (lock) {
        snprintf(p, sizeof p, "%s/voxtetd.lock", f->root);
        f->lock_fd = open(p, O_RDWR | O_CREAT | O_CLOEXEC, 0600);
        if (f->lock_fd < 0) {
            st = srv_error_set(err, SRV_EIO, "%s: %s", p, strerror(errno));
            goto fail;
        }
        if (flock(f->lock_fd, LOCK_EX | LOCK_NB) != 0) {
            st = errno == EWOULDBLOCK
                     ? srv_error_set(err, SRV_ELOCKED,
                                     "%s is in use by another voxtetd (lock %s held)",
                                     f->root, p)
                     : srv_error_set(err, SRV_EIO, "flock %s: %s", p, strerror(errno));
            goto fail;
        }
    }
    *out = f;
    return SRV_OK;
fail:
    srv_files_close(f);
    return st;
}

void srv_files_close(struct srv_files *f)
{
    if (!f)
        return;
    if (f->lock_fd >= 0)
        close(f->lock_fd); /* releases the flock */
    free(f);
}

int srv_files_db_path(const struct srv_files *f, char *buf, size_t cap)
{
    return fmt(buf, cap, f->root, "/voxtetd.db", "", "");
}

int srv_files_volume_path(const struct srv_files *f, const char *id, bool gz, char *buf,
                          size_t cap)
{
    return fmt(buf, cap, f->root, "/volumes/", id, gz ? ".nii.gz" : ".nii");
}

int srv_files_spectrum_path(const struct srv_files *f, const char *id, int rings,
                            char *buf, size_t cap)
{
    return fmt(buf, cap, f->root, "/volumes/", id,
               rings == 2 ? ".spectrum2" : ".spectrum1");
}

int srv_files_job_dir(const struct srv_files *f, const char *job_id, char *buf,
                      size_t cap)
{
    return fmt(buf, cap, f->root, "/jobs/", job_id, "");
}

int srv_files_job_output(const struct srv_files *f, const char *job_id, const char *name,
                         char *buf, size_t cap)
{
    char sub[64];
    snprintf(sub, sizeof sub, "/jobs/%.36s/", job_id);
    return fmt(buf, cap, f->root, sub, name, "");
}

enum srv_status srv_files_temp(const struct srv_files *f, const char *suffix, char *path,
                               size_t cap, int *fd, struct srv_error *err)
{
    const char *sfx = suffix ? suffix : "";
    int n = snprintf(path, cap, "%s/tmp/up-XXXXXX%s", f->root, sfx);
    if (n < 0 || (size_t)n >= cap)
        return srv_error_set(err, SRV_EINVAL, "temporary path too long");
    int d = mkstemps(path, (int)strlen(sfx));
    if (d < 0)
        return srv_error_set(err, SRV_EIO, "mkstemps %s: %s", path, strerror(errno));
    *fd = d;
    return SRV_OK;
}

static enum srv_status fsync_path(const char *path, int flags, struct srv_error *err)
{
    int d = open(path, flags | O_CLOEXEC);
    if (d < 0)
        return srv_error_set(err, SRV_EIO, "open %s: %s", path, strerror(errno));
    int rc = fsync(d);
    int e = errno;
    close(d);
    if (rc != 0)
        return srv_error_set(err, SRV_EIO, "fsync %s: %s", path, strerror(e));
    return SRV_OK;
}

enum srv_status srv_files_commit(const char *tmp, const char *final,
                                 struct srv_error *err)
{
    enum srv_status st = fsync_path(tmp, O_RDONLY, err);
    if (st != SRV_OK)
        return st;
    if (rename(tmp, final) != 0)
        return srv_error_set(err, SRV_EIO, "rename %s -> %s: %s", tmp, final,
                             strerror(errno));
    char dir[1200];
    snprintf(dir, sizeof dir, "%s", final);
    char *slash = strrchr(dir, '/');
    if (slash)
        *slash = '\0';
    return fsync_path(slash ? dir : ".", O_RDONLY | O_DIRECTORY, err);
}

enum srv_status srv_files_write_all(int fd, const void *data, size_t n,
                                    struct srv_error *err)
{
    size_t off = 0;
    while (off < n) {
        ssize_t k = write(fd, (const char *)data + off, n - off);
        if (k < 0 && errno == EINTR)
            continue;
        if (k <= 0)
            return srv_error_set(err, SRV_EIO, "write: %s",
                                 k < 0 ? strerror(errno) : "short write");
        off += (size_t)k;
    }
    return SRV_OK;
}

enum srv_status srv_files_write(const struct srv_files *f, const char *final,
                                const void *data, size_t n, struct srv_error *err)
{
    char tmp[1200];
    int fd = -1;
    enum srv_status st = srv_files_temp(f, ".part", tmp, sizeof tmp, &fd, err);
    if (st != SRV_OK)
        return st;
    st = srv_files_write_all(fd, data, n, err);
    close(fd);
    if (st == SRV_OK)
        st = srv_files_commit(tmp, final, err);
    if (st != SRV_OK)
        unlink(tmp);
    return st;
}

enum srv_status srv_files_make_job_dir(const struct srv_files *f, const char *job_id,
                                       struct srv_error *err)
{
    char p[1200];
    if (srv_files_job_dir(f, job_id, p, sizeof p) != 0)
        return srv_error_set(err, SRV_EINVAL, "job path too long");
    return mkdir_p(p, err);
}

static void remove_tree_files(const char *dir, bool rm_dir)
{
    DIR *d = opendir(dir);
    if (d) {
        struct dirent *e;
        char p[1400];
        while ((e = readdir(d)) != NULL) {
            if (strcmp(e->d_name, ".") == 0 || strcmp(e->d_name, "..") == 0)
                continue;
            snprintf(p, sizeof p, "%s/%s", dir, e->d_name);
            /* tmp/ also holds the private directories of DICOM series
             * being read (server/dicomstore.h): one level of files */
            if (unlink(p) != 0 && errno == EISDIR)
                remove_tree_files(p, true);
        }
        closedir(d);
    }
    if (rm_dir)
        rmdir(dir);
}

void srv_files_remove_job(const struct srv_files *f, const char *job_id)
{
    char p[1200];
    if (srv_files_job_dir(f, job_id, p, sizeof p) == 0)
        remove_tree_files(p, true);
}

void srv_files_remove_volume(const struct srv_files *f, const char *id)
{
    char p[1200];
    if (srv_files_volume_path(f, id, false, p, sizeof p) == 0)
        unlink(p);
    if (srv_files_volume_path(f, id, true, p, sizeof p) == 0)
        unlink(p);
    for (int rings = 1; rings <= 2; rings++)
        if (srv_files_spectrum_path(f, id, rings, p, sizeof p) == 0)
            unlink(p);
}

void srv_files_clean_tmp(const struct srv_files *f)
{
    char p[1200];
    snprintf(p, sizeof p, "%s/tmp", f->root);
    remove_tree_files(p, false);
}
