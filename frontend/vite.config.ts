/// <reference types="vitest/config" />
import { defineConfig } from "vite";

// The FastAPI app serves dist/ at / (and participate.html at /s/<slug>, the crowd-study
// participant's page); `npm run dev` proxies the API to a local server.
export default defineConfig({
  build: {
    outDir: "dist",
    emptyOutDir: true,
    rollupOptions: { input: { main: "index.html", participate: "participate.html" } },
  },
  server: {
    proxy: {
      "/api": "http://127.0.0.1:8000",
      "/ws": { target: "ws://127.0.0.1:8000", ws: true },
    },
  },
  test: { include: ["tests/**/*.test.ts"], environment: "node" },
});
