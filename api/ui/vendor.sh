#!/bin/sh
# Refreshes the committed front-end libraries in api/ui/vendor/ from the
# versions pinned in package-lock.json.  Only needed after changing a
# version: `make` and `make test` use the committed files and need neither
# npm nor the network.
#
#   sh api/ui/vendor.sh
set -e
cd "$(dirname "$0")"
npm ci --no-audit --no-fund
cp node_modules/uplot/dist/uPlot.iife.min.js vendor/uPlot.iife.min.js
cp node_modules/uplot/dist/uPlot.min.css vendor/uPlot.min.css
npx esbuild three-entry.js --bundle --minify --format=esm --legal-comments=eof \
    --outfile=vendor/three.min.js
for p in three uplot esbuild; do
    printf '%s %s\n' "$p" "$(node -p "require('./node_modules/$p/package.json').version")"
done >vendor/VERSIONS
cat vendor/VERSIONS
