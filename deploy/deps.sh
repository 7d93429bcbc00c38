#!/bin/sh
# Checks the Debian packages voxtet builds and tests with; installs the
# missing ones when run as root, otherwise prints the exact command.
PKGS="build-essential pkg-config libmicrohttpd-dev libjansson-dev libsqlite3-dev
uuid-dev libnifti2-dev zlib1g-dev libcairo2-dev libcmocka-dev curl sqlite3 libpq-dev
postgresql-15
python3 python3-meshio python3-numpy gmsh gnuplot-nox libdcmtk-dev dcmtk libarchive-dev
python3-pydicom chromium python3-websocket python3-pil nodejs python3-jsonschema
python3-prometheus-client libcurl4-openssl-dev"
missing=""
for p in $PKGS; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed' ||
        missing="$missing $p"
done
[ -z "$missing" ] && exit 0
if [ "$(id -u)" = 0 ]; then
    echo "deps: installing$missing"
    export DEBIAN_FRONTEND=noninteractive
    apt-get -o DPkg::Lock::Timeout=600 update -qq >/dev/null &&
        apt-get -o DPkg::Lock::Timeout=600 install -y -qq $missing >/dev/null ||
        { echo "deps: apt-get install failed for:$missing" >&2; exit 1; }
else
    echo "deps: missing Debian packages. Run as root:" >&2
    echo "  apt-get install -y$missing" >&2
    exit 1
fi
