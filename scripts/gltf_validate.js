// Runs the Khronos glTF-Validator (tools/node_modules/gltf-validator, installed by
// scripts/setup) on one .glb/.gltf file and prints its report as JSON on stdout.
// External resources (a .gltf's sidecar .bin) are read from beside the file.
// Usage: node scripts/gltf_validate.js FILE [MAX_ISSUES]
"use strict";
const fs = require("fs");
const path = require("path");
const validator = require(path.join(__dirname, "..", "tools", "node_modules", "gltf-validator"));

const file = process.argv[2];
if (!file) {
  console.error("usage: node scripts/gltf_validate.js FILE [MAX_ISSUES]");
  process.exit(2);
}
const full = path.resolve(file);
let bytes;
try {
  bytes = fs.readFileSync(full);
} catch (e) {
  console.error(`${file}: ${e.message}`);
  process.exit(2);
}
validator
  .validateBytes(new Uint8Array(bytes), {
    uri: path.basename(full),
    maxIssues: Number(process.argv[3] || 100),
    externalResourceFunction: (uri) =>
      new Promise((resolve, reject) => {
        fs.readFile(path.resolve(path.dirname(full), decodeURIComponent(uri)), (err, data) =>
          err ? reject(err.toString()) : resolve(new Uint8Array(data))
        );
      }),
  })
  .then(
    (report) => console.log(JSON.stringify(report, null, 2)),
    (err) => {
      console.error(`${file}: the validator could not read it: ${err}`);
      process.exit(1);
    }
  );
