/* Force-included into every openFAMC translation unit by CMakeLists.txt (-include famc_compat.h).
   The Windows sources rely on MSVC headers that pull in <string.h>, <stdio.h> and <stdlib.h>
   transitively, and on the MSVC-only _strtime/_strdate (used for a comment line in written VRML). */
#ifndef MESHLAB_MOTION_FAMC_COMPAT_H
#define MESHLAB_MOTION_FAMC_COMPAT_H
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#ifdef __cplusplus
#include <cstddef>
#include <algorithm>
#endif
static inline char *famc_compat_strftime(char *buf, const char *fmt) {
    time_t t = time(NULL);
    struct tm tmv;
    localtime_r(&t, &tmv);
    strftime(buf, 9, fmt, &tmv);
    return buf;
}
#define _strtime(buf) famc_compat_strftime((buf), "%H:%M:%S")
#define _strdate(buf) famc_compat_strftime((buf), "%m/%d/%y")
#endif
