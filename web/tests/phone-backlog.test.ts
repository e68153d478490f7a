/**
 * The backlog kept for page reloads: what the session reports is written in order, gathered into
 * few writes, and a new session restored from it resumes (or re-opens) the trial without loss.
 */
import { afterEach, beforeEach, describe, expect, it, vi } from "vitest";
import { BacklogStore, MemoryBacklogBackend, type BacklogChange } from "../src/phone/backlog";
import { PhoneSession, type Transport, type TransportHandlers } from "../src/phone/session";
import type { PhoneMessage, Sample } from "../src/protocol";
import { checkPhoneMessage } from "../src/protocol-check";

class FakeServer {
  connections: { handlers: TransportHandlers; sent: PhoneMessage[] }[] = [];
  factory = (_url: string, handlers: TransportHandlers): Transport => {
    const connection = { handlers, sent: [] as PhoneMessage[] };
    this.connections.push(connection);
    return {
      send: (text) => {
        expect(checkPhoneMessage(text)).toEqual({ ok: true });
        connection.sent.push(JSON.parse(text) as PhoneMessage);
      },
      close: () => handlers.onClose(1000, ""),
    };
  };
  get last() {
    const connection = this.connections[this.connections.length - 1];
    if (!connection) throw new Error("no connection");
    return connection;
  }
  reply(message: object): void {
    this.last.handlers.onMessage(JSON.stringify(message));
  }
  welcome(trial: { trial_id: string; next_seq: number; kind: string } | null): void {
    this.last.handlers.onOpen();
    this.reply({ type: "welcome", protocol: 1, phone_id: "p1", trackers: ["seed"], tracker: "seed", server_time_ms: 0, trial, device_token: TOKEN });
  }
  batches(): { seq: number; times: number[] }[] {
    return this.last.sent.flatMap((message) =>
      message.type === "batch" ? [{ seq: message.seq, times: message.samples.map((s) => s.t) }] : [],
    );
  }
}

/** The device token the fake server's welcome gives, kept by the page for the next one. */
const TOKEN = "token-p1";

let time = 100;
function samples(count: number): Sample[] {
  return Array.from({ length: count }, () => {
    time += 0.01;
    return { t: Math.round(time * 100) / 100, a: [0, 0, 9.81], la: null, w: null, q: null };
  });
}

/** Settles the store's microtask-scheduled writes. */
async function settle(store: BacklogStore): Promise<void> {
  await Promise.resolve();
  await store.flush();
}

beforeEach(() => vi.useFakeTimers({ toFake: ["setTimeout", "setInterval", "clearTimeout", "clearInterval", "Date"] }));
afterEach(() => vi.useRealTimers());

describe("BacklogStore", () => {
  it("gathers changes into one write and never writes a batch acknowledged before its write", async () => {
    const backend = new MemoryBacklogBackend();
    const store = new BacklogStore(backend);
    store.saveBatches([{ key: 0, seq: 0, samples: samples(2) }]);
    store.saveBatches([{ key: 1, seq: 1, samples: samples(2) }]);
    store.deleteBatches([0]);
    const applied: BacklogChange[] = [];
    const apply = backend.apply.bind(backend);
    backend.apply = (change) => {
      applied.push(structuredClone(change));
      return apply(change);
    };
    await settle(store);
    expect(applied).toHaveLength(1);
    expect(applied[0]?.puts.map((batch) => batch.key)).toEqual([1]);
    expect([...backend.batches.keys()]).toEqual([1]);
  });

  it("writes in order: a change made during a write follows it", async () => {
    const backend = new MemoryBacklogBackend();
    let release: () => void = () => undefined;
    const apply = backend.apply.bind(backend);
    let calls = 0;
    backend.apply = (change) => {
      calls += 1;
      if (calls === 1) return new Promise((resolve) => (release = () => resolve(apply(change))));
      return apply(change);
    };
    const store = new BacklogStore(backend);
    store.saveBatches([{ key: 0, seq: 0, samples: samples(1) }]);
    await Promise.resolve(); // the first write starts and hangs
    store.deleteBatches([0]);
    store.clearBatches();
    store.saveBatches([{ key: 1, seq: 0, samples: samples(1) }]);
    release();
    await settle(store);
    expect(calls).toBe(2);
    expect([...backend.batches.keys()]).toEqual([1]);
  });

  it("keeps the batches as they were when reported (the session renumbers in place)", async () => {
    const backend = new MemoryBacklogBackend();
    const store = new BacklogStore(backend);
    const batch = { key: 5, seq: 7, samples: samples(1) };
    store.saveBatches([batch]);
    batch.seq = 0;
    await settle(store);
    expect(backend.batches.get(5)?.seq).toBe(7);
  });
});

