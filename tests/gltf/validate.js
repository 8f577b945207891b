// Khronos glTF-Validator on each file named: prints its JSON report; exit 1 when any has errors or warnings
const fs = require('fs');
const path = require('path');
const validator = require('gltf-validator');
(async () => {
  let bad = 0;
  for (const file of process.argv.slice(2)) {
    const data = new Uint8Array(fs.readFileSync(file));
    const report = await validator.validateBytes(data, {uri: path.basename(file), maxIssues: 100});
    console.log(JSON.stringify({file, numErrors: report.issues.numErrors, numWarnings: report.issues.numWarnings,
      numInfos: report.issues.numInfos, numHints: report.issues.numHints, messages: report.issues.messages}));
    if (report.issues.numErrors || report.issues.numWarnings) bad = 1;
  }
  process.exit(bad);
})();
