// Validate one .glb / .gltf file with the Khronos glTF validator (npm "gltf-validator") and
// print its report as JSON. Usage: node validate_gltf.js FILE   (NODE_PATH names node_modules)
const fs = require("fs");
const path = require("path");
const validator = require("gltf-validator");

const file = process.argv[2];
const bytes = new Uint8Array(fs.readFileSync(file));
validator
  .validateBytes(bytes, {
    uri: path.basename(file),
    maxIssues: 200,
    externalResourceFunction: (uri) => Promise.reject(new Error(`external resource ${uri}`)),
  })
  .then((report) => process.stdout.write(JSON.stringify(report)))
  .catch((err) => {
    process.stderr.write(String(err) + "\n");
    process.exit(1);
  });
