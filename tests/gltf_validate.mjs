// Validate a glTF/GLB file with the Khronos glTF-Validator (npm package `gltf-validator`).
// Usage: node gltf_validate.mjs <dir holding node_modules/gltf-validator> <file>
// Prints the validator's JSON report on stdout; exit code 2 if the validator itself fails.
import { createRequire } from "node:module";
import { readFileSync } from "node:fs";
import { join } from "node:path";

const [moduleDir, file] = process.argv.slice(2);
const require = createRequire(join(moduleDir, "package.json"));
const validator = require("gltf-validator");
const data = new Uint8Array(readFileSync(file));
validator
  .validateBytes(data, { maxIssues: 200 })
  .then((report) => console.log(JSON.stringify(report)))
  .catch((err) => {
    console.error(String(err));
    process.exit(2);
  });
