/* Output manifests; see manifest.h. */
#include "manifest.h"

#include <errno.h>
#include <fcntl.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "sha256.h"
#include "version.h"

#define MANIFEST_NAME "outputs.json"

enum srv_status srv_file_sha256(const char *path, char hex[65], int64_t *bytes,
                                struct srv_error *err)
{
    int fd = open(path, O_RDONLY | O_CLOEXEC);
    if (fd < 0)
        return srv_error_set(err, SRV_EIO, "open %s: %s", path, strerror(errno));
    enum { CHUNK = 1 << 16 };
    unsigned char *buf = malloc(CHUNK);
    if (!buf) {
        close(fd);
        return srv_error_set(err, SRV_ENOMEM, "out of memory");
    }
    struct srv_sha256 s;
    srv_sha256_init(&s);
    int64_t total = 0;
    enum srv_status st = SRV_OK;
    for (;;) {
        ssize_t k = read(fd, buf, CHUNK);
        if (k < 0 && errno == EINTR)
            continue;
        if (k < 0) {
            st = srv_error_set(err, SRV_EIO, "read %s: %s", path, strerror(errno));
            break;
        }
        if (k == 0)
            break;
        srv_sha256_update(&s, buf, (size_t)k);
        total += k;
    }
    free(buf);
    close(fd);
    if (st != SRV_OK)
        return st;
    uint8_t d[32];
    srv_sha256_final(&s, d);
    srv_hex(d, sizeof d, hex);
    *bytes = total;
    return SRV_OK;
}

enum srv_status srv_manifest_write(const struct srv_files *f, const char *job_id,
                                   const char *const *names, size_t n,
                                   const char *volume_sha256, int attempt,
                                   struct srv_error *err)
{
    enum srv_status st = SRV_OK;
    char *text = NULL;
    json_t *files = json_array();
    json_t *doc = json_pack("{so ss s{ss ss si}}", "files", files, "volume_sha256",
                            volume_sha256, "voxtetd", "version", srv_version(), "build",
                            srv_build(), "attempt", attempt);
    if (!doc) {
        st = srv_error_set(err, SRV_ENOMEM, "out of memory");
        goto fail;
    }
    for (size_t i = 0; i < n; i++) {
        char path[1200], hex[65];
        int64_t bytes = 0;
        if (srv_files_job_output(f, job_id, names[i], path, sizeof path) != 0) {
            st = srv_error_set(err, SRV_EINVAL, "output path too long");
            goto fail;
        }
        if ((st = srv_file_sha256(path, hex, &bytes, err)) != SRV_OK)
            goto fail;
        json_array_append_new(files, json_pack("{ss sI ss}", "name", names[i], "bytes",
                                               (json_int_t)bytes, "sha256", hex));
    }
    text = json_dumps(doc, JSON_INDENT(2) | JSON_PRESERVE_ORDER);
    char final[1200];
    if (!text) {
        st = srv_error_set(err, SRV_ENOMEM, "out of memory");
        goto fail;
    }
    if (srv_files_job_output(f, job_id, MANIFEST_NAME, final, sizeof final) != 0) {
        st = srv_error_set(err, SRV_EINVAL, "output path too long");
        goto fail;
    }
    st = srv_files_write(f, final, text, strlen(text), err);
fail:
    free(text);
    json_decref(doc);
    return st;
}

json_t *srv_manifest_read(const struct srv_files *f, const char *job_id)
{
    char path[1200];
    if (srv_files_job_output(f, job_id, MANIFEST_NAME, path, sizeof path) != 0)
        return NULL;
    json_t *doc = json_load_file(path, JSON_REJECT_DUPLICATES, NULL);
    if (doc && !json_is_array(json_object_get(doc, "files"))) {
        json_decref(doc);
        return NULL;
    }
    return doc;
}

json_t *srv_manifest_file(json_t *manifest, const char *name)
{
    size_t i;
    json_t *v;
    json_array_foreach(json_object_get(manifest, "files"), i, v)
    {
        const char *vn = json_string_value(json_object_get(v, "name"));
        if (vn && strcmp(vn, name) == 0)
            return v;
    }
    return NULL;
}
