/*
 * The phone page's service worker (scope /phone/): keeps the app shell so the page opens, and says
 * "no server", when the server cannot be reached.
 *
 * - install: caches /phone/, the manifest and the icons, and every /assets/ file /phone/ names
 *   (the build gives them hashed names, so they are read from the page rather than listed here);
 * - navigations under /phone/: the network first (a new build shows at once), the cache when the
 *   server does not answer;
 * - /assets/ (hashed, never change): the cache first, stored on first fetch;
 * - everything else (/api/, /ws/): not touched.
 */
const CACHE = "phonepose-phone-v1";
const SHELL = ["/phone/", "/phone/manifest.webmanifest", "/phone/icon.svg", "/phone/icon-192.png", "/phone/icon-512.png"];
const NETWORK_TIMEOUT = 4000; // ms before a hanging navigation falls back to the cache

async function assetsOf(html) {
  const found = new Set();
  for (const match of html.matchAll(/(?:src|href)="(\/assets\/[^"]+)"/g)) found.add(match[1]);
  return [...found];
}

self.addEventListener("install", (event) => {
  event.waitUntil(
    (async () => {
      const cache = await caches.open(CACHE);
      const page = await fetch("/phone/", { cache: "no-store" });
      if (!page.ok) throw new Error(`/phone/ answered ${page.status}`);
      const html = await page.clone().text();
      await cache.put("/phone/", page);
      await cache.addAll([...SHELL.slice(1), ...(await assetsOf(html))]);
      await self.skipWaiting();
    })(),
  );
});

self.addEventListener("activate", (event) => {
  event.waitUntil(
    (async () => {
      for (const name of await caches.keys()) {
        if (name !== CACHE && name.startsWith("phonepose-phone-")) await caches.delete(name);
      }
      await self.clients.claim();
    })(),
  );
});

function withTimeout(promise, ms) {
  return new Promise((resolve, reject) => {
    const timer = setTimeout(() => reject(new Error("timeout")), ms);
    promise.then(
      (value) => {
        clearTimeout(timer);
        resolve(value);
      },
      (error) => {
        clearTimeout(timer);
        reject(error);
      },
    );
  });
}

async function navigation(request) {
  const cache = await caches.open(CACHE);
  try {
    const response = await withTimeout(fetch(request), NETWORK_TIMEOUT);
    if (response.ok) {
      await cache.put("/phone/", response.clone());
      // A new build names new assets: keep them too (old ones go with the next cache version).
      const html = await response.clone().text();
      cache.addAll(await assetsOf(html)).catch(() => undefined);
    }
    return response;
  } catch {
    const cached = await cache.match("/phone/");
    if (cached) return cached;
    return new Response("phonepose: no server, and the app is not stored on this phone yet.", {
      status: 503,
      headers: { "content-type": "text/plain; charset=utf-8" },
    });
  }
}

async function cacheFirst(request) {
  const cache = await caches.open(CACHE);
  const cached = await cache.match(request);
  if (cached) return cached;
  const response = await fetch(request);
  if (response.ok) await cache.put(request, response.clone());
  return response;
}

self.addEventListener("fetch", (event) => {
  const request = event.request;
  if (request.method !== "GET") return;
  const url = new URL(request.url);
  if (url.origin !== self.location.origin) return;
  if (request.mode === "navigate" && url.pathname.startsWith("/phone/")) {
    event.respondWith(navigation(request));
    return;
  }
  if (url.pathname.startsWith("/assets/") || SHELL.includes(url.pathname)) {
    event.respondWith(cacheFirst(request));
  }
});
