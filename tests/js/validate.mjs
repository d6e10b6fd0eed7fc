// Validates a glTF/GLB file with the Khronos validator; prints its JSON report.
import { readFile } from "node:fs/promises";
import validator from "gltf-validator";

const path = process.argv[2];
const data = new Uint8Array(await readFile(path));
const report = await validator.validateBytes(data, { uri: path, maxIssues: 100 });
console.log(JSON.stringify(report));
