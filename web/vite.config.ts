// The shell's front end: built into dist/, which the server serves (index.html at /, the
// rest under /assets/). Nothing is loaded from elsewhere, and the page runs under the
// server's strict Content-Security-Policy: no inline script or style in the built HTML.
import { defineConfig } from "vite";

export default defineConfig({
  base: "/",
  build: {
    outDir: "dist",
    assetsDir: "assets",
    emptyOutDir: true,
    // Leaflet's few images stay files, so the policy need not allow data: URLs.
    assetsInlineLimit: 0,
    // The module preload polyfill is not needed by the browsers the shell supports.
    modulePreload: { polyfill: false },
    sourcemap: false,
    target: "es2022",
  },
});
