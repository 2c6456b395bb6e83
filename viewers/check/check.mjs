// Open a recording the way Foxglove Studio (and its fork Lichtblick) does, with their own code.
//
//   node check.mjs RUN.mcap      -> one JSON report on stdout; exit 0 if every channel opens
//
// The channel parser (parseChannel, which calls parseJsonSchema for JSON channels) is not
// published as a package of its own: it ships inside the web bundle of @foxglove/studio-base.
// This script cuts those two modules out of the installed bundle and runs them unchanged in a
// sandbox, on every channel of the file read with the @mcap/core reader (zstd and lz4 chunks
// through @mcap/support). For each channel it reports what Studio would: the error that drops
// the channel ("Error in topic ..."), or the datatypes it derived; then it deserializes every
// message with the channel's deserializer and checks that each top-level field is one the
// datatypes declare (what the plot and message-path panels can address).

import { readdirSync, readFileSync, statSync } from "node:fs";
import { open } from "node:fs/promises";
import { createRequire } from "node:module";
import { dirname, join } from "node:path";
import vm from "node:vm";

import { McapIndexedReader } from "@mcap/core";
import { FileHandleReadable } from "@mcap/nodejs";
import { loadDecompressHandlers } from "@mcap/support";

const require = createRequire(import.meta.url);
const MODULES = ["parseJsonSchema.ts", "parseChannel.ts"];

function studioParser() {
  const pkg = dirname(require.resolve("@foxglove/studio-base/package.json"));
  const assets = join(pkg, "assets");
  const marker = `CONCATENATED MODULE: ../mcap-support/src/${MODULES[0]}`;
  const bundle = readdirSync(assets)
    .filter((f) => f.endsWith(".js"))
    .map((f) => join(assets, f))
    .sort((a, b) => statSync(a).size - statSync(b).size)
    .map((f) => readFileSync(f, "utf8"))
    .find((text) => text.includes(marker));
  if (bundle === undefined) {
    throw new Error(`no ${MODULES[0]} in ${assets}`);
  }
  const source = MODULES.map((name) => moduleText(bundle, name)).join("\n");
  const sandbox = {
    base64: require("@protobufjs/base64"),
    TextDecoder,
    Uint8Array,
  };
  vm.createContext(sandbox);
  vm.runInContext(`${source}\nthis.parseChannel = parseChannel;`, sandbox);
  return sandbox.parseChannel;
}

function moduleText(bundle, name) {
  const start = bundle.indexOf(`CONCATENATED MODULE: ../mcap-support/src/${name}`);
  if (start < 0) {
    throw new Error(`no ${name} in the studio-base bundle`);
  }
  const body = bundle.indexOf("\n", start) + 1;
  const ends = ["\n;// CONCATENATED MODULE:", "\n// EXTERNAL MODULE:"]
    .map((m) => bundle.indexOf(m, body))
    .filter((i) => i >= 0);
  return bundle.slice(body, Math.min(...ends));
}

function declared(datatypes, typeName) {
  const def = datatypes.get(typeName);
  return new Set((def?.definitions ?? []).filter((f) => !f.isConstant).map((f) => f.name));
}

async function main(path) {
  const parseChannel = studioParser();
  const handle = await open(path, "r");
  try {
    const reader = await McapIndexedReader.Initialize({
      readable: new FileHandleReadable(handle),
      decompressHandlers: await loadDecompressHandlers(),
    });
    const channels = new Map();
    for (const [id, ch] of reader.channelsById) {
      const schema = reader.schemasById.get(ch.schemaId);
      const entry = {
        topic: ch.topic,
        schema: schema?.name ?? null,
        ok: false,
        error: null,
        fields: [],
        messages: 0,
        undeclared: {},
        failed: 0,
      };
      try {
        const parsed = parseChannel({
          messageEncoding: ch.messageEncoding,
          schema: schema && { name: schema.name, encoding: schema.encoding, data: schema.data },
        });
        entry.ok = true;
        entry.parsed = parsed;
        entry.fields = [...declared(parsed.datatypes, schema?.name ?? "")].sort();
      } catch (err) {
        entry.error = String(err?.message ?? err);
      }
      channels.set(id, entry);
    }
    for await (const m of reader.readMessages()) {
      const entry = channels.get(m.channelId);
      entry.messages += 1;
      if (!entry.ok) continue;
      let value;
      try {
        value = entry.parsed.deserialize(m.data);
      } catch {
        entry.failed += 1;
        continue;
      }
      const known = new Set(entry.fields);
      for (const key of Object.keys(value ?? {})) {
        if (!known.has(key)) entry.undeclared[key] = (entry.undeclared[key] ?? 0) + 1;
      }
    }
    const report = [...channels.values()].map(({ parsed, ...rest }) => rest);
    process.stdout.write(`${JSON.stringify({ file: path, channels: report }, null, 1)}\n`);
    const bad = report.filter(
      (c) => !c.ok || c.failed > 0 || Object.keys(c.undeclared).length > 0,
    );
    return bad.length === 0 ? 0 : 1;
  } finally {
    await handle.close();
  }
}

if (process.argv.length !== 3) {
  process.stderr.write("usage: node check.mjs RUN.mcap\n");
  process.exit(2);
}
main(process.argv[2]).then(
  (code) => process.exit(code),
  (err) => {
    process.stderr.write(`check.mjs: ${err?.message ?? err}\n`);
    process.exit(2);
  },
);
