#!/bin/sh
# Refreshes vendor/validate.mjs, the OpenAPI validator tests/api/openapi.sh
# runs with node, and the official OpenAPI JSON Schemas it reads beside
# itself (vendor/schemas/), from the versions pinned in package-lock.json.  Only
# needed after changing a version: `make test` uses the committed bundle
# and needs neither npm nor the network.
#
#   sh tests/api/openapi/vendor.sh
set -e
cd "$(dirname "$0")"
npm ci --no-audit --no-fund
# ESM, so the validator finds its schemas beside the bundle (import.meta.url);
# a require() of its CommonJS dependencies goes through createRequire.
npx esbuild validate-entry.mjs --bundle --platform=node --format=esm --minify \
    --legal-comments=eof --outfile=vendor/validate.mjs \
    --banner:js="import { createRequire } from 'node:module'; const require = createRequire(import.meta.url);"
rm -rf vendor/schemas
cp -r node_modules/@seriousme/openapi-schema-validator/schemas vendor/schemas
cp node_modules/@seriousme/openapi-schema-validator/LICENSE.txt vendor/LICENSE-openapi-schema-validator.txt
for p in @seriousme/openapi-schema-validator ajv esbuild; do
    printf '%s %s\n' "$p" "$(node -p "require('./node_modules/$p/package.json').version")"
done >vendor/VERSIONS
cat vendor/VERSIONS
