// Connects @foxglove/ws-protocol's FoxgloveClient to `offbpg train --live` while the run trains,
// subscribes to /sim/transforms and /rl/episode and decodes what arrives with the schemas the
// server advertised.
//
// The server is the foxglove SDK's (Rust, 0.30), which negotiates the WebSocket subprotocol
// `foxglove.sdk.v1` (the same protocol as `foxglove.websocket.v1` under its new name).
// FoxgloveClient takes the WebSocket it talks through, and since @foxglove/ws-protocol 0.7.5
// leaves the subprotocol to that socket, so the `ws` socket here offers `foxglove.sdk.v1`.
import { test } from "node:test";
import assert from "node:assert/strict";
import { spawn } from "node:child_process";
import { createInterface } from "node:readline";
import { join } from "node:path";
import wsProtocol from "@foxglove/ws-protocol";
import { protobufFromBinaryDescriptor } from "@mcap/support";
import WebSocket from "ws";
import { offbpgBin, tempDir } from "./common.mjs";

const { FoxgloveClient } = wsProtocol;
const SUBPROTOCOL = "foxglove.sdk.v1";

/** Resolves with the ws:// address the run prints, rejects if it exits first. */
function liveAddress(child) {
  return new Promise((resolve, reject) => {
    const lines = createInterface({ input: child.stdout });
    lines.on("line", (line) => {
      const m = line.match(/live: serving (ws:\/\/\S+)/);
      if (m) resolve(m[1]);
    });
    child.on("exit", (code) => reject(new Error(`offbpg train exited (${code}) before serving`)));
  });
}

test("FoxgloveClient receives and decodes a run's topics while it trains", async (t) => {
  const { dir, cleanup } = tempDir("live");
  t.after(cleanup);
  const child = spawn(
    offbpgBin(),
    ["train", "--env", "reacher", "--budget", "100000", "--log-every", "1", "--seed", "1",
      "--out", join(dir, "run"), "--live", "127.0.0.1:0"],
    { stdio: ["ignore", "pipe", "inherit"] },
  );
  let exited = false;
  child.on("exit", () => { exited = true; });
  t.after(() => { if (!exited) child.kill("SIGKILL"); });
  const url = await liveAddress(child);

  const ws = new WebSocket(url, [SUBPROTOCOL]);
  const client = new FoxgloveClient({ ws });
  const decoders = new Map(); // subscription id -> { topic, type }
  const got = { "/sim/transforms": [], "/rl/episode": [] };
  let serverInfo;
  const done = new Promise((resolve, reject) => {
    client.on("error", reject);
    client.on("serverInfo", (info) => { serverInfo = info; });
    client.on("advertise", (channels) => {
      for (const ch of channels) {
        if (!(ch.topic in got)) continue;
        assert.equal(ch.encoding, "protobuf");
        assert.equal(ch.schemaEncoding, "protobuf");
        const type = protobufFromBinaryDescriptor(Buffer.from(ch.schema, "base64")).lookupType(ch.schemaName);
        decoders.set(client.subscribe(ch.id), { topic: ch.topic, type });
      }
    });
    client.on("message", ({ subscriptionId, timestamp, data }) => {
      const { topic, type } = decoders.get(subscriptionId);
      const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
      got[topic].push({ timestamp, obj: type.toObject(type.decode(bytes), { longs: Number, defaults: true }) });
      if (got["/rl/episode"].length >= 5 && got["/sim/transforms"].length >= 100) resolve();
    });
  });
  await done;
  assert.equal(ws.protocol, SUBPROTOCOL);
  assert.ok(serverInfo.name.startsWith("offbpg"));
  // The run is still training: these came live, not from a finished file.
  assert.equal(exited, false, "the run ended before the client got its messages");
  client.close();

  const episodes = got["/rl/episode"].map((e) => e.obj);
  // Consecutive episodes, each 50 steps, stamped in simulated time after one another.
  for (let i = 1; i < episodes.length; i++) assert.equal(episodes[i].episode, episodes[i - 1].episode + 1);
  assert.ok(episodes.every((e) => e.length === 50 && Number.isFinite(e.episode_return)));
  const stamps = got["/rl/episode"].map((e) => e.timestamp);
  for (let i = 1; i < stamps.length; i++) assert.ok(stamps[i] > stamps[i - 1]);
  // Transforms relative to the parent body (the fixed fingertip only at each reset).
  const parents = { body0: "world", body1: "body0", fingertip: "body1", target: "world" };
  const seen = new Set();
  for (const { obj } of got["/sim/transforms"]) {
    for (const tf of obj.transforms) {
      assert.equal(tf.parent_frame_id, parents[tf.child_frame_id], tf.child_frame_id);
      seen.add(tf.child_frame_id);
    }
  }
  assert.ok(seen.has("body0") && seen.has("body1"), [...seen].join(","));

  // Stop the run the way a user does; it finishes its log and reports the live counts.
  const exit = new Promise((resolve) => child.on("exit", (code, signal) => resolve({ code, signal })));
  child.kill("SIGTERM");
  const { code } = await exit;
  assert.equal(code, 143);
});
