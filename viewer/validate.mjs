// node validate.mjs FILE.glb: the Khronos glTF-Validator's report as one JSON line; exit 1 on errors.
import { readFile } from 'node:fs/promises';
import validator from 'gltf-validator';

const path = process.argv[2];
const report = await validator.validateBytes(new Uint8Array(await readFile(path)), { maxIssues: 100 });
const { numErrors, numWarnings, numInfos, numHints, messages } = report.issues;
console.log(JSON.stringify({ numErrors, numWarnings, numInfos, numHints,
                             messages: messages.map((m) => `${m.severity} ${m.code} ${m.pointer ?? ''}: ${m.message}`) }));
process.exit(numErrors > 0 ? 1 : 0);
