/* DICOM series into the volume store; see dicomstore.h.
 *
 * Extraction uses libarchive, which reads zip and tar (and compressed tar)
 * with one API and streams each member, so an archive is never held in
 * memory and the byte limit is enforced as the data comes out (a zip bomb
 * stops at the limit, not after it).
 */
#include "dicomstore.h"

#include <archive.h>
#include <archive_entry.h>
#include <dirent.h>
#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>
#include <uuid/uuid.h>

#include "sha256.h"
#include "spectra.h"

enum srv_status srv_dicom_tempdir(const char *data_dir, char *out, size_t cap,
                                  struct srv_error *err)
{
    int n = snprintf(out, cap, "%s/tmp/dicom-XXXXXX", data_dir);
    if (n < 0 || (size_t)n >= cap)
        return srv_error_set(err, SRV_EINVAL, "data directory path too long");
    if (!mkdtemp(out))
        return srv_error_set(err, SRV_EIO, "mkdtemp %s: %s", out, strerror(errno));
    return SRV_OK;
}

void srv_dicom_rmdir(const char *dir)
{
    DIR *d = opendir(dir);
    if (d) {
        struct dirent *e;
        char p[1400];
        while ((e = readdir(d)) != NULL) {
            if (strcmp(e->d_name, ".") == 0 || strcmp(e->d_name, "..") == 0)
                continue;
            snprintf(p, sizeof p, "%s/%s", dir, e->d_name);
            unlink(p);
        }
        closedir(d);
    }
    rmdir(dir);
}

static bool disk_full(int e)
{
    return e == ENOSPC || e == EDQUOT || e == EFBIG;
}

static enum srv_status write_all(int fd, const void *buf, size_t n, bool *no_space,
                                 struct srv_error *err)
{
    const char *p = buf;
    while (n > 0) {
        ssize_t k = write(fd, p, n);
        if (k < 0 && errno == EINTR)
            continue;
        if (k <= 0) {
            int e = k < 0 ? errno : ENOSPC;
            *no_space = disk_full(e);
            return srv_error_set(err, SRV_EIO, "writing an extracted file: %s",
                                 strerror(e));
        }
        p += k;
        n -= (size_t)k;
    }
    return SRV_OK;
}

/* Copies the current member to dir/NNNNNN.dcm; total counts the bytes. */
static enum srv_status extract_member(struct archive *a, const char *dir, int idx,
                                      int64_t *total, const struct srv_dicom_limits *lim,
                                      bool *no_space, struct srv_error *err)
{
    char p[1400];
    snprintf(p, sizeof p, "%s/%06d.dcm", dir, idx);
    int fd = open(p, O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0600);
    if (fd < 0)
        return srv_error_set(err, SRV_EIO, "creating %s: %s", p, strerror(errno));
    enum srv_status st = SRV_OK;
    char buf[65536];
    for (;;) {
        la_ssize_t k = archive_read_data(a, buf, sizeof buf);
        if (k == 0)
            break;
        if (k < 0) {
            st = srv_error_set(err, SRV_EINVAL, "the archive is damaged (member %d): %s",
                               idx, archive_error_string(a));
            break;
        }
        *total += k;
        if (*total > lim->max_bytes) {
            st = srv_error_set(err, SRV_EINVAL,
                               "the archive unpacks to more than %lld MiB, this server's "
                               "limit",
                               (long long)(lim->max_bytes >> 20));
            break;
        }
        if ((st = write_all(fd, buf, (size_t)k, no_space, err)) != SRV_OK)
            break;
    }
    close(fd);
    return st;
}

enum srv_status srv_dicom_extract(const char *path, bool zip, const char *dir,
                                  const struct srv_dicom_limits *lim, bool *no_space,
                                  struct srv_error *err)
{
    *no_space = false;
    struct archive *a = archive_read_new();
    if (!a)
        return srv_error_set(err, SRV_ENOMEM, "archive_read_new");
    if (zip) {
        archive_read_support_format_zip(a);
    } else {
        archive_read_support_format_tar(a);
        archive_read_support_filter_gzip(a);
        archive_read_support_filter_bzip2(a);
        archive_read_support_filter_xz(a);
    }
    enum srv_status st = SRV_OK;
    if (archive_read_open_filename(a, path, 65536) != ARCHIVE_OK) {
        st = srv_error_set(err, SRV_EINVAL, "not a %s archive: %s", zip ? "zip" : "tar",
                           archive_error_string(a));
        goto fail;
    }
    int n = 0;
    int64_t total = 0;
    for (;;) {
        struct archive_entry *e;
        int r = archive_read_next_header(a, &e);
        if (r == ARCHIVE_EOF)
            break;
        if (r != ARCHIVE_OK && r != ARCHIVE_WARN) {
            st = srv_error_set(err, SRV_EINVAL,
                               "not a readable %s archive (member %d): %s",
                               zip ? "zip" : "tar", n, archive_error_string(a));
            goto fail;
        }
        if (archive_entry_filetype(e) != AE_IFREG)
            continue;
        if (n >= lim->max_entries) {
            st = srv_error_set(err, SRV_EINVAL, "the archive holds more than %d files",
                               lim->max_entries);
            goto fail;
        }
        if ((st = extract_member(a, dir, n, &total, lim, no_space, err)) != SRV_OK)
            goto fail;
        n++;
    }
    if (n == 0)
        st = srv_error_set(err, SRV_EINVAL, "the %s archive holds no file",
                           zip ? "zip" : "tar");
fail:
    archive_read_free(a);
    return st;
}

