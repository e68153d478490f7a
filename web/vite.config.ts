/**
 * Two pages, built into dist/: the viewer at / (index.html) and the phone page at /phone/.
 * The phonepose server serves dist/ as static files and the WebSockets (/ws/phone, /ws/viewer)
 * on the same origin; `npm run dev` proxies those to a server on 127.0.0.1:8000.
 */
import { fileURLToPath } from "node:url";
import { defineConfig } from "vitest/config";

const page = (path: string): string => fileURLToPath(new URL(path, import.meta.url));

export default defineConfig({
  base: "/",
  build: {
    outDir: "dist",
    emptyOutDir: true,
    chunkSizeWarningLimit: 700, // kB: three.js alone is about 550 kB minified, on the viewer only
    rolldownOptions: {
      input: {
        viewer: page("./index.html"),
        phone: page("./phone/index.html"),
        trials: page("./trials/index.html"),
        trial: page("./trial/index.html"),
        report: page("./report/index.html"),
      },
    },
  },
  server: {
    host: "127.0.0.1",
    proxy: {
      "/ws": { target: "ws://127.0.0.1:8000", ws: true },
      "/api": { target: "http://127.0.0.1:8000" },
    },
  },
  test: {
    include: ["tests/**/*.test.ts"],
    environment: "node",
  },
});
