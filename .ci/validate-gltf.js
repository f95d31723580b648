// Validates glTF/GLB files with the Khronos glTF validator (npm `gltf-validator`); exits 1 on any error.
const validator = require('gltf-validator');
const fs = require('fs');
(async () => {
  let failed = false;
  for (const file of process.argv.slice(2)) {
    const report = await validator.validateBytes(new Uint8Array(fs.readFileSync(file)));
    const i = report.issues;
    console.log(`${file}: ${i.numErrors} errors, ${i.numWarnings} warnings, ${i.numInfos} infos`);
    for (const m of i.messages.filter((m) => m.severity === 0)) {
      console.log(`  ${m.code} ${m.pointer || ''}: ${m.message}`);
    }
    failed = failed || i.numErrors > 0;
  }
  process.exit(failed ? 1 : 0);
})();
