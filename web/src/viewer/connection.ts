/**
 * The viewer's side of /ws/viewer: watch all phones, keep the latest list and poses, reconnect.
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
import { PathTrack } from "./path-track";

export type ViewerConnectionState = "connecting" | "open" | "reconnecting" | "closed";

const RECONNECT_DELAY = 500; // ms, doubles up to MAX_RECONNECT_DELAY
const MAX_RECONNECT_DELAY = 8000; // ms

/** Everything the viewer knows; written by the network handler, read by the render loop. */
export class ViewerStore {
  connection: ViewerConnectionState = "closed";
  phones: PhoneInfo[] = [];
  /** phone_id of the phone on screen; null when none. */
  selected: string | null = null;
  /** The user clicked a phone: do not auto-choose over their choice. */
  chosenByUser = false;
  readonly poses = new Map<string, PoseMessage>();
  readonly tracks = new Map<string, PathTrack>();
  /** Bumped when the phone list or the choice changes (the list is redrawn then). */
  phonesVersion = 0;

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

  addPose(pose: PoseMessage): void {
    this.poses.set(pose.phone_id, pose);
    let track = this.tracks.get(pose.phone_id);
    if (track === undefined) {
      track = new PathTrack(pose.trial_id);
      this.tracks.set(pose.phone_id, track);
    } else if (track.trialId !== pose.trial_id) {
      track.reset(pose.trial_id); // a new trial: a new path
    }
    track.append(pose.path);
    if (this.selected === null) {
      this.selected = pose.phone_id;
      this.phonesVersion += 1;
    }
  }
}

export class ViewerConnection {
  private socket: WebSocket | null = null;
  private attempts = 0;
  private timer: ReturnType<typeof setTimeout> | null = null;
  private disposed = false;

  constructor(private readonly store: ViewerStore) {}

  connect(): void {
    this.store.connection = this.attempts === 0 ? "connecting" : "reconnecting";
    const socket = new WebSocket(socketUrl("/ws/viewer"));
    this.socket = socket;
    socket.addEventListener("open", () => {
      this.attempts = 0;
      this.store.connection = "open";
      const watch: WatchMessage = { type: "watch", phone_ids: [] }; // [] = every phone
      socket.send(JSON.stringify(watch));
    });
    socket.addEventListener("message", (event: MessageEvent) => {
      if (typeof event.data !== "string") return;
      const parsed = parseServerMessage(event.data);
      if (!parsed.ok) {
        console.warn(`phonepose viewer: ignored a server message: ${parsed.error}`);
        return;
      }
      const message = parsed.message;
      if (message.type === "phones") this.store.setPhones(message.phones);
      else if (message.type === "pose") this.store.addPose(message);
      else if (message.type === "error") console.warn(`phonepose viewer: ${message.message}`);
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

  dispose(): void {
    this.disposed = true;
    if (this.timer !== null) clearTimeout(this.timer);
    this.socket?.close();
  }
}