/* SHA-256 and size of a file. */
static enum srv_status hash_file(const char *path, char hex[65], int64_t *bytes,
                                 struct srv_error *err)
{
    int fd = open(path, O_RDONLY | O_CLOEXEC);
    if (fd < 0)
        return srv_error_set(err, SRV_EIO, "open %s: %s", path, strerror(errno));
    struct srv_sha256 h;
    srv_sha256_init(&h);
    char buf[65536];
    ssize_t k;
    *bytes = 0;
    while ((k = read(fd, buf, sizeof buf)) > 0) {
        srv_sha256_update(&h, buf, (size_t)k);
        *bytes += k;
    }
    int e = errno;
    close(fd);
    if (k < 0)
        return srv_error_set(err, SRV_EIO, "read %s: %s", path, strerror(e));
    uint8_t d[32];
    srv_sha256_final(&h, d);
    srv_hex(d, 32, hex);
    return SRV_OK;
}

enum srv_status srv_dicom_store(struct srv_files *files, struct srv_jobstore *store,
                                const struct vt_volume *vol, int64_t tenant,
                                struct srv_volume_rec *rec, bool *no_space,
                                struct srv_error *err)
{
    *no_space = false;
    rec->id[0] = '\0';
    char tmp[1200], final[1200];
    int fd = -1;
    enum srv_status st = srv_files_temp(files, ".nii.gz", tmp, sizeof tmp, &fd, err);
    if (st != SRV_OK)
        return st;
    close(fd);
    struct vt_error ve;
    vt_error_clear(&ve);
    if (vt_volume_write(vol, tmp, &ve) != VT_OK) {
        /* the writer reports errno's text; a full disk is what fails here */
        *no_space = strstr(ve.msg, "space") != NULL;
        st = srv_error_set(err, SRV_EIO, "writing the series as NIfTI: %s", ve.msg);
        goto fail;
    }
    /* The caller's external_id and labels are kept; the rest is filled. */
    struct srv_volume_rec meta = *rec;
    memset(rec, 0, sizeof *rec);
    memcpy(rec->external_id, meta.external_id, sizeof rec->external_id);
    memcpy(rec->labels, meta.labels, sizeof rec->labels);
    uuid_t u;
    uuid_generate_random(u);
    uuid_unparse_lower(u, rec->id);
    rec->tenant = tenant;
    rec->dims[0] = vol->nx;
    rec->dims[1] = vol->ny;
    rec->dims[2] = vol->nz;
    memcpy(rec->spacing_mm, vol->spacing_mm, sizeof rec->spacing_mm);
    rec->datatype = 16; /* NIfTI float32, what vt_volume_write writes */
    rec->nifti_version = 1;
    rec->gz = true;
    rec->created_ms = srv_now_ms();
    if ((st = hash_file(tmp, rec->sha256, &rec->bytes, err)) != SRV_OK)
        goto fail;
    if (srv_files_volume_path(files, rec->id, true, final, sizeof final) != 0) {
        st = srv_error_set(err, SRV_EINVAL, "volume path too long");
        goto fail;
    }
    if ((st = srv_spectra_store(files, rec->id, vol, err)) != SRV_OK)
        goto fail;
    if ((st = srv_files_commit(tmp, final, err)) != SRV_OK)
        goto fail;
    if ((st = srv_jobstore_volume_insert(store, rec, err)) != SRV_OK) {
        srv_files_remove_volume(files, rec->id);
        return st;
    }
    return SRV_OK;
fail:
    unlink(tmp);
    if (rec->id[0])
        srv_files_remove_volume(files, rec->id);
    return st;
}
