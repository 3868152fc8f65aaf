// Validate a glTF/GLB file with the Khronos validator; prints the issues report as JSON.
// usage: node validate_gltf.js <path to node_modules/gltf-validator> <file.glb>
const fs = require("fs");
const validator = require(process.argv[2]);
validator
  .validateBytes(new Uint8Array(fs.readFileSync(process.argv[3])), { maxIssues: 100 })
  .then((report) => console.log(JSON.stringify(report.issues)))
  .catch((err) => { console.error(String(err)); process.exit(1); });
