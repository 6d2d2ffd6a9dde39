// Shared by the Node client tests: where the offbpg binary is, and a fresh temporary folder.
import { existsSync, mkdtempSync, rmSync } from "node:fs";
import { tmpdir } from "node:os";
import { dirname, join, resolve } from "node:path";
import { fileURLToPath } from "node:url";

const root = resolve(dirname(fileURLToPath(import.meta.url)), "..", "..");

/** The offbpg binary: $OFFBPG_BIN, else target/release/offbpg, else target/debug/offbpg. */
export function offbpgBin() {
  const candidates = [
    process.env.OFFBPG_BIN,
    join(root, "target", "release", "offbpg"),
    join(root, "target", "debug", "offbpg"),
  ].filter(Boolean);
  const found = candidates.find((p) => existsSync(p));
  if (!found) {
    throw new Error(
      `no offbpg binary (tried ${candidates.join(", ")}): run \`cargo build --release\` or set OFFBPG_BIN`,
    );
  }
  return found;
}

/** A fresh temporary folder, removed by the returned cleanup function. */
export function tempDir(name) {
  const dir = mkdtempSync(join(tmpdir(), `offbpg-node-${name}-`));
  return { dir, cleanup: () => rmSync(dir, { recursive: true, force: true }) };
}
