/* DICOM series reader on DCMTK (the implementation of dicom.h).
 *
 * Two passes.  The first loads every file's header (DCMTK leaves values
 * over 4 KiB, the pixel data, on disk), keeps the attributes of
 * vt_dicom_attributes() per slice and groups by SeriesInstanceUID.  The
 * second loads only the chosen series' files, decodes their pixel data to
 * little endian explicit and copies each frame into its slice.  Nothing but
 * those attributes is ever looked at, so no patient data can reach a
 * message or a volume.
 *
 * Tolerances: orientation cosines equal within 1e-4, pixel spacing within
 * 1e-4 relative, slices apart by less than 1e-3 mm are duplicates, steps
 * within 1% of the median step are uniform, and a slice whose offset across
 * the normal exceeds 1e-3 of its distance along it (+ 1e-3 mm) means a
 * tilted gantry (0.06 degrees).
 *
 * DCMTK is C++ and may throw std::bad_alloc: every entry point catches.
 */
#include "dcmtk/config/osconfig.h"

#include "dcmtk/dcmdata/dccodec.h"
#include "dcmtk/dcmdata/dcrledrg.h"
#include "dcmtk/dcmdata/dctk.h"
#include "dcmtk/dcmjpeg/djdecode.h"
#include "dcmtk/dcmjpls/djdecode.h"
#include "dcmtk/oflog/oflog.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <map>
#include <mutex>
#include <new>
#include <string>
#include <system_error>
#include <vector>

extern "C" {
#include "status.h"
#include "volume.h"
}
#include "dicom.h"

