/**
 * The viewer's side of /ws/viewer: pair (a viewer token kept in localStorage), watch every phone
 * this viewer may see, keep each phone's poses, path, corrections and plot series; reconnect.
 *
 * This is the network handler: it only stores state ({@link ViewerStore}); the render loop reads
 * it every frame.
 */

import {
  parseServerMessage,
  socketUrl,
  type PhoneInfo,
  type PoseMessage,
  type WatchMessage,
} from "../protocol";
import { PlaybackClock, PoseInterpolator } from "./interpolation";
import { parseViewerExtra, seriesOf, type Correction, type Measurement, type ViewerWelcome } from "./messages";
import { accessKey, keepViewerToken, viewerToken } from "./access";
import { PathTrack } from "./path-track";
import { SeriesBuffer, type PoseSeries } from "./plot-buffer";

export type ViewerConnectionState = "connecting" | "open" | "reconnecting" | "closed";

const RECONNECT_DELAY = 500; // ms, doubles up to MAX_RECONNECT_DELAY
const MAX_RECONNECT_DELAY = 8000; // ms
const MEASUREMENTS_KEPT = 50; // per phone

/** What the viewer keeps about one phone. */
export class PhoneLive {
  pose: PoseMessage | null = null;
  readonly track: PathTrack;
  readonly interpolator = new PoseInterpolator();
  readonly clock = new PlaybackClock();
  readonly series = new SeriesBuffer();
  readonly measurements: Measurement[] = [];
  /** Index into the palette: the order in which the viewer first saw the phone. */
  readonly colour: number;

  constructor(trialId: string | null, colour: number) {
    this.track = new PathTrack(trialId);
    this.colour = colour;
  }

  newTrial(trialId: string | null): void {
    this.track.reset(trialId);
    this.interpolator.clear();
    this.series.clear();
    this.measurements.length = 0;
  }
}

/** Everything the viewer knows; written by the network handler, read by the render loop. */
export class ViewerStore {
  connection: ViewerConnectionState = "closed";
  phones: PhoneInfo[] = [];
  /** phone_id of the phone on screen; null when none. */
  selected: string | null = null;
  /** The user clicked a phone: do not auto-choose over their choice. */
  chosenByUser = false;
  readonly live = new Map<string, PhoneLive>();
  /** Latest pose per phone (kept for the panel and tests). */
  readonly poses = new Map<string, PoseMessage>();
  /** Path per phone. */
  readonly tracks = new Map<string, PathTrack>();
  /** Bumped when the phone list or the choice changes (the list is redrawn then). */
  phonesVersion = 0;
  welcome: ViewerWelcome | null = null;
  /** Bumped when the welcome (pair code) changes. */
  welcomeVersion = 0;

  setPhones(phones: PhoneInfo[]): void {
    this.phones = phones;
    const selectedListed = phones.some((phone) => phone.phone_id === this.selected);
    if (!selectedListed) {
      this.selected = null;
      this.chosenByUser = false;
    }
    if (!this.chosenByUser) {
      // Auto-choose: stay on the current phone while it is connected, else the first connected.
      const current = phones.find((phone) => phone.phone_id === this.selected);
      if (!current?.connected) {
        const first = phones.find((phone) => phone.connected) ?? null;
        this.selected = first?.phone_id ?? current?.phone_id ?? null;
      }
    }
    this.phonesVersion += 1;
  }

  choose(phoneId: string): void {
    this.selected = phoneId;
    this.chosenByUser = true;
    this.phonesVersion += 1;
  }

  private phone(phoneId: string, trialId: string | null): PhoneLive {
    let live = this.live.get(phoneId);
    if (live === undefined) {
      live = new PhoneLive(trialId, this.live.size);
      this.live.set(phoneId, live);
      this.tracks.set(phoneId, live.track);
    }
    return live;
  }

