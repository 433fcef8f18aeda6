#!/usr/bin/env bash
# Installs the pmtemp C client library: the stripped shared library with its SONAME
# links, the header and a pkg-config file.
#
#   scripts/install-client.sh [PREFIX]          (default /usr/local; DESTDIR is honoured)
#
# Builds `cargo build --release -p pmtemp-client` first unless PMTEMP_CLIENT_LIB names an
# already built libpmtemp_client.so. LIBDIR defaults to PREFIX/lib. Afterwards:
#   cc app.c $(pkg-config --cflags --libs pmtemp_client)
# (with PKG_CONFIG_PATH=PREFIX/lib/pkgconfig for a prefix pkg-config does not search).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
prefix="${1:-/usr/local}"
libdir="${LIBDIR:-$prefix/lib}"
includedir="$prefix/include"
dest="${DESTDIR:-}"

version="$(sed -n 's/^version = "\(.*\)"/\1/p' "$root/Cargo.toml" | head -n1)"
abi="$(sed -n 's/^const ABI_VERSION: u32 = \([0-9]*\);/\1/p' "$root/client/build.rs")"
[[ -n "$version" && -n "$abi" ]] || { echo "cannot read version/ABI" >&2; exit 1; }

lib="${PMTEMP_CLIENT_LIB:-}"
if [[ -z "$lib" ]]; then
    (cd "$root" && cargo build --release -p pmtemp-client)
    lib="${CARGO_TARGET_DIR:-$root/target}/release/libpmtemp_client.so"
fi
[[ -f "$lib" ]] || { echo "no library at $lib" >&2; exit 1; }

install -d "$dest$libdir" "$dest$libdir/pkgconfig" "$dest$includedir"
file="libpmtemp_client.so.$version"
install -m 0755 "$lib" "$dest$libdir/$file"
# The release build keeps line tables for backtraces; an installed library does not
# need them (measured: 12.2 MB built, 2.2 MB stripped).
if command -v strip >/dev/null; then
    strip --strip-unneeded "$dest$libdir/$file"
else
    echo "note: no strip on PATH, installed unstripped" >&2
fi
ln -sfn "$file" "$dest$libdir/libpmtemp_client.so.$abi"
ln -sfn "libpmtemp_client.so.$abi" "$dest$libdir/libpmtemp_client.so"
install -m 0644 "$root/client/include/pmtemp_client.h" "$dest$includedir/pmtemp_client.h"
sed -e "s|@PREFIX@|$prefix|" -e "s|@LIBDIR@|$libdir|" -e "s|@INCLUDEDIR@|$includedir|" \
    -e "s|@VERSION@|$version|" "$root/client/pmtemp_client.pc.in" \
    > "$dest$libdir/pkgconfig/pmtemp_client.pc"
echo "installed $dest$libdir/$file (SONAME libpmtemp_client.so.$abi), header and pkg-config file"
