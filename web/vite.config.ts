import { fileURLToPath } from 'node:url';
import { defineConfig } from 'vite';

// The Python server serves the build at / (src/betweener/static); in development the
// dev and preview servers forward /api, WebSocket included, to a running `betweener serve`.
const api = process.env.BETWEENER_API ?? 'http://127.0.0.1:8000';

export default defineConfig({
  root: fileURLToPath(new URL('.', import.meta.url)),
  base: '/',
  build: {
    outDir: fileURLToPath(new URL('../src/betweener/static', import.meta.url)),
    emptyOutDir: true,
    chunkSizeWarningLimit: 1500,
  },
  server: { proxy: { '/api': { target: api, ws: true, changeOrigin: false } } },
  preview: { proxy: { '/api': { target: api, ws: true, changeOrigin: false } } },
});