namespace
{

const double IOP_TOL = 1e-4;
const double SPACING_REL_TOL = 1e-4;
const double DUP_MM = 1e-3;
const double STEP_REL_TOL = 0.01;
const double TILT_REL = 1e-3;
const int NIFTI1_MAX_DIM = 32767; /* the store writes NIfTI-1 (short dims) */

const char *const ATTRIBUTES[] = {
    "(0002,0010) TransferSyntaxUID",
    "(0008,0060) Modality",
    "(0008,103E) SeriesDescription",
    "(0020,000E) SeriesInstanceUID",
    "(0020,0013) InstanceNumber",
    "(0020,0032) ImagePositionPatient",
    "(0020,0037) ImageOrientationPatient",
    "(0028,0002) SamplesPerPixel",
    "(0028,0004) PhotometricInterpretation",
    "(0028,0008) NumberOfFrames",
    "(0028,0010) Rows",
    "(0028,0011) Columns",
    "(0028,0030) PixelSpacing",
    "(0028,0100) BitsAllocated",
    "(0028,0101) BitsStored",
    "(0028,0102) HighBit",
    "(0028,0103) PixelRepresentation",
    "(0028,1052) RescaleIntercept",
    "(0028,1053) RescaleSlope",
    "(5200,9229) SharedFunctionalGroupsSequence",
    "(5200,9230) PerFrameFunctionalGroupsSequence",
    "(0020,9113)   PlanePositionSequence (in the functional groups)",
    "(0020,9116)   PlaneOrientationSequence (in the functional groups)",
    "(0028,9110)   PixelMeasuresSequence (in the functional groups)",
    "(0028,9145)   PixelValueTransformationSequence (in the functional groups)",
    "(7FE0,0010) PixelData",
    nullptr};

/* Top-level attributes the receiver keeps (the functional groups are
 * copied item by item, keeping only the four geometry sequences). */
const DcmTagKey KEEP_TAGS[] = {DCM_Modality,
                               DCM_SeriesDescription,
                               DCM_SeriesInstanceUID,
                               DCM_InstanceNumber,
                               DCM_ImagePositionPatient,
                               DCM_ImageOrientationPatient,
                               DCM_SamplesPerPixel,
                               DCM_PhotometricInterpretation,
                               DCM_NumberOfFrames,
                               DCM_Rows,
                               DCM_Columns,
                               DCM_PixelSpacing,
                               DCM_BitsAllocated,
                               DCM_BitsStored,
                               DCM_HighBit,
                               DCM_PixelRepresentation,
                               DCM_RescaleIntercept,
                               DCM_RescaleSlope,
                               DCM_PixelData};
const DcmTagKey FG_SEQS[] = {DCM_PlanePositionSequence, DCM_PlaneOrientationSequence,
                             DCM_PixelMeasuresSequence,
                             DCM_PixelValueTransformationSequence};

std::once_flag init_once;

void init_dcmtk()
{
    std::call_once(init_once, [] {
        OFLog::configure(OFLogger::OFF_LOG_LEVEL);
        DJDecoderRegistration::registerCodecs();
        DJLSDecoderRegistration::registerCodecs();
        DcmRLEDecoderRegistration::registerCodecs();
    });
}

/* One image file of the directory. */
struct file_hdr {
    std::string path, name;
    std::string uid, modality, desc;
    int rows = 0, cols = 0, frames = 1;
    int bits_alloc = 0, bits_stored = 0, pixrep = 0;
    std::string problem; /* why this image cannot be read ("" when it can) */
};

/* One slice: a file, or a frame of a multi-frame file. */
struct slice {
    int file = 0, frame = 0;
    double ipp[3] = {0, 0, 0}, iop[6] = {0, 0, 0, 0, 0, 0}, ps[2] = {0, 0};
    double slope = 1, inter = 0;
    long inst = -1; /* InstanceNumber, -1 when absent */
    double d = 0;   /* position along the normal */
};

struct fail_msg {
    enum vt_status st;
    std::string msg;
};

std::string fmt(const char *f, ...) __attribute__((format(printf, 1, 2)));
std::string fmt(const char *f, ...)
{
    char b[512];
    va_list ap;
    va_start(ap, f);
    vsnprintf(b, sizeof b, f, ap);
    va_end(ap);
    return b;
}

std::string get_str(DcmItem *it, const DcmTagKey &k)
{
    OFString s;
    if (it->findAndGetOFString(k, s).good())
        return std::string(s.c_str());
    return "";
}

bool get_u16(DcmItem *it, const DcmTagKey &k, int &v)
{
    Uint16 u;
    if (it->findAndGetUint16(k, u).bad())
        return false;
    v = u;
    return true;
}

/* n finite values of a DS attribute; false when absent or short. */
bool get_ds(DcmItem *it, const DcmTagKey &k, double *v, int n)
{
    if (!it)
        return false;
    for (int i = 0; i < n; i++) {
        Float64 x;
        if (it->findAndGetFloat64(k, x, (unsigned long)i).bad() || !std::isfinite(x))
            return false;
        v[i] = x;
    }
    return true;
}

/* Item 0 of sequence seq in the per-frame item, else in the shared one. */
DcmItem *fg_item(DcmItem *perframe, DcmItem *shared, const DcmTagKey &seq)
{
    DcmItem *it = nullptr;
    if (perframe && perframe->findAndGetSequenceItem(seq, it, 0).good() && it)
        return it;
    it = nullptr;
    if (shared && shared->findAndGetSequenceItem(seq, it, 0).good() && it)
        return it;
    return nullptr;
}

bool is_image(DcmDataset *ds)
{
    return ds->tagExists(DCM_PixelData) || ds->tagExists(DCM_FloatPixelData) ||
           ds->tagExists(DCM_DoubleFloatPixelData);
}

/* Checks the pixel format; "" when this reader takes it. */
std::string pixel_problem(DcmDataset *ds, file_hdr &h)
{
    if (!ds->tagExists(DCM_PixelData))
        return "floating-point pixel data (FloatPixelData) is not supported";
    int spp = 1, high = -1;
    get_u16(ds, DCM_SamplesPerPixel, spp);
    if (spp != 1)
        return fmt("SamplesPerPixel = %d (colour): a volume needs one grey value per "
                   "voxel",
                   spp);
    std::string pi = get_str(ds, DCM_PhotometricInterpretation);
    if (pi != "MONOCHROME1" && pi != "MONOCHROME2")
        return fmt("PhotometricInterpretation = '%.20s': only MONOCHROME1/2 is taken",
                   pi.c_str());
    if (!get_u16(ds, DCM_Rows, h.rows) || !get_u16(ds, DCM_Columns, h.cols) ||
        h.rows < 1 || h.cols < 1)
        return "Rows or Columns missing or 0";
    if (!get_u16(ds, DCM_BitsAllocated, h.bits_alloc) ||
        !get_u16(ds, DCM_BitsStored, h.bits_stored))
        return "BitsAllocated or BitsStored missing";
    if (h.bits_alloc != 8 && h.bits_alloc != 16 && h.bits_alloc != 32)
        return fmt("BitsAllocated = %d: 8, 16 or 32 are taken", h.bits_alloc);
    if (h.bits_stored < 1 || h.bits_stored > h.bits_alloc)
        return fmt("BitsStored = %d with BitsAllocated = %d", h.bits_stored,
                   h.bits_alloc);
    if (get_u16(ds, DCM_HighBit, high) && high != h.bits_stored - 1)
        return fmt("HighBit = %d with BitsStored = %d: only HighBit = BitsStored - 1 is "
                   "taken",
                   high, h.bits_stored);
    if (!get_u16(ds, DCM_PixelRepresentation, h.pixrep) || h.pixrep > 1)
        return "PixelRepresentation missing or not 0/1";
    Sint32 nf = 1; /* DCMTK zeroes it when the attribute is absent */
    if (ds->findAndGetSint32(DCM_NumberOfFrames, nf).bad())
        nf = 1;
    else if (nf < 1)
        return fmt("NumberOfFrames = %ld", (long)nf);
    h.frames = (int)nf;
    E_TransferSyntax xs = ds->getOriginalXfer();
    DcmXfer x(xs);
    if (x.isEncapsulated() &&
        !DcmCodecList::canChangeCoding(xs, EXS_LittleEndianExplicit))
        return fmt("the transfer syntax %s (%s) has no decoder in this build",
                   x.getXferName(), x.getXferID());
    return "";
}

/* The slices of one file (its frames); fails with the file's problem. */
std::string file_slices(DcmDataset *ds, int fi, const file_hdr &h,
                        std::vector<slice> &out)
{
    Sint32 inst = -1;
    long in = ds->findAndGetSint32(DCM_InstanceNumber, inst).good() ? (long)inst : -1;
    DcmItem *shared = nullptr;
    ds->findAndGetSequenceItem(DCM_SharedFunctionalGroupsSequence, shared, 0);
    DcmSequenceOfItems *pf = nullptr;
    ds->findAndGetSequence(DCM_PerFrameFunctionalGroupsSequence, pf);
    if (h.frames > 1 && !pf)
        return fmt("%d frames without PerFrameFunctionalGroupsSequence: the frame "
                   "positions are unknown",
                   h.frames);
    if (pf && (long)pf->card() != h.frames)
        return fmt("PerFrameFunctionalGroupsSequence has %lu items for %d frames",
                   (unsigned long)pf->card(), h.frames);
    for (int f = 0; f < h.frames; f++) {
        slice s;
        s.file = fi;
        s.frame = f;
        s.inst = in;
        DcmItem *per = pf ? pf->getItem((unsigned long)f) : nullptr;
        DcmItem *pos = fg_item(per, shared, DCM_PlanePositionSequence);
        DcmItem *ori = fg_item(per, shared, DCM_PlaneOrientationSequence);
        DcmItem *mea = fg_item(per, shared, DCM_PixelMeasuresSequence);
        DcmItem *pvt = fg_item(per, shared, DCM_PixelValueTransformationSequence);
        if (!get_ds(pos ? pos : ds, DCM_ImagePositionPatient, s.ipp, 3))
            return fmt("frame %d: ImagePositionPatient missing or not 3 numbers", f);
        if (!get_ds(ori ? ori : ds, DCM_ImageOrientationPatient, s.iop, 6))
            return fmt("frame %d: ImageOrientationPatient missing or not 6 numbers", f);
        if (!get_ds(mea ? mea : ds, DCM_PixelSpacing, s.ps, 2) || !(s.ps[0] > 0) ||
            !(s.ps[1] > 0))
            return fmt("frame %d: PixelSpacing missing or not 2 positive numbers", f);
        DcmItem *r = pvt ? pvt : ds;
        if (!get_ds(r, DCM_RescaleSlope, &s.slope, 1))
            s.slope = 1;
        if (!get_ds(r, DCM_RescaleIntercept, &s.inter, 1))
            s.inter = 0;
        if (s.slope == 0)
            return fmt("frame %d: RescaleSlope = 0", f);
        out.push_back(s);
    }
    return "";
}

/* Every regular file under dir, sorted by path. */
bool list_files(const char *dir, int max_files, std::vector<std::string> &out,
                fail_msg &fm)
{
    namespace fs = std::filesystem;
    std::error_code ec;
    if (!fs::is_directory(dir, ec))
        return fm = {VT_EIO, fmt("%s: not a readable directory", dir)}, false;
    fs::recursive_directory_iterator it(
        dir, fs::directory_options::skip_permission_denied, ec),
        end;
    if (ec)
        return fm = {VT_EIO, fmt("%s: %s", dir, ec.message().c_str())}, false;
    for (; it != end; it.increment(ec)) {
        if (ec)
            return fm = {VT_EIO, fmt("%s: %s", dir, ec.message().c_str())}, false;
        std::error_code e2;
        if (!it->is_regular_file(e2))
            continue;
        if ((int)out.size() >= max_files)
            return fm = {VT_ETOOLARGE,
                         fmt("more than %d files in the directory", max_files)},
                   false;
        out.push_back(it->path().string());
    }
    std::sort(out.begin(), out.end());
    return true;
}

std::string slice_name(const std::vector<slice> &s, size_t k)
{
    if (s[k].inst >= 0)
        return fmt("%zu (InstanceNumber %ld)", k, s[k].inst);
    return fmt("%zu", k);
}

double dot3(const double *a, const double *b)
{
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

/* Sorts the slices along the normal and checks the grid; fills the affine
 * (RAS) and the spacing. */
bool build_geometry(std::vector<slice> &s, const std::vector<file_hdr> &files,
                    struct vt_volume *g, fail_msg &fm)
{
    if (s.empty())
        return fm = {VT_EFORMAT, "the series has no slice"}, false;
    const slice s0 = s[0];
    const double *X = s0.iop, *Y = s0.iop + 3;
    if (std::fabs(dot3(X, X) - 1) > 1e-3 || std::fabs(dot3(Y, Y) - 1) > 1e-3 ||
        std::fabs(dot3(X, Y)) > 1e-3)
        return fm = {VT_EFORMAT, "ImageOrientationPatient is not two orthogonal unit "
                                 "vectors"},
               false;
    for (size_t k = 1; k < s.size(); k++) {
        const file_hdr &a = files[(size_t)s[k].file], &b = files[(size_t)s0.file];
        if (a.rows != b.rows || a.cols != b.cols)
            return fm = {VT_EFORMAT,
                         fmt("mixed sizes: slice %s is %dx%d, slice %s is %dx%d (rows x "
                             "columns)",
                             slice_name(s, k).c_str(), a.rows, a.cols,
                             slice_name(s, 0).c_str(), b.rows, b.cols)},
                   false;
        for (int c = 0; c < 6; c++)
            if (std::fabs(s[k].iop[c] - s0.iop[c]) > IOP_TOL)
                return fm = {VT_EFORMAT,
                             fmt("two orientations: slice %s differs from "
                                 "slice %s in ImageOrientationPatient",
                                 slice_name(s, k).c_str(), slice_name(s, 0).c_str())},
                       false;
        for (int c = 0; c < 2; c++)
            if (std::fabs(s[k].ps[c] - s0.ps[c]) > SPACING_REL_TOL * s0.ps[c])
                return fm = {VT_EFORMAT,
                             fmt("mixed sizes: slice %s has PixelSpacing %g\\%g, slice "
                                 "%s has %g\\%g",
                                 slice_name(s, k).c_str(), s[k].ps[0], s[k].ps[1],
                                 slice_name(s, 0).c_str(), s0.ps[0], s0.ps[1])},
                       false;
    }
    double N[3] = {X[1] * Y[2] - X[2] * Y[1], X[2] * Y[0] - X[0] * Y[2],
                   X[0] * Y[1] - X[1] * Y[0]};
    double nn = std::sqrt(dot3(N, N));
    for (double &c : N)
        c /= nn;
    for (slice &x : s)
        x.d = dot3(x.ipp, N);
    std::stable_sort(s.begin(), s.end(), [](const slice &a, const slice &b) {
        return a.d < b.d || (a.d == b.d && a.inst < b.inst);
    });
    size_t n = s.size();
    if (n < 2)
        return fm = {VT_EFORMAT, "the series has 1 slice; a volume needs at least 2"},
               false;
    std::vector<double> steps(n - 1);
    for (size_t k = 0; k + 1 < n; k++) {
        steps[k] = s[k + 1].d - s[k].d;
        if (steps[k] < DUP_MM)
            return fm = {VT_EFORMAT,
                         fmt("duplicate slices: %s and %s lie at the same position "
                             "along the normal (%.4f mm)",
                             slice_name(s, k).c_str(), slice_name(s, k + 1).c_str(),
                             s[k].d)},
                   false;
    }
    for (size_t k = 1; k < n; k++) {
        double v[3];
        for (int c = 0; c < 3; c++)
            v[c] = s[k].ipp[c] - s[0].ipp[c];
        double along = dot3(v, N), lat2 = dot3(v, v) - along * along;
        double lat = lat2 > 0 ? std::sqrt(lat2) : 0;
        if (lat > TILT_REL * std::fabs(along) + 1e-3)
            return fm = {VT_EUNSUPPORTED,
                         fmt("tilted gantry: slice %s lies %.3f mm off the normal "
                             "through slice %s (%.2f degrees); resample the series "
                             "first",
                             slice_name(s, k).c_str(), lat, slice_name(s, 0).c_str(),
                             std::atan2(lat, std::fabs(along)) * 180 / M_PI)},
                   false;
    }
    std::vector<double> sorted = steps;
    std::nth_element(sorted.begin(), sorted.begin() + (long)sorted.size() / 2,
                     sorted.end());
    double med = sorted[sorted.size() / 2];
    for (size_t k = 0; k + 1 < n; k++)
        if (std::fabs(steps[k] - med) > STEP_REL_TOL * med)
            return fm = {VT_EFORMAT,
                         fmt("uneven slice spacing: slices %s and %s are %.4f mm apart "
                             "where the median step is %.4f mm (a missing slice?)",
                             slice_name(s, k).c_str(), slice_name(s, k + 1).c_str(),
                             steps[k], med)},
                   false;
    double step = (s[n - 1].d - s[0].d) / (double)(n - 1);
    double dc = s0.ps[1], dr = s0.ps[0];
    double lps[3][4];
    for (int r = 0; r < 3; r++) {
        lps[r][0] = X[r] * dc;
        lps[r][1] = Y[r] * dr;
        lps[r][2] = N[r] * step;
        lps[r][3] = s[0].ipp[r];
    }
    /* Rounded to float, NIfTI-1's precision (1e-7 relative: 0.1 um in 1 m),
     * so that the series and its NIfTI conversion are the same volume: the
     * mesh adapts in the frame of the spacing, and the server stores the
     * series as NIfTI. */
    for (int r = 0; r < 3; r++)
        for (int c = 0; c < 4; c++)
            g->affine[r][c] = (float)(r < 2 ? -lps[r][c] : lps[r][c]);
    g->spacing_mm[0] = (float)dc;
    g->spacing_mm[1] = (float)dr;
    g->spacing_mm[2] = (float)step;
    return true;
}

/* Decodes one file's frames into the volume's slices k whose file is fi. */
bool decode_file(const file_hdr &h, int fi, const std::vector<slice> &s,
                 struct vt_volume *vol, fail_msg &fm)
{
    DcmFileFormat ff;
    OFCondition c = ff.loadFile(h.path.c_str());
    if (c.bad())
        return fm = {VT_EIO,
                     fmt("%s: cannot be read again: %s", h.name.c_str(), c.text())},
               false;
    DcmDataset *ds = ff.getDataset();
    DcmXfer ox(ds->getOriginalXfer());
    if (ox.isEncapsulated()) {
        c = ds->chooseRepresentation(EXS_LittleEndianExplicit, nullptr);
        if (c.bad() || !ds->canWriteXfer(EXS_LittleEndianExplicit))
            return fm = {VT_EFORMAT, fmt("%s: the %s pixel data does not decode: %s",
                                         h.name.c_str(), ox.getXferName(), c.text())},
                   false;
    }
    DcmElement *el = nullptr;
    if (ds->findAndGetElement(DCM_PixelData, el).bad() || !el)
        return fm = {VT_EFORMAT, fmt("%s: no PixelData", h.name.c_str())}, false;
    size_t npix = (size_t)h.rows * (size_t)h.cols;
    size_t need = npix * (size_t)h.frames * (size_t)(h.bits_alloc / 8);
    size_t have = el->getLength();
    const Uint8 *b8 = nullptr;
    const Uint16 *b16 = nullptr;
    if (h.bits_alloc == 8) {
        Uint8 *p = nullptr;
        if (el->getUint8Array(p).bad() || !p)
            return fm = {VT_EFORMAT, fmt("%s: PixelData unreadable", h.name.c_str())},
                   false;
        b8 = p;
    } else {
        Uint16 *p = nullptr;
        if (el->getUint16Array(p).bad() || !p)
            return fm = {VT_EFORMAT, fmt("%s: PixelData unreadable", h.name.c_str())},
                   false;
        b16 = p;
    }
    if (have < need)
        return fm = {VT_EFORMAT,
                     fmt("%s: PixelData has %zu bytes; %d frames of %dx%d at %d bits "
                         "need %zu",
                         h.name.c_str(), have, h.frames, h.rows, h.cols, h.bits_alloc,
                         need)},
               false;
    uint32_t mask = h.bits_stored >= 32 ? 0xffffffffu : ((1u << h.bits_stored) - 1u);
    for (size_t k = 0; k < s.size(); k++) {
        if (s[k].file != fi)
            continue;
        size_t base = (size_t)s[k].frame * npix;
        float *dst = vol->data + k * npix;
        for (size_t p = 0; p < npix; p++) {
            size_t q = base + p;
            uint32_t u;
            if (b8)
                u = b8[q];
            else if (h.bits_alloc == 16)
                u = b16[q];
            else
                u = (uint32_t)b16[2 * q] | (uint32_t)b16[2 * q + 1] << 16;
            u &= mask;
            int64_t v = (int64_t)u;
            if (h.pixrep == 1 && (u >> (h.bits_stored - 1)) & 1u)
                v -= (int64_t)1 << h.bits_stored;
            double x = (double)v * s[k].slope + s[k].inter;
            float fx = (float)x;
            if (!std::isfinite(fx))
                return fm = {VT_EFORMAT, fmt("slice %s: the rescaled value %g is not a "
                                             "finite float",
                                             slice_name(s, k).c_str(), x)},
                       false;
            dst[p] = fx;
        }
    }
    return true;
}

/* Printable ASCII of s into out (others as '?'), so the strings are safe
 * for JSON and terminals whatever the SpecificCharacterSet. */
void ascii_copy(char *out, size_t cap, const std::string &s)
{
    size_t n = 0;
    for (; n + 1 < cap && n < s.size(); n++) {
        unsigned char c = (unsigned char)s[n];
        out[n] = c >= 0x20 && c < 0x7f ? (char)c : '?';
    }
    out[n] = '\0';
}

void fill_series(struct vt_dicom_series &out, const file_hdr &h, int n)
{
    memset(&out, 0, sizeof out);
    ascii_copy(out.uid, sizeof out.uid, h.uid);
    ascii_copy(out.modality, sizeof out.modality, h.modality);
    ascii_copy(out.description, sizeof out.description, h.desc);
    out.nslices = n;
    out.dims[0] = h.cols;
    out.dims[1] = h.rows;
    out.dims[2] = n;
}

bool fill_list(struct vt_dicom_info *info,
               const std::map<std::string, std::vector<int>> &by,
               const std::vector<file_hdr> &files)
{
    if (!info || by.empty())
        return true;
    info->list = (struct vt_dicom_series *)calloc(by.size(), sizeof *info->list);
    if (!info->list)
        return false;
    for (const auto &e : by) {
        int n = 0;
        for (int fi : e.second)
            n += files[(size_t)fi].frames;
        fill_series(info->list[info->nlist++], files[(size_t)e.second[0]], n);
    }
    return true;
}

enum vt_status read_series(struct vt_volume **out, const char *dir,
                           const struct vt_dicom_opts *opts, struct vt_dicom_info *info,
                           fail_msg &fm)
{
    std::vector<std::string> paths;
    int max_files = opts && opts->max_files > 0 ? opts->max_files : 100000;
    if (!list_files(dir, max_files, paths, fm))
        return fm.st;
    std::vector<file_hdr> files;
    std::map<std::string, std::vector<int>> by_uid;
    int nbad = 0, nnoimg = 0;
    std::string first_bad;
    for (const std::string &p : paths) {
        DcmFileFormat ff;
        OFCondition c = ff.loadFile(p.c_str());
        if (c.bad()) {
            if (nbad++ == 0)
                first_bad =
                    std::filesystem::path(p).filename().string() + ": " + c.text();
            continue;
        }
        if (!is_image(ff.getDataset())) {
            nnoimg++;
            continue;
        }
        DcmDataset *ds = ff.getDataset();
        file_hdr h;
        h.path = p;
        h.name = std::filesystem::path(p).filename().string();
        h.uid = get_str(ds, DCM_SeriesInstanceUID);
        h.modality = get_str(ds, DCM_Modality);
        h.desc = get_str(ds, DCM_SeriesDescription);
        h.problem = pixel_problem(ds, h);
        files.push_back(h);
        by_uid[h.uid].push_back((int)files.size() - 1);
    }
    if (info) {
        info->nfiles = (int)paths.size();
        info->nskipped = nbad + nnoimg;
    }
    if (!fill_list(info, by_uid, files))
        return VT_ENOMEM;
    if (files.empty())
        return fm = {VT_EFORMAT, fmt("no DICOM image among the %zu files: %d not "
                                     "readable as DICOM%s%s%s, "
                                     "%d DICOM without pixel data",
                                     paths.size(), nbad, nbad ? " (first: " : "",
                                     first_bad.c_str(), nbad ? ")" : "", nnoimg)},
               fm.st;
    const std::vector<int> *chosen = nullptr;
    if (opts && opts->series_uid) {
        auto it = by_uid.find(opts->series_uid);
        if (it == by_uid.end())
            return fm = {VT_EPARAM, fmt("no series with SeriesInstanceUID %.64s among "
                                        "the %zu found",
                                        opts->series_uid, by_uid.size())},
                   fm.st;
        chosen = &it->second;
    } else if (by_uid.size() > 1) {
        return fm = {VT_EAMBIGUOUS, fmt("%zu series found; choose one by its "
                                        "SeriesInstanceUID",
                                        by_uid.size())},
               fm.st;
    } else {
        chosen = &by_uid.begin()->second;
    }
    std::vector<slice> s;
    for (int fi : *chosen) {
        file_hdr &h = files[(size_t)fi];
        if (h.problem.empty()) {
            DcmFileFormat ff;
            if (ff.loadFile(h.path.c_str()).bad())
                h.problem = "cannot be read again";
            else
                h.problem = file_slices(ff.getDataset(), fi, h, s);
        }
        if (!h.problem.empty())
            return fm = {VT_EUNSUPPORTED, h.name + ": " + h.problem}, fm.st;
    }
    const file_hdr &h0 = files[(size_t)(*chosen)[0]];
    for (int fi : *chosen) {
        const file_hdr &h = files[(size_t)fi];
        if (h.bits_alloc != h0.bits_alloc || h.bits_stored != h0.bits_stored ||
            h.pixrep != h0.pixrep)
            return fm = {VT_EFORMAT, fmt("mixed pixel formats: %s has %d/%d bits (%s), "
                                         "%s has %d/%d (%s)",
                                         h.name.c_str(), h.bits_stored, h.bits_alloc,
                                         h.pixrep ? "signed" : "unsigned",
                                         h0.name.c_str(), h0.bits_stored, h0.bits_alloc,
                                         h0.pixrep ? "signed" : "unsigned")},
                   fm.st;
    }
    if (info)
        fill_series(info->series, h0, (int)s.size());
    struct vt_volume geo;
    memset(&geo, 0, sizeof geo);
    if (!build_geometry(s, files, &geo, fm))
        return fm.st;
    int64_t nv = (int64_t)h0.cols * h0.rows * (int64_t)s.size();
    if (opts && opts->max_voxels > 0 && nv > opts->max_voxels)
        return fm = {VT_ETOOLARGE, fmt("the series has %lld voxels; the limit is %lld",
                                       (long long)nv, (long long)opts->max_voxels)},
               fm.st;
    if (h0.cols > NIFTI1_MAX_DIM || h0.rows > NIFTI1_MAX_DIM ||
        (int64_t)s.size() > NIFTI1_MAX_DIM)
        return fm = {VT_ETOOLARGE, fmt("%dx%dx%zu: at most %d per dimension", h0.cols,
                                       h0.rows, s.size(), NIFTI1_MAX_DIM)},
               fm.st;
    struct vt_volume *vol = nullptr;
    enum vt_status st =
        vt_volume_create(&vol, h0.cols, h0.rows, (int)s.size(), geo.spacing_mm);
    if (st != VT_OK)
        return fm = {st, "cannot allocate the volume"}, st;
    memcpy(vol->affine, geo.affine, sizeof vol->affine);
    for (int fi : *chosen)
        if (!decode_file(files[(size_t)fi], fi, s, vol, fm)) {
            vt_volume_destroy(vol);
            return fm.st;
        }
    vt_volume_update_range(vol);
    *out = vol;
    return VT_OK;
}

} // namespace

extern "C" enum vt_status vt_dicom_read(struct vt_volume **out, const char *dir,
                                        const struct vt_dicom_opts *opts,
                                        struct vt_dicom_info *info, struct vt_error *err)
{
    if (info)
        memset(info, 0, sizeof *info);
    if (!out || !dir)
        return vt_error_set(err, VT_EINVAL, "vt_dicom_read: NULL argument");
    fail_msg fm = {VT_OK, ""};
    enum vt_status st;
    try {
        init_dcmtk();
        st = read_series(out, dir, opts, info, fm);
    } catch (const std::bad_alloc &) {
        st = VT_ENOMEM;
        fm.msg = "out of memory reading the series";
    } catch (const std::exception &e) {
        st = VT_EIO;
        fm.msg = fmt("reading the series: %s", e.what());
    }
    if (st != VT_OK)
        return vt_error_set(err, st, "%s",
                            fm.msg.empty() ? vt_status_message(st) : fm.msg.c_str());
    return VT_OK;
}

extern "C" void vt_dicom_info_cleanup(struct vt_dicom_info *info)
{
    if (!info)
        return;
    free(info->list);
    info->list = nullptr;
    info->nlist = 0;
}

extern "C" const char *const *vt_dicom_attributes(void)
{
    return ATTRIBUTES;
}

static void copy_tag(DcmItem *from, DcmItem *to, const DcmTagKey &k)
{
    DcmElement *e = nullptr;
    if (from->findAndGetElement(k, e).good() && e) {
        DcmElement *c = OFstatic_cast(DcmElement *, e->clone());
        if (c && to->insert(c, true).bad())
            delete c;
    }
}

/* A copy of functional group sequence seq keeping only FG_SEQS per item. */
static void copy_fg(DcmItem *from, DcmItem *to, const DcmTagKey &seq)
{
    DcmSequenceOfItems *sq = nullptr;
    if (from->findAndGetSequence(seq, sq).bad() || !sq)
        return;
    DcmSequenceOfItems *nsq = new DcmSequenceOfItems(DcmTag(seq));
    for (unsigned long i = 0; i < sq->card(); i++) {
        DcmItem *it = sq->getItem(i), *nit = new DcmItem();
        for (const DcmTagKey &k : FG_SEQS)
            copy_tag(it, nit, k);
        nsq->append(nit);
    }
    if (to->insert(nsq, true).bad())
        delete nsq;
}

DcmDataset *vt_dicom_strip_dataset(DcmDataset *ds)
{
    try {
        init_dcmtk();
        DcmDataset *o = new DcmDataset();
        for (const DcmTagKey &k : KEEP_TAGS)
            copy_tag(ds, o, k);
        copy_fg(ds, o, DCM_SharedFunctionalGroupsSequence);
        copy_fg(ds, o, DCM_PerFrameFunctionalGroupsSequence);
        return o;
    } catch (const std::bad_alloc &) {
        return nullptr;
    }
}
