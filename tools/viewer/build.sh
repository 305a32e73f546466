#!/bin/sh
# Rebuild src/opticap/data/viewer/vendor/three-bundle.min.js (three.js + OrbitControls,
# a minified IIFE) and copy three's LICENSE next to it.
#
#   cd tools/viewer && sh build.sh
#
# Versions are pinned exactly in package.json and package-lock.json; `npm ci`
# installs exactly those. Needs node >= 18 and the npm registry (or a cache).
set -eu
here=$(cd "$(dirname "$0")" && pwd)
out="$here/../../src/opticap/data/viewer/vendor"
cd "$here"
if [ ! -x node_modules/.bin/esbuild ] || [ ! -d node_modules/three ]; then
    npm ci --no-audit --no-fund
fi
version=$(node -p 'require("./node_modules/three/package.json").version')
mkdir -p "$out"
node_modules/.bin/esbuild entry.js \
    --bundle \
    --format=iife \
    --global-name=OPTICAP_THREE \
    --minify \
    --target=es2020 \
    --legal-comments=none \
    --banner:js="/* three.js ${version} (MIT, see three-LICENSE.txt) and OrbitControls; bundled for opticap by tools/viewer/build.sh */" \
    --outfile="$out/three-bundle.min.js"
cp node_modules/three/LICENSE "$out/three-LICENSE.txt"
printf '%s\n' "$version" > "$out/three-VERSION.txt"
ls -l "$out"
