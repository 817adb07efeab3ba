// Validate glTF / GLB files with the Khronos glTF validator; print one JSON report per file
// (a JSON array on stdout). Usage: node tools/gltf-validator/validate.js FILE.glb ...
const fs = require("fs");
const validator = require("gltf-validator");

async function main(files) {
  const reports = [];
  for (const f of files) {
    const report = await validator.validateBytes(new Uint8Array(fs.readFileSync(f)), { uri: f, maxIssues: 1000 });
    reports.push(report);
  }
  process.stdout.write(JSON.stringify(reports));
}

main(process.argv.slice(2)).catch((e) => { console.error(String(e)); process.exit(1); });
