#!/usr/bin/env bash
# Vendor the three.js bundle that `scenic-usd view` inlines into its self-contained page.
#
#   tools/vendor_web.sh
#
# Fetches the pinned three.js from the npm registry with `npm pack`, checks the tarball against
# the registry's `dist.integrity` (sha512), bundles the parts of three's core that viewer.js
# uses, GLTFLoader and OrbitControls with the pinned esbuild into one minified classic script
# that sets `window.THREE_BUNDLE = {THREE, GLTFLoader, OrbitControls}`, and writes beside it three's
# licence and a VERSIONS.txt recording what was built from what. The outputs are committed: the
# package (and its users) never need node, npm or a network.
#
# Needs node and npm (20 or newer) and the npm registry. Bump THREE_VERSION / ESBUILD_VERSION
# here, re-run, and commit the three files in scenic_usd/export/web/vendor/.
set -euo pipefail

THREE_VERSION=0.187.0
ESBUILD_VERSION=0.28.2

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENDOR="$ROOT/scenic_usd/export/web/vendor"
WORK="$(mktemp -d)"
trap 'rm -rf "$WORK"' EXIT
cd "$WORK"

# 1. The tarball, and its integrity against what the registry publishes for that version.
expected="$(npm view "three@$THREE_VERSION" dist.integrity)"
tarball="$(npm pack --silent "three@$THREE_VERSION" | tail -n 1)"
actual="sha512-$(openssl dgst -sha512 -binary "$tarball" | base64 -w 0)"
if [[ "$actual" != "$expected" ]]; then
    echo "error: $tarball: integrity $actual does not match the registry's $expected" >&2
    exit 1
fi
mkdir -p node_modules/three
tar -xzf "$tarball" -C node_modules/three --strip-components=1

# 2. One classic script (an IIFE), minified. Only the parts of three's core the viewer uses are
#    kept: the names it reads as THREE.<name> in code (line comments aside; it reaches three
#    only that way), so esbuild drops the rest (the bundle is ~680 KB instead of ~820 KB with
#    `import * as THREE`). Make viewer.js use another class, re-run this script;
#    tests/test_viewer.py checks that the bundle exports every name viewer.js uses.
names="$(sed -e 's://.*$::' "$ROOT/scenic_usd/export/web/viewer.js" | grep -o 'THREE\.[A-Za-z_$][A-Za-z0-9_$]*' \
    | cut -c7- | sort -u | paste -sd, -)"
if [[ -z "$names" ]]; then
    echo "error: viewer.js uses nothing from THREE" >&2
    exit 1
fi
names="${names//,/, }"
cat > entry.js <<EOF
import { $names } from "three";
import { GLTFLoader } from "three/examples/jsm/loaders/GLTFLoader.js";
import { OrbitControls } from "three/examples/jsm/controls/OrbitControls.js";

window.THREE_BUNDLE = { THREE: { $names }, GLTFLoader, OrbitControls };
EOF
tmp_out="$VENDOR/.three.bundle.min.js.tmp"
mkdir -p "$VENDOR"
npx --yes "esbuild@$ESBUILD_VERSION" entry.js --bundle --minify --format=iife --target=es2020 \
    --legal-comments=eof --log-level=warning --outfile="$tmp_out"
mv -f "$tmp_out" "$VENDOR/three.bundle.min.js"

# 3. The licence and the record of what was built.
cp node_modules/three/LICENSE "$VENDOR/LICENSE.three.txt"
bundle_sha="$(openssl dgst -sha256 -r "$VENDOR/three.bundle.min.js" | cut -d' ' -f1)"
cat > "$VENDOR/VERSIONS.txt" <<EOF
three.bundle.min.js: window.THREE_BUNDLE = {THREE, GLTFLoader, OrbitControls}
THREE exports (the names viewer.js uses): $names
three@$THREE_VERSION (npm registry, $tarball)
  integrity $expected (checked)
  bundled: build/three.module.js (via "three"), examples/jsm/loaders/GLTFLoader.js, examples/jsm/controls/OrbitControls.js
  licence: LICENSE.three.txt (MIT)
esbuild@$ESBUILD_VERSION (npx): --bundle --minify --format=iife --target=es2020 --legal-comments=eof
bundle sha256 $bundle_sha, $(wc -c < "$VENDOR/three.bundle.min.js") bytes
built $(date -u +%Y-%m-%d) by tools/vendor_web.sh
EOF
echo "wrote $VENDOR/three.bundle.min.js ($(wc -c < "$VENDOR/three.bundle.min.js") bytes), LICENSE.three.txt, VERSIONS.txt"
