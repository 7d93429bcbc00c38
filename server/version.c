/* The version strings the Makefile compiles in; see version.h. */
#include "version.h"

#ifndef VOXTET_VERSION
#define VOXTET_VERSION "unknown"
#endif
#ifndef VOXTET_BUILD
#define VOXTET_BUILD "unknown"
#endif

const char *srv_version(void)
{
    return VOXTET_VERSION;
}

const char *srv_build(void)
{
    return VOXTET_BUILD[0] ? VOXTET_BUILD : "unknown";
}
