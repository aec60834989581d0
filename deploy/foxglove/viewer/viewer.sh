#!/usr/bin/env bash
# The optional offline viewer: the programs' live view opened in a Foxglove-compatible viewer
# served locally. Foxglove Studio's app as a library (the npm package @foxglove/studio-base,
# MPL-2.0, a prebuilt bundle) with React 17, pinned by version and checksum; index.html beside
# this script renders it with the shipped layout (../teleop-layout.json) against a live view.
#
#   viewer.sh fetch        the pinned packages into the cache (once; idempotent)
#   viewer.sh prepare DIR  a folder to serve over HTTP: index.html, the layout, React, and the
#                          bundle (linked from the cache)
#
# The cache is $TELEOP_VIEWER_CACHE, else ${XDG_CACHE_HOME:-$HOME/.cache}/teleop-viewer.
# Exit status 3: the packages are not in the cache (run `viewer.sh fetch`, or .ci/setup).
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
cache=${TELEOP_VIEWER_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/teleop-viewer}

# name, version, sha256 of the registry's tarball.
packages=(
  "@foxglove/studio-base 1.48.0 2878122698e967c8e6abc2c8aca1a1005e5cd92ecd06d79bd451ab6e311e7df0"
  "react 17.0.2 e2901c777fd5a469bef952d1fc7bcafead65a7b66ef4dbb295d2a7116a6dc66d"
  "react-dom 17.0.2 bec64d076c2425e76fbe01235b53fac5a7e58a8487a126b1cb831087e7d6ba98"
)

# The folder a package is unpacked in: cache/<name without scope>-<version>/package.
unpacked() { echo "$cache/${1##*/}-$2/package"; }

fetch() {
  command -v npm >/dev/null || { echo "viewer: npm is required (.ci/setup installs it)" >&2; exit 1; }
  mkdir -p "$cache"
  local name version sum dir tmp tgz
  for p in "${packages[@]}"; do
    read -r name version sum <<<"$p"
    dir=$(unpacked "$name" "$version")
    if [ -f "$dir/package.json" ]; then continue; fi
    echo "viewer: fetching $name@$version"
    tmp=$(mktemp -d "$cache/.fetch.XXXXXX")
    # shellcheck disable=SC2064
    trap "rm -rf '$tmp'" EXIT
    (cd "$tmp" && npm pack --silent "$name@$version" >/dev/null)
    tgz=$(ls "$tmp"/*.tgz)
    if ! echo "$sum  $tgz" | sha256sum --check --status; then
      echo "viewer: $name@$version: the tarball's checksum is not the pinned one" >&2
      exit 1
    fi
    mkdir "$tmp/x"
    tar -xzf "$tgz" -C "$tmp/x"
    # Whole or not at all: an interrupted fetch leaves no half-unpacked package behind.
    rm -rf "${dir%/package}"
    mv "$tmp/x" "${dir%/package}"
    rm -rf "$tmp"
    trap - EXIT
  done
}

prepare() {
  local out=${1:?usage: viewer.sh prepare DIR}
  local base react react_dom
  base=$(unpacked @foxglove/studio-base 1.48.0)
  react=$(unpacked react 17.0.2)
  react_dom=$(unpacked react-dom 17.0.2)
  for d in "$base" "$react" "$react_dom"; do
    if [ ! -f "$d/package.json" ]; then
      echo "viewer: $d is missing (run: $0 fetch)" >&2
      exit 3
    fi
  done
  mkdir -p "$out"
  # The bundle, its chunks, fonts and WebAssembly: linked, not copied, and not patched. The
  # bundle offers the protocol's older subprotocol name (foxglove.websocket.v1), which the
  # live view accepts beside the current one (lab/src/live_view/server.rs).
  rm -f "$out/index.js"
  for f in "$base"/assets/*; do
    ln -sfn "$f" "$out/$(basename "$f")"
  done
  ln -sfn "$react/umd/react.production.min.js" "$out/react.production.min.js"
  ln -sfn "$react_dom/umd/react-dom.production.min.js" "$out/react-dom.production.min.js"
  cp -f "$here/index.html" "$out/index.html"
  cp -f "$here/../teleop-layout.json" "$out/layout.json"
}

case "${1:-}" in
  fetch) fetch ;;
  prepare) shift; prepare "$@" ;;
  *) echo "usage: $0 fetch | prepare DIR" >&2; exit 2 ;;
esac
