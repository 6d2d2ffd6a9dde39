// Reads a training log with the TypeScript MCAP library Foxglove and Lichtblick use
// (@mcap/core, zstd through @mcap/support), decodes every message of every channel with the
// protobuf FileDescriptorSet stored as its schema, and checks counts, stamps, joint names and
// a transform that the reacher's MJCF fixes.
import { test } from "node:test";
import assert from "node:assert/strict";
import { execFileSync } from "node:child_process";
import { open, readFile } from "node:fs/promises";
import { join } from "node:path";
import { McapIndexedReader } from "@mcap/core";
import { loadDecompressHandlers, protobufFromBinaryDescriptor } from "@mcap/support";
import { offbpgBin, tempDir } from "./common.mjs";

/** An @mcap/core readable over a file. */
async function fileReadable(path) {
  const fh = await open(path);
  const { size } = await fh.stat();
  return {
    fh,
    readable: {
      size: async () => BigInt(size),
      read: async (offset, length) => {
        const buf = new Uint8Array(Number(length));
        const { bytesRead } = await fh.read(buf, 0, buf.length, Number(offset));
        assert.equal(bytesRead, buf.length, `short read at ${offset}`);
        return buf;
      },
    },
  };
}

const DT_NS = 20_000_000n; // reacher: 2 physics steps of 10 ms

test("a reacher training log reads and decodes with @mcap/core", async (t) => {
  const { dir, cleanup } = tempDir("mcap");
  t.after(cleanup);
  const run = join(dir, "run");
  execFileSync(
    offbpgBin(),
    ["train", "--env", "reacher", "--budget", "20", "--seed", "3", "--log-every", "1", "--out", run, "-q"],
    { stdio: ["ignore", "ignore", "inherit"] },
  );
  const summary = JSON.parse(await readFile(join(run, "summary.json"), "utf8"));
  const { fh, readable } = await fileReadable(join(run, "episodes.mcap"));
  t.after(() => fh.close());
  const reader = await McapIndexedReader.Initialize({
    readable,
    decompressHandlers: await loadDecompressHandlers(),
  });

  // Every channel has a protobuf schema that protobufjs can load.
  const decoders = new Map();
  for (const [id, channel] of reader.channelsById) {
    const schema = reader.schemasById.get(channel.schemaId);
    assert.ok(schema, `${channel.topic} has no schema`);
    assert.equal(channel.messageEncoding, "protobuf", channel.topic);
    assert.equal(schema.encoding, "protobuf", channel.topic);
    const type = protobufFromBinaryDescriptor(schema.data).lookupType(schema.name);
    decoders.set(id, { topic: channel.topic, type });
  }
  const topics = [...decoders.values()].map((d) => d.topic).sort();
  for (const topic of ["/rl/episode", "/rl/step", "/sim/joints", "/sim/scene", "/sim/transforms", "/train/iteration"]) {
    assert.ok(topics.includes(topic), `no ${topic} in ${topics}`);
  }

  // Decode every message; count per topic; stamps never decrease.
  const counts = new Map();
  const byTopic = new Map();
  let last = 0n;
  for await (const m of reader.readMessages()) {
    const { topic, type } = decoders.get(m.channelId);
    const obj = type.toObject(type.decode(m.data), { longs: Number, defaults: true });
    assert.ok(m.logTime >= last, `log time went back at ${topic}`);
    assert.equal(m.publishTime, m.logTime);
    last = m.logTime;
    counts.set(topic, (counts.get(topic) ?? 0) + 1);
    if (!byTopic.has(topic)) byTopic.set(topic, []);
    byTopic.get(topic).push({ time: m.logTime, obj });
  }
  // The counts agree with the file's statistics and with the run's summary.json.
  for (const [id, n] of reader.statistics.channelMessageCounts) {
    assert.equal(counts.get(decoders.get(id).topic) ?? 0, Number(n), decoders.get(id).topic);
  }
  assert.equal(counts.get("/rl/episode"), summary.rollouts);
  assert.equal(counts.get("/rl/step"), summary.env_steps);
  assert.equal(counts.get("/train/iteration"), summary.iterations);
  // One transform message per step plus one at each reset.
  assert.equal(counts.get("/sim/transforms"), summary.env_steps + summary.rollouts);

  // Joint states: one per step, the MJCF's joints by name.
  assert.equal(counts.get("/sim/joints"), summary.env_steps);
  for (const { obj } of byTopic.get("/sim/joints")) {
    assert.deepEqual(obj.joints.map((j) => j.name), ["joint0", "joint1", "target_x", "target_y"]);
    assert.ok(obj.joints.every((j) => Number.isFinite(j.position) && Number.isFinite(j.velocity)));
  }

  // Episodes: indices 0.., lengths summing to the steps, finite returns.
  const episodes = byTopic.get("/rl/episode").map((e) => e.obj);
  assert.deepEqual(episodes.map((e) => e.episode), [...Array(summary.rollouts).keys()]);
  assert.equal(episodes.reduce((s, e) => s + e.length, 0), summary.env_steps);
  assert.ok(episodes.every((e) => Number.isFinite(e.episode_return)));

  // Sim-time stamps: step t of an episode is stamped start + (t + 1)·dt after its reset.
  const steps = byTopic.get("/rl/step");
  const resets = byTopic.get("/sim/transforms").filter((_, i, all) => i === 0 || all[i - 1].time < all[i].time);
  assert.ok(resets.length > 0);
  const first = steps.filter((s) => s.obj.episode === 0);
  first.forEach((s, t) => {
    assert.equal(s.obj.t, t);
    assert.equal(s.time, BigInt(t + 1) * DT_NS, `step ${t} stamp`);
  });

  // A known transform: body0 hangs from the world at (0, 0, 0.01) and turns about z only
  // (models/reacher.xml); body1 sits 0.1 m and the fingertip 0.11 m further along the arm.
  for (const { obj } of byTopic.get("/sim/transforms")) {
    const frames = new Map(obj.transforms.map((tf) => [tf.child_frame_id, tf]));
    const b0 = frames.get("body0");
    const b1 = frames.get("body1");
    const tip = frames.get("fingertip");
    assert.ok(b0 && b1 && tip, "body0, body1 and fingertip frames");
    assert.equal(b0.parent_frame_id, "world");
    assert.deepEqual([b0.translation.x, b0.translation.y], [0, 0]);
    assert.ok(Math.abs(b0.translation.z - 0.01) < 1e-6);
    assert.deepEqual([b0.rotation.x, b0.rotation.y], [0, 0]);
    const q = b0.rotation;
    assert.ok(Math.abs(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w - 1) < 1e-5);
    const dist = (a, b) => Math.hypot(a.translation.x - b.translation.x, a.translation.y - b.translation.y);
    assert.ok(Math.abs(dist(b0, b1) - 0.1) < 1e-5, `body0-body1 ${dist(b0, b1)}`);
    assert.ok(Math.abs(dist(b1, tip) - 0.11) < 1e-5, `body1-fingertip ${dist(b1, tip)}`);
  }

  // The configuration metadata record.
  const meta = [];
  for await (const record of reader.readMetadata({ name: "config" })) meta.push(record);
  assert.equal(meta.length, 1);
  assert.equal(meta[0].metadata.get("env"), "reacher");
  assert.equal(meta[0].metadata.get("seed"), "3");
});
