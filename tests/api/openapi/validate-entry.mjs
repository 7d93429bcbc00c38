// Validates an OpenAPI document (a JSON file) with
// @seriousme/openapi-schema-validator: the official OpenAPI JSON Schema of
// the document's version plus the resolution of every $ref.  Prints
// {"valid": true, "version": "3.1"} or {"valid": false, "errors": [...]}
// and exits 0 only when valid.
import { readFileSync } from "node:fs";
import { Validator } from "@seriousme/openapi-schema-validator";

async function main() {
    const doc = JSON.parse(readFileSync(process.argv[2], "utf8"));
    const validator = new Validator();
    const res = await validator.validate(doc);
    const out = { valid: res.valid, version: validator.version };
    if (!res.valid) out.errors = res.errors;
    console.log(JSON.stringify(out, null, 1));
    process.exit(res.valid ? 0 : 1);
}
main();
