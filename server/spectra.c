/* The cached Hessian spectra of stored volumes; see spectra.h. */
#include "spectra.h"

#include <unistd.h>

int srv_spectra_threads(void)
{
    long n = sysconf(_SC_NPROCESSORS_ONLN);
    return n < 1 ? 1 : n > 4 ? 4 : (int)n;
}

static enum srv_status store_one(const struct srv_files *f, const char *id,
                                 const struct vt_volume *vol, int rings,
                                 struct vt_spectrum **out, struct srv_error *err)
{
    char path[1200];
    if (srv_files_spectrum_path(f, id, rings, path, sizeof path) != 0)
        return srv_error_set(err, SRV_EINVAL, "spectrum path too long");
    struct vt_spectrum *sp = NULL;
    enum vt_status vs = vt_spectrum_create(&sp, vol, rings, srv_spectra_threads(), true);
    if (vs != VT_OK)
        return srv_error_set(err, vs == VT_ENOMEM ? SRV_ENOMEM : SRV_EINVAL,
                             "Hessian spectrum: %s", vt_status_message(vs));
    struct vt_error ve;
    vt_error_clear(&ve);
    if (vt_spectrum_write(sp, path, &ve) != VT_OK) {
        vt_spectrum_destroy(sp);
        return srv_error_set(err, SRV_EIO, "%s", ve.msg);
    }
    if (out)
        *out = sp;
    else
        vt_spectrum_destroy(sp);
    return SRV_OK;
}

enum srv_status srv_spectra_store(const struct srv_files *f, const char *id,
                                  const struct vt_volume *vol, struct srv_error *err)
{
    enum srv_status st = SRV_OK;
    for (int rings = 1; rings <= 2 && st == SRV_OK; rings++)
        st = store_one(f, id, vol, rings, NULL, err);
    return st;
}

enum srv_status srv_spectra_load(const struct srv_files *f, const char *id, bool gz,
                                 int rings, int64_t max_voxels, struct vt_spectrum **out,
                                 struct srv_error *err)
{
    char path[1200];
    if (srv_files_spectrum_path(f, id, rings, path, sizeof path) != 0)
        return srv_error_set(err, SRV_EINVAL, "spectrum path too long");
    *out = NULL;
    struct vt_error ve;
    vt_error_clear(&ve);
    if (vt_spectrum_read(out, path, &ve) == VT_OK) {
        if ((*out)->rings == rings)
            return SRV_OK;
        vt_spectrum_destroy(*out);
        *out = NULL;
    }
    if (srv_files_volume_path(f, id, gz, path, sizeof path) != 0)
        return srv_error_set(err, SRV_EINVAL, "volume path too long");
    struct vt_volume *vol = NULL;
    struct vt_volume_read_opts ro = {.t_index = 0, .max_voxels = max_voxels};
    vt_error_clear(&ve);
    if (vt_volume_read(&vol, path, &ro, &ve) != VT_OK)
        return srv_error_set(err, SRV_EIO, "reading the stored volume: %s", ve.msg);
    enum srv_status st = store_one(f, id, vol, rings, out, err);
    vt_volume_destroy(vol);
    return st;
}
