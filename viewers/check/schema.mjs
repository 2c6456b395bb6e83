// Print one of Foxglove's published JSON Schemas (@foxglove/schemas), e.g. "foxglove.Log".
//
//   node schema.mjs foxglove.Log   -> the schema as JSON on stdout; exit 2 if there is none

import { createRequire } from "node:module";

const require = createRequire(import.meta.url);
const schemas = require("@foxglove/schemas/jsonschema");
const name = process.argv[2] ?? "";
const found = Object.values(schemas).find((s) => s?.title === name);
if (found === undefined) {
  process.stderr.write(`schema.mjs: no published schema ${JSON.stringify(name)}\n`);
  process.exit(2);
}
process.stdout.write(`${JSON.stringify(found)}\n`);
