/** The phone session over a fake transport: order, acks, resends after reconnects and errors. */
import { afterEach, beforeEach, describe, expect, it, vi } from "vitest";
import type { DeviceIdentity } from "../src/phone/device-id";
import { PhoneSession, type Transport, type TransportHandlers } from "../src/phone/session";
import type { PhoneMessage, Sample } from "../src/protocol";
import { checkPhoneMessage } from "../src/protocol-check";

class FakeServer {
  connections: { handlers: TransportHandlers; sent: PhoneMessage[]; open: boolean }[] = [];

  factory = (_url: string, handlers: TransportHandlers): Transport => {
    const connection = { handlers, sent: [] as PhoneMessage[], open: true };
    this.connections.push(connection);
    return {
      send: (text) => {
        expect(checkPhoneMessage(text)).toEqual({ ok: true }); // every frame passes the server's rules
        connection.sent.push(JSON.parse(text) as PhoneMessage);
      },
      close: () => {
        connection.open = false;
        handlers.onClose(1000, "");
      },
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

  /** trial: what welcome.trial says; undefined leaves the key out (a server that does not say). */
  welcome(trial?: { trial_id: string; next_seq: number; kind: string } | null): void {
    this.last.handlers.onOpen();
    this.reply({
      type: "welcome", protocol: 1, phone_id: "p1", trackers: ["seed"], tracker: "seed", server_time_ms: 0,
      device_token: "token-p1",
      ...(trial === undefined ? {} : { trial }),
    });
  }

  drop(code = 1006): void {
    this.last.open = false;
    this.last.handlers.onClose(code, "");
  }

  types(index = this.connections.length - 1): string[] {
    return (this.connections[index]?.sent ?? []).map((message) =>
      message.type === "batch" ? `batch ${message.seq}` : message.type,
    );
  }
}

let time = 10;
function samples(count: number): Sample[] {
  return Array.from({ length: count }, () => {
    time += 0.016;
    return { t: time, a: [0, 0, 9.81], la: null, w: null, q: null };
  });
}

let server: FakeServer;
let session: PhoneSession;

beforeEach(() => {
  vi.useFakeTimers();
  server = new FakeServer();
  session = new PhoneSession({ url: "ws://x/ws/phone", deviceId: "dev-1", userAgent: "test", transport: server.factory });
});

afterEach(() => {
  session.dispose();
  vi.useRealTimers();
});

describe("PhoneSession", () => {
  it("says hello, starts a trial, and sends batches only once the trial is open", () => {
    session.start();
    expect(session.connection).toBe("connecting");
    server.welcome();
    expect(session.connection).toBe("open");
    session.addSamples(samples(3)); // before trial_started: kept
    expect(server.types()).toEqual(["hello", "trial_start"]);
    server.reply({ type: "trial_started", trial_id: "T1", tracker: "seed", kind: "trial" });
    session.addSamples(samples(2));
    expect(server.types()).toEqual(["hello", "trial_start", "batch 0", "batch 1"]);
    expect(session.trialId).toBe("T1");
    expect(session.samplesSent).toBe(5);
  });

  it("forgets a batch when its ack arrives", () => {
    session.start();
    server.welcome();
    server.reply({ type: "trial_started", trial_id: "T1", tracker: "seed", kind: "trial" });
    session.addSamples(samples(3));
    session.addSamples(samples(4));
    server.reply({ type: "ack", seq: 0, samples: 3 });
    expect(session.pending.map((batch) => batch.seq)).toEqual([1]);
    expect(session.samplesAcked).toBe(3);
    server.reply({ type: "ack", seq: 1, samples: 7 });
    expect(session.pending).toEqual([]);
    expect(session.samplesAcked).toBe(7);
  });

  it("resends unacknowledged batches in order after a reconnect", () => {
    session.start();
    server.welcome();
    server.reply({ type: "trial_started", trial_id: "T1", tracker: "seed", kind: "trial" });
    session.addSamples(samples(2)); // batch 0
    session.addSamples(samples(2)); // batch 1
    server.reply({ type: "ack", seq: 0, samples: 2 });
    server.drop();
    expect(session.connection).toBe("reconnecting");
    session.addSamples(samples(2)); // batch 2, made while offline
    vi.advanceTimersByTime(1000);
    expect(server.connections).toHaveLength(2);
    server.welcome();
    expect(server.types()).toEqual(["hello", "batch 1", "batch 2"]);
    const hello = server.last.sent[0];
    expect(hello?.type === "hello" && hello.device_id).toBe("dev-1");
  });

  it("opens a new trial and renumbers from 0 when the old one did not survive", () => {
    session.start();
    server.welcome();
    server.reply({ type: "trial_started", trial_id: "T1", tracker: "seed", kind: "trial" });
    session.addSamples(samples(2)); // 0
    session.addSamples(samples(2)); // 1
    server.reply({ type: "ack", seq: 0, samples: 2 });
    server.drop();
    vi.advanceTimersByTime(1000);
    server.welcome();
    server.reply({ type: "error", code: "not_ready", message: "no trial", seq: 1 });
    expect(server.types()).toEqual(["hello", "batch 1", "trial_start"]);
    server.reply({ type: "trial_started", trial_id: "T2", tracker: "seed", kind: "trial" });
    expect(server.types()).toEqual(["hello", "batch 1", "trial_start", "batch 0"]);
    expect(session.trialId).toBe("T2");
    session.addSamples(samples(1));
    expect(server.types().at(-1)).toBe("batch 1");
  });

  it("resumes the trial welcome names: forgets what is stored, resends the rest, no trial_start", () => {
    session.start();
    server.welcome(null);
    server.reply({ type: "trial_started", trial_id: "T1", tracker: "seed", kind: "trial" });
    session.addSamples(samples(2)); // 0: acked
    session.addSamples(samples(3)); // 1: stored, ack lost
    session.addSamples(samples(4)); // 2: lost
    server.reply({ type: "ack", seq: 0, samples: 2 });
    server.drop();
    session.addSamples(samples(1)); // 3, made while offline
    vi.advanceTimersByTime(1000);
    server.welcome({ trial_id: "T1", next_seq: 2, kind: "trial" });
    // Batches 2 and 3 were never stored: they go as one batch 2 (the server limits messages/s).
    expect(server.types()).toEqual(["hello", "batch 2"]);
    const resent = server.last.sent[1];
    expect(resent?.type === "batch" && resent.samples.length).toBe(5);
    expect(session.pending.map((batch) => batch.seq)).toEqual([2]);
    expect(session.samplesAcked).toBe(5); // batch 1 counts: it is on disk
    expect(session.trialId).toBe("T1");
    server.reply({ type: "ack", seq: 2, samples: 10 });
    expect(session.samplesAcked).toBe(session.samplesSent);
    session.addSamples(samples(1));
    expect(server.types().at(-1)).toBe("batch 3");
  });

  it.each([
    ["no open trial", null],
    ["another trial", { trial_id: "T0", next_seq: 7, kind: "trial" }],
  ])("starts a new trial at once when welcome names %s", (_, trial) => {
    session.start();
    server.welcome(null);
    server.reply({ type: "trial_started", trial_id: "T1", tracker: "seed", kind: "trial" });
    session.addSamples(samples(2)); // 0
    session.addSamples(samples(2)); // 1
    server.reply({ type: "ack", seq: 0, samples: 2 });
    server.drop();
    vi.advanceTimersByTime(1000);
    server.welcome(trial);
    expect(server.types()).toEqual(["hello", "trial_start"]); // no batch for a trial that is gone
    server.reply({ type: "trial_started", trial_id: "T2", tracker: "seed", kind: "trial" });
    expect(server.types()).toEqual(["hello", "trial_start", "batch 0"]);
    expect(session.pending.map((batch) => batch.seq)).toEqual([0]);
  });

  it("finishes stopping a resumed trial: the rest of the batches, then trial_stop", () => {
    session.start();
    server.welcome(null);
    server.reply({ type: "trial_started", trial_id: "T1", tracker: "seed", kind: "trial" });
    session.addSamples(samples(2)); // 0
    session.addSamples(samples(2)); // 1
    session.stop();
    server.drop();
    vi.advanceTimersByTime(1000);
    server.welcome({ trial_id: "T1", next_seq: 1, kind: "trial" });
    expect(server.types()).toEqual(["hello", "batch 1", "trial_stop"]);
    server.reply({ type: "ack", seq: 1, samples: 4 });
    server.reply({ type: "trial_stopped", trial_id: "T1", samples: 4, duration_s: 0.05 });
    expect(session.phase).toBe("none");
    expect(session.samplesAcked).toBe(4);
  });

  it("sends again from expected_seq after out_of_order, once for a burst of such errors", () => {
    session.start();
    server.welcome(null);
    server.reply({ type: "trial_started", trial_id: "T1", tracker: "seed", kind: "trial" });
    for (let index = 0; index < 4; index += 1) session.addSamples(samples(1)); // 0..3
    server.reply({ type: "ack", seq: 0, samples: 1 });
    // Suppose the server lost batch 1: it refuses 2 and 3, each time waiting for 1.
    server.reply({ type: "error", code: "out_of_order", message: "expected batch 1, got 2", seq: 2, expected_seq: 1 });
    expect(server.types().slice(6)).toEqual(["batch 1", "batch 2", "batch 3"]); // at once, no pause
    server.reply({ type: "error", code: "out_of_order", message: "expected batch 1, got 3", seq: 3, expected_seq: 1 });
    vi.advanceTimersByTime(5000);
    const batches = server.types().filter((type) => type.startsWith("batch"));
    expect(batches).toHaveLength(7); // the second error was answered by the same resend
    server.reply({ type: "ack", seq: 3, samples: 4 });
    expect(session.pending).toEqual([]);
    expect(session.samplesAcked).toBe(4);
  });

  it("opens a new trial when out_of_order waits for a batch the phone no longer has", () => {
    session = new PhoneSession({
      url: "ws://x/ws/phone", deviceId: "dev-1", userAgent: "test", transport: server.factory,
      settings: { maxPendingBatches: 2 },
    });
    session.start();
    server.welcome(null);
    server.reply({ type: "trial_started", trial_id: "T1", tracker: "seed", kind: "trial" });
    for (let index = 0; index < 3; index += 1) session.addSamples(samples(1)); // 0..2, 0 dropped
    server.reply({ type: "error", code: "out_of_order", message: "expected batch 0, got 1", seq: 1, expected_seq: 0 });
    expect(server.types().at(-1)).toBe("trial_start");
    server.reply({ type: "trial_started", trial_id: "T2", tracker: "seed", kind: "trial" });
    // What is left (batches 1 and 2) goes to the new trial as one batch 0.
    expect(server.types().slice(-2)).toEqual(["trial_start", "batch 0"]);
    const resent = server.last.sent.at(-1);
    expect(resent?.type === "batch" && resent.samples.length).toBe(2);
  });

  it("sends the pending batches again after a storage error", () => {
    session.start();
    server.welcome();
    server.reply({ type: "trial_started", trial_id: "T1", tracker: "seed", kind: "trial" });
    session.addSamples(samples(2)); // 0
    session.addSamples(samples(2)); // 1
    server.reply({ type: "error", code: "storage", message: "disk full", seq: 0 });
    server.reply({ type: "error", code: "out_of_order", message: "expected 0", seq: 1 });
    vi.advanceTimersByTime(1000);
    expect(server.types()).toEqual(["hello", "trial_start", "batch 0", "batch 1", "batch 0", "batch 1"]);
  });

  it("stop sends trial_stop after the batches, and trial_stopped ends the trial", () => {
    session.start();
    server.welcome();
    server.reply({ type: "trial_started", trial_id: "T1", tracker: "seed", kind: "trial" });
    session.addSamples(samples(2));
    session.stop();
    session.addSamples(samples(2)); // after stop: ignored
    expect(server.types()).toEqual(["hello", "trial_start", "batch 0", "trial_stop"]);
    server.reply({ type: "trial_stopped", trial_id: "T1", samples: 2, duration_s: 0.03 });
    expect(session.phase).toBe("none");
  });

  it("stops reconnecting when the server refuses the protocol version", () => {
    session.start();
    server.last.handlers.onOpen();
    server.reply({ type: "error", code: "protocol_version", message: "speak 1" });
    server.drop(4002);
    vi.advanceTimersByTime(60_000);
    expect(server.connections).toHaveLength(1);
    expect(session.connection).toBe("closed");
    expect(session.protocolRefused).toBe(true);
  });

  it("drops a silent connection and reconnects", () => {
    session.start();
    server.welcome();
    vi.advanceTimersByTime(session.settings.silenceTimeout + session.settings.pingInterval);
    expect(server.connections[0]?.open).toBe(false);
    vi.advanceTimersByTime(session.settings.maxReconnectDelay * 1.25);
    expect(server.connections.length).toBeGreaterThan(1);
  });

  it("names its device token in every hello after the first welcome, and reports it once", () => {
    const identities: DeviceIdentity[] = [];
    session = new PhoneSession({
      url: "ws://x/ws/phone", deviceId: "dev-1", userAgent: "test", transport: server.factory,
      onIdentity: (identity) => identities.push(identity),
    });
    session.start();
    server.last.handlers.onOpen();
    const first = server.last.sent[0];
    expect(first?.type === "hello" && first.device_token).toBe(undefined); // a new device
    server.reply({ type: "welcome", protocol: 1, phone_id: "dev-1", trackers: ["seed"], tracker: "seed", server_time_ms: 0, trial: null, device_token: "token-p1" });
    server.reply({ type: "trial_started", trial_id: "T1", tracker: "seed", kind: "trial" });
    session.addSamples(samples(2));
    server.drop();
    vi.advanceTimersByTime(1000);
    server.welcome({ trial_id: "T1", next_seq: 0, kind: "trial" });
    expect(server.last.sent[0]).toMatchObject({ type: "hello", device_id: "dev-1", device_token: "token-p1", trial_id: "T1" });
    expect(identities).toEqual([{ deviceId: "dev-1", deviceToken: "token-p1" }]);
  });

  it("a restored trial without a token is not named in hello (the server would refuse it)", () => {
    session.restore(
      { phase: "open", trialId: "T1", nextSeq: 1, samplesSent: 2, samplesAcked: 0, options: {}, visibility: [], timeOriginMs: null, lastT: null },
      [{ key: 0, seq: 0, samples: samples(2) }],
    );
    server.last.handlers.onOpen();
    const hello = server.last.sent[0];
    expect(hello?.type === "hello" && [hello.trial_id, hello.device_token]).toEqual([undefined, undefined]);
  });

  it("goes on as a new device when the server refuses its token; nothing pending is lost", () => {
    const identities: DeviceIdentity[] = [];
    session = new PhoneSession({
      url: "ws://x/ws/phone", deviceId: "dev-1", deviceToken: "stale", userAgent: "test", transport: server.factory,
      onIdentity: (identity) => identities.push(identity), makeDeviceId: () => "dev-2",
    });
    session.restore(
      { phase: "open", trialId: "T1", nextSeq: 2, samplesSent: 4, samplesAcked: 0, options: {}, visibility: [], timeOriginMs: null, lastT: null },
      [{ key: 0, seq: 0, samples: samples(2) }, { key: 1, seq: 1, samples: samples(2) }],
    );
    server.last.handlers.onOpen();
    expect(server.last.sent[0]).toMatchObject({ type: "hello", device_id: "dev-1", device_token: "stale", trial_id: "T1" });
    server.reply({ type: "error", code: "bad_device_token", message: "device dev-1 is known to this server" });
    expect(identities).toEqual([{ deviceId: "dev-2", deviceToken: null }]);
    expect(session.deviceId).toBe("dev-2");
    const again = server.last.sent[1];
    expect(again?.type === "hello" && [again.device_id, again.trial_id, again.device_token]).toEqual(["dev-2", undefined, undefined]);
    // Refused again on this connection (it should not be): no loop of new devices.
    server.reply({ type: "error", code: "bad_device_token", message: "again" });
    expect(server.types()).toEqual(["hello", "hello"]);
    server.reply({ type: "welcome", protocol: 1, phone_id: "dev-2", trackers: ["seed"], tracker: "seed", server_time_ms: 0, trial: null, device_token: "token-p2" });
    expect(server.types()).toEqual(["hello", "hello", "trial_start"]);
    server.reply({ type: "trial_started", trial_id: "T2", tracker: "seed", kind: "trial" });
    expect(server.types().slice(2)).toEqual(["trial_start", "batch 0"]); // both batches as one
    expect(session.backlogSamples).toBe(4);
    expect(identities.at(-1)).toEqual({ deviceId: "dev-2", deviceToken: "token-p2" });
  });
});
