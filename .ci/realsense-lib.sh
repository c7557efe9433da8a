#!/usr/bin/env bash
# Provides librealsense2 for `cargo build --features realsense` where no system package exists
# (Debian 12 has no librealsense2-dev and Intel's apt repository / GitHub are not reachable here).
#
# The PyPI wheel pyrealsense2 (cp311, manylinux) links librealsense2 statically into its Python
# module, which exports the whole C API (rs2_*). This script downloads the wheel whose version
# matches realsense-sys's pre-generated bindings (2.56.5.x), unpacks it into a cache outside the
# repository, names the module `librealsense2.so` (for the linker) and under its SONAME (for the
# loader), and writes a pkg-config file `realsense2.pc` (realsense-sys's build script calls
# `pkg_config::probe_library("realsense2")`).
#
# Idempotent: a second run reuses the cache. Usage:
#   eval "$(.ci/realsense-lib.sh)"     # sets PKG_CONFIG_PATH and LD_LIBRARY_PATH
#   cargo build --release -p sixdope --features realsense
# A binary built this way needs LD_LIBRARY_PATH at run time (printed), and the wheel's unresolved
# Python symbols satisfied: the copy of the module made here loads libpython3.11 itself
# (patchelf), else LD_PRELOAD is printed too. A camera also needs USB access (Intel's udev rules
# or root).
# Environment: REALSENSE_CACHE (default $HOME/.cache/sixdope-realsense), REALSENSE_WHEEL_VERSION
# (default 2.56.5.*, the version realsense-sys 2.56.5's bindings were generated from).
set -euo pipefail

cache="${REALSENSE_CACHE:-${HOME:-/tmp}/.cache/sixdope-realsense}"
version="${REALSENSE_WHEEL_VERSION:-2.56.5.*}"
mkdir -p "$cache/wheel" "$cache/lib" "$cache/pkgconfig"

log() { echo "realsense-lib: $*" >&2; }

# Runtime dependencies of the module (Debian package names).
need=()
[ -e /lib/x86_64-linux-gnu/libusb-1.0.so.0 ] || [ -e /usr/lib/x86_64-linux-gnu/libusb-1.0.so.0 ] || need+=(libusb-1.0-0)
[ -e /lib/x86_64-linux-gnu/libudev.so.1 ] || [ -e /usr/lib/x86_64-linux-gnu/libudev.so.1 ] || need+=(libudev1)
if [ "${#need[@]}" -gt 0 ]; then
  log "installing ${need[*]}"
  if ! { apt-get install -y -q "${need[@]}" >&2 || { apt-get update -q >&2 && apt-get install -y -q "${need[@]}" >&2; }; }; then
    log "error: cannot install ${need[*]} with apt-get (run as root, or install them yourself)"
    exit 1
  fi
fi

module=$(find "$cache/wheel" -name 'pyrealsense2.cpython-311-x86_64-linux-gnu.so' 2>/dev/null | head -n1 || true)
if [ -z "$module" ]; then
  pip=$(command -v pip3 || command -v pip || true)
  if [ -z "$pip" ]; then
    log "error: neither pip3 nor pip found; install python3-pip, or download pyrealsense2==$version (cp311 manylinux x86_64) and unzip it into $cache/wheel"
    exit 1
  fi
  log "downloading pyrealsense2==$version (cp311, manylinux x86_64) from PyPI into $cache"
  rm -rf "$cache/dl" && mkdir -p "$cache/dl"
  if ! "$pip" download --no-deps --only-binary=:all: --python-version 311 --implementation cp \
      --abi cp311 --platform manylinux1_x86_64 --dest "$cache/dl" "pyrealsense2==$version" >&2; then
    log "error: pip could not download pyrealsense2==$version from PyPI (no network or no such"
    log "       version); put the wheel into $cache/dl yourself and run this script again"
    exit 1
  fi
  whl=$(find "$cache/dl" -name 'pyrealsense2-*.whl' | head -n1)
  [ -n "$whl" ] || { log "error: no wheel in $cache/dl after pip download"; exit 1; }
  python3 -c 'import sys, zipfile; zipfile.ZipFile(sys.argv[1]).extractall(sys.argv[2])' "$whl" "$cache/wheel"
  module=$(find "$cache/wheel" -name 'pyrealsense2.cpython-311-x86_64-linux-gnu.so' | head -n1)
  [ -n "$module" ] || { log "error: $whl holds no pyrealsense2.cpython-311-x86_64-linux-gnu.so"; exit 1; }
fi

if command -v nm >/dev/null && ! nm -D --defined-only "$module" | grep ' rs2_get_api_version$' >/dev/null; then
  log "error: $module does not export the librealsense2 C API (rs2_get_api_version)"
  exit 1
fi

# The module leaves Python's C API (Py*) unresolved. With libpython3.11 and patchelf present, a
# copy of it is made to load libpython itself, so programs need no LD_PRELOAD; otherwise they
# must run with LD_PRELOAD=libpython3.11.so.1.0.
pyso=$(ldconfig -p 2>/dev/null | sed -n 's/.*\(libpython3\.11\.so\.1\.0\) .*=> .*/\1/p' | head -n1 || true)
if [ -z "$pyso" ] && command -v apt-get >/dev/null; then
  apt-get install -y -q libpython3.11 >&2 || log "warning: cannot install libpython3.11"
  pyso=$(ldconfig -p 2>/dev/null | sed -n 's/.*\(libpython3\.11\.so\.1\.0\) .*=> .*/\1/p' | head -n1 || true)
fi
if ! command -v patchelf >/dev/null && command -v apt-get >/dev/null; then
  apt-get install -y -q patchelf >&2 || log "warning: cannot install patchelf"
fi
target="$module"
preload=""
if [ -n "$pyso" ] && command -v patchelf >/dev/null; then
  target="$cache/lib/librealsense2-wheel.so"
  if [ ! -e "$target" ]; then
    cp "$module" "$target.tmp"
    patchelf --add-needed "$pyso" "$target.tmp"
    mv "$target.tmp" "$target"
  fi
else
  preload="${pyso:-libpython3.11.so.1.0}"
  log "note: run programs with LD_PRELOAD=$preload (libpython3.11 or patchelf missing)"
fi
soname=$(readelf -d "$target" 2>/dev/null | sed -n 's/.*(SONAME).*\[\(.*\)\]/\1/p' || true)
ln -sfn "$target" "$cache/lib/librealsense2.so"
[ -z "$soname" ] || ln -sfn "$target" "$cache/lib/$soname"
ver=$(find "$cache/wheel" -maxdepth 1 -name 'pyrealsense2-*.dist-info' | sed -n 's/.*pyrealsense2-\(.*\)\.dist-info/\1/p' | head -n1)
cat > "$cache/pkgconfig/realsense2.pc" <<PC
prefix=$cache
libdir=\${prefix}/lib
includedir=\${prefix}/include
Name: realsense2
Description: librealsense2 C API, exported by the pyrealsense2 PyPI wheel (see sixdope .ci/realsense-lib.sh)
Version: ${ver:-2.56.5}
Libs: -L\${libdir} -lrealsense2
Cflags: -I\${includedir}
PC

log "librealsense2 ${ver:-?} ready in $cache"
echo "export PKG_CONFIG_PATH=\"$cache/pkgconfig\${PKG_CONFIG_PATH:+:\$PKG_CONFIG_PATH}\""
echo "export LD_LIBRARY_PATH=\"$cache/lib\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}\""
[ -z "$preload" ] || echo "export LD_PRELOAD=\"$preload\""
