/**
 * The backlog that survives a page reload: unacknowledged batches and the open trial's facts
 * (trial id, next seq, counts, options), written to a {@link BacklogBackend} (IndexedDB in the
 * page, memory in tests and where IndexedDB is missing).
 *
 * The session reports every change synchronously (20 batches and acks a second); the store
 * gathers them into one {@link BacklogChange} and writes it in one transaction, one write at a
 * time, in order. A batch acknowledged before it was written is never written. The snapshot and
 * the batches of one change are written together, so what a reload finds is always consistent:
 * the restored counts match the restored batches (at worst a few batches older than the page).
 */

import type { Sample } from "../protocol";
import type { PendingBatch, SessionPersistence, SessionSnapshot } from "./session";

/** One write: applied as clear, then deletes, then puts, then the snapshot. */
export interface BacklogChange {
  clear: boolean;
  deletes: number[];
  puts: PendingBatch[];
  /** undefined: unchanged. */
  snapshot: SessionSnapshot | undefined;
}

export interface Backlog {
  snapshot: SessionSnapshot | null;
  /** In key order. */
  batches: PendingBatch[];
}

export interface BacklogBackend {
  apply(change: BacklogChange): Promise<void>;
  load(): Promise<Backlog>;
}

function copyBatch(batch: PendingBatch): PendingBatch {
  return { key: batch.key, seq: batch.seq, samples: batch.samples.map(copySample) };
}

function copySample(sample: Sample): Sample {
  return { t: sample.t, a: sample.a, la: sample.la, w: sample.w, q: sample.q };
}

/** A backend in memory: for tests, and for a page without IndexedDB (private mode). */
export class MemoryBacklogBackend implements BacklogBackend {
  readonly batches = new Map<number, PendingBatch>();
  snapshot: SessionSnapshot | null = null;
  writes = 0;

  apply(change: BacklogChange): Promise<void> {
    this.writes += 1;
    if (change.clear) this.batches.clear();
    for (const key of change.deletes) this.batches.delete(key);
    for (const batch of change.puts) this.batches.set(batch.key, copyBatch(batch));
    if (change.snapshot !== undefined) this.snapshot = structuredClone(change.snapshot);
    return Promise.resolve();
  }

  load(): Promise<Backlog> {
    const batches = [...this.batches.values()].sort((a, b) => a.key - b.key).map(copyBatch);
    return Promise.resolve({ snapshot: structuredClone(this.snapshot), batches });
  }
}

function emptyChange(): BacklogChange {
  return { clear: false, deletes: [], puts: [], snapshot: undefined };
}

export class BacklogStore implements SessionPersistence {
  /** The last write's error, for the page (storage full, private mode); null when fine. */
  lastError: string | null = null;
  private change: BacklogChange = emptyChange();
  private readonly puts = new Map<number, PendingBatch>(); // of the gathering change
  private readonly deletes = new Set<number>();
  private writing: Promise<void> | null = null;
  private scheduled = false;
  private readonly backend: BacklogBackend;

  constructor(backend: BacklogBackend) {
    this.backend = backend;
  }

  load(): Promise<Backlog> {
    return this.backend.load();
  }

  saveBatches(batches: readonly PendingBatch[]): void {
    // Copied now: the session renumbers its objects in place later.
    for (const batch of batches) {
      this.puts.set(batch.key, { key: batch.key, seq: batch.seq, samples: batch.samples });
    }
    this.schedule();
  }

  deleteBatches(keys: readonly number[]): void {
    for (const key of keys) {
      // Never written yet: forget the put. Maybe written by an earlier change: delete it too.
      this.puts.delete(key);
      this.deletes.add(key);
    }
    this.schedule();
  }

  clearBatches(): void {
    this.puts.clear();
    this.deletes.clear();
    this.change.clear = true;
    this.schedule();
  }

  saveSnapshot(snapshot: SessionSnapshot): void {
    this.change.snapshot = snapshot;
    this.schedule();
  }

  /** Resolves when everything reported so far is written. */
  async flush(): Promise<void> {
    while (this.writing !== null || this.hasChange()) {
      if (this.writing !== null) await this.writing;
      else this.write();
    }
  }

  private hasChange(): boolean {
    return (
      this.change.clear ||
      this.change.snapshot !== undefined ||
      this.puts.size > 0 ||
      this.deletes.size > 0
    );
  }

  private schedule(): void {
    if (this.scheduled || this.writing !== null) return;
    this.scheduled = true;
    queueMicrotask(() => {
      this.scheduled = false;
      if (this.writing === null) this.write();
    });
  }

  /** Takes the gathered change and writes it; the next one gathers meanwhile. */
  private write(): void {
    if (!this.hasChange()) return;
    const change: BacklogChange = {
      clear: this.change.clear,
      deletes: [...this.deletes],
      puts: [...this.puts.values()].sort((a, b) => a.key - b.key),
      snapshot: this.change.snapshot,
    };
    this.change = emptyChange();
    this.puts.clear();
    this.deletes.clear();
    this.writing = this.backend.apply(change).then(
      () => {
        this.lastError = null;
      },
      (error: unknown) => {
        // Not stored: the batches are still in memory and still resent; only a reload loses them.
        this.lastError = error instanceof Error ? error.message : String(error);
      },
    );
    void this.writing.then(() => {
      this.writing = null;
      if (this.hasChange()) this.write();
    });
  }
}