describe("a session restored from the backlog", () => {
  it("resumes the open trial after a reload: resends what was not stored, counts stay whole", async () => {
    const backend = new MemoryBacklogBackend();
    const store = new BacklogStore(backend);
    const server = new FakeServer();
    const first = new PhoneSession({ url: "ws://x", deviceId: "dev-1", userAgent: "t", transport: server.factory, persistence: store });
    first.start({ name: "walk", truth: { kind: "distance", distance_m: 1 } });
    server.welcome(null);
    server.reply({ type: "trial_started", trial_id: "T1", tracker: "seed", kind: "trial" });
    const made: number[] = [];
    for (let i = 0; i < 5; i += 1) {
      const batch = samples(3);
      made.push(...batch.map((s) => s.t));
      first.addSamples(batch);
    }
    server.reply({ type: "ack", seq: 1, samples: 6 }); // 0 and 1 stored and acknowledged
    await settle(store);
    first.dispose(); // the page goes away; batches 2, 3, 4 wait in the backlog
    expect([...backend.batches.values()].map((batch) => batch.seq)).toEqual([2, 3, 4]);

    const found = await store.load();
    expect(found.snapshot).toMatchObject({ phase: "open", trialId: "T1", samplesSent: 15, samplesAcked: 6 });
    const second = new PhoneSession({ url: "ws://x", deviceId: "dev-1", deviceToken: TOKEN, userAgent: "t", transport: server.factory, persistence: store });
    second.restore(found.snapshot!, found.batches);
    expect(second.backlogSamples).toBe(9);
    const hello = server.last.sent;
    server.welcome({ trial_id: "T1", next_seq: 3, kind: "trial" }); // batch 2 was stored, its ack lost
    expect(hello[0]).toMatchObject({ type: "hello", trial_id: "T1" });
    // Batches 3 and 4 go as one batch 3; nothing before it, no new trial_start.
    expect(server.batches()).toEqual([{ seq: 3, times: made.slice(9) }]);
    expect(server.last.sent.some((message) => message.type === "trial_start")).toBe(false);
    expect(second.samplesAcked).toBe(9);
    server.reply({ type: "ack", seq: 3, samples: 15 });
    expect(second.samplesAcked).toBe(second.samplesSent);
    await settle(store);
    expect(backend.batches.size).toBe(0);
    second.dispose();
  });

  it("opens a new trial with the same name and truth when the server lost the old one", async () => {
    const backend = new MemoryBacklogBackend();
    const store = new BacklogStore(backend);
    const server = new FakeServer();
    const first = new PhoneSession({ url: "ws://x", deviceId: "dev-1", userAgent: "t", transport: server.factory, persistence: store });
    first.start({ name: "arc", truth: { kind: "semicircle", radius_m: 0.5 } });
    server.welcome(null);
    server.reply({ type: "trial_started", trial_id: "T1", tracker: "seed", kind: "trial" });
    first.addSamples(samples(4));
    first.addSamples(samples(4));
    await settle(store);
    first.dispose();

    const found = await store.load();
    const second = new PhoneSession({ url: "ws://x", deviceId: "dev-1", deviceToken: TOKEN, userAgent: "t", transport: server.factory, persistence: store });
    second.restore(found.snapshot!, found.batches);
    server.welcome(null);
    const start = server.last.sent.find((message) => message.type === "trial_start");
    expect(start).toMatchObject({ name: "arc", truth: { kind: "semicircle", radius_m: 0.5 } });
    server.reply({ type: "trial_started", trial_id: "T2", tracker: "seed", kind: "trial" });
    expect(server.batches().map((batch) => [batch.seq, batch.times.length])).toEqual([[0, 8]]);
    server.reply({ type: "ack", seq: 0, samples: 8 });
    expect(second.samplesAcked).toBe(8);
    expect(second.samplesSent).toBe(8);
    second.dispose();
  });

  it("keeps one clock over a reload: times at or before the last stored one are dropped", async () => {
    const backend = new MemoryBacklogBackend();
    const store = new BacklogStore(backend);
    const server = new FakeServer();
    const first = new PhoneSession({ url: "ws://x", deviceId: "dev-1", userAgent: "t", transport: server.factory, persistence: store });
    first.start({}, 1_000_000);
    first.addSamples([{ t: 50, a: [0, 0, 9.8], la: null, w: null, q: null }]);
    await settle(store);
    first.dispose();
    const found = await store.load();
    expect(found.snapshot).toMatchObject({ timeOriginMs: 1_000_000, lastT: 50 });
    const second = new PhoneSession({ url: "ws://x", deviceId: "dev-1", deviceToken: TOKEN, userAgent: "t", transport: server.factory, persistence: store });
    second.restore(found.snapshot!, found.batches);
    // A new page's clock starts near 0; shifted by the origins' difference it goes on from 50 s,
    // and anything not after the last stored sample is dropped rather than refused by the server.
    second.addSamples([49.9, 50, 50.1].map((t) => ({ t, a: [0, 0, 9.8] as [number, number, number], la: null, w: null, q: null })));
    expect(second.samplesSent).toBe(2);
    expect(second.pending.flatMap((batch) => batch.samples.map((sample) => sample.t))).toEqual([50, 50.1]);
    second.dispose();
  });

  it("forgets the backlog when the trial is stopped", async () => {
    const backend = new MemoryBacklogBackend();
    const store = new BacklogStore(backend);
    const server = new FakeServer();
    const session = new PhoneSession({ url: "ws://x", deviceId: "dev-1", userAgent: "t", transport: server.factory, persistence: store });
    session.start();
    server.welcome(null);
    server.reply({ type: "trial_started", trial_id: "T1", tracker: "seed", kind: "trial" });
    session.addSamples(samples(2));
    session.stop();
    server.reply({ type: "trial_stopped", trial_id: "T1", samples: 2, duration_s: 0.01 });
    await settle(store);
    expect(backend.batches.size).toBe(0);
    expect(backend.snapshot?.phase).toBe("none");
    session.dispose();
  });
});
