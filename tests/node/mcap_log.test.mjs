// Reads a training log with the TypeScript MCAP library Foxglove and Lichtblick use
// (@mcap/core, zstd through @mcap/support), decodes every message of every channel with the
// protobuf FileDescriptorSet stored as its schema, and checks counts, stamps, joint names, the
// packed per-episode steps, and the world poses composed from the parent-relative transforms
// against what the reacher's MJCF fixes; and the scene of an arm with meshes (the gripper test
// arm), whose meshes are triangle-list primitives.
import { test } from "node:test";
import assert from "node:assert/strict";
import { execFileSync } from "node:child_process";
import { open, readFile } from "node:fs/promises";
import { dirname, join } from "node:path";
import { fileURLToPath } from "node:url";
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
  // One /rl/step message per logged episode (every one at --log-every 1).
  assert.equal(counts.get("/rl/step"), summary.rollouts);
  assert.equal(counts.get("/train/iteration"), summary.iterations);
  // One transform message per step plus one at each reset.
  assert.equal(counts.get("/sim/transforms"), summary.env_steps + summary.rollouts);

  // Joint states: at every 2nd step of an episode and at its last (--log-joints-every 2, the
  // default), the MJCF's joints by name.
  const lengths = byTopic.get("/rl/episode").map((e) => Number(e.obj.length));
  assert.equal(lengths.reduce((a, b) => a + b, 0), summary.env_steps);
  assert.equal(counts.get("/sim/joints"), lengths.reduce((n, len) => n + Math.ceil(len / 2), 0));
  for (const { obj } of byTopic.get("/sim/joints")) {
    assert.deepEqual(obj.joints.map((j) => j.name), ["joint0", "joint1", "target_x", "target_y"]);
    assert.ok(obj.joints.every((j) => Number.isFinite(j.position) && Number.isFinite(j.velocity)));
  }

  // Episodes: indices 0.., lengths summing to the steps, finite returns.
  const episodes = byTopic.get("/rl/episode").map((e) => e.obj);
  assert.deepEqual(episodes.map((e) => e.episode), [...Array(summary.rollouts).keys()]);
  assert.equal(episodes.reduce((s, e) => s + e.length, 0), summary.env_steps);
  assert.ok(episodes.every((e) => Number.isFinite(e.episode_return)));

  // Steps: one packed message per episode, stamped at its last step (start + length·dt),
  // with every step's action and reward.
  const steps = byTopic.get("/rl/step");
  const episodeLength = new Map(episodes.map((e) => [e.episode, e.length]));
  assert.equal(steps.reduce((n, s) => n + s.obj.length, 0), summary.env_steps);
  for (const { obj } of steps) {
    assert.equal(obj.length, episodeLength.get(obj.episode));
    assert.equal(obj.dt_ns, Number(DT_NS));
    assert.equal(obj.actions.length, obj.length * obj.action_dim);
    assert.equal(obj.rewards.length, obj.length);
    assert.equal(obj.observations.length, 0, "observations are left out by default");
  }
  assert.equal(steps[0].time, BigInt(steps[0].obj.length) * DT_NS);

  // Transforms are relative to the parent body (models/reacher.xml): body0 hangs from the
  // world at (0, 0, 0.01) and turns about z only, body1 sits 0.1 m along body0's x, the
  // fingertip 0.11 m along body1's (fixed: sent once per episode), the target on the world.
  const parents = { body0: "world", body1: "body0", fingertip: "body1", target: "world" };
  const latest = new Map();
  let tipSent = 0;
  const rotate = (q, v) => {
    // v + 2w(u × v) + 2u × (u × v)
    const u = [q.x, q.y, q.z];
    const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    const uv = cross(u, v);
    const uuv = cross(u, uv);
    return [0, 1, 2].map((i) => v[i] + 2 * (q.w * uv[i] + uuv[i]));
  };
  const mul = (a, b) => ({
    w: a.w * b.w - a.x * b.x - a.y * b.y - a.z * b.z,
    x: a.w * b.x + a.x * b.w + a.y * b.z - a.z * b.y,
    y: a.w * b.y - a.x * b.z + a.y * b.w + a.z * b.x,
    z: a.w * b.z + a.x * b.y - a.y * b.x + a.z * b.w,
  });
  const world = (frame) => {
    if (frame === "world") return { p: [0, 0, 0], q: { w: 1, x: 0, y: 0, z: 0 } };
    const tf = latest.get(frame);
    assert.ok(tf, `frame ${frame} placed`);
    const up = world(tf.parent_frame_id);
    const t = rotate(up.q, [tf.translation.x, tf.translation.y, tf.translation.z]);
    return { p: [0, 1, 2].map((i) => up.p[i] + t[i]), q: mul(up.q, tf.rotation) };
  };
  for (const { obj } of byTopic.get("/sim/transforms")) {
    for (const tf of obj.transforms) {
      assert.equal(tf.parent_frame_id, parents[tf.child_frame_id], tf.child_frame_id);
      latest.set(tf.child_frame_id, tf);
      if (tf.child_frame_id === "fingertip") {
        tipSent += 1;
        assert.ok(Math.abs(tf.translation.x - 0.11) < 1e-6 && Math.abs(tf.translation.y) < 1e-6);
      }
      if (tf.child_frame_id === "body1") {
        assert.ok(Math.abs(tf.translation.x - 0.1) < 1e-6 && Math.abs(tf.translation.y) < 1e-6);
      }
    }
    const [b0, b1, tip] = ["body0", "body1", "fingertip"].map(world);
    assert.deepEqual([b0.p[0], b0.p[1]], [0, 0]);
    assert.ok(Math.abs(b0.p[2] - 0.01) < 1e-6);
    assert.deepEqual([b0.q.x, b0.q.y], [0, 0]);
    const q = b0.q;
    assert.ok(Math.abs(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w - 1) < 1e-5);
    const dist = (a, b) => Math.hypot(a.p[0] - b.p[0], a.p[1] - b.p[1]);
    assert.ok(Math.abs(dist(b0, b1) - 0.1) < 1e-5, `body0-body1 ${dist(b0, b1)}`);
    assert.ok(Math.abs(dist(b1, tip) - 0.11) < 1e-5, `body1-fingertip ${dist(b1, tip)}`);
  }
  assert.equal(tipSent, summary.rollouts, "the fixed fingertip is sent once per episode");

  // The configuration metadata record.
  const meta = [];
  for await (const record of reader.readMetadata({ name: "config" })) meta.push(record);
  assert.equal(meta.length, 1);
  assert.equal(meta[0].metadata.get("env"), "reacher");
  assert.equal(meta[0].metadata.get("seed"), "3");
});

