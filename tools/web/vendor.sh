#!/usr/bin/env bash
# Reproduces service/web/vendor/three/ from the npm registry: three at a pinned version,
# its tarball checked against the registry's recorded sha512 integrity, and only the files
# the web app imports (the core build and the examples/jsm add-ons with their imports).
# Then writes service/web/vendor/SHA256SUMS, which tests/service/test_web_vendor.py checks.
#   bash tools/web/vendor.sh          # fetch, check, copy, write the sums
set -euo pipefail
cd "$(dirname "$0")/../.."

VERSION=0.187.0
INTEGRITY="sha512-Qiu7R+Cmh8CstZsY1uJOSWnVlfo7ZtNLV7mF8Jltk3LB3AtDu9cRZlcnRKkAk8Y4z6KKw35z7Y7Urd7jWY8etA=="
FILES=(
    LICENSE
    build/three.module.js
    build/three.core.js
    examples/jsm/controls/OrbitControls.js
    examples/jsm/loaders/GLTFLoader.js
    examples/jsm/utils/BufferGeometryUtils.js
    examples/jsm/utils/SkeletonUtils.js
)

tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
(cd "$tmp" && npm pack --silent "three@$VERSION" >/dev/null)
tgz="$tmp/three-$VERSION.tgz"
got="sha512-$(openssl dgst -sha512 -binary "$tgz" | base64 -w0)"
if [ "$got" != "$INTEGRITY" ]; then
    echo "vendor: three-$VERSION.tgz integrity $got, expected $INTEGRITY" >&2
    exit 1
fi
tar xzf "$tgz" -C "$tmp"

dest=service/web/vendor/three
rm -rf "$dest"
for f in "${FILES[@]}"; do
    install -D -m 0644 "$tmp/package/$f" "$dest/$f"
done
(cd service/web/vendor && find three -type f | LC_ALL=C sort | xargs sha256sum > SHA256SUMS)
echo "vendor: three $VERSION -> $dest ($(wc -l < service/web/vendor/SHA256SUMS) files)"
