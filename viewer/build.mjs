// Bundle the viewer into dist/ (index.html, app.js, app.css, filecheck.js): `npm run build`.
import { build } from 'esbuild';
import { copyFileSync, mkdirSync, rmSync } from 'node:fs';

rmSync('dist', { recursive: true, force: true });
mkdirSync('dist', { recursive: true });
await build({
  entryPoints: { app: 'src/main.ts' },
  bundle: true,
  format: 'esm',
  target: 'es2020',
  minify: true,
  sourcemap: true,
  outdir: 'dist',
  loader: { '.svg': 'dataurl', '.png': 'dataurl' },
  logLevel: 'warning',
});
// a classic script, so that it runs where the module cannot load (a page opened as a file)
await build({
  entryPoints: { filecheck: 'src/filecheck.ts' },
  bundle: true,
  format: 'iife',
  target: 'es2020',
  minify: true,
  outdir: 'dist',
  logLevel: 'warning',
});
copyFileSync('index.html', 'dist/index.html');
