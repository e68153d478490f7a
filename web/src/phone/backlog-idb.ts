/**
 * The backlog's IndexedDB backend: database "phonepose-phone", store "batches" (key: the batch's
 * key) and store "meta" (one record, "session": the session snapshot). Each change is one
 * readwrite transaction over both stores, so a reload finds the batches and the counts of the same
 * moment.
 */

import type { Backlog, BacklogBackend, BacklogChange } from "./backlog";
import type { PendingBatch, SessionSnapshot } from "./session";

const DATABASE = "phonepose-phone";
const VERSION = 1;
const BATCHES = "batches";
const META = "meta";
const SNAPSHOT_KEY = "session";

function request<T>(made: IDBRequest<T>): Promise<T> {
  return new Promise((resolve, reject) => {
    made.onsuccess = () => resolve(made.result);
    made.onerror = () => reject(made.error ?? new Error("IndexedDB request failed"));
  });
}

function done(transaction: IDBTransaction): Promise<void> {
  return new Promise((resolve, reject) => {
    transaction.oncomplete = () => resolve();
    transaction.onerror = () => reject(transaction.error ?? new Error("IndexedDB write failed"));
    transaction.onabort = () => reject(transaction.error ?? new Error("IndexedDB write aborted"));
  });
}

export class IndexedDbBacklogBackend implements BacklogBackend {
  private readonly database: IDBDatabase;

  private constructor(database: IDBDatabase) {
    this.database = database;
  }

  /** Opens (creating on first use) the database; rejects where IndexedDB is unavailable. */
  static async open(factory: IDBFactory = indexedDB): Promise<IndexedDbBacklogBackend> {
    const opening = factory.open(DATABASE, VERSION);
    opening.onupgradeneeded = () => {
      const database = opening.result;
      if (!database.objectStoreNames.contains(BATCHES)) {
        database.createObjectStore(BATCHES, { keyPath: "key" });
      }
      if (!database.objectStoreNames.contains(META)) database.createObjectStore(META);
    };
    return new IndexedDbBacklogBackend(await request(opening));
  }

  apply(change: BacklogChange): Promise<void> {
    const transaction = this.database.transaction([BATCHES, META], "readwrite");
    const finished = done(transaction);
    const batches = transaction.objectStore(BATCHES);
    if (change.clear) batches.clear();
    for (const key of change.deletes) batches.delete(key);
    for (const batch of change.puts) batches.put(batch);
    if (change.snapshot !== undefined) {
      transaction.objectStore(META).put(change.snapshot, SNAPSHOT_KEY);
    }
    return finished;
  }

  async load(): Promise<Backlog> {
    const transaction = this.database.transaction([BATCHES, META], "readonly");
    const batches = request(transaction.objectStore(BATCHES).getAll() as IDBRequest<PendingBatch[]>);
    const snapshot = request(
      transaction.objectStore(META).get(SNAPSHOT_KEY) as IDBRequest<SessionSnapshot | undefined>,
    );
    const [found, meta] = await Promise.all([batches, snapshot]);
    return { snapshot: meta ?? null, batches: found.sort((a, b) => a.key - b.key) };
  }
}
