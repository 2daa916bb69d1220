#!/bin/sh
# Install Debian's OpenSubdiv 3.5 package (if missing) and build the osd_eval and
# osd_refine harnesses and osd_fvar (face-varying UVs).
# Usage: sh benchmarks/opensubdiv/build.sh   (root, or sudo available, for apt-get)
set -e
here=$(cd "$(dirname "$0")" && pwd)
if [ ! -f /usr/include/opensubdiv/far/patchTable.h ]; then
    SUDO=""
    [ "$(id -u)" -ne 0 ] && SUDO=sudo
    $SUDO apt-get update
    $SUDO apt-get install -y libosd-dev g++
fi
g++ -std=c++17 -O2 -o "$here/osd_eval" "$here/osd_eval.cpp" -losdCPU
g++ -std=c++17 -O2 -o "$here/osd_refine" "$here/osd_refine.cpp" -losdCPU
g++ -std=c++17 -O2 -o "$here/osd_fvar" "$here/osd_fvar.cpp" -losdCPU
echo "built $here/osd_eval $here/osd_refine $here/osd_fvar"
