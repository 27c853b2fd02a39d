// Bundle the viewer into dist/ (index.html, app.js, app.css, filecheck.js): `npm run build`.
import { build } from 'esbuild';
import { copyFileSync, mkdirSync, rmSync } from 'node:fs';

rmSync('dist', { recursive: true, force: true });
mkdirSync('dist', { recursive: true });
// what both scripts share
const common = { bundle: true, target: 'es2020', minify: true, outdir: 'dist', logLevel: 'warning' };
await build({
  ...common,
  entryPoints: { app: 'src/main.ts' },
  format: 'esm',
  sourcemap: true,
  loader: { '.svg': 'dataurl', '.png': 'dataurl' },
});
// a classic script, so that it runs where the module cannot load (a page opened as a file)
await build({ ...common, entryPoints: { filecheck: 'src/filecheck.ts' }, format: 'iife' });
copyFileSync('index.html', 'dist/index.html');
