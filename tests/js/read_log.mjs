// Reads an MCAP file the way Foxglove does: @mcap/core's indexed reader (zstd chunks through
// @foxglove/wasm-zstd) and each channel's protobuf schema (a FileDescriptorSet) through protobufjs'
// descriptor extension. Prints, as JSON: messages per topic, metadata record names, and every message
// of the topics named after the file (as plain objects, field names in lowerCamelCase).
//   node read_log.mjs FILE.mcap [TOPIC ...]
import { open } from "node:fs/promises";
import { McapIndexedReader } from "@mcap/core";
import zstd from "@foxglove/wasm-zstd";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";

await zstd.isLoaded;
const [path, ...dump] = process.argv.slice(2);
const fh = await open(path, "r");
const readable = {
  size: async () => BigInt((await fh.stat()).size),
  read: async (offset, length) => {
    const b = Buffer.alloc(Number(length));
    await fh.read(b, 0, Number(length), Number(offset));
    return new Uint8Array(b.buffer, b.byteOffset, b.byteLength);
  },
};
const reader = await McapIndexedReader.Initialize({
  readable,
  decompressHandlers: { zstd: (buf, size) => zstd.decompress(buf, Number(size)) },
});
const types = new Map();
for (const [id, ch] of reader.channelsById) {
  const schema = reader.schemasById.get(ch.schemaId);
  const root = protobuf.Root.fromDescriptor(descriptor.FileDescriptorSet.decode(schema.data));
  types.set(id, { topic: ch.topic, type: root.lookupType(schema.name) });
}
const counts = {};
const messages = {};
for await (const m of reader.readMessages()) {
  const { topic, type } = types.get(m.channelId);
  counts[topic] = (counts[topic] ?? 0) + 1;
  if (dump.includes(topic)) {
    const obj = type.toObject(type.decode(m.data), { defaults: false, enums: String, longs: Number, bytes: String });
    (messages[topic] ??= []).push({ logTime: Number(m.logTime), ...obj });
  }
}
const metadata = [...reader.metadataIndexes].map((x) => x.name);
console.log(JSON.stringify({ counts, metadata, messages }));
await fh.close();