  addPose(pose: PoseMessage, series: PoseSeries | null = null): void {
    const live = this.phone(pose.phone_id, pose.trial_id);
    if (live.track.trialId !== pose.trial_id) live.newTrial(pose.trial_id); // a new trial: a new path
    live.pose = pose;
    this.poses.set(pose.phone_id, pose);
    const restFlags = series !== null && series.rest.length === pose.path.length ? series.rest : pose.rest;
    // A pose with a note: the tracker held or doubted where the phone went; its points show it.
    live.track.append(pose.path, restFlags, false, pose.note !== null);
    live.interpolator.push({ t: pose.t, p: pose.p, q: pose.q });
    live.clock.keyframe(pose.t);
    if (series !== null) live.series.push(series);
    if (this.selected === null) {
      this.selected = pose.phone_id;
      this.phonesVersion += 1;
    }
  }

  addCorrection(correction: Correction): void {
    const live = this.live.get(correction.phone_id);
    if (live === undefined || live.track.trialId !== correction.trial_id) return;
    live.track.correct(correction.from_t, correction.path);
  }

  addMeasurement(measurement: Measurement): void {
    const live = this.live.get(measurement.phone_id);
    if (live === undefined) return;
    live.measurements.push(measurement);
    if (live.measurements.length > MEASUREMENTS_KEPT) live.measurements.shift();
  }

  setWelcome(welcome: ViewerWelcome): void {
    this.welcome = welcome;
    this.welcomeVersion += 1;
  }
}

export class ViewerConnection {
  private socket: WebSocket | null = null;
  private attempts = 0;
  private timer: ReturnType<typeof setTimeout> | null = null;
  private disposed = false;

  constructor(private readonly store: ViewerStore) {}

  /** /ws/viewer with ?token= (kept from the last welcome) and ?key= from the page's URL. */
  url(): string {
    const parameters = new URLSearchParams();
    const token = viewerToken();
    if (token) parameters.set("token", token);
    const key = accessKey();
    if (key) parameters.set("key", key);
    const query = parameters.toString();
    return socketUrl("/ws/viewer") + (query ? `?${query}` : "");
  }

  connect(): void {
    this.store.connection = this.attempts === 0 ? "connecting" : "reconnecting";
    const socket = new WebSocket(this.url());
    this.socket = socket;
    socket.addEventListener("open", () => {
      this.attempts = 0;
      this.store.connection = "open";
      const watch: WatchMessage = { type: "watch", phone_ids: [] }; // [] = every phone I may see
      socket.send(JSON.stringify(watch));
    });
    socket.addEventListener("message", (event: MessageEvent) => {
      if (typeof event.data === "string") this.receive(event.data);
    });
    socket.addEventListener("close", () => {
      this.socket = null;
      if (this.disposed) {
        this.store.connection = "closed";
        return;
      }
      this.store.connection = "reconnecting";
      const delay = Math.min(MAX_RECONNECT_DELAY, RECONNECT_DELAY * 2 ** this.attempts);
      this.attempts += 1;
      this.timer = setTimeout(() => this.connect(), delay);
    });
  }

  /** One text frame from the server. */
  receive(text: string): void {
    let data: unknown;
    try {
      data = JSON.parse(text);
    } catch {
      console.warn("phonepose viewer: ignored a message that is not JSON");
      return;
    }
    if (typeof data !== "object" || data === null || Array.isArray(data)) return;
    const raw = data as Record<string, unknown>;
    const extra = parseViewerExtra(raw);
    if (extra !== null) {
      if (extra.type === "viewer_welcome") {
        keepViewerToken(extra.viewer_token);
        this.store.setWelcome(extra);
      } else if (extra.type === "correction") this.store.addCorrection(extra);
      else this.store.addMeasurement(extra);
      return;
    }
    if (raw["type"] === "viewer_welcome" || raw["type"] === "correction" || raw["type"] === "measurement") {
      console.warn(`phonepose viewer: ignored a malformed ${String(raw["type"])} message`);
      return;
    }
    const parsed = parseServerMessage(text);
    if (!parsed.ok) {
      console.warn(`phonepose viewer: ignored a server message: ${parsed.error}`);
      return;
    }
    const message = parsed.message;
    if (message.type === "phones") this.store.setPhones(message.phones);
    else if (message.type === "pose") this.store.addPose(message, seriesOf(raw));
    else if (message.type === "error") console.warn(`phonepose viewer: ${message.message}`);
  }

  dispose(): void {
    this.disposed = true;
    if (this.timer !== null) clearTimeout(this.timer);
    this.socket?.close();
  }
}
