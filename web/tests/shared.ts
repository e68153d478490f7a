/** Loading the files shared with the server (shared/ at the repository root). */
import { readdirSync, readFileSync } from "node:fs";
import { join } from "node:path";
import { fileURLToPath } from "node:url";

export const SHARED = fileURLToPath(new URL("../../shared/", import.meta.url));

export function readJson(...parts: string[]): unknown {
  return JSON.parse(readFileSync(join(SHARED, ...parts), "utf8"));
}

/** [file name, parsed content] of every .json file in a shared folder, sorted by name. */
export function jsonFiles(...parts: string[]): [string, unknown][] {
  const folder = join(SHARED, ...parts);
  return readdirSync(folder)
    .filter((name) => name.endsWith(".json"))
    .sort()
    .map((name) => [name, JSON.parse(readFileSync(join(folder, name), "utf8"))]);
}
