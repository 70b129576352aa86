#!/bin/sh
# Build the MPEG-4 AFX FAMC reference software (openFAMC) for benchmarks/famc.py.
#
#   benchmarks/famc/build.sh SRC [BUILD]
#
# SRC is an unpacked copy of https://github.com/RufaelDev/openFAMC (for example
# `git clone https://github.com/RufaelDev/openFAMC SRC`); it is patched in place with famc_linux.patch
# (the Linux fixes, each explained there). BUILD (default SRC/build-linux) receives FAMCEncoder,
# FAMCDecoder and test_o3dgc; point benchmarks/famc.py and benchmarks/rd.py at it with
# MESHLAB_MOTION_FAMC=BUILD. The sources are never copied into this repository.
set -eu
if [ $# -lt 1 ]; then
    echo "usage: $0 OPENFAMC_SOURCE_DIR [BUILD_DIR]" >&2
    exit 2
fi
here=$(cd "$(dirname "$0")" && pwd)
src=$(cd "$1" && pwd)
build=${2:-$src/build-linux}
[ -f "$src/FAMCEncoder/FAMCEncoder.cpp" ] || { echo "$src: not an openFAMC source tree" >&2; exit 2; }

if [ ! -f "$src/.meshlab_motion_patched" ]; then
    patch -d "$src" -p1 --forward < "$here/famc_linux.patch"
    # an MSVC-only stdint.h replacement (it #errors elsewhere) that shadows the system header
    rm -f "$src/ld3dmc/stdint.h"
    touch "$src/.meshlab_motion_patched"
fi

mkdir -p "$build/case_shim"
# The Windows sources include these headers with another letter case than the files have.
for pair in CABAC.h:Commun/cabac.h FileIO.h:BaseFAMC/fileio.h \
            HierarchicalPartitionner.h:BaseFAMC/hierarchicalPartitionner.h \
            FamcCabacVx3Decoder.h:ld3dmc/FAMCCabacVx3Decoder.h meshtypes.h:ld3dmc/MeshTypes.h; do
    ln -sf "$src/${pair#*:}" "$build/case_shim/${pair%%:*}"
done
printf '#include <string.h>\n' > "$build/case_shim/String.h"

cmake -S "$here" -B "$build" -DFAMC_SRC="$src" -DCMAKE_BUILD_TYPE=RelWithDebInfo
nice make -C "$build" -j"${JOBS:-1}"
ls -l "$build/FAMCEncoder" "$build/FAMCDecoder" "$build/test_o3dgc"
