// `offbpg replay` seen by a client written from the Foxglove WebSocket protocol's spec (the
// `ws` package, messages parsed here: @foxglove/ws-protocol 0.8.0 has no playback control):
// many seeks during play, alternately far forward and far back. Before a seek's confirmation
// (a playback state with didSeek and the request's id) only messages of the playback before
// the seek may arrive: in time order, and no later than what had arrived when the request
// went out plus the little played meanwhile. After it, the backfill brings a /sim/scene at or
// before the target.
import { test } from "node:test";
import assert from "node:assert/strict";
import { spawn, spawnSync } from "node:child_process";
import { createInterface } from "node:readline";
import { join } from "node:path";
import WebSocket from "ws";
import { offbpgBin, tempDir } from "./common.mjs";

const SUBPROTOCOL = "foxglove.sdk.v1";
const SEEKS = 40;
const SPEED = 1;
const SEC = 1_000_000_000n;

/** Resolves with the ws:// address `offbpg replay` prints, rejects if it exits first. */
function replayAddress(child) {
  return new Promise((resolve, reject) => {
    const lines = createInterface({ input: child.stdout });
    lines.on("line", (line) => {
      const m = line.match(/on (ws:\/\/\S+)/);
      if (m) resolve(m[1]);
    });
    child.on("exit", (code) => reject(new Error(`offbpg replay exited (${code}) before serving`)));
  });
}

/** A playback control request (client binary opcode 3). */
function control(play, speed, seekNs, requestId) {
  const id = Buffer.from(requestId, "utf8");
  const b = Buffer.alloc(1 + 1 + 4 + 1 + 8 + 4 + id.length);
  let o = b.writeUInt8(3, 0);
  o = b.writeUInt8(play ? 0 : 1, o);
  o = b.writeFloatLE(speed, o);
  o = b.writeUInt8(seekNs === undefined ? 0 : 1, o);
  o = b.writeBigUInt64LE(seekNs ?? 0n, o);
  o = b.writeUInt32LE(id.length, o);
  id.copy(b, o);
  return b;
}

test("replay confirms every seek during play before anything that follows it", async (t) => {
  const { dir, cleanup } = tempDir("replay-seek");
  t.after(cleanup);
  const run = join(dir, "run");
  const trained = spawnSync(
    offbpgBin(),
    ["train", "--env", "reacher", "--method", "mc", "--budget", "60", "--keep-going",
      "--eval-episodes", "2", "--log-every", "1", "--threads", "1", "--seed", "2", "--out", run, "-q"],
    { stdio: ["ignore", "ignore", "inherit"] },
  );
  assert.equal(trained.status, 0);
  const child = spawn(offbpgBin(), ["replay", run, "127.0.0.1:0", "--speed", String(SPEED)], {
    stdio: ["ignore", "pipe", "inherit"],
  });
  let exited = false;
  child.on("exit", () => { exited = true; });
  t.after(() => { if (!exited) child.kill("SIGKILL"); });
  const url = await replayAddress(child);

  const ws = new WebSocket(url, [SUBPROTOCOL]);
  const topics = new Map(); // subscription id -> topic
  let range;
  // Every event in arrival order: { kind: "data", topic, time } or { kind: "state", ... }.
  const events = [];
  let wake = () => {};
  ws.on("message", (raw, isBinary) => {
    if (!isBinary) {
      const msg = JSON.parse(raw.toString());
      if (msg.op === "serverInfo") {
        const ns = (x) => BigInt(x.sec) * SEC + BigInt(x.nsec);
        range = [ns(msg.dataStartTime), ns(msg.dataEndTime)];
      } else if (msg.op === "advertise") {
        const subscriptions = msg.channels.map((ch, i) => {
          topics.set(topics.size + 1, ch.topic);
          return { id: topics.size, channelId: ch.id };
        });
        ws.send(JSON.stringify({ op: "subscribe", subscriptions }));
      }
      return;
    }
    const b = Buffer.from(raw);
    const op = b.readUInt8(0);
    if (op === 1) {
      events.push({ kind: "data", topic: topics.get(b.readUInt32LE(1)), time: b.readBigUInt64LE(5) });
    } else if (op === 5) {
      const len = b.readUInt32LE(15);
      events.push({
        kind: "state",
        didSeek: b.readUInt8(14) !== 0,
        requestId: len ? b.subarray(19, 19 + len).toString("utf8") : undefined,
      });
    }
    wake();
  });
  /** Waits until `pred()` holds, or fails after `ms`. */
  const until = (pred, ms, what) =>
    new Promise((resolve, reject) => {
      const timer = setTimeout(() => reject(new Error(`timed out waiting for ${what}`)), ms);
      const check = () => {
        if (pred()) {
          clearTimeout(timer);
          wake = () => {};
          resolve();
        } else {
          wake = check;
        }
      };
      check();
    });
  await until(() => events.some((e) => e.kind === "data"), 20000, "the first message");
  const [start, end] = range;
  assert.ok(end - start > 30n * SEC, `the log spans ${end - start} ns`);
  // Slack: simulated time the server may play between our request and its confirmation.
  const slack = 2n * SEC;
  let rng = 12345;
  const random = () => ((rng = (rng * 1103515245 + 12345) % 2147483648) / 2147483648);
  let violations = [];
  for (let i = 0; i < SEEKS; i++) {
    const lastTime = events.filter((e) => e.kind === "data").reduce((m, e) => (e.time > m ? e.time : m), start);
    const mark = events.length;
    // Far forward or far back from where playback is, alternately when there is room.
    const span = Number(end - start) / 1e9;
    const forward = (i % 2 === 0 && lastTime + 8n * SEC < end) || lastTime - 8n * SEC < start;
    const target = forward
      ? lastTime + 5n * SEC + BigInt(Math.floor(random() * Number(end - lastTime - 5n * SEC)))
      : start + BigInt(Math.floor(random() * Number(lastTime - 5n * SEC - start)));
    assert.ok(span > 0 && target >= start && target <= end, `target ${target}`);
    const id = `seek-${i}`;
    ws.send(control(true, SPEED, target, id));
    await until(
      () => events.slice(mark).some((e) => e.kind === "state" && e.didSeek && e.requestId === id),
      10000,
      `the confirmation of ${id}`,
    );
    const confirmed = events.findIndex((e, k) => k >= mark && e.kind === "state" && e.didSeek && e.requestId === id);
    let prev = 0n;
    for (const e of events.slice(mark, confirmed)) {
      if (e.kind !== "data") continue;
      if (e.time < prev || e.time > lastTime + slack) {
        violations.push(`${id} to ${target} (from ${lastTime}): ${e.topic} at ${e.time} before the confirmation`);
      }
      prev = e.time;
    }
    await until(
      () => events.slice(confirmed).some((e) => e.kind === "data" && e.topic === "/sim/scene" && e.time <= target),
      10000,
      `the backfilled scene of ${id}`,
    );
    // Let playback run a little before the next seek.
    await new Promise((r) => setTimeout(r, 50 + Math.floor(random() * 150)));
  }
  assert.deepEqual(violations, []);
  ws.close();
  const exit = new Promise((resolve) => child.on("exit", (code) => resolve(code)));
  child.kill("SIGTERM");
  assert.equal(await exit, 143);
});
