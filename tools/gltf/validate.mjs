// Validate one glTF binary (.glb) or .gltf file with the Khronos glTF validator and print
// its JSON report on stdout. Usage: node tools/gltf/validate.mjs FILE [--max-issues N]
// Exit status: 0 when the report has no errors, 1 when it has, 2 on a usage or read error.
import { readFile } from "node:fs/promises";
import path from "node:path";
import validator from "gltf-validator";

const args = process.argv.slice(2);
if (args.length < 1) {
  console.error("usage: node validate.mjs FILE [--max-issues N]");
  process.exit(2);
}
const file = args[0];
const mi = args.indexOf("--max-issues");
const maxIssues = mi >= 0 ? Number(args[mi + 1]) : 100;

let bytes;
try {
  bytes = new Uint8Array(await readFile(file));
} catch (err) {
  console.error(`cannot read ${file}: ${err.message}`);
  process.exit(2);
}
const dir = path.dirname(file);
const report = await validator.validateBytes(bytes, {
  uri: path.basename(file),
  maxIssues,
  externalResourceFunction: (uri) =>
    readFile(path.resolve(dir, decodeURIComponent(uri))).then((b) => new Uint8Array(b)),
});
process.stdout.write(JSON.stringify(report, null, 1) + "\n");
process.exit(report.issues.numErrors > 0 ? 1 : 0);