test("a mesh arm's scene decodes with its meshes as triangle lists", async (t) => {
  const { dir, cleanup } = tempDir("mesh");
  t.after(cleanup);
  const run = join(dir, "run");
  const model = join(dirname(fileURLToPath(import.meta.url)), "..", "..", "models", "arms", "gripper_arm.xml");
  execFileSync(
    offbpgBin(),
    ["train", "--env", "reach", "--model", model, "--tip-site", "grip_site", "--budget", "10",
      "--eval-episodes", "2", "--threshold", "0", "--log-every", "1", "--threads", "1", "--out", run, "-q"],
    { stdio: ["ignore", "ignore", "inherit"] },
  );
  const { fh, readable } = await fileReadable(join(run, "episodes.mcap"));
  t.after(() => fh.close());
  const reader = await McapIndexedReader.Initialize({
    readable,
    decompressHandlers: await loadDecompressHandlers(),
  });
  const [id, channel] = [...reader.channelsById].find(([, c]) => c.topic === "/sim/scene");
  const schema = reader.schemasById.get(channel.schemaId);
  assert.equal(schema.name, "foxglove.SceneUpdate");
  const type = protobufFromBinaryDescriptor(schema.data).lookupType(schema.name);
  const scenes = [];
  for await (const m of reader.readMessages({ topics: ["/sim/scene"] })) {
    assert.equal(m.channelId, id);
    scenes.push(type.toObject(type.decode(m.data), { longs: Number, defaults: true }));
  }
  assert.equal(scenes.length, 1, "the scene once per log");
  const meshes = scenes[0].entities.filter((e) => e.triangles.length > 0);
  assert.deepEqual(meshes.map((e) => e.id).sort(), ["base/visual/base_mesh", "hand/visual/palm_mesh"]);
  // models/arms/meshes: the base an eight-sided frustum (32 triangles), the palm a wedge (12).
  const faces = { base: 32, palm: 12 };
  for (const e of meshes) {
    const tag = Object.fromEntries(e.metadata.map((kv) => [kv.key, kv.value]));
    assert.equal(tag.role, "visual");
    assert.equal(tag.group, "2");
    assert.equal(e.frame_id, e.id.split("/")[0]);
    assert.ok(e.frame_locked);
    const [tri] = e.triangles;
    assert.equal(tri.indices.length, 3 * faces[tag.mesh], tag.mesh);
    assert.ok(tri.indices.every((i) => i < tri.points.length), tag.mesh);
    assert.ok(tri.points.every((p) => [p.x, p.y, p.z].every((x) => Number.isFinite(x) && Math.abs(x) < 0.2)));
    assert.ok(tri.color.a > 0);
    const q = tri.pose.orientation;
    assert.ok(Math.abs(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w - 1) < 1e-9);
  }
});
